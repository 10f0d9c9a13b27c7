"""Figures of the studies: laws overlaid (paper Figs. 8-10) and sweeps (Fig. 5)."""

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from stap_drake.kinematics import wrap_angle


def plot_compare(logs: dict, path: str | Path, title: str = "", zoom_s: float = 2.0) -> Path:
    """Overlays several runs of one scenario, one colour per law.

    Panels: EE path, position and attitude error, planned joint speed
    ``||qdot_d||``, planned acceleration ``||qddot_d||`` (where chattering
    shows) and planned velocity of joint 1 over the first ``zoom_s`` seconds
    (where velocity steps show).

    Args:
        logs: law -> ``log.npz`` path (or a dict of series) of one run each.
        path: output PNG.
        title: figure title.
        zoom_s: length of the zoomed start window, s.

    Returns:
        The path written.
    """
    fig = Figure(figsize=(12, 10), layout="constrained")
    ax = fig.subplots(3, 2).ravel()
    for c, (law, src) in enumerate(logs.items()):
        s = np.load(src) if isinstance(src, str | Path) else src
        t, ee, tgt, qd = s["t"], s["ee_pose"], s["target_pose"], s["qdot_d"]
        col = f"C{c}"
        ax[0].plot(ee[:, 0] * 1e3, ee[:, 1] * 1e3, color=col, label=law)
        if c == 0:
            ax[0].plot(ee[0, 0] * 1e3, ee[0, 1] * 1e3, "go", label="start")
            ax[0].plot(tgt[:, 0] * 1e3, tgt[:, 1] * 1e3, "k--", lw=0.8, label="target")
        e_p = np.linalg.norm(tgt[:, :2] - ee[:, :2], axis=1)
        ax[1].semilogy(t, np.maximum(e_p * 1e3, 1e-4), color=col, label=law)
        e_a = np.abs(wrap_angle(tgt[:, 2] - ee[:, 2]))
        ax[2].semilogy(t, np.maximum(e_a, 1e-6), color=col, label=law)
        ax[3].plot(t, np.linalg.norm(qd, axis=1), color=col, label=law)
        acc = np.diff(qd, axis=0) / np.diff(t)[:, None]
        ax[4].semilogy(t[1:], np.maximum(np.linalg.norm(acc, axis=1), 1e-3), color=col, lw=0.6)
        w = t <= t[0] + zoom_s
        ax[5].plot(t[w], qd[w, 0], color=col, label=law)
    ax[0].set(title="EE path (Figs. 8h, 9h, 10f)", xlabel="x (mm)", ylabel="y (mm)")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[1].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[1].set(title="position error of EE", ylabel="|e_p| (mm)")
    ax[2].axhline(0.01, color="k", lw=0.8, ls="--")
    ax[2].set(title="attitude error of EE", ylabel="|e_phi| (rad)")
    ax[3].set(title="planned joint speed", ylabel="||qdot_d|| (rad/s)")
    ax[4].set(title="planned joint acceleration (chattering)", ylabel="||qddot_d|| (rad/s^2)")
    ax[5].set(title=f"planned velocity of joint 1, first {zoom_s:g} s", ylabel="rad/s")
    for i, a in enumerate(ax):
        if i:
            a.set_xlabel("t (s)")
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    fig.suptitle(title)
    fig.savefig(path, dpi=80)
    return Path(path)


def plot_sweep(rows: list[dict], params: list[str], path: str | Path, title: str = "") -> Path:
    """Fig. 5 style: EE path length against each swept parameter (one panel each).

    Failed runs are marked with a red cross on the axis.

    Args:
        rows: sweep rows (``param``, ``value``, ``status``, ``path_length_m``).
        params: the swept dotted paths, one panel each.
        path: output PNG.
        title: figure title.

    Returns:
        The path written.
    """
    n = max(1, len(params))
    cols = min(n, 3)
    nrows = (n + cols - 1) // cols
    fig = Figure(figsize=(4.2 * cols, 3.4 * nrows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, cols)).ravel()
    for ax, p in zip(axes, params, strict=False):
        ok = [r for r in rows if r["param"] == p and r["status"] == "ok"]
        bad = [r for r in rows if r["param"] == p and r["status"] != "ok"]
        x = [r["value"] for r in ok]
        y = [r["path_length_m"] * 1e3 for r in ok]
        ax.plot(x, y, "o-")
        for r in ok:
            # A static target's convergence, or a moving one's tracking tolerance.
            if not r.get("converged", r.get("tracking_within_tolerance")):
                ax.plot(r["value"], r["path_length_m"] * 1e3, "s", mfc="none", color="C1")
        if bad:
            ax.plot([r["value"] for r in bad], [0.0] * len(bad), "rx", ms=10, label="failed")
            ax.legend(fontsize=7)
        ax.set(xlabel=p.split(".")[-1], ylabel="P_L (mm)", title=f"path length vs {p}")
        ax.grid(alpha=0.3)
    for ax in axes[len(params) :]:
        ax.set_visible(False)
    fig.suptitle(title + "  (open square: not converged or tracking RMS over 5 mm)")
    fig.savefig(path, dpi=80)
    return Path(path)
