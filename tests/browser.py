"""Open a Drake Meshcat recording (``Meshcat.StaticHtml()``) in a real headless Chromium.

Test helper, not a test module.  It drives Debian's ``/usr/bin/chromium`` with the PyPI
``playwright`` package (``executable_path=``; ``playwright install`` is never needed), loads
the HTML from a ``file://`` URL with every request other than ``file:``/``data:``/``blob:``
aborted, waits until the Meshcat viewer has processed every embedded command, and reads
what the page actually holds.

How Drake's StaticHtml exposes the viewer (checked against drake 1.51.1 output):

* the page's inline script runs ``var viewer = new MeshCat.Viewer(...)``, so ``viewer`` is a
  global; the UMD bundle puts ``MeshCat`` on ``window``;
* every scene command is embedded as
  ``fetch("data:application/octet-binary;base64,...").then(r => r.arrayBuffer())
  .then(b => viewer.handle_command_bytearray(new Uint8Array(b)))``; these resolve
  asynchronously *after* the load event, so "loaded" is not "initialised";
* ``viewer.scene_tree`` is a ``SceneNode`` with ``.children`` (an object keyed by path
  element) and ``.object`` (the three.js ``Object3D``).  ``SetObject(path, ...)`` puts the
  geometry in a child named ``"<object>"`` under the node for ``path``.  (Never call
  ``scene_tree.find``: it *creates* missing nodes.);
* ``set_animation`` carries one clip per animated path, ``{path, clip: {fps, name, tracks}}``,
  whose key ``time`` values are integer *frame numbers* (Drake floors
  ``time_in_recording * frames_per_second``).  ``viewer.animator.load`` parses each clip
  with ``THREE.AnimationClip.parse``, which scales key times by ``1 / fps``, so
  ``clip.duration`` (and ``viewer.animator.duration``, the max over clips) is in seconds:
  ``last_frame / fps``.
"""

from __future__ import annotations

import os
import re
import tempfile
import time
from pathlib import Path
from typing import Any

CHROMIUM = "/usr/bin/chromium"

# Flags required of every Chromium start.  Playwright's own defaults are switched off
# (ignore_default_args=True); it only needs --remote-debugging-pipe and a user-data-dir.
# Debian's /usr/bin/chromium is a shell wrapper that prepends the flags of
# /etc/chromium.d/* (--show-component-extension-options, --enable-gpu-rasterization,
# --no-default-browser-check, --disable-pings, --media-router=0, --enable-remote-extensions,
# --load-extension=) and may print "[: N: unexpected operator" from its dev-shm check; both
# are harmless here.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-networking",
)

ALLOWED_SCHEMES = ("file", "data", "blob")


class ChromiumNotFoundError(FileNotFoundError):
    """Raised when Debian's Chromium is not installed."""


def chromium_path() -> str:
    """Return the path of Debian's Chromium, or raise ChromiumNotFoundError."""
    if os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK):
        return CHROMIUM
    raise ChromiumNotFoundError(
        f"{CHROMIUM} not found or not executable; install it with "
        "'apt-get update && apt-get install -y chromium'"
    )


# Installed before any page script runs.  It only observes: fetch and
# Viewer.prototype.handle_command still do what they did, and results are kept on
# window.__stapMeshcat.
_INIT_SCRIPT = r"""
(() => {
  const st = window.__stapMeshcat = {
    data_fetches: 0, fetch_failures: 0, commands_handled: 0, command_counts: {},
    command_errors: [], rejections: [], last_animation: null, patched: false,
  };
  const realFetch = window.fetch;
  window.fetch = function (input, init) {
    const url = typeof input === 'string' ? input : (input && input.url) || String(input);
    const isData = url.startsWith('data:');
    if (isData) st.data_fetches++;
    const p = realFetch.apply(this, arguments);
    if (isData) p.catch(() => { st.fetch_failures++; });
    return p;
  };
  window.addEventListener('unhandledrejection', (ev) => {
    st.rejections.push(String(ev.reason && (ev.reason.stack || ev.reason)));
  });
  function patch(M) {
    const proto = M && M.Viewer && M.Viewer.prototype;
    if (!proto || proto.__stapPatched) return;
    proto.__stapPatched = true;
    st.patched = true;
    const realBytes = proto.handle_command_bytearray;
    proto.handle_command_bytearray = function () {
      try { return realBytes.apply(this, arguments); }
      catch (e) { st.command_errors.push(String(e && (e.stack || e))); throw e; }
      finally { st.commands_handled++; }
    };
    const realCmd = proto.handle_command;
    proto.handle_command = function (cmd) {
      st.command_counts[cmd.type] = (st.command_counts[cmd.type] || 0) + 1;
      if (cmd.type === 'set_animation') {
        // Copy before handle_command splits the paths in place.
        st.last_animation = {
          options: cmd.options || {},
          clips: (cmd.animations || []).map((a) => ({
            path: String(a.path),
            fps: a.clip && a.clip.fps,
            name: a.clip && a.clip.name,
            tracks: ((a.clip && a.clip.tracks) || []).map((t) => t.name),
            last_frame: ((a.clip && a.clip.tracks) || []).reduce(
              (m, t) => (t.keys || []).reduce((m2, k) => Math.max(m2, k.time), m), 0),
          })),
        };
      }
      return realCmd.apply(this, arguments);
    };
  }
  let meshcat;
  Object.defineProperty(window, 'MeshCat', {
    configurable: true, enumerable: true,
    get() { return meshcat; },
    set(v) { meshcat = v; patch(v); },
  });
})();
"""

