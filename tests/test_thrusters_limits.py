"""Real thrusters: limits from the T200 curve, lag, saturating allocation.

References, all independent of the kernels: the thrust table read with the csv
module; the lag's interval mean by numerical quadrature; the feasible force
intervals and the allocation under limits by linear programming
(``scipy.optimize.linprog``: the largest scale factor, or the lexicographic
maximum of the fractions met, one LP per priority level).
"""

from __future__ import annotations

import csv
import math
from importlib import resources

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.optimize import linprog

import auvtune as at
from auvtune import reference as R
from auvtune.engine import CombinedDesign, allocate_limited
from auvtune.errors import ValidationError
from auvtune.thrusters import (
    MODEL_KEYS,
    ThrusterModel,
    default_model,
    load_model,
    model_from_dict,
)
from auvtune.vehicle import vehicle_from_dict

V = at.default_vehicle()
T = at.thruster_matrix(V)
TA = at.allocation_matrix(V)
AX = {"X": 0, "Z": 2, "N": 5}


def _table_extremes():
    text = resources.files("auvtune.data").joinpath("t200/t200_16v.csv").read_text()
    rows = list(
        csv.reader(line for line in text.splitlines() if line and not line.startswith("#"))
    )
    kgf = np.array([float(r[1]) for r in rows[1:]])
    return kgf.max() * 9.80665, kgf.min() * 9.80665


# ------------------------------------------------------------------- the model
def test_packaged_model_takes_its_limits_from_the_t200_table():
    fmax, fmin = _table_extremes()
    m = default_model()
    # one limit for every thruster, whatever their number
    assert m.f_max == pytest.approx((fmax,), rel=1e-12) and m.f_min == pytest.approx(
        (fmin,), rel=1e-12
    )
    for n in (5, 6, 8):
        lo, hi = m.limits_for(n)
        assert np.all(hi == m.f_max[0]) and np.all(lo == m.f_min[0]) and lo.shape == (n,)
    assert 51 < fmax < 52 and -40 < fmin < -39.5  # the measured +51.4 N / -39.9 N at 16 V
    assert m.lag > 0 and m.allocation == "priority" and m.priority == ("N", "Z", "X")
    assert load_model("t200") == m


@pytest.mark.parametrize("lag", [0.02, 0.1, 0.5])
def test_lag_coefficients_are_the_exact_discretisation(lag):
    dt = 0.01
    e, g = ThrusterModel(lag=lag).lag_coefficients(dt)
    c, f0 = 3.0, -2.0  # response of T f' = c - f from f0 under a held command c
    resp = lambda t: c + (f0 - c) * math.exp(-t / lag)  # noqa: E731
    assert c + (f0 - c) * e == pytest.approx(resp(dt), rel=1e-14)
    mean = quad(resp, 0.0, dt, epsabs=1e-15, epsrel=1e-14)[0] / dt
    assert c + (f0 - c) * g == pytest.approx(mean, rel=1e-12)
    assert ThrusterModel(lag=0.0).lag_coefficients(dt) == (0.0, 0.0)


def test_force_intervals_map_thrust_limits_through_pinv_not_through_the_input_gains():
    """Hand algebra from eq. (9): N = 0.11 (f4 - f3), f3 = -f4 = -N / 0.22; Z = -(f1 + f2 + f5)
    with K = M = 0: f1 = f2 = -Z / 4, f5 = -Z / 2; X = f3 + f4, f3 = f4 = X / 2. The yaw input gain
    1 / (I_z - N_rdot) = -2.06 is negative, but it plays no part: the limit is on f."""
    m = default_model()
    fmax, fmin = -min(m.f_min), max(m.f_max)  # 40.2, 51.5
    N_lo, N_hi = m.force_interval(TA[:, 5])
    assert (N_lo, N_hi) == pytest.approx(
        (-0.22 * fmax, 0.22 * fmax), rel=1e-12
    )  # the reverse limit binds
    Z_lo, Z_hi = m.force_interval(TA[:, 2])
    assert (Z_lo, Z_hi) == pytest.approx((-2 * fmin, 2 * fmax), rel=1e-12)  # f5 binds both ways
    X_lo, X_hi = m.force_interval(TA[:, 0])
    assert (X_lo, X_hi) == pytest.approx((-2 * fmax, 2 * fmin), rel=1e-12)
    assert 1.0 / V.effective["I_z - N_rdot"] < 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=5, max_size=5), st.floats(1, 80), st.floats(1, 80))
