"""Numba kernels of the simulation engine: the only place that integrates the model.

Everything here is a batch: candidate ``i`` has its own controller parameters
and indexes its vehicle parameter row, reference and disturbance series. Each
candidate runs its samples ``k = 0..K`` in order:

1. the controller reads the state at ``t_k`` and its output is held until
   ``t_{k+1}`` (zero-order hold);
2. the tracking metrics of the sample are accumulated;
3. the plant is integrated over ``[t_k, t_{k+1}]`` with ``nsub`` RK4 (or Euler)
   sub-steps.

A candidate whose state becomes non-finite or exceeds ``bound`` is marked
diverged and stops. ``fastmath`` omits the no-NaN/no-Inf flags on purpose: the
divergence test must see NaN.

How the work is laid out (this is what makes the kernels fast; the arithmetic
of a candidate is the same whatever the layout):

* Only candidates with ``status == OK`` are run (:func:`_deal`). They are dealt
  into chunks, candidate ``todo[c], todo[c + nch], ...`` to chunk ``c``, so every
  chunk samples the whole batch evenly (sweeps are ordered by their grid and
  diverging candidates cluster); the chunks are run in parallel (``prange``).
* Within a chunk, :data:`LANES` candidates are in flight at once, one per
  lane; the sample loop goes round the lanes, and a lane whose candidate has
  finished (or diverged) takes the next one of the chunk. One candidate's
  samples are a chain of dependent floating-point operations, so a single
  candidate leaves the core waiting on latencies; the independent chains of
  the other lanes fill those gaps. This works the same for the nonlinear
  models as for the linear one.
* The state and the running sums of a lane live in small per-chunk arrays
  (one row per lane); outputs are written once per candidate when it finishes,
  so the threads never write to the same cache line in the sample loop.
* ``1 / (m - X_udot)`` and the other effective masses are inverted once per
  vehicle row (:func:`_inverses`); the subsystem coefficients are read once
  per sample interval into a tuple (:func:`_p_heading`, :func:`_p_diving`);
  the state of a subsystem is scalars, not a small array; the controllers
  are written out for 3 and 4 states (:func:`_control3`, :func:`_control4`).
* sin and cos of the same angle come from one inlined :func:`sincos`; the
  controllers' tanh (a libm call) is taken for all lanes before the rest of
  their step, so that the call does not force the whole step's live values
  out of the registers.

* The 6-DOF RK4 is a loop over its four stages, so the compiled code holds
  one copy of the model, not four: that halves the kernel's compile time
  for a few per cent of speed. All kernels are cached on disk
  (``cache=True``): the first process compiles them (about 16 s), later ones
  load them (well under a second).

Per candidate the arithmetic is the one of the equations; the results agree
with a plain one-candidate-at-a-time loop to rounding (relative 2e-14 on the
subsystems, ~1e-11 on the combined vehicle, whose lightly damped modes
amplify rounding differences). ``benchmarks/engine.py`` times the kernels.

The plain reference that the tests check these against is written
independently in ``tests/reference_model.py`` (scipy ``solve_ivp``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Layout of a vehicle parameter row (see vehicle.vehicle_to_array).
P_NAMES = (
    "m_u", "X_u", "X_uu",
    "m_v", "Y_v", "Y_vv", "Y_r",
    "m_w", "Z_w", "Z_ww", "Z_q",
    "I_xe", "K_p", "K_pp",
    "I_ye", "M_q", "M_qq", "M_w",
    "I_ze", "N_r", "N_rr", "N_v",
    "Wzb",
)
(M_U, X_U, X_UU, M_V, Y_V, Y_VV, Y_R, M_W, Z_W, Z_WW, Z_Q, I_XE, K_P, K_PP,
 I_YE, M_Q, M_QQ, M_WW, I_ZE, N_R, N_RR, N_V, WZB) = range(len(P_NAMES))

# Subsystem models of the SMC kernel.
HEADING, DIVING = 0, 1
RK4, EULER = 0, 1
OK, DESIGN_FAILED, DIVERGED = 0, 1, 2
# Columns of the per-channel tracking accumulators.
ACC_SAE, ACC_RSUM, ACC_RCNT, ACC_DSUM = 0, 1, 2, 3
N_ACC = 4
# Columns of the per-actuator statistics.
ST_PEAK, ST_TV, ST_SQ = 0, 1, 2

#: Candidates in flight per chunk (see the module docstring).
LANES = 4
#: Most candidates per chunk.
CHUNK = 64

_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}  # no 'nnan'/'ninf'
_OPTS = dict(cache=True, fastmath=_FM, error_model="numpy")

# ------------------------------------------------------------------ scheduling
@njit(inline="always", **_OPTS)
def _deal(status):
    """Candidates to run (status OK) and the number of chunks they are dealt into."""
    todo = np.nonzero(status == OK)[0]
    n = todo.shape[0]
    per = min(CHUNK, max(LANES, n // 32))  # >= 32 chunks once there are enough candidates
    return todo, (n + per - 1) // per


@njit(inline="always", **_OPTS)
def _inverses(veh):
    """1 / effective mass or inertia of each vehicle row, axes (u, v, w, p, q, r)."""
    iv = np.empty((veh.shape[0], 6))
    for r in range(veh.shape[0]):
        iv[r, 0] = 1.0 / veh[r, M_U]
        iv[r, 1] = 1.0 / veh[r, M_V]
        iv[r, 2] = 1.0 / veh[r, M_W]
        iv[r, 3] = 1.0 / veh[r, I_XE]
        iv[r, 4] = 1.0 / veh[r, I_YE]
        iv[r, 5] = 1.0 / veh[r, I_ZE]
    return iv


# ---------------------------------------------------------------- sin and cos
# pi/2 in three parts (the first two with 33 significant bits, so that q * part
# is exact for |q| < 2^20), and 2/pi.
_PIO2_1, _PIO2_2, _PIO2_3 = 1.5707963267341256, 6.077100506303966e-11, 2.0222662487959506e-21
_2OPI = 0.6366197723675814
_THETA_MAX = 0.5 * math.pi - 1e-9
# sin r = r + r z S(z), cos r = 1 - z / 2 + z^2 C(z), z = r^2, |r| <= pi/4: S and C
# of degree 5 fitted (mpmath.chebyfit, 40 digits) to (sin r - r) / r^3 and
# (cos r - 1 + r^2 / 2) / r^4 on [0, (pi/4)^2]; fit error below 1.5e-17 relative.
_S = (-0.16666666666666666, 0.008333333333330948, -0.00019841269836758574, 2.755731610255244e-06,
      -2.5051131845003624e-08, 1.5918129294866608e-10)
_C = (0.041666666666666664, -0.0013888888888887398, 2.480158729876569e-05, -2.7557317271729793e-07,
      2.08761462684032e-09, -1.1382632425521717e-11)


@njit(cache=True, fastmath={"nsz", "contract"}, error_model="numpy")
def _reduce(x):
    """x = q pi/2 + r, |r| <= pi/4 (Cody-Waite). Own strict flags: re-associating
    the three subtractions would lose the low parts of pi/2. Small enough for
    LLVM to inline it with its flags."""
    q = math.floor(x * _2OPI + 0.5)
    return ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3, q


@njit(inline="always", **_OPTS)
def sincos(x):
    """(sin x, cos x) in one go, for the trigonometric terms of eqs. (1) and (4).

    Reduction to |r| <= pi/4 (:func:`_reduce`), the polynomials above in
    Estrin's form (short dependency chains), then the quadrant q mod 4 picks
    and signs them. Within 2 ulp of the correctly rounded values for
    |x| <= 1e5 (checked against mpmath when written); outside that range, and
    for NaN / inf, it defers to ``math.sin`` and ``math.cos``. Cheaper than the
    two libm calls it replaces, and it inlines (no call in the step).
    """
    if not (abs(x) <= 1e5):
        return math.sin(x), math.cos(x)
    r, q = _reduce(x)
    z = r * r
    z2 = z * z
    z4 = z2 * z2
    ps = (_S[0] + z * _S[1]) + z2 * (_S[2] + z * _S[3]) + z4 * (_S[4] + z * _S[5])
    pc = (_C[0] + z * _C[1]) + z2 * (_C[2] + z * _C[3]) + z4 * (_C[4] + z * _C[5])
    s = r + r * z * ps
    c = 1.0 - 0.5 * z + z2 * pc
    n = int(q)
    ss = 1.0 - (n & 2)  # sign of sin: - in quadrants 2, 3
    sc = 1.0 - ((n + 1) & 2)  # sign of cos: - in quadrants 1, 2
    if n & 1:
        return ss * c, sc * s
    return ss * s, sc * c


# --------------------------------------------------------------------- metrics
@njit(inline="always", **_OPTS)
def _track(acc, l, c, d, a, thr):
    """Accumulate sample metrics: sum |e|, eq. (10)'s ratio (|d| >= thr only), sum |d|."""
    e = abs(d - a)
    acc[l, c, ACC_SAE] += e
    ad = abs(d)
    acc[l, c, ACC_DSUM] += ad
    if ad >= thr and ad > 0.0:
        acc[l, c, ACC_RSUM] += e / ad
        acc[l, c, ACC_RCNT] += 1.0


