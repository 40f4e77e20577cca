"""Independent closed-loop reference simulator, written from the paper's equations.

This file is the yardstick the engine (``auvtune.kernels`` / ``auvtune.engine``)
is checked against. It shares no model code with the engine: it does not import
``auvtune.kernels``, ``auvtune.engine``, ``auvtune.dynamics``, ``auvtune.allocation``
or ``auvtune.reference``. It reads only

* the vehicle's parameters (fields of :class:`auvtune.vehicle.Vehicle`), and
* the controller gains (PI: K_p, K_i; SMC: k, h) computed by ``auvtune.control``,
  which the tests check separately against python-control and hand algebra.

Everything else is written here from the paper and docs/model.md:

* eq. (1) kinematics in full, written as the rotation matrix ``Rz(psi) Ry(theta) Rx(phi)``
  and the Euler-angle rate matrix (not as the expanded sums of the paper), with a guard at
  theta = +-pi/2;
* eqs. (2)-(4) with sway's ``Y_r r`` (resolution 1) and roll in the form of pitch;
* eq. (9)'s configuration matrix T used both ways (resolution 2): the controllers demand
  tau_c = (X, 0, Z, 0, 0, N), the thrusters get ``f = pinv(T) tau_c`` and the plant receives
  the forces and moments the five thrusts produce;
* the discrete-time controllers: sampled at t_k = k dt, output held (zero-order hold), the
  PI integral by forward Euler at the samples, eq. (7)-(8)'s sliding-mode law;
* optionally the smoothing filter ``x'' = w^2 (r - x) - 2 zeta w x'`` integrated together with
  the plant (r held over each interval);
* the metrics (sum of |e|, eq. 10 with exclusions, thrust figures).

The plant is integrated over each zero-order-hold interval separately with
``scipy.integrate.solve_ivp`` at tight tolerances, so within an interval the
right-hand side is smooth and the only error is solve_ivp's.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

RTOL = 1e-10
ATOL = 1e-12
METHOD = "DOP853"

# Table 2, written out again here: value on (0, 6], (6, 12], ..., (24, 30]; 0 at t = 0.
TABLE2 = {
    "surge": (1.5, 1.0, 0.5, 1.8, 0.0),
    "heading": (math.pi / 4, math.pi / 9, -math.pi / 18, -math.pi / 4, 0.0),
    "diving": (1.3, 0.3, 1.7, 0.2, 2.0),
}


def table2_schedule(subsystem: str, dt: float = 0.01, duration: float = 30.0) -> np.ndarray:
    """Table 2's schedule sampled at t_k = k dt (k = 0..K)."""
    K = int(round(duration / dt))
    vals = TABLE2[subsystem]
    out = np.zeros(K + 1)
    for k in range(1, K + 1):
        # segment j holds on (6 j, 6 (j + 1)]; compare in units of samples to avoid
        # 6.0 / 0.01 round-off putting t = 6 in the wrong segment
        j = math.ceil(k / round(6.0 / dt)) - 1
        out[k] = vals[min(j, 4)]
    return out


