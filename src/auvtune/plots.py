"""Figures: response and thrust plots in the style of the paper's Fig. 2."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

UNITS = {"u": "surge speed u (m/s)", "psi": "heading psi (rad)", "z_n": "depth z_n (m, down)"}


def plot_response(
    trajectories: list[tuple[str, dict]], path: str | Path, title: str = "", tracked: str = "psi"
) -> Path:
    """Desired vs actual on top, the five thrusts below, for one or more runs.

    Parameters
    ----------
    trajectories : list of (label, trajectory)
        ``trajectory`` as returned by :meth:`auvtune.engine.BatchResult.trajectory`.
    path : path of the PNG to write.
    """
    ncol = len(trajectories)
    fig, axes = plt.subplots(2, ncol, figsize=(6.0 * ncol, 6.5), sharex="col", squeeze=False)
    for c, (label, tr) in enumerate(trajectories):
        top, bottom = axes[0, c], axes[1, c]
        top.plot(tr["t"], tr["desired"], "k--", lw=1.5, label="desired")
        top.plot(tr["t"], tr["actual"], "C0", lw=1.2, label="actual")
        top.set_ylabel(UNITS.get(tracked, tracked))
        top.set_title(label)
        top.grid(alpha=0.3)
        top.legend(loc="best", fontsize=8)
        for j in range(5):
            bottom.plot(tr["t"], tr[f"f{j + 1}"], lw=1.0, label=f"f{j + 1}")
        bottom.set_xlabel("time t (s)")
        bottom.set_ylabel("thrust (N)")
        bottom.grid(alpha=0.3)
        bottom.legend(loc="best", fontsize=8, ncol=5)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
