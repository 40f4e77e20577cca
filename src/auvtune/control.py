"""Controller design: PI by pole placement (eqs. 5-6) and sliding-mode control (eqs. 7-8).

Both designs are vectorised over a batch of candidates: a sweep designs tens of
thousands of controllers in a handful of NumPy operations, never a Python loop
over candidates. A failed sliding-mode design is a *status* with a reason in
batch mode (:func:`design_smc`) and a :class:`~auvtune.errors.DesignError`
for a single design (:func:`design_smc_one`).

The sliding-mode design is the single-input design of Healey and Lienard
(1993) as given by Fossen: the design parameters are the desired closed-loop
eigenvalues of ``A_c = A - b k^T``; exactly one of them must be 0, and ``h``
is the unit left eigenvector of ``A_c`` for it, so that ``h^T A_c = 0`` and
on the linear model ``s_dot = -eta tanh(s / phi)``.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from .dynamics import STATE_NAMES, TRACKED, check_subsystem, controllability_matrix, linear_model
from .errors import DesignError
from .validation import Array, Options, Real, check, invalid
from .vehicle import Vehicle

#: Default switching gain eta of eqs. (7)-(8). The paper never gives it. On the
#: ideal model any eta > 0 satisfies Fossen's reaching condition
#: eta > |h^T Delta f| (Delta f = 0); eta / phi then sets how fast s returns to
#: 0 inside the boundary layer. See docs/model.md for the choice.
DEFAULT_ETA = 1.0
#: Default boundary layer phi: the paper writes tanh(s), i.e. phi = 1.
DEFAULT_PHI = 1.0


class Status(enum.IntEnum):
    """Outcome of one candidate: the one definition of the codes.

    The designs (:attr:`SMCDesign.status`), the engine's kernels and results
    (:attr:`auvtune.engine.BatchResult.status`, int8 arrays of these values)
    and the results store (:attr:`text`, its ``status`` column) all use it.
    """

    OK = 0
    DESIGN_FAILED = 1  # the sliding-mode design was rejected: the candidate is never simulated
    DIVERGED = 2  # a state became non-finite or exceeded the engine's bound
    PRUNED = 3  # stopped early: its running error passed a bound (its figures are lower bounds)

    @property
    def text(self) -> str:
        """``"ok"``, ``"design-failed"``, ``"diverged"`` or ``"pruned"`` (the store's and the
        CLI's spelling)."""
        return self.name.lower().replace("_", "-")


# Degeneracy thresholds (docs/model.md): recorded with every study.
ZERO_TOL = 1e-12  # |lambda| below this counts as the required zero eigenvalue
TRACK_TOL = 1e-6  # reject when |h^T e_tracked| < TRACK_TOL (h is unit norm)
INPUT_TOL = 1e-9  # reject when |h^T b| < INPUT_TOL * |b|
POLY_TOL = 1e-6  # reject when the achieved characteristic polynomial is off by more

# Reason codes for failed designs (batch mode keeps codes; strings on demand).
R_OK, R_NO_ZERO, R_MANY_ZERO, R_TRACK, R_INPUT, R_NONFINITE, R_POLY, R_UNCONTROLLABLE = range(8)
R_OVERFLOW = 8
_REASONS = {
    R_OK: "",
    R_NO_ZERO: "no zero eigenvalue (the design needs exactly one)",
    R_MANY_ZERO: "more than one zero eigenvalue (the design needs exactly one)",
    R_TRACK: "degenerate h: |h^T e_tracked| = {d:.3g} < "
    + f"{TRACK_TOL:g}"
    + " (h does not see the tracked state)",
    R_INPUT: "degenerate h: |h^T b| / |b| = {d:.3g} < " + f"{INPUT_TOL:g}",
    R_NONFINITE: "non-finite gains or eigenvector",
    R_POLY: "ill-conditioned: achieved characteristic polynomial off by {d:.3g} (relative)",
    R_UNCONTROLLABLE: (
        "the pair (A, b) is not controllable (rank {d:g}) and the modes it cannot reach are "
        "not all stable: no sliding surface keeps them bounded"
    ),
    R_OVERFLOW: (
        "eigenvalues too large: the design's products of them overflow "
        "(largest |eigenvalue| {d:.3g})"
    ),
}

#: Uncontrollable modes count as stable when their real parts are below -STABLE_TOL times
#: the largest |eigenvalue| of A (a marginal mode would drift without the controller seeing it).
STABLE_TOL = 1e-9
#: Entries of the controllable subspace's basis below this are zero: a decoupling by a zero
#: parameter (Y_r = N_v = 0) then gives a basis of coordinate axes, and k no entry on them.
BASIS_TOL = 1e-12


@dataclasses.dataclass(frozen=True)
class SMCModel:
    """The part of a subsystem's linear model on which eqs. (7)-(8) place eigenvalues.

    With the paper's couplings (Y_r, N_v in heading; Z_q, M_w in diving) the pair (A, b)
    is controllable and the design places all n eigenvalues. A vehicle without them (the
    BlueROV2 files: sway and yaw, heave and pitch decoupled) has modes the single input
    cannot reach; when those are stable the design works on the controllable subspace
    ``x_c = Q^T x`` (Kalman's decomposition), with ``order`` eigenvalues, and leaves the
    others where they are (docs/model.md, Reduced-order sliding surface).

    Attributes
    ----------
    A, b : ndarray
        The subsystem's full linear model.
    Q : ndarray (n, order)
        Orthonormal basis of the controllable subspace (the identity when controllable).
    order : int
        How many eigenvalues the design places (the design parameters' count).
    free : ndarray of complex
        The eigenvalues of the uncontrollable part (empty when controllable).
    states : tuple of str
        The states the basis spans where it is made of coordinate axes, else all of them.
    """

    subsystem: str
    A: np.ndarray
    b: np.ndarray
    Q: np.ndarray
    order: int
    free: np.ndarray
    states: tuple[str, ...]

    @property
    def reduced(self) -> bool:
        return self.order < self.A.shape[0]

    @property
    def stable(self) -> bool:
        """Whether the modes the design cannot move decay."""
        if not self.reduced:
            return True
        scale = max(float(np.abs(np.linalg.eigvals(self.A)).max()), 1.0)
        return bool(np.all(self.free.real < -STABLE_TOL * scale))


def lag_model(A: np.ndarray, b: np.ndarray, lag: float) -> tuple[np.ndarray, np.ndarray]:
    """The subsystem's linear model with the thrust lag as one more state.

    The force F the thrusters apply follows the command u by ``lag F_dot = u - F``
    (:class:`auvtune.thrusters.ThrusterModel`), so with ``x_a = (x, F)``::

        A_a = [[A, b], [0, -1 / lag]]      b_a = (0, ..., 0, 1 / lag)
    """
    n = A.shape[0]
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n] = A
    Aa[:n, n] = b
    Aa[n, n] = -1.0 / lag
    ba = np.zeros(n + 1)
    ba[n] = 1.0 / lag
    return Aa, ba