class Plant:
    """Vehicle parameters under the names of eqs. (1)-(4), (9)."""

    def __init__(self, veh):
        g = lambda name: float(getattr(veh, name))  # noqa: E731
        self.m = g("m")
        self.W = g("m") * g("g")
        self.zb = g("z_b")
        # effective masses / inertias: the denominators exactly as printed
        self.mu = g("m") - g("X_udot")
        self.mv = g("m") - g("Y_vdot")
        self.mw = g("m") - g("Z_wdot")
        self.Ix = g("I_x") - g("K_pdot")
        self.Iy = g("I_y") - g("M_qdot")
        self.Iz = g("I_z") - g("N_rdot")
        for name in (
            "X_u",
            "X_uu",
            "Y_v",
            "Y_vv",
            "Y_r",
            "Z_w",
            "Z_ww",
            "Z_q",
            "K_p",
            "K_pp",
            "M_q",
            "M_qq",
            "M_w",
            "N_r",
            "N_rr",
            "N_v",
        ):
            setattr(self, name, g(name))
        # constant generalised forces: net buoyancy, trim moments, biases (0 in the paper)
        for name in ("X_0", "Y_0", "Z_0", "K_0", "M_0", "N_0"):
            setattr(self, name, float(getattr(veh, name, 0.0)))
        self.geometry = getattr(veh, "geometry", None)
        if self.geometry is not None:
            # any number of thrusters: a column (force d, moment r x d) each, by numpy's cross
            self.T = np.array(
                [
                    np.concatenate([t.direction, np.cross(t.position, t.direction)])
                    for t in self.geometry
                ]
            ).T
            self.Tpinv = None
            self.b_heading = np.array([0.0, 1.0 / self.Iz, 0.0])
            self.b_diving = np.array([1.0 / self.mw, 0.0, 0.0, 0.0])
            return
        for name in ("l_y1", "l_y2", "l_y3", "l_y4", "l_x1", "l_x2", "l_x5"):
            setattr(self, name, g(name))
        # eq. (9): rows X, Y, Z, K, M, N; columns f1..f5
        self.T = np.array(
            [
                [0, 0, 1, 1, 0],
                [0, 0, 0, 0, 0],
                [-1, -1, 0, 0, -1],
                [self.l_y1, -self.l_y2, 0, 0, 0],
                [-self.l_x1, -self.l_x2, 0, 0, self.l_x5],
                [0, 0, -self.l_y3, self.l_y4, 0],
            ],
            dtype=float,
        )
        self.Tpinv = np.linalg.pinv(self.T)
        # input vectors b of the linear subsystem models (the SMC needs h^T b)
        self.b_heading = np.array([0.0, 1.0 / self.Iz, 0.0])
        self.b_diving = np.array([1.0 / self.mw, 0.0, 0.0, 0.0])

    # -- thrusters ----------------------------------------------------------
    def thrusts(self, X=0.0, Z=0.0, N=0.0) -> np.ndarray:
        """Allocation: f = pinv(T) (X, 0, Z, 0, 0, N) (eq. 9's layout).

        A geometry: the demanded (X, Z, N) exactly, then the other rows as near zero as
        least squares gets them, then the smallest thrusts: ``f = f0 + V z`` with f0 the
        least-norm solution of the demanded rows, V a basis of their null space (scipy)
        and z the least-norm least-squares solution of ``T_o (f0 + V z) = 0``.
        """
        if self.geometry is None:
            return self.Tpinv @ np.array([X, 0.0, Z, 0.0, 0.0, N])
        Td, To = self.T[[0, 2, 5]], self.T[[1, 3, 4]]
        f0 = np.linalg.lstsq(Td, np.array([X, Z, N]), rcond=None)[0]
        V = scipy.linalg.null_space(Td)
        if V.shape[1] == 0:
            return f0
        z = np.linalg.lstsq(To @ V, -To @ f0, rcond=1e-10)[0]
        return f0 + V @ z

    def forces(self, f) -> np.ndarray:
        """Generalised forces (X, Y, Z, K, M, N) produced by the thrusts (eq. 9 rows)."""
        if self.geometry is not None:
            return self.T @ np.asarray(f)
        f1, f2, f3, f4, f5 = f
        return np.array(
            [
                f3 + f4,
                0.0,
                -(f1 + f2 + f5),
                self.l_y1 * f1 - self.l_y2 * f2,
                -self.l_x1 * f1 - self.l_x2 * f2 + self.l_x5 * f5,
                -self.l_y3 * f3 + self.l_y4 * f4,
            ]
        )

    # -- eqs. (2)-(4) and roll ---------------------------------------------
    def u_dot(self, u, X, tl=0.0):
        return ((self.X_u + self.X_uu * abs(u)) * u + X + self.X_0) / self.mu + tl

    def v_dot(self, v, r, Y, tl=0.0):
        return ((self.Y_v + self.Y_vv * abs(v)) * v + self.Y_r * r + Y + self.Y_0) / self.mv + tl

    def w_dot(self, w, q, Z, tl=0.0):
        return ((self.Z_w + self.Z_ww * abs(w)) * w + self.Z_q * q + Z + self.Z_0) / self.mw + tl

    def p_dot(self, p, phi, K, tl=0.0):
        return (
            (self.K_p + self.K_pp * abs(p)) * p + self.W * self.zb * math.sin(phi) + K + self.K_0
        ) / self.Ix + tl

    def q_dot(self, q, w, theta, M, tl=0.0):
        return (
            (self.M_q + self.M_qq * abs(q)) * q
            + self.M_w * w
            + self.W * self.zb * math.sin(theta)
            + M
            + self.M_0
        ) / self.Iy + tl

    def r_dot(self, r, v, N, tl=0.0):
        return ((self.N_r + self.N_rr * abs(r)) * r + self.N_v * v + N + self.N_0) / self.Iz + tl


