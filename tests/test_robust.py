"""Robust tuning: every candidate over a scenario set, ranked by a statistic.

The study's stored figures are checked against simulations run here one
scenario at a time (a batch per scenario, through the public engine calls with
that scenario's vehicle, T_loss, current and noise), aggregated with plain
NumPy: the candidate x scenario index plumbing of the study must reproduce
them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import auvtune as at
from auvtune import search
from auvtune.errors import ValidationError
from auvtune.scenarios import RobustSpec, ScenarioSet, Uncertainty, load_scenarios
from auvtune.thrusters import default_model

V = at.default_vehicle()


def small_set():
    s = load_scenarios()
    return ScenarioSet(
        "small", "", Uncertainty(samples=2, percent=20.0, seed=6), s.disturbances, s.noise
    )


def per_scenario(cfg, params):
    """sae (N, S) of candidates ``params`` by one engine call per scenario."""
    ev = search.Evaluator(dataclasses.replace(cfg, robust=None))
    arr = cfg.robust.scenarios.build(cfg.vehicle, ev.refs[0].steps, ev.refs[0].dt)
    out = np.zeros((len(params), arr.S))
    for s in range(arr.S):
        kw = dict(environment=arr.scenario(s), settings=cfg.settings)
        if cfg.subsystem == "surge":
            r = at.simulate_surge(
                cfg.vehicle, at.design_pi(cfg.vehicle, params[:, 0], params[:, 1]), ev.refs, **kw
            )
        else:
            r = at.simulate_smc(
                cfg.vehicle,
                at.design_smc(cfg.vehicle, cfg.subsystem, params),
                ev.refs,
                eta=cfg.eta,
                phi=cfg.phi,
                **kw,
            )
        out[:, s] = r.sae
    return out


@pytest.mark.parametrize("statistic", ["mean", "worst", "percentile"])
def test_robust_heading_study_matches_scenario_by_scenario_runs(statistic):
    vt = V.with_thrusters(default_model())
    cfg = search.default_config(
        "heading",
        accuracy=10,
        range=(0, -40),
        vehicle=vt,
        robust=RobustSpec(small_set(), statistic=statistic, percentile=75.0),
    )
    st = search.run_study(cfg, search.MemoryStore(), progress=None, calibrate=False)
    trials = sorted(st.trials(), key=lambda t: t.index)
    params = np.array([t.params for t in trials])
    sae = per_scenario(cfg, params)
    want = {
        "mean": sae.mean(axis=1),
        "worst": sae.max(axis=1),
        "percentile": np.percentile(sae, 75.0, axis=1),
    }[statistic]
    got = np.array([t.sae for t in trials])
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert st.best().sae == pytest.approx(want.min(), rel=1e-12)
    # the study records its scenarios: the definition and what was drawn
    rec = st.info.config["robust"]
    assert rec["statistic"] == statistic and len(rec["scenario_table"]) == 8
    assert rec["scenarios"]["uncertainty"]["percent"] == 20.0
    assert "thruster_model" in st.info.config["vehicle"]["toml"]


def test_a_robust_study_ranked_by_another_statistic_takes_the_same_runs():
    """The report's mean and worst-case sweeps run the same candidates in the same
    scenarios: the second study simulates nothing and stores exactly what simulating would
    give; a study over other scenarios simulates its own."""
    from auvtune.search import evaluate

    vt = V.with_thrusters(default_model())

    def study(statistic, scenarios=None):
        cfg = search.default_config(
            "heading",
            accuracy=10,
            range=(0, -40),
            refine=None,
            vehicle=vt,
            robust=RobustSpec(scenarios or small_set(), statistic=statistic),
        )
        return search.run_study(cfg, search.MemoryStore(), progress=None, calibrate=False)

    def rows(st):
        return [repr(t.as_dict()) for t in sorted(st.trials(), key=lambda t: t.index)]

    evaluate.forget_same_runs()
    mean, worst = study("mean"), study("worst")
    assert mean.stats["simulate_s"] > 0 and worst.stats["simulate_s"] == 0.0
    evaluate.forget_same_runs()  # the same study simulated afresh
    fresh = study("worst")
    assert fresh.stats["simulate_s"] > 0 and rows(worst) == rows(fresh)
    assert rows(mean) != rows(worst)
    s = small_set()
    other = dataclasses.replace(s, uncertainty=dataclasses.replace(s.uncertainty, seed=7))
    assert study("worst", other).stats["simulate_s"] > 0


def test_robust_surge_study_and_the_nominal_identity_is_unchanged():
    nominal = search.default_config("surge", accuracy=20, range=(0.0, 40.0))
    robust = nominal.replace(robust=RobustSpec(small_set()))
    assert "robust" not in nominal.to_dict() and nominal.identity() != robust.identity()
    st = search.run_study(robust, search.MemoryStore(), progress=None, calibrate=False)
    trials = [t for t in sorted(st.trials(), key=lambda t: t.index) if t.status == "ok"]
    assert len(trials) >= 3
    params = np.array([t.params for t in trials])
    np.testing.assert_allclose(
        [t.sae for t in trials], per_scenario(robust, params).mean(axis=1), rtol=1e-12
    )
    # a study reloaded from its record evaluates the same (scenarios rebuilt from the stored
    # definition)
    again = search.StudyConfig.from_dict(st.info.config, source="record")
    assert again.identity() == robust.identity()


def test_a_candidate_diverging_in_some_scenarios_is_not_robust():
    """K_p = 2 zeta omega (m - X_udot) + X_u is designed on the nominal m - X_udot = 8 kg; the
    sampled-data loop goes unstable near K_p dt / (m - X_udot) = 2. zeta = 90, omega = 1 is stable
    on the nominal vehicle (1435 N s/m) but not on vehicle sample 1 (m - X_udot = 6.66 kg)."""
    robust = search.default_config(
        "surge",
        grid=search.GridSpec(
            1.0,
            (0.0, 1.0),
            "product",
            "none",
            params={"zeta_s": (80.0, 90.0, 10.0), "omega_ns": (1.0, 1.0, 1.0)},
        ),
        robust=RobustSpec(small_set()),
    )
    st = search.run_study(robust, search.MemoryStore(), progress=None, calibrate=False)
    by = {t.params: t for t in st.trials()}
    assert by[(80.0, 1.0)].status == "ok"
    t = by[(90.0, 1.0)]
    assert t.status == "diverged" and t.sae is None
    assert t.reason.startswith("diverged in 4 of 8 scenarios (first: vehicle 1 / still water")
    nominal = search.run_study(
        dataclasses.replace(robust, robust=None),
        search.MemoryStore(),
        progress=None,
        calibrate=False,
    )
    assert {x.params: x.status for x in nominal.trials()}[(90.0, 1.0)] == "ok"


def test_robust_study_files_are_validated(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text(
        'subsystem = "heading"\n[grid]\naccuracy = 10.0\nrange = [0.0, -40.0]\n'
        '[robust]\nscenarios = "realistic"\nstatistic = "median"\n'
    )
    with pytest.raises(
        ValidationError,
        match=r"robust.statistic = 'median': expected one of 'mean', 'worst', 'percentile'",
    ):
        search.load_config(f)
    f.write_text(
        'subsystem = "heading"\n[grid]\naccuracy = 10.0\nrange = [0.0, -40.0]\n'
        '[robust]\nscenarios = "missing.toml"\n'
    )
    with pytest.raises(ValidationError, match=r"scenario file = .*missing.toml.*\(not found\)"):
        search.load_config(f)
    (tmp_path / "set.toml").write_text("[uncertainty]\nsamples = 2\npercent = 10.0\n")
    f.write_text(
        'subsystem = "heading"\n[grid]\naccuracy = 10.0\nrange = [0.0, -40.0]\n'
        '[robust]\nscenarios = "set.toml"\nstatistic = "worst"\n'
    )
    cfg = search.load_config(f)
    assert cfg.robust.scenarios.size == 2 and cfg.robust.statistic == "worst"


def test_run_scenarios_is_one_scenario_major_batch_of_the_single_run_path():
    """run_scenarios' runs are those of simulation.simulate, one scenario at a time."""
    vt = V.with_thrusters(default_model())
    cfg = search.default_config(
        "heading", accuracy=10, range=(0, -40), vehicle=vt, robust=RobustSpec(small_set())
    )
    ev = search.Evaluator(cfg)
    arr = ev.scenario_arrays()
    assert ev.scenario_arrays() is arr  # built once
    P = np.array([[0.0, -30.0, -40.0], [0.0, -10.0, -20.0], [0.0, 0.0, -10.0]])
    run = search.run_scenarios(ev, P)
    assert isinstance(run, search.ScenarioRun) and run.arrays is arr
    assert (run.N, run.S, len(run.result)) == (3, arr.S, 3 * arr.S)
    assert run.failed.tolist() == [False, False, True]  # two zeros: the design is refused
    assert run.reasons()[2].startswith("design failed: ") and run.reasons()[0] is None
    assert set(run.seconds) == {"design", "simulate"}
    sae = run.per_candidate(run.result.sae)
    assert sae.shape == (3, arr.S)
    assert run.per_candidate(run.result.thrust_peak).shape == (3, arr.S, 5)
    want = per_scenario(cfg, P[:2])
    np.testing.assert_array_equal(sae[:2], want)  # the same arithmetic, bit for bit
    with pytest.raises(ValidationError, match="robust = None: expected a robust study"):
        search.Evaluator(dataclasses.replace(cfg, robust=None)).scenario_arrays()