# True once the page loaded, `viewer` exists, and every embedded data: fetch has either
# been handed to viewer.handle_command_bytearray or failed.
_READY_JS = """() => {
  const st = window.__stapMeshcat;
  return document.readyState === 'complete'
    && typeof viewer === 'object' && viewer !== null && !!viewer.scene_tree
    && st.patched
    && st.commands_handled + st.fetch_failures >= st.data_fetches;
}"""

_STATE_JS = """() => {
  const st = window.__stapMeshcat;
  const scene_paths = [];
  const object_paths = [];
  const object_types = {};
  (function walk(node, path) {
    for (const [name, child] of Object.entries(node.children)) {
      if (name === '<object>') {
        object_paths.push(path || '/');
        object_types[path || '/'] = child.object && child.object.type;
        continue;
      }
      const p = path + '/' + name;
      scene_paths.push(p);
      walk(child, p);
    }
  })(viewer.scene_tree, '');
  const an = viewer.animator;
  const anim = st.last_animation;
  const clips = (an.actions || []).map((action, i) => {
    const clip = action.getClip();
    const src = anim && anim.clips[i] ? anim.clips[i] : {};
    return {
      path: src.path === undefined ? null : src.path,
      fps: src.fps === undefined ? null : src.fps,
      last_frame: src.last_frame === undefined ? null : src.last_frame,
      name: clip.name,
      duration_s: clip.duration,
      tracks: clip.tracks.map((t) => t.name),
    };
  });
  let webgl_renderer = null;
  try {
    const gl = viewer.renderer.getContext();
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    webgl_renderer = gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER);
  } catch (e) { webgl_renderer = 'error: ' + e; }
  return {
    scene_paths, object_paths, object_types,
    animation_duration_s: an.duration,
    animation_clips: clips,
    animation_options: anim ? anim.options : null,
    animation_playing: an.playing,
    data_fetches: st.data_fetches,
    commands_handled: st.commands_handled,
    command_counts: st.command_counts,
    command_errors: st.command_errors,
    unhandled_rejections: st.rejections,
    webgl_renderer,
  };
}"""

_SEEK_JS = """(t) => {
  viewer.animator.pause();
  viewer.animator.seek(t);
  viewer.animator.display_progress(t);
  viewer.set_dirty();
  return new Promise((resolve) =>
    requestAnimationFrame(() => requestAnimationFrame(() => resolve(viewer.animator.time))));
}"""


def _scheme(url: str) -> str:
    m = re.match(r"^([a-zA-Z][a-zA-Z0-9+.-]*):", url)
    return m.group(1).lower() if m else ""


def _short(url: str, n: int = 120) -> str:
    return url if len(url) <= n else url[:n] + "..."


