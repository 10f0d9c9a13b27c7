"""Figures in the style of the paper's Fig. 8 (and Fig. 12 when obstacles exist).

Planar runs (poses ``(x, y, phi)``) plot the path in the xy plane; spatial
runs (poses ``(p, rotation vector)``) plot the position-error norm, the
attitude-error norm ``|log(R_r R^T)|`` and the end effector's 3-D path.
"""

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def plot_run(series: dict, path: str | Path, title: str = "") -> Path:
    """Writes the run's panels to ``path`` (PNG).

    Panels: joint angles, joint velocities, u, planned velocities, position
    error, attitude error, end-effector path (3-D for a spatial run); with
    obstacles also the clearance over time.
    """
    from stap_drake.task import pose_errors

    t = series["t"]
    ee, tgt = series["ee_pose"], series["target_pose"]
    spatial = tgt.shape[1] == 6
    k = 3 if spatial else 2
    has_obs = "obstacles" in series
    rows = 4 + (1 if has_obs else 0)
    fig = Figure(figsize=(12, 3.0 * rows), layout="constrained")
    ax = fig.subplots(rows, 2).ravel()
    if spatial:
        ax[6].remove()
        ax[6] = fig.add_subplot(rows, 2, 7, projection="3d")
    ax[0].plot(t, np.degrees(series["q"]))
    ax[0].set(title="(a) joint angles", ylabel="q (deg)")
    ax[1].plot(t, series["qdot"])
    ax[1].set(title="(b) joint velocities (measured)", ylabel="qdot (rad/s)")
    ax[2].plot(t, series["u"])
    ax[2].set(title="(c) control input u (= eta_d x planned accel.)", ylabel="u (rad/s^2 x s)")
    ax[3].plot(t, series["qdot_d"])
    ax[3].set(title="(d) planned joint velocities", ylabel="qdot_d (rad/s)")
    pos_err, att = pose_errors(tgt, ee)
    ax[4].semilogy(t, np.maximum(pos_err * 1e3, 1e-4))
    ax[4].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[4].set(title="(e) position error of EE", ylabel="|e_p| (mm)")
    ax[5].semilogy(t, np.maximum(att, 1e-6))
    ax[5].axhline(0.01, color="k", lw=0.8, ls="--")
    if spatial:
        ax[5].set(title="(f) attitude error of EE, |log(R_r R^T)|", ylabel="|e_R| (rad)")
    else:
        ax[5].set(title="(f) attitude error of EE", ylabel="|e_phi| (rad)")
    # Path: (x, y) in the plane, or (x, y, z) in 3-D.
    cols = lambda a: [a[..., i] * 1e3 for i in range(k)]  # noqa: E731
    ax[6].plot(*cols(ee), label="EE path")
    ax[6].plot(*cols(tgt[:, :k]), "--", label="target")
    ax[6].plot(*cols(ee[:1]), "go", label="start")
    ax[6].plot(*cols(tgt[-1:, :k]), "r*", ms=10, label="target (end)")
    if has_obs:
        obs = series["obstacles"].reshape(len(t), -1, 7)
        for j in range(obs.shape[1]):
            ax[6].plot(*cols(obs[:, j, :k]), ":", label=f"obstacle {j + 1}")
    if spatial:
        ax[6].set(title="(h) motion path of EE (3-D)", xlabel="x (mm)", ylabel="y (mm)")
        ax[6].set_zlabel("z (mm)")
    else:
        ax[6].set(title="(h) motion path of EE", xlabel="x (mm)", ylabel="y (mm)", aspect="equal")
    ax[6].legend(fontsize=7)
    for i, name in enumerate("xyz"[:k]):
        ax[7].plot(t, tgt[:, i] * 1e3, "--", label=f"object {name}")
    for i, name in enumerate("xyz"[:k]):
        ax[7].plot(t, ee[:, i] * 1e3, label=f"EE {name}")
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
