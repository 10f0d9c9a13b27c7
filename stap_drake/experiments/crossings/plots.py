"""A crossing campaign's figure."""

import numpy as np

from stap_drake.experiments.crossings.families import RECOVERY_S, RECOVERY_TOL_M


def plot_campaign(rows_by_law: dict, path, title: str = "") -> None:
    """Clearance, recovery time and maximum error against obstacle speed, per law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for law, rows in rows_by_law.items():
        rows = [r for r in rows if r is not None]
        v = np.array([r["speed_m_s"] for r in rows])
        axes[0].scatter(v, [1e3 * r["min_clearance_m"] for r in rows], s=12, label=law)
        rec = [
            (r["speed_m_s"], r["recovery_time_s"] if r["recovery_time_s"] is not None else np.nan)
            for r in rows
        ]
        axes[1].scatter([a for a, _ in rec], [b for _, b in rec], s=12, label=law)
        axes[2].scatter(v, [1e3 * r["max_tracking_error_m"] for r in rows], s=12, label=law)
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set(xlabel="obstacle speed (m/s)", ylabel="min clearance (mm)", title="clearance")
    axes[1].axhline(RECOVERY_S, color="k", lw=0.8, ls="--")
    axes[1].set(
        xlabel="obstacle speed (m/s)",
        ylabel="recovery time (s)",
        title=f"back within {1e3 * RECOVERY_TOL_M:.0f} mm after the pass",
    )
    axes[2].set(xlabel="obstacle speed (m/s)", ylabel="max tracking error (mm)", title="max error")
    # Linear below 1 mm: a law that never moves the arm has no error at all (0 mm).
    axes[2].set_yscale("symlog", linthresh=1.0)
    # Below the axes: inside, it can hide the points that matter (a collision).
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(1, len(labels)), frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)