@njit(inline="always", **_OPTS)
def _stat(st, l, j, u, u_prev, k):
    """Peak |u|, total variation and sum of u^2 of actuator j."""
    au = abs(u)
    if au > st[l, j, ST_PEAK]:
        st[l, j, ST_PEAK] = au
    if k > 0:
        st[l, j, ST_TV] += abs(u - u_prev)
    st[l, j, ST_SQ] += u * u


# ----------------------------------------------------------------- right-hand sides
@njit(inline="always", **_OPTS)
def rhs_surge(u, X, p, tl):
    """Eq. (2): u_dot = ((X_u + X_u|u| |u|) u + X) / (m - X_udot) + T_loss_u."""
    return ((p[X_U] + p[X_UU] * abs(u)) * u + X) / p[M_U] + tl


@njit(inline="always", **_OPTS)
def _p_heading(veh, vi, iv):
    """Heading coefficients of vehicle row ``vi``, read once per sample interval."""
    return (veh[vi, Y_V], veh[vi, Y_VV], veh[vi, Y_R], iv[vi, 1],
            veh[vi, N_R], veh[vi, N_RR], veh[vi, N_V], iv[vi, 5])


@njit(inline="always", **_OPTS)
def _p_diving(veh, vi, iv):
    """Diving coefficients of vehicle row ``vi``, read once per sample interval."""
    return (veh[vi, Z_W], veh[vi, Z_WW], veh[vi, Z_Q], iv[vi, 2],
            veh[vi, M_Q], veh[vi, M_QQ], veh[vi, M_WW], veh[vi, WZB], iv[vi, 4])


