"""Reference signals, the smoothing filter and the desired states.

The filter is checked against the analytic step responses of a second-order
system (critically damped and underdamped) and their derivatives; the schedules
against Table 2 as printed (and the reference model's own copy of it).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import reference_model as rm
from cli_helpers import run

from auvtune import reference as R
from auvtune.errors import ValidationError


def _const(value, duration=8.0, dt=0.01):
    K1 = int(round(duration / dt)) + 1
    z = np.zeros(K1)
    return R.Reference("const", dt, np.full(K1, float(value)), z, z.copy())


def _S(t, w):
    """Critically damped unit step response and its derivatives (zeta = 1)."""
    t = np.asarray(t, float)
    e = np.exp(-w * t)
    return 1 - (1 + w * t) * e, w * w * t * e, w * w * (1 - w * t) * e


def test_filter_step_response_is_analytic_critically_damped(accuracy):
    w = 2.0
    ref = R.smoothed(_const(1.0), omega_o=w, zeta_o=1.0)
    x, x1, x2 = _S(ref.t, w)
    accuracy("filter step, critically damped, value", np.abs(ref.value - x).max(), 1e-12)
    accuracy("filter step, critically damped, 1st derivative", np.abs(ref.d1 - x1).max(), 1e-11)
    accuracy("filter step, critically damped, 2nd derivative", np.abs(ref.d2 - x2).max(), 1e-10)
    assert ref.smoothed and ref.omega_o == 2.0 and ref.zeta_o == 1.0


@pytest.mark.parametrize("w", [0.5, 7.0])
def test_filter_other_omega(w):
    ref = R.smoothed(_const(2.5, duration=5.0), omega_o=w)
    x, x1, x2 = _S(ref.t, w)
    np.testing.assert_allclose(ref.value, 2.5 * x, atol=1e-11)
    np.testing.assert_allclose(ref.d1, 2.5 * x1, atol=1e-10)
    np.testing.assert_allclose(ref.d2, 2.5 * x2, atol=1e-9)


def test_filter_underdamped_analytic():
    z, w = 0.4, 3.0
    ref = R.smoothed(_const(1.0, duration=6.0), omega_o=w, zeta_o=z)
    t = ref.t
    wd = w * math.sqrt(1 - z * z)
    e = np.exp(-z * w * t)
    x = 1 - e * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    x1 = w / math.sqrt(1 - z * z) * e * np.sin(wd * t)
    np.testing.assert_allclose(ref.value, x, atol=1e-12)
    np.testing.assert_allclose(ref.d1, x1, atol=1e-11)
    np.testing.assert_allclose(ref.d2, w * w * (1 - x) - 2 * z * w * x1, atol=1e-10)


def test_smoothed_schedule_is_superposition_of_delayed_steps(accuracy):
    """Zero-order hold on the filter input: a change of r at sample k_j acts from t_{k_j}."""
    raw = R.schedule("surge")
    sm = R.smoothed(raw)
    t = sm.t
    x = np.zeros_like(t)
    x1 = np.zeros_like(t)
    r = raw.value
    for k in np.flatnonzero(np.diff(r) != 0) + 1:  # r jumps to r[k] from sample k on
        tau = np.clip(t - t[k], 0, None)
        s0, s1, _ = _S(tau, 2.0)
        x += (r[k] - r[k - 1]) * s0
        x1 += (r[k] - r[k - 1]) * s1
    accuracy("smoothed Table 2 surge schedule vs superposition", np.abs(sm.value - x).max(), 1e-11)
    np.testing.assert_allclose(sm.d1, x1, atol=1e-10)
    np.testing.assert_allclose(sm.d2, 4.0 * (r - sm.value) - 4.0 * sm.d1, atol=1e-12)


def test_filter_of_step_signal_starts_one_sample_late():
    """Table 3's step is 0 at t = 0 and 1 after; the filtered step is S(t - dt)."""
    ref = R.make("step", "heading", smooth=True)
    t = ref.t
    s0, s1, s2 = _S(np.clip(t - ref.dt, 0, None), 2.0)
    s0[0] = s1[0] = 0.0
    np.testing.assert_allclose(ref.value, s0, atol=1e-12)
    np.testing.assert_allclose(ref.d1, s1, atol=1e-11)
    np.testing.assert_allclose(ref.d2[1:], s2[1:], atol=1e-10)
    assert ref.d2[0] == 0.0


