"""Figures in the style of the paper's Fig. 8 (and Fig. 12 when obstacles exist)."""

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def plot_run(series: dict, path: str | Path, title: str = "") -> Path:
    """Writes the run's panels to ``path`` (PNG).

    Panels: joint angles, joint velocities, u, planned velocities, position
    error, attitude error, end-effector path; with obstacles also the
    clearance over time.
    """
    t = series["t"]
    ee, tgt = series["ee_pose"], series["target_pose"]
    has_obs = "obstacles" in series
    rows = 4 + (1 if has_obs else 0)
    fig = Figure(figsize=(12, 3.0 * rows), layout="constrained")
    ax = fig.subplots(rows, 2).ravel()
    ax[0].plot(t, np.degrees(series["q"]))
    ax[0].set(title="(a) joint angles", ylabel="q (deg)")
    ax[1].plot(t, series["qdot"])
    ax[1].set(title="(b) joint velocities (measured)", ylabel="qdot (rad/s)")
    ax[2].plot(t, series["u"])
    ax[2].set(title="(c) control input u (= eta_d x planned accel.)", ylabel="u (rad/s^2 x s)")
    ax[3].plot(t, series["qdot_d"])
    ax[3].set(title="(d) planned joint velocities", ylabel="qdot_d (rad/s)")
    pos_err = np.linalg.norm(tgt[:, :2] - ee[:, :2], axis=1)
    ax[4].semilogy(t, np.maximum(pos_err * 1e3, 1e-4))
    ax[4].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[4].set(title="(e) position error of EE", ylabel="|e_p| (mm)")
    att = np.abs(np.angle(np.exp(1j * (tgt[:, 2] - ee[:, 2]))))
    ax[5].semilogy(t, np.maximum(att, 1e-6))
    ax[5].axhline(0.01, color="k", lw=0.8, ls="--")
    ax[5].set(title="(f) attitude error of EE", ylabel="|e_phi| (rad)")
    ax[6].plot(ee[:, 0] * 1e3, ee[:, 1] * 1e3, label="EE path")
    ax[6].plot(tgt[:, 0] * 1e3, tgt[:, 1] * 1e3, "--", label="target")
    ax[6].plot(ee[0, 0] * 1e3, ee[0, 1] * 1e3, "go", label="start")
    ax[6].plot(tgt[-1, 0] * 1e3, tgt[-1, 1] * 1e3, "r*", ms=10, label="target (end)")
    if has_obs:
        obs = series["obstacles"].reshape(len(t), -1, 7)
        for j in range(obs.shape[1]):
            ax[6].plot(obs[:, j, 0] * 1e3, obs[:, j, 1] * 1e3, ":", label=f"obstacle {j + 1}")
    ax[6].set(title="(h) motion path of EE", xlabel="x (mm)", ylabel="y (mm)", aspect="equal")
    ax[6].legend(fontsize=7)
    ax[7].plot(t, tgt[:, 0] * 1e3, "--", label="object x")
    ax[7].plot(t, tgt[:, 1] * 1e3, "--", label="object y")
    ax[7].plot(t, ee[:, 0] * 1e3, label="EE x")
    ax[7].plot(t, ee[:, 1] * 1e3, label="EE y")
    ax[7].set(title="(e') EE and object positions", ylabel="mm")
    ax[7].legend(fontsize=7)
    if has_obs:
        c = series["clearance_m"]
        ax[8].plot(t, np.where(c >= 0, c, np.nan) * 1e3)
        ax[8].axhline(0.0, color="r", lw=0.8)
        ax[8].set(title="clearance arm-obstacles (SceneGraph)", ylabel="mm")
        ax[9].plot(t, series["k_o"])
        ax[9].set(title="avoidance gain k_o", ylabel="k_o")
    for a in ax:
        if a is not ax[6]:
            a.set_xlabel("t (s)")
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.savefig(path, dpi=80)
    return Path(path)
