"""The batched engine against the independent solve_ivp reference (tests/reference_model.py).

What is compared: the state at every sample, the held controller output, the five
thrusts and the metrics (sum of |e|, eq. 10 responsiveness with its excluded
samples, thrust figures). Errors are relative to the largest magnitude of the
quantity over the run; every figure reached is printed in the "accuracy reached"
summary of the pytest run.

Tolerances: RK4 with one step per dt = 0.01 s against solve_ivp (DOP853,
rtol 1e-10, atol 1e-12). The engine's plant integration error is what is left;
the convergence tests show it is RK4's (order 4) and vanishes with substeps.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import reference_model as rm

import auvtune as at
from auvtune.control import Status
from auvtune.dynamics import STATE_NAMES
from auvtune.engine import CombinedDesign, Settings
from auvtune.simulation import simulate

STATE_TOL = 2e-6  # relative, RK4 at dt = 0.01, one substep
FORCE_TOL = 2e-6
SAE_TOL = 1e-6  # relative
R_TOL = 1e-4  # percentage points

NONLINEAR = dict(X_uu=-3.0, Y_vv=-5.0, Z_ww=-4.0, K_pp=0.1, M_qq=0.1, N_rr=0.5)
DEFAULT_SETTINGS = Settings()


def rel(a, b):
    """Worst column of max |a - b| / max |b|; a column that is (structurally) zero in b is
    measured against 1e-6 of the largest column, so round-off there does not count as 100 %."""
    a = np.asarray(a, float).reshape(len(a), -1)
    b = np.asarray(b, float).reshape(len(b), -1)
    col = np.abs(b).max(axis=0)
    scale = np.maximum(col, 1e-6 * col.max())
    if scale.max() == 0:
        return float(np.abs(a - b).max())
    return float((np.abs(a - b).max(axis=0) / scale).max())


def run_engine(veh, sub, params, ref, *, eta=1.0, phi=1.0, settings=DEFAULT_SETTINGS, tloss=None):
    env = at.Environment(tloss=tloss)
    res = simulate(
        veh, sub, [params], ref, eta=eta, phi=phi, settings=settings, record=1, environment=env
    )
    assert res.status_names == ["ok"], res.status_names
    tr = res.trajectory(0)
    x = np.column_stack([tr[n] for n in STATE_NAMES[sub]])
    force = tr[{"surge": "X", "heading": "N", "diving": "Z"}[sub]]
    f = np.column_stack([tr[f"f{j}"] for j in range(1, 6)])
    return res, tr, x, force, f


def run_reference(
    veh,
    sub,
    params,
    raw,
    *,
    eta=1.0,
    phi=1.0,
    smooth=False,
    tloss=None,
    dt=0.01,
    rtol=rm.RTOL,
    atol=rm.ATOL,
):
    if sub == "surge":
        d = at.design_pi(veh, params[0], params[1])
        return rm.simulate(
            veh,
            sub,
            raw,
            dt,
            kp=d.proportional_gain[0],
            ki=d.integral_gain[0],
            smooth=smooth,
            tloss=tloss,
            rtol=rtol,
            atol=atol,
        )
    d = at.design_smc_one(veh, sub, params)
    return rm.simulate(
        veh,
        sub,
        raw,
        dt,
        k=d.k[0],
        h=d.h[0],
        eta=eta,
        phi=phi,
        smooth=smooth,
        tloss=tloss,
        rtol=rtol,
        atol=atol,
    )


def check_against_reference(
    accuracy, label, res, tr, x, force, f, out, eps=0.01, state_tol=STATE_TOL
):
    accuracy(f"{label}: states", rel(x, out["x"]), state_tol)
    accuracy(f"{label}: controller output", rel(force, out["force"]), FORCE_TOL)
    accuracy(f"{label}: thrusts f1..f5", rel(f, out["f"]), FORCE_TOL)
    accuracy(f"{label}: desired", rel(tr["desired"], out["desired"]), 1e-9)
    sae = rm.sum_abs_error(out["desired"], out["actual"])
    # relative to the error itself, or to 1e-3 of sum |d| when tracking is near perfect
    floor = 1e-3 * float(np.abs(out["desired"]).sum())
    accuracy(f"{label}: sum |e| (relative)", abs(res.sae[0] - sae) / max(sae, floor), SAE_TOL)
    assert res.iae[0] == pytest.approx(0.01 * res.sae[0], rel=1e-14)
    R, excl = rm.responsiveness(out["desired"], out["actual"], eps)
    assert int(res.excluded_samples[0]) == excl
    accuracy(f"{label}: responsiveness (points)", abs(res.responsiveness[0] - R), R_TOL)
    Rn = rm.normalised_responsiveness(out["desired"], out["actual"])
    assert abs(res.normalised_responsiveness[0] - Rn) <= R_TOL
    ts = rm.thrust_stats(out["f"])
    accuracy(f"{label}: peak thrust", rel(res.thrust_peak[0], ts["peak"]), FORCE_TOL)
    accuracy(f"{label}: thrust total variation", rel(res.thrust_tv[0], ts["tv"]), 1e-5)
    assert rel(res.thrust_sq[0], ts["sq"]) <= 1e-5


# ------------------------------------------------------------ subsystems, Table 2
SLOW = pytest.mark.slow  # the full suite's cases; one of each kind stays in the edit loop
CASES_30S = [
    pytest.param("surge", (2, 40), False, marks=SLOW),  # Table 2's surge optimum
    pytest.param("surge", (2, 40), True, marks=SLOW),
    ("heading", (0, -39, -40), False),  # Table 2's heading optimum
    pytest.param("heading", (0, -39, -40), True, marks=SLOW),
    pytest.param("diving", (0, -1, -2, -3), False, marks=SLOW),
    pytest.param("diving", (-10, 0, -1, -2), True, marks=SLOW),
]


@pytest.mark.parametrize("sub,params,smooth", CASES_30S)
def test_subsystem_table2_schedule_vs_reference(vehicle, accuracy, sub, params, smooth):
    """A full 30 s Table 2 schedule, raw and smoothed, per subsystem."""
    raw = rm.table2_schedule(sub)
    ref = at.reference.schedule(sub)
    if smooth:
        ref = at.reference.smoothed(ref)  # the reference model integrates the filter itself
    res, tr, x, force, f = run_engine(vehicle, sub, params, ref)
    out = run_reference(vehicle, sub, params, raw, smooth=smooth)
    label = f"{sub} {params} {'smoothed' if smooth else 'raw'} 30 s"
    check_against_reference(accuracy, label, res, tr, x, force, f, out)


@pytest.mark.parametrize(
    "sub,params,eta,phi",
    [
        pytest.param("heading", (0, -4, -6), 3.0, 0.2, marks=SLOW),
        ("diving", (0, -1, -2, -3), 0.5, 2.0),
        pytest.param("heading", (-5, 0, -5), 0.2, 0.05, marks=SLOW),
    ],
)
def test_smc_eta_phi_vs_reference(vehicle, accuracy, sub, params, eta, phi):
    raw = rm.table2_schedule(sub, duration=12.0)
    ref = at.reference.piecewise([6, 12], rm.TABLE2[sub][:2], 12.0, 0.01)
    res, tr, x, force, f = run_engine(vehicle, sub, params, ref, eta=eta, phi=phi)
    out = run_reference(vehicle, sub, params, raw, eta=eta, phi=phi)
    check_against_reference(
        accuracy, f"{sub} {params} eta={eta} phi={phi} 12 s", res, tr, x, force, f, out
    )


@pytest.mark.parametrize(
    "sub,params",
    [
        pytest.param("surge", (1, 3), marks=SLOW),
        pytest.param("heading", (0, -4, -6), marks=SLOW),
        ("diving", (0, -1, -2, -3)),
    ],
)
def test_nonlinear_vehicle_with_disturbance_vs_reference(vehicle, accuracy, sub, params):
    """Quadratic damping on, constant T_loss on every axis, smoothed 12 s schedule."""
    veh = vehicle.replace(**NONLINEAR)
    tl = np.array([0.05, 0.02, -0.01, 0.03, 0.01, -0.02])
    raw = rm.table2_schedule(sub, duration=12.0)
    ref = at.reference.smoothed(at.reference.piecewise([6, 12], rm.TABLE2[sub][:2], 12.0, 0.01))
    res, tr, x, force, f = run_engine(veh, sub, params, ref, tloss=tl)
    out = run_reference(veh, sub, params, raw, smooth=True, tloss=tl)
    check_against_reference(
        accuracy, f"{sub} {params} quadratic damping + T_loss 12 s", res, tr, x, force, f, out
    )


@pytest.mark.parametrize(
    "smooth, mode",
    [
        (False, "paper"),
        pytest.param(False, "feasible", marks=SLOW),
        pytest.param(True, "paper", marks=SLOW),
        (True, "feasible"),
    ],
)
def test_heading_ramp_desired_modes_vs_reference(vehicle, accuracy, mode, smooth):
    """Table 3's ramp (raw: analytic derivatives 1, 0) with the "paper" desired state
    (v_d = 0, infeasible with Y_r in sway: a steady error) and the "feasible" one (v_d from
    the sway model, integrated by the reference model as an extra state)."""
    params = (0, -39, -40)
    ref = at.reference.make("ramp", "heading", smooth=smooth)
    t = np.arange(ref.steps) * 0.01
    res, tr, x, force, f = run_engine(
        vehicle, "heading", params, ref, settings=Settings(desired=mode)
    )
    d = at.design_smc_one(vehicle, "heading", params)
    out = rm.simulate(
        vehicle,
        "heading",
        t,
        0.01,
        k=d.k[0],
        h=d.h[0],
        smooth=smooth,
        desired=mode,
        r_d1=np.ones_like(t),
        r_d2=np.zeros_like(t),
    )
    check_against_reference(
        accuracy,
        f"heading ramp {'smoothed' if smooth else 'raw'} desired={mode} 10 s",
        res,
        tr,
        x,
        force,
        f,
        out,
    )
    # the conventions page's point: the paper's target leaves a steady error on a ramp
    if mode == "paper":
        assert res.iae[0] > 1.0
    else:
        assert res.iae[0] < 0.01


def test_diving_is_nonlinear_in_pitch(vehicle, accuracy):
    """A large-pitch case where sin(theta) != theta and z_n_dot = w cos(theta) matter:
    the engine follows the nonlinear reference, and a linearised plant would not."""
    veh = vehicle.replace(M_w=0.3)  # couple heave into pitch strongly
    params = (0, -1, -2, -3)
    ref = at.reference.piecewise([6], [3.0], 6.0, 0.01)
    raw = ref.value
    res, tr, x, force, f = run_engine(veh, "diving", params, ref)
    out = run_reference(veh, "diving", params, raw)
    theta_max = np.abs(out["x"][:, 2]).max()
    assert theta_max > 0.3, theta_max  # far from the small-angle regime
    check_against_reference(
        accuracy, "diving large pitch (M_w = 0.3) 6 s", res, tr, x, force, f, out
    )


# ------------------------------------------------------------ combined vehicle
def _combined(veh, ph=(0, -39, -40), pd=(0, -1, -2, -3), pi=(2, 40)):
    return CombinedDesign(
        at.design_pi(veh, *pi),
        at.design_smc_one(veh, "heading", ph),
        at.design_smc_one(veh, "diving", pd),
    )


def _table2_schedules(duration):
    """Table 2's schedules of the three channels: the reference model's raw arrays and the
    engine's references."""
    subs = ("surge", "heading", "diving")
    raws = {s: rm.table2_schedule(s, duration=duration) for s in subs}
    refs = {
        s: at.reference.piecewise([6, 12, 18, 24, 30], rm.TABLE2[s], duration, 0.01) for s in subs
    }
    return raws, refs