def test_smoothed_is_remembered_read_only_and_keyed_on_its_inputs():
    R._SMOOTHED.clear()
    raw = R.schedule("heading")
    a = R.smoothed(raw)
    assert R.smoothed(R.schedule("heading")) is a
    with pytest.raises(ValueError, match="read-only"):
        a.value[1] = 0.0
    R._SMOOTHED.clear()
    fresh = R.smoothed(raw)
    assert fresh is not a
    for f in ("value", "d1", "d2"):
        assert np.array_equal(getattr(fresh, f), getattr(a, f))
    # every input that changes the output changes the key
    assert R.smoothed(raw, omega_o=3.0).omega_o == 3.0
    assert R.smoothed(raw, zeta_o=0.5).zeta_o == 0.5
    assert R.smoothed(R.Reference("other", raw.dt, raw.value, raw.d1, raw.d2)).name == "other"
    half = R.Reference(raw.name, raw.dt, raw.value / 2, raw.d1, raw.d2)
    assert np.array_equal(R.smoothed(half).value * 2, a.value)  # linear filter, exact halving
    slower = R.Reference(raw.name, 0.02, raw.value, raw.d1, raw.d2)
    assert not np.array_equal(R.smoothed(slower).value, a.value)


def test_filter_rejects_bad_parameters():
    with pytest.raises(ValidationError, match=r"omega_o = 0\.0: expected a finite number > 0"):
        R.smoothed(_const(1.0), omega_o=0.0)
    with pytest.raises(ValidationError, match="zeta_o"):
        R.smoothed(_const(1.0), zeta_o=float("nan"))


def test_filter_refuses_a_rate_past_what_the_sample_interval_resolves(capsys):
    """omega_o = 1e100 gave a reference of NaN (and NaN figures) without a word."""
    ok = R.smoothed(_const(1.0, dt=0.01), omega_o=5e4)  # at the limit: a step within a sample
    assert np.all(np.isfinite(ok.d2)) and ok.value[-1] == pytest.approx(1.0, abs=1e-12)
    for w, z in ((5.1e4, 1.0), (1e100, 1.0), (2e4, 3.0)):
        top = 1000.0 / (max(1.0, 2.0 * z) * 0.01)
        with pytest.raises(
            ValidationError,
            match="^" + re.escape(f"omega_o = {w!r}: expected at most {top:.4g} rad/s: "),
        ):
            R.smoothed(_const(1.0, dt=0.01), omega_o=w, zeta_o=z)
    code, out, err = run(
        ["simulate", "heading", "--params=-0,-1,-2", "--smooth", "--omega-o", "1e100"], capsys
    )
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert err.startswith("error: --omega-o = 1e+100: expected at most 5e+04 rad/s")


# ------------------------------------------------------------------ schedules
@pytest.mark.parametrize("sub", ["surge", "heading", "diving"])
def test_table2_schedules(sub):
    printed = {
        "surge": (1.5, 1, 0.5, 1.8, 0),
        "heading": (math.pi / 4, math.pi / 9, -math.pi / 18, -math.pi / 4, 0),
        "diving": (1.3, 0.3, 1.7, 0.2, 2),
    }[sub]
    ref = R.schedule(sub)
    assert ref.steps == 3001 and ref.dt == 0.01
    np.testing.assert_allclose(ref.t[-1], 30.0)
    assert ref.value[0] == 0.0  # 0 at t = 0
    # value on (6 (j-1), 6 j]: t = 6.00 still belongs to the first segment
    for j, val in enumerate(printed):
        assert ref.value[600 * j + 1] == pytest.approx(val)
        assert ref.value[600 * (j + 1)] == pytest.approx(val)
        assert np.allclose(ref.value[600 * j + 1 : 600 * (j + 1) + 1], val)
    # raw steps: analytic derivatives are 0 (no impulses)
    assert np.all(ref.d1 == 0) and np.all(ref.d2 == 0) and not ref.smoothed
    np.testing.assert_array_equal(ref.value, rm.table2_schedule(sub))


def test_schedule_other_dt():
    ref = R.schedule("diving", dt=0.05)
    assert ref.steps == 601
    assert ref.value[120] == pytest.approx(1.3) and ref.value[121] == pytest.approx(0.3)


