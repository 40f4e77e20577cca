"""Coarse-to-fine refinement: the steps of the levels and the windows around the best cells.

Table 2's diving accuracy of 0.00001 over -40..0 is far beyond a complete grid;
it is reached from a coarse complete grid by refining around its best cells,
each level on the final grid (:class:`~auvtune.search.RefineSpec`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..validation import invalid
from .grid import DIGITS

if TYPE_CHECKING:
    from .config import StudyConfig


def refine_steps(coarse: float, accuracy: float, factor: int) -> list[float]:
    """Steps of the refinement levels, ``coarse`` first, ``accuracy`` last.

    The ratio ``coarse / accuracy`` must be an integer; it is split into
    divisions of at most ``factor`` (the largest divisor <= factor first, e.g.
    1 -> 0.1 -> ... -> 0.00001 for Table 2's diving accuracy), so every
    level's values lie on the final grid.
    """
    R = coarse / accuracy
    Ri = round(R)
    if Ri < 1 or abs(R - Ri) > 1e-9 * max(1.0, R):
        raise invalid(
            "refine.coarse", coarse, f"a multiple of the accuracy {accuracy:g} (ratio {R:.6g})"
        )
    ratios, rem = [], Ri
    while rem > 1:
        d = next((d for d in range(min(factor, rem), 1, -1) if rem % d == 0), None)
        if d is None:  # a prime factor above `factor`: take it in one level
            d = _smallest_prime_factor(rem)
        ratios.append(d)
        rem //= d
    steps, prod = [], Ri
    steps.append(coarse)
    for d in ratios:
        prod //= d
        steps.append(float(np.round(accuracy * prod, DIGITS)) if prod > 1 else accuracy)
    return steps


def _smallest_prime_factor(n: int) -> int:
    """The smallest prime factor of ``n`` >= 2 (``n`` itself when it is prime)."""
    return next((p for p in range(2, math.isqrt(n) + 1) if n % p == 0), n)


def refine_candidates(
    config: StudyConfig,
    centers: list[tuple[tuple, dict]],
    step: float,
    prev: float,
) -> tuple[np.ndarray, dict[str, np.ndarray], int]:
    """The candidates of a refinement level around ``centers`` (params, extras), deduplicated.

    Returns the parameter rows, the extras columns and how many window points
    the zero constraint dropped.
    """
    g = config.grid
    lo, hi = min(g.range), max(g.range)
    w = _halfwidth(config, step, prev)
    offs = step * np.arange(-w, w + 1)
    zero = g.constraint == "zero"
    rows, extra_rows, dropped = [], [], 0
    ex_names = [n for n, _ in config.extra_axes()]
    for params, extras in centers:
        wins = []
        for c in params:
            if zero and c == 0:
                wins.append(np.array([0.0]))
                continue
            v = np.round(np.round((c + offs) / step) * step, DIGITS) + 0.0
            v = v[(v >= lo - 1e-12) & (v <= hi + 1e-12)]
            if zero:
                dropped += int(np.sum(v == 0))
                v = v[v != 0]
            wins.append(v)
        grid = np.stack(np.meshgrid(*wins, indexing="ij"), axis=-1).reshape(-1, len(params))
        if g.enumerate != "product":
            grid = -np.sort(-grid, axis=1) + 0.0  # a set's values largest first, as decoded
            if g.enumerate == "combinations":
                grid = grid[np.all(np.diff(grid, axis=1) != 0, axis=1)]
        rows.append(grid)
        extra_rows.append(
            np.tile([extras[n] for n in ex_names], (len(grid), 1))
            if ex_names
            else np.zeros((len(grid), 0))
        )
    P = np.concatenate(rows) if rows else np.zeros((0, len(config.names)))
    X = np.concatenate(extra_rows) if extra_rows else np.zeros((0, len(ex_names)))
    both = np.concatenate([P, X], axis=1)
    _, first = np.unique(both, axis=0, return_index=True)
    keep = np.sort(first)  # first occurrence order: best centre first, then its window
    P, X = P[keep], X[keep]
    return P, {n: X[:, j] for j, n in enumerate(ex_names)}, dropped


def _halfwidth(config: StudyConfig, step: float, prev: float) -> int:
    """Points of step ``step`` on each side of a centre: ``refine.halfwidth`` steps ``prev``."""
    return int(round(config.refine.halfwidth * prev / step))


def window_bound(config: StudyConfig, step: float, prev: float) -> int:
    """Upper bound of the candidates of one refinement level: ``keep`` full windows.

    The zero of an eigenvalue set stays 0, so it is not a free parameter of the window.
    """
    w = _halfwidth(config, step, prev)
    free = len(config.names) - (1 if config.grid.constraint == "zero" else 0)
    return config.refine.keep * (2 * w + 1) ** free