def _combined_reference(veh, d, raws, tloss=None, dt=0.01, rtol=rm.RTOL, atol=rm.ATOL):
    return rm.simulate_vehicle(
        veh,
        raws["surge"],
        raws["heading"],
        raws["diving"],
        dt,
        kp=d.surge.proportional_gain[0],
        ki=d.surge.integral_gain[0],
        kh=d.heading.k[0],
        hh=d.heading.h[0],
        kd=d.diving.k[0],
        hd=d.diving.h[0],
        tloss=tloss,
        rtol=rtol,
        atol=atol,
    )


@pytest.mark.parametrize(
    "nonlinear,duration", [pytest.param(False, 30.0, marks=SLOW), (True, 12.0)]
)
def test_combined_vehicle_vs_reference(vehicle, accuracy, nonlinear, duration):
    """Fig. 1: PI + two SMCs, allocation pinv(T), tau = T f, eq. (1) kinematics in full.
    The nonlinear case adds quadratic damping and a T_loss on every axis (roll moves). There
    |r| r and the larger excursions make RK4's error with one substep 2.2e-5 (relative, in r;
    it falls at order 4: 1.5e-6 with 2, 9e-8 with 4), so that case runs 4 substeps."""
    veh = vehicle.replace(**NONLINEAR) if nonlinear else vehicle
    settings = Settings(substeps=4 if nonlinear else 1)
    tl = np.array([0.05, 0.02, -0.005, 0.03, 0.01, -0.02]) if nonlinear else None
    raws, refs = _table2_schedules(duration)
    d = _combined(veh)
    res = at.simulate_vehicle(
        veh,
        d,
        refs["surge"],
        refs["heading"],
        refs["diving"],
        record=1,
        environment=at.Environment(tloss=tl),
        settings=settings,
    )
    assert res.status_names == ["ok"]
    rec = res.records[0]
    out = _combined_reference(veh, d, raws, tloss=tl)
    label = (
        f"combined {'nonlinear + T_loss, 4 substeps' if nonlinear else 'Table 2'} {duration:g} s"
    )
    x, xr = rec[:, :12], out["x"]
    accuracy(f"{label}: 12 states", rel(x, xr), STATE_TOL)
    accuracy(f"{label}: thrusts f1..f5", rel(rec[:, 12:17], out["f"]), FORCE_TOL)
    accuracy(f"{label}: demanded X, Z, N", rel(rec[:, [17, 18, 19]], out["tau_c"]), FORCE_TOL)
    for c, (s, j) in enumerate((("surge", 6), ("heading", 5), ("diving", 2))):
        sae = rm.sum_abs_error(raws[s], xr[:, j])
        accuracy(f"{label}: sum |e| {s} (relative)", abs(res.sae[0, c] - sae) / sae, SAE_TOL)
        R, excl = rm.responsiveness(raws[s], xr[:, j], 0.01)
        assert int(res.excluded_samples[0, c]) == excl
        assert abs(res.responsiveness[0, c] - R) <= R_TOL
    if nonlinear:
        assert np.abs(xr[:, 3]).max() > 1e-3  # roll is excited by its T_loss
    ts = rm.thrust_stats(out["f"])
    assert rel(res.thrust_peak[0], ts["peak"]) <= 5 * FORCE_TOL
    assert rel(res.thrust_tv[0], ts["tv"]) <= 1e-5