def smc_model(vehicle: Vehicle, subsystem: str, lag: float = 0.0) -> SMCModel:
    """The controllable part of a subsystem's linear model (see :class:`SMCModel`).

    ``lag`` > 0: of the model with the thrust lag as its last state (:func:`lag_model`),
    the lag-aware design's plant.
    """
    check(
        "subsystem",
        subsystem,
        Options("heading", "diving", desc="heading or diving (surge uses design_pi)"),
    )
    A, b = linear_model(vehicle, subsystem)
    names = STATE_NAMES[subsystem]
    if lag > 0:
        A, b = lag_model(A, b, lag)
        names = names + ("F",)
    n = A.shape[0]
    C = controllability_matrix(A, b)
    rank = int(np.linalg.matrix_rank(C))
    if rank == n:
        return SMCModel(subsystem, A, b, np.eye(n), n, np.zeros(0, complex), names)
    U = np.linalg.svd(C)[0]
    Q = np.linalg.qr(np.where(np.abs(U[:, :rank]) < BASIS_TOL, 0.0, U[:, :rank]))[0]
    Q = np.where(np.abs(Q) < BASIS_TOL, 0.0, Q)
    P = U[:, rank:]
    free = np.linalg.eigvals(P.T @ A @ P)
    axes = np.abs(Q).sum(axis=1) > 0
    states = tuple(nm for nm, a in zip(names, axes) if a) if axes.sum() == rank else names
    return SMCModel(subsystem, A, b, Q, rank, free, states)


