"""The brute-force search of the paper (steps 1-11, Table 2) as a tool.

The paper tunes each controller by trying every set of design parameters on a
grid (step 2: an accuracy and a range; step 5: "all combinations"), simulating
each (steps 7-8), saving every set with its error (step 9) and sorting the
errors ascending (step 11). This module does the same for grids of any size:

* **Grids** (:class:`GridSpec`): an accuracy and a range shared by the design
  parameters, enumerated as ``combinations`` (distinct values, unordered: step
  6 starts from (0, -1, -2)), ``product`` (ordered tuples) or ``multiset``
  (unordered, repeats allowed); or one grid per parameter (product); plus
  extra searched parameters (eta, phi, the smoothing filter's omega_o).
* **Constraint**: the sliding-mode design needs exactly one zero eigenvalue
  (docs/model.md). By default only the sets that have it are
  enumerated, directly (the zero plus a combination of the others), and the
  number left out is reported; ``constraint = "none"`` enumerates everything
  and records the refusals with their reason.
* **Enumeration by index**: a candidate is an integer. Ranking and unranking
  (the combinatorial number system for sets, mixed radix for tuples) turn
  indices into parameters chunk by chunk, so memory does not grow with the
  grid.
* **Pre-flight** (:func:`make_plan`): candidates, estimated time from a short
  calibration run, database size; a grid over the limit is refused with those
  figures and a feasible alternative.
* **Refinement**: coarse-to-fine around the best cells down to the requested
  accuracy (Table 2's diving accuracy of 0.00001 is reachable only this way),
  each level recorded in the same study.
* **Results** go to a :mod:`auvtune.store` (SQLite by default), one
  transaction per chunk; a study resumes where it stopped and several
  processes can share it. Chunks run in-process or on a dask cluster
  (:mod:`auvtune.executors`).

Example
-------
>>> from auvtune import search
>>> cfg = search.default_config("heading", accuracy=10, range=(0, -40))
>>> study = search.run_study(cfg, search.MemoryStore(), progress=None)
>>> study.best().params
(0.0, -30.0, -40.0)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import tomllib
from collections.abc import Callable, Iterator
from importlib import resources
from pathlib import Path

import numpy as np

from ._version import __version__
from . import reference as refmod
from .allocation import allocation_matrix
from .control import DEFAULT_ETA, DEFAULT_PHI, DESIGN_FAILED, DIVERGED, OK, design_pi, design_smc
from .dynamics import FORCE_AXIS
from .engine import Settings, simulate_smc, simulate_surge
from .errors import GridTooLargeError, ValidationError, read_toml
from .simulation import PARAM_NAMES
from .store import (
    ERROR_COLUMN,
    LevelInfo,
    MemoryStore,
    SQLiteStore,
    Store,
    StudyInfo,
    new_owner,
    open_store,
)
from .vehicle import Vehicle, default_vehicle, load_vehicle, vehicle_from_dict

__all__ = [
    "Axis",
    "SetSpace",
    "ProductSpace",
    "CandidateSpace",
    "GridSpec",
    "RefineSpec",
    "ReferenceSpec",
    "StudyConfig",
    "default_config",
    "load_config",
    "make_plan",
    "Plan",
    "run_study",
    "load_study",
    "list_studies",
    "check_study_name",
    "Study",
    "Trial",
    "Evaluator",
    "evaluate_task",
    "MemoryStore",
    "SQLiteStore",
    "format_params",
    "DEFAULT_MAX_CANDIDATES",
    "DEFAULT_CHUNK",
]

MODES = ("combinations", "product", "multiset")
CONSTRAINTS = ("zero", "none")
ERRORS = ("sum", "integral")
EXTRA_PARAMS = ("eta", "phi", "omega_o")
#: Default ceiling of a grid; ``--max-candidates`` changes it. At ~8,000
#: candidates/s on two cores this is about ten minutes of simulation.
DEFAULT_MAX_CANDIDATES = 5_000_000
#: Candidates per chunk: the unit of work, claim and commit.
DEFAULT_CHUNK = 4096
#: Grid values are rounded to this many decimals so that ``lo + k * step`` does
#: not carry float noise into the database (0.1 * 3 = 0.30000000000000004).
_DIGITS = 12
#: Unranking keeps a table of C(c, j) for c < M: refuse beyond this many values.
_MAX_TABLE = 20_000_000
_I64_SAFE = 2**62


# ============================================================================ axes
def _nice_divisors(span: float, step: float) -> list[float]:
    """The round accuracies (1, 2, 2.5, 4, 5 x 10^e) nearest to ``step`` that divide ``span``."""
    e0 = math.floor(math.log10(step))
    cands = sorted(
        {round(m * 10.0**e, _DIGITS) for e in range(e0 - 2, e0 + 3) for m in (1, 2, 2.5, 4, 5)}
    )
    ok = [c for c in cands if abs(span / c - round(span / c)) < 1e-9 * max(1.0, span / c)]
    below = [c for c in ok if c < step]
    above = [c for c in ok if c > step and c <= span]
    return ([below[-1]] if below else []) + ([above[0]] if above else [])


class Axis:
    """The values ``lo, lo +- step, ..., hi`` of one grid axis (Table 2: accuracy and range).

    Values are computed from their index (never stored), so an axis of a
    million values costs nothing until used.

    Parameters
    ----------
    lo, hi : float
        First and last value; the axis runs from ``lo`` towards ``hi`` (Table 2
        writes "0 to 40" and "-0 to -40").
    step : float
        The accuracy, > 0. It must divide ``|hi - lo|``: otherwise nothing is
        run and the error names the nearest accuracies and range that would.
    where : str
        Name used in error messages (``--range``, ``grid.params.h_h1``, ...).
    single : bool
        Allow ``lo == hi`` (a parameter held at one value).
    """

    def __init__(
        self, lo: float, hi: float, step: float, where: str = "range", single: bool = False
    ):
        for nm, v in (("start", lo), ("stop", hi), ("accuracy", step)):
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.floating, np.integer))
                or not math.isfinite(v)
            ):
                raise ValidationError(f"{where}: {nm} = {v!r}: expected a finite number")
        lo, hi, step = float(lo), float(hi), float(step)
        if step <= 0:
            raise ValidationError(f"{where}: accuracy = {step:g}: expected a positive step")
        span = abs(hi - lo)
        if span == 0 and not single:
            raise ValidationError(f"{where} = {lo:g}:{hi:g}: empty range: expected LO != HI")
        steps = span / step
        k = round(steps)
        if abs(steps - k) > 1e-9 * max(1.0, steps):
            lower = math.floor(steps)
            sign = 1.0 if hi >= lo else -1.0
            alt = _nice_divisors(span, step)
            raise ValidationError(
                f"{where}: accuracy = {step:g} does not divide the range {lo:g}..{hi:g} ({steps:.6g} steps): "
                f"nothing was run; expected an accuracy that divides {span:g}"
                + (f" (e.g. {' or '.join(f'{a:.6g}' for a in alt)})" if alt else "")
                + (
                    f" or the range {lo:g}..{round(lo + sign * lower * step, _DIGITS) + 0.0:g}"
                    if lower > 0
                    else ""
                )
            )
        self.lo, self.hi, self.step, self.where = lo, hi, step, where
        self.sign = 1.0 if hi >= lo else -1.0
        self.n = int(k) + 1
        z = -lo / (self.sign * step) if span else (0.0 if lo == 0 else -1.0)
        self.zero = (
            int(round(z)) if (0 <= round(z) < self.n and abs(z - round(z)) < 1e-9) else None
        )

    @property
    def bounds(self) -> tuple[float, float]:
        return (min(self.lo, self.hi), max(self.lo, self.hi))

    def value(self, i) -> np.ndarray:
        """Values at integer indices ``i`` (rounded, -0.0 turned into 0.0)."""
        i = np.asarray(i, np.float64)
        return np.round(self.lo + self.sign * self.step * i, _DIGITS) + 0.0

    def values(self) -> np.ndarray:
        if self.n > 50_000_000:
            raise GridTooLargeError(
                f"{self.where}: {self.n:,} values: expected at most 50,000,000 on one axis"
            )
        return self.value(np.arange(self.n))

    def as_list(self) -> list[float]:
        return [self.lo, self.hi, self.step]

    def __repr__(self) -> str:
        return f"Axis({self.lo:g}..{self.hi:g} step {self.step:g}, {self.n} values)"


# ==================================================================== enumeration
def _comb_table(M: int, k: int) -> np.ndarray:
    """``T[j, c] = C(c, j)`` for ``c < M``, ``j <= k`` (int64; entries past 2^62 capped).

    Built by the hockey-stick identity C(c, j) = sum_{i < c} C(i, j - 1), i.e.
    cumulative sums, exact in integers.
    """
    if M * (k + 1) > _MAX_TABLE:
        raise GridTooLargeError(
            f"unranking over {M:,} values: expected at most {_MAX_TABLE // (k + 1):,}"
        )
    T = np.zeros((k + 1, max(M, 1)), np.int64)
    T[0] = 1
    for j in range(1, k + 1):
        prev = T[j - 1]
        approx = np.concatenate([[0.0], np.cumsum(prev.astype(np.float64))[:-1]])
        with np.errstate(over="ignore"):
            exact = np.concatenate([[0], np.cumsum(prev)[:-1]])
        T[j] = np.where(approx < 2.0**61, exact, _I64_SAFE)
    return T


def unrank_combinations(idx, M: int, k: int, table: np.ndarray | None = None) -> np.ndarray:
    """k-subsets of ``range(M)`` at lexicographic ranks ``idx`` (rows ascending).

    The lexicographic rank of x is ``C(M, k) - 1`` minus the colexicographic
    rank (combinatorial number system) of ``{M - 1 - x_i}``, which the greedy
    digit search of the number system unranks with one ``searchsorted`` per
    position.
    """
    idx = np.asarray(idx, np.int64)
    total = math.comb(M, k)
    if total > _I64_SAFE:
        raise GridTooLargeError(
            f"{total:.3g} combinations: expected at most 2^62 to address by index"
        )
    if idx.size and (idx.min() < 0 or idx.max() >= total):
        raise ValidationError(f"index: expected integers in [0, {total})")
    T = _comb_table(M, k) if table is None else table
    r = np.int64(total - 1) - idx
    out = np.empty((idx.size, k), np.int64)
    for pos, j in enumerate(range(k, 0, -1)):
        c = np.searchsorted(T[j, :M], r, side="right") - 1
        r = r - T[j, c]
        out[:, pos] = (M - 1) - c
    return out


def rank_combinations(x, M: int, k: int, table: np.ndarray | None = None) -> np.ndarray:
    """Inverse of :func:`unrank_combinations` (rows of strictly ascending integers)."""
    x = np.atleast_2d(np.asarray(x, np.int64))
    total = math.comb(M, k)
    T = _comb_table(M, k) if table is None else table
    colex = np.zeros(x.shape[0], np.int64)
    for pos, j in enumerate(range(k, 0, -1)):
        colex += T[j, (M - 1) - x[:, pos]]
    return np.int64(total - 1) - colex


class SetSpace:
    """Unordered sets of ``k`` values from one axis: ``combinations`` or ``multiset``.

    With ``zero=True`` only sets with exactly one zero are enumerated: the zero
    plus a (k-1)-set of the other values, so nothing is generated and thrown
    away. Rows come out in grid order (the axis order from ``lo`` to ``hi``).
    """

    def __init__(self, axis: Axis, k: int, repeats: bool = False, zero: bool = False):
        self.axis, self.k, self.repeats, self.zero = axis, k, repeats, zero
        V = axis.n
        if zero and axis.zero is None:
            raise ValidationError(
                f"{axis.where} = {axis.lo:g}:{axis.hi:g} does not contain 0: the sliding-mode design needs "
                "exactly one zero eigenvalue; expected a range that includes 0 (or constraint none)"
            )
        self.M = V - 1 if zero else V
        self.kk = k - 1 if zero else k
        self.count = self._count(self.M, self.kk)
        self.unconstrained = self._count(V, k)
        self._table = None

    def _count(self, M, k):
        return math.comb(M + k - 1, k) if self.repeats else math.comb(M, k)

    @property
    def n(self) -> int:
        return self.k

    def _inner_M(self):
        return self.M + self.kk - 1 if self.repeats else self.M

    def _tab(self):
        if self._table is None:
            self._table = _comb_table(self._inner_M(), self.kk)
        return self._table

    def unrank(self, idx) -> np.ndarray:
        """Axis indices (N, k) of the candidates at ranks ``idx``."""
        idx = np.asarray(idx, np.int64)
        if self.kk == 0:
            inner = np.zeros((idx.size, 0), np.int64)
        else:
            inner = unrank_combinations(idx, self._inner_M(), self.kk, self._tab())
        if self.repeats:
            inner = inner - np.arange(self.kk)
        if not self.zero:
            return inner
        z = self.axis.zero
        inner = inner + (inner >= z)  # skip the zero's slot among the other values
        return np.sort(
            np.concatenate([np.full((idx.size, 1), z, np.int64), inner], axis=1), axis=1
        )

    def rank(self, ix) -> np.ndarray:
        """Inverse of :meth:`unrank` (rows sorted ascending)."""
        ix = np.atleast_2d(np.asarray(ix, np.int64))
        if self.zero:
            z = self.axis.zero
            if np.any((ix == z).sum(axis=1) != 1):
                raise ValidationError("rank: expected exactly one zero in every row")
            ix = ix[ix != z].reshape(ix.shape[0], self.kk)
            ix = ix - (ix > z)
        if self.repeats:
            ix = ix + np.arange(self.kk)
        if self.kk == 0:
            return np.zeros(ix.shape[0], np.int64)
        return rank_combinations(ix, self._inner_M(), self.kk, self._tab())

    def sample(self, m: int, rng: np.random.Generator) -> np.ndarray:
        """``m`` random candidates (for calibration; needs no unranking table)."""
        if self.count <= _I64_SAFE and self._inner_M() * (self.kk + 1) <= 2_000_000:
            return self.unrank(rng.integers(0, self.count, m))
        rows = []
        while len(rows) < m:
            r = np.sort(rng.integers(0, self.M, self.kk))
            if self.repeats or len(set(r.tolist())) == self.kk:
                rows.append(r)
        inner = np.array(rows, np.int64).reshape(m, self.kk)
        if not self.zero:
            return inner
        z = self.axis.zero
        inner = inner + (inner >= z)
        return np.sort(np.concatenate([np.full((m, 1), z, np.int64), inner], axis=1), axis=1)

    def axis_of(self, j: int) -> Axis:
        return self.axis


class ProductSpace:
    """Ordered tuples, one value per axis (itertools.product order, last axis fastest).

    With ``zero=True`` only tuples with exactly one zero are enumerated, still in
    the lexicographic order of the full product, by a two-state count of the
    completions (zero already used or not).
    """

    def __init__(self, axes: list[Axis], zero: bool = False):
        self.axes, self.zero = list(axes), zero
        self.sizes = [a.n for a in self.axes]
        self.unconstrained = math.prod(self.sizes)
        if not zero:
            self.count = self.unconstrained
            return
        if all(a.zero is None for a in self.axes):
            raise ValidationError(
                f"{self.axes[0].where}: no parameter's range contains 0: the sliding-mode design needs exactly "
                "one zero eigenvalue; expected a range that includes 0 (or constraint none)"
            )
        n = len(self.axes)
        self.hz = [a.zero is not None for a in self.axes]
        self.nz = [a.n - (1 if h else 0) for a, h in zip(self.axes, self.hz)]
        # completions from position j: C1 with the zero already used, C0 still needing it
        self.C1 = [1] * (n + 1)
        self.C0 = [0] * (n + 1)
        for j in range(n - 1, -1, -1):
            self.C1[j] = self.nz[j] * self.C1[j + 1]
            self.C0[j] = (self.C1[j + 1] if self.hz[j] else 0) + self.nz[j] * self.C0[j + 1]
        self.count = self.C0[0]

    @property
    def n(self) -> int:
        return len(self.axes)

    def _check(self, idx):
        if self.count > _I64_SAFE:
            raise GridTooLargeError(
                f"{self.count:.3g} tuples: expected at most 2^62 to address by index"
            )
        if idx.size and (idx.min() < 0 or idx.max() >= self.count):
            raise ValidationError(f"index: expected integers in [0, {self.count})")

    def unrank(self, idx) -> np.ndarray:
        idx = np.asarray(idx, np.int64)
        self._check(idx)
        N, n = idx.size, len(self.axes)
        out = np.empty((N, n), np.int64)
        r = idx.copy()
        if not self.zero:
            for q in range(n - 1, -1, -1):
                out[:, q] = r % self.sizes[q]
                r //= self.sizes[q]
            return out
        used = np.zeros(N, bool)
        for j in range(n):
            c_nz = np.where(used, self.C1[j + 1], self.C0[j + 1]).astype(np.int64)
            safe = np.where(c_nz == 0, 1, c_nz)
            if not self.hz[j]:
                t = r // safe
                r = r - t * c_nz
            else:
                z = self.axes[j].zero
                c_z = np.where(used, 0, self.C1[j + 1]).astype(np.int64)
                A = z * c_nz
                before = r < A
                at = ~before & (r < A + c_z)
                r2 = r - A - c_z
                t = np.where(before, r // safe, np.where(at, z, z + 1 + r2 // safe))
                r = np.where(
                    before, r - (r // safe) * c_nz, np.where(at, r - A, r2 - (r2 // safe) * c_nz)
                )
                used = used | at
            out[:, j] = t
        return out

    def rank(self, ix) -> np.ndarray:
        ix = np.atleast_2d(np.asarray(ix, np.int64))
        N, n = ix.shape
        if not self.zero:
            r = np.zeros(N, np.int64)
            for q in range(n):
                r = r * self.sizes[q] + ix[:, q]
            return r
        r = np.zeros(N, np.int64)
        used = np.zeros(N, bool)
        for j in range(n):
            t = ix[:, j]
            c_nz = np.where(used, self.C1[j + 1], self.C0[j + 1]).astype(np.int64)
            if not self.hz[j]:
                r += t * c_nz
                continue
            z = self.axes[j].zero
            c_z = np.where(used, 0, self.C1[j + 1]).astype(np.int64)
            past = t > z
            r += (t - past) * c_nz + past * c_z
            used = used | (t == z)
        return r

    def sample(self, m: int, rng: np.random.Generator) -> np.ndarray:
        if self.count <= _I64_SAFE:
            return self.unrank(rng.integers(0, self.count, m))
        out = np.stack([rng.integers(0, a.n, m) for a in self.axes], axis=1)
        if self.zero:  # put exactly one zero where an axis has one
            cand = [j for j, h in enumerate(self.hz) if h]
            for i in range(m):
                p = cand[rng.integers(len(cand))]
                for j, a in enumerate(self.axes):
                    if j == p:
                        out[i, j] = a.zero
                    elif a.zero is not None and out[i, j] == a.zero:
                        out[i, j] = (a.zero + 1) % a.n
        return out

    def axis_of(self, j: int) -> Axis:
        return self.axes[j]


class CandidateSpace:
    """Every candidate of a grid level: the design space times the extra searched axes.

    Candidate ``i`` is design set ``i // E`` with extras combination ``i % E``
    (E = number of extras combinations, mixed radix, last fastest).
    """

    def __init__(self, design, extras: list[tuple[str, Axis]]):
        self.design, self.extras = design, list(extras)
        self.E = math.prod(a.n for _, a in self.extras)
        self.count = design.count * self.E
        self.unconstrained = design.unconstrained * self.E

    def decode(self, idx) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Parameter values (N, n) and the extras' values of candidates ``idx``."""
        idx = np.asarray(idx, np.int64)
        d, e = np.divmod(idx, self.E)
        ix = self.design.unrank(d)
        params = (
            np.column_stack([self.design.axis_of(j).value(ix[:, j]) for j in range(self.design.n)])
            if self.design.n
            else np.zeros((idx.size, 0))
        )
        extras = {}
        for name, axis in reversed(self.extras):
            e, digit = np.divmod(e, axis.n)
            extras[name] = axis.value(digit)
        return params, extras

    def sample(self, m: int, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        ix = self.design.sample(m, rng)
        params = np.column_stack(
            [self.design.axis_of(j).value(ix[:, j]) for j in range(self.design.n)]
        )
        extras = {name: axis.value(rng.integers(0, axis.n, m)) for name, axis in self.extras}
        return params, extras


class ExplicitSpace:
    """A refinement level: its (bounded) candidate rows, materialised."""

    def __init__(self, params: np.ndarray, extras: dict[str, np.ndarray]):
        self.params, self.extras_values = params, extras
        self.count = len(params)

    def decode(self, idx):
        idx = np.asarray(idx, np.int64)
        return self.params[idx], {k: v[idx] for k, v in self.extras_values.items()}


# ===================================================================== configuration
@dataclasses.dataclass(frozen=True)
class GridSpec:
    """Step 2 of the paper: the accuracy and range of the design parameters, and how to enumerate them.

    Attributes
    ----------
    accuracy : float
        The step (Table 2's "accuracy").
    range : (float, float)
        First and last value (``(0, -40)`` for Table 2's "-0 to -40").
    enumerate : {"combinations", "product", "multiset"}
    constraint : {"zero", "none"}
        ``zero``: only eigenvalue sets with exactly one zero (sliding mode);
        ``none``: everything, refusals recorded with their reason.
    params : dict
        Per-parameter grids ``name -> (start, stop, step)``; parameters not
        listed use ``range`` and ``accuracy``. Implies ``product``.
    search : dict
        Extra searched parameters ``eta``, ``phi``, ``omega_o`` -> (start, stop, step).
    """

    accuracy: float
    range: tuple[float, float]
    enumerate: str = "combinations"
    constraint: str = "zero"
    params: dict = dataclasses.field(default_factory=dict)
    search: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "range": list(self.range),
            "enumerate": self.enumerate,
            "constraint": self.constraint,
            "params": {k: list(v) for k, v in self.params.items()},
            "search": {k: list(v) for k, v in self.search.items()},
        }