def test_combined_thrusts_reproduce_demanded_forces(vehicle):
    refs = {
        s: at.reference.smoothed(at.reference.schedule(s)) for s in ("surge", "heading", "diving")
    }
    res = at.simulate_vehicle(
        vehicle, _combined(vehicle), refs["surge"], refs["heading"], refs["diving"], record=1
    )
    rec = res.records[0]
    f = rec[:, 12:17]
    T = rm.Plant(vehicle).T
    tau = f @ T.T
    demanded = np.zeros_like(tau)
    demanded[:, 0], demanded[:, 2], demanded[:, 5] = rec[:, 17], rec[:, 18], rec[:, 19]
    scale = np.abs(demanded).max()
    assert np.abs(tau - demanded).max() <= 1e-12 * scale
    assert np.abs(demanded).max(axis=0)[[0, 2, 5]].min() > 0  # all three channels active
    # roll is never commanded (K = 0 above); it moves only through eq. (1)'s
    # phi_dot = p + (q sin phi + r cos phi) tan theta, and stays small
    assert np.abs(rec[:, 3]).max() < 1e-3


def test_combined_single_channel_equals_subsystem(vehicle, accuracy):
    """With only a heading reference (u_d = z_d = 0) the 6-DOF vehicle reduces to the heading
    subsystem: same psi trajectory, to integration accuracy."""
    ref = at.reference.schedule("heading")
    d = _combined(vehicle)
    res = at.simulate_vehicle(vehicle, d, heading=ref, record=1)
    sub = simulate(vehicle, "heading", [(0, -39, -40)], ref, record=1)
    tr = sub.trajectory(0)
    rec = res.records[0]
    accuracy(
        "combined heading-only vs heading subsystem: v, r, psi",
        rel(rec[:, [7, 11, 5]], np.column_stack([tr["v"], tr["r"], tr["psi"]])),
        1e-12,
    )
    assert res.sae[0, 1] == pytest.approx(sub.sae[0], rel=1e-12)


# ------------------------------------------------------------ convergence
def _orders(errs):
    errs = np.asarray(errs)
    return np.log2(errs[:-1] / errs[1:])


CONV = [
    # (subsystem, params, dt, duration): dt chosen so RK4's error stays above the reference's
    ("heading", (0, -39, -40), 0.01, 3.0),
    ("surge", (1, 5), 0.1, 3.0),
    ("diving", (0, -1, -2, -3), 0.1, 3.0),
]