@njit(inline="always", **_OPTS)
def _f_heading(v, r, N, p, tlv, tlr):
    """Eq. (3) with Y_r r in sway: (v_dot, r_dot, psi_dot) under yaw moment N."""
    Yv, Yvv, Yr, imv, Nr, Nrr, Nv, iiz = p
    return (((Yv + Yvv * abs(v)) * v + Yr * r) * imv + tlv,
            ((Nr + Nrr * abs(r)) * r + Nv * v + N) * iiz + tlr,
            r)


@njit(inline="always", **_OPTS)
def _f_diving(w, q, th, Z, p, tlw, tlq):
    """Eq. (4): (w_dot, q_dot, theta_dot, z_n_dot) under heave force Z (eq. (1) at u = v = phi = 0)."""
    Zw, Zww, Zq, imw, Mq, Mqq, Mw, Wzb, iiy = p
    sth, cth = sincos(th)
    return (((Zw + Zww * abs(w)) * w + Zq * q + Z) * imw + tlw,
            ((Mq + Mqq * abs(q)) * q + Mw * w + Wzb * sth) * iiy + tlq,
            q,
            w * cth)


@njit(inline="always", **_OPTS)
def _interval_heading(v, r, ps, N, p, tlv, tlr, h, nsub, method):
    """Integrate the heading model over one sample interval (N held)."""
    for _ in range(nsub):
        a0, a1, a2 = _f_heading(v, r, N, p, tlv, tlr)
        if method == EULER:
            v, r, ps = v + h * a0, r + h * a1, ps + h * a2
            continue
        b0, b1, b2 = _f_heading(v + 0.5 * h * a0, r + 0.5 * h * a1, N, p, tlv, tlr)
        c0, c1, c2 = _f_heading(v + 0.5 * h * b0, r + 0.5 * h * b1, N, p, tlv, tlr)
        d0, d1, d2 = _f_heading(v + h * c0, r + h * c1, N, p, tlv, tlr)
        v += h / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        r += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        ps += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    return v, r, ps


