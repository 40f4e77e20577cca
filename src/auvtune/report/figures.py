"""Every figure of the report, drawn with :mod:`auvtune.plots`.

The experiments compute; these functions only say what a figure shows (title,
labels, colours) and where it goes.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..plots import plot_pareto, plot_per_scenario, plot_response
from .render import fmt_params

#: Colour and legend text of each candidate the robust section compares.
ROLE_COLOURS = {"paper": "k", "nominal": "0.5", "robust_mean": "C0", "robust_worst": "C2"}
ROLE_LABELS = {
    "paper": "paper's optimum",
    "nominal": "nominal optimum (ideal vehicle)",
    "robust_mean": "robust optimum (mean)",
    "robust_worst": "robust optimum (worst case)",
}


#: The unit of each subsystem's tracking error e, and of its integral.
ERROR_UNITS = {"surge": ("m/s", "m"), "heading": ("rad", "rad s"), "diving": ("m", "m s")}


def error_label(sub: str, reading: str) -> str:
    """An error axis's label with its unit: the bare sum of |e| has e's, the integral e's
    times seconds."""
    unit = ERROR_UNITS[sub][0 if reading.startswith("bare sum") else 1]
    return f"error ({reading}, {unit})"


def draw_figure2(
    runs: list[tuple[str, dict]], heading: list, path: Path, *, limits=None, limits_label=""
) -> Path:
    """Fig. 2: heading response and thrusts for the raw and the smoothed schedule.

    ``limits``: thrust limits to draw for comparison (the runs' thrusters are ideal, so
    ``limits_label`` says they were not applied)."""
    return plot_response(
        runs,
        path,
        title=f"Fig. 2 reproduced: heading SMC {fmt_params(heading)}",
        tracked="psi",
        limits=limits,
        limits_label=limits_label,
    )


def _distinct(cands: dict) -> list[tuple[str, str]]:
    """One marker per distinct parameter set, labelled with every role it has."""
    first: dict = {}
    for n in cands:
        first.setdefault(tuple(cands[n]), []).append(n)
    return [(ns[0], " = ".join(ROLE_LABELS[m] for m in ns)) for ns in first.values()]


def draw_robust_scenarios(
    path: Path,
    sub: str,
    cands: dict,
    err: np.ndarray,
    sat: np.ndarray,
    *,
    reading: str,
    disturbances: list[str],
) -> Path:
    """Error and time in saturation of each compared candidate in each scenario.

    ``cands`` maps a role to its parameters; ``err`` and ``sat`` are (N, S) in
    the order of ``cands``, the scenarios vehicle sample by vehicle sample, each with
    the ``disturbances`` in order.
    """
    block = len(disturbances)
    names = list(cands)
    series = []
    for n, text in _distinct(cands):
        i = names.index(n)
        series.append((f"{text} {fmt_params(cands[n])}", ROLE_COLOURS[n], err[i], sat[i]))
    return plot_per_scenario(
        series,
        path,
        block=block,
        top_label=error_label(sub, reading),
        bottom_label="time in saturation (s)",
        xlabel=f"vehicle sample (its {block} scenarios left to right: {', '.join(disturbances)})",
        title=f"{sub}: the optima across the {err.shape[1]} scenarios (T200 thrusters)",
    )


def draw_robust_pareto(
    path: Path,
    sub: str,
    cands: dict,
    rows: dict,
    *,
    effort: list[float],
    error: list[float],
    pareto: list[dict],
    reading: str,
    scenarios: int,
) -> Path:
    """Every candidate's mean error against its mean thrust effort, the Pareto front, the optima.

    ``effort`` and ``error``: every successful candidate of the study;
    ``pareto``: the front's members (``effort``, ``error``); ``rows``: the
    compared candidates' figures (``effort_mean``, ``error_mean``).
    """
    marked = []
    for n, text in _distinct(cands):
        r = rows[n]
        if math.isfinite(r["error_mean"]):
            label = f"{text} {fmt_params(cands[n])}"
            marked.append((label, ROLE_COLOURS[n], r["effort_mean"], r["error_mean"]))
    return plot_pareto(
        (effort, error, f"every candidate ({len(effort)})"),
        (
            [t["effort"] for t in pareto],
            [t["error"] for t in pareto],
            f"Pareto front ({len(pareto)})",
        ),
        marked,
        path,
        xlabel="thrust effort: integral of f^2 over the thrusters, mean over scenarios (N^2 s)",
        ylabel=f"{error_label(sub, reading)}, mean over scenarios",
        title=f"{sub}: error against thrust effort, {scenarios} scenarios, T200 thrusters",
    )


def draw_robust_response(
    path: Path, sub: str, cands: dict, trajectories: list[dict], scenario: str, limits=None
) -> Path:
    """Time response and applied thrusts of the candidates ``cands`` (role -> parameters);
    ``limits``: the thrusters' (applied)."""
    return plot_response(
        [
            (f"{ROLE_LABELS[n]} {fmt_params(p)}", tr)
            for (n, p), tr in zip(cands.items(), trajectories)
        ],
        path,
        title=f"{sub} in scenario '{scenario}' on T200 thrusters",
        tracked="u" if sub == "surge" else "psi",
        limits=limits,
        limits_label="T200 limits (applied)",
    )