@pytest.mark.parametrize("sub,params,dt,duration", CONV)
def test_plant_integration_converges_rk4_order4_euler_order1(
    vehicle, accuracy, sub, params, dt, duration
):
    """Controller dt fixed; substeps 1, 2, 4, 8. Error against a very tight solve_ivp
    (rtol 1e-13) falls by 2^4 per halving for RK4 and 2^1 for Euler."""
    raw = rm.table2_schedule(sub, dt=dt, duration=6.0)[: int(round(duration / dt)) + 1]
    ref = at.reference.piecewise([6], [rm.TABLE2[sub][0]], duration, dt)
    np.testing.assert_array_equal(raw, ref.value)
    out = run_reference(vehicle, sub, params, raw, dt=dt, rtol=1e-13, atol=1e-15)
    for method, _order, lo, hi in (("rk4", 4, 3.7, 4.3), ("euler", 1, 0.9, 1.15)):
        errs = []
        for ns in (1, 2, 4, 8):
            _, _, x, _, _ = run_engine(
                vehicle, sub, params, ref, settings=Settings(dt=dt, substeps=ns, method=method)
            )
            errs.append(np.abs(x - out["x"]).max())
        p = _orders(errs)
        accuracy(
            f"convergence {sub} dt={dt} {method}: error at 8 substeps",
            errs[-1],
            1e-9 if method == "rk4" else 1e-1,
        )
        assert np.all((p > lo) & (p < hi)), (method, errs, p)
        print(f"{sub} {method} errors {np.array(errs)} observed orders {p}")


def test_combined_vehicle_converges_rk4(vehicle):
    dt, duration = 0.05, 3.0
    veh = vehicle.replace(**NONLINEAR)
    subs = ("surge", "heading", "diving")
    d = _combined(veh, ph=(0, -4, -6), pi=(1, 5))
    refs = {s: at.reference.piecewise([6], [rm.TABLE2[s][0]], duration, dt) for s in subs}
    raws = {s: refs[s].value for s in subs}
    tl = np.array([0.05, 0.02, -0.005, 0.03, 0.01, -0.02])
    out = _combined_reference(veh, d, raws, tloss=tl, dt=dt, rtol=1e-13, atol=1e-15)
    errs = []
    for ns in (1, 2, 4, 8):
        res = at.simulate_vehicle(
            veh,
            d,
            refs["surge"],
            refs["heading"],
            refs["diving"],
            record=1,
            environment=at.Environment(tloss=tl),
            settings=Settings(dt=dt, substeps=ns),
        )
        errs.append(np.abs(res.records[0, :, :12] - out["x"]).max())
    p = _orders(errs)
    assert np.all((p > 3.7) & (p < 4.3)), (errs, p)


# ------------------------------------------------------------ batches
def test_diverged_candidate_does_not_poison_the_batch(vehicle):
    ref = at.reference.schedule("heading")
    good = [(0, -39, -40), (0, -2, -3), (-5, 0, -5)]
    bad = (0, -400, -500)  # far beyond what the 0.01 s sampled loop can hold: diverges
    mixed = [good[0], bad, good[1], bad, good[2]]
    rm_ = simulate(vehicle, "heading", mixed, ref, record=5)
    rg = simulate(vehicle, "heading", good, ref, record=3)
    assert rm_.status.tolist() == [
        Status.OK,
        Status.DIVERGED,
        Status.OK,
        Status.DIVERGED,
        Status.OK,
    ]
    assert rm_.status_names[1] == "diverged"
    assert np.isinf(rm_.sae[1]) and np.isnan(rm_.responsiveness[1])
    assert rm_.steps_run[1] < ref.steps  # it stopped early
    keep = [0, 2, 4]
    for a in ("sae", "responsiveness", "normalised_responsiveness", "excluded_samples"):
        np.testing.assert_array_equal(getattr(rm_, a)[keep], getattr(rg, a))
    for a in ("thrust_peak", "thrust_tv", "thrust_sq", "steps_run"):
        np.testing.assert_array_equal(getattr(rm_, a)[keep], getattr(rg, a))
    np.testing.assert_array_equal(rm_.records[keep], rg.records)


def test_design_failed_candidate_costs_nothing(vehicle):
    ref = at.reference.schedule("diving")
    res = simulate(
        vehicle, "diving", [(-10, -0.0, -0.00001, -1), (0, -1, -2, -3), (-1, -2, -3, -4)], ref
    )
    assert res.status.tolist() == [Status.DESIGN_FAILED, Status.OK, Status.DESIGN_FAILED]
    assert res.steps_run.tolist() == [0, ref.steps, 0]
    assert np.isinf(res.sae[0]) and np.isfinite(res.sae[1])
    assert res.status_names == ["design-failed", "ok", "design-failed"]


def _take(design, idx):
    """Rows idx of a batch design (the same numbers, so the kernel sees identical inputs)."""
    import dataclasses

    idx = np.atleast_1d(idx)
    if isinstance(design, at.PIDesign):
        return at.PIDesign(
            *(
                v[idx] if isinstance(v, np.ndarray) else v
                for v in (getattr(design, f.name) for f in dataclasses.fields(design))
            )
        )
    kw = {f.name: getattr(design, f.name) for f in dataclasses.fields(design)}
    for name in ("eigenvalues", "k", "h", "hb", "status", "reason_code", "reason_value"):
        kw[name] = kw[name][idx]
    return at.SMCDesign(**kw)


def _same(a, b, what):
    """Bitwise equal (NaN/inf in the same places)."""
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=what)


