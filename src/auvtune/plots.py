"""Figures: response and thrust plots in the style of the paper's Fig. 2, per-scenario
markers and error-against-effort (Pareto) plots.

Each function draws one figure from plain arrays and labels, writes it as a PNG
(110 dpi) and returns its path; what the figures say (titles, labels, colours)
is the caller's.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

UNITS = {"u": "surge speed u (m/s)", "psi": "heading psi (rad)", "z_n": "depth z_n (m, down)"}


def _save(fig, path: str | Path) -> Path:
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_response(
    trajectories: list[tuple[str, dict]],
    path: str | Path,
    title: str = "",
    tracked: str = "psi",
    thrusters: tuple[str, ...] | None = None,
) -> Path:
    """Desired vs actual on top, the thrusts below, for one or more runs.

    Parameters
    ----------
    trajectories : list of (label, trajectory)
        ``trajectory`` as returned by :meth:`auvtune.engine.BatchResult.trajectory`.
    path : path of the PNG to write.
    thrusters : the thrust columns to draw; default: each trajectory's own
        (``trajectory["thrusters"]``, the vehicle's thruster names).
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
        names = thrusters or tr["thrusters"]
        for name in names:
            bottom.plot(tr["t"], tr[name], lw=1.0, label=name)
        bottom.set_xlabel("time t (s)")
        bottom.set_ylabel("thrust (N)")
        bottom.grid(alpha=0.3)
        bottom.legend(loc="best", fontsize=8, ncol=min(len(names), 5))
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_per_scenario(
    series: list[tuple[str, str, np.ndarray, np.ndarray]],
    path: str | Path,
    *,
    block: int,
    top_label: str,
    bottom_label: str,
    xlabel: str,
    title: str,
) -> Path:
    """Two quantities of several candidates in each scenario: one marker per (candidate, scenario).

    Parameters
    ----------
    series : list of (label, colour, top, bottom)
        One candidate: ``top`` (drawn on a log scale, with the legend) and
        ``bottom`` (linear), one value per scenario each. The candidates'
        markers are set side by side around each scenario's abscissa.
    block : int
        Scenarios per group; thin vertical lines separate the groups.
    """
    fig, ax = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    S = len(series[0][2])
    x = np.arange(S)
    for j, (label, colour, top, bottom) in enumerate(series):
        off = (j - len(series) / 2) * 0.12
        ax[0].semilogy(x + off, top, "o", color=colour, ms=4, label=label)
        ax[1].plot(x + off, bottom, "o", color=colour, ms=4)
    for d in range(1, S // block):
        for a in ax:
            a.axvline(d * block - 0.5, color="0.85", lw=0.8)
    ax[0].set_ylabel(top_label)
    ax[0].legend(fontsize=8, loc="best")
    ax[0].grid(alpha=0.3, which="both")
    ax[1].set_ylabel(bottom_label)
    ax[1].set_xlabel(xlabel)
    ax[1].grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def plot_pareto(
    cloud: tuple[list[float], list[float], str],
    front: tuple[list[float], list[float], str],
    marked: list[tuple[str, str, float, float]],
    path: str | Path,
    *,
    xlabel: str,
    ylabel: str,
    title: str,
) -> Path:
    """Error against effort on log-log axes: every candidate, the Pareto front, a few marked.

    Parameters
    ----------
    cloud, front : (effort, error, label)
        Every candidate (small grey dots) and the front (a red line through
        its members, in the order given).
    marked : list of (label, colour, effort, error)
        Candidates drawn as stars.
    """
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    ax.loglog(cloud[0], cloud[1], ".", color="0.75", ms=3, label=cloud[2])
    ax.loglog(front[0], front[1], "-o", color="C3", ms=4, lw=1.2, label=front[2])
    for label, colour, effort, error in marked:
        ax.loglog([effort], [error], "*", color=colour, ms=13, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)