@dataclasses.dataclass(frozen=True)
class RefineSpec:
    """Coarse-to-fine refinement.

    Level 0 is the complete grid at ``coarse``; each further level divides the
    step by at most ``factor`` and searches, around each of the ``keep`` best
    distinct candidates of the level before, every grid point within
    ``halfwidth`` of the previous step in each free parameter (the zero of an
    eigenvalue set stays 0; searched extras keep the centre's values), until
    the step is the grid's accuracy. When the best candidate of a level is not
    the one it was centred on, the optimum may lie beyond the window (a valley
    running across cells): the same step is searched again around the new best
    cells, at most ``moves`` times, before the step is divided again.
    ``verify`` also runs the complete grid at the final accuracy when it fits
    the candidate limit, and reports the gap.
    """

    coarse: float
    factor: int = 10
    keep: int = 3
    halfwidth: float = 1.0
    moves: int = 3
    verify: bool = False

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ReferenceSpec:
    """Step 3: the reference the candidates track (Table 2's schedule by default)."""

    signal: str = "schedule"
    smooth: bool = False
    omega_o: float = 2.0
    zeta_o: float = 1.0
    duration: float | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_TOP_KEYS = {
    "subsystem",
    "description",
    "vehicle",
    "grid",
    "refine",
    "reference",
    "objective",
    "controller",
    "engine",
    "table2",
    "auvtune_version",
    "robust",
}  # scenarios and the robust statistic (auvtune.scenarios.RobustSpec)
_SECTION_KEYS = {
    "grid": {"accuracy", "range", "enumerate", "constraint", "params", "search"},
    "refine": {"coarse", "factor", "keep", "halfwidth", "moves", "verify"},
    "reference": {"signal", "smooth", "omega_o", "zeta_o", "duration"},
    "objective": {"error"},
    "controller": {"eta", "phi"},
    "engine": {"dt", "substeps", "method", "bound", "epsilon", "desired"},
    "table2": {"error", "params", "accuracy", "range"},
}