def rotation(phi, theta, psi) -> np.ndarray:
    """Body-to-NED rotation R = Rz(psi) Ry(theta) Rx(phi) (Fossen's zyx convention)."""
    c, s = math.cos, math.sin
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def euler_rates(phi, theta) -> np.ndarray:
    """Matrix of eq. (1)'s angle rates, (phi, theta, psi)_dot = E (p, q, r)."""
    ct = math.cos(theta)
    if abs(ct) < 1e-9:
        raise FloatingPointError("theta = +-pi/2: eq. (1) is singular")
    sp, cp, tt = math.sin(phi), math.cos(phi), math.tan(theta)
    return np.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]])


# ---------------------------------------------------------------------------
def _integrate(rhs, x, t0, t1, rtol=RTOL, atol=ATOL):
    sol = solve_ivp(rhs, (t0, t1), x, method=METHOD, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(sol.message)
    return sol.y[:, -1].copy()


def _filter_desired(r, xf, w, z):
    """Desired value and first two derivatives from the smoothing filter state."""
    return xf[0], xf[1], w * w * (r - xf[0]) - 2 * z * w * xf[1]


def simulate(
    veh,
    subsystem: str,
    r,
    dt: float,
    *,
    kp=None,
    ki=None,
    k=None,
    h=None,
    eta=1.0,
    phi=1.0,
    smooth=False,
    omega_o=2.0,
    zeta_o=1.0,
    tloss=None,
    desired="paper",
    r_d1=None,
    r_d2=None,
    rtol=RTOL,
    atol=ATOL,
):
    """Closed loop of one subsystem: 'surge' (PI), 'heading' or 'diving' (SMC).

    Parameters
    ----------
    r : array (K + 1,)
        The raw reference at the samples. Its derivatives are ``r_d1``, ``r_d2`` (analytic
        values at the samples, e.g. 1 and 0 for a ramp; default 0, as for Table 2's steps),
        unless ``smooth`` is set, in which case the controller tracks the output of the
        smoothing filter driven by r.
    k, h : the SMC gains and sliding-surface vector (from ``auvtune.control``).
    tloss : (6,) constant T_loss accelerations on (u, v, w, p, q, r).
    desired : "paper" (heading v_d = 0, as eq. 7 implies) or "feasible" (heading v_d from the
        sway model, v_d_dot = ((Y_v + Y_vv |v_d|) v_d + Y_r r_d) / (m - Y_vdot), integrated here
        as one more state with r_d held at its sampled value over each interval).

    Returns
    -------
    dict with ``t``, ``x`` (K + 1, n) the state at the samples, ``force`` (K + 1,) the
    held controller output, ``f`` (K + 1, n) thrusts, ``desired`` the tracked desired
    value, ``actual`` the tracked state.
    """
    P = Plant(veh)
    tl = np.zeros(6) if tloss is None else np.asarray(tloss, float)
    r = np.asarray(r, float)
    K1 = len(r)
    n = {"surge": 1, "heading": 3, "diving": 4}[subsystem]
    nf = 2 if smooth else 0
    feasible = subsystem == "heading" and desired == "feasible"
    iv = n + nf  # index of v_d when feasible
    y = np.zeros(n + nf + (1 if feasible else 0))
    X_hist = np.zeros((K1, n))
    F_hist = np.zeros(K1)
    f_hist = np.zeros((K1, P.T.shape[1]))
    d_hist = np.zeros(K1)
    integ = 0.0
    if subsystem != "surge":
        b = P.b_heading if subsystem == "heading" else P.b_diving
        k = np.asarray(k, float)
        h = np.asarray(h, float)
        hb = float(h @ b)
    for kk in range(K1):
        x = y[:n]
        if smooth:
            dv, d1, d2 = _filter_desired(r[kk], y[n:], omega_o, zeta_o)
        else:
            dv = r[kk]
            d1 = 0.0 if r_d1 is None else float(r_d1[kk])
            d2 = 0.0 if r_d2 is None else float(r_d2[kk])
        if subsystem == "surge":
            e = dv - x[0]
            F = kp * e + ki * integ
            integ += e * dt
            f = P.thrusts(X=F)
            d_hist[kk] = dv
        elif subsystem == "heading":
            vd = y[iv] if feasible else 0.0
            vd_dot = P.v_dot(vd, d1, 0.0) if feasible else 0.0
            xd = np.array([vd, d1, dv])  # (v_d, r_d, psi_d), eq. (7)
            xdd = np.array([vd_dot, d2, d1])
            s = h @ (x - xd)
            F = -k @ x + (h @ xdd - eta * math.tanh(s / phi)) / hb
            f = P.thrusts(N=F)
            d_hist[kk] = dv
        else:
            xd = np.array([d1, 0.0, 0.0, dv])  # (w_d, q_d, theta_d, z_d), eq. (8)
            xdd = np.array([d2, 0.0, 0.0, d1])
            s = h @ (x - xd)
            F = -k @ x + (h @ xdd - eta * math.tanh(s / phi)) / hb
            f = P.thrusts(Z=F)
            d_hist[kk] = dv
        X_hist[kk] = x
        F_hist[kk] = F
        f_hist[kk] = f
        if kk == K1 - 1:
            break
        tau = P.forces(f)
        rk = r[kk]
        rdk = d1  # r_d held over the interval for the feasible sway

        def rhs(t, yy, tau=tau, rk=rk, rdk=rdk):
            dy = np.empty_like(yy)
            if subsystem == "surge":
                dy[0] = P.u_dot(yy[0], tau[0], tl[0])
            elif subsystem == "heading":
                v, rr = yy[0], yy[1]
                dy[0] = P.v_dot(v, rr, tau[1], tl[1])
                dy[1] = P.r_dot(rr, v, tau[5], tl[5])
                dy[2] = rr  # eq. (1) at phi = theta = 0
            else:
                w, q, th = yy[0], yy[1], yy[2]
                dy[0] = P.w_dot(w, q, tau[2], tl[2])
                dy[1] = P.q_dot(q, w, th, tau[4], tl[4])
                dy[2] = q  # eq. (1) at phi = 0, r = 0
                dy[3] = w * math.cos(th)  # eq. (1) at u = v = 0, phi = 0
            if smooth:
                dy[n] = yy[n + 1]
                dy[n + 1] = omega_o**2 * (rk - yy[n]) - 2 * zeta_o * omega_o * yy[n + 1]
            if feasible:
                dy[iv] = P.v_dot(yy[iv], rdk, 0.0)
            return dy

        y = _integrate(rhs, y, kk * dt, (kk + 1) * dt, rtol, atol)
    tracked = {"surge": 0, "heading": 2, "diving": 3}[subsystem]
    return {
        "t": np.arange(K1) * dt,
        "x": X_hist,
        "force": F_hist,
        "f": f_hist,
        "desired": d_hist,
        "actual": X_hist[:, tracked].copy(),
    }


def simulate_vehicle(
    veh,
    r_u,
    r_psi,
    r_z,
    dt: float,
    *,
    kp,
    ki,
    kh,
    hh,
    kd,
    hd,
    eta_h=1.0,
    phi_h=1.0,
    eta_d=1.0,
    phi_d=1.0,
    tloss=None,
    rtol=RTOL,
    atol=ATOL,
):
    """The combined vehicle of Fig. 1: 6-DOF plant (eq. 1 in full), three controllers.

    State (x_n, y_n, z_n, phi, theta, psi, u, v, w, p, q, r). Raw references (zero
    derivatives between samples).
    """
    P = Plant(veh)
    tl = np.zeros(6) if tloss is None else np.asarray(tloss, float)
    K1 = len(r_u)
    y = np.zeros(12)
    X_hist = np.zeros((K1, 12))
    f_hist = np.zeros((K1, P.T.shape[1]))
    tau_c_hist = np.zeros((K1, 3))
    integ = 0.0
    kh, hh, kd, hd = (np.asarray(a, float) for a in (kh, hh, kd, hd))
    hbh = float(hh @ P.b_heading)
    hbd = float(hd @ P.b_diving)
    for kk in range(K1):
        xn, yn, zn, ph, th, ps, u, v, w, p, q, rr = y
        e = r_u[kk] - u
        X = kp * e + ki * integ
        integ += e * dt
        xh = np.array([v, rr, ps])
        sh = hh @ (xh - np.array([0.0, 0.0, r_psi[kk]]))
        N = -kh @ xh + (0.0 - eta_h * math.tanh(sh / phi_h)) / hbh
        xd = np.array([w, q, th, zn])
        sd = hd @ (xd - np.array([0.0, 0.0, 0.0, r_z[kk]]))
        Z = -kd @ xd + (0.0 - eta_d * math.tanh(sd / phi_d)) / hbd
        f = P.thrusts(X=X, Z=Z, N=N)
        X_hist[kk] = y
        f_hist[kk] = f
        tau_c_hist[kk] = (X, Z, N)
        if kk == K1 - 1:
            break
        tau = P.forces(f)

        def rhs(t, s, tau=tau):
            ph, th, ps = s[3], s[4], s[5]
            nu = s[6:]
            out = np.empty(12)
            out[0:3] = rotation(ph, th, ps) @ nu[0:3]
            out[3:6] = euler_rates(ph, th) @ nu[3:6]
            u, v, w, p, q, r = nu
            out[6] = P.u_dot(u, tau[0], tl[0])
            out[7] = P.v_dot(v, r, tau[1], tl[1])
            out[8] = P.w_dot(w, q, tau[2], tl[2])
            out[9] = P.p_dot(p, ph, tau[3], tl[3])
            out[10] = P.q_dot(q, w, th, tau[4], tl[4])
            out[11] = P.r_dot(r, v, tau[5], tl[5])
            return out

        y = _integrate(rhs, y, kk * dt, (kk + 1) * dt, rtol, atol)
    return {"t": np.arange(K1) * dt, "x": X_hist, "f": f_hist, "tau_c": tau_c_hist}


# ------------------------------------------------------------------- metrics
def sum_abs_error(d, a) -> float:
    return float(sum(abs(x - y) for x, y in zip(d, a)))


def responsiveness(d, a, eps: float) -> tuple[float, int]:
    """Eq. (10) over the samples with |d| >= eps max|d| (and d != 0); returns (R, excluded)."""
    dmax = max(abs(x) for x in d)
    ratios = [abs((x - y) / x) for x, y in zip(d, a) if abs(x) >= eps * dmax and x != 0]
    return 100.0 * (1.0 - sum(ratios) / len(ratios)), len(d) - len(ratios)


def normalised_responsiveness(d, a) -> float:
    return 100.0 * (1.0 - sum_abs_error(d, a) / sum(abs(x) for x in d))


def thrust_stats(f) -> dict[str, np.ndarray]:
    f = np.asarray(f, float)
    return {
        "peak": np.abs(f).max(axis=0),
        "tv": np.abs(f[1:] - f[:-1]).sum(axis=0),
        "sq": (f * f).sum(axis=0),
    }
