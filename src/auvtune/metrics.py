"""Performance figures: the paper's error, responsiveness (eq. 10) and thrust figures.

The engine accumulates these inside its kernels; the functions here are the
plain NumPy definitions, used on recorded trajectories and by the tests as the
reference the kernels must agree with.

Error (Table 2, step 4 "sum of absolute error"): the paper does not say
whether it is the bare sum over the samples ``t_0 = 0 .. t_K`` (``sae``) or
that sum times dt (``iae``, the rectangle-rule integral). Both are given.

Responsiveness, eq. (10): ``R_t = 100 (1 - mean |(d - a) / d|)``. Samples where
``|d| < epsilon max|d|`` are left out (their ratio is undefined or dominated
by a single sample); their number is reported. The normalised form
``100 (1 - sum|d - a| / sum|d|)`` needs no exclusion.
"""

from __future__ import annotations

import functools

import numpy as np

from .errors import ValidationError
from .validation import Array, Real, check

#: Default exclusion threshold of eq. (10), as a fraction of max |d|.
DEFAULT_EPSILON = 0.01

#: The arguments of the figures: a desired series and the actual one (a diverged run's
#: actual values may be inf or nan: its figures are then inf or nan, not an error).
FIELDS = {
    "desired": Array((None,)),
    "actual": Array((None,), finite=False),
    "epsilon": Real(lo=0.0, hi=1.0),
    "dt": Real(lo=0.0, closed="neither", unit="s"),
}


def _overflow_is_inf(figure):
    """A figure of values too large for float64 is inf (or nan), as a diverged run's is,
    without NumPy's overflow warning (an error where warnings are)."""

    @functools.wraps(figure)
    def quiet(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore"):
            return figure(*args, **kwargs)

    return quiet


def _series(desired, actual) -> tuple[np.ndarray, np.ndarray]:
    """The two series, checked (:data:`FIELDS`) and of one length."""
    d = check("desired", desired, FIELDS["desired"])
    a = check("actual", actual, FIELDS["actual"])
    if a.shape != d.shape:
        raise ValidationError(
            f"actual = {a.shape[0]} samples: expected as many as desired ({d.shape[0]})"
        )
    return d, a


@_overflow_is_inf
def sae(desired, actual) -> float:
    """Bare sum of absolute error over the samples."""
    d, a = _series(desired, actual)
    return float(np.sum(np.abs(d - a)))


@_overflow_is_inf
def iae(desired, actual, dt: float) -> float:
    """Integral of absolute error, ``dt * sum |d - a|`` (rectangle rule on the samples)."""
    dt = check("dt", dt, FIELDS["dt"])
    return dt * sae(desired, actual)


@_overflow_is_inf
def responsiveness(desired, actual, epsilon: float = DEFAULT_EPSILON) -> tuple[float, int]:
    """Eq. (10) with near-zero samples left out.

    Returns
    -------
    R : float
        Responsiveness in percent (NaN when every sample is excluded).
    excluded : int
        Number of samples with ``|d| < epsilon max|d|`` (or ``d == 0``).
    """
    d, a = _series(desired, actual)
    epsilon = check("epsilon", epsilon, FIELDS["epsilon"])
    thr = epsilon * np.max(np.abs(d)) if d.size else 0.0
    keep = (np.abs(d) >= thr) & (d != 0)
    excluded = int(d.size - keep.sum())
    if not keep.any():
        return float("nan"), excluded
    return float(100.0 * (1.0 - np.mean(np.abs((d[keep] - a[keep]) / d[keep])))), excluded


@_overflow_is_inf
def responsiveness_every_sample(desired, actual) -> float:
    """Eq. (10) over every sample, as printed: none left out.

    A sample with ``d = 0`` adds no error where ``a = 0`` too (0/0 read as a perfect match)
    and an infinite one otherwise, so ``R`` is ``-inf`` unless the response is exactly zero
    wherever the reference is (NaN for no sample).

    >>> responsiveness_every_sample([0.0, 1.0, 2.0], [0.0, 1.0, 1.0])
    83.33333333333334
    >>> responsiveness_every_sample([0.0, 1.0], [0.1, 1.0])
    -inf
    """
    d, a = _series(desired, actual)
    if not d.size:
        return float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs((d - a) / d)
    ratio = np.where((d == 0) & (a == 0), 0.0, ratio)
    return float(100.0 * (1.0 - np.mean(ratio)))


@_overflow_is_inf
def normalised_responsiveness(desired, actual) -> float:
    """``100 (1 - sum|d - a| / sum|d|)``: eq. (10) weighted by |d|, no exclusions."""
    d, a = _series(desired, actual)
    den = np.sum(np.abs(d))
    if den == 0:
        return float("nan")
    return float(100.0 * (1.0 - np.sum(np.abs(d - a)) / den))


@_overflow_is_inf
def thrust_figures(f, dt: float) -> dict[str, np.ndarray]:
    """Figures of a thrust history ``f`` of shape (K + 1, n_thrusters), held per sample.

    * ``peak``: max |f_i|;
    * ``total_variation``: sum |f_i[k] - f_i[k-1]|, the paper's "thruster strain";
    * ``integral_sq``: dt * sum f_i^2, the integral of f^2 under zero-order hold.
    """
    f = check("f", f, Array((None, None), finite=False))
    dt = check("dt", dt, FIELDS["dt"])
    return {
        "peak": np.max(np.abs(f), axis=0),
        "total_variation": np.sum(np.abs(np.diff(f, axis=0)), axis=0),
        "integral_sq": dt * np.sum(f**2, axis=0),
    }
