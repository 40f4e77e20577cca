"""Numba kernels of the simulation engine: the only place that integrates the model.

Everything here is a batch: candidate ``i`` has its own controller parameters
and indexes its vehicle parameter row, reference and disturbance series. The
loops run in parallel over candidates (``prange``); each candidate runs its
samples ``k = 0..K`` in order:

1. the controller reads the state at ``t_k`` and its output is held until
   ``t_{k+1}`` (zero-order hold);
2. the tracking metrics of the sample are accumulated;
3. the plant is integrated over ``[t_k, t_{k+1}]`` with ``nsub`` RK4 (or Euler)
   sub-steps.

A candidate whose state becomes non-finite or exceeds ``bound`` is marked
diverged and stops. ``fastmath`` omits the no-NaN/no-Inf flags on purpose: the
divergence test must see NaN.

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

_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}  # no 'nnan'/'ninf'
_OPTS = dict(cache=True, fastmath=_FM, error_model="numpy")


@njit(inline="always", **_OPTS)
def _track(acc, d, a, thr):
    """Accumulate sample metrics: sum |e|, eq. (10)'s ratio (|d| >= thr only), sum |d|."""
    e = abs(d - a)
    acc[ACC_SAE] += e
    ad = abs(d)
    acc[ACC_DSUM] += ad
    if ad >= thr and ad > 0.0:
        acc[ACC_RSUM] += e / ad
        acc[ACC_RCNT] += 1.0


@njit(inline="always", **_OPTS)
def _stat(st, u, u_prev, k):
    au = abs(u)
    if au > st[ST_PEAK]:
        st[ST_PEAK] = au
    if k > 0:
        st[ST_TV] += abs(u - u_prev)
    st[ST_SQ] += u * u


@njit(inline="always", **_OPTS)
def _bad(x, bound):
    for j in range(x.shape[0]):
        if not (abs(x[j]) <= bound):  # also true for NaN
            return True
    return False


# ----------------------------------------------------------------- right-hand sides
@njit(inline="always", **_OPTS)
def rhs_surge(u, X, p, tl):
    """Eq. (2): u_dot = ((X_u + X_u|u| |u|) u + X) / (m - X_udot) + T_loss_u."""
    return ((p[X_U] + p[X_UU] * abs(u)) * u + X) / p[M_U] + tl


@njit(inline="always", **_OPTS)
def rhs_sub(model, x, f, p, tl, dx):
    """Heading (v, r, psi) with input N, eq. (3); diving (w, q, theta, z_n) with input Z, eq. (4)."""
    if model == HEADING:
        v = x[0]
        r = x[1]
        dx[0] = ((p[Y_V] + p[Y_VV] * abs(v)) * v + p[Y_R] * r) / p[M_V] + tl[1]
        dx[1] = ((p[N_R] + p[N_RR] * abs(r)) * r + p[N_V] * v + f) / p[I_ZE] + tl[5]
        dx[2] = r
    else:
        w = x[0]
        q = x[1]
        th = x[2]
        dx[0] = ((p[Z_W] + p[Z_WW] * abs(w)) * w + p[Z_Q] * q + f) / p[M_W] + tl[2]
        dx[1] = ((p[M_Q] + p[M_QQ] * abs(q)) * q + p[M_WW] * w + p[WZB] * math.sin(th)) / p[I_YE] + tl[4]
        dx[2] = q
        dx[3] = w * math.cos(th)  # eq. (1) at u = v = phi = 0