def test_force_interval_against_linprog_and_to_the_last_bit(a, up, down):
    a = np.array(a)
    a[np.abs(a) < 1e-3] = 0.0
    if not np.any(a):
        return
    m = ThrusterModel(f_min=(-down,) * 5, f_max=(up,) * 5)
    lo, hi = m.force_interval(a)
    A = np.concatenate([a[:, None], -a[:, None]])
    b = np.concatenate([np.full(5, up), np.full(5, down)])
    top = linprog([-1.0], A_ub=A, b_ub=b, bounds=[(None, None)])
    bot = linprog([1.0], A_ub=A, b_ub=b, bounds=[(None, None)])
    assert hi == pytest.approx(top.x[0], rel=1e-9) and lo == pytest.approx(bot.x[0], rel=1e-9)
    assert (
        np.all(a * hi <= up)
        and np.all(a * hi >= -down)
        and np.all(a * lo >= -down)
        and np.all(a * lo <= up)
    )


@pytest.mark.parametrize(
    "table, message",
    [
        ({"lag": -0.1}, "v.toml: thruster_model.lag = -0.1: expected a finite number >= 0 (s)"),
        (
            {"allocation": "greedy"},
            "thruster_model.allocation = 'greedy': expected one of 'priority', 'scale'",
        ),
        (
            {"priority": ["N", "X"]},
            "thruster_model.priority = ['N', 'X']: expected a list of 3 distinct items, "
            "each one of 'X', 'Z', 'N'",
        ),
        (
            {"max_forward": -3.0},
            "thruster_model.max_forward = -3.0: expected a finite number >= 0 (N) "
            "or a list of finite numbers >= 0 (N), one per thruster",
        ),
        (
            {"max_reverse": [-1.0, 2.0]},
            "thruster_model.max_reverse = [-1.0, 2.0]: expected a finite number <= 0 (N) "
            "or a list of finite numbers <= 0 (N), one per thruster",
        ),
        ({"speed": 3}, "thruster_model.speed = 3: expected one of the known keys curve, lag"),
        (
            {"curve": "nowhere.csv"},
            "v.toml: thruster_model.curve = 'nowhere.csv': expected one of",
        ),
    ],
)
def test_bad_thruster_tables_name_the_field(table, message):
    with pytest.raises(ValidationError) as ei:
        model_from_dict(table, source="v.toml")
    assert message in str(ei.value) and "\n" not in str(ei.value)


TOML_VALUES = st.recursive(
    st.booleans()
    | st.integers(-100, 100)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from(["t200_16v", "priority", "scale", "N", "Z", "X", "", "x"]),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=8,
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(MODEL_KEYS + ("speed",)), TOML_VALUES))
def test_any_thruster_table_gives_a_model_or_a_one_line_error(table):
    try:
        m = model_from_dict(table, source="v.toml")
    except ValidationError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("v.toml: ")
        return
    assert isinstance(m, ThrusterModel) and model_from_dict(m.to_dict()) == m


def test_force_limits_are_the_force_interval_of_each_demanded_axis():
    m = default_model()
    limits = m.force_limits(TA)
    assert list(limits) == ["X", "Z", "N"]
    for ax, j in AX.items():
        assert limits[ax] == m.force_interval(TA[:, j])


def test_vehicle_file_thruster_table_round_trips_and_is_validated():
    import tomllib

    v = V.with_thrusters(default_model())
    back = vehicle_from_dict(tomllib.loads(v.to_toml()), "v.toml")
    assert back.thrusters == default_model() and back == v.replace(source="v.toml")
    assert back.thrusters is back.thrusters  # read once, at construction
    assert (
        V.thrusters is None and "thruster_model" not in V.to_toml()
    )  # the paper's vehicle stays ideal
    bad = tomllib.loads(v.to_toml())
    bad["thruster_model"]["lag"] = "fast"
    with pytest.raises(
        ValidationError,
        match=r"v\.toml: thruster_model\.lag = 'fast': expected a finite number >= 0 \(s\)",
    ):
        vehicle_from_dict(bad, "v.toml")


# ------------------------------------------------------------- the allocation
def _box(m):
    return np.array(m.f_min), np.array(m.f_max)


def lp_reference(tau_c, m):
    """Independent allocation under limits: LPs over the fractions b of (X, Z, N) met."""
    X, Z, N = tau_c
    D = np.column_stack([TA[:, 0] * X, TA[:, 2] * Z, TA[:, 5] * N])  # f = D b
    lo, hi = _box(m)
    A = np.concatenate([D, -D])
    b = np.concatenate([hi, -lo])
    if m.allocation == "scale":  # one factor for the whole demand
        r = linprog(
            [-1.0],
            A_ub=np.concatenate([D.sum(1, keepdims=True), -D.sum(1, keepdims=True)]),
            b_ub=b,
            bounds=[(0, 1)],
            method="highs",
        )
        return D.sum(1) * r.x[0], np.full(3, r.x[0])
    fixed = [(0.0, 1.0)] * 3
    order = [{"X": 0, "Z": 1, "N": 2}[a] for a in m.priority]
    for k in order:  # lexicographic: maximise each fraction in turn, keeping the ones before
        c = np.zeros(3)
        c[k] = -1.0
        r = linprog(c, A_ub=A, b_ub=b, bounds=fixed, method="highs")
        assert r.status == 0
        fixed[k] = (max(r.x[k] - 1e-10, 0.0), r.x[k])
    r = linprog(np.zeros(3), A_ub=A, b_ub=b, bounds=fixed, method="highs")
    return D @ r.x, r.x