def test_batch_of_one_equals_member_of_large_batch(vehicle):
    """The kernels treat candidates independently: a candidate's figures do not depend on
    the batch around it, bit for bit (with the identical design row)."""
    rng = np.random.default_rng(11)
    N = 3000
    lam = np.zeros((N, 3))
    lam[:, 1:] = -rng.integers(1, 41, size=(N, 2))
    pick = 1234
    lam[pick] = (0, -39, -40)
    ref = at.reference.smoothed(at.reference.schedule("heading"))
    d = at.design_smc(vehicle, "heading", lam)
    big = at.simulate_smc(vehicle, d, ref, record=pick + 1)
    one = at.simulate_smc(vehicle, _take(d, pick), ref, record=1)
    assert big.status[pick] == Status.OK == one.status[0]
    for a in (
        "sae",
        "responsiveness",
        "normalised_responsiveness",
        "excluded_samples",
        "thrust_peak",
        "thrust_tv",
        "thrust_sq",
        "steps_run",
    ):
        _same(getattr(big, a)[pick], getattr(one, a)[0], a)
    _same(big.records[pick], one.records[0], "records")
    # an independent single design of the same set agrees to round-off
    alone = simulate(vehicle, "heading", lam[pick], ref)
    assert abs(alone.sae[0] - one.sae[0]) <= 1e-12 * one.sae[0]
    # the surge kernel likewise
    zs, ws = rng.uniform(0.3, 3, N), rng.uniform(0.5, 40, N)
    zs[pick], ws[pick] = 2.0, 40.0
    dp = at.design_pi(vehicle, zs, ws)
    refu = at.reference.schedule("surge")
    bigs = at.simulate_surge(vehicle, dp, refu)
    ones = at.simulate_surge(vehicle, _take(dp, pick), refu)
    assert ones.status[0] == Status.OK
    for a in ("sae", "responsiveness", "thrust_tv", "steps_run"):
        _same(getattr(bigs, a)[pick], getattr(ones, a)[0], a)


def test_combined_batch_member_equals_single(vehicle):
    refs = {s: at.reference.schedule(s) for s in ("surge", "heading", "diving")}
    hd = at.design_smc(
        vehicle, "heading", [(0, -39, -40), (0, -2, -3), (0, -400, -500), (0, -9, -9)]
    )
    N = len(hd)
    d = CombinedDesign(
        at.design_pi(vehicle, 2, 40), hd, at.design_smc(vehicle, "diving", [(0, -1, -2, -3)])
    )
    res = at.simulate_vehicle(vehicle, d, refs["surge"], refs["heading"], refs["diving"], record=N)
    assert res.status[2] == Status.DIVERGED and np.all(res.status[[0, 1, 3]] == Status.OK)
    for i in (0, 3):
        di = CombinedDesign(d.surge, _take(hd, i), d.diving)
        one = at.simulate_vehicle(
            vehicle, di, refs["surge"], refs["heading"], refs["diving"], record=1
        )
        _same(res.sae[i], one.sae[0], "sae")
        _same(res.records[i], one.records[0], "records")
    # and without the diverging neighbour, the others are unchanged
    keep = [0, 1, 3]
    d3 = CombinedDesign(d.surge, _take(hd, keep), d.diving)
    r3 = at.simulate_vehicle(vehicle, d3, refs["surge"], refs["heading"], refs["diving"], record=3)
    _same(res.sae[keep], r3.sae, "sae")
    _same(res.records[keep], r3.records, "records")


def test_per_candidate_vehicles(vehicle):
    """Candidates can fly different vehicles (uncertainty studies): each equals its own run."""
    v2 = vehicle.replace(m=12.0, N_rdot=0.6)
    ref = at.reference.schedule("surge")
    d = at.design_pi(vehicle, [2, 2], [40, 40])
    env = at.Environment(vehicles=(vehicle, v2), veh_idx=[0, 1])
    both = at.simulate_surge(vehicle, d, ref, environment=env)
    a = at.simulate_surge(vehicle, at.design_pi(vehicle, 2, 40), ref)
    b = at.simulate_surge(v2, at.design_pi(vehicle, 2, 40), ref)
    assert both.sae[0] == pytest.approx(a.sae[0], rel=1e-12)
    assert both.sae[1] == pytest.approx(b.sae[0], rel=1e-12)
    assert abs(both.sae[0] - both.sae[1]) > 1e-6  # the vehicles do differ


def test_settings_validation():
    from auvtune.errors import ValidationError

    for kw, word in (
        (dict(dt=0), "dt"),
        (dict(substeps=0), "substeps"),
        (dict(method="rk45"), "method"),
        (dict(desired="best"), "desired"),
        (dict(epsilon=1.5), "epsilon"),
    ):
        with pytest.raises(ValidationError, match=word):
            Settings(**kw)


def test_pitch_through_ninety_degrees_stops_the_candidate():
    """Eq. (1) is singular at theta = +-pi/2: a run that reaches it is marked diverged, not 'ok'.

    A constant pitch moment drives theta past pi/2 within a sample interval of
    the singularity; the check must not depend on landing near it at a sample.
    """
    import auvtune as at

    v = at.default_vehicle()
    K1 = 2001
    tau = np.zeros((1, K1, 6))
    tau[0, :, 4] = -2.0  # M: with I_y - M_qdot < 0 this pitches the nose up
    tau[0, :, 5] = -0.05
    xend, rec, status = at.simulate_open_loop(v, tau, 0.01, record=1)
    theta = rec[0, :, 4]
    assert status[0] == Status.DIVERGED
    reached = np.flatnonzero(np.abs(theta) >= np.pi / 2 - 1e-9)
    assert reached.size == 0 or np.all(
        theta[reached] == 0
    )  # nothing recorded beyond the singularity
    # the same push for a short time stays below 90 degrees and is ok
    xend, rec, status = at.simulate_open_loop(v, tau[:, :50], 0.01, record=1)
    assert status[0] == Status.OK and np.max(np.abs(rec[0, :50, 4])) < np.pi / 2