@njit(inline="always", **_OPTS)
def rhs_full(x, tau, p, tl, dx):
    """6-DOF model: eq. (1) kinematics in full and eqs. (2)-(4) plus roll.

    ``x = (x_n, y_n, z_n, phi, theta, psi, u, v, w, p, q, r)``,
    ``tau = (X, Y, Z, K, M, N)``.
    """
    ph, th, ps = x[3], x[4], x[5]
    u, v, w, pr, q, r = x[6], x[7], x[8], x[9], x[10], x[11]
    cph, sph = math.cos(ph), math.sin(ph)
    cth, sth = math.cos(th), math.sin(th)
    cps, sps = math.cos(ps), math.sin(ps)
    tth = sth / cth
    dx[0] = u * cps * cth + v * (cps * sth * sph - sps * cph) + w * (sps * sph + cps * cph * sth)
    dx[1] = u * sps * cth + v * (cps * cph + sph * sth * sps) + w * (sth * sps * cph - cps * sph)
    dx[2] = -u * sth + v * cth * sph + w * cth * cph
    dx[3] = pr + q * sph * tth + r * cph * tth
    dx[4] = q * cph - r * sph
    dx[5] = q * sph / cth + r * cph / cth
    dx[6] = ((p[X_U] + p[X_UU] * abs(u)) * u + tau[0]) / p[M_U] + tl[0]
    dx[7] = ((p[Y_V] + p[Y_VV] * abs(v)) * v + p[Y_R] * r + tau[1]) / p[M_V] + tl[1]
    dx[8] = ((p[Z_W] + p[Z_WW] * abs(w)) * w + p[Z_Q] * q + tau[2]) / p[M_W] + tl[2]
    dx[9] = ((p[K_P] + p[K_PP] * abs(pr)) * pr + p[WZB] * sph + tau[3]) / p[I_XE] + tl[3]
    dx[10] = ((p[M_Q] + p[M_QQ] * abs(q)) * q + p[M_WW] * w + p[WZB] * sth + tau[4]) / p[I_YE] + tl[4]
    dx[11] = ((p[N_R] + p[N_RR] * abs(r)) * r + p[N_V] * v + tau[5]) / p[I_ZE] + tl[5]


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
        u = 0.0
        integ = 0.0
        X_prev = 0.0
        for k in range(K1):
            ud = ref[ri, k, 0]
            e = ud - u
            X = kp[i] * e + ki[i] * integ
            integ += e * dt
            _track(acc[i, 0], ud, u, thr[ri, 0])
            _stat(ust[i, 0], X, X_prev, k)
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


@njit(inline="always", **_OPTS)
def _smc(x, xd, xdd, kk, hh, hbinv, eta, phi, n):
    """Eqs. (7)-(8): u = -k^T x + (h^T b)^-1 (h^T xdot_d - eta tanh(s / phi)), s = h^T (x - x_d)."""
    s = 0.0
    ueq = 0.0
    hxd = 0.0
    for j in range(n):
        s += hh[j] * (x[j] - xd[j])
        ueq += kk[j] * x[j]
        hxd += hh[j] * xdd[j]
    return -ueq + hbinv * (hxd - eta * math.tanh(s / phi))


@njit(parallel=True, **_OPTS)
def smc_kernel(model, kgain, hvec, hbinv, eta, phi, veh, veh_idx, ref, ref_idx, thr,
               dist, dist_idx, dt, nsub, method, bound, rec, acc, ust, status, nrun):
    """Sliding-mode loop of the heading (model 0) or diving (model 1) subsystem.

    ``ref[r, k]`` holds ``x_d`` (n values) then ``xdot_d`` (n values).
    """
    N = kgain.shape[0]
    n = kgain.shape[1]
    K1 = ref.shape[1]
    nrec = rec.shape[0]
    tr = n - 1 if model == DIVING else 2  # tracked state: z_n or psi
    h = dt / nsub
    for i in prange(N):
        if status[i] != OK:
            continue
        p = veh[veh_idx[i]]
        ri = ref_idx[i]
        di = dist_idx[i]
        kk = kgain[i]
        hh = hvec[i]
        x = np.zeros(n)
        xt = np.empty(n)
        k1 = np.empty(n)
        k2 = np.empty(n)
        k3 = np.empty(n)
        k4 = np.empty(n)
        f_prev = 0.0
        for k in range(K1):
            rk = ref[ri, k]
            f = _smc(x, rk[:n], rk[n:], kk, hh, hbinv[i], eta[i], phi[i], n)
            _track(acc[i, 0], rk[tr], x[tr], thr[ri, 0])
            _stat(ust[i, 0], f, f_prev, k)
            f_prev = f
            if i < nrec:
                for j in range(n):
                    rec[i, k, j] = x[j]
                rec[i, k, n] = f
            nrun[i] = k + 1
            if k == K1 - 1:
                break
            tl = dist[di, k]
            for _ in range(nsub):
                rhs_sub(model, x, f, p, tl, k1)
                if method == EULER:
                    for j in range(n):
                        x[j] += h * k1[j]
                    continue
                for j in range(n):
                    xt[j] = x[j] + 0.5 * h * k1[j]
                rhs_sub(model, xt, f, p, tl, k2)
                for j in range(n):
                    xt[j] = x[j] + 0.5 * h * k2[j]
                rhs_sub(model, xt, f, p, tl, k3)
                for j in range(n):
                    xt[j] = x[j] + h * k3[j]
                rhs_sub(model, xt, f, p, tl, k4)
                for j in range(n):
                    x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            if _bad(x, bound):
                status[i] = DIVERGED
                break