@njit(inline="always", **_OPTS)
def _interval_diving(w, q, th, z, Z, p, tlw, tlq, h, nsub, method):
    """Integrate the diving model over one sample interval (Z held)."""
    for _ in range(nsub):
        a0, a1, a2, a3 = _f_diving(w, q, th, Z, p, tlw, tlq)
        if method == EULER:
            w, q, th, z = w + h * a0, q + h * a1, th + h * a2, z + h * a3
            continue
        b0, b1, b2, b3 = _f_diving(w + 0.5 * h * a0, q + 0.5 * h * a1, th + 0.5 * h * a2, Z, p, tlw, tlq)
        c0, c1, c2, c3 = _f_diving(w + 0.5 * h * b0, q + 0.5 * h * b1, th + 0.5 * h * b2, Z, p, tlw, tlq)
        d0, d1, d2, d3 = _f_diving(w + h * c0, q + h * c1, th + h * c2, Z, p, tlw, tlq)
        w += h / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        q += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        th += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        z += h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
    return w, q, th, z


@njit(inline="always", **_OPTS)
def rhs_full(x, l, tau, veh, vi, iv, dist, di, k, dx):
    """6-DOF model of lane ``l``: eq. (1) kinematics in full and eqs. (2)-(4) plus roll.

    ``x[l] = (x_n, y_n, z_n, phi, theta, psi, u, v, w, p, q, r)``,
    ``tau[l] = (X, Y, Z, K, M, N)``, ``dist[di, k]`` the T_loss accelerations;
    the rates go to ``dx[l]``.
    """
    ph, th, ps = x[l, 3], x[l, 4], x[l, 5]
    u, v, w, pr, q, r = x[l, 6], x[l, 7], x[l, 8], x[l, 9], x[l, 10], x[l, 11]
    sph, cph = sincos(ph)
    sth, cth = sincos(th)
    sps, cps = sincos(ps)
    icth = 1.0 / cth
    tth = sth * icth
    dx[l, 0] = u * cps * cth + v * (cps * sth * sph - sps * cph) + w * (sps * sph + cps * cph * sth)
    dx[l, 1] = u * sps * cth + v * (cps * cph + sph * sth * sps) + w * (sth * sps * cph - cps * sph)
    dx[l, 2] = -u * sth + v * cth * sph + w * cth * cph
    dx[l, 3] = pr + q * sph * tth + r * cph * tth
    dx[l, 4] = q * cph - r * sph
    dx[l, 5] = (q * sph + r * cph) * icth
    dx[l, 6] = ((veh[vi, X_U] + veh[vi, X_UU] * abs(u)) * u + tau[l, 0]) * iv[vi, 0] + dist[di, k, 0]
    dx[l, 7] = ((veh[vi, Y_V] + veh[vi, Y_VV] * abs(v)) * v + veh[vi, Y_R] * r + tau[l, 1]) * iv[vi, 1] + dist[di, k, 1]
    dx[l, 8] = ((veh[vi, Z_W] + veh[vi, Z_WW] * abs(w)) * w + veh[vi, Z_Q] * q + tau[l, 2]) * iv[vi, 2] + dist[di, k, 2]
    dx[l, 9] = ((veh[vi, K_P] + veh[vi, K_PP] * abs(pr)) * pr + veh[vi, WZB] * sph
                + tau[l, 3]) * iv[vi, 3] + dist[di, k, 3]
    dx[l, 10] = ((veh[vi, M_Q] + veh[vi, M_QQ] * abs(q)) * q + veh[vi, M_WW] * w + veh[vi, WZB] * sth
                 + tau[l, 4]) * iv[vi, 4] + dist[di, k, 4]
    dx[l, 11] = ((veh[vi, N_R] + veh[vi, N_RR] * abs(r)) * r + veh[vi, N_V] * v
                 + tau[l, 5]) * iv[vi, 5] + dist[di, k, 5]


