"""Scenario sets: currents, T_loss series, sensor noise, Monte Carlo uncertainty.

Checked against their definitions: closed forms for the series, sample
statistics for the random parts (with tolerances from their sampling
distributions), reproducibility from the seed, and the validation messages.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import auvtune as at
import auvtune.scenarios as scen
from auvtune.errors import ValidationError
from auvtune.scenarios import (
    HYDRODYNAMIC,
    SET_FIELDS,
    TLOSS_FIELDS,
    UNCERTAINTY_FIELDS,
    Current,
    ScenarioSet,
    TLoss,
    Uncertainty,
    aggregate,
    load_scenarios,
)

V = at.default_vehicle()
K1, DT = 3001, 0.01


def test_packaged_set_is_32_scenarios_uncertainty_times_disturbances():
    s = load_scenarios()
    assert s.size == 32 and s.uncertainty.samples == 8 and len(s.disturbances) == 4
    arr = s.build(V, K1, DT)
    assert len(arr.vehicles) == 8 and arr.tloss.shape == (32, K1, 6)
    assert arr.current.shape == (32, K1, 3) and arr.noise.shape == (32, K1, 12)
    assert arr.veh_idx.tolist() == [s_ // 4 for s_ in range(32)]
    assert np.array_equal(
        at.engine.vehicle_rows(arr.vehicles[:1]), at.engine.vehicle_rows([V])
    )  # sample 0 is the nominal vehicle
    # scenario s = u * 4 + d: same disturbance for equal d, same vehicle for equal u
    assert np.array_equal(arr.current[1], arr.current[5]) and not np.array_equal(
        arr.current[1], arr.current[2]
    )
    assert s.scenario_names()[5] == "vehicle 1 / head current"


def test_build_is_reproducible_and_noise_is_common_to_candidates():
    s = load_scenarios()
    a = s.build(V, K1, DT)
    scen._SERIES.clear()  # drawn again from the seeds, not the remembered series
    b = s.build(V, K1, DT)
    for f in ("vehicles", "tloss", "current", "noise"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    # scenario s's noise does not depend on how many scenarios there are
    small = ScenarioSet(
        s.name,
        s.description,
        Uncertainty(samples=2, percent=20.0, seed=6),
        s.disturbances,
        s.noise,
    )
    assert np.array_equal(small.build(V, K1, DT).noise, a.noise[:8])
    # the noise has the specified standard deviation in every column (chi-square tolerance,
    # 12 sigma)
    sd = np.array([s.noise.std.get(n, 0.0) for n in at.dynamics.FULL_STATE])
    got = a.noise.reshape(-1, 12).std(axis=0)
    n = a.noise.shape[0] * K1
    assert np.all(np.abs(got / sd - 1) < 12 / math.sqrt(2 * n))


def test_build_remembers_the_series_read_only_but_draws_the_vehicles_anew():
    s = load_scenarios()
    scen._SERIES.clear()
    a = s.build(V, K1, DT)
    other = V.replace(source="another file")  # the same vehicle, read from elsewhere
    b = s.build(other, K1, DT)
    assert b.tloss is a.tloss and b.current is a.current and b.noise is a.noise
    for arr in (a.tloss, a.current, a.noise):
        with pytest.raises(ValueError, match="read-only"):
            arr[0, 0, 0] = 1.0
    # sample 0 is the caller's own vehicle, and every sample names the caller's source
    assert a.vehicles[0] is V and b.vehicles[0] is other
    assert {v.source for v in b.vehicles} == {"another file"}
    b.names.append("changed")  # a caller's list, not the next caller's
    assert len(s.build(V, K1, DT).names) == 32
    # what decides the series is in the key: another grid, another seed
    assert s.build(V, 301, DT).noise.shape == (32, 301, 12)
    reseeded = ScenarioSet(
        s.name, s.description, s.uncertainty, s.disturbances, type(s.noise)(s.noise.std, 1)
    )
    assert not np.array_equal(reseeded.build(V, K1, DT).noise, a.noise)


def test_uniform_uncertainty_within_percent_zero_stays_zero_and_seeded():
    u = Uncertainty(samples=300, percent=15.0, seed=3, include_nominal=False)
    vs = u.sample(V)
    for p in HYDRODYNAMIC:
        nom = getattr(V, p)
        x = np.array([getattr(v, p) for v in vs])
        if nom == 0:
            assert np.all(x == 0)
            continue
        d = x / nom - 1
        assert np.all(np.abs(d) <= 0.15 + 1e-12)
        # uniform on [-0.15, 0.15]: mean 0 (std 0.087 / sqrt(300) = 0.005), range close to the ends
        assert abs(d.mean()) < 0.03 and d.max() > 0.14 and d.min() < -0.14
    assert all(
        v.g == V.g and v.l_x5 == V.l_x5 for v in vs
    )  # g and the lever arms are not perturbed
    again = Uncertainty(samples=300, percent=15.0, seed=3, include_nominal=False).sample(V)
    assert [v.X_u for v in again] == [v.X_u for v in vs]
    other = Uncertainty(samples=300, percent=15.0, seed=4, include_nominal=False).sample(V)
    assert [v.X_u for v in other] != [v.X_u for v in vs]


def test_covariance_uncertainty_has_the_given_mean_and_covariance():
    names = ["X_u", "X_udot"]
    C = np.array([[0.04, 0.01], [0.01, 0.09]])
    u = Uncertainty(
        samples=4001,
        parameters=tuple(names),
        covariance={"names": names, "mean": [-5.0, 2.0], "matrix": C.tolist()},
        seed=1,
    )
    x = np.array([[v.X_u, v.X_udot] for v in u.sample(V)[1:]])
    assert np.abs(x.mean(axis=0) - [-5.0, 2.0]).max() < 6 * math.sqrt(0.09 / 4000)
    assert np.abs(np.cov(x.T) - C).max() < 0.012  # ~6 standard errors of the sample covariance


def test_uncertainty_from_an_identification_result():
    class FakeEstimator:  # the attributes auvtune.sysid's estimators set
        free_ = ["N_r", "N_v"]
        estimates_ = {"N_r": 1.2, "N_v": 9.5}
        cov_ = np.diag([0.01, 0.25])

    u = Uncertainty.from_estimator(FakeEstimator(), samples=2001, seed=2)
    vs = u.sample(V)
    assert vs[0] is V
    x = np.array([[v.N_r, v.N_v] for v in vs[1:]])
    sd = np.array([0.1, 0.5])  # each parameter to 6 standard errors of its own statistics
    assert np.all(np.abs(x.mean(axis=0) - [1.2, 9.5]) < 6 * sd / math.sqrt(2000))
    np.testing.assert_allclose(x.std(axis=0), sd, rtol=6 / math.sqrt(2 * 2000))
    FakeEstimator.cov_ = np.array([[np.inf, 0], [0, 1.0]])
    with pytest.raises(
        ValidationError,
        match=r"estimator\.cov_ = \[\[inf, 0\.0\], \[0\.0, 1\.0\]\]: expected a finite",
    ):
        Uncertainty.from_estimator(FakeEstimator(), samples=3)


def test_current_series_convention_and_variation():
    c = Current(speed=0.2, direction=90.0, vertical=0.05, amplitude=0.05, period=20.0, phase=0.3)
    s = c.series(K1, DT)
    t = np.arange(K1) * DT
    sp = 0.2 + 0.05 * np.sin(2 * np.pi * t / 20.0 + 0.3)
    np.testing.assert_allclose(s[:, 1], sp, rtol=1e-14)  # 90 deg: flows east
    assert np.abs(s[:, 0]).max() < 1e-15 * 10 and np.all(s[:, 2] == 0.05)
    north = Current(speed=0.3, direction=0.0, turn_rate=2.0).series(K1, DT)
    np.testing.assert_allclose(np.hypot(north[:, 0], north[:, 1]), 0.3, rtol=1e-14)
    np.testing.assert_allclose(
        np.arctan2(north[:, 1], north[:, 0])[:1000], np.deg2rad(2.0 * t[:1000]), atol=1e-12
    )


def test_tloss_series(tmp_path):
    t = np.arange(K1) * DT
    assert np.array_equal(
        TLoss("u", "step", value=-0.1, at=10.0).series(K1, DT),
        np.where(t >= 10.0 - 1e-11, -0.1, 0.0),
    )
    np.testing.assert_allclose(
        TLoss("r", "sine", value=0.1, amplitude=0.3, period=12.0).series(K1, DT),
        0.1 + 0.3 * np.sin(2 * np.pi * t / 12.0),
        rtol=1e-13,
    )
    ou = TLoss("w", "ou", std=0.05, tau=0.5, seed=1).series(200_001, DT)
    assert abs(ou.std() / 0.05 - 1) < 0.05  # correlation time 50 samples: ~4000 independent ones
    lag1 = np.corrcoef(ou[:-1], ou[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-DT / 0.5), abs=2e-3)
    csv = tmp_path / "tl.csv"
    csv.write_text("t,q\n0,0\n10,1\n30,1\n")
    tl = TLoss.from_dict({"axis": "q", "kind": "file", "file": "tl.csv"}, "x", base=tmp_path)
    np.testing.assert_allclose(tl.series(K1, DT), np.interp(t, [0, 10, 30], [0, 1, 1]))


def test_disturbance_case_sums_t_loss_per_axis():
    s = ScenarioSet.from_dict(
        {
            "disturbances": [
                {
                    "name": "two",
                    "t_loss": [
                        {"axis": "u", "value": 0.1},
                        {"axis": "u", "kind": "step", "value": 0.2, "at": 1.0},
                        {"axis": "r", "value": -1},
                    ],
                }
            ]
        }
    )
    tl = s.disturbances[0].tloss_series(301, DT)
    t = np.arange(301) * DT
    np.testing.assert_allclose(tl[:, 0], 0.1 + np.where(t >= 1.0 - 1e-11, 0.2, 0.0))
    assert np.all(tl[:, 5] == -1) and np.all(tl[:, 1:5] == 0)


@pytest.mark.parametrize(
    "table, message",
    [
        ({"uncertainty": {"samples": 0}}, "uncertainty.samples = 0: expected an integer >= 1"),
        (
            {"uncertainty": {"percent": 120}},
            "uncertainty.percent = 120: expected a number in [0, 100) (%) or a table",
        ),
        (
            {"uncertainty": {"parameters": ["g"]}},
            "uncertainty.parameters = ['g']: expected 'hydrodynamic' or a list of items, "
            "each a vehicle coefficient (not g)",
        ),
        ({"noise": {"std": {"psi": -1}}}, "noise.std.psi = -1: expected a finite number >= 0"),
        ({"noise": {"std": {"yaw": 1}}}, "noise.std.yaw = 1: expected one of the known keys x_n"),
        (
            {"disturbances": [{"current": {"speed": -1}}]},
            "disturbances[0].current.speed = -1: expected a finite number >= 0 (m/s",
        ),
        ({"disturbances": [{"t_loss": [{"axis": "x"}]}]}, "disturbances[0].t_loss[0].axis = 'x'"),
        (
            {"disturbances": [{"t_loss": [{"axis": "u", "kind": "ou", "tau": 0}]}]},
            "t_loss[0].tau = 0: expected a finite number > 0 (s)",
        ),
        ({"disturbances": []}, "expected a non-empty array of tables"),
        ({"colour": 1}, "set.toml: colour = 1: expected one of the known keys name, description"),
    ],
)
def test_bad_scenario_files_name_the_field(table, message):
    with pytest.raises(ValidationError) as ei:
        ScenarioSet.from_dict(table, source="set.toml")
    msg = str(ei.value)
    assert message in msg and msg.startswith("set.toml") and "\n" not in msg


_LEAF = (
    st.booleans()
    | st.integers(-5, 50)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from(["u", "r", "step", "ou", "file", "hydrodynamic", "X_u", "g", ""])
)
_ANY = st.recursive(
    _LEAF,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=6,
)


def _table(keys):
    return st.dictionaries(st.sampled_from(sorted(keys) + ["bogus"]), _ANY, max_size=4)


SCENARIO_TABLES = st.fixed_dictionaries(
    {},
    optional={
        "uncertainty": _table(UNCERTAINTY_FIELDS) | _ANY,
        "noise": st.fixed_dictionaries({}, optional={"std": _table(at.dynamics.FULL_STATE)})
        | _ANY,
        "disturbances": st.lists(
            st.fixed_dictionaries(
                {},
                optional={
                    "current": _table(["speed", "period", "direction"]),
                    "t_loss": st.lists(_table(TLOSS_FIELDS), max_size=2),
                },
            ),
            max_size=2,
        )
        | _ANY,
        "name": _ANY,
    },
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(SCENARIO_TABLES | _table(SET_FIELDS))
def test_any_scenario_table_gives_a_set_or_a_one_line_error(table):
    try:
        s = ScenarioSet.from_dict(table, source="set.toml")
    except ValidationError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("set.toml: "), str(exc)
        return
    assert s.size >= 1


def test_scenario_set_round_trips_through_its_json_record():
    """What a study stores (JSON) rebuilds the same arrays."""
    s = load_scenarios()
    back = ScenarioSet.from_dict(json.loads(json.dumps(s.to_dict())), source="record")
    a, b = s.build(V, 501, DT), back.build(V, 501, DT)
    for f in ("vehicles", "tloss", "current", "noise"):
        assert np.array_equal(getattr(a, f), getattr(b, f))


def test_aggregate_statistics_against_sorting():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 32))
    np.testing.assert_allclose(aggregate(v, "mean"), v.sum(axis=1) / 32)
    assert np.array_equal(aggregate(v, "worst"), np.sort(v, axis=1)[:, -1])
    srt = np.sort(v, axis=1)
    q = 0.9 * 31  # linear interpolation between order statistics
    lo = int(math.floor(q))
    np.testing.assert_allclose(
        aggregate(v, "percentile", 90),
        srt[:, lo] + (q - lo) * (srt[:, lo + 1] - srt[:, lo]),
        rtol=1e-12,
    )
    v[3, 7] = np.inf
    v[4, 0] = np.nan
    out = aggregate(v, "mean")
    assert out[3] == np.inf and out[4] == np.inf and np.isfinite(out[5])
    with pytest.raises(ValidationError, match="statistic = 'median'"):
        aggregate(v, "median")