# --------------------------------------------------------------------------- PI
@dataclasses.dataclass(frozen=True)
class PIDesign:
    """PI surge controller, eqs. (5)-(6), for a batch of (zeta_s, omega_ns).

    ``proportional_gain`` is the paper's K_p = 2 zeta_s omega_ns (m - X_udot) + X_u
    and ``integral_gain`` its K_i = omega_ns^2 (m - X_udot). ``antiwindup`` (one of
    :data:`ANTIWINDUP`) and ``tracking_gain`` K_t say what the integral does when the
    thrusters cannot give the force (docs/realistic.md, Anti-windup); ``"none"`` is
    eq. (5).
    """

    zeta: np.ndarray
    omega: np.ndarray
    proportional_gain: np.ndarray
    integral_gain: np.ndarray
    antiwindup: str = "none"
    tracking_gain: np.ndarray | float = 0.0

    def __len__(self) -> int:
        return len(self.zeta)


#: The PI's anti-windup kinds: none (eq. 5); back-calculation on the force the limits let
#: through, or on the force the lagged thrusters deliver; conditional integration.
ANTIWINDUP = ("none", "back-calculation", "back-calculation-delivered", "conditional")
#: The kernels' code of each kind (kernels.AW_NONE ... AW_CONDITIONAL, in this order).
AW_CODES = {kind: code for code, kind in enumerate(ANTIWINDUP)}


#: Damping ratio zeta_s and natural frequency omega_ns of eq. (6): finite numbers, any count.
_GAINS = Array(shape=(None,))


def design_pi(
    vehicle: Vehicle, zeta, omega, antiwindup: str = "none", tracking_time=None
) -> PIDesign:
    """Pole placement for the PI surge controller, eq. (6).

    The closed loop of eq. (2) (linear part) with eq. (5) has the characteristic
    polynomial ``s^2 + 2 zeta_s omega_ns s + omega_ns^2``.

    Parameters
    ----------
    vehicle : Vehicle
    zeta, omega : float or array_like
        Damping ratio zeta_s and natural frequency omega_ns (rad/s), broadcast
        against each other.
    antiwindup : str
        One of :data:`ANTIWINDUP` ("none": eq. 5, the paper's).
    tracking_time : float or array_like, optional
        Back-calculation's tracking time T_t (s): the integral's share of the force,
        K_i I, returns to what the thrusters give with time constant T_t, so
        ``K_t = 1 / (K_i T_t)``. Default: T_t = K_p / K_i, the integral time (Astrom and
        Hagglund's rule for a PI), or 1 / omega_ns where K_p <= 0.
    """
    z = check("zeta_s", np.atleast_1d(np.asarray(zeta)), _GAINS)
    w = check("omega_ns", np.atleast_1d(np.asarray(omega)), _GAINS)
    try:
        z, w = np.broadcast_arrays(z, w)
    except ValueError:
        raise invalid(
            "zeta_s, omega_ns", f"shapes {z.shape}, {w.shape}", "shapes that broadcast"
        ) from None
    check("antiwindup", antiwindup, Options(*ANTIWINDUP))
    m_u = vehicle.m - vehicle.X_udot
    with np.errstate(over="ignore", invalid="ignore"):  # refused below, by the inputs' names
        kp = 2.0 * z * w * m_u + vehicle.X_u
        ki = w**2 * m_u
    bad = ~(np.isfinite(kp) & np.isfinite(ki))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise invalid(
            "zeta_s, omega_ns",
            [float(z[i]), float(w[i])],
            "values whose gains K_p = 2 zeta_s omega_ns (m - X_udot) + X_u and "
            "K_i = omega_ns^2 (m - X_udot) are finite numbers",
        )
    kt = np.zeros_like(kp)
    if antiwindup.startswith("back-calculation"):
        if tracking_time is None:
            # the integral time K_p / K_i; where K_p <= 0 (a PI that is mostly integral) it
            # has no meaning, and 1 / omega_ns, the loop's own time, stands in
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = np.where(kp > 0, kp / ki, 1.0 / w)
        else:
            tt = check(
                "tracking_time",
                np.atleast_1d(np.asarray(tracking_time)),
                Array(shape=(None,), lo=0.0, closed="neither", desc="times > 0 (s)"),
            )
            if tt.shape != kp.shape and tt.shape != (1,):
                raise invalid(
                    "tracking_time", tt.tolist(), f"one time or {kp.shape[0]} (one per candidate)"
                )
            tt = np.broadcast_to(tt, kp.shape).astype(float)
        with np.errstate(divide="ignore", invalid="ignore"):
            kt = np.where((ki * tt > 0) & np.isfinite(ki * tt), 1.0 / (ki * tt), 0.0)
    return PIDesign(
        zeta=z.copy(),
        omega=w.copy(),
        proportional_gain=kp,
        integral_gain=ki,
        antiwindup=antiwindup,
        tracking_gain=kt,
    )