def test_kernel_tanh_is_within_an_ulp_of_one_everywhere(accuracy):
    """The kernels' branch-free tanh (the switching term of eqs. 7, 8) against tanh in extended
    precision (x87 long double, rounded to double): absolute error at most 1.2e-16 (an ulp of
    values near 1) from 1e-300 to overflow, odd, +-1 at +-inf, NaN at NaN."""
    import math

    from auvtune.kernels import tanh

    if np.finfo(np.longdouble).eps > 1e-18:
        pytest.fail(
            "this platform's long double is not extended precision: use another reference here"
        )
    rng = np.random.default_rng(11)
    xs = np.concatenate(
        [np.logspace(-300, 3, 1500), rng.uniform(0, 25, 1500), [0.0, 5e-324, 19.06, 22.0, 800.0]]
    )
    xs = np.concatenate([xs, -xs])
    got = np.array([tanh(float(x)) for x in xs])
    want = np.tanh(xs.astype(np.longdouble)).astype(np.float64)
    accuracy("kernel tanh, max |error| vs long-double tanh", np.abs(got - want).max(), 1.2e-16)
    assert np.array_equal(np.signbit(got), np.signbit(xs)) and np.all(
        np.abs(got) <= 1.0
    )  # odd, bounded
    assert tanh(math.inf) == 1.0 and tanh(-math.inf) == -1.0 and math.isnan(tanh(math.nan))


def test_kernel_sincos_matches_libm():
    """The kernels' own branch-free sin/cos (eqs. 1, 4) agree with math.sin/cos to a few ulp
    for |x| <= 1e5, in each of the four quadrants, and give NaN for NaN and +-inf."""
    import math

    from auvtune.kernels import _sincos

    rng = np.random.default_rng(7)
    xs = np.concatenate(
        [
            rng.uniform(-4, 4, 2000),
            rng.uniform(-1e5, 1e5, 2000),
            [0.0, -0.0, np.pi / 2, -np.pi / 2, np.pi, 1e-300, 1e5, -1e5],
            # either side of each quadrant's edges, positive and negative turns
            np.pi / 4 * np.arange(-16, 17) + 1e-9,
            np.pi / 4 * np.arange(-16, 17) - 1e-9,
        ]
    )
    for x in xs:
        s, c = _sincos(float(x))
        assert abs(s - math.sin(x)) <= 4 * np.spacing(max(abs(math.sin(x)), 1e-300)) + 1e-16 * (
            abs(x) > 1
        )
        assert abs(c - math.cos(x)) <= 4 * np.spacing(max(abs(math.cos(x)), 1e-300)) + 1e-16 * (
            abs(x) > 1
        )
    for x in (math.nan, math.inf, -math.inf):
        s, c = _sincos(x)
        assert math.isnan(s) and math.isnan(c), x


def test_engine_arguments_are_checked_at_the_boundary():
    """A record count may be any integral number; a wrong argument is one ValidationError."""
    v = at.default_vehicle()
    tau = np.zeros((1, 11, 6))
    simulate_open_loop, ValidationError = at.simulate_open_loop, at.ValidationError
    for record in (np.float32(2.0), np.int64(2), 2.0):
        _, rec, _ = simulate_open_loop(v, tau, 0.01, k0=np.array([0, 0]), record=record)
        assert rec.shape == (2, 11, 20)
    for kw, field in [
        ({"record": 1.5}, "record"),
        ({"record": -1}, "record"),
        ({"k0": np.array([0.5])}, "k0"),
        ({"steps": np.array([11])}, "steps"),
        ({"ref_idx": np.array([1])}, "experiments index"),
        ({"x0": np.zeros((1, 11))}, "x0"),
    ]:
        with pytest.raises(ValidationError) as info:
            simulate_open_loop(v, tau, 0.01, **kw)
        assert str(info.value).startswith(f"{field} = ") and "\n" not in str(info.value)
    with pytest.raises(ValidationError, match=r"^tau = "):
        simulate_open_loop(v, np.zeros(6), 0.01)
    with pytest.raises(ValidationError, match=r"^design = "):
        at.simulate_smc(v, at.design_pi(v, [2.0], [40.0]), at.reference.make("step", "heading"))


# ------------------------------------------------------------ exact discretisation
@pytest.mark.parametrize(
    "params,tloss",
    [
        pytest.param((0, -39, -40), None, marks=SLOW),
        ((0, -4, -6), (0, 0.02, 0, 0, 0, -0.01)),
    ],
)
def test_exact_heading_matches_solve_ivp_beyond_rk4(vehicle, accuracy, params, tloss):
    """method = "exact" (the linear heading model by its matrix exponential, the force held
    over each step) against solve_ivp at rtol 1e-12: the states agree to integration
    tolerance, two orders of magnitude closer than RK4 at the same dt, with T_loss too."""
    raw = rm.table2_schedule("heading")
    ref = at.reference.schedule("heading")
    tl = None if tloss is None else np.array(tloss, float)
    out = run_reference(vehicle, "heading", params, raw, tloss=tl, rtol=1e-12, atol=1e-14)
    ex = run_engine(vehicle, "heading", params, ref, settings=Settings(method="exact"), tloss=tl)
    rk = run_engine(vehicle, "heading", params, ref, tloss=tl)
    e_exact, e_rk4 = rel(ex[2], out["x"]), rel(rk[2], out["x"])
    accuracy(f"exact heading {params}: states vs solve_ivp", e_exact, 1e-8)
    assert e_exact < e_rk4 / 100, (e_exact, e_rk4)
    check_against_reference(accuracy, f"exact heading {params}", *ex, out, state_tol=1e-8)