@njit(inline="always", **_OPTS)
def _interval_full(x, xt, a1, a2, a3, a4, l, tau, veh, vi, iv, dist, di, k, h, nsub, method):
    """Integrate lane ``l`` of the 6-DOF model over one sample interval (tau held).

    RK4 as a loop over its four stages (one copy of the model in the compiled
    code): stage rates ``a1[l]``, the weighted sum in ``a2[l]``.
    """
    for _ in range(nsub):
        for j in range(12):
            xt[l, j] = x[l, j]
        for s in range(4):
            rhs_full(xt, l, tau, veh, vi, iv, dist, di, k, a1)
            if method == EULER:
                for j in range(12):
                    x[l, j] += h * a1[l, j]
                break
            w = 2.0 if s == 1 or s == 2 else 1.0
            c = h if s == 2 else 0.5 * h
            for j in range(12):
                a2[l, j] = a1[l, j] if s == 0 else a2[l, j] + w * a1[l, j]
                xt[l, j] = x[l, j] + c * a1[l, j]
            if s == 3:
                for j in range(12):
                    x[l, j] += h / 6.0 * a2[l, j]


# Eqs. (7)-(8): u = -k^T x + (h^T b)^-1 (h^T xdot_d - eta tanh(s / phi)), s = h^T (x - x_d),
# written out for the 3 heading states and the 4 diving states. The state is
# (x0, x1, ...); the desired state is ref[ri, k, o:o+n] and its derivative
# ref[ri, k, o+n:o+2n]; kk[i], hh[i] are candidate i's k and h. The kernels
# take tanh(s / phi) for all lanes first and then the rest: a libm call in
# the middle of a lane's step makes the compiler spill every live register.
@njit(inline="always", **_OPTS)
def _surface3(x0, x1, x2, ref, ri, k, o, hh, i):
    """s = h^T (x - x_d), 3 states."""
    return hh[i, 0] * (x0 - ref[ri, k, o]) + hh[i, 1] * (x1 - ref[ri, k, o + 1]) + hh[i, 2] * (x2 - ref[ri, k, o + 2])


@njit(inline="always", **_OPTS)
def _control3(x0, x1, x2, ref, ri, k, o, kk, hh, i, hbinv, eta, sw):
    """u from the switching term sw = tanh(s / phi), 3 states."""
    ueq = kk[i, 0] * x0 + kk[i, 1] * x1 + kk[i, 2] * x2
    hxd = hh[i, 0] * ref[ri, k, o + 3] + hh[i, 1] * ref[ri, k, o + 4] + hh[i, 2] * ref[ri, k, o + 5]
    return -ueq + hbinv * (hxd - eta * sw)


@njit(inline="always", **_OPTS)
def _surface4(x0, x1, x2, x3, ref, ri, k, o, hh, i):
    """s = h^T (x - x_d), 4 states."""
    return (hh[i, 0] * (x0 - ref[ri, k, o]) + hh[i, 1] * (x1 - ref[ri, k, o + 1]) + hh[i, 2] * (x2 - ref[ri, k, o + 2])
            + hh[i, 3] * (x3 - ref[ri, k, o + 3]))


@njit(inline="always", **_OPTS)
def _control4(x0, x1, x2, x3, ref, ri, k, o, kk, hh, i, hbinv, eta, sw):
    """u from the switching term sw = tanh(s / phi), 4 states."""
    ueq = kk[i, 0] * x0 + kk[i, 1] * x1 + kk[i, 2] * x2 + kk[i, 3] * x3
    hxd = (hh[i, 0] * ref[ri, k, o + 4] + hh[i, 1] * ref[ri, k, o + 5] + hh[i, 2] * ref[ri, k, o + 6]
           + hh[i, 3] * ref[ri, k, o + 7])
    return -ueq + hbinv * (hxd - eta * sw)


