"""The Environment of a batch: refused inputs answered in one line, scenario layouts equal.

Every bad field is a :class:`ValidationError` whose message is one line naming
the field; the engine adds what only it knows (the sample count). A scenario
set's ``environment(N)`` (N candidates x every scenario in one call) must give
exactly the runs of ``scenario(s)``, one scenario at a time.
"""

from __future__ import annotations

import numpy as np
import pytest

import auvtune as at
from auvtune.errors import ValidationError
from auvtune.scenarios import ScenarioSet, Uncertainty, load_scenarios
from auvtune.thrusters import default_model

V = at.default_vehicle()
K1 = at.reference.schedule("heading").steps


def one_line(exc_info, *words):
    text = str(exc_info.value)
    assert "\n" not in text, text
    for w in words:
        assert w in text, (w, text)


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(tloss=np.zeros((K1, 3))), ["environment.tloss", "(E, K+1, 6)"]),
        (dict(tloss=np.zeros((2, 3, K1, 6))), ["environment.tloss", "of shape (6,)"]),
        (dict(current=[0.1, 0.2]), ["environment.current", "NED current (m/s)"]),
        (dict(current=[np.nan, 0, 0]), ["environment.current = [nan, 0, 0]", "finite"]),
        (dict(tloss=[0, 0, np.inf, 0, 0, 0]), ["environment.tloss", "finite"]),
        (dict(noise=np.zeros(12)), ["environment.noise", "(K+1, 12) or (E, K+1, 12)"]),
        (dict(noise=np.full((K1, 12), np.nan)), ["environment.noise", "finite"]),
        (dict(current="north"), ["environment.current = 'north'"]),
        (dict(vehicles=[1, 2]), ["environment.vehicles", "Vehicles"]),
        (dict(vehicles=[]), ["environment.vehicles = []"]),
        (dict(vehicles=np.zeros((0, 23))), ["environment.vehicles"]),
        (dict(veh_idx=[0, 1]), ["environment.veh_idx = [0, 1]", "< 1"]),
        (dict(vehicles=(V, V), veh_idx=[0, 2]), ["environment.veh_idx", "< 2"]),
        (dict(veh_idx=[-1]), ["environment.veh_idx = [-1]", "integers >= 0"]),
        (dict(veh_idx=[0.5]), ["environment.veh_idx = [0.5]", "integers"]),
        (dict(veh_idx=[True]), ["environment.veh_idx = [True]"]),
        (
            dict(tloss=np.zeros((2, K1, 6)), dist_idx=[0, 2]),
            ["environment.dist_idx = [0, 2]", "< 2"],
        ),
        (dict(dist_idx=[1]), ["environment.dist_idx = [1]", "< 1"]),
        (
            dict(tloss=np.zeros((2, K1, 6)), noise=np.zeros((3, K1, 12))),
            ["environment.tloss, current, noise = [2, 3]", "common number of rows"],
        ),
        (dict(thrusters=True), ["environment.thrusters = True", "ThrusterModel"]),
        (dict(thrusters="t200"), ["environment.thrusters = 't200'"]),
    ],
)
def test_bad_fields_are_one_line_errors(kw, words):
    with pytest.raises(ValidationError) as e:
        at.Environment(**kw)
    one_line(e, *words)


def test_engine_checks_samples_and_runs():
    d = at.design_smc(V, "heading", [[0, -39, -40]])
    ref = at.reference.schedule("heading")
    with pytest.raises(ValidationError) as e:
        at.simulate_smc(V, d, ref, environment=at.Environment(tloss=np.zeros((10, 6))))
    one_line(e, "environment.tloss shape = (10, 6)", f"({K1}, 6)")
    with pytest.raises(ValidationError) as e:  # 3 vehicles, 1 run, no index
        at.simulate_smc(V, d, ref, environment=at.Environment(vehicles=(V, V, V)))
    one_line(e, "vehicles", "expected 1, 1 or an index array")
    with pytest.raises(ValidationError) as e:
        at.simulate_smc(V, d, ref, environment=at.Environment(vehicles=np.zeros((1, 5))))
    one_line(e, "environment.vehicles shape = (1, 5)")
    with pytest.raises(ValidationError) as e:
        at.simulate_smc(V, d, ref, environment={"current": [0.1, 0, 0]})
    one_line(e, "environment = ", "an Environment")


def test_open_loop_refuses_noise_and_thrusters():
    tau = np.zeros((101, 6))
    with pytest.raises(ValidationError) as e:
        at.simulate_open_loop(V, tau, 0.01, environment=at.Environment(noise=np.zeros((101, 12))))
    one_line(e, "environment.noise", "open-loop")
    with pytest.raises(ValidationError) as e:
        at.simulate_open_loop(V, tau, 0.01, environment=at.Environment(thrusters=default_model()))
    one_line(e, "environment.thrusters", "None or False")
    # ideal thrusters (False) and a current are an open loop's conditions
    x, _, st = at.simulate_open_loop(
        V, tau, 0.01, environment=at.Environment(thrusters=False, current=[0.1, 0, 0])
    )
    assert st[0] == 0 and x[0, 0] > 0


def test_fields_are_coerced_copies():
    cur = np.array([0.1, 0.0, 0.0])
    env = at.Environment(current=cur, veh_idx=[0.0, 0.0], vehicles=[V])
    cur[0] = 5.0
    assert env.current[0] == 0.1 and env.veh_idx.dtype == np.int64
    assert env.vehicles == (V,) and env.rows == 1
    assert at.NOMINAL.vehicles is None and at.NOMINAL.thrusters is None


@pytest.mark.parametrize("sub", ["surge", "heading"])
def test_scenario_major_environment_equals_scenario_by_scenario(sub):
    s = load_scenarios()
    scen = ScenarioSet(
        "small", "", Uncertainty(samples=2, percent=20.0, seed=3), s.disturbances, s.noise
    )
    ref = at.reference.smoothed(at.reference.schedule(sub))
    arr = scen.build(V, ref.steps, ref.dt)
    th = default_model()
    if sub == "surge":
        params = np.array([[0.8, 0.6], [1.2, 1.5], [2.0, 3.0]])

        def run(p, env):
            return at.simulate_surge(V, at.design_pi(V, p[:, 0], p[:, 1]), ref, environment=env)
    else:
        params = np.array([[0, -39, -40], [0, -5, -6], [0, -2, -3]], float)

        def run(p, env):
            return at.simulate_smc(V, at.design_smc(V, sub, p), ref, environment=env)

    N = len(params)
    together = run(np.tile(params, (arr.S, 1)), arr.environment(N, thrusters=th))
    for k in range(arr.S):
        alone = run(params, arr.scenario(k, thrusters=th))
        rows = slice(k * N, (k + 1) * N)
        np.testing.assert_array_equal(together.status[rows], alone.status)
        np.testing.assert_array_equal(together.acc[rows], alone.acc)
        np.testing.assert_array_equal(together.thrust_peak[rows], alone.thrust_peak)
        np.testing.assert_array_equal(together.thrust_sq[rows], alone.thrust_sq)