def test_exact_discretisation_is_the_matrix_exponential():
    """exact_heading's A_d is expm(A h) of eq. (3)'s matrix, and composing two half steps
    gives one whole step (the semigroup property of an exact discretisation)."""
    from scipy.linalg import expm

    from auvtune import kernels as kn
    from auvtune.engine import exact_heading, vehicle_rows

    rows = vehicle_rows([at.default_vehicle()])
    p = rows[0]
    A = np.array(
        [
            [p[kn.Y_V] / p[kn.M_V], p[kn.Y_R] / p[kn.M_V], 0.0],
            [p[kn.N_V] / p[kn.I_ZE], p[kn.N_R] / p[kn.I_ZE], 0.0],
            [0.0, 1.0, 0.0],
        ]
    )
    z = exact_heading(rows, 0.02)[0]
    np.testing.assert_allclose(z[:9].reshape(3, 3), expm(A * 0.02), rtol=1e-13, atol=1e-16)
    half = exact_heading(rows, 0.01)[0]
    Ah, bh = half[:9].reshape(3, 3), half[9:12]
    np.testing.assert_allclose(Ah @ Ah, z[:9].reshape(3, 3), rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(Ah @ bh + bh, z[9:12], rtol=1e-12, atol=1e-18)


def test_exact_is_refused_where_the_model_is_not_linear(vehicle):
    """One ValidationError naming settings.method and the reason: diving, surge, the combined
    vehicle, quadratic damping, a current."""
    ex = Settings(method="exact")
    cases = {
        "diving model": lambda: at.simulate_smc(
            vehicle,
            at.design_smc(vehicle, "diving", [[0, -1, -2, -3]]),
            at.reference.schedule("diving"),
            settings=ex,
        ),
        "surge model": lambda: at.simulate_surge(
            vehicle, at.design_pi(vehicle, 2, 4), at.reference.schedule("surge"), settings=ex
        ),
        "quadratic damping": lambda: at.simulate_smc(
            vehicle.replace(Y_vv=-5.0),
            at.design_smc(vehicle, "heading", [[0, -1, -2]]),
            at.reference.schedule("heading"),
            settings=ex,
        ),
        "current": lambda: at.simulate_smc(
            vehicle,
            at.design_smc(vehicle, "heading", [[0, -1, -2]]),
            at.reference.schedule("heading"),
            settings=ex,
            environment=at.Environment(current=np.array([0.2, 0.1, 0.0])),
        ),
    }
    for why, call in cases.items():
        with pytest.raises(at.ValidationError, match=rf"settings.method = 'exact'.*{why}"):
            call()


# ------------------------------------------------------------ thruster geometries
def _with_geometry(veh, name):
    """``veh``'s hydrodynamics with the thrusters of the packaged vehicle ``name``: the
    paper's couplings keep its SMC designs possible, the geometry is the other vehicle's."""
    data = tomllib.loads(veh.to_toml())
    data.pop("thrusters")
    data["thruster"] = [
        {"name": t.name, "position": list(t.position), "direction": list(t.direction)}
        for t in at.vehicle.packaged_vehicle(name).geometry
    ]
    return at.vehicle.vehicle_from_dict(data, source=name)


@pytest.mark.parametrize("name", [pytest.param("bluerov2", marks=SLOW), "bluerov2-heavy"])
def test_combined_vehicle_with_6_and_8_thrusters_vs_reference(vehicle, accuracy, name):
    """Fig. 1 on the BlueROV2 (6 thrusters) and the Heavy (8): T from [d; r x d] by numpy's
    cross product, the allocation by a null-space least-squares solve (tests/reference_model),
    integrated by solve_ivp. On the 6-thruster frame the horizontal thrusters' 8.5 cm below the
    centre of gravity pitch the vehicle with every surge force, which the verticals cannot
    balance; with the paper's pitch inertia (I_y - M_qdot = -0.349) that diverges within a
    second, so there the surge reference is held at zero (pure yaw moments cancel in pitch)."""
    veh = _with_geometry(vehicle, name)
    assert veh.n_thrusters == len(at.vehicle.packaged_vehicle(name).geometry)
    duration = 12.0
    raws, refs = _table2_schedules(duration)
    if name == "bluerov2":
        raws["surge"] = np.zeros_like(raws["surge"])
    if name == "bluerov2":
        refs["surge"] = at.reference.piecewise([6, 12, 18, 24, 30], [0.0] * 5, duration, 0.01)
    d = _combined(veh)
    # two RK4 substeps: with one, the roll the verticals' sway compensation excites makes
    # RK4's own error 2.6e-6 (relative) on the 6-thruster frame
    res = at.simulate_vehicle(
        veh,
        d,
        refs["surge"],
        refs["heading"],
        refs["diving"],
        record=1,
        settings=Settings(substeps=2),
    )
    assert res.status_names == ["ok"]
    n = veh.n_thrusters
    rec = res.records[0]
    assert rec.shape[1] == 12 + n + 3
    out = _combined_reference(veh, d, raws)
    label = f"combined {name} ({n} thrusters) {duration:g} s"
    accuracy(f"{label}: 12 states", rel(rec[:, :12], out["x"]), STATE_TOL)
    accuracy(f"{label}: thrusts", rel(rec[:, 12 : 12 + n], out["f"]), FORCE_TOL)
    accuracy(f"{label}: demanded X, Z, N", rel(rec[:, 12 + n :], out["tau_c"]), FORCE_TOL)
    ts = rm.thrust_stats(out["f"])
    assert res.thrust_peak.shape == (1, n)
    assert rel(res.thrust_peak[0], ts["peak"]) <= 5 * FORCE_TOL
    tr = res.trajectory(0)
    assert tr["thrusters"] == veh.thruster_names and all(k in tr for k in veh.thruster_names)


# ------------------------------------------------------------ constant forces (offsets)
OFFSETS = {"X_0": 0.4, "Y_0": -0.2, "Z_0": 1.5, "K_0": 0.01, "M_0": -0.02, "N_0": 0.05}


@pytest.mark.parametrize(
    "sub,params",
    [
        pytest.param("surge", (1, 3), marks=SLOW),
        pytest.param("heading", (0, -4, -6), marks=SLOW),
        ("diving", (0, -1, -2, -3)),
    ],
)
def test_subsystem_with_constant_forces_vs_reference(vehicle, accuracy, sub, params):
    """Net buoyancy, trim moments and biases (the [offsets] of a vehicle file) with a T_loss
    beside them: the reference adds each force in its rate equation, the engine turns it
    into an acceleration on the T_loss path."""
    veh = vehicle.replace(**OFFSETS)
    tl = np.array([0.05, 0.02, -0.01, 0.03, 0.01, -0.02])
    raw = rm.table2_schedule(sub, duration=12.0)
    ref = at.reference.piecewise([6, 12], rm.TABLE2[sub][:2], 12.0, 0.01)
    res, tr, x, force, f = run_engine(veh, sub, params, ref, tloss=tl)
    out = run_reference(veh, sub, params, raw, tloss=tl)
    check_against_reference(
        accuracy, f"{sub} {params} offsets + T_loss 12 s", res, tr, x, force, f, out
    )
    # and they matter: without them the trajectory is another one
    res0, *_ = run_engine(vehicle, sub, params, ref, tloss=tl)
    assert abs(res0.sae[0] - res.sae[0]) > 1e-3 * res.sae[0]


@pytest.mark.slow
def test_combined_vehicle_with_constant_forces_and_per_candidate_vehicles(vehicle, accuracy):
    """Two candidates on two vehicles (one with offsets, one without) in one batch: each
    against the reference, so the rows the engine builds per (condition, vehicle) pair are
    the right ones."""
    veh = vehicle.replace(**OFFSETS)
    duration = 12.0
    raws, refs = _table2_schedules(duration)
    d = _combined(vehicle)
    two = CombinedDesign(
        at.design_pi(vehicle, [2, 2], [40, 40]),
        at.design_smc(vehicle, "heading", [[0, -39, -40]] * 2),
        at.design_smc(vehicle, "diving", [[0, -1, -2, -3]] * 2),
    )
    res = at.simulate_vehicle(
        vehicle,
        two,
        refs["surge"],
        refs["heading"],
        refs["diving"],
        record=2,
        environment=at.Environment(vehicles=[veh, vehicle], veh_idx=[0, 1]),
    )
    assert res.status_names == ["ok", "ok"]
    for i, v in enumerate((veh, vehicle)):
        out = _combined_reference(v, d, raws)
        label = f"combined {'with' if i == 0 else 'without'} offsets {duration:g} s"
        accuracy(f"{label}: 12 states", rel(res.records[i][:, :12], out["x"]), STATE_TOL)


def test_combined_batch_with_8_thrusters_equals_each_run_alone(vehicle):
    """Eight candidates in flight together on the 8-thruster geometry: each one's thrust
    figures and states are those of its run alone (per-thruster arrays sized by the vehicle,
    not by eq. 9's five)."""
    veh = _with_geometry(vehicle, "bluerov2-heavy")
    refs = {s: at.reference.schedule(s) for s in ("surge", "heading", "diving")}
    hl = [[0, -39 + j, -40 + j] for j in range(8)]
    d = CombinedDesign(
        at.design_pi(veh, [2.0] * 8, [40.0 - j for j in range(8)]),
        at.design_smc(veh, "heading", hl),
        at.design_smc(veh, "diving", [[0, -1, -2, -3]] * 8),
    )
    res = at.simulate_vehicle(veh, d, refs["surge"], refs["heading"], refs["diving"], record=8)
    for i in range(8):
        di = CombinedDesign(_take(d.surge, [i]), _take(d.heading, [i]), _take(d.diving, [i]))
        one = at.simulate_vehicle(
            veh, di, refs["surge"], refs["heading"], refs["diving"], record=1
        )
        np.testing.assert_array_equal(res.thrust_peak[i], one.thrust_peak[0])
        np.testing.assert_array_equal(res.thrust_tv[i], one.thrust_tv[0])
        np.testing.assert_array_equal(res.records[i], one.records[0])


# ------------------------------------------------------------ reduced-order designs
@pytest.mark.parametrize(
    "sub,params", [("heading", (0.0, -6.0)), pytest.param("diving", (0.0, -2.0), marks=SLOW)]
)
def test_reduced_order_smc_on_the_bluerov2_vs_reference(accuracy, sub, params):
    """The BlueROV2's decoupled heading and diving (two eigenvalues placed, quadratic damping
    in the plant) on Table 2's schedule for 12 s, against solve_ivp with the same k and h."""
    veh = at.vehicle.packaged_vehicle("bluerov2")
    duration = 12.0
    raws, refs = _table2_schedules(duration)
    raw, ref = raws[sub], refs[sub]
    res = simulate(veh, sub, [params], ref, record=1)
    assert res.status_names == ["ok"], res.status_names
    tr = res.trajectory(0)
    x = np.column_stack([tr[n] for n in STATE_NAMES[sub]])
    force = tr[{"heading": "N", "diving": "Z"}[sub]]
    out = run_reference(veh, sub, params, raw)
    label = f"{sub} {params} bluerov2 (reduced order) {duration:g} s"
    accuracy(f"{label}: states", rel(x, out["x"]), STATE_TOL)
    accuracy(f"{label}: controller output", rel(force, out["force"]), FORCE_TOL)
    sae = rm.sum_abs_error(out["desired"], out["actual"])
    accuracy(f"{label}: sum |e| (relative)", abs(res.sae[0] - sae) / sae, SAE_TOL)
    # the unreachable states stay at rest: nothing drives them in the subsystem model
    rest = ("v",) if sub == "heading" else ("q", "theta")
    assert all(np.all(tr[n] == 0) for n in rest)


def test_a_diverged_runs_idle_thrusters_report_no_thrust(vehicle):
    """eta = 1e308 drives the heading loop's force to infinity: the run diverges, and the
    thrusters with no share of the yaw moment report 0 (0 x inf was NaN, with numpy's
    warning), the others infinity."""
    import warnings

    d = at.design_smc(vehicle, "heading", [[0, -39, -40]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = at.simulate_smc(vehicle, d, at.reference.schedule("heading"), eta=1e308)
    assert res.status[0] == Status.DIVERGED
    share = at.allocation.allocation_matrix(vehicle)[:, 5]
    peak = np.asarray(res.thrust_peak)[0]
    assert np.all(peak[share == 0] == 0) and np.all(np.isinf(peak[share != 0]))
    assert np.any(share == 0) and np.any(share != 0)