# -------------------------------------------------------------------------- SMC
@dataclasses.dataclass(frozen=True)
class SMCDesign:
    """Sliding-mode designs for a batch of eigenvalue sets (eqs. 7-8).

    Attributes
    ----------
    subsystem : str
        ``"heading"`` (x = v, r, psi) or ``"diving"`` (x = w, q, theta, z_n).
    eigenvalues : ndarray (N, n)
        The requested closed-loop eigenvalues (the paper's h_h* / h_d*).
    k : ndarray (N, n)
        State-feedback gains, ``A_c = A - b k^T`` (n + 1 with a ``lag``: the last on F).
    h : ndarray (N, n)
        Unit left eigenvector of A_c for the zero eigenvalue (sliding surface).
    hb : ndarray (N,)
        ``h^T b``.
    status : ndarray (N,) of int8
        :attr:`Status.OK` or :attr:`Status.DESIGN_FAILED`.
    reason_code, reason_value : ndarray (N,)
        Why a design failed (see :meth:`reason`).
    """

    subsystem: str
    eigenvalues: np.ndarray
    k: np.ndarray
    h: np.ndarray
    hb: np.ndarray
    status: np.ndarray
    reason_code: np.ndarray
    reason_value: np.ndarray
    A: np.ndarray
    b: np.ndarray
    #: The thrust lag (s) the design models (``x`` then ends with the applied force F:
    #: :func:`lag_model`); 0: the paper's design on the plant without it.
    lag: float = 0.0

    def __len__(self) -> int:
        return len(self.status)

    @property
    def lag_aware(self) -> bool:
        return self.lag > 0

    @property
    def ok(self) -> np.ndarray:
        return self.status == Status.OK

    def reason(self, i: int) -> str:
        """Human-readable reason of candidate ``i``'s failure ('' when ok)."""
        return _REASONS[int(self.reason_code[i])].format(d=float(self.reason_value[i]))

    def reasons(self) -> list[str]:
        return [self.reason(i) for i in range(len(self))]


def poly_from_roots(roots: np.ndarray) -> np.ndarray:
    """Monic polynomial coefficients (highest power first) for each row of roots.

    Exact for repeated roots (coefficients are built by multiplication, not
    from a numerical eigen-solver).
    """
    roots = np.atleast_2d(np.asarray(roots, float))
    N, n = roots.shape
    c = np.zeros((N, n + 1))
    c[:, 0] = 1.0
    for j in range(n):
        # multiply by (s - lambda_j): shift minus lambda_j times the current
        c[:, 1 : j + 2] = c[:, 1 : j + 2] - roots[:, j : j + 1] * c[:, 0 : j + 1]
    return c


def char_poly(M: np.ndarray) -> np.ndarray:
    """Characteristic polynomial coefficients of a batch of matrices (N, n, n).

    Faddeev-LeVerrier, vectorised; highest power first, monic.
    """
    M = np.asarray(M, float)
    N, n, _ = M.shape
    c = np.zeros((N, n + 1))
    c[:, 0] = 1.0
    I = np.eye(n)
    Mk = np.zeros_like(M)
    for k in range(1, n + 1):
        Mk = M @ Mk + c[:, k - 1, None, None] * I
        c[:, k] = -np.trace(M @ Mk, axis1=1, axis2=2) / k
    return c


def acker_batch(A: np.ndarray, b: np.ndarray, eigenvalues: np.ndarray) -> np.ndarray:
    """Ackermann's formula for a batch of eigenvalue sets.

    ``k^T = e_n^T C^-1 p(A)`` with ``C = [b, A b, ...]`` and p the desired
    characteristic polynomial. ``e_n^T C^-1`` and the powers of A are
    computed once; each candidate then costs one (n+1) x n product.
    Allows repeated eigenvalues (unlike ``scipy.signal.place_poles``).
    """
    n = A.shape[0]
    C = controllability_matrix(A, b)
    wT = np.linalg.solve(C.T, np.eye(n)[-1])
    powers = [np.eye(n)]
    for _ in range(n):
        powers.append(powers[-1] @ A)
    # rows: w^T A^n, w^T A^(n-1), ..., w^T I  (match poly coefficients order)
    Mrows = np.stack([wT @ powers[n - i] for i in range(n + 1)])
    return poly_from_roots(eigenvalues) @ Mrows