def _num(where, v, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValidationError(f"{where} = {v!r}: expected a finite number")
    if positive and v <= 0:
        raise ValidationError(f"{where} = {v!r}: expected a positive number")
    if nonneg and v < 0:
        raise ValidationError(f"{where} = {v!r}: expected a number >= 0")
    return float(v)


def _triple(where, v):
    if not (isinstance(v, (list, tuple)) and len(v) == 3):
        raise ValidationError(f"{where} = {v!r}: expected [start, stop, step]")
    return tuple(_num(f"{where}[{i}]", x) for i, x in enumerate(v))


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Everything that defines a study; recorded in full in the database.

    Build one with :func:`default_config` (Table 2's rows), :func:`load_config`
    (a TOML study file) or :meth:`from_dict`; change it with :meth:`replace`.
    Two configurations with the same :meth:`identity` produce the same trials.
    """

    subsystem: str
    grid: GridSpec
    reference: ReferenceSpec = ReferenceSpec()
    error: str = "sum"
    eta: float = DEFAULT_ETA
    phi: float = DEFAULT_PHI
    settings: Settings = Settings()
    vehicle: Vehicle = dataclasses.field(default_factory=default_vehicle)
    refine: RefineSpec | None = None
    table2: dict | None = None
    description: str = ""
    # evaluate every candidate over a scenario set (auvtune.scenarios.RobustSpec); None: nominal only
    robust: object | None = None

    def __post_init__(self):
        self.validate()

    # -- validation ------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return PARAM_NAMES[self.subsystem]

    def validate(self) -> None:
        """Check every field; raise :class:`ValidationError` naming the first bad one."""
        sub = self.subsystem
        if sub not in PARAM_NAMES:
            raise ValidationError(f"subsystem = {sub!r}: expected surge, heading or diving")
        g = self.grid
        if g.enumerate not in MODES:
            raise ValidationError(
                f"grid.enumerate = {g.enumerate!r}: expected one of {', '.join(MODES)}"
            )
        if g.constraint not in CONSTRAINTS:
            raise ValidationError(f"grid.constraint = {g.constraint!r}: expected zero or none")
        if sub == "surge" and g.constraint == "zero":
            raise ValidationError(
                "grid.constraint = 'zero' for surge: expected none (the PI design has no "
                "eigenvalue constraint)"
            )
        for name in g.params:
            if name not in self.names:
                raise ValidationError(
                    f"grid.params.{name}: unknown parameter of {sub}: expected one of "
                    f"{', '.join(self.names)} (extra searched parameters go in grid.search)"
                )
        allowed = EXTRA_PARAMS if sub != "surge" else ("omega_o",)
        for name in g.search:
            if name not in allowed:
                raise ValidationError(
                    f"grid.search.{name}: unknown searched parameter of {sub}: expected one of "
                    f"{', '.join(allowed)} (design parameters: {', '.join(self.names)})"
                )
        if "omega_o" in g.search and not self.reference.smooth:
            raise ValidationError(
                "grid.search.omega_o: the smoothing filter is off: expected --smooth "
                "(reference.smooth = true) to search omega_o"
            )
        if g.params and g.enumerate != "product":
            raise ValidationError(
                f"grid.enumerate = {g.enumerate!r} with per-parameter grids "
                f"({', '.join(g.params)}): expected product"
            )
        if self.error not in ERRORS:
            raise ValidationError(f"error = {self.error!r}: expected sum or integral")
        _num("eta", self.eta, nonneg=True)
        _num("phi", self.phi, positive=True)
        r = self.reference
        if r.signal not in refmod.SIGNALS:
            raise ValidationError(
                f"reference.signal = {r.signal!r}: expected one of {', '.join(refmod.SIGNALS)}"
            )
        _num("reference.omega_o", r.omega_o, positive=True)
        _num("reference.zeta_o", r.zeta_o, positive=True)
        if r.duration is not None:
            _num("reference.duration", r.duration, positive=True)
        self.space()  # validates every range and the constraint (nothing is enumerated)
        if self.robust is not None:
            from .scenarios import RobustSpec

            if not isinstance(self.robust, RobustSpec):
                raise ValidationError(
                    f"robust = {self.robust!r}: expected an auvtune.scenarios.RobustSpec"
                )
        if self.refine is not None:
            rf = self.refine
            if g.params:
                raise ValidationError(
                    "refine with per-parameter grids: expected one shared range "
                    "(refinement works on --accuracy and --range)"
                )
            _num("refine.coarse", rf.coarse, positive=True)
            if not (
                isinstance(rf.factor, int) and not isinstance(rf.factor, bool) and rf.factor >= 2
            ):
                raise ValidationError(f"refine.factor = {rf.factor!r}: expected an integer >= 2")
            if not (isinstance(rf.keep, int) and not isinstance(rf.keep, bool) and rf.keep >= 1):
                raise ValidationError(f"refine.keep = {rf.keep!r}: expected an integer >= 1")
            _num("refine.halfwidth", rf.halfwidth, positive=True)
            if not (
                isinstance(rf.moves, int) and not isinstance(rf.moves, bool) and rf.moves >= 0
            ):
                raise ValidationError(f"refine.moves = {rf.moves!r}: expected an integer >= 0")
            if rf.coarse > g.accuracy:
                Axis(g.range[0], g.range[1], rf.coarse, "refine.coarse")
                refine_steps(rf.coarse, g.accuracy, rf.factor)

    def axes(self, accuracy: float | None = None) -> list[Axis]:
        """One axis per design parameter (shared range or per-parameter grid)."""
        g = self.grid
        acc = g.accuracy if accuracy is None else accuracy
        shared = Axis(g.range[0], g.range[1], acc, "--range/--accuracy")
        out = []
        for name in self.names:
            if name in g.params:
                lo, hi, st = g.params[name]
                out.append(Axis(lo, hi, st, f"--grid {name}", single=True))
            else:
                out.append(shared)
        return out

    def extra_axes(self) -> list[tuple[str, Axis]]:
        return [
            (name, Axis(*self.grid.search[name], f"--grid {name}", single=True))
            for name in EXTRA_PARAMS
            if name in self.grid.search
        ]

    def space(self, accuracy: float | None = None) -> CandidateSpace:
        """The complete candidate space at ``accuracy`` (default: the grid's)."""
        g = self.grid
        axes = self.axes(accuracy)
        zero = g.constraint == "zero"
        n = len(self.names)
        if g.params or g.enumerate == "product":
            design = ProductSpace(axes, zero=zero)
        else:
            design = SetSpace(axes[0], n, repeats=g.enumerate == "multiset", zero=zero)
        return CandidateSpace(design, self.extra_axes())

    @property
    def refining(self) -> bool:
        return self.refine is not None and self.refine.coarse > self.grid.accuracy * (1 + 1e-12)

    # -- (de)serialisation -----------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-able form; what the database records."""
        return {
            "subsystem": self.subsystem,
            "description": self.description,
            "grid": self.grid.to_dict(),
            "refine": None if self.refine is None else self.refine.to_dict(),
            "reference": self.reference.to_dict(),
            "objective": {"error": self.error},
            "controller": {"eta": self.eta, "phi": self.phi} if self.subsystem != "surge" else {},
            "engine": self.settings.as_dict(),
            "vehicle": {"name": self.vehicle.name, "toml": self.vehicle.to_toml()},
            "allocation": allocation_matrix(self.vehicle)[:, FORCE_AXIS[self.subsystem]].tolist(),
            "table2": self.table2,
            "auvtune_version": __version__,
        } | self._robust_dict()

    def _robust_dict(self) -> dict:
        """The scenario set (definition and what it drew), only for robust studies (identities
        of nominal studies are unchanged)."""
        if self.robust is None:
            return {}
        return {
            "robust": {
                **self.robust.to_dict(),
                "scenario_table": self.robust.scenarios.table(self.vehicle),
            }
        }

    def identity(self) -> str:
        """Hash of everything that changes the trials (not the description or Table 2 notes)."""
        d = self.to_dict()
        for k in ("description", "table2"):
            d.pop(k)
        return hashlib.sha256(
            json.dumps(d, sort_keys=True, separators=(",", ":")).encode()
        ).hexdigest()

    def default_name(self) -> str:
        """Study name used when none is given: subsystem and a short identity."""
        return f"{self.subsystem}-{self.identity()[:8]}"

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>", base: Path | None = None) -> StudyConfig:
        """Build from the TOML/JSON structure (a study file or a database record)."""
        if not isinstance(d, dict):
            raise ValidationError(f"{source}: top level = {type(d).__name__}: expected a table")
        for k in d:
            if k not in _TOP_KEYS and k != "allocation":
                raise ValidationError(
                    f"{source}: unknown key '{k}': expected one of {', '.join(sorted(_TOP_KEYS))}"
                )
        for sec, keys in _SECTION_KEYS.items():
            val = d.get(sec)
            if val is None:
                continue
            if not isinstance(val, dict):
                raise ValidationError(f"{source}: {sec} = {val!r}: expected a table [{sec}]")
            for k in val:
                if k not in keys:
                    raise ValidationError(
                        f"{source}: unknown key '{sec}.{k}': expected one of {', '.join(sorted(keys))}"
                    )
        sub = d.get("subsystem")
        if sub not in PARAM_NAMES:
            raise ValidationError(
                f"{source}: subsystem = {sub!r}: expected surge, heading or diving"
            )
        gd = d.get("grid") or {}
        if "accuracy" not in gd or "range" not in gd:
            raise ValidationError(
                f"{source}: grid = {gd!r}: expected grid.accuracy and grid.range"
            )
        rng = gd["range"]
        if not (isinstance(rng, (list, tuple)) and len(rng) == 2):
            raise ValidationError(f"{source}: grid.range = {rng!r}: expected [LO, HI]")
        for key in ("params", "search"):
            if not isinstance(gd.get(key, {}), dict):
                raise ValidationError(f"{source}: grid.{key} = {gd.get(key)!r}: expected a table")
        grid = GridSpec(
            accuracy=_num(f"{source}: grid.accuracy", gd["accuracy"]),
            range=(
                _num(f"{source}: grid.range[0]", rng[0]),
                _num(f"{source}: grid.range[1]", rng[1]),
            ),
            enumerate=gd.get("enumerate", "product" if sub == "surge" else "combinations"),
            constraint=gd.get("constraint", "none" if sub == "surge" else "zero"),
            params={
                k: _triple(f"{source}: grid.params.{k}", v)
                for k, v in gd.get("params", {}).items()
            },
            search={
                k: _triple(f"{source}: grid.search.{k}", v)
                for k, v in gd.get("search", {}).items()
            },
        )
        rf = d.get("refine")
        refine = None if not rf else RefineSpec(**rf)
        reference = ReferenceSpec(**(d.get("reference") or {}))
        obj = d.get("objective") or {}
        ctl = d.get("controller") or {}
        eng = d.get("engine") or {}
        try:
            settings = Settings(**eng)
        except TypeError as exc:
            raise ValidationError(f"{source}: engine: {exc}") from None
        veh = d.get("vehicle")
        if veh is None:
            vehicle = default_vehicle()
        elif isinstance(veh, str):
            p = Path(veh)
            if base is not None and not p.is_absolute():
                p = base / p
            vehicle = load_vehicle(p)
        elif isinstance(veh, dict) and "toml" in veh:
            vehicle = vehicle_from_dict(tomllib.loads(veh["toml"]), source=f"{source}: vehicle")
        else:
            raise ValidationError(f"{source}: vehicle = {veh!r}: expected a vehicle file path")
        robust = None
        if d.get("robust") is not None:
            from .scenarios import RobustSpec

            rb = (
                {k: v for k, v in d["robust"].items() if k != "scenario_table"}
                if isinstance(d["robust"], dict)
                else d["robust"]
            )
            robust = RobustSpec.from_dict(rb, source=f"{source}: robust", base=base)
        return cls(
            robust=robust,
            subsystem=sub,
            grid=grid,
            reference=reference,
            error=obj.get("error", "sum"),
            eta=ctl.get("eta", DEFAULT_ETA),
            phi=ctl.get("phi", DEFAULT_PHI),
            settings=settings,
            vehicle=vehicle,
            refine=refine,
            table2=d.get("table2"),
            description=d.get("description", ""),
        )

    def replace(self, **kw) -> StudyConfig:
        """A validated copy with some fields changed (dataclass fields, or the shortcuts of :func:`default_config`)."""
        return _override(self, **kw)


def load_config(path: str | Path) -> StudyConfig:
    """Load and validate a TOML study file (format: ``src/auvtune/data/studies/*.toml``)."""
    p = Path(path)
    data = read_toml(p, "study file")
    return StudyConfig.from_dict(data, source=str(p), base=p.parent)


def default_config(subsystem: str, **overrides) -> StudyConfig:
    """Table 2's row for ``subsystem`` (``data/studies/<subsystem>.toml``), with overrides.

    Overrides: any :class:`StudyConfig` field, or the shortcuts ``accuracy``,
    ``range``, ``enumerate``, ``constraint``, ``params``, ``search``,
    ``signal``, ``smooth``, ``omega_o``, ``duration``, ``dt``, ``desired``,
    ``refine`` (a coarse accuracy, a :class:`RefineSpec` or ``None``/``False``
    to switch it off), ``keep``, ``verify``.

    Examples
    --------
    >>> cfg = default_config("heading", error="integral", smooth=False)
    >>> cfg.grid.accuracy, cfg.grid.range
    (1.0, (0.0, -40.0))
    """
    if subsystem not in PARAM_NAMES:
        raise ValidationError(f"subsystem = {subsystem!r}: expected surge, heading or diving")
    text = (
        resources.files("auvtune.data")
        .joinpath("studies")
        .joinpath(f"{subsystem}.toml")
        .read_text()
    )
    cfg = StudyConfig.from_dict(tomllib.loads(text), source=f"studies/{subsystem}.toml")
    return _override(cfg, **overrides) if overrides else cfg


def _override(cfg: StudyConfig, **kw) -> StudyConfig:
    g = cfg.grid
    grid_kw = {}
    for k in ("accuracy", "enumerate", "constraint", "params", "search"):
        if k in kw and kw[k] is not None:
            grid_kw[k] = kw.pop(k)
        else:
            kw.pop(k, None)
    if kw.get("range") is not None:
        grid_kw["range"] = tuple(kw.pop("range"))
    kw.pop("range", None)
    if "accuracy" in grid_kw:
        grid_kw["accuracy"] = _num("--accuracy", grid_kw["accuracy"])
        if grid_kw["accuracy"] <= 0:
            raise ValidationError(
                f"--accuracy = {grid_kw['accuracy']:g}: expected a positive step"
            )
    if "params" in grid_kw and grid_kw["params"] and "enumerate" not in grid_kw:
        grid_kw["enumerate"] = "product"
    if "params" in grid_kw:
        grid_kw["params"] = {**g.params, **grid_kw["params"]}
    if "search" in grid_kw:
        grid_kw["search"] = {**g.search, **grid_kw["search"]}
    new = {}
    if grid_kw:
        new["grid"] = dataclasses.replace(g, **grid_kw)
    ref_kw = {
        k: kw.pop(k) for k in ("signal", "smooth", "omega_o", "zeta_o", "duration") if k in kw
    }
    ref_kw = {k: v for k, v in ref_kw.items() if v is not None}
    if ref_kw:
        new["reference"] = dataclasses.replace(cfg.reference, **ref_kw)
    set_kw = {
        k: kw.pop(k)
        for k in ("dt", "substeps", "method", "bound", "epsilon", "desired")
        if k in kw
    }
    set_kw = {k: v for k, v in set_kw.items() if v is not None}
    if set_kw:
        new["settings"] = dataclasses.replace(cfg.settings, **set_kw)
    refine = cfg.refine
    if "refine" in kw:
        r = kw.pop("refine")
        if r is None or r is False:
            refine = None
        elif isinstance(r, RefineSpec):
            refine = r
        else:
            refine = (
                dataclasses.replace(refine, coarse=_num("--refine", r))
                if refine
                else RefineSpec(coarse=_num("--refine", r))
            )
    for k in ("keep", "verify", "factor", "halfwidth", "moves"):
        if kw.get(k) is not None:
            if refine is None:
                raise ValidationError(
                    f"--{k} = {kw[k]!r}: only with refinement: expected --refine COARSE"
                )
            refine = dataclasses.replace(refine, **{k: kw.pop(k)})
        kw.pop(k, None)
    new["refine"] = refine
    if kw.get("vehicle") is not None and not isinstance(kw["vehicle"], Vehicle):
        kw["vehicle"] = load_vehicle(kw["vehicle"])
    for k, v in kw.items():
        if v is None:
            continue
        if k not in {f.name for f in dataclasses.fields(StudyConfig)}:
            raise ValidationError(
                f"{k} = {v!r}: unknown study setting: expected one of "
                + ", ".join(f.name for f in dataclasses.fields(StudyConfig))
            )
        new[k] = v
    out = dataclasses.replace(cfg, **new)
    # Table 2's figures belong only to Table 2's reference and range
    if out.table2 and (
        out.reference.signal != "schedule"
        or out.reference.duration not in (None, 30.0)
        or tuple(out.grid.range) != tuple(out.table2.get("range", out.grid.range))
    ):
        out = dataclasses.replace(out, table2=None)
    return out


# ======================================================================= evaluation
class Evaluator:
    """Designs and simulates candidates of a study (steps 7-8), one chunk at a time.

    Built from a :class:`StudyConfig`; holds the vehicle and the reference(s)
    (one per searched omega_o). Calling it returns the trial columns of
    :data:`auvtune.store.TRIAL_COLUMNS` and the seconds spent designing and
    simulating.
    """

    def __init__(self, config: StudyConfig):
        self.config = config
        self.vehicle = config.vehicle
        self.sub = config.subsystem
        self.settings = config.settings
        self._refs: dict[float, int] = {}
        self.refs: list[refmod.Reference] = []
        for name, ax in config.extra_axes():
            if name == "omega_o":
                for w in ax.values():
                    self._ref(float(w))
        self._ref(float(config.reference.omega_o))

    def _ref(self, omega_o: float) -> int:
        key = round(omega_o, _DIGITS)
        if key not in self._refs:
            r = self.config.reference
            self.refs.append(
                refmod.make(
                    r.signal,
                    self.sub,
                    dt=self.settings.dt,
                    duration=r.duration,
                    smooth=r.smooth,
                    omega_o=omega_o,
                    zeta_o=r.zeta_o,
                )
            )
            self._refs[key] = len(self.refs) - 1
        return self._refs[key]

    def candidate_inputs(self, extras: dict, N: int):
        """Per candidate: reference index, omega_o (NaN when raw), eta and phi (NaN for surge).

        From the searched extras where the grid has them, else the study's values.
        """
        cfg = self.config
        omega = extras.get("omega_o")
        if omega is None:
            ref_idx = np.full(N, self._ref(cfg.reference.omega_o), np.int64)
            omega = np.full(N, cfg.reference.omega_o if cfg.reference.smooth else np.nan)
        else:
            ref_idx = np.array([self._ref(float(w)) for w in omega], np.int64)
        if self.sub == "surge":
            eta = phi = np.full(N, np.nan)
        else:
            eta = np.asarray(extras.get("eta", np.full(N, cfg.eta)), np.float64)
            phi = np.asarray(extras.get("phi", np.full(N, cfg.phi)), np.float64)
        return ref_idx, omega, eta, phi

    def __call__(self, params: np.ndarray, extras: dict) -> tuple[dict, dict]:
        cfg = self.config
        if cfg.robust is not None:  # every candidate over the scenario set
            from .scenarios import evaluate_robust

            return evaluate_robust(self, params, extras)
        params = np.asarray(params, np.float64)
        N = params.shape[0]
        t0 = time.perf_counter()
        ref_idx, omega, eta, phi = self.candidate_inputs(extras, N)
        reason = [None] * N
        if self.sub == "surge":
            design = design_pi(self.vehicle, params[:, 0], params[:, 1])
            t1 = time.perf_counter()
            res = simulate_surge(self.vehicle, design, self.refs, ref_idx, settings=self.settings)
        else:
            design = design_smc(self.vehicle, self.sub, params)
            t1 = time.perf_counter()
            res = simulate_smc(
                self.vehicle, design, self.refs, ref_idx, eta=eta, phi=phi, settings=self.settings
            )
            for i in np.flatnonzero(design.status == DESIGN_FAILED):
                reason[i] = "design failed: " + design.reason(int(i))
        t2 = time.perf_counter()
        st = np.asarray(res.status)
        for i in np.flatnonzero(st == DIVERGED):
            reason[i] = (
                f"diverged at t = {(int(res.steps_run[i]) - 1) * self.settings.dt:.2f} s "
                f"(a state left |x| <= {self.settings.bound:g} or became non-finite)"
            )
        ok = st == OK
        nan = np.full(N, np.nan)

        def okonly(a):
            return np.where(ok, a, np.nan)

        cols = {f"p{j + 1}": (params[:, j] if j < params.shape[1] else nan) for j in range(4)}
        cols.update(
            eta=eta,
            phi=phi,
            omega_o=np.asarray(omega, np.float64),
            sae=okonly(res.sae),
            iae=okonly(res.iae),
            responsiveness=okonly(res.responsiveness),
            normalised_responsiveness=okonly(res.normalised_responsiveness),
            excluded_samples=okonly(np.asarray(res.excluded_samples, np.float64)),
            status=st.astype(np.int8),
            reason=reason,
            thrust_peak=okonly(res.thrust_peak.max(axis=1)),
            thrust_tv=okonly(res.thrust_tv.sum(axis=1)),
            thrust_int_sq=okonly(res.thrust_integral_sq.sum(axis=1)),
        )
        return cols, {"design": t1 - t0, "simulate": t2 - t1}


_EVALUATORS: dict[str, Evaluator] = {}


def evaluate_task(
    config: dict, identity: str, params: np.ndarray, extras: dict
) -> tuple[dict, dict]:
    """Evaluate one chunk from a configuration dict: the function executors (dask) run remotely.

    The :class:`Evaluator` is cached per study identity, so a worker builds the
    references once per study, not once per chunk.
    """
    ev = _EVALUATORS.get(identity)
    if ev is None:
        if len(_EVALUATORS) > 8:
            _EVALUATORS.clear()
        ev = _EVALUATORS[identity] = Evaluator(StudyConfig.from_dict(config, source="study"))
    return ev(params, extras)


# ======================================================================= refinement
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
        raise ValidationError(
            f"refine.coarse = {coarse:g}: expected a multiple of the accuracy {accuracy:g} "
            f"(ratio {R:.6g})"
        )
    ratios, rem = [], Ri
    while rem > 1:
        d = next((d for d in range(min(factor, rem), 1, -1) if rem % d == 0), None)
        if d is None:  # a prime factor above `factor`: take it in one level
            d = next(p for p in range(2, rem + 1) if rem % p == 0)
        ratios.append(d)
        rem //= d
    steps, prod = [], Ri
    steps.append(coarse)
    for d in ratios:
        prod //= d
        steps.append(float(np.round(accuracy * prod, _DIGITS)) if prod > 1 else accuracy)
    return steps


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
    w = int(round(config.refine.halfwidth * prev / step))
    offs = step * np.arange(-w, w + 1)
    zero = g.constraint == "zero"
    sign = -1.0 if g.range[1] < g.range[0] else 1.0
    rows, extra_rows, dropped = [], [], 0
    ex_names = [n for n, _ in config.extra_axes()]
    for params, extras in centers:
        wins = []
        for c in params:
            if zero and c == 0:
                wins.append(np.array([0.0]))
                continue
            v = np.round(np.round((c + offs) / step) * step, _DIGITS) + 0.0
            v = v[(v >= lo - 1e-12) & (v <= hi + 1e-12)]
            if zero:
                dropped += int(np.sum(v == 0))
                v = v[v != 0]
            wins.append(v)
        grid = np.stack(np.meshgrid(*wins, indexing="ij"), axis=-1).reshape(-1, len(params))
        if g.enumerate != "product":
            grid = np.sort(grid * sign, axis=1) * sign + 0.0  # grid order: from lo towards hi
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


def _window_bound(config: StudyConfig, step: float, prev: float) -> int:
    w = int(round(config.refine.halfwidth * prev / step))
    free = len(config.names) - (1 if config.grid.constraint == "zero" else 0)
    return config.refine.keep * (2 * w + 1) ** free


# ========================================================================= pre-flight
@dataclasses.dataclass
class LevelPlan:
    level: int
    kind: str
    accuracy: float
    count: int  # exact for a grid level, an upper bound for a refinement step (with its moves)
    exact: bool
    excluded: int = 0
    unconstrained: int = 0
    prev: float | None = None  # the step refined from (refinement steps)
    step: int = 0  # position in the plan (a step's levels share it)
    centres_from: tuple = ()  # levels whose best cells a refinement level is centred on
    exclude_from: tuple = ()  # levels whose candidates it does not repeat
    window: int = 0  # upper bound of one refinement level at this step


@dataclasses.dataclass
class Plan:
    """Pre-flight figures of a study.

    Attributes
    ----------
    levels : list of LevelPlan
    candidates : int
        Candidates to evaluate (refinement levels counted at their upper bound).
    excluded : int
        Sets of the grid left out by the constraint.
    rate : float
        Calibrated candidates per second (design + simulation + storage).
    seconds : float
        Estimated time.
    db_bytes : float
        Estimated database growth.
    notes : list of str
        What the plan decided (refinement path, verification skipped, ...).
    """

    config: StudyConfig
    levels: list[LevelPlan]
    candidates: int
    excluded: int
    unconstrained: int
    rate: float
    seconds: float
    db_bytes: float
    max_candidates: int
    notes: list[str]
    stage_rates: dict

    def as_dict(self) -> dict:
        return {
            "candidates": self.candidates,
            "excluded": self.excluded,
            "unconstrained": self.unconstrained,
            "rate": self.rate,
            "seconds": self.seconds,
            "db_bytes": self.db_bytes,
            "max_candidates": self.max_candidates,
            "notes": self.notes,
            "levels": [dataclasses.asdict(lv) for lv in self.levels],
        }

    def lines(self) -> list[str]:
        """The pre-flight report, one line each."""
        c = self.config
        g = c.grid
        out = [f"{c.subsystem}: {describe_grid(c)}"]
        lv0 = self.levels[0]
        if g.constraint == "zero":
            out.append(
                f"constraint exactly one zero eigenvalue: {lv0.count:,} of {lv0.unconstrained:,} sets "
                f"meet it ({lv0.excluded:,} left out)"
            )
        for lv in self.levels:
            if lv.exact:
                out.append(
                    f"{'grid' if lv.kind == 'grid' else lv.kind} at accuracy {lv.accuracy:g}: "
                    f"{lv.count:,} candidates"
                )
            else:
                out.append(
                    f"refinement step to accuracy {lv.accuracy:g}: at most {lv.count:,} candidates "
                    f"({lv.window:,} per level, with re-centring)"
                )
        bound = "" if all(lv.exact for lv in self.levels) else "at most "
        out.append(
            f"estimated {bound}{human_seconds(self.seconds)} at {self.rate:,.0f} candidates/s (calibrated), "
            f"database {bound or '~'}{human_bytes(self.db_bytes)}"
        )
        out += self.notes
        return out


def describe_grid(c: StudyConfig) -> str:
    g = c.grid
    parts = []
    if g.params:
        for name, ax in zip(c.names, c.axes()):
            parts.append(f"{name} {ax.lo:g}..{ax.hi:g} step {ax.step:g}")
        text = "product of " + ", ".join(parts)
    else:
        what = {
            "combinations": "distinct values",
            "multiset": "values, repeats allowed",
            "product": "values, ordered",
        }[g.enumerate]
        text = (
            f"{g.enumerate}: {len(c.names)} {what} from accuracy {g.accuracy:g} over "
            f"{g.range[0]:g}..{g.range[1]:g}"
        )
    for name, ax in c.extra_axes():
        text += f"; {name} {ax.lo:g}..{ax.hi:g} step {ax.step:g}"
    return text


def human_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "unknown"
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    if s < 2 * 86400:
        return f"{s / 3600:.1f} h"
    if s < 2 * 365.25 * 86400:
        return f"{s / 86400:.1f} days"
    return f"{s / (365.25 * 86400):.3g} years"


def human_bytes(b: float) -> str:
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b:.0f} B"


def _calibrate(config: StudyConfig, space: CandidateSpace, m: int = 512) -> dict:
    """Time design, simulation and storage on a random sample of the grid."""
    rng = np.random.default_rng(12345)
    ev = Evaluator(config)
    m = int(min(m, max(space.count, 1)))
    params, extras = space.sample(m, rng)
    ev(params[:1], {k: v[:1] for k, v in extras.items()})  # load the compiled kernels first
    cols, t = ev(params, extras)
    st = SQLiteStore(":memory:")
    info = st.open_study("calibration", {}, "x", __version__)
    reps = 4
    st.ensure_level(info.id, LevelInfo(0, "grid", 1.0, m * reps, 0, m, {}))
    t0 = time.perf_counter()
    for j in range(reps):
        ch = st.claim(info.id, 0, "calibration:0:x")[0]
        st.write_chunk(info.id, ch, "calibration:0:x", np.arange(ch.lo, ch.hi), cols)
    ts = time.perf_counter() - t0
    pages = (
        st.con.execute("PRAGMA page_count").fetchone()[0]
        * st.con.execute("PRAGMA page_size").fetchone()[0]
    )
    st.close()
    eps = 1e-9
    return {
        "design": m / max(t["design"], eps),
        "simulate": m / max(t["simulate"], eps),
        "storage": m * reps / max(ts, eps),
        "bytes_per_row": pages / (m * reps),
    }


def _plan_levels(config: StudyConfig, max_candidates: int):
    """Levels of a study with their sizes (no calibration, never raises for size)."""
    g = config.grid
    notes: list[str] = []
    levels: list[LevelPlan] = []
    if config.refining:
        rf = config.refine
        steps = refine_steps(rf.coarse, g.accuracy, rf.factor)
        sp = config.space(rf.coarse)
        levels.append(
            LevelPlan(
                0, "grid", rf.coarse, sp.count, True, sp.unconstrained - sp.count, sp.unconstrained
            )
        )
        for l in range(1, len(steps)):
            one = _window_bound(config, steps[l], steps[l - 1])
            levels.append(
                LevelPlan(
                    l,
                    "refine",
                    steps[l],
                    one * (1 + rf.moves),
                    False,
                    prev=steps[l - 1],
                    window=one,
                    step=l,
                )
            )
        full = config.space()
        notes.append(
            f"refinement: the complete grid at accuracy {g.accuracy:g} would be {full.count:.4g} candidates;"
            f" reaching it from accuracy {rf.coarse:g} in {len(steps) - 1} step(s) "
            f"({' -> '.join(f'{s:g}' for s in steps)}) around the best {rf.keep} cell(s), "
            f"re-centred up to {rf.moves} time(s) per step while the best moves"
        )
        if rf.verify:
            if full.count <= max_candidates:
                levels.append(
                    LevelPlan(
                        len(steps),
                        "exhaustive",
                        g.accuracy,
                        full.count,
                        True,
                        full.unconstrained - full.count,
                        full.unconstrained,
                        step=len(steps),
                    )
                )
                notes.append(
                    f"verification: the complete grid at accuracy {g.accuracy:g} ({full.count:,} "
                    "candidates) runs too, to measure the refinement's gap"
                )
            else:
                notes.append(
                    f"verification skipped: the complete grid has {full.count:.4g} candidates "
                    f"(> --max-candidates {max_candidates:,})"
                )
        space0 = sp
    else:
        space0 = config.space()
        levels.append(
            LevelPlan(
                0,
                "grid",
                g.accuracy,
                space0.count,
                True,
                space0.unconstrained - space0.count,
                space0.unconstrained,
            )
        )
    return levels, space0, notes


def make_plan(
    config: StudyConfig, max_candidates: int = DEFAULT_MAX_CANDIDATES, calibrate: bool = True
) -> Plan:
    """Pre-flight: count the candidates, estimate time and database size, refuse an oversized grid.

    Raises
    ------
    GridTooLargeError
        The grid has more than ``max_candidates`` candidates. The message gives
        the count, the estimated time and database size, and a refinement that
        reaches the same accuracy.
    """
    if not (isinstance(max_candidates, int) and max_candidates >= 1):
        raise ValidationError(
            f"--max-candidates = {max_candidates!r}: expected a positive integer"
        )
    levels, space0, notes = _plan_levels(config, max_candidates)
    total = sum(lv.count for lv in levels)
    if calibrate and space0.count > 0:
        # refinement spends its time at the fine accuracy: calibrate on a sample of that grid
        rates = _calibrate(config, config.space() if config.refining else space0)
    else:
        rates = {"design": 5e5, "simulate": 8e3, "storage": 2e5, "bytes_per_row": 150.0}
    rate = 1.0 / (1 / rates["design"] + 1 / rates["simulate"] + 1 / rates["storage"])
    plan = Plan(
        config,
        levels,
        total,
        levels[0].excluded,
        levels[0].unconstrained,
        rate,
        total / rate,
        total * rates["bytes_per_row"],
        max_candidates,
        notes,
        rates,
    )
    if space0.count == 0:
        raise ValidationError(
            f"{describe_grid(config)}: no candidate: expected a grid with at least one"
        )
    if total > max_candidates:
        raise GridTooLargeError(_too_large(config, plan))
    return plan


def _too_large(config: StudyConfig, plan: Plan) -> str:
    g = config.grid
    what = "sets with exactly one zero" if g.constraint == "zero" else "candidates"
    extra = f" ({plan.unconstrained:.3g} without the constraint)" if g.constraint == "zero" else ""
    msg = (
        f"{config.subsystem} grid: {plan.candidates:.3g} {what}{extra} ({describe_grid(config)}) exceed "
        f"--max-candidates = {plan.max_candidates:,}: estimated {human_seconds(plan.seconds)} at "
        f"{plan.rate:,.0f} candidates/s and a {human_bytes(plan.db_bytes)} database; nothing was run"
    )
    alt = suggest_refinement(config, plan.max_candidates)
    if alt is not None:
        coarse, cfg, levels, total = alt
        msg += (
            f". Feasible: refinement, --refine {coarse:g} (complete grid at accuracy {coarse:g}, "
            f"{levels[0].count:,} candidates, then {len(levels) - 1} step(s) down to "
            f"{g.accuracy:g} around the best {cfg.refine.keep} cells: at most "
            f"{total:,} candidates, about {human_seconds(total / plan.rate)})"
        )
    elif config.refining:
        msg += ". Expected a coarser --refine, a smaller --keep or a larger --max-candidates"
    return msg


def suggest_refinement(config: StudyConfig, max_candidates: int):
    """A coarse accuracy whose refinement reaches ``config``'s accuracy within the limit, or None."""
    g = config.grid
    if g.params:
        return None
    base = config.refine or RefineSpec(coarse=g.accuracy)
    factor = base.factor
    for m in range(1, 40):
        coarse = float(np.round(g.accuracy * factor**m, _DIGITS))
        if coarse > abs(g.range[1] - g.range[0]):
            return None
        try:
            cfg = dataclasses.replace(
                config, refine=dataclasses.replace(base, coarse=coarse, verify=False)
            )
            if cfg.space(coarse).count > 10_000:
                continue
            levels, _, _ = _plan_levels(cfg, max_candidates)
        except (ValidationError, GridTooLargeError):
            continue
        total = sum(lv.count for lv in levels)
        if total > max_candidates:
            continue
        return coarse, cfg, levels, total
    return None


# ============================================================================ results
def format_value(x: float, negative: bool = False) -> str:
    """A parameter as Table 2 prints it: plain decimals, zero as ``-0`` on a negative range."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "nan"
    if x == 0:
        return "-0" if negative else "0"
    s = f"{x:.10f}".rstrip("0").rstrip(".")
    return s


def format_params(names, values, negative: bool = False) -> str:
    """``[zeta_s, omega_ns] = [2, 40]``: the form of Table 2's last column."""
    return f"[{', '.join(names)}] = [{', '.join(format_value(v, negative) for v in values)}]"


@dataclasses.dataclass(frozen=True)
class Trial:
    """One evaluated candidate, as stored."""

    level: int
    index: int
    names: tuple[str, ...]
    params: tuple[float, ...]
    extras: dict
    error: float | None
    sae: float | None
    iae: float | None
    responsiveness: float | None
    normalised_responsiveness: float | None
    excluded_samples: int | None
    status: str
    reason: str | None
    thrust_peak: float | None
    thrust_tv: float | None
    thrust_int_sq: float | None

    def label(self, negative: bool = False) -> str:
        return format_params(self.names, self.params, negative)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["params"] = list(self.params)
        d["names"] = list(self.names)
        return d


class Study:
    """A study in a store: its configuration, levels, counts and ranking.

    Obtain one from :func:`run_study` or :func:`load_study`.
    """

    def __init__(
        self, store: Store, info: StudyInfo, stats: dict | None = None, plan: Plan | None = None
    ):
        self.store, self.info = store, info
        self.config = StudyConfig.from_dict(info.config, source=f"study {info.name!r}")
        self.stats = stats or {}
        self.plan = plan

    @property
    def name(self) -> str:
        return self.info.name

    @property
    def error(self) -> str:
        return self.config.error

    @property
    def levels(self) -> list[LevelInfo]:
        return self.store.levels(self.info.id)

    @property
    def negative(self) -> bool:
        g = self.config.grid
        return min(g.range) < 0 and max(g.range) <= 0

    def _trial(self, row: dict) -> Trial:
        names = self.config.names
        extras = {}
        for k in EXTRA_PARAMS:
            if row.get(k) is not None:
                extras[k] = row[k]
        ecol = ERROR_COLUMN[self.config.error]
        return Trial(
            row["level"],
            row["idx"],
            names,
            tuple(row[f"p{j + 1}"] for j in range(len(names))),
            extras,
            row[ecol],
            row["sae"],
            row["iae"],
            row["responsiveness"],
            row["normalised_responsiveness"],
            None if row["excluded_samples"] is None else int(row["excluded_samples"]),
            row["status"],
            row["reason"],
            row["thrust_peak"],
            row["thrust_tv"],
            row["thrust_int_sq"],
        )

    def top(self, k: int = 10, level: int | None = None, distinct: bool = True) -> list[Trial]:
        """The ``k`` best ok candidates, ascending error (step 11).

        ``distinct`` drops repeats of a parameter set evaluated again at a finer
        refinement level (a centre is part of its own window).
        """
        by = ERROR_COLUMN[self.config.error]
        nlev = max(1, len(self.levels))
        rows = self.store.top(self.info.id, k * nlev if distinct else k, by=by, level=level)
        out, seen = [], set()
        for r in rows:
            t = self._trial(r)
            key = (t.params, tuple(sorted(t.extras.items())))
            if distinct and key in seen:
                continue
            seen.add(key)
            out.append(t)
            if len(out) == k:
                break
        return out

    def best(self, level: int | None = None) -> Trial | None:
        """The best ok candidate (of one level, or of the whole study)."""
        t = self.top(1, level)
        return t[0] if t else None

    def counts(self) -> dict:
        """Trials stored (``candidates``), ``ok``, ``failed`` (design failed), ``diverged``,
        ``excluded`` (left out by the constraint), ``expected`` and ``complete``."""
        c = self.store.counts(self.info.id)
        levels = self.levels
        expected = sum(lv.count for lv in levels)
        done = all(
            self.store.chunk_counts(self.info.id, lv.level)["done"] == lv.n_chunks for lv in levels
        )
        # a run that ended normally walked the whole schedule (refinement levels are made as it goes)
        finished = any(r["state"] == "complete" for r in self.store.runs(self.info.id))
        complete = bool(levels) and done and finished and c["total"] == expected
        return {
            "candidates": c["total"],
            "ok": c["ok"],
            "failed": c["design-failed"],
            "diverged": c["diverged"],
            "excluded": levels[0].excluded if levels else 0,
            "expected": expected,
            "complete": complete,
        }

    @property
    def seconds(self) -> float:
        """Compute seconds of every run of the study."""
        return float(sum(r["seconds"] or 0.0 for r in self.store.runs(self.info.id)))

    def trials(self, level: int | None = None) -> Iterator[Trial]:
        """Every stored trial, by level then index."""
        for r in self.store.trials(self.info.id, level):
            yield self._trial(r)

    def edges(self, trial: Trial) -> list[str]:
        """Parameters of ``trial`` on the edge of their range (Table 2's optima are: the range was too small).

        The required zero of an eigenvalue set is not an edge: it is fixed.
        """
        out = []
        cfg = self.config
        zero = cfg.grid.constraint == "zero"
        for name, v, ax in zip(cfg.names, trial.params, cfg.axes(cfg.grid.accuracy)):
            if v is None or (zero and v == 0) or ax.n == 1:
                continue
            if abs(v - ax.lo) <= 1e-9 * max(1, abs(ax.lo)) or abs(v - ax.hi) <= 1e-9 * max(
                1, abs(ax.hi)
            ):
                out.append(
                    f"{name} = {format_value(v, self.negative)} (range {ax.lo:g}..{ax.hi:g})"
                )
        for name, ax in cfg.extra_axes():
            v = trial.extras.get(name)
            if v is not None and ax.n > 1 and (abs(v - ax.lo) < 1e-12 or abs(v - ax.hi) < 1e-12):
                out.append(f"{name} = {v:g} (range {ax.lo:g}..{ax.hi:g})")
        return out

    def refinement(self) -> dict | None:
        """Per-level bests and, when verification ran, the gap to the exhaustive optimum."""
        levels = self.levels
        if len(levels) <= 1 and not any(lv.kind != "grid" for lv in levels):
            return None
        out = {"levels": []}
        for lv in levels:
            b = self.best(lv.level)
            out["levels"].append(
                {
                    "level": lv.level,
                    "kind": lv.kind,
                    "accuracy": lv.accuracy,
                    "count": lv.count,
                    "best_error": None if b is None else b.error,
                    "best_params": None if b is None else list(b.params),
                }
            )
        search = [
            x for x in out["levels"] if x["kind"] != "exhaustive" and x["best_error"] is not None
        ]
        ex = [
            x for x in out["levels"] if x["kind"] == "exhaustive" and x["best_error"] is not None
        ]
        if search:
            best = min(search, key=lambda x: x["best_error"])
            out["refined_best_error"], out["refined_best_params"] = (
                best["best_error"],
                best["best_params"],
            )
            out["coarse_best_error"] = search[0]["best_error"]
        if search and ex:
            out["exhaustive_best_error"] = ex[0]["best_error"]
            out["exhaustive_best_params"] = ex[0]["best_params"]
            same = out["refined_best_params"] == ex[0]["best_params"]
            # the same candidate in another batch can differ in the last bit: call it no gap
            out["gap"] = 0.0 if same else out["refined_best_error"] - ex[0]["best_error"]
            out["found_exhaustive_optimum"] = same
        return out

    # ---- error against thrust effort ----
    def pareto(self, effort: str | None = None, level: int | None = None) -> list[Trial]:
        """The Pareto front of error against thrust effort: the ok trials no other beats on both.

        ``effort``: ``"int_sq"`` (integral of f^2 summed over the thrusters,
        ``thrust_int_sq``) or ``"tv"`` (total variation, ``thrust_tv``);
        default the robust study's choice, else ``int_sq``. Streamed page by
        page (only the front so far is kept), ascending error; a parameter
        set repeated at a finer refinement level counts once.
        """
        from .scenarios import EFFORTS, pareto_front

        eff = effort or (self.config.robust.effort if self.config.robust is not None else "int_sq")
        if eff not in EFFORTS:
            raise ValidationError(f"--effort = {eff!r}: expected int_sq or tv")
        col = {"int_sq": "thrust_int_sq", "tv": "thrust_tv"}[eff]
        ecol = ERROR_COLUMN[self.config.error]
        front: list[dict] = []
        page: list[dict] = []
        seen = set()

        def merge(rows):
            if not rows:
                return rows
            e = np.array([r[ecol] for r in rows], np.float64)
            f = np.array([r[col] for r in rows], np.float64)
            return [rows[i] for i in pareto_front(e, f)]

        for r in self.store.trials(self.info.id, level):
            if r["status"] != "ok" or r[ecol] is None or r[col] is None:
                continue
            key = tuple(r[f"p{j + 1}"] for j in range(4)) + tuple(r[k] for k in EXTRA_PARAMS)
            if key in seen:
                continue
            seen.add(key)
            page.append(r)
            if len(page) >= 5000:
                front, page = merge(front + page), []
        front = merge(front + page)
        return [self._trial(r) for r in front]

    def summary(self) -> dict:
        """JSON-ready summary: ``best`` (params, error), counts, seconds, levels, Table 2."""
        b = self.best()
        c = self.counts()
        out = {
            "study": self.name,
            "subsystem": self.config.subsystem,
            "error_measure": self.config.error,
            "best": None
            if b is None
            else {
                "params": dict(zip(b.names, b.params)),
                "extras": b.extras,
                "error": b.error,
                "sae": b.sae,
                "iae": b.iae,
                "level": b.level,
                "index": b.index,
                "label": b.label(self.negative),
                "responsiveness": b.responsiveness,
                "edge": self.edges(b),
            },
            "candidates": c["candidates"],
            "excluded": c["excluded"],
            "failed": c["failed"],
            "diverged": c["diverged"],
            "ok": c["ok"],
            "expected": c["expected"],
            "complete": c["complete"],
            "seconds": self.stats.get("seconds", self.seconds),
            "levels": [
                {"level": lv.level, "kind": lv.kind, "accuracy": lv.accuracy, "count": lv.count}
                for lv in self.levels
            ],
        }
        if self.stats:
            out["run"] = {k: v for k, v in self.stats.items() if k != "seconds"}
        ref = self.refinement()
        if ref:
            out["refinement"] = ref
        if self.config.table2:
            out["table2"] = self.config.table2
        return out


def load_study(store: Store | str | Path, name: str | None = None) -> Study:
    """Open a stored study (the only one in the store when ``name`` is None)."""
    st = open_store(store, create=False)
    if name is None:
        all_ = st.studies()
        if len(all_) != 1:
            raise ValidationError(
                f"--study: {len(all_)} studies in {st.where} "
                f"({', '.join(s.name for s in all_) or 'none'}): expected a study name"
            )
        return Study(st, all_[0])
    info = st.get_study(name)
    if info is None:
        names = ", ".join(s.name for s in st.studies()) or "none"
        raise ValidationError(f"--study = {name!r}: not in {st.where}: expected one of {names}")
    return Study(st, info)


def check_study_name(
    config: StudyConfig, store: Store | str | Path, name: str | None = None
) -> None:
    """Raise :class:`~auvtune.errors.StudyMismatchError` now if ``name`` holds another configuration.

    The CLI calls it before the pre-flight calibration so that a wrong
    ``--study`` fails at once; :func:`run_study` checks again atomically.
    """
    from .store import _mismatch

    p = store if isinstance(store, Store) else Path(store)
    if not isinstance(p, Store) and not p.exists():
        return
    st = open_store(store, create=False)
    info = st.get_study(name or config.default_name())
    if info is not None and info.identity != config.identity():
        raise _mismatch(info.name, st.where, info.config, config.to_dict())


def list_studies(store: Store | str | Path) -> list[Study]:
    """Every study of a store."""
    st = open_store(store, create=False)
    return [Study(st, info) for info in st.studies()]


# ============================================================================ running
@dataclasses.dataclass
class Progress:
    """What a progress callback receives after every chunk."""

    done: int
    total: int
    level: int
    levels: int
    rate: float
    seconds: float

    @property
    def eta(self) -> float:
        return (self.total - self.done) / self.rate if self.rate > 0 else float("inf")


def _level_space(config: StudyConfig, study: Study, plan: Plan, lp: LevelPlan):
    """The candidate space of a level: a grid (by index) or a refinement window (rows)."""
    if lp.kind in ("grid", "exhaustive"):
        sp = config.space(lp.accuracy)
        return sp, {"accuracy": lp.accuracy}, sp.count
    prev = lp.prev
    top = _group_best(study, lp.centres_from, config.refine.keep)
    centers = [(t.params, t.extras) for t in top]
    if not centers:
        return None, {"centers": []}, 0
    P, X, dropped = refine_candidates(config, centers, lp.accuracy, prev)
    if lp.exclude_from:
        names = [n for n, _ in config.extra_axes()]
        seen = {
            (t.params, tuple(t.extras.get(n) for n in names))
            for lv in lp.exclude_from
            for t in study.trials(lv)
        }
        keep = np.array(
            [
                (tuple(p), tuple(X[n][i] for n in names)) not in seen
                for i, p in enumerate(P.tolist())
            ],
            bool,
        )
        P, X = P[keep], {n: v[keep] for n, v in X.items()}
    info = {
        "centers": [list(c[0]) + [c[1].get(n) for n, _ in config.extra_axes()] for c in centers],
        "step": lp.accuracy,
        "previous_step": prev,
        "dropped_by_constraint": dropped,
    }
    return ExplicitSpace(P, X), info, len(P)


def _group_best(study: Study, levels, k: int) -> list[Trial]:
    """The ``k`` best distinct candidates over several levels."""
    rows = sorted(
        (t for lv in levels for t in study.top(k, level=lv)),
        key=lambda t: (t.error, t.level, t.index),
    )
    out, seen = [], set()
    for t in rows:
        key = (t.params, tuple(sorted(t.extras.items())))
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out[:k]


def _schedule(config: StudyConfig, plan: Plan, study: Study):
    """The levels of a run, decided as it goes: the plan's grid and steps, plus re-centrings.

    Yields ``(level plan, space, info, count)``. A refinement step starts with
    one level around the best cells of the step before. While a level improves
    on the best found so far at its step, the step is searched again around its
    best cells, skipping what was already evaluated at that step (at most
    ``refine.moves`` times, and never as an empty level). The decisions read
    only stored results, so a resumed or a second cooperating process takes
    the same path.
    """
    L = 0
    prev_group: list[int] = []
    for lp in plan.levels:
        if lp.kind != "refine":
            lp = dataclasses.replace(lp, level=L)
            yield (lp, *_level_space(config, study, plan, lp))
            prev_group = [L]
            L += 1
            continue
        group: list[int] = []
        for move in range(config.refine.moves + 1):
            if move == 0:
                lv = dataclasses.replace(
                    lp, level=L, kind="refine", count=lp.window, centres_from=tuple(prev_group)
                )
            else:
                lv = dataclasses.replace(
                    lp,
                    level=L,
                    kind="recentre",
                    count=lp.window,
                    centres_from=tuple(group),
                    exclude_from=tuple(group),
                )
            space, info, count = _level_space(config, study, plan, lv)
            if space is None or (move > 0 and count == 0):
                break
            before = _group_best(study, group or prev_group, 1)
            yield lv, space, info, count
            group.append(L)
            L += 1
            new = study.best(L - 1)
            if new is None or not before or not new.error < before[0].error:
                break
        if not group:
            return
        prev_group = group


def run_study(
    config: StudyConfig,
    store: Store | str | Path = "auvtune.db",
    name: str | None = None,
    *,
    executor=None,
    scheduler: str | None = None,
    progress: Callable[[Progress], None] | None = None,
    max_candidates: int = DEFAULT_MAX_CANDIDATES,
    chunk_size: int | None = None,
    plan: Plan | None = None,
    calibrate: bool = True,
) -> Study:
    """Run (or resume) a study: every candidate designed, simulated and stored (steps 5-11).

    Parameters
    ----------
    config : StudyConfig
    store : Store or path
        Results store; a path opens (or creates) an SQLite file.
    name : str, optional
        Study name; default ``<subsystem>-<identity[:8]>``, so running the same
        configuration again resumes it. A name taken by another configuration
        raises :class:`~auvtune.errors.StudyMismatchError`.
    executor : None, "local", "dask" or an executor object
        Where chunks run (:mod:`auvtune.executors`); ``"dask"`` needs ``scheduler``.
    progress : callable, optional
        Called with a :class:`Progress` after every chunk.
    max_candidates : int
        Pre-flight limit (:func:`make_plan`).
    chunk_size : int, optional
        Candidates per chunk for new levels (a stored level keeps its own).
    plan : Plan, optional
        A plan already made (the CLI prints it first).

    Returns
    -------
    Study
        With ``stats``: seconds, candidates evaluated by this run and the
        seconds per stage (design, simulate, storage).
    """
    from .executors import make_executor

    plan = plan or make_plan(config, max_candidates, calibrate=calibrate)
    st = open_store(store)
    name = name or config.default_name()
    if not isinstance(name, str) or not name.strip():
        raise ValidationError(f"--study = {name!r}: expected a non-empty name")
    cs = DEFAULT_CHUNK if chunk_size is None else chunk_size
    if not (isinstance(cs, int) and cs >= 1):
        raise ValidationError(f"--chunk-size = {chunk_size!r}: expected a positive integer")
    info = st.open_study(name, config.to_dict(), config.identity(), __version__)
    study = Study(st, info, plan=plan)
    exe, own = make_executor(executor, scheduler)
    owner = new_owner()
    run_id = st.begin_run(info.id, owner, exe.name)
    cfg_dict, ident = config.to_dict(), config.identity()
    stats = {
        "evaluated": 0,
        "design_s": 0.0,
        "simulate_s": 0.0,
        "storage_s": 0.0,
        "decode_s": 0.0,
        "lost_chunks": 0,
        "executor": exe.name,
    }
    t_start = time.perf_counter()
    done_before = st.counts(info.id)["total"]
    done = done_before
    state = "failed"
    try:
        remaining = {lp.step: (lp.count if lp.exact else lp.window) for lp in plan.levels}
        total = done_before + sum(remaining.values())
        for lp, space, linfo, count in _schedule(config, plan, study):
            # progress total: what is stored, this level, and one window per step still ahead
            remaining.pop(lp.step, None)
            stored_here = st.counts(info.id, lp.level)["total"]
            total = st.counts(info.id)["total"] - stored_here + count + sum(remaining.values())
            linfo["kind"] = lp.kind
            lv = st.ensure_level(
                info.id,
                LevelInfo(
                    lp.level,
                    lp.kind,
                    lp.accuracy,
                    count,
                    lp.excluded,
                    min(cs, max(count, 1)),
                    linfo,
                ),
            )
            pending: dict = {}
            while True:
                while len(pending) < exe.slots:
                    claimed = st.claim(info.id, lv.level, owner, 1)
                    if not claimed:
                        break
                    ch = claimed[0]
                    t0 = time.perf_counter()
                    params, extras = space.decode(np.arange(ch.lo, ch.hi))
                    stats["decode_s"] += time.perf_counter() - t0
                    pending[exe.submit(evaluate_task, cfg_dict, ident, params, extras)] = ch
                if not pending:
                    cc = st.chunk_counts(info.id, lv.level)
                    if cc["todo"] == 0 and cc["claimed"] == 0:
                        break
                    time.sleep(
                        0.2
                    )  # another process holds the last chunks: wait or take them over
                    continue
                handle, (cols, times) = exe.next_done(pending)
                ch = pending.pop(handle)
                stats["design_s"] += times["design"]
                stats["simulate_s"] += times["simulate"]
                t0 = time.perf_counter()
                ok = st.write_chunk(info.id, ch, owner, np.arange(ch.lo, ch.hi), cols)
                stats["storage_s"] += time.perf_counter() - t0
                if ok:
                    n = ch.hi - ch.lo
                    stats["evaluated"] += n
                    done += n
                else:
                    stats["lost_chunks"] += 1
                if progress is not None:
                    el = time.perf_counter() - t_start
                    progress(
                        Progress(
                            done,
                            max(total, done),
                            lv.level,
                            len(plan.levels),
                            stats["evaluated"] / el if el > 0 else 0.0,
                            el,
                        )
                    )
        state = "complete"
    except BaseException:
        state = "interrupted"
        raise
    finally:
        try:
            st.release(info.id, owner)
        finally:
            secs = time.perf_counter() - t_start
            st.end_run(run_id, stats["evaluated"], secs, state)
            if own:
                exe.close()
    stats["seconds"] = secs
    stats["resumed_from"] = done_before
    study.stats = stats
    return study