def test_test_signals_textbook_forms():
    t = np.arange(1001) * 0.01
    s = R.test_signal("step")
    assert s.value[0] == 0 and np.all(s.value[1:] == 1) and np.all(s.d1 == 0) and np.all(s.d2 == 0)
    r = R.test_signal("ramp")
    np.testing.assert_allclose(r.value, t, atol=1e-12)
    np.testing.assert_allclose(r.d1, 1.0)
    np.testing.assert_allclose(r.d2, 0.0)
    p = R.test_signal("parabolic")
    np.testing.assert_allclose(p.value, t**2 / 2, atol=1e-12)
    np.testing.assert_allclose(p.d1, t, atol=1e-12)
    np.testing.assert_allclose(p.d2, 1.0)
    q = R.test_signal("sinusoid", amplitude=2.0, omega=0.5)
    np.testing.assert_allclose(q.value, 2 * np.sin(0.5 * t), atol=1e-12)
    np.testing.assert_allclose(q.d1, np.cos(0.5 * t), atol=1e-12)
    np.testing.assert_allclose(q.d2, -0.5 * np.sin(0.5 * t), atol=1e-12)
    assert r.steps == 1001  # 10 s default


def test_make_and_errors():
    ref = R.make("schedule", "heading", duration=12.0)
    assert ref.steps == 1201 and ref.value[-1] == pytest.approx(math.pi / 9)
    with pytest.raises(ValidationError, match=r"signal = 'chirp': expected one of schedule, step"):
        R.make("chirp", "surge")
    with pytest.raises(ValidationError, match=r"dt = -0\.01: expected a positive"):
        R.test_signal("ramp", dt=-0.01)
    with pytest.raises(ValidationError, match=r"duration = 0: expected a positive"):
        R.test_signal("ramp", duration=0)


def test_waypoints_file(tmp_path):
    p = tmp_path / "wp.toml"
    p.write_text("times = [1, 2.5]\nvalues = [3.0, -1.0]\nduration = 4\ninitial = 0.5\n")
    ref = R.waypoints(p, dt=0.1)
    assert ref.steps == 41
    assert ref.value[0] == 0.5
    assert np.all(ref.value[1:11] == 3.0) and np.all(ref.value[11:] == -1.0)
    p.write_text("times = [1, 0.5]\nvalues = [3.0, -1.0]\n")
    with pytest.raises(ValidationError, match="strictly increasing"):
        R.waypoints(p)
    p.write_text("times = [1]\nvalues = [3.0]\nspeed = 2\n")
    with pytest.raises(ValidationError, match="speed = 2: expected one of the known keys times"):
        R.waypoints(p)
    p.write_text("times = [1\n")
    with pytest.raises(ValidationError, match="malformed TOML"):
        R.waypoints(p)


def test_csv_reference(tmp_path):
    p = tmp_path / "ref.csv"
    tt = np.linspace(0, 6, 61)
    p.write_text("t,value\n" + "".join(f"{a},{math.sin(a)}\n" for a in tt))
    ref = R.from_csv(p, dt=0.01)
    assert ref.steps == 601
    np.testing.assert_allclose(
        ref.value, np.sin(ref.t), atol=2e-3
    )  # linear interpolation of a 0.1 s grid
    np.testing.assert_allclose(ref.d1[5:-5], np.cos(ref.t[5:-5]), atol=5e-2)
    p.write_text("t,value\n0,1\n1,nan\n")
    with pytest.raises(ValidationError, match=r"ref.csv:3: value = nan: expected a finite number"):
        R.from_csv(p)
    p.write_text("time,value\n0,1\n")
    with pytest.raises(ValidationError, match="expected 't' and 'value'"):
        R.from_csv(p)


# ------------------------------------------------------------------ desired states
def test_desired_states_paper():
    ref = R.smoothed(R.test_signal("ramp", duration=3.0))
    xd, xdd = R.desired_state("heading", ref)
    np.testing.assert_array_equal(xd, np.column_stack([np.zeros(ref.steps), ref.d1, ref.value]))
    np.testing.assert_array_equal(xdd, np.column_stack([np.zeros(ref.steps), ref.d2, ref.d1]))
    xd, xdd = R.desired_state("diving", ref)
    z = np.zeros(ref.steps)
    np.testing.assert_array_equal(xd, np.column_stack([ref.d1, z, z, ref.value]))
    np.testing.assert_array_equal(xdd, np.column_stack([ref.d2, z, z, ref.d1]))
    xd, xdd = R.desired_state("surge", ref)
    np.testing.assert_array_equal(xd[:, 0], ref.value)
    with pytest.raises(ValidationError, match="desired = 'exact'"):
        R.desired_state("heading", ref, mode="exact")


