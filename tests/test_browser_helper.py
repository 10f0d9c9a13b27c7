"""The browser helper opens a real Drake Meshcat recording offline in headless Chromium."""

from pathlib import Path

import numpy as np
import pytest
from browser import ChromiumNotFoundError, chromium_path, inspect_recording
from pydrake.geometry import Box, Meshcat, Rgba
from pydrake.math import RigidTransform

BOX_PATH = "/test/browser_helper/box"
FPS = 24.0
# Keyframe times (s).  The last one, 1.3 s, is 31.2 frames at 24 fps, so it is not on a frame
# boundary: Drake stores floor(t * fps) and the page's clip ends at 31 / 24 s, not 1.3 s.
TIMES = np.linspace(0.0, 1.3, 14)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    try:
        chromium_path()
    except ChromiumNotFoundError as exc:
        pytest.skip(f"headless browser check needs Debian chromium: {exc}")
    meshcat = Meshcat()
    meshcat.SetObject(BOX_PATH, Box(0.1, 0.2, 0.3), Rgba(0.8, 0.1, 0.1, 1.0))
    meshcat.StartRecording(frames_per_second=FPS, set_visualizations_while_recording=False)
    for t in TIMES:
        meshcat.SetTransform(BOX_PATH, RigidTransform([t, 0.0, 0.0]), time_in_recording=t)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = meshcat.StaticHtml()
    path = tmp_path_factory.mktemp("meshcat") / "recording.html"
    path.write_text(html, encoding="utf-8")
    return path


def test_recording_opens_offline_with_box_and_animation(recording: Path, tmp_path: Path) -> None:
    png = tmp_path / "recording.png"
    result = inspect_recording(recording, timeout_s=60, screenshot_png=png, seek_s=0.5)

    assert BOX_PATH in result["scene_paths"]
    assert BOX_PATH in result["object_paths"]
    assert result["object_types"][BOX_PATH] == "Mesh"

    # Drake maps time_in_recording to frame floor(t * fps) and three.js divides by fps again,
    # so the clip can end up to (but less than) one frame period before the last keyframe
    # time; float rounding of t * fps just below an integer loses at most that same frame.
    # three.js keeps key times in a Float32Array, hence the extra 1e-6 s (float32 eps ~1e-7).
    span = float(TIMES[-1] - TIMES[0])
    frame = 1.0 / FPS
    f32 = 1e-6
    duration = result["animation_duration_s"]
    assert span - frame - f32 < duration <= span + f32
    assert duration == pytest.approx(np.floor(span * FPS) / FPS, abs=f32)
    (clip,) = result["animation_clips"]
    assert clip["path"] == BOX_PATH
    assert clip["fps"] == FPS
    assert clip["last_frame"] == 31
    assert clip["duration_s"] == pytest.approx(clip["last_frame"] / FPS, abs=f32)

    # Everything is inside the file: only the file:// page itself was requested, and every
    # embedded command went through the viewer without errors.
    assert result["blocked_requests"] == []
    assert set(result["request_schemes"]) == {"file"}
    assert result["console_errors"] == []
    assert result["data_fetches"] > 0
    assert result["commands_handled"] == result["data_fetches"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_remote_requests_are_blocked_and_reported(recording: Path, tmp_path: Path) -> None:
    # Same recording plus three things that would need the network; all must be stopped, and
    # the viewer must still come up, so an empty blocked_requests above means "offline".
    html = recording.read_text(encoding="utf-8")
    extra = (
        '<img src="https://example.invalid/pixel.png">'
        "<script>try { new WebSocket('ws://127.0.0.1:7000/'); } catch (e) {}"
        "fetch('http://127.0.0.1:9/x').catch(() => {});</script>"
    )
    page = tmp_path / "with_remote.html"
    page.write_text(html.replace("<body>", "<body>" + extra, 1), encoding="utf-8")

    result = inspect_recording(page, timeout_s=60)

    assert sorted(result["blocked_requests"]) == sorted(
        ["https://example.invalid/pixel.png", "ws://127.0.0.1:7000/", "http://127.0.0.1:9/x"]
    )
    assert BOX_PATH in result["scene_paths"]
    assert result["animation_duration_s"] > 0
