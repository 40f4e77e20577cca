"""Baseline for benchmarks/engine.py: the engine written in plain NumPy.

This is the obvious implementation a user would write without numba: the
state of the whole batch is one array of shape (N, n), a Python loop runs
over the time steps, and every operation is vectorised across the batch.
It follows the same discrete-time scheme as auvtune's engine (controller
sampled at t_k, output held over the interval, one RK4 step of the plant per
interval) and accumulates the same figures (sum |e|, eq. (10)'s sums, thrust
peak / total variation / sum of squares, the divergence test), so that both
do the same work. It is written from the paper's equations, not from the
engine's code; ``benchmarks/engine.py`` checks that the two agree.

Only what the benchmark needs: RK4, one step per sample, the "paper" desired
states handed in as arrays, zero disturbance.
"""

from __future__ import annotations

import numpy as np

from auvtune.engine import vehicle_rows
from auvtune.kernels import P_NAMES


def params(vehicle) -> dict[str, float]:
    """Vehicle parameters by name (effective masses ``m_u`` = m - X_udot and so on)."""
    return dict(zip(P_NAMES, (float(x) for x in vehicle_rows([vehicle])[0])))


class _Metrics:
    """Per-channel tracking sums and per-force thrust statistics of a batch."""

    def __init__(self, N, channels, forces, thr):
        self.sae = np.zeros((N, channels))
        self.rsum = np.zeros((N, channels))
        self.rcnt = np.zeros((N, channels))
        self.dsum = np.zeros((N, channels))
        self.thr = np.asarray(thr, float)
        self.peak = np.zeros((N, forces))
        self.tv = np.zeros((N, forces))
        self.sq = np.zeros((N, forces))
        self.f_prev = None

    def track(self, c, d, a):
        e = np.abs(d - a)
        self.sae[:, c] += e
        ad = abs(d)  # the desired value is the same for the whole batch
        self.dsum[:, c] += ad
        if ad >= self.thr[c] and ad > 0.0:
            self.rsum[:, c] += e / ad
            self.rcnt[:, c] += 1.0

    def thrust(self, f):
        af = np.abs(f)
        np.maximum(self.peak, af, out=self.peak)
        if self.f_prev is not None:
            self.tv += np.abs(f - self.f_prev)
        self.sq += f * f
        self.f_prev = f


def _smc(x, xd, xdd, k, h, hbinv, eta, phi):
    """u = -k^T x + (h^T b)^-1 (h^T xdot_d - eta tanh(s / phi)), s = h^T (x - x_d)."""
    s = np.einsum("ij,ij->i", h, x - xd)
    return -np.einsum("ij,ij->i", k, x) + hbinv * (h @ xdd - eta * np.tanh(s / phi))


def _rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def heading_rhs(P):
    def f(x, N):
        v, r = x[:, 0], x[:, 1]
        dx = np.empty_like(x)
        dx[:, 0] = ((P["Y_v"] + P["Y_vv"] * np.abs(v)) * v + P["Y_r"] * r) / P["m_v"]
        dx[:, 1] = ((P["N_r"] + P["N_rr"] * np.abs(r)) * r + P["N_v"] * v + N) / P["I_ze"]
        dx[:, 2] = r
        return dx

    return f


def diving_rhs(P):
    def f(x, Z):
        w, q, th = x[:, 0], x[:, 1], x[:, 2]
        dx = np.empty_like(x)
        dx[:, 0] = ((P["Z_w"] + P["Z_ww"] * np.abs(w)) * w + P["Z_q"] * q + Z) / P["m_w"]
        dx[:, 1] = (
            (P["M_q"] + P["M_qq"] * np.abs(q)) * q + P["M_w"] * w + P["Wzb"] * np.sin(th)
        ) / P["I_ye"]
        dx[:, 2] = q
        dx[:, 3] = w * np.cos(th)
        return dx

    return f


def simulate_smc(vehicle, subsystem, k, h, hb, eta, phi, xd, xdd, dt, eps, bound=1e12):
    """Heading (x = v, r, psi) or diving (x = w, q, theta, z_n) sliding-mode loop.

    ``xd``, ``xdd``: desired state and its derivative, shape (K + 1, n).
    Returns (sae, rsum, rcnt, dsum, force peak, force TV, force sum of squares, alive).
    """
    P = params(vehicle)
    f = heading_rhs(P) if subsystem == "heading" else diving_rhs(P)
    tr = 2 if subsystem == "heading" else 3
    N, n = k.shape
    hbinv = 1.0 / hb
    m = _Metrics(N, 1, 1, [eps * np.abs(xd[:, tr]).max()])
    x = np.zeros((N, n))
    alive = np.ones(N, bool)
    K1 = xd.shape[0]
    for j in range(K1):
        u = _smc(x, xd[j], xdd[j], k, h, hbinv, eta, phi)
        m.track(0, xd[j, tr], x[:, tr])
        m.thrust(u[:, None])
        if j == K1 - 1:
            break
        x = _rk4(f, x, u, dt)
        alive &= np.all(np.abs(x) <= bound, axis=1)
    return m, alive


