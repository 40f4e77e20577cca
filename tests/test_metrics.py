"""Metrics on hand-computed cases, and the engine's in-kernel accumulation of them.

The hand cases are worked out in the comments. The engine accumulates the
metrics inside its kernels; they must equal the plain definitions of
``auvtune.metrics`` (themselves checked on the hand cases) applied to the
trajectory the same run recorded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import auvtune as at
from auvtune import metrics as M
from auvtune.engine import CombinedDesign, Settings

D = np.array([0.0, 1.0, 2.0, -2.0, 0.001])
A = np.array([0.0, 0.5, 2.5, -1.0, 0.0])
# |d - a| = 0, 0.5, 0.5, 1, 0.001  -> sum 2.001
# max|d| = 2; eps = 0.01 -> threshold 0.02: d = 0 and d = 0.001 are excluded (2 samples)
# ratios 0.5/1, 0.5/2, 1/2 = 0.5, 0.25, 0.5 -> mean 5/12 -> R = 100 (1 - 5/12) = 58.333...
# normalised: 100 (1 - 2.001 / 5.001)


def test_sae_iae_hand():
    assert M.sae(D, A) == pytest.approx(2.001, abs=1e-15)
    assert M.iae(D, A, 0.01) == pytest.approx(0.02001, abs=1e-15)


def test_responsiveness_hand_with_excluded_zero_samples():
    R, excl = M.responsiveness(D, A, epsilon=0.01)
    assert excl == 2
    assert R == pytest.approx(100 * (1 - 5 / 12), abs=1e-12)
    # a larger epsilon (0.6 -> threshold 1.2) also drops d = 1: ratios 0.25, 0.5
    R, excl = M.responsiveness(D, A, epsilon=0.6)
    assert excl == 3
    assert R == pytest.approx(62.5, abs=1e-12)
    # epsilon = 0 keeps d = 0.001 (ratio 1) but never the d = 0 sample
    R, excl = M.responsiveness(D, A, epsilon=0.0)
    assert excl == 1
    assert R == pytest.approx(100 * (1 - (0.5 + 0.25 + 0.5 + 1.0) / 4), abs=1e-12)


def test_responsiveness_degenerate_cases():
    R, excl = M.responsiveness(np.zeros(5), np.ones(5))
    assert math.isnan(R) and excl == 5
    R, excl = M.responsiveness([2.0, 2.0], [2.0, 2.0])
    assert R == 100.0 and excl == 0
    # overshoot beyond twice the target gives negative responsiveness
    R, _ = M.responsiveness([1.0], [3.5])
    assert R == pytest.approx(-150.0)


def test_normalised_responsiveness_hand():
    assert M.normalised_responsiveness(D, A) == pytest.approx(100 * (1 - 2.001 / 5.001), abs=1e-12)
    assert math.isnan(M.normalised_responsiveness([0, 0], [1, 1]))


def test_thrust_figures_hand():
    f = np.array([[0.0, 1.0], [2.0, -1.0], [-1.0, -1.0], [0.5, 3.0]])
    out = M.thrust_figures(f, dt=0.5)
    np.testing.assert_allclose(out["peak"], [2.0, 3.0])
    # |2-0| + |-1-2| + |0.5+1| = 6.5 ; |-1-1| + 0 + |3+1| = 6
    np.testing.assert_allclose(out["total_variation"], [6.5, 6.0])
    # 0.5 * (0 + 4 + 1 + 0.25) ; 0.5 * (1 + 1 + 1 + 9)
    np.testing.assert_allclose(out["integral_sq"], [2.625, 6.0])


def test_sine_excluded_samples_count():
    """sin t on 0..10 s at dt = 0.01: |sin t| < 0.01 near t = 0, pi, 2 pi, 3 pi."""
    t = np.arange(1001) * 0.01
    d = np.sin(t)
    _, excl = M.responsiveness(d, d * 0.9)
    expected = int(np.sum(np.abs(np.sin(t)) < 0.01 * np.abs(d).max()))
    assert excl == expected
    # the zero crossings at 0, pi, 2 pi, 3 pi each give 1 or 2 samples below 0.01
    # (|t - n pi| < 0.01)
    assert 4 <= excl <= 8


# --------------------------------------------------- kernel accumulation vs metrics.py
def _compare(res, i, channel, desired, actual, forces, eps):
    """Engine's in-kernel metrics of candidate i (channel) vs metrics.py on its record."""

    def pick(a):
        return a[i] if a.ndim == 1 else a[i, channel]

    assert pick(res.sae) == pytest.approx(M.sae(desired, actual), rel=1e-12, abs=1e-12)
    assert pick(res.iae) == pytest.approx(M.iae(desired, actual, res.dt), rel=1e-12, abs=1e-14)
    R, excl = M.responsiveness(desired, actual, eps)
    assert pick(res.excluded_samples) == excl
    assert pick(res.responsiveness) == pytest.approx(R, rel=1e-12, abs=1e-10)
    assert pick(res.normalised_responsiveness) == pytest.approx(
        M.normalised_responsiveness(desired, actual), rel=1e-12, abs=1e-10
    )
    if forces is not None:
        tf = M.thrust_figures(forces, res.dt)
        np.testing.assert_allclose(res.thrust_peak[i], tf["peak"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(res.thrust_tv[i], tf["total_variation"], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(
            res.thrust_integral_sq[i], tf["integral_sq"], rtol=1e-10, atol=1e-12
        )


@pytest.mark.parametrize(
    "sub,params,signal,smooth",
    [
        ("surge", (2, 40), "schedule", False),
        ("surge", (1, 3), "sinusoid", True),
        ("heading", (0, -39, -40), "schedule", False),
        ("heading", (0, -4, -6), "ramp", True),
        ("diving", (0, -1, -2, -3), "schedule", True),
        ("diving", (-10, 0, -1, -2), "step", False),
    ],
)
def test_kernel_metrics_equal_metrics_of_recorded_trajectory(vehicle, sub, params, signal, smooth):
    from auvtune.simulation import simulate

    ref = at.reference.make(signal, sub, smooth=smooth)
    eps = 0.02
    res = simulate(vehicle, sub, [params, params], ref, settings=Settings(epsilon=eps), record=2)
    assert res.status_names == ["ok", "ok"]
    for i in range(2):
        tr = res.trajectory(i)
        np.testing.assert_array_equal(tr["desired"], ref.value)
        f = np.column_stack([tr[f"f{j}"] for j in range(1, 6)])
        _compare(res, i, 0, tr["desired"], tr["actual"], f, eps)
    # a schedule/step always has its t = 0 sample excluded
    assert res.excluded_samples[0] >= 1


def test_kernel_metrics_combined_per_channel(vehicle):
    refs = {s: at.reference.schedule(s) for s in ("surge", "heading", "diving")}
    d = CombinedDesign(
        at.design_pi(vehicle, 2, 40),
        at.design_smc(vehicle, "heading", [(0, -39, -40)]),
        at.design_smc(vehicle, "diving", [(0, -1, -2, -3)]),
    )
    res = at.simulate_vehicle(vehicle, d, refs["surge"], refs["heading"], refs["diving"], record=1)
    assert res.status_names == ["ok"]
    tr = res.trajectory(0)
    f = np.column_stack([tr[f"f{j}"] for j in range(1, 6)])
    for c, (sub, state) in enumerate((("surge", "u"), ("heading", "psi"), ("diving", "z_n"))):
        _compare(res, 0, c, refs[sub].value, tr[state], f if c == 0 else None, 0.01)


def test_eq10_over_every_sample_is_the_printed_formula():
    """No sample left out: without zeros it is eq. (10) with exact zeros excluded; a zero of
    the reference matched by the response counts as no error, one missed makes R -inf."""
    from auvtune.metrics import responsiveness, responsiveness_every_sample

    rng = np.random.default_rng(3)
    d = rng.uniform(0.5, 2.0, 50) * rng.choice([-1.0, 1.0], 50)
    a = d + rng.normal(0.0, 0.1, 50)
    assert responsiveness_every_sample(d, a) == pytest.approx(responsiveness(d, a, 0.0)[0])
    dz, az = np.concatenate([[0.0], d]), np.concatenate([[0.0], a])
    ratio = np.abs((d - a) / d)
    assert responsiveness_every_sample(dz, az) == pytest.approx(100 * (1 - ratio.sum() / 51))
    az[0] = 1e-9
    assert responsiveness_every_sample(dz, az) == -np.inf


def test_figures_of_values_past_float64_are_inf_without_a_warning():
    """A ratio or a sum that overflows is -inf or inf, as a diverged run's figures are: the
    fuzz test found responsiveness raising NumPy's overflow warning (an error under -W
    error) on a reference of 4e-271 against a response of 7e35."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d, a = [4.0291923837306683e-271, 0.0, 0.0], [7.243251487272153e35, 0.0, 0.0]
        assert M.responsiveness(d, a, epsilon=0.01) == (-np.inf, 2)
        assert M.responsiveness_every_sample([1e-300, 1.0], [1e300, 1.0]) == -np.inf
        assert M.sae([1e308, -1e308], [-1e308, 1e308]) == np.inf
        assert M.normalised_responsiveness([1e-300, 1e-300], [1e300, 1e300]) == -np.inf
        thrust = M.thrust_figures(np.array([[1e308], [-1e308]]), 0.01)
        assert thrust["integral_sq"][0] == np.inf and thrust["total_variation"][0] == np.inf
    assert M.responsiveness([1.0, 2.0], [1.0, 1.0]) == (75.0, 0)  # and finite ones as before