@njit(inline="always", **_OPTS)
def _rk4_full(x, tau, p, tl, h, method, xt, k1, k2, k3, k4):
    rhs_full(x, tau, p, tl, k1)
    if method == EULER:
        for j in range(12):
            x[j] += h * k1[j]
        return
    for j in range(12):
        xt[j] = x[j] + 0.5 * h * k1[j]
    rhs_full(xt, tau, p, tl, k2)
    for j in range(12):
        xt[j] = x[j] + 0.5 * h * k2[j]
    rhs_full(xt, tau, p, tl, k3)
    for j in range(12):
        xt[j] = x[j] + h * k3[j]
    rhs_full(xt, tau, p, tl, k4)
    for j in range(12):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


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
    N = kp.shape[0]
    nrec = rec.shape[0]
    h = dt / nsub
    for i in prange(N):
        if status[i] != OK:
            continue
        p = veh[veh_idx[i]]
        ri = ref_idx[i]
        di = dist_idx[i]
        x = np.zeros(12)
        if x0.shape[0] > 0:
            for j in range(12):
                x[j] = x0[i, j]
        xt = np.empty(12)
        a1 = np.empty(12)
        a2 = np.empty(12)
        a3 = np.empty(12)
        a4 = np.empty(12)
        tau_c = np.zeros(6)
        tau = np.zeros(6)
        f = np.zeros(5)
        f_prev = np.zeros(5)
        xh = np.empty(3)
        xdv = np.empty(4)
        integ = 0.0
        kstart = k0[i]
        for kk in range(nk[i] + 1):
            k = kstart + kk
            rk = ref[ri, k]
            if open_loop == 1:
                for j in range(6):
                    tau[j] = rk[j]
            else:
                e = rk[CR_U] - x[6]
                tau_c[0] = kp[i] * e + ki[i] * integ
                integ += e * dt
                xh[0] = x[7]
                xh[1] = x[11]
                xh[2] = x[5]
                tau_c[5] = _smc(xh, rk[CR_H:CR_HD], rk[CR_HD:CR_D], kh[i], hh[i], hbh[i], etah[i], phih[i], 3)
                xdv[0] = x[8]
                xdv[1] = x[10]
                xdv[2] = x[4]
                xdv[3] = x[2]
                tau_c[2] = _smc(xdv, rk[CR_D:CR_DD], rk[CR_DD:N_CREF], kd[i], hd[i], hbd[i], etad[i], phid[i], 4)
                _track(acc[i, 0], rk[CR_U], x[6], thr[ri, 0])
                _track(acc[i, 1], rk[CR_H + 2], x[5], thr[ri, 1])
                _track(acc[i, 2], rk[CR_D + 3], x[2], thr[ri, 2])
                for j in range(5):
                    s = 0.0
                    for m in range(6):
                        s += Ta[j, m] * tau_c[m]
                    f[j] = s
                for m in range(6):
                    s = 0.0
                    for j in range(5):
                        s += Tm[m, j] * f[j]
                    tau[m] = s
            for j in range(5):
                _stat(fst[i, j], f[j], f_prev[j], kk)
                f_prev[j] = f[j]
            if i < nrec:
                for j in range(12):
                    rec[i, kk, j] = x[j]
                for j in range(5):
                    rec[i, kk, 12 + j] = f[j]
                rec[i, kk, 17] = tau_c[0]
                rec[i, kk, 18] = tau_c[2]
                rec[i, kk, 19] = tau_c[5]
            nrun[i] = kk + 1
            if kk == nk[i]:
                break
            tl = dist[di, k]
            for _ in range(nsub):
                _rk4_full(x, tau, p, tl, h, method, xt, a1, a2, a3, a4)
            if _bad(x, bound) or abs(math.cos(x[4])) < 1e-9:
                # also stops at theta = +-pi/2, where eq. (1) is singular
                status[i] = DIVERGED
                break
        for j in range(12):
            xend[i, j] = x[j]