demands = st.tuples(st.floats(-300, 300), st.floats(-300, 300), st.floats(-30, 30))
models = st.builds(
    lambda up, down, alloc, pr: ThrusterModel(
        f_min=tuple(-d for d in down), f_max=tuple(up), allocation=alloc, priority=pr
    ),
    st.lists(st.floats(5, 60), min_size=5, max_size=5),
    st.lists(st.floats(5, 60), min_size=5, max_size=5),
    st.sampled_from(["priority", "scale"]),
    st.permutations(["N", "Z", "X"]).map(tuple),
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(demands, min_size=1, max_size=8), models)
def test_allocation_within_limits_and_exact_whenever_feasible(taus, m):
    tau = np.array(taus)
    f, sat = allocate_limited(V, tau, m)
    lo, hi = _box(m)
    assert np.all(f >= lo) and np.all(f <= hi)  # every thrust within its limit, to the last bit
    for i, (X, Z, N) in enumerate(tau):
        f0 = TA @ np.array([X, 0, Z, 0, 0, N])
        scale = max(1.0, np.abs(f0).max())
        if np.all(f0 >= lo) and np.all(f0 <= hi):  # feasible: the demand is met exactly
            assert np.abs(f[i] - f0).max() <= 1e-13 * scale
            assert np.abs(T @ f[i] - np.array([X, 0, Z, 0, 0, N])).max() <= 1e-12 * scale
            assert sat[i] == 0
        else:
            ref, frac = lp_reference((X, Z, N), m)
            assert np.abs(f[i] - ref).max() <= 1e-7 * scale, (f[i], ref)
            assert sat[i] != 0
            # a channel is flagged exactly when its fraction met is below 1 (scale: every channel
            # asked for)
            for ch, k in ((0, 0), (1, 2), (2, 1)):  # surge <- X, heading <- N, diving <- Z
                flagged = bool(sat[i] & (1 << ch))
                if m.allocation == "scale":
                    assert flagged == ((X, Z, N)[k] != 0)
                elif not (
                    1e-12 < 1 - frac[k] < 1e-6
                ):  # away from the boundary, where the LP is exact
                    assert flagged == (frac[k] < 1 - 1e-9)


def test_priority_gives_heading_before_surge_and_scale_keeps_the_direction():
    m = default_model()
    X, N = 150.0, 8.0  # together beyond f3/f4's limits; N alone (<= 8.85 N m) fits
    f, sat = allocate_limited(V, [[X, 0.0, N]], m)
    tau = T @ f[0]
    assert tau[5] == pytest.approx(N, rel=1e-12)  # the heading moment is met in full
    assert 0 < tau[0] < X and sat[0] == 1  # surge gives, and only surge is flagged
    fs, sats = allocate_limited(
        V, [[X, 0.0, N]], ThrusterModel(f_min=m.f_min, f_max=m.f_max, allocation="scale")
    )
    ts = T @ fs[0]
    assert (
        ts[5] / N == pytest.approx(ts[0] / X, rel=1e-12) and ts[0] < X
    )  # one factor: direction kept
    assert sats[0] == 3


def test_heave_is_scaled_on_its_own_thrusters():
    """Z uses f1, f2, f5 only: a saturated heave demand does not reduce surge or heading."""
    m = default_model()
    f, sat = allocate_limited(V, [[20.0, -400.0, 2.0]], m)
    tau = T @ f[0]
    assert tau[0] == pytest.approx(20.0) and tau[5] == pytest.approx(2.0)
    assert tau[2] == pytest.approx(-2 * max(m.f_max), rel=1e-12) and sat[0] == 4


# ---------------------------------------------------- the engine, with limits on
refs = st.tuples(st.floats(-3, 3), st.floats(-2, 2), st.floats(-3, 3))


