"""Grids of candidates: axes, enumeration by index, ranking and unranking.

A candidate of a study is an integer. An :class:`Axis` holds the values of one
design parameter (Table 2's accuracy and range); a :class:`SetSpace` (unordered
sets: the paper's step 6 "all combinations") or a :class:`ProductSpace`
(ordered tuples) turns an index into the axis indices of one candidate, and a
:class:`CandidateSpace` adds the extra searched axes (eta, phi, omega_o).
Sets are ranked and unranked with the combinatorial number system, tuples in
mixed radix, chunk by chunk, so memory does not grow with the grid. With the
sliding-mode constraint (exactly one zero eigenvalue, docs/model.md) only the
sets that meet it are enumerated, directly.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import GridTooLargeError
from ..validation import ListOf, Real, check, invalid, message

#: Grid values are rounded to this many decimals so that ``lo + k * step`` does
#: not carry float noise into the database (0.1 * 3 = 0.30000000000000004).
DIGITS = 12
#: A grid step (an accuracy): no finer than the decimals the values are kept to,
#: below which neighbouring values would be rounded into one.
STEP = Real(
    lo=float(f"1e-{DIGITS}"),
    desc=f"a positive step >= 1e-{DIGITS} (grid values are kept to {DIGITS} decimals)",
)
#: The first and last value of a shared range.
ENDS = ListOf(Real(), length=2, desc="[LO, HI], two finite numbers")
#: A grid of its own: first value, last value, step.
TRIPLE = ListOf(Real(), length=3, desc="[START, STOP, STEP], three finite numbers")
#: Most steps on one axis: a value is computed from its index in float64, exact up to 2^53.
_MAX_STEPS = 2**53
#: Unranking keeps a table of C(c, j) for c < M: refuse beyond this many values.
_MAX_TABLE = 20_000_000
_I64_SAFE = 2**62


def _nice_divisors(span: float, step: float) -> list[float]:
    """The round accuracies (1, 2, 2.5, 4, 5 x 10^e) nearest to ``step`` that divide ``span``."""
    e0 = math.floor(math.log10(step))
    cands = sorted(
        {round(m * 10.0**e, DIGITS) for e in range(e0 - 2, e0 + 3) for m in (1, 2, 2.5, 4, 5)}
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
        The accuracy (:data:`STEP`). It must divide ``|hi - lo|``: otherwise
        nothing is run and the error names the nearest accuracies and range
        that would.
    where : str
        The field named in error messages: the range (``grid.range``) when
        ``step_where`` names the step (``grid.accuracy``), else the field
        holding all three numbers (``grid.params.h_h1``).
    single : bool
        Allow ``lo == hi`` (a parameter held at one value).
    step_where : str, optional
        The field of the step, when it is not part of ``where``.
    """

    def __init__(
        self,
        lo: float,
        hi: float,
        step: float,
        where: str = "range",
        single: bool = False,
        step_where: str | None = None,
    ):
        if step_where is None:  # one field [start, stop, step]
            self.shown = [lo, hi, step]
            check(where, self.shown, TRIPLE)
            if not STEP.accepts(step):
                raise invalid(
                    where, self.shown, f"[START, STOP, STEP] with STEP {STEP.describe()}"
                )
            step_field, step_value = where, self.shown
        else:
            self.shown = [lo, hi]
            check(where, self.shown, ENDS)
            check(step_where, step, STEP)
            step_field, step_value = step_where, step
        lo, hi, step = float(lo), float(hi), float(step)
        span = abs(hi - lo)
        if not math.isfinite(span):
            raise invalid(where, self.shown, "a range of finite span")
        if span == 0 and not single:
            raise invalid(where, self.shown, f"LO != HI ({lo:g}:{hi:g} is an empty range)")
        steps = span / step
        if steps > _MAX_STEPS:
            raise invalid(
                step_field,
                step_value,
                f"at most 2^53 steps over the range {lo:g}..{hi:g} ({steps:.3g} steps: a value "
                "is computed from its index in float64)",
            )
        k = round(steps)
        if abs(steps - k) > 1e-9 * max(1.0, steps):
            lower = math.floor(steps)
            sign = 1.0 if hi >= lo else -1.0
            alt = _nice_divisors(span, step)
            raise invalid(
                step_field,
                step_value,
                f"a step that divides the range ({step:g} does not divide the range "
                f"{lo:g}..{hi:g} ({steps:.6g} steps); nothing was run)"
                + (f", e.g. {' or '.join(f'{a:.6g}' for a in alt)}" if alt else "")
                + (
                    f", or the range {lo:g}..{round(lo + sign * lower * step, DIGITS) + 0.0:g}"
                    if lower > 0
                    else ""
                ),
            )
        if k == 0 and span > 0:
            raise invalid(
                step_field, step_value, f"a step <= {span:g}, the span of the range {lo:g}..{hi:g}"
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
        return np.round(self.lo + self.sign * self.step * i, DIGITS) + 0.0

    def values(self) -> np.ndarray:
        if self.n > 50_000_000:
            raise GridTooLargeError(
                message(self.where, self.shown, f"at most 50,000,000 values ({self.n:,})")
            )
        return self.value(np.arange(self.n))

    def as_list(self) -> list[float]:
        return [self.lo, self.hi, self.step]

    def __repr__(self) -> str:
        return f"Axis({self.lo:g}..{self.hi:g} step {self.step:g}, {self.n} values)"


class Choices:
    """The listed values of one axis, numbers or names (an assumption's readings), in order.

    The axis of a :class:`ProductSpace` whose values are given, not a range: index ``i``
    is ``values[i]``.

    Parameters
    ----------
    values : sequence
        The values, at least one.
    where : str
        The field that listed them, named in error messages.
    """

    zero = None  # the sliding-mode constraint reads numeric ranges only

    def __init__(self, values, where: str = "values"):
        self.values_, self.where = list(values), where
        self.shown = self.values_
        if not self.values_:
            raise invalid(where, self.values_, "at least one value")
        self.n = len(self.values_)

    def value(self, i) -> np.ndarray:
        """The values at indices ``i`` (an object array: names and numbers alike)."""
        return np.asarray(self.values_, dtype=object)[np.asarray(i, np.int64)]

    def __repr__(self) -> str:
        return f"Choices({self.values_!r})"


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
    _check_index(idx, total)
    T = _comb_table(M, k) if table is None else table
    r = np.int64(total - 1) - idx
    out = np.empty((idx.size, k), np.int64)
    for pos, j in enumerate(range(k, 0, -1)):
        c = np.searchsorted(T[j, :M], r, side="right") - 1
        r = r - T[j, c]
        out[:, pos] = (M - 1) - c
    return out


def _check_index(idx: np.ndarray, count: int) -> None:
    bad = idx[(idx < 0) | (idx >= count)]
    if bad.size:
        raise invalid("index", int(bad[0]), f"an integer in [0, {count})")


def rank_combinations(x, M: int, k: int, table: np.ndarray | None = None) -> np.ndarray:
    """Inverse of :func:`unrank_combinations` (rows of strictly ascending integers)."""
    x = np.atleast_2d(np.asarray(x, np.int64))
    total = math.comb(M, k)
    T = _comb_table(M, k) if table is None else table
    colex = np.zeros(x.shape[0], np.int64)
    for pos, j in enumerate(range(k, 0, -1)):
        colex += T[j, (M - 1) - x[:, pos]]
    return np.int64(total - 1) - colex


# the sliding-mode constraint on a range (docs/model.md)
_NEEDS_ZERO = (
    "a range that includes 0 ({}: the sliding-mode design needs exactly one "
    "zero eigenvalue), or constraint none"
)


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
            raise invalid(
                axis.where,
                axis.shown,
                _NEEDS_ZERO.format(f"{axis.lo:g}..{axis.hi:g} does not contain 0"),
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
            bad = np.flatnonzero((ix == z).sum(axis=1) != 1)
            if bad.size:
                raise invalid("rank", ix[bad[0]].tolist(), "a row with exactly one zero")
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

    The axes are :class:`Axis` ranges or :class:`Choices` lists.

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
            fields = {a.where: a for a in self.axes}  # a shared range once
            shown = [a.shown for a in fields.values()]
            raise invalid(
                ", ".join(fields),
                shown[0] if len(shown) == 1 else shown,
                _NEEDS_ZERO.format("no parameter's range contains 0"),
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
        _check_index(idx, self.count)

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
        params = self._canonical(params)
        extras = {}
        for name, axis in reversed(self.extras):
            e, digit = np.divmod(e, axis.n)
            extras[name] = axis.value(digit)
        return params, extras

    def _canonical(self, params: np.ndarray) -> np.ndarray:
        """A set's values largest first (the paper's (-0, -39, -40)), whichever way its range
        runs: the names h_h1, h_h2, ... then mean the same place in every study."""
        if isinstance(self.design, SetSpace):
            return -np.sort(-params, axis=1) + 0.0
        return params

    def sample(self, m: int, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        ix = self.design.sample(m, rng)
        params = self._canonical(
            np.column_stack([self.design.axis_of(j).value(ix[:, j]) for j in range(self.design.n)])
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