# --------------------------------------------------------------------------- kernels
@njit(parallel=True, **_OPTS)
def surge_kernel(kp, ki, veh, veh_idx, ref, ref_idx, thr, dist, dist_idx,
                 dt, nsub, method, bound, rec, acc, ust, status, nrun):
    """PI surge loop, eqs. (2), (5): X_k = K_p e_k + K_i I_k, I_{k+1} = I_k + e_k dt."""
    N = kp.shape[0]
    K1 = ref.shape[1]
    nrec = rec.shape[0]
    h = dt / nsub
    for i in prange(N):
        if status[i] != OK:
            continue
        p = veh[veh_idx[i]]
        ri = ref_idx[i]
        di = dist_idx[i]
        a = acc[i:i + 1]
        st = ust[i:i + 1]
        u = 0.0
        integ = 0.0
        X_prev = 0.0
        for k in range(K1):
            ud = ref[ri, k, 0]
            e = ud - u
            X = kp[i] * e + ki[i] * integ
            integ += e * dt
            _track(a, 0, 0, ud, u, thr[ri, 0])
            _stat(st, 0, 0, X, X_prev, k)
            X_prev = X
            if i < nrec:
                rec[i, k, 0] = u
                rec[i, k, 1] = X
            nrun[i] = k + 1
            if k == K1 - 1:
                break
            tl = dist[di, k, 0]
            for _ in range(nsub):
                if method == EULER:
                    u = u + h * rhs_surge(u, X, p, tl)
                else:
                    a1 = rhs_surge(u, X, p, tl)
                    a2 = rhs_surge(u + 0.5 * h * a1, X, p, tl)
                    a3 = rhs_surge(u + 0.5 * h * a2, X, p, tl)
                    a4 = rhs_surge(u + h * a3, X, p, tl)
                    u = u + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            if not (abs(u) <= bound):
                status[i] = DIVERGED
                break


@njit(parallel=True, **_OPTS)
def smc_kernel(model, kgain, hvec, hbinv, eta, phi, veh, veh_idx, ref, ref_idx, thr,
               dist, dist_idx, dt, nsub, method, bound, rec, acc, ust, status, nrun):
    """Sliding-mode loop of the heading (model 0) or diving (model 1) subsystem.

    ``ref[r, k]`` holds ``x_d`` (n values) then ``xdot_d`` (n values).
    """
    n = kgain.shape[1]
    K1 = ref.shape[1]
    nrec = rec.shape[0]
    tr = n - 1 if model == DIVING else 2  # tracked state: z_n or psi
    h = dt / nsub
    iv = _inverses(veh)
    todo, nch = _deal(status)
    nt = todo.shape[0]
    for c in prange(nch):
        slot = np.full(LANES, -1, np.int64)  # candidate of each lane, -1 when idle
        ks = np.zeros(LANES, np.int64)  # its next sample
        x = np.zeros((LANES, n))
        a = np.zeros((LANES, 1, N_ACC))
        st = np.zeros((LANES, 1, 3))
        fp = np.zeros(LANES)
        sw = np.zeros(LANES)
        taken = 0  # candidates of this chunk started so far
        while True:
            live = 0
            for l in range(LANES):
                if slot[l] < 0 and c + taken * nch < nt:
                    i = todo[c + taken * nch]
                    taken += 1
                    slot[l] = i
                    ks[l] = 0
                    fp[l] = 0.0
                    for j in range(n):
                        x[l, j] = 0.0
                    for j in range(N_ACC):
                        a[l, 0, j] = acc[i, 0, j]
                    for j in range(3):
                        st[l, 0, j] = ust[i, 0, j]
                if slot[l] >= 0:
                    live += 1
            if live == 0:
                break
            busy = True
            while busy:
                for l in range(LANES):  # the switching terms first: libm calls with little else live
                    i = slot[l]
                    if i >= 0:
                        k = ks[l]
                        ri = ref_idx[i]
                        if model == HEADING:
                            sw[l] = math.tanh(_surface3(x[l, 0], x[l, 1], x[l, 2], ref, ri, k, 0, hvec, i) / phi[i])
                        else:
                            s = _surface4(x[l, 0], x[l, 1], x[l, 2], x[l, 3], ref, ri, k, 0, hvec, i)
                            sw[l] = math.tanh(s / phi[i])
                for l in range(LANES):
                    i = slot[l]
                    if i < 0:
                        continue
                    k = ks[l]
                    ri = ref_idx[i]
                    if model == HEADING:
                        f = _control3(x[l, 0], x[l, 1], x[l, 2], ref, ri, k, 0, kgain, hvec, i, hbinv[i], eta[i], sw[l])
                    else:
                        f = _control4(x[l, 0], x[l, 1], x[l, 2], x[l, 3], ref, ri, k, 0, kgain, hvec, i, hbinv[i],
                                      eta[i], sw[l])
                    _track(a, l, 0, ref[ri, k, tr], x[l, tr], thr[ri, 0])
                    _stat(st, l, 0, f, fp[l], k)
                    fp[l] = f
                    if i < nrec:
                        for j in range(n):
                            rec[i, k, j] = x[l, j]
                        rec[i, k, n] = f
                    done = k == K1 - 1
                    if not done:
                        vi = veh_idx[i]
                        di = dist_idx[i]
                        if model == HEADING:
                            x0, x1, x2 = _interval_heading(x[l, 0], x[l, 1], x[l, 2], f, _p_heading(veh, vi, iv),
                                                           dist[di, k, 1], dist[di, k, 5], h, nsub, method)
                            x3 = 0.0
                        else:
                            x0, x1, x2, x3 = _interval_diving(x[l, 0], x[l, 1], x[l, 2], x[l, 3], f,
                                                              _p_diving(veh, vi, iv), dist[di, k, 2], dist[di, k, 4],
                                                              h, nsub, method)
                            x[l, 3] = x3
                        x[l, 0] = x0
                        x[l, 1] = x1
                        x[l, 2] = x2
                        # not (|x| <= bound) is also true for NaN
                        if not (abs(x0) <= bound and abs(x1) <= bound and abs(x2) <= bound and abs(x3) <= bound):
                            status[i] = DIVERGED
                            done = True
                    if done:
                        for j in range(N_ACC):
                            acc[i, 0, j] = a[l, 0, j]
                        for j in range(3):
                            ust[i, 0, j] = st[l, 0, j]
                        nrun[i] = k + 1
                        slot[l] = -1
                        busy = False
                    else:
                        ks[l] = k + 1