def inspect_recording(
    html_path: str | os.PathLike[str],
    timeout_s: float = 60,
    screenshot_png: str | os.PathLike[str] | None = None,
    seek_s: float | None = None,
    viewport: tuple[int, int] = (800, 600),
) -> dict[str, Any]:
    """Load a Meshcat StaticHtml file in headless Chromium, offline, and report its content.

    Returns a dict with (at least):
      scene_paths: every node path of viewer.scene_tree, e.g. "/drake/visualizer/...",
        leaving out meshcat's internal "<object>" leaves;
      object_paths: paths whose node holds an "<object>" (something set with SetObject);
      animation_duration_s: viewer.animator.duration, seconds (0 when there is no clip);
      animation_clips: per animated path: path, fps, last_frame (as sent), duration_s
        (as parsed by three.js), track names;
      blocked_requests: URLs of requests (and WebSockets) that were aborted because their
        scheme is not file/data/blob;
      console_errors: console.error messages, uncaught page errors, command errors and
        unhandled promise rejections;
      screenshot_png: the PNG path when one was asked for, else None;
      elapsed_s: wall time of the whole call, browser start to close.
    If seek_s is given, the animation is paused and moved to that time before the
    screenshot (and before nothing else: the other fields do not depend on it).
    """
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import Route, WebSocketRoute, sync_playwright

    t_start = time.monotonic()
    exe = chromium_path()
    path = Path(html_path).resolve()
    if not path.is_file():
        raise FileNotFoundError(path)
    url = path.as_uri()
    timeout_ms = timeout_s * 1000.0

    blocked: list[str] = []
    schemes: dict[str, int] = {}
    console_errors: list[str] = []
    console_warnings: list[str] = []

    def on_route(route: Route) -> None:
        req_url = route.request.url
        if _scheme(req_url) in ALLOWED_SCHEMES:
            route.continue_()
        else:
            blocked.append(req_url)
            route.abort("blockedbyclient")

    def on_ws(ws: WebSocketRoute) -> None:
        # Not connected to any server: the page's socket is closed straight away.
        blocked.append(ws.url)
        ws.close()

    def on_request(request: Any) -> None:
        s = _scheme(request.url)
        schemes[s] = schemes.get(s, 0) + 1

    def on_console(msg: Any) -> None:
        if msg.type == "error":
            console_errors.append(msg.text)
        elif msg.type == "warning":
            console_warnings.append(msg.text)

    def on_pageerror(exc: Any) -> None:
        console_errors.append(f"pageerror: {exc}")

    with tempfile.TemporaryDirectory(prefix="stap-chromium-") as user_data_dir:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=exe,
                ignore_default_args=True,
                args=[
                    *CHROMIUM_FLAGS,
                    f"--user-data-dir={user_data_dir}",
                    "--remote-debugging-pipe",
                ],
                timeout=timeout_ms,
            )
            try:
                context = browser.new_context(
                    viewport={"width": viewport[0], "height": viewport[1]},
                    service_workers="block",
                )
                context.route("**/*", on_route)
                context.route_web_socket(re.compile(r".*"), on_ws)
                context.add_init_script(script=_INIT_SCRIPT)
                page = context.new_page()
                page.set_default_timeout(timeout_ms)
                page.on("request", on_request)
                page.on("console", on_console)
                page.on("pageerror", on_pageerror)

                page.goto(url, wait_until="load", timeout=timeout_ms)
                remaining_ms = max(1000.0, timeout_ms - (time.monotonic() - t_start) * 1000.0)
                try:
                    page.wait_for_function(_READY_JS, timeout=remaining_ms, polling=50)
                except PlaywrightError as exc:
                    progress = page.evaluate(
                        "() => [document.readyState, typeof viewer, window.__stapMeshcat]"
                    )
                    raise TimeoutError(
                        f"Meshcat viewer in {path} not initialised within {timeout_s} s: "
                        f"{progress!r}; console errors: {console_errors!r}"
                    ) from exc
                t_ready = time.monotonic()
                state: dict[str, Any] = page.evaluate(_STATE_JS)

                shot = None
                if screenshot_png is not None:
                    if seek_s is not None:
                        page.evaluate(_SEEK_JS, float(seek_s))
                    shot = str(Path(screenshot_png).resolve())
                    page.screenshot(path=shot)
                browser_version = browser.version
            finally:
                browser.close()

    console_errors.extend(f"command error: {e}" for e in state.pop("command_errors"))
    console_errors.extend(f"unhandled rejection: {e}" for e in state.pop("unhandled_rejections"))
    return {
        **state,
        "url": url,
        "blocked_requests": blocked,
        "request_schemes": schemes,
        "console_errors": console_errors,
        "console_warnings": console_warnings,
        "screenshot_png": shot,
        "browser_version": browser_version,
        "ready_after_s": t_ready - t_start,
        "elapsed_s": time.monotonic() - t_start,
    }


def _short_report(result: dict[str, Any]) -> dict[str, Any]:
    """The result with long lists trimmed, for printing."""
    out = dict(result)
    out["blocked_requests"] = [_short(u) for u in result["blocked_requests"]]
    return out


if __name__ == "__main__":  # pragma: no cover - manual use: python tests/browser.py FILE.html
    import json
    import sys

    res = inspect_recording(sys.argv[1], screenshot_png=sys.argv[2] if len(sys.argv) > 2 else None)
    print(json.dumps(_short_report(res), indent=1, default=str))