def design_smc(
    vehicle: Vehicle,
    subsystem: str,
    eigenvalues,
    lag: float = 0.0,
    track_tol: float = TRACK_TOL,
) -> SMCDesign:
    """Design sliding-mode controllers for a batch of desired eigenvalue sets.

    Eqs. (7)-(8): k places the eigenvalues of ``A_c = A - b k^T`` (Ackermann), h is the
    left null vector of A_c (the sliding surface ``s = h^T x``). On a vehicle whose pair
    (A, b) is not controllable but whose unreachable modes are stable, the design places
    :attr:`SMCModel.order` eigenvalues on the controllable part and h is zero on the rest
    (:func:`smc_model`).

    Parameters
    ----------
    vehicle : Vehicle
    subsystem : {"heading", "diving"}
    eigenvalues : array_like, shape (N, n) or (n,)
        Desired closed-loop eigenvalues, n = 3 (heading) or 4 (diving), or the
        controllable part's order on a reduced vehicle. Exactly one must be 0.
    lag : float
        > 0: the lag-aware design, on the plant with the thrusters' first-order lag
        (time constant ``lag`` s) as one more state (:func:`lag_model`): one more
        eigenvalue, and k, h gain an entry on the applied force F. 0: the paper's.
    track_tol : float
        A surface whose weight on the tracked state, ``|h^T e_tracked|`` (h of unit norm),
        is below this fails ("h does not see the tracked state"). 0 sets the check aside,
        to run such a design anyway and see what it does.

    Returns
    -------
    SMCDesign
        Failed candidates have ``status == Status.DESIGN_FAILED`` and a reason; they
        are never an exception here.
    """
    check_subsystem(subsystem)
    lag = check("lag", lag, Real(lo=0.0, unit="s"))
    track_tol = check("track_tol", track_tol, Real(lo=0.0, hi=1.0))
    model = smc_model(vehicle, subsystem, lag)
    A, b = model.A, model.b
    n_full = A.shape[0]
    n = model.order if model.stable else n_full
    what = f"rows of {n} numbers"
    if lag > 0:
        what += " (the lag-aware design places one more, for the thrust lag)"
    if model.reduced and model.stable:
        what += (
            f" (this vehicle's {subsystem} input reaches only {', '.join(model.states)}: "
            f"{n} eigenvalues are placed)"
        )
    lam = check(
        f"eigenvalues of {subsystem}",
        np.atleast_2d(np.asarray(eigenvalues)),
        Array(shape=(None, n), finite=False, desc=what),
    )
    N = lam.shape[0]
    lam = lam + 0.0  # turn -0.0 into 0.0
    code = np.zeros(N, np.int8)
    value = np.zeros(N)

    iszero = np.abs(lam) <= ZERO_TOL
    nzero = iszero.sum(axis=1)
    code[nzero == 0] = R_NO_ZERO
    code[nzero > 1] = R_MANY_ZERO
    finite_in = np.all(np.isfinite(lam), axis=1)
    code[~finite_in] = R_NONFINITE

    if not model.stable:
        code[:] = R_UNCONTROLLABLE
        value[:] = model.order
        z = np.zeros((N, n_full))
        return SMCDesign(
            subsystem,
            lam,
            z,
            z.copy(),
            np.zeros(N),
            np.full(N, Status.DESIGN_FAILED, np.int8),
            code,
            value,
            A,
            b,
            lag,
        )

    # The design on x_c = Q^T x; Q is the identity when (A, b) is controllable.
    Ar, br = (A, b) if not model.reduced else (model.Q.T @ A @ model.Q, model.Q.T @ b)
    # eigenvalues far out of range (1e200) overflow in the products below; such a design
    # fails its checks (non-finite, degenerate h, polynomial) with a reason, not a warning
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        safe = np.where(np.isfinite(lam), lam, 0.0)
        # the design multiplies n factors of the eigenvalues' size (p(A), the products for h)
        big = (code == R_OK) & ~np.isfinite(np.abs(safe).max(axis=1) ** n)
        code[big], value[big] = R_OVERFLOW, np.abs(lam[big]).max(axis=1)
        k = acker_batch(Ar, br, safe)
        Ac = Ar[None] - br[None, :, None] * k[:, None, :]

        # h from a row of prod_{j != zero} (A_c - lambda_j I): by Cayley-Hamilton its
        # rows are left null vectors of A_c, robust for repeated eigenvalues.
        order = np.argsort(~iszero, axis=1, kind="stable")  # zero first
        others = np.take_along_axis(safe, order, axis=1)[:, 1:]
        I = np.eye(n)
        P = np.broadcast_to(I, (N, n, n)).copy()
        for j in range(n - 1):
            P = P @ (Ac - others[:, j, None, None] * I)
        rownorm = np.linalg.norm(P, axis=2)
        best = np.argmax(rownorm, axis=1)
        h = P[np.arange(N), best]
        if model.reduced:
            h = h @ model.Q.T
        hn = np.linalg.norm(h, axis=1)
        h = h / hn[:, None]
        t = TRACKED[subsystem]
        sign = np.where(h[:, t] < 0, -1.0, 1.0)
        h = h * sign[:, None]
        hb = h @ b
        if model.reduced:
            # k^T = h^T A / (h^T b) makes h^T (A - b k^T) = 0 on the whole state: on x_c it is
            # the Ackermann gain, and it cancels what the unreachable modes feed into s.
            k = (h @ A) / hb[:, None]
        good = code == R_OK
        finite = np.all(np.isfinite(k), axis=1) & np.all(np.isfinite(h), axis=1) & (hn > 0)
        sel = good & ~finite
        code[sel] = R_NONFINITE
        good &= finite

        track = np.abs(h[:, t])
        sel = good & (track < track_tol)
        code[sel], value[sel] = R_TRACK, track[sel]
        good &= ~sel

        rel = np.abs(hb) / np.linalg.norm(b)
        sel = good & (rel < INPUT_TOL)
        code[sel], value[sel] = R_INPUT, rel[sel]
        good &= ~sel

        # The achieved polynomial must be the requested one (catches ill-conditioning).
        want = poly_from_roots(safe)
        got = char_poly(Ac)
        scale = np.maximum(1.0, np.abs(want)).max(axis=1)
        err = np.abs(got - want).max(axis=1) / scale
    sel = good & ~(err <= POLY_TOL)
    code[sel], value[sel] = R_POLY, err[sel]
    good &= ~sel

    status = np.where(good, Status.OK, Status.DESIGN_FAILED).astype(np.int8)
    k = np.where(good[:, None], k, 0.0)
    h = np.where(good[:, None], h, 0.0)
    hb = np.where(good, hb, 0.0)
    return SMCDesign(subsystem, lam, k, h, hb, status, code, value, A, b, lag)