def _piecewise(amp, dur=8.0):
    """0 on (0, 0.5], amp on (0.5, dur/2], -amp/2 after: steps both ways."""
    return R.piecewise([0.5, dur / 2, dur], [0.0, amp, -0.5 * amp], dur)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.tuples(st.floats(0.5, 3), st.floats(0.5, 8)), min_size=2, max_size=2),
    st.lists(st.tuples(st.floats(-20, -1), st.floats(-20, -1)), min_size=2, max_size=2),
    refs,
    st.booleans(),
    st.sampled_from(["priority", "scale"]),
)
def test_combined_vehicle_never_exceeds_a_limit_and_meets_feasible_demands(
    pi, hs, ref, lag, alloc
):
    m = ThrusterModel(
        f_min=default_model().f_min,
        f_max=default_model().f_max,
        lag=0.1 if lag else 0.0,
        allocation=alloc,
    )
    hl = [[0.0, a, b if abs(a - b) > 0.5 else b - 1] for a, b in hs]
    d = CombinedDesign(
        at.design_pi(V, [p[0] for p in pi], [p[1] for p in pi]),
        at.design_smc(V, "heading", hl),
        at.design_smc(V, "diving", [[0, -1, -2, -3], [0, -2, -3, -4]]),
    )
    res = at.simulate_vehicle(
        V,
        d,
        _piecewise(ref[0]),
        _piecewise(ref[1]),
        _piecewise(ref[2]),
        environment=at.Environment(thrusters=m),
        record=2,
    )
    lo, hi = _box(m)
    for i in range(2):
        n = int(res.steps_run[i])
        f = res.records[i, :n, 12:17]
        assert np.all(f >= lo) and np.all(f <= hi)
        assert np.all(res.thrust_peak[i] <= np.maximum(hi, -lo))
        if lag:
            continue
        tau_c = res.records[i, :n, 17:20]  # demanded X, Z, N
        f0 = tau_c @ TA[:, [0, 2, 5]].T
        feas = np.all((f0 >= lo) & (f0 <= hi), axis=1)
        scale = max(1.0, np.abs(f0).max())
        assert np.abs(f[feas] - f0[feas]).max(initial=0) <= 1e-12 * scale
        full = np.zeros((feas.sum(), 6))
        full[:, [0, 2, 5]] = tau_c[feas]
        assert np.abs(f[feas] @ T.T - full).max(initial=0) <= 1e-11 * scale
        # the samples counted in saturation are the infeasible ones (per channel at most)
        assert res.saturated_samples[i].max() <= (~feas).sum()
        assert ((~feas).sum() > 0) == (res.saturated_samples[i].sum() > 0)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["surge", "heading", "diving"]),
    st.floats(-3, 3),
    st.booleans(),
    st.integers(0, 2**31),
)
def test_subsystems_never_exceed_a_limit_and_meet_feasible_demands(sub, amp, lag, seed):
    rng = np.random.default_rng(seed)
    m = ThrusterModel(
        f_min=default_model().f_min, f_max=default_model().f_max, lag=0.1 if lag else 0.0
    )
    ref = _piecewise(amp if amp != 0 else 1.0)
    if sub == "surge":
        res = at.simulate_surge(
            V,
            at.design_pi(V, rng.uniform(0.5, 3, 3), rng.uniform(0.5, 10, 3)),
            ref,
            environment=at.Environment(thrusters=m),
            record=3,
        )
        n_state = 1
    else:
        n = 3 if sub == "heading" else 4
        lam = np.column_stack(
            [np.zeros(3), -np.sort(rng.choice(np.arange(1, 25), (3, n - 1)), axis=1)]
        )
        lam[:, 1:] -= np.arange(n - 1) * 0.5  # distinct values
        res = at.simulate_smc(
            V, at.design_smc(V, sub, lam), ref, environment=at.Environment(thrusters=m), record=3
        )
        n_state = n
    axis = {"surge": 0, "heading": 5, "diving": 2}[sub]
    F_lo, F_hi = m.force_interval(TA[:, axis])
    lo, hi = _box(m)
    ran = np.flatnonzero(res.status == 0)
    assume(len(ran) > 0)  # a draw whose candidates all diverge checks nothing
    for i in ran:
        k = int(res.steps_run[i])
        rec = res.records[i, :k]
        F, Fa, f = rec[:, n_state], rec[:, n_state + 1], rec[:, n_state + 2 : n_state + 7]
        assert np.all(f >= lo) and np.all(f <= hi)
        assert np.all(Fa >= F_lo) and np.all(Fa <= F_hi)
        np.testing.assert_allclose(f, Fa[:, None] * TA[:, axis][None], rtol=1e-15, atol=0)
        if not lag:  # the demand is applied exactly whenever it fits
            ok = (F >= F_lo) & (F <= F_hi)
            assert np.array_equal(Fa[ok], F[ok]) and np.all(np.isin(Fa[~ok], [F_lo, F_hi]))
            assert res.saturated_samples[i] == (~ok).sum()
        assert np.all(res.thrust_peak[i] <= np.maximum(hi, -lo))