def full_rhs(P, T):
    """6-DOF model: eq. (1) kinematics and eqs. (2)-(4) plus roll; thrusts f -> tau = T f."""

    def f(x, thrusts):
        tau = thrusts @ T.T
        ph, th, ps = x[:, 3], x[:, 4], x[:, 5]
        u, v, w, p, q, r = (x[:, j] for j in range(6, 12))
        cph, sph, cth, sth, cps, sps = (
            np.cos(ph),
            np.sin(ph),
            np.cos(th),
            np.sin(th),
            np.cos(ps),
            np.sin(ps),
        )
        dx = np.empty_like(x)
        dx[:, 0] = (
            u * cps * cth + v * (cps * sth * sph - sps * cph) + w * (sps * sph + cps * cph * sth)
        )
        dx[:, 1] = (
            u * sps * cth + v * (cps * cph + sph * sth * sps) + w * (sth * sps * cph - cps * sph)
        )
        dx[:, 2] = -u * sth + v * cth * sph + w * cth * cph
        dx[:, 3] = p + (q * sph + r * cph) * sth / cth
        dx[:, 4] = q * cph - r * sph
        dx[:, 5] = (q * sph + r * cph) / cth
        dx[:, 6] = ((P["X_u"] + P["X_uu"] * np.abs(u)) * u + tau[:, 0]) / P["m_u"]
        dx[:, 7] = ((P["Y_v"] + P["Y_vv"] * np.abs(v)) * v + P["Y_r"] * r + tau[:, 1]) / P["m_v"]
        dx[:, 8] = ((P["Z_w"] + P["Z_ww"] * np.abs(w)) * w + P["Z_q"] * q + tau[:, 2]) / P["m_w"]
        dx[:, 9] = ((P["K_p"] + P["K_pp"] * np.abs(p)) * p + P["Wzb"] * sph + tau[:, 3]) / P[
            "I_xe"
        ]
        dx[:, 10] = (
            (P["M_q"] + P["M_qq"] * np.abs(q)) * q + P["M_w"] * w + P["Wzb"] * sth + tau[:, 4]
        ) / P["I_ye"]
        dx[:, 11] = ((P["N_r"] + P["N_rr"] * np.abs(r)) * r + P["N_v"] * v + tau[:, 5]) / P["I_ze"]
        return dx

    return f


def simulate_vehicle(vehicle, T, Ta, kp, ki, heading, diving, u_d, hx, dx_, dt, eps, bound=1e12):
    """Combined vehicle of Fig. 1: PI surge, SMC heading and diving, f = pinv(T) tau_c, tau = T f.

    ``heading`` and ``diving`` are tuples (k, h, hb, eta, phi); ``u_d`` (K + 1,),
    ``hx`` = (x_d, xdot_d) of heading, ``dx_`` = (x_d, xdot_d) of diving.
    """
    P = params(vehicle)
    f = full_rhs(P, T)
    N = kp.shape[0]
    (kh, hh, hbh, etah, phih), (kd, hd, hbd, etad, phid) = heading, diving
    hxd, hxdd = hx
    dxd, dxdd = dx_
    thr = [eps * np.abs(u_d).max(), eps * np.abs(hxd[:, 2]).max(), eps * np.abs(dxd[:, 3]).max()]
    m = _Metrics(N, 3, 5, thr)
    x = np.zeros((N, 12))
    integ = np.zeros(N)
    tau_c = np.zeros((N, 6))
    alive = np.ones(N, bool)
    ih, idv = [7, 11, 5], [8, 10, 4, 2]
    K1 = len(u_d)
    for j in range(K1):
        e = u_d[j] - x[:, 6]
        tau_c[:, 0] = kp * e + ki * integ
        integ = integ + e * dt
        tau_c[:, 5] = _smc(x[:, ih], hxd[j], hxdd[j], kh, hh, 1.0 / hbh, etah, phih)
        tau_c[:, 2] = _smc(x[:, idv], dxd[j], dxdd[j], kd, hd, 1.0 / hbd, etad, phid)
        m.track(0, u_d[j], x[:, 6])
        m.track(1, hxd[j, 2], x[:, 5])
        m.track(2, dxd[j, 3], x[:, 2])
        thrusts = tau_c @ Ta.T
        m.thrust(thrusts)
        if j == K1 - 1:
            break
        x = _rk4(f, x, thrusts, dt)
        alive &= np.all(np.abs(x) <= bound, axis=1)
    return m, alive