# Combined-vehicle reference layout: u_d | x_d heading (3) | xdot_d heading (3) |
# x_d diving (4) | xdot_d diving (4)
CR_U, CR_H, CR_HD, CR_D, CR_DD = 0, 1, 4, 7, 11
N_CREF = 15
# Record columns of the combined vehicle: 12 states, 5 thrusts, X, Z, N demanded.
N_CREC = 20


@njit(parallel=True, **_OPTS)
def vehicle_kernel(open_loop, kp, ki, kh, hh, hbh, etah, phih, kd, hd, hbd, etad, phid,
                   Tm, Ta, veh, veh_idx, ref, ref_idx, thr, dist, dist_idx, x0, k0, nk,
                   dt, nsub, method, bound, rec, acc, fst, xend, status, nrun):
    """The combined vehicle of Fig. 1: PI surge, SMC heading, SMC diving, allocation, 6-DOF plant.

    Closed loop (``open_loop == 0``): the controllers demand tau_c = (X, 0, Z, 0, 0, N);
    the allocation gives ``f = Ta tau_c`` (Ta = pinv(T)) and the plant receives
    ``tau = T f`` (eq. 9 used both ways). Open loop (``open_loop == 1``): ``ref[r, k, :6]``
    is the generalised force applied at sample k (used by identification).

    Candidate ``i`` starts from ``x0[i]`` (if ``x0`` has rows) at sample ``k0[i]``
    and runs ``nk[i]`` intervals; ``xend`` receives its final state.
    """
    nrec = rec.shape[0]
    h = dt / nsub
    iv = _inverses(veh)
    todo, nch = _deal(status)
    nt = todo.shape[0]
    for c in prange(nch):
        slot = np.full(LANES, -1, np.int64)
        ks = np.zeros(LANES, np.int64)
        x = np.zeros((LANES, 12))
        xt = np.empty((LANES, 12))
        a1 = np.empty((LANES, 12))
        a2 = np.empty((LANES, 12))
        a3 = np.empty((LANES, 12))
        a4 = np.empty((LANES, 12))
        tau = np.zeros((LANES, 6))
        f = np.zeros((LANES, 5))
        fp = np.zeros((LANES, 5))
        integ = np.zeros(LANES)
        swh = np.zeros(LANES)
        swd = np.zeros(LANES)
        a = np.zeros((LANES, 3, N_ACC))
        st = np.zeros((LANES, 5, 3))
        taken = 0  # candidates of this chunk started so far
        while True:
            live = 0
            for l in range(LANES):
                if slot[l] < 0 and c + taken * nch < nt:
                    i = todo[c + taken * nch]
                    taken += 1
                    slot[l] = i
                    ks[l] = 0
                    integ[l] = 0.0
                    for j in range(12):
                        x[l, j] = x0[i, j] if x0.shape[0] > 0 else 0.0
                    for j in range(6):
                        tau[l, j] = 0.0
                    for j in range(5):
                        f[l, j] = 0.0
                        fp[l, j] = 0.0
                        for m in range(3):
                            st[l, j, m] = fst[i, j, m]
                    for ch in range(3):
                        for m in range(N_ACC):
                            a[l, ch, m] = acc[i, ch, m]
                if slot[l] >= 0:
                    live += 1
            if live == 0:
                break
            busy = True
            while busy:
                if open_loop == 0:  # switching terms first (libm calls, little else live)
                    for l in range(LANES):
                        i = slot[l]
                        if i >= 0:
                            k = k0[i] + ks[l]
                            ri = ref_idx[i]
                            swh[l] = math.tanh(_surface3(x[l, 7], x[l, 11], x[l, 5], ref, ri, k, CR_H, hh, i) / phih[i])
                            s = _surface4(x[l, 8], x[l, 10], x[l, 4], x[l, 2], ref, ri, k, CR_D, hd, i)
                            swd[l] = math.tanh(s / phid[i])
                for l in range(LANES):
                    i = slot[l]
                    if i < 0:
                        continue
                    kk = ks[l]
                    k = k0[i] + kk
                    ri = ref_idx[i]
                    if open_loop == 1:
                        for j in range(6):
                            tau[l, j] = ref[ri, k, j]
                    else:
                        e = ref[ri, k, CR_U] - x[l, 6]
                        X = kp[i] * e + ki[i] * integ[l]
                        integ[l] += e * dt
                        Nf = _control3(x[l, 7], x[l, 11], x[l, 5], ref, ri, k, CR_H, kh, hh, i, hbh[i], etah[i], swh[l])
                        Zf = _control4(x[l, 8], x[l, 10], x[l, 4], x[l, 2], ref, ri, k, CR_D, kd, hd, i, hbd[i],
                                       etad[i], swd[l])
                        _track(a, l, 0, ref[ri, k, CR_U], x[l, 6], thr[ri, 0])
                        _track(a, l, 1, ref[ri, k, CR_H + 2], x[l, 5], thr[ri, 1])
                        _track(a, l, 2, ref[ri, k, CR_D + 3], x[l, 2], thr[ri, 2])
                        # tau_c = (X, 0, Z, 0, 0, N): f = Ta tau_c, tau = T f
                        for j in range(5):
                            f[l, j] = Ta[j, 0] * X + Ta[j, 2] * Zf + Ta[j, 5] * Nf
                        for m in range(6):
                            s = 0.0
                            for j in range(5):
                                s += Tm[m, j] * f[l, j]
                            tau[l, m] = s
                        if i < nrec:
                            rec[i, kk, 17] = X
                            rec[i, kk, 18] = Zf
                            rec[i, kk, 19] = Nf
                    for j in range(5):
                        _stat(st, l, j, f[l, j], fp[l, j], kk)
                        fp[l, j] = f[l, j]
                    if i < nrec:
                        for j in range(12):
                            rec[i, kk, j] = x[l, j]
                        for j in range(5):
                            rec[i, kk, 12 + j] = f[l, j]
                    done = kk == nk[i]
                    if not done:
                        _interval_full(x, xt, a1, a2, a3, a4, l, tau, veh, veh_idx[i], iv, dist, dist_idx[i],
                                       k, h, nsub, method)
                        # theta must stay inside (-pi/2, pi/2): eq. (1) is singular at +-pi/2, and a
                        # sample-time test of cos(theta) alone misses a crossing between samples
                        bad = not (abs(x[l, 4]) < _THETA_MAX)
                        for j in range(12):
                            if not (abs(x[l, j]) <= bound):  # also true for NaN
                                bad = True
                        if bad:
                            status[i] = DIVERGED
                            done = True
                    if done:
                        for ch in range(3):
                            for m in range(N_ACC):
                                acc[i, ch, m] = a[l, ch, m]
                        for j in range(5):
                            for m in range(3):
                                fst[i, j, m] = st[l, j, m]
                        for j in range(12):
                            xend[i, j] = x[l, j]
                        nrun[i] = kk + 1
                        slot[l] = -1
                        busy = False
                    else:
                        ks[l] = kk + 1