def bounded_switching(design: SMCDesign, eta, phi, force: float) -> tuple:
    """The lag-aware design's switching gain and boundary layer within the available thrust.

    The switching term ``(h^T b)^-1 eta tanh(s / phi)`` can ask for up to
    ``eta / |h^T b|``; where that exceeds ``force`` (what the thrusters deliver on the
    subsystem's axis, :func:`auvtune.engine.design_force`) eta is lowered to
    ``|h^T b| force`` and phi by the same factor, so that the slope eta / phi inside the
    boundary layer, the loop's gain near the surface, is kept. Per candidate; unchanged
    where the bound is not reached or ``force`` is infinite.
    """
    eta = np.asarray(eta, float)
    phi = np.asarray(phi, float)
    if not np.isfinite(force):
        return eta, phi
    cap = np.abs(design.hb) * force
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where((eta > cap) & (eta > 0), cap / np.where(eta > 0, eta, 1.0), 1.0)
    scale = np.where(design.status == Status.OK, scale, 1.0)
    return eta * scale, phi * scale


def design_smc_one(vehicle: Vehicle, subsystem: str, eigenvalues, lag: float = 0.0) -> SMCDesign:
    """Design one sliding-mode controller; raise :class:`DesignError` if it fails."""
    lam = np.asarray(eigenvalues, float).reshape(1, -1)
    d = design_smc(vehicle, subsystem, lam, lag)
    if d.status[0] != Status.OK:
        raise DesignError(
            f"{subsystem} eigenvalues = {[float(x) for x in lam[0]]}: design failed: {d.reason(0)}"
        )
    return d