def test_desired_state_feasible_follows_sway_model(vehicle):
    """v_d_dot = (Y_v v_d + Y_r r_d)/(m - Y_vdot) with r_d held per interval: exact
    discretisation of the linear ODE as the reference."""
    ref = R.smoothed(R.test_signal("ramp", duration=5.0))
    xd, xdd = R.desired_state("heading", ref, vehicle, mode="feasible")
    a, c = -10 / 4, -1 / 4
    ead = math.exp(a * ref.dt)
    v = np.zeros(ref.steps)
    for k in range(ref.steps - 1):
        v[k + 1] = ead * v[k] + (ead - 1) / a * c * ref.d1[k]
    np.testing.assert_allclose(xd[:, 0], v, atol=1e-10)
    np.testing.assert_allclose(xdd[:, 0], a * v + c * ref.d1, atol=1e-10)
    # for a ramp of psi the steady sway is -Y_r r / Y_v = -0.1 r
    assert xd[-1, 0] == pytest.approx(-0.1 * ref.d1[-1], rel=5e-3)
    with pytest.raises(ValidationError, match="expected a vehicle"):
        R.desired_state("heading", ref, None, mode="feasible")


@pytest.mark.parametrize("sub", ["heading", "diving"])
def test_feasible_desired_state_is_remembered_by_what_its_model_reads(vehicle, sub):
    R._FEASIBLE.clear()
    ref = R.smoothed(R.schedule(sub))
    xd, xdd = R.desired_state(sub, ref, vehicle, mode="feasible")
    again = R.desired_state(sub, ref, vehicle.replace(name="renamed"), mode="feasible")
    assert again[0] is xd and again[1] is xdd  # the name is not in the model
    with pytest.raises(ValueError, match="read-only"):
        xd[1, 0] = 0.0
    R._FEASIBLE.clear()
    fresh = R.desired_state(sub, ref, vehicle, mode="feasible")
    assert np.array_equal(fresh[0], xd) and np.array_equal(fresh[1], xdd)
    # every parameter the model reads is in the key
    for p in R._FEASIBLE_PARAMETERS[sub]:
        other = vehicle.replace(**{p: getattr(vehicle, p) * 1.5 + 0.25})
        got = R.desired_state(sub, ref, other, mode="feasible")[1]
        assert not np.array_equal(got, xdd), p
    # and nothing else the vehicle holds changes the model's output (the list is complete)
    import dataclasses

    base = R._desired_state(sub, ref, vehicle, "feasible")
    tried = 0
    for f in dataclasses.fields(vehicle):
        value = getattr(vehicle, f.name)
        if f.name in R._FEASIBLE_PARAMETERS[sub] or type(value) is not float:
            continue
        try:
            other = vehicle.replace(**{f.name: value * 1.1 + 0.01})
        except Exception:  # a value this vehicle refuses: not a vehicle the model meets
            continue
        got = R._desired_state(sub, ref, other, "feasible")
        assert all(np.array_equal(g, b) for g, b in zip(got, base)), f.name
        tried += 1
    assert tried >= 15  # the vehicle's other coefficients were all tried
    # the paper's desired state is cheap, and never shared
    a = R.desired_state(sub, ref, vehicle)[0]
    assert a.flags.writeable and a is not R.desired_state(sub, ref, vehicle)[0]


def test_a_waypoint_time_past_float64_over_dt_is_an_edge_never_reached(tmp_path):
    """times / dt overflowed for a time of 1e308 s (NumPy's warning, an error under -W error;
    the fuzz test's find): that segment simply lasts to the end."""
    import warnings

    p = tmp_path / "w.toml"
    p.write_text('times = [6, 12, 1e308]\nvalues = [1.5, 1.0, 0]\nduration = 30\nname = "w"\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = R.waypoints(p)
    assert r.value[0] == 0.0 and r.value[600] == 1.5 and r.value[601] == 1.0
    assert r.value[1200] == 1.0 and np.all(r.value[1201:] == 0.0)
