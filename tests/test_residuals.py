"""Residual analysis (MATLAB's ``resid``): autocorrelation and cross-correlation with the input.

References: numpy's ``correlate`` for the correlation sums, and residuals built with a known
structure (white; an input's effect left out at a known lag; feedback from the residual
into the input at a known lag).
"""

from __future__ import annotations

import numpy as np
import pytest

from auvtune import sysid
from auvtune.sysid.analysis import correlation, residual_test


def test_correlation_is_numpys_correlate_pooled_over_experiments():
    rng = np.random.default_rng(3)
    a = [rng.normal(size=n) + 2.0 for n in (400, 250)]
    b = [rng.normal(size=len(x)) - 1.0 for x in a]
    L = 7
    r, n = correlation(a, b, L)
    assert n == 650
    num = np.zeros(2 * L + 1)
    for x, y in zip(a, b):
        x, y = x - x.mean(), y - y.mean()
        full = np.correlate(x, y, "full")  # full[k + len(y) - 1] = sum_t x[t + k] y[t]
        num += full[len(y) - 1 - L : len(y) + L]
    den = np.sqrt(sum(((x - x.mean()) ** 2).sum() for x in a))
    den *= np.sqrt(sum(((y - y.mean()) ** 2).sum() for y in b))
    np.testing.assert_allclose(r, num / den, rtol=1e-12, atol=1e-15)
    acf, _ = correlation(a, a, L)
    assert acf[L] == pytest.approx(1.0) and np.allclose(acf, acf[::-1])


def _result(e, u):
    """A compare-shaped result whose residual is ``e`` and whose input is ``u``."""
    e, u = np.asarray(e), np.asarray(u)
    return {
        "model": "test",
        "outputs": ["y"],
        "inputs": ["N"],
        "experiments": [
            {"measured": e[:, None], "simulated": np.zeros((len(e), 1)), "input": u[:, None]}
        ],
    }


N = 4000


def test_a_white_residual_independent_of_the_input_passes():
    rng = np.random.default_rng(11)
    u = np.repeat(rng.choice([-1.0, 1.0], N // 20), 20)  # a held PRBS: a coloured input
    res = residual_test(_result(rng.normal(size=N), u))["y"]
    assert res["white"] and res["band"] == pytest.approx(2.58 / np.sqrt(N))
    c = res["inputs"]["N"]
    assert c["independent"] and abs(c["feedback_worst"]) <= c["band"] and not c["closed_loop"]


def test_an_input_effect_left_in_the_residual_is_found_at_its_lag():
    rng = np.random.default_rng(12)
    u = rng.normal(size=N)
    e = rng.normal(size=N)
    e[3:] += 0.4 * u[:-3]  # the model misses 0.4 u(t - 3)
    c = residual_test(_result(e, u))["y"]["inputs"]["N"]
    assert not c["independent"] and c["lag"] == 3 and c["worst"] > 0.3
    assert not c["closed_loop"]


def test_feedback_is_reported_at_negative_lags_and_not_judged():
    rng = np.random.default_rng(13)
    e = rng.normal(size=N)
    u = rng.normal(size=N)
    u[2:] -= 0.8 * e[:-2]  # a controller reacting to the residual two samples later
    c = residual_test(_result(e, u))["y"]["inputs"]["N"]
    assert c["independent"]
    assert c["feedback_lag"] == -2 and c["feedback_worst"] < -c["band"] and c["closed_loop"]


def test_bartletts_band_widens_for_a_coloured_residual_and_input():
    """Both AR(1) with rho 0.9 and independent: the white-residual band would flag them
    about always; Bartlett's band (1 + 2 sum rho_e rho_u = (1 + 0.81) / (1 - 0.81) = 9.5
    times the variance) keeps them independent."""
    rng = np.random.default_rng(14)

    def ar(n):
        x = np.zeros(n)
        w = rng.normal(size=n)
        for t in range(1, n):
            x[t] = 0.9 * x[t - 1] + w[t]
        return x

    res = residual_test(_result(ar(N), ar(N)))["y"]
    c = res["inputs"]["N"]
    assert not res["white"]
    assert c["band"] > 2.5 * res["band"] and c["independent"]


def test_on_a_synthetic_log_the_wrong_gain_correlates_with_the_input():
    """The true vehicle leaves white residuals independent of N; twice the inertia leaves
    N's effect half unexplained."""
    from auvtune.vehicle import default_vehicle

    exp = sysid.experiment("yaw", duration=60, rate=20, seed=5)
    base = default_vehicle()
    good = residual_test(sysid.compare([exp], "yaw", base))
    assert all(c["independent"] for r in good.values() for c in r["inputs"].values())
    bad = base.replace(N_rdot=base.I_z - 2 * (base.I_z - base.N_rdot))  # I_z - N_rdot doubled
    worse = residual_test(sysid.compare([exp], "yaw", bad))
    assert not all(c["independent"] for r in worse.values() for c in r["inputs"].values())


def test_no_lags_is_refused_in_one_line():
    from auvtune.errors import ValidationError

    with pytest.raises(ValidationError, match=r"^lags = 0: expected"):
        residual_test(_result(np.zeros(10), np.zeros(10)), lags=0)


@pytest.mark.parametrize("rho", [0.0, 0.95])
def test_the_autocorrelation_panel_is_scaled_to_what_it_shows(tmp_path, monkeypatch, rho):
    """Lags >= 1 and the band decide the axis: a nearly white residual's band fills a fair
    part of it (on -1..1 both were invisible); a coloured one's keeps the whole range."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from auvtune.plots import Output, output, plot_residual_correlation

    rng = np.random.default_rng(3)
    e = rng.normal(size=N)
    for k in range(1, N):
        e[k] += rho * e[k - 1]
    result = _result(e, np.repeat(rng.choice([-1.0, 1.0], N // 20), 20))
    test = residual_test(result)
    grabbed = {}
    close = plt.close

    def keep(fig=None):
        if fig is not None and not isinstance(fig, str):
            grabbed["fig"] = fig
        close(fig)

    monkeypatch.setattr(plt, "close", keep)  # the figure, kept to read its axes
    with output(Output(("png",), dpi=50)):
        plot_residual_correlation(result, test, tmp_path / "r.png")
    top = grabbed["fig"].axes[0].get_ylim()[1]
    worst = np.abs(test["y"]["autocorrelation"][1:]).max()
    band = test["y"]["band"]
    assert worst <= top and (
        top <= 1.05 if rho else top == pytest.approx(1.15 * max(3 * band, worst))
    )
    assert top > 0.9 if rho else band / top > 0.2


def test_a_jacobian_of_no_effect_gives_no_covariance_warning():
    """Singular values of 1e-160 (weights of 1e-300, a parameter with no effect): their
    inverse squares would overflow; they count as no direction the data determine."""
    import warnings

    from auvtune.sysid.analysis import coloured_covariance

    rng = np.random.default_rng(5)
    J = 1e-160 * rng.normal(size=(200, 3))
    r = rng.normal(size=200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C, _ = coloured_covariance(J, r, np.ones(3), [0, 200], 1)
    assert np.all(np.isfinite(C)) and np.all(C == 0.0)
