"""Grey-box identification: models, estimators, intervals, identifiability, Table 1.

Truths are independent of the code under test: the parameters that generated a
synthetic experiment, exact discretisations of the linear rows, an ordinary
least-squares regression written here with numpy, and hand-computed fit values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvtune import sysid
from auvtune.errors import LogError, ValidationError
from auvtune.sysid import Experiment


# ------------------------------------------------------------------ fit measure
def test_fit_percent_is_matlab_compare_on_hand_computed_cases():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    # ||y - yhat|| = 1, ||y - mean|| = sqrt(2.25 + 0.25 + 0.25 + 2.25) = sqrt(5)
    assert sysid.fit_percent(y, [1, 2, 3, 5]) == pytest.approx(
        100 * (1 - 1 / math.sqrt(5)), abs=1e-12
    )
    assert sysid.fit_percent(y, y) == 100.0
    assert sysid.fit_percent(y, np.full(4, 2.5)) == pytest.approx(0.0, abs=1e-12)
    # worse than the mean is negative, as Table 1's initial models (-16.8 %)
    assert sysid.fit_percent(y, -y) == pytest.approx(
        100 * (1 - math.sqrt(120) / math.sqrt(5)), abs=1e-12
    )
    two = sysid.fit_percent(np.column_stack([y, 2 * y]), np.column_stack([[1, 2, 3, 5], 2 * y]))
    np.testing.assert_allclose(two, [100 * (1 - 1 / math.sqrt(5)), 100.0], atol=1e-12)
    assert math.isnan(sysid.fit_percent(np.ones(3), np.ones(3)))


# ------------------------------------------------------------------ experiments vs exact solutions
def test_surge_experiment_matches_the_exact_discretisation(vehicle):
    e = sysid.experiment("surge", excitation="steps", duration=20, rate=50, noise=0.0, seed=4)
    m_u = vehicle.m - vehicle.X_udot
    lam, dt = vehicle.X_u / m_u, e.dt
    a = math.exp(lam * dt)
    u = np.zeros(e.samples)
    for k in range(e.samples - 1):  # eq. (2), input held over the interval
        u[k + 1] = a * u[k] + (a - 1) / lam * e.tau[k, 0] / m_u
    assert np.ptp(e.tau[:, 0]) > 0
    np.testing.assert_allclose(e.outputs["u"], u, atol=1e-9)


def test_yaw_experiment_matches_the_exact_solution(vehicle):
    e = sysid.experiment("yaw", excitation="multisine", duration=20, rate=20, noise=0.0, seed=5)
    ize = vehicle.I_z - vehicle.N_rdot
    lam, dt = vehicle.N_r / ize, e.dt
    a = math.exp(lam * dt)
    r = np.zeros(e.samples)
    psi = np.zeros(e.samples)
    for k in range(e.samples - 1):
        rss = -e.tau[k, 5] / vehicle.N_r
        r[k + 1] = rss + (r[k] - rss) * a
        psi[k + 1] = psi[k] + rss * dt + (r[k] - rss) * (a - 1) / lam
    np.testing.assert_allclose(e.outputs["r"], r, atol=1e-8)
    np.testing.assert_allclose(e.outputs["psi"], psi, atol=1e-8)


def test_experiment_noise_has_the_stated_level():
    e = sysid.experiment("diving", duration=120, noise="realistic", seed=6)
    for o in ("w", "q", "theta", "z_n"):
        resid = e.outputs[o] - e.truth["outputs"][o]
        assert np.std(resid) == pytest.approx(sysid.REALISTIC_NOISE[o], rel=0.05)
    assert sysid.REALISTIC_NOISE["psi"] == pytest.approx(math.radians(0.5))


# ------------------------------------------------------------------ noise-free recovery
#: In the full suite only: pem on the one-axis models, which the pem tests below cover, and
#: heading's sim, which its pem case and the other models' sim cases cover.
SLOW_CASES = {(m, "pem") for m in ("surge", "heave", "roll", "pitch", "yaw")} | {
    ("heading", "sim")
}
CASES = [
    pytest.param(m, meth, marks=pytest.mark.slow) if (m, meth) in SLOW_CASES else (m, meth)
    for m in ("surge", "heave", "roll", "pitch", "yaw", "heading", "diving")
    for meth in ("sim", "pem")
]


@pytest.fixture(scope="module")
def clean_experiments():
    return {
        m: sysid.experiment(m, duration=60, rate=50, noise=0.0, seed=11)
        for m in sysid.model_names()
    }


@pytest.mark.parametrize("model,method", CASES)
def test_noise_free_recovery_from_table1_initial_guesses(
    model, method, clean_experiments, accuracy
):
    m = sysid.get_model(model)
    exp = clean_experiments[model]
    initial = {p: m.table1["initial"][p] for p in m.free if p in m.table1["initial"]}
    est = sysid.ESTIMATORS[method](model, initial=initial).fit([exp])
    truth = exp.truth["parameters"]
    assert set(est.estimates_) == set(m.free)
    worst = max(abs(v - truth[k]) / abs(truth[k]) for k, v in est.estimates_.items())
    accuracy(f"sysid noise-free {model} {method}: max relative error", worst, 1e-4)
    assert all(est.identifiable_.values()) and not est.warnings_
    assert min(est.fit_.values()) > 99.99


def test_pem_with_a_longer_horizon_and_several_experiments(accuracy):
    exps = [
        sysid.experiment("pitch", duration=30, noise=0.0, seed=s, excitation=x)
        for s, x in ((1, "prbs"), (2, "multisine"))
    ]
    est = sysid.PredictionErrorEstimator(
        "pitch", horizon=5, initial={"M_q": 0.13, "M_qdot": 0.13}
    ).fit(exps)
    truth = exps[0].truth["parameters"]
    worst = max(abs(v - truth[k]) / abs(truth[k]) for k, v in est.estimates_.items())
    accuracy("sysid noise-free pitch pem k=5, two experiments", worst, 1e-4)
    sim = sysid.SimulationErrorEstimator("pitch", initial={"M_q": 0.13, "M_qdot": 0.13}).fit(exps)
    assert len(sim.x0_) == 2 and len(sim.fit_per_experiment_) == 2


# ------------------------------------------------------------------ intervals under noise
def _coverage(model, n, duration):
    hits = {"sim": [], "pem": []}
    for seed in range(n):
        exp = sysid.experiment(model, duration=duration, rate=50, noise="realistic", seed=seed)
        truth = exp.truth["parameters"]
        for meth in ("sim", "pem"):
            est = sysid.ESTIMATORS[meth](model).fit([exp])
            hits[meth].append(
                [est.conf_int_[p][0] <= truth[p] <= est.conf_int_[p][1] for p in est.free_]
            )
    return {k: np.mean(v, axis=0) for k, v in hits.items()}, sysid.get_model(model).free


@pytest.mark.slow
@pytest.mark.parametrize("model", ["surge", "yaw"])
def test_simulation_error_intervals_cover_the_truth(model, capsys):
    """100 seeded trials with the stated realistic noise (0.01 m/s, 0.01 rad/s, 0.5 deg)."""
    rates, free = _coverage(model, 100, 30.0)
    with capsys.disabled():
        print(
            f"\n95 % interval coverage, {model}, 100 trials: "
            + "; ".join(
                f"{m}: " + ", ".join(f"{p} {r:.2f}" for p, r in zip(free, rates[m])) for m in rates
            )
        )
    for p, r in zip(free, rates["sim"]):
        assert 0.90 <= r <= 0.99, (p, r)
    # the pem-like intervals are not calibrated (errors-in-variables, correlated residuals)
    assert any(abs(r - 0.95) > 0.04 for r in rates["pem"])


def test_pem_is_one_step_least_squares(accuracy):
    """k = 1 on the linear surge row is an ordinary regression of y[k+1] on (y[k], X[k])."""
    e = sysid.experiment("surge", duration=30, noise="realistic", seed=21)
    est = sysid.PredictionErrorEstimator("surge").fit([e])
    y, X = e.outputs["u"], e.tau[:, 0]
    (a_ols, b_ols), *_ = np.linalg.lstsq(np.column_stack([y[:-1], X[:-1]]), y[1:], rcond=None)
    m_u = 10.0 - est.estimates_["X_udot"]
    h = e.dt * est.estimates_["X_u"] / m_u  # one RK4 step of u' = lam u + X / m_u
    a = 1 + h + h**2 / 2 + h**3 / 6 + h**4 / 24
    b = e.dt / m_u * (1 + h / 2 + h**2 / 6 + h**3 / 24)
    accuracy("sysid pem k=1 vs numpy OLS: a", abs(a - a_ols), 1e-9)
    accuracy("sysid pem k=1 vs numpy OLS: b", abs(b - b_ols) / b_ols, 1e-7)


@pytest.mark.slow
def test_pem_bias_is_the_errors_in_variables_attenuation():
    """With noisy regressors OLS shrinks a towards 0 by var(u) / (var(u) + sigma^2)
    (to first order): predicted from the noise-free moments, it is what pem returns."""
    sigma = 0.02
    pred, got, sim = [], [], []
    for seed in range(8):
        e = sysid.experiment("surge", duration=30, noise=sigma, seed=seed)
        u, X = e.truth["outputs"]["u"], e.tau[:, 0]
        G = np.array(
            [
                [u[:-1] @ u[:-1] + sigma**2 * (len(u) - 1), u[:-1] @ X[:-1]],
                [u[:-1] @ X[:-1], X[:-1] @ X[:-1]],
            ]
        )
        a_pred, _ = np.linalg.solve(G, [u[:-1] @ u[1:], X[:-1] @ u[1:]])
        pred.append(math.log(a_pred) / e.dt)
        p = sysid.PredictionErrorEstimator("surge").fit([e]).estimates_
        got.append(p["X_u"] / (10 - p["X_udot"]))
        s = sysid.SimulationErrorEstimator("surge").fit([e]).estimates_
        sim.append(s["X_u"] / (10 - s["X_udot"]))
    lam = -5.0 / 8.0
    assert np.mean(got) < lam * 1.1  # biased to more damping by > 10 %
    assert np.mean(got) == pytest.approx(np.mean(pred), rel=0.03)
    assert np.mean(sim) == pytest.approx(lam, rel=0.003)  # the simulation error is not biased


# ------------------------------------------------------------------ identifiability
def test_freeing_both_members_of_a_pair_gives_the_combination():
    exp = sysid.experiment("yaw", duration=60, noise="realistic", seed=2)
    est = sysid.SimulationErrorEstimator(
        "yaw", free=["I_z", "N_r", "N_rdot"], initial={"I_z": 0.5, "N_r": 1.0, "N_rdot": 1.0}
    ).fit([exp])
    assert est.identifiable_ == {"I_z": False, "N_r": True, "N_rdot": False}
    assert math.isinf(est.std_errors_["I_z"]) and math.isinf(est.std_errors_["N_rdot"])
    assert est.estimates_["I_z"] == pytest.approx(
        0.5, abs=0.05
    )  # kept near its start, not drifting
    text = " ".join(est.warnings_)
    assert "I_z, N_rdot cannot be told apart" in text and "only I_z - N_rdot" in text
    c = est.combinations_["I_z - N_rdot"]
    assert c["identifiable"] and abs(c["estimate"] - (0.015 - 0.5)) < 4 * c["std_error"] < 0.01
    assert abs(est.estimates_["N_r"] - 1.3) < 4 * est.std_errors_["N_r"]


def test_an_axis_the_input_never_excites_is_reported():
    exp = sysid.experiment("pitch", duration=60, noise="realistic", seed=3, amplitude={"M": 0.0})
    est = sysid.SimulationErrorEstimator("pitch").fit([exp])
    assert not any(est.identifiable_.values())
    assert all(math.isinf(s) for s in est.std_errors_.values())
    assert est.warnings_[0].startswith("input M is zero in every experiment")
    assert any("not identifiable" in w for w in est.warnings_)


def test_diving_pitch_needs_differential_thrust():
    exp = sysid.experiment("diving", duration=60, noise="realistic", seed=4, amplitude={"M": 0.0})
    est = sysid.SimulationErrorEstimator("diving").fit([exp])
    assert est.identifiable_["Z_w"] and est.identifiable_["Z_wdot"]
    assert not est.identifiable_["M_w"] and not est.identifiable_["M_qdot"]
    # the pitch terms end far along the ratio-only direction (I_y - M_qdot in the
    # hundreds of thousands): they are said to be arbitrary, the heave terms are not
    assert set(est.drifted_) == {"M_q", "M_qdot", "M_w", "z_b"}
    assert abs(est.estimates_["M_qdot"] - 0.35) > sysid.estimators.DRIFT_FACTOR * 0.35
    note = next(w for w in est.warnings_ if "are not determined by the logs" in w)
    assert note.startswith("M_q, M_qdot, M_w, z_b = ") and "--free" in note


def test_an_undetermined_estimate_near_its_start_is_not_called_arbitrary():
    # the pair I_z, N_rdot: the fit moves it back along the undetermined direction
    exp = sysid.experiment("yaw", duration=60, noise="realistic", seed=2)
    est = sysid.SimulationErrorEstimator(
        "yaw", free=["I_z", "N_r", "N_rdot"], initial={"I_z": 0.5, "N_r": 1.0, "N_rdot": 1.0}
    ).fit([exp])
    assert not est.identifiable_["I_z"] and est.drifted_ == []
    assert not any("not determined by the logs" in w for w in est.warnings_)


def test_heading_as_printed_determines_two_combinations(accuracy):
    """Table 1's heading row frees Y_r, Y_v, Y_vdot, N_v: from r and psi only two
    combinations of them are determined."""
    exp = sysid.experiment("heading", duration=60, noise=0.0, seed=2)
    free = ["Y_r", "Y_v", "Y_vdot", "N_v"]
    start = {"Y_r": -0.7, "Y_v": -14.0, "Y_vdot": 4.0, "N_v": 13.0}
    est = sysid.SimulationErrorEstimator("heading", free=free, initial=start).fit([exp])
    info = est.identifiability_
    assert info["n_parameters"] - info["rank"] == 2
    assert not any(est.identifiable_.values())
    text = " ".join(est.warnings_)
    assert "Y_v / (m - Y_vdot)" in text and "Y_r N_v / (m - Y_vdot)" in text
    a = est.combinations_["Y_v / (m - Y_vdot)"]
    c = est.combinations_["Y_r N_v / (m - Y_vdot)"]
    accuracy("sysid heading combination Y_v/(m - Y_vdot)", abs(a["estimate"] / -2.5 - 1), 1e-4)
    accuracy("sysid heading combination Y_r N_v/(m - Y_vdot)", abs(c["estimate"] / -2.5 - 1), 1e-4)


def test_bounds_are_respected_and_a_bound_estimate_is_flagged():
    exp = sysid.experiment("yaw", duration=30, noise="realistic", seed=7)
    est = sysid.SimulationErrorEstimator(
        "yaw", bounds={"N_r": (0.5, 1.2)}, initial={"N_r": 1.0}
    ).fit([exp])
    assert est.estimates_["N_r"] == pytest.approx(1.2)
    assert any("at its bound" in w for w in est.warnings_)
    # the literal reading: I_z - N_rdot < 0 must not be excluded by default bounds
    est = sysid.SimulationErrorEstimator("yaw").fit([exp])
    assert est.combinations_["I_z - N_rdot"]["estimate"] < 0
    with pytest.raises(ValidationError, match=r"initial\.N_r = 1\.3: expected within its bounds"):
        sysid.SimulationErrorEstimator("yaw", bounds={"N_r": (2, 3)}).fit([exp])
    with pytest.raises(
        ValidationError, match=r"free = \['N_v'\]: expected .*a parameter of model yaw"
    ):
        sysid.SimulationErrorEstimator("yaw", free=["N_v"]).fit([exp])


def test_estimator_interface():
    exp = sysid.experiment("surge", duration=20, noise="realistic", seed=8)
    est = sysid.SimulationErrorEstimator("surge", max_nfev=50)
    assert est.get_params()["max_nfev"] == 50 and est.get_params()["initial_state"] == "estimate"
    with pytest.raises(ValidationError, match="not fitted"):
        est.score([exp])
    assert est.fit([exp]) is est
    for name in (
        "estimates_",
        "std_errors_",
        "conf_int_",
        "cov_",
        "fit_",
        "initial_fit_",
        "noise_std_",
        "identifiability_",
        "combinations_",
        "vehicle_",
        "n_simulations_",
        "n_engine_calls_",
    ):
        assert hasattr(est, name), name
    assert est.cov_.shape == (2, 2)
    np.testing.assert_allclose(np.sqrt(np.diag(est.cov_)), list(est.std_errors_.values()))
    assert est.noise_std_["u"] == pytest.approx(0.01, rel=0.1)
    assert est.score([exp]) == pytest.approx(est.fit_["u"])
    pred = est.predict([exp])[0]["u"]
    assert sysid.fit_percent(exp.outputs["u"], pred) == pytest.approx(est.fit_["u"], abs=1e-6)
    assert est.vehicle_.X_u == est.estimates_["X_u"]
    with pytest.raises(ValidationError, match="model = 'swim'"):
        sysid.get_model("swim")


def test_model_definitions_are_consistent():
    assert sysid.model_names() == ("surge", "heave", "roll", "pitch", "yaw", "heading", "diving")
    for name in sysid.model_names():
        m = sysid.get_model(name)
        assert set(m.free) <= set(m.parameters) and set(m.outputs) <= set(m.states)
        assert set(m.table1["initial"]) == set(m.table1["params"]) == set(m.table1["final"])
        assert set(m.table1["fit"]) == {"sim", "nlgreyest", "pem"}
    exp = Experiment(t=np.arange(30) * 0.1, tau=np.zeros((30, 6)), outputs={"u": np.zeros(30)})
    with pytest.raises(
        LogError, match=r"outputs\.r = <missing>: expected the outputs of model yaw"
    ):
        sysid.SimulationErrorEstimator("yaw").fit([exp])


# ------------------------------------------------------------------ Table 1
def test_reproduce_table1_returns_the_rows_as_data():
    out = sysid.reproduce_table1(seed=3, models=["surge", "roll"], duration=40)
    assert [r["model"] for r in out["rows"]] == ["surge", "roll"]
    surge, roll = out["rows"]
    assert surge["paper_fit"] == {"sim": -16.8, "nlgreyest": 99.7, "pem": 99.7}
    assert surge["initial"] == {"X_u": -3.0, "X_udot": 3.0}
    for p, v in surge["estimates"]["sim"].items():
        assert abs(v - surge["true"][p]) < 4 * surge["std_errors"]["sim"][p]
    assert (
        surge["fit_mean"]["nlgreyest"] > 95
        and surge["fit_mean"]["sim"] < surge["fit_mean"]["nlgreyest"]
    )
    assert roll["free"] == ["K_p", "K_pdot", "z_b"] and roll["held"] == {"I_x": 0.001}
    assert roll["combinations"]["I_x - K_pdot"]["true"] == pytest.approx(0.001 - 0.4)
    assert abs(roll["combinations"]["I_x - K_pdot"]["sim"] - (0.001 - 0.4)) < 0.01
    assert set(roll["fit"]["nlgreyest"]) == {"p", "phi"}
    # the two key sets a row holds, each named in the result's own words
    assert set(surge["fit"]) == set(surge["paper_fit"]) == {"sim", "nlgreyest", "pem"}
    assert set(surge["estimates"]) == set(surge["covered"]) == {"sim", "pem"}
    assert "sim (the model at the initial guesses), nlgreyest" in out["keys"]
    assert "sim (the simulation-error estimator) and pem" in out["keys"]


def test_search_delay_finds_the_samples_by_which_the_vehicle_acts_late():
    """The log's commands lead the motion by 3 samples (the vehicle acts on each 0.15 s
    late): every delay from 0 to 0.3 s is tried, and 0.15 s fits best."""
    import dataclasses

    e = sysid.experiment("yaw", duration=40.0, rate=20.0, noise=0.0, seed=4)
    k = 3
    # what was commanded k samples before each motion sample: the inputs run ahead
    lead = np.concatenate([e.tau[k:], np.repeat(e.tau[-1:], k, axis=0)])
    late = dataclasses.replace(e, tau=lead)
    best, searched, res = sysid.search_delay([late], "yaw", method="sim", max_delay=0.3)
    delays = [d for d, _ in searched]
    assert delays == pytest.approx([0.05 * i for i in range(7)])
    assert best == pytest.approx(k * e.dt)
    fits = dict(searched)
    assert fits[best] > 99.0 and all(f < fits[best] - 1.0 for d, f in searched if d != best)
    assert np.mean(list(res["fit"]["sim"].values())) == fits[best]  # the fit at that delay
    with pytest.raises(ValidationError, match="max_delay = -1"):
        sysid.search_delay([late], "yaw", max_delay=-1.0)
