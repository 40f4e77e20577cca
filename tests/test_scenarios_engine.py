"""Disturbances and real thrusters in the engine, against independent references.

* The drift test: controller off, current on; the vehicle's velocity relaxes
  to the current's, u(t) = u_c (1 - exp(X_u t / (m - X_udot))), and it drifts
  at the current's speed (closed form).
* A plain reference written here from the equations (it imports nothing of
  auvtune's model code): the subsystems and the combined vehicle with
  current (damping on nu_r = nu - R^T v_c, the rotation built as Rz Ry Rx),
  T_loss series, sensor noise on the controllers' inputs, and thrusters with
  limits and a first-order lag (the applied thrust is the interval mean of
  the lag's exact response, written out here; integrated by solve_ivp at
  tight tolerances over each zero-order-hold interval).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import linprog
from test_engine import rel  # each state against its own size

import auvtune as at
from auvtune import reference as R
from auvtune.engine import CombinedDesign
from auvtune.thrusters import ThrusterModel, default_model

V = at.default_vehicle()
TOL = 2e-6  # relative: the engine's RK4 at dt = 0.01 against solve_ivp (as tests/test_engine.py)


def Rot(ph, th, ps):
    """NED rotation body -> world, Rz(psi) Ry(theta) Rx(phi)."""
    c, s = math.cos, math.sin
    Rz = np.array([[c(ps), -s(ps), 0], [s(ps), c(ps), 0], [0, 0, 1]])
    Ry = np.array([[c(th), 0, s(th)], [0, 1, 0], [-s(th), 0, c(th)]])
    Rx = np.array([[1, 0, 0], [0, c(ph), -s(ph)], [0, s(ph), c(ph)]])
    return Rz @ Ry @ Rx


def Tmat(v):
    return np.array(
        [
            [0, 0, 1, 1, 0],
            [0, 0, 0, 0, 0],
            [-1, -1, 0, 0, -1],
            [v.l_y1, -v.l_y2, 0, 0, 0],
            [-v.l_x1, -v.l_x2, 0, 0, v.l_x5],
            [0, 0, -v.l_y3, v.l_y4, 0],
        ],
        float,
    )


def nu_dot(v, nu, nu_r, eta_ang, tau, tl):
    """Eqs. (2)-(4) and roll with every damping/coupling term on the relative velocity."""
    u, vv, w, p, q, r = nu_r
    ph, th = eta_ang[0], eta_ang[1]
    W = v.m * v.g
    return np.array(
        [
            ((v.X_u + v.X_uu * abs(u)) * u + tau[0]) / (v.m - v.X_udot) + tl[0],
            ((v.Y_v + v.Y_vv * abs(vv)) * vv + v.Y_r * r + tau[1]) / (v.m - v.Y_vdot) + tl[1],
            ((v.Z_w + v.Z_ww * abs(w)) * w + v.Z_q * q + tau[2]) / (v.m - v.Z_wdot) + tl[2],
            ((v.K_p + v.K_pp * abs(p)) * p + W * v.z_b * math.sin(ph) + tau[3])
            / (v.I_x - v.K_pdot)
            + tl[3],
            ((v.M_q + v.M_qq * abs(q)) * q + v.M_w * w + W * v.z_b * math.sin(th) + tau[4])
            / (v.I_y - v.M_qdot)
            + tl[4],
            ((v.N_r + v.N_rr * abs(r)) * r + v.N_v * vv + tau[5]) / (v.I_z - v.N_rdot) + tl[5],
        ]
    )


def lag_step(c, f, T, dt):
    """Held command c from thrust f: (the interval's mean thrust, the thrust at its end)."""
    if T == 0:
        return c, c
    a = math.exp(-dt / T)
    return c + (f - c) * T / dt * (1 - a), c + (f - c) * a


def ode(fun, y, t0, t1):
    return solve_ivp(fun, (t0, t1), y, method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]


# ------------------------------------------------------------------- the drift
@pytest.mark.parametrize("speed, direction", [(0.3, 0.0), (0.25, 90.0)])
def test_vehicle_drifts_at_the_current_speed_with_the_controller_off(speed, direction):
    dt, K = 0.01, 3000
    cur = np.array(
        [speed * math.cos(math.radians(direction)), speed * math.sin(math.radians(direction)), 0.0]
    )
    env = at.Environment(current=cur)
    xend, rec, st = at.simulate_open_loop(V, np.zeros((K + 1, 6)), dt, record=1, environment=env)
    assert st[0] == 0
    x = rec[0, :, :12]
    t = np.arange(K + 1) * dt
    if direction == 0.0:  # along the body x axis: surge only, closed form
        tau_u = (V.m - V.X_udot) / -V.X_u
        u = speed * (1 - np.exp(-t / tau_u))
        xn = speed * (t - tau_u * (1 - np.exp(-t / tau_u)))
        assert rel(x[:, 6], u) < 1e-9 and rel(x[:, 0], xn) < 1e-9
        assert np.abs(x[:, [1, 2, 3, 4, 5, 7, 8, 9, 10, 11]]).max() < 1e-15  # nothing else moves
    # any direction: the velocity over ground tends to the current (the vehicle turns under the
    # sway-yaw coupling, but nu_r -> 0); after 30 s the drift equals the current to 1e-4
    vel = np.gradient(x[:, :3], dt, axis=0)
    np.testing.assert_allclose(vel[-50:].mean(axis=0), cur, atol=1e-4)
    assert np.linalg.norm(vel[-1]) == pytest.approx(speed, rel=1e-3)


def test_current_off_by_default_and_zero_current_changes_nothing():
    d = at.design_smc(V, "heading", [[0, -3, -4]])
    a = at.simulate_smc(V, d, R.schedule("heading"))
    still = at.Environment(current=np.zeros(3), noise=np.zeros((3001, 12)))
    b = at.simulate_smc(V, d, R.schedule("heading"), environment=still)
    assert np.array_equal(a.acc, b.acc) and np.array_equal(a.thrust_tv, b.thrust_tv)


# --------------------------------------------------- the subsystems, reference
def ref_subsystem(
    sub, gains, r, dt, *, thr=None, cur=None, noise=None, tl=None, eta=1.0, phi=1.0, aw=None
):
    """One candidate, one subsystem, from the equations. The subsystem keeps the other DOFs at
    0: surge at psi = theta = 0, heading at theta = phi = 0, diving at psi = phi = 0 (and
    u = v = 0). ``aw``: the surge PI's anti-windup as (kind, K_t), written out here from its
    textbook form: back-calculation I' = e + K_t (X_s - X) with X_s the clipped force
    ("back-calculation") or the force the lagged thrusters applied ("...-delivered");
    conditional integration I' = 0 while the limits cut X and e X > 0."""
    K1 = len(r)
    tl = np.zeros((K1, 6)) if tl is None else tl
    cur = np.zeros((K1, 3)) if cur is None else cur
    noise = np.zeros((K1, 12)) if noise is None else noise
    T = Tmat(V)
    P = np.linalg.pinv(T)
    axis = {"surge": 0, "heading": 5, "diving": 2}[sub]
    a = P[:, axis]
    if thr is not None:  # the feasible interval of the single force, by LP
        A = np.concatenate([a[:, None], -a[:, None]])
        b = np.concatenate([np.array(thr.f_max), -np.array(thr.f_min)])
        F_hi = linprog([-1.0], A_ub=A, b_ub=b, bounds=[(None, None)]).x[0]
        F_lo = linprog([1.0], A_ub=A, b_ub=b, bounds=[(None, None)]).x[0]
    idx = {"surge": [6], "heading": [7, 11, 5], "diving": [8, 10, 4, 2]}[sub]
    n = len(idx)
    y = np.zeros(12)
    fl = np.zeros(5)
    integ = 0.0
    out = {"x": np.zeros((K1, n)), "F": np.zeros(K1), "f": np.zeros((K1, 5))}
    for k in range(K1):
        meas = y + noise[k]
        if sub == "surge":
            e = r[k] - meas[6]
            F = gains[0] * e + gains[1] * integ
        else:
            kk, hh, hb, xd = gains
            xm = meas[idx]
            s = hh @ (xm - xd[k, :n])
            F = -kk @ xm + (hh @ xd[k, n:] - eta * math.tanh(s / phi)) / hb
        out["x"][k] = y[idx]
        out["F"][k] = F
        Fc = F if thr is None else min(max(F, F_lo), F_hi)
        fc = a * Fc
        fapp = np.zeros(5)
        for j in range(5):
            fapp[j], fl[j] = lag_step(fc[j], fl[j], 0.0 if thr is None else thr.lag, dt)
        out["f"][k] = fapp
        if sub == "surge":
            kind, kt = aw or ("none", 0.0)
            applied = (T @ fapp)[axis]
            if kind == "conditional":
                integ += 0.0 if (Fc != F and e * F > 0) else e * dt
            else:
                target = applied if kind == "back-calculation-delivered" else Fc
                integ += (e + kt * (target - F)) * dt
        if k == K1 - 1:
            break
        tau = np.zeros(6)
        tau[axis] = (T @ fapp)[axis]
        free = {"surge": [6], "heading": [7, 11, 5], "diving": [8, 10, 4, 2]}[sub]
        y[free] = ode(subsystem_rhs(free, tau, cur[k], tl[k]), y[free], k * dt, (k + 1) * dt)
    return out


def subsystem_rhs(free, tau, cur, tl):
    """The right-hand side of one subsystem's states ``free`` (indices into (x, y, z, phi,
    theta, psi, nu)) over an interval with forces ``tau``, current ``cur`` and T_loss ``tl``
    held; the other DOFs stay 0."""

    def rhs(t, z):
        full = np.zeros(12)
        full[free] = z
        ph, th, ps = full[3], full[4], full[5]
        nu = full[6:]
        nu_r = nu.copy()
        nu_r[:3] = nu[:3] - Rot(ph, th, ps).T @ cur
        acc = nu_dot(V, nu, nu_r, full[3:6], tau, tl)
        d = np.zeros(12)
        d[6:] = acc
        d[5] = nu[5]  # heading: psi_dot = r
        d[4] = nu[4]  # diving: theta_dot = q
        d[2] = nu[2] * math.cos(th)  # diving: z_n_dot = w cos theta (u = v = phi = 0)
        return d[free]

    return rhs


def _case(sub, dur):
    ref = R.schedule(sub)
    K1 = int(round(dur / 0.01)) + 1
    r = ref.value[:K1]
    rng = np.random.default_rng(5)
    cur = np.column_stack(
        [0.2 + 0.05 * np.sin(np.arange(K1) * 0.01), np.full(K1, -0.1), np.full(K1, 0.03)]
    )
    noise = rng.normal(size=(K1, 12)) * 0.004
    tl = np.zeros((K1, 6))
    tl[:, {"surge": 0, "heading": 5, "diving": 2}[sub]] = 0.05 * np.sin(np.arange(K1) * 0.02)
    return R.Reference("case", 0.01, r, np.zeros(K1), np.zeros(K1)), cur, noise, tl


@pytest.mark.parametrize(
    "sub, params", [("surge", (1.0, 3.0)), ("heading", (0, -5, -8)), ("diving", (0, -1, -2, -3))]
)
def test_subsystem_with_current_noise_tloss_and_thrusters_vs_reference(sub, params, accuracy):
    ref, cur, noise, tl = _case(sub, 8.0)
    thr = ThrusterModel(
        f_min=(-6.0,) * 5, f_max=(8.0,) * 5, lag=0.08
    )  # small limits: saturation happens
    env = at.Environment(thrusters=thr, current=cur, noise=noise, tloss=tl)
    if sub == "surge":
        d = at.design_pi(V, params[0], params[1])
        res = at.simulate_surge(V, d, ref, environment=env, record=1)
        gains = (d.proportional_gain[0], d.integral_gain[0])
    else:
        d = at.design_smc(V, sub, [params])
        res = at.simulate_smc(V, d, ref, environment=env, record=1)
        n = len(params)
        xd = np.zeros((ref.steps, 2 * n))
        xd[:, {"heading": 2, "diving": 3}[sub]] = (
            ref.value
        )  # raw steps: x_d = (0.., r), xdot_d = 0
        gains = (d.k[0], d.h[0], d.hb[0], xd)
    out = ref_subsystem(sub, gains, ref.value, 0.01, thr=thr, cur=cur, noise=noise, tl=tl)
    tr = res.trajectory(0)
    names = {"surge": ["u"], "heading": ["v", "r", "psi"], "diving": ["w", "q", "theta", "z_n"]}[
        sub
    ]
    x = np.column_stack([tr[c] for c in names])
    accuracy(f"realistic {sub}: states", rel(x, out["x"]), TOL)
    f = np.column_stack([tr[f"f{j}"] for j in range(1, 6)])
    accuracy(f"realistic {sub}: applied thrusts f1..f5", rel(f, out["f"]), TOL)
    assert np.all(f <= 8.0) and np.all(f >= -6.0)
    assert res.time_in_saturation[0] > 0  # the case does saturate
    peak = np.abs(out["f"]).max(axis=0)
    accuracy(f"realistic {sub}: peak thrust", rel(res.thrust_peak[0], peak), TOL)


@pytest.mark.parametrize(
    # "none" is the plain PI, which the realistic surge case above runs against the reference
    "kind",
    [
        pytest.param("none", marks=pytest.mark.slow),
        "back-calculation",
        "back-calculation-delivered",
        "conditional",
    ],
)
def test_surge_antiwindup_vs_reference(kind, accuracy):
    """The PI's anti-windup kinds on small limits and a lag (the integral winds up without
    one): states and thrusts against the reference's own loop; each kind keeps the limits,
    and every anti-windup beats eq. (5)'s PI here."""
    ref, cur, noise, tl = _case("surge", 12.0)
    thr = ThrusterModel(f_min=(-6.0,) * 5, f_max=(8.0,) * 5, lag=0.08)
    env = at.Environment(thrusters=thr, current=cur, noise=noise, tloss=tl)
    d = at.design_pi(V, 1.0, 3.0, antiwindup=kind)
    res = at.simulate_surge(V, d, ref, environment=env, record=1)
    out = ref_subsystem(
        "surge",
        (d.proportional_gain[0], d.integral_gain[0]),
        ref.value,
        0.01,
        thr=thr,
        cur=cur,
        noise=noise,
        tl=tl,
        aw=(kind, float(np.atleast_1d(d.tracking_gain)[0])),
    )
    tr = res.trajectory(0)
    accuracy(f"surge anti-windup {kind}: u", rel(tr["u"], out["x"][:, 0]), TOL)
    accuracy(f"surge anti-windup {kind}: X commanded", rel(tr["X"], out["F"]), TOL)
    f = np.column_stack([tr[f"f{j}"] for j in range(1, 6)])
    accuracy(f"surge anti-windup {kind}: thrusts", rel(f, out["f"]), TOL)
    assert res.time_in_saturation[0] > 0
    if kind != "none":
        plain = at.simulate_surge(V, at.design_pi(V, 1.0, 3.0), ref, environment=env)
        assert res.sae[0] < plain.sae[0]


def test_antiwindup_codes_match_the_kernels_and_the_combined_vehicle_refuses_one():
    from auvtune import kernels as kn
    from auvtune.control import ANTIWINDUP, AW_CODES
    from auvtune.errors import ValidationError

    assert [AW_CODES[k] for k in ANTIWINDUP] == [
        kn.AW_NONE,
        kn.AW_DEMANDED,
        kn.AW_DELIVERED,
        kn.AW_CONDITIONAL,
    ]
    d = CombinedDesign(
        at.design_pi(V, 2.0, 9.0, antiwindup="conditional"),
        at.design_smc(V, "heading", [[0, -3, -4]]),
        at.design_smc(V, "diving", [[0, -1, -2, -3]]),
    )
    with pytest.raises(ValidationError, match="design.surge.antiwindup = 'conditional'"):
        at.simulate_vehicle(V, d, R.schedule("surge"))
    with pytest.raises(ValidationError, match="antiwindup = 'windup'"):
        at.design_pi(V, 2.0, 9.0, antiwindup="windup")
    assert np.all(at.design_pi(V, 2.0, 9.0).tracking_gain == 0)


# --------------------------------------------------- the combined vehicle, reference
def lex_alloc(tau_c, thr):
    """Allocation under limits: exact pinv when it fits, else lexicographic LPs by priority."""
    T = Tmat(V)
    P = np.linalg.pinv(T)
    X, Z, N = tau_c
    f0 = P @ np.array([X, 0, Z, 0, 0, N])
    lo, hi = np.array(thr.f_min), np.array(thr.f_max)
    if np.all(f0 >= lo) and np.all(f0 <= hi):
        return f0
    D = np.column_stack([P[:, 0] * X, P[:, 2] * Z, P[:, 5] * N])
    A, b = np.concatenate([D, -D]), np.concatenate([hi, -lo])
    bounds = [(0.0, 1.0)] * 3
    for k in [{"X": 0, "Z": 1, "N": 2}[a] for a in thr.priority]:
        c = np.zeros(3)
        c[k] = -1
        x = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs").x
        bounds[k] = (max(x[k] - 1e-11, 0.0), x[k])
    x = linprog(np.zeros(3), A_ub=A, b_ub=b, bounds=bounds, method="highs").x
    return np.clip(D @ x, lo, hi)


@pytest.mark.slow
def test_combined_vehicle_with_everything_on_vs_reference(accuracy):
    dur, dt = 6.0, 0.01
    K1 = int(round(dur / dt)) + 1
    ru = np.where(np.arange(K1) > 0, 1.2, 0.0)
    rpsi = np.where(np.arange(K1) > 0, 0.6, 0.0)
    rz = np.where(np.arange(K1) > 0, 0.8, 0.0)
    rng = np.random.default_rng(9)
    cur = np.column_stack([np.full(K1, 0.15), np.full(K1, 0.1), np.full(K1, 0.02)])
    noise = rng.normal(size=(K1, 12)) * 0.003
    thr = ThrusterModel(f_min=(-12.0,) * 5, f_max=(15.0,) * 5, lag=0.05, priority=("N", "Z", "X"))
    dp = at.design_pi(V, 1.0, 2.0)
    dh = at.design_smc(V, "heading", [[0, -3, -4]])
    dd = at.design_smc(V, "diving", [[0, -1, -2, -3]])
    mk = lambda a: R.Reference("r", dt, a, np.zeros(K1), np.zeros(K1))  # noqa: E731
    res = at.simulate_vehicle(
        V,
        CombinedDesign(dp, dh, dd),
        mk(ru),
        mk(rpsi),
        mk(rz),
        environment=at.Environment(thrusters=thr, current=cur, noise=noise),
        record=1,
    )
    T = Tmat(V)
    y, fl, integ = np.zeros(12), np.zeros(5), 0.0
    X_hist, f_hist = np.zeros((K1, 12)), np.zeros((K1, 5))
    kh, hh, hbh = dh.k[0], dh.h[0], dh.hb[0]
    kd, hd, hbd = dd.k[0], dd.h[0], dd.hb[0]
    for k in range(K1):
        m = y + noise[k]
        e = ru[k] - m[6]
        X = dp.proportional_gain[0] * e + dp.integral_gain[0] * integ
        integ += e * dt
        xh = m[[7, 11, 5]]
        N = -kh @ xh + (0 - math.tanh(hh @ (xh - [0, 0, rpsi[k]]))) / hbh
        xdv = m[[8, 10, 4, 2]]
        Z = -kd @ xdv + (0 - math.tanh(hd @ (xdv - [0, 0, 0, rz[k]]))) / hbd
        fc = lex_alloc((X, Z, N), thr)
        fa = np.zeros(5)
        for j in range(5):
            fa[j], fl[j] = lag_step(fc[j], fl[j], thr.lag, dt)
        X_hist[k], f_hist[k] = y, fa
        if k == K1 - 1:
            break
        tau = T @ fa

        def rhs(t, s, tau=tau, k=k):
            ph, th, ps = s[3:6]
            Rm = Rot(ph, th, ps)
            nu = s[6:]
            nu_r = nu.copy()
            nu_r[:3] = nu[:3] - Rm.T @ cur[k]
            E = np.array(
                [
                    [1, math.sin(ph) * math.tan(th), math.cos(ph) * math.tan(th)],
                    [0, math.cos(ph), -math.sin(ph)],
                    [0, math.sin(ph) / math.cos(th), math.cos(ph) / math.cos(th)],
                ]
            )
            return np.concatenate(
                [Rm @ nu[:3], E @ nu[3:], nu_dot(V, nu, nu_r, s[3:6], tau, np.zeros(6))]
            )

        y = ode(rhs, y, k * dt, (k + 1) * dt)
    rec = res.records[0]
    accuracy("realistic combined: 12 states", rel(rec[:, :12], X_hist), 5e-6)
    accuracy("realistic combined: applied thrusts", rel(rec[:, 12:17], f_hist), 5e-6)
    assert np.all(rec[:, 12:17] <= 15.0) and np.all(rec[:, 12:17] >= -12.0)
    assert res.time_in_saturation[0].max() > 0


def test_thrusters_off_by_default_even_with_a_realistic_model_available():
    d = at.design_smc(V, "heading", [[0, -39, -40]])
    ideal = at.simulate_smc(V, d, R.schedule("heading"))
    real = at.simulate_smc(
        V, d, R.schedule("heading"), environment=at.Environment(thrusters=default_model())
    )
    assert ideal.thrusters is None and real.thrusters == default_model()
    assert np.all(ideal.time_in_saturation == 0)
    # the paper's heading optimum asks for more than two T200s give; on real thrusters it saturates
    assert ideal.thrust_peak.max() > 51.5 and real.thrust_peak.max() <= 51.5
    assert real.time_in_saturation[0] > 1.0
    # the vehicle file can switch them on too
    vt = V.with_thrusters(default_model())
    again = at.simulate_smc(vt, d, R.schedule("heading"))
    assert np.array_equal(again.acc, real.acc)
    assert np.array_equal(
        at.simulate_smc(
            vt, d, R.schedule("heading"), environment=at.Environment(thrusters=False)
        ).acc,
        ideal.acc,
    )


@pytest.mark.slow
def test_a_compiling_run_and_a_cached_run_give_the_same_bits(tmp_path):
    """numba's first process compiles the kernels, later ones load them from its cache: both
    must give the same figures to the last bit, even for candidates chattering at their
    thrust limits, which turn any rounding difference into per-cent differences: the
    paper's PI on T200 thrusters with each anti-windup kind, the paper's heading and
    diving designs and the lag-aware ones, the combined vehicle. Fast-math
    're-association' broke this once (kernels._FM), contraction in the anti-windup's
    integral update another time."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, numpy as np, auvtune as at\n"
        "from auvtune.thrusters import default_model\n"
        "from auvtune.engine import CombinedDesign\n"
        "R = at.reference\n"
        "v = at.default_vehicle()\n"
        "env = at.Environment(thrusters=default_model())\n"
        "out = []\n"
        "def add(r):\n"
        "    figs = [r.acc, r.thrust_peak, r.thrust_tv, r.thrust_sq]\n"
        "    out.extend(float(x).hex() for a in figs for x in np.ravel(a))\n"
        "for aw in ('none', 'back-calculation', 'back-calculation-delivered', 'conditional'):\n"
        "    add(at.simulate_surge(v, at.design_pi(v, [2.0, 1.0], [40.0, 3.0], aw),\n"
        "                          R.smoothed(R.schedule('surge')), environment=env))\n"
        "hp, dp = [[0, -39, -40], [0, -2, -20]], [[0, -1, -2, -2.5]]\n"
        "for sub, p, lag in (('heading', hp, 0.0), ('diving', dp, 0.0),\n"
        "                    ('heading', [[0, -39, -40, -10], [0, -2, -36, -40]], 0.1),\n"
        "                    ('diving', [[0, -1.5, -2, -2.5, -3]], 0.1)):\n"
        "    d = at.design_smc(v, sub, p, lag=lag)\n"
        "    add(at.simulate_smc(v, d, R.schedule(sub), environment=env))\n"
        "cd = CombinedDesign(at.design_pi(v, 2.0, 40.0), at.design_smc(v, 'heading', hp[:1]),\n"
        "                    at.design_smc(v, 'diving', dp))\n"
        "refs = [R.schedule(s) for s in ('surge', 'heading', 'diving')]\n"
        "add(at.simulate_vehicle(v, cd, *refs, environment=env))\n"
        "print(json.dumps(out))\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
        )
        for _ in range(2)
    ]
    for r in runs:
        assert r.returncode == 0, r.stderr
    cold, warm = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
    assert any((tmp_path / "cache").rglob("*.nbi"))  # the second run did load a cache
    assert cold == warm
    # the reproduction compiles the realistic kernels beside its run only when the cache
    # lacks them: it tells from numba's index
    probe = "import auvtune.kernels as k; print(k.realistic_cached())"
    for cache, want in ((tmp_path / "cache", "True"), (tmp_path / "empty", "False")):
        r = subprocess.run(
            [sys.executable, "-c", probe],
            env=dict(os.environ, NUMBA_CACHE_DIR=str(cache)),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.stdout.strip() == want, (cache, r.stdout, r.stderr)


def test_tracking_time_defaults_and_refusals():
    from auvtune.errors import ValidationError

    d = at.design_pi(V, [2.0, 0.01], [9.0, 0.1], antiwindup="back-calculation")
    assert d.proportional_gain[1] <= 0  # mostly integral: K_p / K_i has no meaning there
    np.testing.assert_allclose(d.tracking_gain[0], 1.0 / d.proportional_gain[0])
    np.testing.assert_allclose(d.tracking_gain[1], 0.1 / d.integral_gain[1])  # 1 / omega_ns
    with pytest.raises(ValidationError, match=r"^tracking_time = \[0.5, 1.0, 2.0\]: expected"):
        at.design_pi(V, [2.0, 1.0], [9.0, 3.0], "back-calculation", [0.5, 1.0, 2.0])
    with pytest.raises(ValidationError, match=r"^tracking_time = "):
        at.design_pi(V, 2.0, 9.0, "back-calculation", -1.0)
