"""Numba kernels of the simulation engine: the only place that integrates the model.

Everything here is a batch: candidate ``i`` has its own controller parameters
and indexes its vehicle parameter row, reference and disturbance series. Each
candidate runs its samples ``k = 0..K`` in order:

1. the controller reads the state at ``t_k`` and its output is held until
   ``t_{k+1}`` (zero-order hold);
2. the tracking metrics of the sample are accumulated;
3. the plant is integrated over ``[t_k, t_{k+1}]`` with ``nsub`` RK4 (or Euler)
   sub-steps.

Each kernel's parameters come in a few documented groups (named tuples, section
*arguments* below): the controller (:class:`PI`, :class:`SMC`, :class:`Combined`),
the vehicle rows (:class:`Plant`), the reference (:class:`Desired`), the
environment and thrusters (:class:`Conditions`), the integration
(:class:`Integration`, :class:`Span`) and the outputs (:class:`Outputs`).
:mod:`auvtune.engine` builds the groups and passes their fields in order.

A candidate whose state becomes non-finite or exceeds ``bound`` is marked
diverged and stops. ``fastmath`` omits the no-NaN/no-Inf flags on purpose (the
divergence test must see NaN) and re-association (see :data:`_FM`).

Real thrusters, an ocean current and sensor noise are branches of the
same kernels on the bits of ``rf``; each kernel is compiled in an ideal version
without them and a realistic one (the section *realistic thrusters and
environment* below).

How the work is laid out (this is what makes the kernels fast; the arithmetic
of a candidate is the same whatever the layout):

* **Blocks of candidates across SIMD lanes, in every kernel** (surge, heading,
  diving, the combined vehicle and the open loop). Only candidates with
  ``status == OK`` run. They are cut into blocks of at most :data:`BLOCK`
  (:func:`_blocks`; a run of candidates on one reference and environment row is
  cut at its ends; a small batch in smaller blocks, one per thread), and the
  blocks are dealt to threads (:func:`run_blocks`). A block advances one sample at
  a time for all its candidates; each step of a sample (reading the reference,
  the controller with its tracking sums, the thrusters, the plant's RK4 step, the
  divergence test) is a loop over the block's lanes. Those loops have no branches
  that depend on a lane (limits, lag and saturation as min/max, eq. (10)'s
  threshold and the statistics as selects), no calls (:func:`tanh` from an
  inlined exp, :func:`_sincos`) and no conversion between doubles and integers
  (AVX2 has no packed one: ``np.floor``, not ``math.floor``, which returns an
  int), so the compiler vectorises them: four candidates per AVX2 instruction,
  eight per AVX-512 one. A block's state, parameters and
  running sums are rows of one flat array (``L[row * BLOCK + j]``): every access
  of a loop is then the same base at fixed offsets, which the compiler can prove
  independent. A candidate that diverges (or is pruned, or has run its
  intervals) is caught by the test after each sample: its figures are written
  then (frozen) and it stops counting; its lane still computes, masked, until
  half of the block has stopped, when the loops are narrowed to the running
  lanes (:func:`_compact`). The model and the realistic features are type
  switches (``diving``, ``real``): each compiled version holds only the code it
  runs.
* **The combined vehicle (6-DOF, Fig. 1) and the open loop** (:func:`vehicle_kernel`):
  the 6-DOF model, the three controllers, the allocation ``f = Ta tau_c`` and
  ``tau = T f`` are loops over a block's lanes (thruster by thruster, so that the
  lane loop is the inner one). A candidate starts at its own sample and runs its
  own number of intervals (identification's predictions). The allocation of real
  thrusters (limits, priorities, saturation: :func:`allocate_rt`) is a loop over
  the lanes one at a time: its branches do not vectorise.
* ``1 / (m - X_udot)`` and the other effective masses are inverted once per
  vehicle row (:func:`_inverses`); the coefficients are read once per candidate
  into its block's rows.
* sin and cos of the same angle come from one :func:`_sincos`; the 6-DOF RK4 is
  a loop over its four stages around the lane loop of the model, so the compiled
  code holds one copy of that model (a subsystem's RK4 is written out inside its
  lane loop: a stage loop there kept it from vectorising). The right-hand sides
  (:func:`_f_heading`, ...) and :func:`_sincos` are plain functions that the
  compiler inlines into the lane loops: inlining them in numba's own pass
  (``inline="always"``) cost seconds of every cold start for the same machine
  code.
* **Compile time.** All kernels are cached on disk (``cache=True``): the first
  process compiles what it uses, later ones load it (well under a second) and
  compute the same bits. What a cold start costs is kept down by compiling each
  kernel once: a kernel is one function from its blocks to its samples, called
  on Python threads (it releases the GIL), not a numba parallel region, which
  compiled the kernel's body a second time (``benchmarks/README.md`` gives the
  compile times).

Per candidate the arithmetic is the one of the equations; the results agree
with a plain one-candidate-at-a-time loop to rounding (relative 1e-14 on the
subsystems, ~1e-11 on the combined vehicle, whose lightly damped modes
amplify rounding differences). A candidate that chatters at its thrust limits
amplifies any rounding difference to the size of its chattering: its figures are
the same bits run after run and in any batch, but another implementation's agree
with them only as far as the chattering allows (the realistic combined runs
in a current moved by that much from the lane scheduler to blocks). ``method`` EXACT integrates
the linear heading model by its matrix exponential (``Integration.zoh``).
``benchmarks/engine.py`` times the kernels.

The plain reference that the tests check these against is written
independently in ``tests/reference_model.py`` (scipy ``solve_ivp``).
"""

from __future__ import annotations

import _thread
import atexit
import contextlib
import gc
import math
import os
import time
from typing import NamedTuple

import numpy as np
from llvmlite import ir as llvm_ir
from numba import njit, prange, types
from numba.extending import intrinsic

from .control import Status
from .thrusters import MAX_THRUSTERS

# ------------------------------------------------------------------ layouts
# Layout of a vehicle parameter row (engine.vehicle_rows builds them).
P_NAMES = (
    "m_u",
    "X_u",
    "X_uu",
    "m_v",
    "Y_v",
    "Y_vv",
    "Y_r",
    "m_w",
    "Z_w",
    "Z_ww",
    "Z_q",
    "I_xe",
    "K_p",
    "K_pp",
    "I_ye",
    "M_q",
    "M_qq",
    "M_w",
    "I_ze",
    "N_r",
    "N_rr",
    "N_v",
    "Wzb",
    # constant generalised forces (Vehicle.X_0 ..): the engine adds them, divided by the
    # effective masses, to the T_loss accelerations, so no kernel reads these columns
    "X_0",
    "Y_0",
    "Z_0",
    "K_0",
    "M_0",
    "N_0",
)
(
    M_U,
    X_U,
    X_UU,
    M_V,
    Y_V,
    Y_VV,
    Y_R,
    M_W,
    Z_W,
    Z_WW,
    Z_Q,
    I_XE,
    K_P,
    K_PP,
    I_YE,
    M_Q,
    M_QQ,
    M_WW,
    I_ZE,
    N_R,
    N_RR,
    N_V,
    WZB,
    X_0,
    Y_0,
    Z_0,
    K_0,
    M_0,
    N_0,
) = range(len(P_NAMES))

# Subsystem models of the SMC kernel.
HEADING, DIVING = 0, 1
RK4, EULER, EXACT = 0, 1, 2
#: Coefficients of the exact discrete heading model (Integration.zoh): A_d (3 x 3, row by
#: row), B_d (3) and G_d (3 x 2, the T_loss accelerations), x+ = A_d x + B_d N + G_d t_loss.
N_ZOH = 18
# Status codes as plain ints: numba compiles a module global as a constant.
OK, DIVERGED, PRUNED = int(Status.OK), int(Status.DIVERGED), int(Status.PRUNED)
# Columns of the per-channel tracking accumulators.
ACC_SAE, ACC_RSUM, ACC_RCNT, ACC_DSUM = 0, 1, 2, 3
ACC_SAT = 4  # samples whose demand the thrust limits cut (0 with ideal thrusters)
N_ACC = 5
# Columns of the per-actuator statistics.
ST_PEAK, ST_TV, ST_SQ = 0, 1, 2
# Bits of the realistic-feature mask ``rf`` (:class:`Conditions`). The kernels also take
# ``real``: ``None`` when ``rf`` is 0, else ``True``. Its *type* picks one of two compiled
# versions: with ``None`` the kernel sets ``rf = 0`` and the compiler drops the realistic
# code (the paper's reproduction runs exactly the arithmetic, and at the speed, it had
# before the realistic features). A type, not a value: numba's ``literally`` would do the
# same but re-enters the compiler on every call (about 1 s). And an argument of its own,
# not a field of a group: numba prunes a branch on the type of an argument only.
RT_LIMITS, RT_LAG, RT_DEADBAND, RT_CURRENT, RT_NOISE, RT_SCALE = 1, 2, 4, 8, 16, 32
RT_THRUST = RT_LIMITS | RT_LAG | RT_DEADBAND
# Layout of the thruster vector ``rt`` (engine.thruster_arrays builds it from a
# ThrusterModel): f_min and f_max (a slot per thruster, MAX_THRUSTERS), lag coefficients
# e and g, dead band, the single force's feasible interval (subsystems), its allocation
# column a = Ta[:, axis] and its row T[axis, :], and the vehicle's number of thrusters.
_MT = MAX_THRUSTERS
RT_LO, RT_HI = 0, _MT
RT_E, RT_G, RT_DB, RT_FLO, RT_FHI = range(2 * _MT, 2 * _MT + 5)
RT_A, RT_T, RT_NT = 2 * _MT + 5, 3 * _MT + 5, 4 * _MT + 5
N_RT = 4 * _MT + 6
# Combined-vehicle reference layout: u_d | x_d heading (3) | xdot_d heading (3) from
# CR_H + 3 | x_d diving (4) | xdot_d diving (4) from CR_D + 4.
CR_U, CR_H, CR_D = 0, 1, 7
N_CREF = 15


def crec_columns(n_thrusters: int) -> int:
    """Record columns of the combined vehicle: 12 states, the n thrusts, X, Z, N demanded."""
    return 12 + n_thrusters + 3


# No 'nnan'/'ninf': the divergence test must see NaN. No 'reassoc': with it, the code
# numba runs right after compiling and the code it loads from its cache round
# differently (1e-16), so a first run's figures differed from every later run's, by
# 0.1 % on candidates that chatter at their thrust limits. Without it both are the same.
_FM = {"nsz", "arcp", "contract", "afn"}
_OPTS = dict(cache=True, fastmath=_FM, error_model="numpy")


# ------------------------------------------------------------------ arguments
# The kernels' parameters come in the groups below, in this order: the controller
# (PI, SMC or Combined), Plant, Desired, Conditions, ``real``, Integration, Span (the
# combined vehicle only) and Outputs. The engine builds the groups and engine._launch
# passes their fields, flattened in order, as the kernel's positional parameters (whose
# names are the kernels' own, in the comments of each signature).
# Not the tuples themselves, for two reasons measured here: numba's parallel loops can
# drop writes to an array taken out of a tuple argument (numba issues 5872 and 7135; the
# DIVERGED mark of the realistic surge kernel was lost), and arrays read out of tuples
# made the realistic heading kernel 3-6 % slower (a different compiled loop). Flattened,
# the compiled kernels are those of separate arguments.
# N is the number of candidates (runs) of the batch, K + 1 the number of samples. Arrays
# are float64 and C-contiguous unless said otherwise (engine._launch makes them so).


class Plant(NamedTuple):
    """The vehicle model of each candidate: candidate ``i`` is integrated with ``rows[idx[i]]``."""

    #: (V, len(P_NAMES)) parameter rows in the order of :data:`P_NAMES`: effective masses
    #: and inertias (kg, kg m^2; ``m_u`` = m - X_udot ...), linear and quadratic damping
    #: (N s/m, N s^2/m^2 and their rotational counterparts), the couplings Y_r, Z_q, M_w,
    #: N_v, and ``Wzb`` = W z_b (N m), the restoring moment's coefficient.
    rows: np.ndarray
    #: (N,) int64: row of each candidate.
    idx: np.ndarray


class Desired(NamedTuple):
    """What each candidate tracks: reference ``value[idx[i]]``, its thresholds ``thr[idx[i]]``."""

    #: (R, K + 1, W) per sample k. Surge: W = 1, u_d (m/s). Heading, diving: W = 2 n,
    #: the desired state x_d (n values) then its derivative xdot_d (SI units, rad).
    #: Combined vehicle: W = N_CREF, the CR_* layout; open loop: the generalised force
    #: (X, Y, Z, K, M, N) (N, N m) applied at sample k in its first 6 columns.
    value: np.ndarray
    #: (N,) int64: reference row of each candidate.
    idx: np.ndarray
    #: (R, C) eq. (10)'s exclusion threshold |d| >= thr of each tracking channel
    #: (C = 1 for a subsystem; surge, heading, diving for the combined vehicle).
    thr: np.ndarray


class PI(NamedTuple):
    """Eq. (5)'s gains per candidate (the surge of :class:`Combined`)."""

    #: (N,) K_p (N per m/s).
    kp: np.ndarray
    #: (N,) K_i (N per m).
    ki: np.ndarray


class SurgePI(NamedTuple):
    """The surge kernel's PI: eq. (5)'s gains and an anti-windup per candidate."""

    #: (N,) K_p (N per m/s).
    kp: np.ndarray
    #: (N,) K_i (N per m).
    ki: np.ndarray
    #: (N,) back-calculation gain K_t ((m/s) per N: :func:`_surge_integrate`); 0: none.
    kt: np.ndarray
    #: (N,) anti-windup: AW_NONE, AW_DEMANDED or AW_DELIVERED (back-calculation on the
    #: force the limits let through, or on the force the lagged thrusters apply), or
    #: AW_CONDITIONAL (the integral held while the limits cut the force and e pushes on).
    aw: np.ndarray


class SMC(NamedTuple):
    """Eqs. (7)-(8)'s sliding-mode controller per candidate, n = 3 (heading) or 4 (diving)."""

    #: (N, n) state feedback gains k (A_c = A - b k^T).
    k: np.ndarray
    #: (N, n) sliding surface s = h^T (x - x_d), h of unit norm.
    h: np.ndarray
    #: (N,) 1 / (h^T b) (0 where the design failed).
    hbinv: np.ndarray
    #: (N,) switching gain eta (units of s per second).
    eta: np.ndarray
    #: (N,) boundary layer phi (units of s), > 0.
    phi: np.ndarray


class LagModel(NamedTuple):
    """The lag-aware sliding mode's entries on the applied force F (eqs. 7-8 on the plant
    with the thrust lag as its last state; zeros: the paper's design)."""

    #: (N,) gain k_F on the controller's model of F.
    kf: np.ndarray
    #: (N,) sliding-surface entry h_F.
    hf: np.ndarray
    #: (N,) the model's lag coefficient over a sample, exp(-dt / lag) (0: no model).
    le: np.ndarray


class Combined(NamedTuple):
    """The three controllers of the combined vehicle (Fig. 1), one row per candidate.

    A group with no rows runs the vehicle open loop (engine._OPEN_LOOP): no controller, the
    force of ``Desired.value`` applied directly (identification).
    """

    surge: PI
    heading: SMC
    diving: SMC


class Conditions(NamedTuple):
    """What the plant runs in: T_loss, current, sensor noise and the thrusters.

    Candidate ``i`` reads row ``idx[i]`` of ``tloss``, ``current`` and ``noise`` (one row
    is shared by all). ``current`` and ``noise`` with their feature bit off (RT_CURRENT,
    RT_NOISE) have one row of one sample.
    """

    #: (E, K + 1, A) T_loss accelerations (m/s^2, rad/s^2) added to the rates: A = 6 in the
    #: order (u, v, w, p, q, r) for surge (column 0 read) and the combined vehicle; A = 2
    #: for heading (v, r) and diving (w, q).
    tloss: np.ndarray
    #: (E, K + 1, 3) ocean current in NED (m/s); the damping acts on the relative velocity.
    current: np.ndarray
    #: (E,) int8: 1 where a row of ``current`` is not all zero (heading, diving).
    current_on: np.ndarray
    #: (E, K + 1, M) sensor noise added to the states the controllers read: M = 12 in the
    #: 6-DOF state order (combined), the subsystem's states in its order otherwise.
    noise: np.ndarray
    #: (N,) int64: row of each candidate.
    idx: np.ndarray
    #: (N_RT,) the thrusters' limits, lag, dead band, single-force column (RT_* layout).
    rt: np.ndarray
    #: int: the realistic features on (RT_* bits); 0 for ideal thrusters in still water.
    rf: int
    #: (G, 3) int64: the priority groups of allocated forces (columns of tau_c, -1: none),
    #: highest first (combined vehicle with RT_LIMITS, priority allocation).
    groups: np.ndarray
    #: (6, 5) configuration matrix T of eq. (9): tau = T f (combined vehicle).
    T: np.ndarray
    #: (5, 6) allocation pinv(T): f = Ta tau_c (combined vehicle).
    Ta: np.ndarray


class Integration(NamedTuple):
    """How the plant is integrated."""

    #: Controller sample interval (s).
    dt: float
    #: Integration steps per sample interval.
    nsub: int
    #: RK4 or EULER.
    method: int
    #: A state whose magnitude exceeds this (or is not finite) counts as diverged.
    bound: float
    #: (V, N_ZOH) the exact zero-order-hold heading model of each vehicle row over one
    #: integration step (``method`` EXACT), else (0, N_ZOH).
    zoh: np.ndarray


class Span(NamedTuple):
    """Where each candidate of the combined vehicle starts and how far it runs."""

    #: (N, 12) initial 6-DOF state, or (0, 12): every candidate from rest at the origin.
    x0: np.ndarray
    #: (N,) int64: first sample.
    k0: np.ndarray
    #: (N,) int64: sample intervals to run (k0 + nk <= K).
    nk: np.ndarray


class Outputs(NamedTuple):
    """What the kernels write (the engine allocates it; ``status`` is also an input)."""

    #: (M, K + 1, W) trajectories of the first M candidates (W: the kernel's record columns).
    rec: np.ndarray
    #: (N, C, N_ACC) tracking sums per channel (ACC_* columns), accumulated onto its contents.
    acc: np.ndarray
    #: (N, J, 3) peak, total variation and sum of squares (ST_* columns) of the force(s):
    #: J = 1 a subsystem's single force, 5 each thruster; accumulated onto its contents.
    thrust: np.ndarray
    #: (N, 12) or (0, 12): final 6-DOF state (combined vehicle).
    xend: np.ndarray
    #: (N,) int8 Status: only candidates that are OK run; DIVERGED is written.
    status: np.ndarray
    #: (N,) int64: samples run.
    steps: np.ndarray
    #: (N,) a candidate whose running sum |e| (ACC_SAE) passes this stops, PRUNED (its sums
    #: are then lower bounds of its figures); inf: never (surge and subsystem kernels).
    cut: np.ndarray


# ------------------------------------------------------------------ scheduling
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
_S = (
    -0.16666666666666666,
    0.008333333333330948,
    -0.00019841269836758574,
    2.755731610255244e-06,
    -2.5051131845003624e-08,
    1.5918129294866608e-10,
)
_C = (
    0.041666666666666664,
    -0.0013888888888887398,
    2.480158729876569e-05,
    -2.7557317271729793e-07,
    2.08761462684032e-09,
    -1.1382632425521717e-11,
)


@njit(cache=True, fastmath={"nsz", "contract"}, error_model="numpy")
def _reduce(x):
    """x = q pi/2 + r, |r| <= pi/4 (Cody-Waite). Own strict flags: re-associating
    the three subtractions would lose the low parts of pi/2. Small enough for
    LLVM to inline it with its flags."""
    q = np.floor(x * _2OPI + 0.5)
    return ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3, q


@njit(**_OPTS)
def _sincos(x):
    """(sin x, cos x) without a branch, for the trigonometric terms of eqs. (1) and (4).

    Reduction to |r| <= pi/4 (:func:`_reduce`), the polynomials above in
    Estrin's form (short dependency chains), then the quadrant q mod 4 picks
    and signs them (selects, not branches, so that a loop over the candidates
    of a block vectorises). Within 2 ulp of the correctly rounded values for
    |x| <= 1e5 (checked against mpmath when written); the reduction stays exact
    up to |x| ~ 1.6e6 and degrades beyond (an angle the vectorised diving loop
    only meets on a tumbling candidate). NaN and +-inf give NaN.
    """
    r, q = _reduce(x)
    z = r * r
    z2 = z * z
    z4 = z2 * z2
    ps = (_S[0] + z * _S[1]) + z2 * (_S[2] + z * _S[3]) + z4 * (_S[4] + z * _S[5])
    pc = (_C[0] + z * _C[1]) + z2 * (_C[2] + z * _C[3]) + z4 * (_C[4] + z * _C[5])
    s = r + r * z * ps
    c = 1.0 - 0.5 * z + z2 * pc
    # The quadrant m = q mod 4 and its signs in double arithmetic. AVX2 has no packed
    # conversion between doubles and int64, so integer bit tests (and math.floor, which
    # returns an int) cost two scalar conversions per lane: a sixth of the diving loop.
    # Comparisons joined by | took the loop off its vector form altogether.
    m = q - 4.0 * np.floor(0.25 * q) if abs(q) <= 1e15 else 0.0  # NaN: quadrant 0
    half = np.floor(0.5 * m)  # 1 in quadrants 2, 3
    odd = m - 2.0 * half  # 1 in quadrants 1, 3
    m1 = m + 1.0 - 4.0 * np.floor(0.25 * (m + 1.0))  # (q + 1) mod 4
    ss = 1.0 - 2.0 * half  # sign of sin: - in quadrants 2, 3
    sc = 1.0 - 2.0 * np.floor(0.5 * m1)  # sign of cos: - in quadrants 1, 2
    return ss * (c if odd != 0.0 else s), sc * (s if odd != 0.0 else c)


# --------------------------------------------------------------------- metrics
# ----------------------------------------------------------------- right-hand sides
@njit(inline="always", **_OPTS)
def rhs_surge(u, X, p, tl):
    """Eq. (2): u_dot = ((X_u + X_u|u| |u|) u + X) / (m - X_udot) + T_loss_u."""
    return ((p[X_U] + p[X_UU] * abs(u)) * u + X) / p[M_U] + tl


@njit(inline="always", **_OPTS)
def _p_heading(veh, vi, iv):
    """Heading coefficients of vehicle row ``vi``, read once per sample interval."""
    return (
        veh[vi, Y_V],
        veh[vi, Y_VV],
        veh[vi, Y_R],
        iv[vi, 1],
        veh[vi, N_R],
        veh[vi, N_RR],
        veh[vi, N_V],
        iv[vi, 5],
    )


@njit(inline="always", **_OPTS)
def _p_diving(veh, vi, iv):
    """Diving coefficients of vehicle row ``vi``, read once per sample interval."""
    return (
        veh[vi, Z_W],
        veh[vi, Z_WW],
        veh[vi, Z_Q],
        iv[vi, 2],
        veh[vi, M_Q],
        veh[vi, M_QQ],
        veh[vi, M_WW],
        veh[vi, WZB],
        iv[vi, 4],
    )


@njit(**_OPTS)
def _f_heading(v, r, N, p, tlv, tlr):
    """Eq. (3) with Y_r r in sway: (v_dot, r_dot, psi_dot) under yaw moment N."""
    Yv, Yvv, Yr, imv, Nr, Nrr, Nv, iiz = p
    return (
        ((Yv + Yvv * abs(v)) * v + Yr * r) * imv + tlv,
        ((Nr + Nrr * abs(r)) * r + Nv * v + N) * iiz + tlr,
        r,
    )


@njit(**_OPTS)
def _f_diving(w, q, th, Z, p, tlw, tlq):
    """Eq. (4): (w_dot, q_dot, theta_dot, z_n_dot) under heave force Z (eq. 1, u = v = phi = 0)."""
    Zw, Zww, Zq, imw, Mq, Mqq, Mw, Wzb, iiy = p
    sth, cth = _sincos(th)  # branch-free: this runs in the vectorised loop over a block
    return (
        ((Zw + Zww * abs(w)) * w + Zq * q + Z) * imw + tlw,
        ((Mq + Mqq * abs(q)) * q + Mw * w + Wzb * sth) * iiy + tlq,
        q,
        w * cth,
    )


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
        b0, b1, b2, b3 = _f_diving(
            w + 0.5 * h * a0, q + 0.5 * h * a1, th + 0.5 * h * a2, Z, p, tlw, tlq
        )
        c0, c1, c2, c3 = _f_diving(
            w + 0.5 * h * b0, q + 0.5 * h * b1, th + 0.5 * h * b2, Z, p, tlw, tlq
        )
        d0, d1, d2, d3 = _f_diving(w + h * c0, q + h * c1, th + h * c2, Z, p, tlw, tlq)
        w += h / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        q += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        th += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        z += h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
    return w, q, th, z


# ------------------------------------------- realistic thrusters and environment
# Each realistic feature is a branch on its bit of ``rf`` (RT_LIMITS ... above); with
# ``real`` None the kernels set ``rf = 0`` and the compiler drops this section's code.
# Columns of tau_c = (X, 0, Z, 0, 0, N) and the tracking channel each one serves.
_CH_OF_AXIS = (0, -1, 2, -1, -1, 1)


@njit(inline="always", **_OPTS)
def _thrust(fc, fa, lo, hi, rt, rf):
    """One thruster: dead band, then the first-order lag of the thrust.

    Returns (thrust applied over the interval, lag state at its end):
    ``c + (f_k - c) g`` and ``c + (f_k - c) e`` (ThrusterModel.lag_coefficients),
    convex combinations of the command and the state, hence within the limits
    ``[lo, hi]`` (the clamp only guards the last bit).
    """
    if rf & RT_DEADBAND and abs(fc) < rt[RT_DB]:
        fc = 0.0
    if rf & RT_LAG:
        return min(max(fc + (fa - fc) * rt[RT_G], lo), hi), fc + (fa - fc) * rt[RT_E]
    return fc, fc


@njit(inline="always", **_OPTS)
def _no_q(q, lo, hi, j):
    """Thruster j takes no part of the second force: none, or below 1e-12 of its range
    (subnormal demands would otherwise make the products of :func:`_lex2` meaningless; the
    final clamp absorbs it)."""
    w = hi[j] - lo[j]
    return q[j] == 0.0 or (abs(q[j]) <= 1e-12 * w and w < 1e300)


@njit(**_OPTS)
def _lex2(p, q, lo, hi):
    """Lexicographic maximum of (b1, b2) in [0, 1]^2 with lo <= b1 p + b2 q <= hi.

    For a fixed b1 every thruster j with q_j != 0 bounds b2 from above by
    U_j = (u_j - b1 p_j) / q_j and from below by L_j = (l_j - b1 p_j) / q_j
    (u_j, l_j: the limits in the order the sign of q_j gives). A b2 exists iff
    every upper bound (and 1) is at least every lower bound (and 0); each such
    pair is one linear inequality A b1 >= B, written multiplied out by
    |q_a| |q_c| so that no slope -p/q is formed (it overflows when q is
    tiny). The feasible b1 form an interval containing 0; b1* is its upper
    end and b2* the least upper bound at b1*. Exact: no search. Any number of
    thrusters (the length of ``p``).
    """
    n = p.shape[0]
    b1 = 1.0
    for j in range(n):  # thrusters the second force does not use bound b1 directly
        if _no_q(q, lo, hi, j) and p[j] != 0.0:
            b1 = min(b1, (hi[j] if p[j] > 0 else lo[j]) / p[j])
    for a in range(n):
        if _no_q(q, lo, hi, a):
            continue
        sa, qa = (1.0, q[a]) if q[a] > 0 else (-1.0, -q[a])
        ua = hi[a] if q[a] > 0 else lo[a]
        la = lo[a] if q[a] > 0 else hi[a]
        # U_a >= 0:  -sa p_a b1 >= -sa u_a
        A, B = -sa * p[a], -sa * ua
        if A < 0.0:
            b1 = min(b1, B / A)
        # 1 >= L_a:  sa p_a b1 >= sa l_a - |q_a|
        A, B = sa * p[a], sa * la - qa
        if A < 0.0:
            b1 = min(b1, B / A)
        for c in range(n):  # U_a >= L_c
            if c == a or _no_q(q, lo, hi, c):
                continue
            sc, qc = (1.0, q[c]) if q[c] > 0 else (-1.0, -q[c])
            lc = lo[c] if q[c] > 0 else hi[c]
            A = sc * qa * p[c] - sa * qc * p[a]
            B = sc * qa * lc - sa * qc * ua
            if A < 0.0:
                b1 = min(b1, B / A)
    b1 = max(b1, 0.0)
    return b1, _last(p, q, lo, hi, b1)


@njit(inline="always", **_OPTS)
def _last(p, q, lo, hi, b1):
    """The largest b2 in [0, 1] with lo <= b1 p + b2 q <= hi where b1 leaves one (clamped
    into the interval the thrusters allow: the final clamp absorbs rounding)."""
    up, low = 1.0, 0.0
    for j in range(p.shape[0]):
        if not _no_q(q, lo, hi, j):
            r = (hi[j] - b1 * p[j]) / q[j]
            s = (lo[j] - b1 * p[j]) / q[j]
            up = min(up, max(r, s))
            low = max(low, min(r, s))
    return max(low, min(up, 1.0))


@njit(**_OPTS)
def _interval2(p, q, lo, hi):
    """The b1 in [0, 1] for which some b2 in [0, 1] has lo <= b1 p + b2 q <= hi.

    :func:`_lex2`'s elimination of b2 without its assumption that b1 = b2 = 0 is
    feasible: every pair of bounds on b2 (and 0, 1) is one inequality A b1 >= B, lower
    or upper bound as A's sign says; ``A == 0`` with ``B > 0`` leaves no b1. Returns
    (a, b), empty when a > b.
    """
    n = p.shape[0]
    a, b = 0.0, 1.0
    for j in range(n):
        if _no_q(q, lo, hi, j):
            if p[j] > 0.0:
                a, b = max(a, lo[j] / p[j]), min(b, hi[j] / p[j])
            elif p[j] < 0.0:
                a, b = max(a, hi[j] / p[j]), min(b, lo[j] / p[j])
            elif not lo[j] <= 0.0 <= hi[j]:
                return 1.0, 0.0
            continue
        sa, qa = (1.0, q[j]) if q[j] > 0 else (-1.0, -q[j])
        ua = hi[j] if q[j] > 0 else lo[j]
        la = lo[j] if q[j] > 0 else hi[j]
        for k in range(3 + n):
            if k == 0:  # U_j >= 0
                A, B = -sa * p[j], -sa * ua
            elif k == 1:  # 1 >= L_j
                A, B = sa * p[j], sa * la - qa
            else:  # U_j >= L_c
                c = k - 2
                if c >= n or c == j or _no_q(q, lo, hi, c):
                    continue
                sc, qc = (1.0, q[c]) if q[c] > 0 else (-1.0, -q[c])
                lc = lo[c] if q[c] > 0 else hi[c]
                A = sc * qa * p[c] - sa * qc * p[j]
                B = sc * qa * lc - sa * qc * ua
            if A > 0.0:
                a = max(a, B / A)
            elif A < 0.0:
                b = min(b, B / A)
            elif B > 0.0:
                return 1.0, 0.0
    return a, b


@njit(**_OPTS)
def _lex3(p, q, r, lo, hi, sl, sh):
    """Lexicographic maximum of (b1, b2, b3) in [0, 1]^3 with lo <= b1 p + b2 q + b3 r <= hi.

    The feasible b1 form an interval containing 0 (the set is convex and holds 0): its upper
    end is found by bisection to the last bit, each step asking :func:`_interval2` whether
    some (b2, b3) fit; then (b2, b3) are the upper ends of the intervals left, b2 by
    :func:`_interval2` on the limits less b1 p, b3 from the thrusters' bounds given both.
    ``sl``, ``sh``: work arrays of the thrusters' count (the shifted limits).
    """
    n = p.shape[0]
    for j in range(n):
        sl[j], sh[j] = lo[j] - p[j], hi[j] - p[j]
    a, b = _interval2(q, r, sl, sh)
    if a <= b:
        b1 = 1.0
    else:
        good, bad = 0.0, 1.0
        for _ in range(64):
            mid = 0.5 * (good + bad)
            if mid <= good or mid >= bad:
                break
            for j in range(n):
                sl[j], sh[j] = lo[j] - mid * p[j], hi[j] - mid * p[j]
            a, b = _interval2(q, r, sl, sh)
            if a <= b:
                good = mid
            else:
                bad = mid
        b1 = good
    for j in range(n):
        sl[j], sh[j] = lo[j] - b1 * p[j], hi[j] - b1 * p[j]
    a, b = _interval2(q, r, sl, sh)
    b2 = max(a, b)
    return b1, b2, _last(q, r, sl, sh, b2)


@njit(**_OPTS)
def allocate_rt(X, Z, N, Ta, rt, rf, groups, f, dd, pq, l):
    """Thrusts ``f[l]`` for the demand tau_c = (X, 0, Z, 0, 0, N) within the thrust limits.

    ``f = Ta tau_c`` (the allocation of :func:`auvtune.allocation.allocation_matrix`,
    n thrusters: the rows of ``Ta``) whenever that is within the limits (the demand is
    met exactly). Otherwise, with ``RT_SCALE`` the whole demand is scaled by
    the largest factor in [0, 1] that fits (its direction is kept); else each
    group of forces sharing thrusters (``groups``, highest priority first)
    gets the lexicographic maximum of the fractions of its forces met
    (:func:`_lex2` for two, :func:`_lex3` for three): the first force as much as possible,
    then the second, then the third.
    Returns a bit per tracking channel whose demand was not met (1 surge,
    2 heading, 4 diving).
    """
    n = Ta.shape[0]
    out = True
    for j in range(n):
        fj = Ta[j, 0] * X + Ta[j, 2] * Z + Ta[j, 5] * N
        f[l, j] = fj
        if not (rt[RT_LO + j] <= fj <= rt[RT_HI + j]):
            out = False
    if out or not (rf & RT_LIMITS):
        return 0
    if rf & RT_SCALE:
        b = 1.0
        for j in range(n):
            if f[l, j] > rt[RT_HI + j]:
                b = min(b, rt[RT_HI + j] / f[l, j])
            elif f[l, j] < rt[RT_LO + j]:
                b = min(b, rt[RT_LO + j] / f[l, j])
        for j in range(n):
            f[l, j] = min(max(b * f[l, j], rt[RT_LO + j]), rt[RT_HI + j])
        return (1 if X != 0.0 else 0) | (4 if Z != 0.0 else 0) | (2 if N != 0.0 else 0)
    for j in range(n):
        dd[l, 0, j] = Ta[j, 0] * X
        dd[l, 2, j] = Ta[j, 2] * Z
        dd[l, 5, j] = Ta[j, 5] * N
    sat = 0
    lo = rt[RT_LO : RT_LO + n]
    hi = rt[RT_HI : RT_HI + n]
    for g in range(groups.shape[0]):
        m1, m2, m3 = groups[g, 0], groups[g, 1], groups[g, 2]
        fits = True
        for j in range(n):
            mine = dd[l, m1, j] != 0.0 or (m2 >= 0 and dd[l, m2, j] != 0.0)
            if (mine or (m3 >= 0 and dd[l, m3, j] != 0.0)) and not (lo[j] <= f[l, j] <= hi[j]):
                fits = False
        if fits:
            continue
        for j in range(n):
            pq[l, 0, j] = dd[l, m1, j]
            pq[l, 1, j] = dd[l, m2, j] if m2 >= 0 else 0.0
            pq[l, 2, j] = dd[l, m3, j] if m3 >= 0 else 0.0
        b3 = 0.0
        if m3 >= 0:  # X, Z and N share thrusters (the Heavy: its verticals trim the surge)
            b1, b2, b3 = _lex3(
                pq[l, 0, :n], pq[l, 1, :n], pq[l, 2, :n], lo, hi, pq[l, 3, :n], pq[l, 4, :n]
            )
        else:
            b1, b2 = _lex2(pq[l, 0, :n], pq[l, 1, :n], lo, hi)
        if b1 < 1.0:
            sat |= 1 << _CH_OF_AXIS[m1]
        if m2 >= 0 and b2 < 1.0:
            sat |= 1 << _CH_OF_AXIS[m2]
        if m3 >= 0 and b3 < 1.0:
            sat |= 1 << _CH_OF_AXIS[m3]
        for j in range(n):
            if pq[l, 0, j] != 0.0 or pq[l, 1, j] != 0.0 or pq[l, 2, j] != 0.0:
                fj = b1 * pq[l, 0, j] + b2 * pq[l, 1, j] + b3 * pq[l, 2, j]
                f[l, j] = min(max(fj, lo[j]), hi[j])
    return sat


@njit(parallel=True, **_OPTS)
def allocate_batch(tau_c, Ta, rt, rf, groups, f, sat):
    """:func:`allocate_rt` for a batch of demands (rows of (X, Z, N)): library and tests."""
    n = tau_c.shape[0]
    nt = Ta.shape[0]
    for c in prange((n + 63) // 64):
        fl = np.zeros((1, nt))
        dd = np.zeros((1, 6, nt))
        pq = np.zeros((1, 5, nt))
        for i in range(c * 64, min(n, c * 64 + 64)):
            sat[i] = allocate_rt(
                tau_c[i, 0], tau_c[i, 1], tau_c[i, 2], Ta, rt, rf, groups, fl, dd, pq, 0
            )
            for j in range(nt):
                f[i, j] = fl[0, j]


@njit(**_OPTS)
def _f_heading_rel(v, r, c, s, VN, VE, N, p, tlv, tlr):
    """Eq. (3) with the damping on the relative sway v_r = v - v_c.

    v_c = -sin(psi) V_N + cos(psi) V_E is the current's body y component
    (theta = phi = 0); (c, s) = (cos psi, sin psi) ride along as states
    (c' = -r s, s' = r c), so no trigonometric call is needed.
    """
    Yv, Yvv, Yr, imv, Nr, Nrr, Nv, iiz = p
    vr = v - (-s * VN + c * VE)
    return (
        ((Yv + Yvv * abs(vr)) * vr + Yr * r) * imv + tlv,
        ((Nr + Nrr * abs(r)) * r + Nv * vr + N) * iiz + tlr,
        r,
        -r * s,
        r * c,
    )


@njit(inline="always", **_OPTS)
def _interval_heading_rel(v, r, ps, c, s, VN, VE, N, p, tlv, tlr, h, nsub, method):
    """:func:`_interval_heading` in a current (held in the world frame over the interval)."""
    for _ in range(nsub):
        a0, a1, a2, a3, a4 = _f_heading_rel(v, r, c, s, VN, VE, N, p, tlv, tlr)
        if method == EULER:
            v, r, ps, c, s = v + h * a0, r + h * a1, ps + h * a2, c + h * a3, s + h * a4
            continue
        b0, b1, b2, b3, b4 = _f_heading_rel(
            v + 0.5 * h * a0,
            r + 0.5 * h * a1,
            c + 0.5 * h * a3,
            s + 0.5 * h * a4,
            VN,
            VE,
            N,
            p,
            tlv,
            tlr,
        )
        c0, c1, c2, c3, c4 = _f_heading_rel(
            v + 0.5 * h * b0,
            r + 0.5 * h * b1,
            c + 0.5 * h * b3,
            s + 0.5 * h * b4,
            VN,
            VE,
            N,
            p,
            tlv,
            tlr,
        )
        d0, d1, d2, d3, d4 = _f_heading_rel(
            v + h * c0, r + h * c1, c + h * c3, s + h * c4, VN, VE, N, p, tlv, tlr
        )
        v += h / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        r += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        ps += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        c += h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        s += h / 6.0 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
    return v, r, ps, c, s


@njit(**_OPTS)
def _f_diving_rel(w, q, th, c, s, VN, VD, Z, p, tlw, tlq):
    """Eq. (4) with the damping on the relative heave w_r = w - w_c.

    w_c = sin(theta) V_N + cos(theta) V_D (psi = phi = 0); the kinematics on w;
    (c, s) = (cos theta, sin theta) ride along (c' = -q s, s' = q c).
    """
    Zw, Zww, Zq, imw, Mq, Mqq, Mw, Wzb, iiy = p
    wr = w - (s * VN + c * VD)
    return (
        ((Zw + Zww * abs(wr)) * wr + Zq * q + Z) * imw + tlw,
        ((Mq + Mqq * abs(q)) * q + Mw * wr + Wzb * s) * iiy + tlq,
        q,
        w * c,
        -q * s,
        q * c,
    )


@njit(inline="always", **_OPTS)
def _interval_diving_rel(w, q, th, z, c, s, VN, VD, Z, p, tlw, tlq, h, nsub, method):
    """:func:`_interval_diving` in a current (held in the world frame over the interval)."""
    for _ in range(nsub):
        a0, a1, a2, a3, a4, a5 = _f_diving_rel(w, q, th, c, s, VN, VD, Z, p, tlw, tlq)
        if method == EULER:
            w, q, th, z, c, s = (
                w + h * a0,
                q + h * a1,
                th + h * a2,
                z + h * a3,
                c + h * a4,
                s + h * a5,
            )
            continue
        b0, b1, b2, b3, b4, b5 = _f_diving_rel(
            w + 0.5 * h * a0,
            q + 0.5 * h * a1,
            th + 0.5 * h * a2,
            c + 0.5 * h * a4,
            s + 0.5 * h * a5,
            VN,
            VD,
            Z,
            p,
            tlw,
            tlq,
        )
        c0, c1, c2, c3, c4, c5 = _f_diving_rel(
            w + 0.5 * h * b0,
            q + 0.5 * h * b1,
            th + 0.5 * h * b2,
            c + 0.5 * h * b4,
            s + 0.5 * h * b5,
            VN,
            VD,
            Z,
            p,
            tlw,
            tlq,
        )
        d0, d1, d2, d3, d4, d5 = _f_diving_rel(
            w + h * c0, q + h * c1, th + h * c2, c + h * c4, s + h * c5, VN, VD, Z, p, tlw, tlq
        )
        w += h / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        q += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        th += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        z += h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        c += h / 6.0 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
        s += h / 6.0 * (a5 + 2.0 * b5 + 2.0 * c5 + d5)
    return w, q, th, z, c, s


# Eqs. (7)-(8): u = -k^T x + (h^T b)^-1 (h^T xdot_d - eta tanh(s / phi)), s = h^T (x - x_d),
# written out for the 3 heading states and the 4 diving states. The state is
# (x0, x1, ...); the desired state is ref[ri, k, o:o+n] and its derivative
# ref[ri, k, o+n:o+2n]; kk[i], hh[i] are candidate i's k and h. The kernels
# take tanh(s / phi) for all lanes first and then the rest: a libm call in
# the middle of a lane's step makes the compiler spill every live register.
@njit(inline="always", **_OPTS)
def _surface3(x0, x1, x2, ref, ri, k, o, hh, i):
    """s = h^T (x - x_d), 3 states."""
    return (
        hh[i, 0] * (x0 - ref[ri, k, o])
        + hh[i, 1] * (x1 - ref[ri, k, o + 1])
        + hh[i, 2] * (x2 - ref[ri, k, o + 2])
    )


@njit(inline="always", **_OPTS)
def _ueq3(x0, x1, x2, kk, i):
    """k^T x, 3 states."""
    return kk[i, 0] * x0 + kk[i, 1] * x1 + kk[i, 2] * x2


@njit(inline="always", **_OPTS)
def _control3u(ueq, ref, ri, k, o, hh, i, hbinv, eta, sw):
    """u from k^T x and the switching term sw = tanh(s / phi), 3 states."""
    hxd = (
        hh[i, 0] * ref[ri, k, o + 3] + hh[i, 1] * ref[ri, k, o + 4] + hh[i, 2] * ref[ri, k, o + 5]
    )
    return -ueq + hbinv * (hxd - eta * sw)


@njit(inline="always", **_OPTS)
def _control3(x0, x1, x2, ref, ri, k, o, kk, hh, i, hbinv, eta, sw):
    """u from the switching term sw = tanh(s / phi), 3 states."""
    return _control3u(_ueq3(x0, x1, x2, kk, i), ref, ri, k, o, hh, i, hbinv, eta, sw)


@njit(inline="always", **_OPTS)
def _surface4(x0, x1, x2, x3, ref, ri, k, o, hh, i):
    """s = h^T (x - x_d), 4 states."""
    return (
        hh[i, 0] * (x0 - ref[ri, k, o])
        + hh[i, 1] * (x1 - ref[ri, k, o + 1])
        + hh[i, 2] * (x2 - ref[ri, k, o + 2])
        + hh[i, 3] * (x3 - ref[ri, k, o + 3])
    )


@njit(inline="always", **_OPTS)
def _control4(x0, x1, x2, x3, ref, ri, k, o, kk, hh, i, hbinv, eta, sw):
    """u from the switching term sw = tanh(s / phi), 4 states."""
    ueq = kk[i, 0] * x0 + kk[i, 1] * x1 + kk[i, 2] * x2 + kk[i, 3] * x3
    hxd = (
        hh[i, 0] * ref[ri, k, o + 4]
        + hh[i, 1] * ref[ri, k, o + 5]
        + hh[i, 2] * ref[ri, k, o + 6]
        + hh[i, 3] * ref[ri, k, o + 7]
    )
    return -ueq + hbinv * (hxd - eta * sw)


@intrinsic
def _f64_from_bits(typingctx, bits):
    """The float64 whose IEEE-754 bits are the int64 ``bits`` (an LLVM bitcast, which
    vectorises; numba has no operator for it)."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def _bits_of_f64(typingctx, x):
    """The int64 holding the IEEE-754 bits of the float64 ``x`` (the bitcast back)."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.IntType(64))

    return types.int64(types.float64), codegen


#: The bits of 1.0 (its biased exponent 1023 << 52), and 1.5 2^52: a double n of
#: magnitude below 2^51 added to it rounds to an integer held in the sum's low bits, so
#: that 2^-n is built from bits without a conversion from double to int64.
_EXP_ONE = 1023 << 52
_ROUND_BITS = 6755399441055744.0

# ln 2 in two parts (the first with trailing zero bits, so that n ln2_hi is exact for the
# n met here), 1 / ln 2, and 1 / j! for the Taylor polynomial of e^r, |r| <= ln(2) / 2,
# of degree 13 (truncation below 5e-18 relative).
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_INV_LN2 = 1.4426950408889634
_E = tuple(1.0 / math.factorial(j) for j in range(14))


@njit(inline="always", **_OPTS)
def _exp_neg(y):
    """e^-y for 0 <= y <= 40, without a call or a branch (the lanes of a block vectorise).

    e^-y = 2^-n e^r with n = round(y / ln 2), r = n ln 2 - y (Cody-Waite); e^r
    from its Taylor polynomial in Estrin's form, 2^-n from its bits. Within 1 ulp
    of e^-y (the tanh test bounds the result). NaN gives NaN.
    """
    n = np.floor(y * _INV_LN2 + 0.5)
    r = (n * _LN2_HI - y) + n * _LN2_LO
    r2 = r * r
    r4 = r2 * r2
    r8 = r4 * r4
    # 1 + (r + r^2 (...)): the 1 added last, so that the rounding of the small terms is scaled
    # down against it (about 0.6 ulp in all; 1 + r + ... from the left was 1.6)
    tail = (
        (_E[2] + r * _E[3])
        + r2 * (_E[4] + r * _E[5])
        + r4 * ((_E[6] + r * _E[7]) + r2 * (_E[8] + r * _E[9]))
        + r8 * ((_E[10] + r * _E[11]) + r2 * (_E[12] + r * _E[13]))
    )
    p = 1.0 + (r + r2 * tail)
    # np.floor and the bits of n + 1.5 2^52, not math.floor's int: AVX2 converts between
    # doubles and int64 one lane at a time (2-3 % of the heading loop)
    nn = n if n <= 60.0 else 0.0  # NaN: p is NaN already
    return p * _f64_from_bits(_EXP_ONE - (_bits_of_f64(nn + _ROUND_BITS) << 52))


@njit(inline="always", **_OPTS)
def tanh(x):
    """tanh x = sign(x) (1 - e) / (1 + e), e = exp(-2 |x|): the switching term of eqs. (7), (8).

    libm's tanh picks one of several formulas by the size of |x|, and its exp
    is a call: either keeps the loop over a block's candidates from
    vectorising, and a chattering sliding surface crossing libm's ranges at
    random is a mispredicted branch each time. This form has no branch on x
    and its exp (:func:`_exp_neg`) inlines. Its absolute error is at most
    1.2e-16 everywhere (tests/test_engine.py, against extended precision);
    below |x| ~ 1e-16 that is more than an ulp of x (it returns +-0), which
    no controller output can tell apart.
    """
    ax = abs(x)
    # beyond 20 the result rounds to 1 anyway; NaN stays NaN (the comparison is false)
    e = _exp_neg(2.0 * (20.0 if ax > 20.0 else ax))
    return math.copysign((1.0 - e) / (1.0 + e), x)


# --------------------------------------------------------------------------- kernels
# ---------------------------------------------------------------- vectorised blocks
#: Candidates per block of the vectorised kernels (module docstring, *how the work is
#: laid out*): a multiple of the SIMD width, and small enough that the rows a step
#: touches stay in the level-1 cache.
BLOCK = 64

# Rows of a block's lane array ``L`` (row, candidate of the block): one array, so that
# the compiler sees every access of a loop as the same base at fixed row offsets and
# vectorises without runtime alias checks (separate arrays defeat it past a handful).
B_X = 0  # the state, 4 rows (heading uses 3; the fourth stays 0)
B_CS = 4  # cos and sin of psi (heading) or theta (diving), riding along in a current
B_M = 6  # the states the controller reads: the state, plus sensor noise (4)
B_K = 10  # the gains k (4)
B_H = 14  # the surface h (4)
B_HB, B_ETA, B_PHI = 18, 19, 20  # 1 / (h^T b), eta, phi
B_P = 21  # the subsystem's coefficients (_p_heading: 8, _p_diving: 9)
B_THR = 30  # eq. (10)'s exclusion threshold
B_XD, B_XDD = 31, 35  # desired state and its derivative at the sample (4 each)
B_TL = 39  # T_loss accelerations at the sample (2)
B_CUR = 41  # the current's two components the subsystem feels (2)
B_CON = 43  # 1.0 where the candidate's current row is on
B_F, B_FA = 44, 45  # the force commanded and applied
B_ACC = 46  # the N_ACC tracking sums
B_ST = 51  # statistics of the applied force (3 rows), or of thruster t at B_ST + 3 t
B_LAG = B_ST + 3 * _MT  # thruster lag states (a row per thruster)
B_FQ = B_LAG + _MT  # previous applied force (row 0), or previous thrust of each thruster
B_NEW = B_FQ + _MT  # the state at the interval's end in a current, before the blend (4)
B_ALIVE = B_NEW + 4  # 1.0 while the candidate runs
B_CUT = B_ALIVE + 1  # the running sum |e| past which the candidate stops, pruned
B_ZOH = B_CUT + 1  # the exact discrete heading model (N_ZOH rows; method EXACT)
# The lag-aware design's applied force F (:class:`LagModel`): the controller's model of
# it, its gain k_F, surface entry h_F, desired F_d and F_d's derivative, the model's lag
# coefficient; all 0 for the paper's design, whose terms in F then add exact zeros.
B_FH = B_ZOH + N_ZOH
B_KF, B_HF, B_FD, B_FDD, B_LE = B_FH + 1, B_FH + 2, B_FH + 3, B_FH + 4, B_FH + 5
N_BROWS = B_LE + 1


def _blocks(status, ref_idx, dist_idx, size=BLOCK):
    """The candidates to run (status OK) and where each block starts among them.

    A block holds at most ``size`` candidates (:data:`BLOCK`; fewer for a batch too
    small to give every thread a block of that size, :func:`run_blocks`). A run of
    candidates on one reference and environment row (a sweep laid out by scenario) is cut at its
    ends, so that its blocks read each row once per sample instead of gathering
    it lane by lane; runs shorter than half a block (rows interleaved) share
    blocks. Plain NumPy, a step per block (called once per kernel call, before the
    threads start; compiled, it cost half a second of every cold start).
    """
    todo = np.flatnonzero(np.asarray(status) == OK).astype(np.int64)
    n = todo.shape[0]
    if n == 0:
        return todo, np.zeros(1, np.int64)
    r, d = np.asarray(ref_idx)[todo], np.asarray(dist_idx)[todo]
    ends = np.append(np.flatnonzero((r[1:] != r[:-1]) | (d[1:] != d[:-1])) + 1, n)
    run_end = np.repeat(ends, np.diff(ends, prepend=0))  # where the run of each position ends
    starts = [0]
    p = 0
    while p < n:
        q = min(int(run_end[p]), p + size)
        if q - p < size // 2:
            q = min(p + size, n)
        p = q
        starts.append(p)
    return todo, np.asarray(starts, np.int64)


@njit(**_OPTS)
def _block_of(todo, starts, b):
    """Candidates of block ``b`` (-1 past its end) and how many there are."""
    ids = np.full(BLOCK, -1, np.int64)
    m = starts[b + 1] - starts[b]
    for j in range(m):
        ids[j] = todo[starts[b] + j]
    return ids, m


@njit(**_OPTS)
def _uniform(idx, ids, m):
    """Whether the block's candidates share one row of ``idx`` (the usual sweep: every
    candidate on one reference, in one environment), and that row."""
    r0 = idx[ids[0]]
    same = True
    for j in range(1, m):
        same = same and idx[ids[j]] == r0
    return same, r0


@njit(inline="always", **_OPTS)
def _fill(L, nl, row, arr, idx, ids, m, k, cols, same, r0):
    """Rows ``row + c`` := ``arr[idx[i], k, cols[c]]`` of each candidate i of the block:
    one read broadcast when the block shares its row, else a gather."""
    for c in range(len(cols)):
        if same:
            val = arr[r0, k, cols[c]]
            for j in range(nl):
                L[(row + c) * BLOCK + j] = val
        else:
            for j in range(m):
                L[(row + c) * BLOCK + j] = arr[idx[ids[j]], k, cols[c]]


@njit(**_OPTS)
def _stat_lane(L, row, j, u, u_prev, k):
    """Peak |u|, total variation and sum of u^2 of one actuator (rows row + ST_*), as
    selects: :func:`_stat` for a block's lane."""
    au = abs(u)
    pk = L[(row + ST_PEAK) * BLOCK + j]
    L[(row + ST_PEAK) * BLOCK + j] = au if au > pk else pk
    L[(row + ST_TV) * BLOCK + j] += abs(u - u_prev) if k > 0 else 0.0
    L[(row + ST_SQ) * BLOCK + j] += u * u


@njit(**_OPTS)
def _track_lane(L, acc, thr, j, d, a):
    """A sample's tracking sums of lane j (rows ``acc + ACC_*``): sum |e|, sum |d|, and
    eq. (10)'s ratio where |d| >= the threshold in row ``thr``, as selects."""
    e = abs(d - a)
    L[(acc + ACC_SAE) * BLOCK + j] += e
    ad = abs(d)
    L[(acc + ACC_DSUM) * BLOCK + j] += ad
    inc = (ad >= L[thr * BLOCK + j]) & (ad > 0.0)
    L[(acc + ACC_RSUM) * BLOCK + j] += e / ad if inc else 0.0
    L[(acc + ACC_RCNT) * BLOCK + j] += 1.0 if inc else 0.0


@njit(inline="always", **_OPTS)
def _heading_control(L, nl, k, stats):
    """Eq. (7) for every lane, with the sample's tracking sums and, with ``stats`` (ideal
    thrusters), the force's statistics.

    u = -k^T x_m + (h^T b)^-1 (h^T xdot_d - eta tanh(s / phi)), s = h^T (x_m - x_d), on the
    measured states x_m; the tracking error is of the true state (psi). The lag-aware design
    adds its applied-force entries (rows B_FH..B_FDD; exact zeros for the paper's).
    """
    for j in range(nl):
        m0, m1, m2 = L[B_M * BLOCK + j], L[(B_M + 1) * BLOCK + j], L[(B_M + 2) * BLOCK + j]
        h0, h1, h2 = L[B_H * BLOCK + j], L[(B_H + 1) * BLOCK + j], L[(B_H + 2) * BLOCK + j]
        s = (
            h0 * (m0 - L[B_XD * BLOCK + j])
            + h1 * (m1 - L[(B_XD + 1) * BLOCK + j])
            + h2 * (m2 - L[(B_XD + 2) * BLOCK + j])
        )
        fh, hf = L[B_FH * BLOCK + j], L[B_HF * BLOCK + j]
        s += hf * (fh - L[B_FD * BLOCK + j])
        sw = tanh(s / L[B_PHI * BLOCK + j])
        ueq = (
            L[B_K * BLOCK + j] * m0
            + L[(B_K + 1) * BLOCK + j] * m1
            + L[(B_K + 2) * BLOCK + j] * m2
            + L[B_KF * BLOCK + j] * fh
        )
        hxd = (
            h0 * L[B_XDD * BLOCK + j]
            + h1 * L[(B_XDD + 1) * BLOCK + j]
            + h2 * L[(B_XDD + 2) * BLOCK + j]
            + hf * L[B_FDD * BLOCK + j]
        )
        f = -ueq + L[B_HB * BLOCK + j] * (hxd - L[B_ETA * BLOCK + j] * sw)
        L[B_F * BLOCK + j] = f
        L[B_FA * BLOCK + j] = f
        _track_lane(L, B_ACC, B_THR, j, L[(B_XD + 2) * BLOCK + j], L[(B_X + 2) * BLOCK + j])
        if stats:
            _stat_lane(L, B_ST, j, f, L[B_FQ * BLOCK + j], k)
            L[B_FQ * BLOCK + j] = f


@njit(inline="always", **_OPTS)
def _diving_control(L, nl, k, stats):
    """Eq. (8) for every lane, as :func:`_heading_control` (4 states, tracking z_n)."""
    for j in range(nl):
        m0, m1, m2, m3 = (
            L[B_M * BLOCK + j],
            L[(B_M + 1) * BLOCK + j],
            L[(B_M + 2) * BLOCK + j],
            L[(B_M + 3) * BLOCK + j],
        )
        h0, h1, h2, h3 = (
            L[B_H * BLOCK + j],
            L[(B_H + 1) * BLOCK + j],
            L[(B_H + 2) * BLOCK + j],
            L[(B_H + 3) * BLOCK + j],
        )
        s = (
            h0 * (m0 - L[B_XD * BLOCK + j])
            + h1 * (m1 - L[(B_XD + 1) * BLOCK + j])
            + h2 * (m2 - L[(B_XD + 2) * BLOCK + j])
            + h3 * (m3 - L[(B_XD + 3) * BLOCK + j])
        )
        fh, hf = L[B_FH * BLOCK + j], L[B_HF * BLOCK + j]
        s += hf * (fh - L[B_FD * BLOCK + j])
        sw = tanh(s / L[B_PHI * BLOCK + j])
        ueq = (
            L[B_K * BLOCK + j] * m0
            + L[(B_K + 1) * BLOCK + j] * m1
            + L[(B_K + 2) * BLOCK + j] * m2
            + L[(B_K + 3) * BLOCK + j] * m3
            + L[B_KF * BLOCK + j] * fh
        )
        hxd = (
            h0 * L[B_XDD * BLOCK + j]
            + h1 * L[(B_XDD + 1) * BLOCK + j]
            + h2 * L[(B_XDD + 2) * BLOCK + j]
            + h3 * L[(B_XDD + 3) * BLOCK + j]
            + hf * L[B_FDD * BLOCK + j]
        )
        f = -ueq + L[B_HB * BLOCK + j] * (hxd - L[B_ETA * BLOCK + j] * sw)
        L[B_F * BLOCK + j] = f
        L[B_FA * BLOCK + j] = f
        _track_lane(L, B_ACC, B_THR, j, L[(B_XD + 3) * BLOCK + j], L[(B_X + 3) * BLOCK + j])
        if stats:
            _stat_lane(L, B_ST, j, f, L[B_FQ * BLOCK + j], k)
            L[B_FQ * BLOCK + j] = f


@njit(**_OPTS)
def _thrust_lanes(L, nl, rt, rf, k):
    """A subsystem's single force through real thrusters, every lane (thrusts f_t = a_t F).

    ``rt[RT_FLO], rt[RT_FHI]``: the force's feasible interval (the engine narrows it so
    that every a_t F is within its limits to the last bit); for one force every
    strategy keeps its direction: F is clipped (as min/max). Without a dead band the
    thrusts stay proportional to F and one lag state on F is the lag of every thruster
    (they share the time constant), so the statistics are kept for the applied force and
    scaled by |a_t| afterwards; with a dead band each thruster has its own state and
    statistics (:func:`_thrust`). Writes the force applied on the subsystem's axis and
    counts the clipped samples.
    """
    flo, fhi, le, lg = rt[RT_FLO], rt[RT_FHI], rt[RT_E], rt[RT_G]
    nt = int(rt[RT_NT])
    for j in range(nl):
        F = L[B_F * BLOCK + j]
        if rf & RT_LIMITS:
            Fc = min(max(F, flo), fhi)
            L[(B_ACC + ACC_SAT) * BLOCK + j] += 1.0 if Fc != F else 0.0
            F = Fc
        if not (rf & RT_DEADBAND):
            Fap = F
            if rf & RT_LAG:
                lag = L[B_LAG * BLOCK + j]
                Fap = min(max(F + (lag - F) * lg, flo), fhi)
                L[B_LAG * BLOCK + j] = F + (lag - F) * le
            _stat_lane(L, B_ST, j, Fap, L[B_FQ * BLOCK + j], k)
            L[B_FQ * BLOCK + j] = Fap
        else:
            Fap = 0.0
            for t in range(nt):
                a = rt[RT_A + t]
                if a == 0.0:
                    continue
                lo, hi = rt[RT_LO + t], rt[RT_HI + t]
                fap, L[(B_LAG + t) * BLOCK + j] = _thrust(
                    min(max(a * F, lo), hi), L[(B_LAG + t) * BLOCK + j], lo, hi, rt, rf
                )
                _stat_lane(L, B_ST + 3 * t, j, fap, L[(B_FQ + t) * BLOCK + j], k)
                L[(B_FQ + t) * BLOCK + j] = fap
                Fap += rt[RT_T + t] * fap
        L[B_FA * BLOCK + j] = Fap


@njit(**_OPTS)
def _lag_model_lanes(L, nl, flo, fhi):
    """The lag-aware controller's model of the applied force over the next interval, every
    lane: the command as the limits let it through, then the exact first-order lag,
    ``F+ = F_c + (F - F_c) exp(-dt / lag)`` (as the thrusters' own, :func:`_thrust_lanes`)."""
    for j in range(nl):
        fc = min(max(L[B_F * BLOCK + j], flo), fhi)
        L[B_FH * BLOCK + j] = fc + (L[B_FH * BLOCK + j] - fc) * L[B_LE * BLOCK + j]


_COLS1 = (0,)
_COLS2 = (0, 1)
_COLS02 = (0, 2)
_COLS3 = (0, 1, 2)
_COLS3D = (3, 4, 5)
_COLS4 = (0, 1, 2, 3)
_COLS4D = (4, 5, 6, 7)
_COLS67 = (6, 7)
_COLS89 = (8, 9)


@njit(inline="always", **_OPTS)
def _heading_lanes(L, nl, h, method):
    """One integration step of eq. (3) for every lane, no current: the state, and the
    measured rows (the state until noise is added)."""
    for j in range(nl):
        p = (
            L[B_P * BLOCK + j],
            L[(B_P + 1) * BLOCK + j],
            L[(B_P + 2) * BLOCK + j],
            L[(B_P + 3) * BLOCK + j],
            L[(B_P + 4) * BLOCK + j],
            L[(B_P + 5) * BLOCK + j],
            L[(B_P + 6) * BLOCK + j],
            L[(B_P + 7) * BLOCK + j],
        )
        v, r, ps = _interval_heading(
            L[B_X * BLOCK + j],
            L[(B_X + 1) * BLOCK + j],
            L[(B_X + 2) * BLOCK + j],
            L[B_FA * BLOCK + j],
            p,
            L[B_TL * BLOCK + j],
            L[(B_TL + 1) * BLOCK + j],
            h,
            1,
            method,
        )
        L[(B_X) * BLOCK + j], L[(B_X + 1) * BLOCK + j], L[(B_X + 2) * BLOCK + j] = v, r, ps
        L[B_M * BLOCK + j], L[(B_M + 1) * BLOCK + j], L[(B_M + 2) * BLOCK + j] = v, r, ps


@njit(**_OPTS)
def _heading_rel_lanes(L, nl, h, method):
    """:func:`_heading_lanes` in a current (:func:`_interval_heading_rel`), to rows B_NEW."""
    for j in range(nl):
        p = (
            L[B_P * BLOCK + j],
            L[(B_P + 1) * BLOCK + j],
            L[(B_P + 2) * BLOCK + j],
            L[(B_P + 3) * BLOCK + j],
            L[(B_P + 4) * BLOCK + j],
            L[(B_P + 5) * BLOCK + j],
            L[(B_P + 6) * BLOCK + j],
            L[(B_P + 7) * BLOCK + j],
        )
        v, r, ps, c, s = _interval_heading_rel(
            L[B_X * BLOCK + j],
            L[(B_X + 1) * BLOCK + j],
            L[(B_X + 2) * BLOCK + j],
            L[B_CS * BLOCK + j],
            L[(B_CS + 1) * BLOCK + j],
            L[B_CUR * BLOCK + j],
            L[(B_CUR + 1) * BLOCK + j],
            L[B_FA * BLOCK + j],
            p,
            L[B_TL * BLOCK + j],
            L[(B_TL + 1) * BLOCK + j],
            h,
            1,
            method,
        )
        L[B_NEW * BLOCK + j], L[(B_NEW + 1) * BLOCK + j], L[(B_NEW + 2) * BLOCK + j] = v, r, ps
        L[B_CS * BLOCK + j], L[(B_CS + 1) * BLOCK + j] = c, s


@njit(inline="always", **_OPTS)
def _zoh_row(L, j, c, v, r, ps, N, tv, tr):
    """Row c of x+ = A_d x + B_d N + G_d t_loss for lane j (rows B_ZOH, N_ZOH layout)."""
    z = B_ZOH * BLOCK + j
    return (
        L[z + (3 * c) * BLOCK] * v
        + L[z + (3 * c + 1) * BLOCK] * r
        + L[z + (3 * c + 2) * BLOCK] * ps
        + L[z + (9 + c) * BLOCK] * N
        + L[z + (12 + 2 * c) * BLOCK] * tv
        + L[z + (13 + 2 * c) * BLOCK] * tr
    )


@njit(inline="always", **_OPTS)
def _heading_exact_lanes(L, nl):
    """One step of the linear heading model (eq. 3 with Y_v|v| = N_r|r| = 0) for every
    lane, exactly: x+ = A_d x + B_d N + G_d t_loss, N and t_loss held over the step
    (rows B_ZOH: engine.exact_heading's matrix exponential)."""
    for j in range(nl):
        v, r, ps = L[B_X * BLOCK + j], L[(B_X + 1) * BLOCK + j], L[(B_X + 2) * BLOCK + j]
        N = L[B_FA * BLOCK + j]
        tv, tr = L[B_TL * BLOCK + j], L[(B_TL + 1) * BLOCK + j]
        v1 = _zoh_row(L, j, 0, v, r, ps, N, tv, tr)
        r1 = _zoh_row(L, j, 1, v, r, ps, N, tv, tr)
        p1 = _zoh_row(L, j, 2, v, r, ps, N, tv, tr)
        L[B_X * BLOCK + j], L[(B_X + 1) * BLOCK + j], L[(B_X + 2) * BLOCK + j] = v1, r1, p1
        L[B_M * BLOCK + j], L[(B_M + 1) * BLOCK + j], L[(B_M + 2) * BLOCK + j] = v1, r1, p1


@njit(inline="always", **_OPTS)
def _diving_lanes(L, nl, h, method):
    """One integration step of eq. (4) for every lane, no current (as :func:`_heading_lanes`)."""
    for j in range(nl):
        p = (
            L[B_P * BLOCK + j],
            L[(B_P + 1) * BLOCK + j],
            L[(B_P + 2) * BLOCK + j],
            L[(B_P + 3) * BLOCK + j],
            L[(B_P + 4) * BLOCK + j],
            L[(B_P + 5) * BLOCK + j],
            L[(B_P + 6) * BLOCK + j],
            L[(B_P + 7) * BLOCK + j],
            L[(B_P + 8) * BLOCK + j],
        )
        w, q, th, z = _interval_diving(
            L[B_X * BLOCK + j],
            L[(B_X + 1) * BLOCK + j],
            L[(B_X + 2) * BLOCK + j],
            L[(B_X + 3) * BLOCK + j],
            L[B_FA * BLOCK + j],
            p,
            L[B_TL * BLOCK + j],
            L[(B_TL + 1) * BLOCK + j],
            h,
            1,
            method,
        )
        (
            L[(B_X) * BLOCK + j],
            L[(B_X + 1) * BLOCK + j],
            L[(B_X + 2) * BLOCK + j],
            L[(B_X + 3) * BLOCK + j],
        ) = w, q, th, z
        (
            L[B_M * BLOCK + j],
            L[(B_M + 1) * BLOCK + j],
            L[(B_M + 2) * BLOCK + j],
            L[(B_M + 3) * BLOCK + j],
        ) = w, q, th, z


@njit(**_OPTS)
def _diving_rel_lanes(L, nl, h, method):
    """:func:`_diving_lanes` in a current (:func:`_interval_diving_rel`), to rows B_NEW."""
    for j in range(nl):
        p = (
            L[B_P * BLOCK + j],
            L[(B_P + 1) * BLOCK + j],
            L[(B_P + 2) * BLOCK + j],
            L[(B_P + 3) * BLOCK + j],
            L[(B_P + 4) * BLOCK + j],
            L[(B_P + 5) * BLOCK + j],
            L[(B_P + 6) * BLOCK + j],
            L[(B_P + 7) * BLOCK + j],
            L[(B_P + 8) * BLOCK + j],
        )
        w, q, th, z, c, s = _interval_diving_rel(
            L[B_X * BLOCK + j],
            L[(B_X + 1) * BLOCK + j],
            L[(B_X + 2) * BLOCK + j],
            L[(B_X + 3) * BLOCK + j],
            L[B_CS * BLOCK + j],
            L[(B_CS + 1) * BLOCK + j],
            L[B_CUR * BLOCK + j],
            L[(B_CUR + 1) * BLOCK + j],
            L[B_FA * BLOCK + j],
            p,
            L[B_TL * BLOCK + j],
            L[(B_TL + 1) * BLOCK + j],
            h,
            1,
            method,
        )
        (
            L[B_NEW * BLOCK + j],
            L[(B_NEW + 1) * BLOCK + j],
            L[(B_NEW + 2) * BLOCK + j],
            L[(B_NEW + 3) * BLOCK + j],
        ) = w, q, th, z
        L[B_CS * BLOCK + j], L[(B_CS + 1) * BLOCK + j] = c, s


@njit(inline="always", **_OPTS)
def _blend_row(L, nl, c):
    for j in range(nl):
        on = L[B_CON * BLOCK + j] != 0.0
        new, old = L[(B_NEW + c) * BLOCK + j], L[(B_X + c) * BLOCK + j]  # both: a select
        x = new if on else old
        L[(B_X + c) * BLOCK + j] = x
        L[(B_M + c) * BLOCK + j] = x


@njit(**_OPTS)
def _blend_lanes(L, nl, n):
    """In a current: the lanes whose current is on take the state of rows B_NEW (its n
    rows). A loop over the lanes per row, the row a constant in each: with the row a
    loop variable the compiler did not vectorise it (noise and current cost the heading
    kernel a third of its time)."""
    _blend_row(L, nl, 0)
    if n > 1:
        _blend_row(L, nl, 1)
        _blend_row(L, nl, 2)
    if n > 3:
        _blend_row(L, nl, 3)


@njit(inline="always", **_OPTS)
def _measure_row(L, nl, c):
    for j in range(nl):
        L[(B_M + c) * BLOCK + j] = L[(B_X + c) * BLOCK + j] + L[(B_NEW + c) * BLOCK + j]


@njit(**_OPTS)
def _measure_lanes(L, nl, n):
    """Sensor noise: the controller reads the state plus the noise filled into rows B_NEW
    (the subsystem's n states, a row at a time as :func:`_blend_lanes`)."""
    _measure_row(L, nl, 0)
    if n > 1:
        _measure_row(L, nl, 1)
        _measure_row(L, nl, 2)
    if n > 3:
        _measure_row(L, nl, 3)


@njit(inline="always", **_OPTS)
def _within(L, j, bound):
    """Whether lane j's state is finite and within ``bound`` (not (|x| <= bound) is also
    true for NaN)."""
    return (
        (abs(L[B_X * BLOCK + j]) <= bound)
        & (abs(L[(B_X + 1) * BLOCK + j]) <= bound)
        & (abs(L[(B_X + 2) * BLOCK + j]) <= bound)
        & (abs(L[(B_X + 3) * BLOCK + j]) <= bound)
    )


@njit(inline="always", **_OPTS)
def _count_stopped(L, nl, bound):
    """Running lanes that stop after this sample: their state left the bound in the last
    interval (diverged), or their running sum |e| passed their cut (pruned)."""
    nb = 0
    for j in range(nl):
        stop = (not _within(L, j, bound)) | (
            L[(B_ACC + ACC_SAE) * BLOCK + j] > L[B_CUT * BLOCK + j]
        )
        nb += 1 if stop & (L[B_ALIVE * BLOCK + j] != 0.0) else 0
    return nb


#: Lanes per SIMD instruction (AVX-512, float64; AVX2 takes half): a block's loops run
#: over a multiple of it. A loop narrower than the compiler's vector width runs in its
#: scalar remainder: a block of 4 candidates ran at a third of a block of 8's speed here.
SIMD = 8


@njit(inline="always", **_OPTS)
def _width(m):
    """The lanes a block's loops run over for ``m`` candidates: a multiple of
    :data:`SIMD`, so that they run in the vector loop."""
    return np.int64(max(SIMD, (m + SIMD - 1) // SIMD * SIMD))


@njit(**_OPTS)
def _compact(L, ids, m, nrows, alive):
    """Move the running lanes of a block to its front, their ``nrows`` rows and ids in
    order (row ``alive`` is 1.0 where a lane runs: B_ALIVE, V_ALIVE).

    Stopped lanes (diverged, pruned, or through their intervals) still cost their share of
    every vectorised loop; once half have stopped the loops are narrowed to the running
    ones. Returns their count and the new loop width (a multiple of :data:`SIMD`).
    """
    w = 0
    for j in range(m):
        if L[alive * BLOCK + j] != 0.0:
            if w != j:
                for r in range(nrows):
                    L[r * BLOCK + w] = L[r * BLOCK + j]
                ids[w] = ids[j]
            w += 1
    for j in range(w, m):  # the columns left behind: stopped copies
        L[alive * BLOCK + j] = 0.0
    return w, _width(w)


@njit(**_OPTS)
def _retire(L, ids, m, k, bound, acc, ust, J, status, nrun):
    """Stop the lanes :func:`_count_stopped` counted: DIVERGED or PRUNED, figures written
    as they stand after sample k. Returns how many stopped."""
    gone = 0
    for j in range(m):
        if L[B_ALIVE * BLOCK + j] == 0.0:
            continue
        if not _within(L, j, bound):
            status[ids[j]] = DIVERGED
        elif L[(B_ACC + ACC_SAE) * BLOCK + j] > L[B_CUT * BLOCK + j]:
            status[ids[j]] = PRUNED
        else:
            continue
        _write_lane(L, j, ids[j], k + 1, acc, ust, J, nrun)
        gone += 1
    return gone


@njit(**_OPTS)
def _start_lane(L, j, i, acc, ust, J, cut):
    """Start candidate i in lane j: the sums it carries in, its cut; the lane runs.
    (:func:`_write_lane` is the way back.)"""
    for c in range(N_ACC):
        L[(B_ACC + c) * BLOCK + j] = acc[i, 0, c]
    for t in range(J):
        for c in range(3):
            L[(B_ST + 3 * t + c) * BLOCK + j] = ust[i, t, c]
    L[B_CUT * BLOCK + j] = cut[i]
    L[B_ALIVE * BLOCK + j] = 1.0


@njit(**_OPTS)
def _end_sample(L, ids, m, nl, live, k, bound, acc, ust, J, status, nrun):
    """After sample k: stop the lanes that diverged or passed their cut (:func:`_retire`),
    and narrow the loops once half of the block has stopped (:func:`_compact`). Returns
    the block's lanes, the loop width and the running lanes."""
    if _count_stopped(L, nl, bound) > 0:
        live -= _retire(L, ids, m, k, bound, acc, ust, J, status, nrun)
        if live > 0 and 2 * live <= nl and nl > SIMD:
            m, nl = _compact(L, ids, m, N_BROWS, B_ALIVE)
    return m, nl, live


@njit(**_OPTS)
def _end_block(L, ids, m, K1, acc, ust, J, nrun):
    """The figures of the lanes that ran all K1 samples."""
    for j in range(m):
        if L[B_ALIVE * BLOCK + j] != 0.0:
            _write_lane(L, j, ids[j], K1, acc, ust, J, nrun)


@njit(**_OPTS)
def _write_lane(L, j, i, steps, acc, ust, J, nrun):
    """Write lane j's figures to candidate i and stop the lane."""
    for c in range(N_ACC):
        acc[i, 0, c] = L[(B_ACC + c) * BLOCK + j]
    for t in range(J):
        for c in range(3):
            ust[i, t, c] = L[(B_ST + 3 * t + c) * BLOCK + j]
    nrun[i] = steps
    L[B_ALIVE * BLOCK + j] = 0.0


@njit(**_OPTS)
def _smc_load(
    L,
    ids,
    m,
    zoh,
    diving,
    kgain,
    hvec,
    hbinv,
    eta,
    phi,
    kf,
    hf,
    le,
    veh,
    veh_idx,
    iv,
    thr,
    ref_idx,
    cur_on,
    dist_idx,
    rf,
    acc,
    ust,
    J,
    cut,
):
    """Rows of the block's candidates: their controller, coefficients, threshold, the
    sums they carry in; the angle starts at 0 (cos 1, sin 0)."""
    n = kgain.shape[1]
    for j in range(BLOCK):
        L[B_PHI * BLOCK + j] = 1.0  # lanes past the end compute finite nothing
        L[B_CS * BLOCK + j] = 1.0
    for j in range(m):
        i = ids[j]
        for c in range(n):
            L[(B_K + c) * BLOCK + j] = kgain[i, c]
            L[(B_H + c) * BLOCK + j] = hvec[i, c]
        L[B_HB * BLOCK + j] = hbinv[i]
        L[B_ETA * BLOCK + j] = eta[i]
        L[B_PHI * BLOCK + j] = phi[i]
        if kf.shape[0] > 0:
            L[B_KF * BLOCK + j] = kf[i]
            L[B_HF * BLOCK + j] = hf[i]
            L[B_LE * BLOCK + j] = le[i]
        if zoh.shape[0] > 0:  # the exact discrete model (heading, method EXACT)
            for c in range(N_ZOH):
                L[(B_ZOH + c) * BLOCK + j] = zoh[veh_idx[i], c]
        if diving is None:
            ph = _p_heading(veh, veh_idx[i], iv)
            for c in range(8):
                L[(B_P + c) * BLOCK + j] = ph[c]
        else:
            pd = _p_diving(veh, veh_idx[i], iv)
            for c in range(9):
                L[(B_P + c) * BLOCK + j] = pd[c]
        L[B_THR * BLOCK + j] = thr[ref_idx[i], 0]
        if rf & RT_CURRENT:
            L[B_CON * BLOCK + j] = 1.0 if cur_on[dist_idx[i]] else 0.0
        _start_lane(L, j, i, acc, ust, J, cut)


@njit(**_OPTS)
def _smc_record(L, ids, m, k, n, rec, rt, rf):
    """Trajectories of the block's candidates below rec.shape[0] (ids increase)."""
    for j in range(m):
        i = ids[j]
        if i >= rec.shape[0]:
            break
        if L[B_ALIVE * BLOCK + j] == 0.0:
            continue
        for c in range(n):
            rec[i, k, c] = L[(B_X + c) * BLOCK + j]
        rec[i, k, n] = L[B_F * BLOCK + j]
        if rec.shape[2] > n + 1:
            fap = L[B_FA * BLOCK + j]
            rec[i, k, n + 1] = fap
            for t in range(int(rt[RT_NT])):
                rec[i, k, n + 2 + t] = (
                    L[(B_FQ + t) * BLOCK + j] if rf & RT_DEADBAND else rt[RT_A + t] * fap
                )


@njit(nogil=True, **_OPTS)
def smc_kernel(
    # the blocks to run (run_blocks)
    todo,
    starts,
    first,
    stride,
    diving,
    # SMC
    kgain,
    hvec,
    hbinv,
    eta,
    phi,
    # LagModel
    kf,
    hf,
    le,
    # Plant
    veh,
    veh_idx,
    # Desired
    ref,
    ref_idx,
    thr,
    # Conditions
    dist,
    cur,
    cur_on,
    noise,
    dist_idx,
    rt,
    rf,
    groups,
    Tm,
    Ta,
    real,
    # Integration
    dt,
    nsub,
    method,
    bound,
    zoh,
    # Outputs
    rec,
    acc,
    ust,
    xend,
    status,
    nrun,
    cut,
):
    """Sliding-mode loop of the heading (``diving`` None) or diving (``diving`` True) subsystem.

    Parameters: the blocks to run (``todo``, ``starts`` of :func:`_blocks`; blocks
    ``first``, ``first + stride``, ...: :func:`run_blocks`), ``diving``, then the fields
    of :class:`SMC`, :class:`LagModel` (empty
    arrays: the paper's design), :class:`Plant`, :class:`Desired` (``ref[r, k]`` holds
    ``x_d`` (n values) then ``xdot_d`` (n values), and with a lag model F_d and its
    derivative), :class:`Conditions` (``groups``, ``Tm``, ``Ta`` unused),
    ``real`` (see RT_LIMITS), :class:`Integration`, :class:`Outputs`
    (records: the n states, the force, and with real thrusters the force
    applied, f1..f5; ``xend`` unused). ``diving`` is a type switch like ``real``:
    each model is its own compiled version.

    Candidates run in blocks of :data:`BLOCK`, a sample at a time for all the block's
    lanes (module docstring); :func:`run_blocks` deals the blocks to threads. One
    function from the blocks to the samples: a block function of its own was compiled
    again into its caller (about 1.5 s of a cold start).

    Realistic features (``rf``): the controller reads the states plus
    ``noise[di, k]`` (one column per subsystem state), its force goes through the
    thrusters (:func:`_thrust_lanes`, per-thruster statistics in ``ust[:, t]``),
    and the damping acts on the velocity relative to the current (runs whose
    current row ``cur_on[di]`` is all zero keep the still-water model).
    """
    iv = _inverses(veh)
    if real is None:
        rf = 0
    K1 = ref.shape[1]
    n = kgain.shape[1]
    h = dt / nsub
    J = 1 if real is None else ust.shape[1]
    stats = real is None or not (rf & RT_THRUST)  # ideal thrusters: statistics of the force
    aware = kf.shape[0] > 0  # the lag-aware design: ref holds F_d, F_d's derivative last
    flo, fhi = -np.inf, np.inf
    if real is not None and rf & RT_LIMITS:
        flo, fhi = rt[RT_FLO], rt[RT_FHI]
    for b in range(first, starts.shape[0] - 1, stride):
        L = np.zeros(N_BROWS * BLOCK)
        ids, m = _block_of(todo, starts, b)
        _smc_load(
            L,
            ids,
            m,
            zoh,
            diving,
            kgain,
            hvec,
            hbinv,
            eta,
            phi,
            kf,
            hf,
            le,
            veh,
            veh_idx,
            iv,
            thr,
            ref_idx,
            cur_on,
            dist_idx,
            rf,
            acc,
            ust,
            J,
            cut,
        )
        rsame, r0 = _uniform(ref_idx, ids, m)
        dsame, d0 = _uniform(dist_idx, ids, m)
        on = 0.0
        for j in range(m):
            on += L[B_CON * BLOCK + j]
        cur_here = (rf & RT_CURRENT) != 0 and on > 0.0
        mixed = not cur_here or on < m  # some lane in still water
        live = m
        nl = _width(m)  # the lanes the loops run over (narrowed as candidates stop)
        for k in range(K1):
            if diving is None:
                _fill(L, nl, B_XD, ref, ref_idx, ids, m, k, _COLS3, rsame, r0)
                _fill(L, nl, B_XDD, ref, ref_idx, ids, m, k, _COLS3D, rsame, r0)
            else:
                _fill(L, nl, B_XD, ref, ref_idx, ids, m, k, _COLS4, rsame, r0)
                _fill(L, nl, B_XDD, ref, ref_idx, ids, m, k, _COLS4D, rsame, r0)
            if aware:
                if diving is None:
                    _fill(L, nl, B_FD, ref, ref_idx, ids, m, k, _COLS67, rsame, r0)
                else:
                    _fill(L, nl, B_FD, ref, ref_idx, ids, m, k, _COLS89, rsame, r0)
            if real is not None and rf & RT_NOISE:
                if diving is None:
                    _fill(L, nl, B_NEW, noise, dist_idx, ids, m, k, _COLS3, dsame, d0)
                else:
                    _fill(L, nl, B_NEW, noise, dist_idx, ids, m, k, _COLS4, dsame, d0)
                _measure_lanes(L, nl, n)
            # the statistics flag as a constant at each call: each inlined loop is branch-free
            # (a flag known only at run time kept the loop from vectorising)
            if real is None or stats:
                if diving is None:
                    _heading_control(L, nl, k, True)
                else:
                    _diving_control(L, nl, k, True)
            elif diving is None:
                _heading_control(L, nl, k, False)
            else:
                _diving_control(L, nl, k, False)
            if aware:
                _lag_model_lanes(L, nl, flo, fhi)
            if real is not None and rf & RT_THRUST:
                _thrust_lanes(L, nl, rt, rf, k)
            if ids[0] < rec.shape[0]:
                _smc_record(L, ids, m, k, n, rec, rt, rf)
            if k == K1 - 1:
                break
            _fill(L, nl, B_TL, dist, dist_idx, ids, m, k, _COLS2, dsame, d0)
            if real is not None and cur_here:  # the current's components along the subsystem
                if diving is None:
                    _fill(L, nl, B_CUR, cur, dist_idx, ids, m, k, _COLS2, dsame, d0)
                else:
                    _fill(L, nl, B_CUR, cur, dist_idx, ids, m, k, _COLS02, dsame, d0)
            for _ in range(nsub):
                if real is not None and cur_here:  # the relative-velocity model to rows B_NEW
                    if diving is None:
                        _heading_rel_lanes(L, nl, h, method)
                    else:
                        _diving_rel_lanes(L, nl, h, method)
                if real is None or mixed:
                    if diving is not None:
                        _diving_lanes(L, nl, h, method)
                    elif method == EXACT:
                        _heading_exact_lanes(L, nl)
                    else:
                        _heading_lanes(L, nl, h, method)
                if real is not None and cur_here:
                    _blend_lanes(L, nl, n)
            m, nl, live = _end_sample(L, ids, m, nl, live, k, bound, acc, ust, J, status, nrun)
            if live == 0:
                break
        _end_block(L, ids, m, K1, acc, ust, J, nrun)


# Rows of the surge kernel's lanes, where they differ from the sliding-mode ones: the
# gains, the integral of the error and the coefficients (m - X_udot, X_u, X_u|u|), the
# anti-windup's gain and kind, and the sample's error (the integral is updated after the
# thrusters, which the anti-windup reads).
S_KP, S_KI, S_INT, S_P = B_K, B_K + 1, B_H, B_P
S_KT, S_AW, S_E = B_K + 2, B_K + 3, B_H + 1
#: Anti-windup kinds of the PI (:class:`PI`'s ``aw``).
AW_NONE, AW_DEMANDED, AW_DELIVERED, AW_CONDITIONAL = 0, 1, 2, 3


@njit(inline="always", **_OPTS)
def _surge_lanes(L, nl, h, method):
    """One integration step of eq. (2) for every lane, on u relative to the current's V_N
    (row B_CUR, zero in still water: u - 0.0 is u)."""
    for j in range(nl):
        p = (L[S_P * BLOCK + j], L[(S_P + 1) * BLOCK + j], L[(S_P + 2) * BLOCK + j])
        u = L[B_X * BLOCK + j]
        uc = L[B_CUR * BLOCK + j]
        tl = L[B_TL * BLOCK + j]
        X = L[B_FA * BLOCK + j]
        if method == EULER:
            u = u + h * rhs_surge(u - uc, X, p, tl)
        else:
            a1 = rhs_surge(u - uc, X, p, tl)
            a2 = rhs_surge(u + 0.5 * h * a1 - uc, X, p, tl)
            a3 = rhs_surge(u + 0.5 * h * a2 - uc, X, p, tl)
            a4 = rhs_surge(u + h * a3 - uc, X, p, tl)
            u = u + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        L[B_X * BLOCK + j] = u
        L[B_M * BLOCK + j] = u


@njit(inline="always", **_OPTS)
def _surge_control(L, nl, k, dt, stats):
    """Eq. (5) for every lane: X_k = K_p e_k + K_i I_k, e_k = u_d - u_m on the measured
    u_m (the integral's update, :func:`_surge_integrate`, follows the thrusters); tracking
    sums of the true u; the force's statistics with ``stats`` (ideal thrusters)."""
    for j in range(nl):
        ud = L[B_XD * BLOCK + j]
        e = ud - L[B_M * BLOCK + j]
        integ = L[S_INT * BLOCK + j]
        X = L[S_KP * BLOCK + j] * e + L[S_KI * BLOCK + j] * integ
        L[S_E * BLOCK + j] = e
        L[B_F * BLOCK + j] = X
        L[B_FA * BLOCK + j] = X
        _track_lane(L, B_ACC, B_THR, j, ud, L[B_X * BLOCK + j])
        if stats:
            _stat_lane(L, B_ST, j, X, L[B_FQ * BLOCK + j], k)
            L[B_FQ * BLOCK + j] = X


# Its own flags, without contraction, and not inlined: with 'contract' the code numba runs
# right after compiling and the code it loads from its cache fused this update differently,
# and the back-calculation anti-windup's figures differed between a first run and later ones.
@njit(cache=True, fastmath={"nsz"}, error_model="numpy")
def _surge_integrate(L, nl, dt, rt, rf):
    """The PI's integral for every lane: I_{k+1} = I_k + dt (c e_k + K_t (X_s - X_k)).

    Eq. (5) is K_t = 0, c = 1. Back-calculation feeds the force the thrusters cut back
    into the integral: X_s is X clipped to the force's limits (AW_DEMANDED) or the force
    the lagged thrusters applied (AW_DELIVERED). Conditional integration (AW_CONDITIONAL)
    sets c = 0 while the limits cut X and e pushes it further (e X > 0). Selects, no
    branches on the lane: with ideal thrusters X_s = X and every kind is eq. (5).
    """
    flo, fhi = rt[RT_FLO], rt[RT_FHI]
    lim = rf & RT_LIMITS
    for j in range(nl):
        e = L[S_E * BLOCK + j]
        X = L[B_F * BLOCK + j]
        Xc = min(max(X, flo), fhi) if lim else X
        aw = L[S_AW * BLOCK + j]
        Xs = L[B_FA * BLOCK + j] if aw == AW_DELIVERED else Xc
        hold = 1.0 if (aw == AW_CONDITIONAL and Xc != X and e * X > 0.0) else 0.0
        L[S_INT * BLOCK + j] += dt * (e * (1.0 - hold) + L[S_KT * BLOCK + j] * (Xs - X))


@njit(**_OPTS)
def _surge_load(L, ids, m, kp, ki, kt, aw, veh, veh_idx, thr, ref_idx, acc, ust, J, cut):
    """Rows of the block's surge candidates (as :func:`_smc_load`)."""
    for j in range(BLOCK):
        L[(S_P + M_U) * BLOCK + j] = 1.0  # lanes past the end compute finite nothing
    for j in range(m):
        i = ids[j]
        L[S_KP * BLOCK + j] = kp[i]
        L[S_KI * BLOCK + j] = ki[i]
        L[S_KT * BLOCK + j] = kt[i]
        L[S_AW * BLOCK + j] = aw[i]
        vi = veh_idx[i]
        for c in range(3):  # m_u, X_u, X_uu: the first three of P_NAMES
            L[(S_P + c) * BLOCK + j] = veh[vi, c]
        L[B_THR * BLOCK + j] = thr[ref_idx[i], 0]
        _start_lane(L, j, i, acc, ust, J, cut)


@njit(**_OPTS)
def _surge_record(L, ids, m, k, rec, rt, rf):
    """Trajectories of the block's candidates below rec.shape[0]: u, X, and with real
    thrusters X applied and f1..f5."""
    for j in range(m):
        i = ids[j]
        if i >= rec.shape[0]:
            break
        if L[B_ALIVE * BLOCK + j] == 0.0:
            continue
        rec[i, k, 0] = L[B_X * BLOCK + j]
        rec[i, k, 1] = L[B_F * BLOCK + j]
        if rec.shape[2] > 2:
            xa = L[B_FA * BLOCK + j]
            rec[i, k, 2] = xa
            for t in range(int(rt[RT_NT])):
                rec[i, k, 3 + t] = (
                    L[(B_FQ + t) * BLOCK + j] if rf & RT_DEADBAND else rt[RT_A + t] * xa
                )


@njit(nogil=True, **_OPTS)
def surge_kernel(
    # the blocks to run (run_blocks)
    todo,
    starts,
    first,
    stride,
    # PI
    kp,
    ki,
    kt,
    aw,
    # Plant
    veh,
    veh_idx,
    # Desired
    ref,
    ref_idx,
    thr,
    # Conditions
    dist,
    cur,
    cur_on,
    noise,
    dist_idx,
    rt,
    rf,
    groups,
    Tm,
    Ta,
    real,
    # Integration
    dt,
    nsub,
    method,
    bound,
    zoh,
    # Outputs
    rec,
    acc,
    ust,
    xend,
    status,
    nrun,
    cut,
):
    """PI surge loop, eqs. (2), (5): X_k = K_p e_k + K_i I_k, I_{k+1} = I_k + e_k dt (with
    an anti-windup per candidate, :func:`_surge_integrate`).

    Parameters: the blocks to run (as :func:`smc_kernel`), the fields of
    :class:`SurgePI`, :class:`Plant`, :class:`Desired`
    (u_d), :class:`Conditions` (T_loss: column 0 read; ``cur_on``, ``groups``,
    ``Tm``, ``Ta`` unused), ``real`` (see RT_LIMITS), :class:`Integration`,
    :class:`Outputs` (records: u, X, and with real thrusters X applied,
    f1..f5; ``xend`` unused). Candidates run in blocks as in :func:`smc_kernel`.

    Realistic features (``rf``): the PI reads ``u + noise[di, k, 0]``;
    X goes through the thrusters (:func:`_thrust_lanes`); damping acts on
    ``u - V_N`` (the subsystem keeps psi = theta = 0).
    """
    if real is None:
        rf = 0
    K1 = ref.shape[1]
    h = dt / nsub
    J = 1 if real is None else ust.shape[1]
    stats = real is None or not (rf & RT_THRUST)
    for b in range(first, starts.shape[0] - 1, stride):
        L = np.zeros(N_BROWS * BLOCK)
        ids, m = _block_of(todo, starts, b)
        _surge_load(L, ids, m, kp, ki, kt, aw, veh, veh_idx, thr, ref_idx, acc, ust, J, cut)
        rsame, r0 = _uniform(ref_idx, ids, m)
        dsame, d0 = _uniform(dist_idx, ids, m)
        live = m
        nl = _width(m)  # the lanes the loops run over (narrowed as candidates stop)
        for k in range(K1):
            _fill(L, nl, B_XD, ref, ref_idx, ids, m, k, _COLS1, rsame, r0)
            if real is not None and rf & RT_NOISE:
                _fill(L, nl, B_NEW, noise, dist_idx, ids, m, k, _COLS1, dsame, d0)
                _measure_lanes(L, nl, 1)
            if real is None or stats:
                _surge_control(L, nl, k, dt, True)
            else:
                _surge_control(L, nl, k, dt, False)
            if real is not None and rf & RT_THRUST:
                _thrust_lanes(L, nl, rt, rf, k)
            _surge_integrate(L, nl, dt, rt, rf)
            if ids[0] < rec.shape[0]:
                _surge_record(L, ids, m, k, rec, rt, rf)
            if k == K1 - 1:
                break
            _fill(L, nl, B_TL, dist, dist_idx, ids, m, k, _COLS1, dsame, d0)
            if real is not None and rf & RT_CURRENT:
                _fill(L, nl, B_CUR, cur, dist_idx, ids, m, k, _COLS1, dsame, d0)
            for _ in range(nsub):
                _surge_lanes(L, nl, h, method)
            m, nl, live = _end_sample(L, ids, m, nl, live, k, bound, acc, ust, J, status, nrun)
            if live == 0:
                break
        _end_block(L, ids, m, K1, acc, ust, J, nrun)


# ------------------------------------------------------------------ threads
# The block kernels run on Python threads (they release the GIL), not in a numba parallel
# region: a prange over blocks compiled the whole block again into numba's parallel
# function, about 3 s of a cold start, for no speed the threads do not give as well.
#
# They are threads of ``_thread``, started for each call, each with a lock of its own that
# it releases when it ends; the calling thread waits on those locks and holds nothing else
# a kernel's thread needs. Ctrl-C raises KeyboardInterrupt wherever the calling thread
# runs Python code, and raised inside a ``Condition.__enter__`` (in a pool's
# ``Future.result``, its idle semaphore) just after the lock was taken, it leaves that lock
# held: the pool's thread then blocks on it for ever, and so does the interpreter's exit,
# which joins the pool's threads. An interrupted call's threads run on to the end of their
# blocks; :func:`_wait_for_kernels` waits for them before the interpreter is torn down (a
# kernel still running then would run in code being freed).


class _Worker:
    """One kernel thread: its lock (held until it ends), whether it has begun and ended,
    and what it raised."""

    __slots__ = ("lock", "began", "ended", "error")

    def __init__(self):
        self.lock = _thread.allocate_lock()
        self.lock.acquire()
        self.began = self.ended = False
        self.error = None


#: The kernel threads not yet seen to end by the call that started them.
_WORKERS: set = set()


def _work(worker: _Worker, kernel, args) -> None:
    worker.began = True
    try:
        kernel(*args)
    except BaseException as exc:  # the caller raises it, as a pool's future would
        worker.error = exc
    finally:
        worker.ended = True
        worker.lock.release()


def _on_threads(kernel, todo, plan, threads: int, args) -> None:
    """Thread t of ``threads`` runs ``kernel(todo, plan, t, threads, *args)``; returns when
    all have ended, raising what one raised."""
    workers = []
    for t in range(threads):
        w = _Worker()
        _WORKERS.add(w)  # before the start: an interrupt may come between the two
        _thread.start_new_thread(_work, (w, kernel, (todo, plan, t, threads, *args)))
        workers.append(w)
    for w in workers:
        w.lock.acquire()  # a signal stops the wait, not the thread
        _WORKERS.discard(w)
    for w in workers:
        if w.error is not None:
            raise w.error


@atexit.register
def _wait_for_kernels() -> None:
    """At exit, wait for the threads of interrupted calls to end their blocks. A thread
    not yet begun a second after the exit began was never started (the interrupt came
    between its record and its start)."""
    t0 = time.monotonic()
    for w in list(_WORKERS):
        while not w.ended and (w.began or time.monotonic() - t0 < 1.0):
            time.sleep(0.002)
    _WORKERS.clear()


def _forget_workers() -> None:
    _WORKERS.clear()  # a forked child has the records but not the threads


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_workers)


@contextlib.contextmanager
def _collector_paused():
    """Python's cyclic garbage collector off for the duration (and back on after, if it was).

    A kernel's first call compiles it, and numba's compiler makes a great many short-lived
    objects: in a process that has imported matplotlib and rich (the CLI), the collector's
    passes over their objects made the first heading call 15 % slower (6.3 s against
    5.3 s). A kernel itself makes no Python objects.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def run_blocks(kernel, args, threads: int) -> None:
    """Run a kernel (:func:`smc_kernel`, :func:`surge_kernel`, :func:`vehicle_kernel`) on
    ``threads`` threads.

    ``args`` are the kernel's arguments after its first four. The candidates to run and
    their blocks (:func:`_blocks`) are found once, before any thread changes a status;
    thread t runs blocks t, t + threads, ... (neighbouring blocks tend to cost alike:
    candidates that diverge early sit together in a grid). Each block writes its own
    candidates' outputs only, so the figures do not depend on the threads or their order.
    """
    names = kernel.py_func.__code__.co_varnames[4 : kernel.py_func.__code__.co_argcount]
    at = dict(zip(names, args))
    size = BLOCK
    if threads > 1:  # a small batch in smaller blocks, so that every thread has some
        n = int(np.count_nonzero(np.asarray(at["status"]) == OK))
        per = -(-n // threads)  # ceil(n / threads), then up to a multiple of SIMD
        size = min(BLOCK, max(SIMD, -(-per // SIMD) * SIMD))
    todo, plan = _blocks(at["status"], at["ref_idx"], at["dist_idx"], size)
    nblocks = plan.shape[0] - 1
    threads = max(1, min(threads, nblocks))
    with _collector_paused():
        if threads == 1:
            kernel(todo, plan, 0, 1, *args)
            return
        _on_threads(kernel, todo, plan, threads, args)


def _cached(kernels, realistic: bool) -> bool:
    """Whether numba's on-disk cache holds, for this code and this CPU, at least ``n``
    versions of each ``(kernel, n)`` of ``kernels`` whose ``real`` is not None (realistic)
    or is None (ideal). Reads numba's cache index (a private interface): on any
    surprise, False."""
    try:
        for kernel, versions in kernels:
            code = kernel.py_func.__code__
            at = code.co_varnames[: code.co_argcount].index("real")
            index = kernel._cache._cache_file._load_index()
            if sum(1 for key in index if (str(key[0][at]) != "none") == realistic) < versions:
                return False
        return True
    except Exception:  # another numba, caching disabled: compile beside the run
        return False


def realistic_cached() -> bool:
    """Whether the realistic versions of the sliding-mode (heading and diving) and surge
    kernels are in numba's cache (:func:`_cached`)."""
    return _cached(((smc_kernel, 2), (surge_kernel, 1)), True)


def vehicle_cached() -> bool:
    """Whether the ideal version of :func:`vehicle_kernel` (the combined vehicle and the
    open loop) is in numba's cache (:func:`_cached`)."""
    return _cached(((vehicle_kernel, 1),), False)


# ---------------------------------------------------------------- the combined vehicle
# Rows of the combined vehicle's block array (``L[row * BLOCK + j]``, as the subsystems'):
V_X = 0  # the 6-DOF state x = (x_n, y_n, z_n, phi, theta, psi, u, v, w, p, q, r)
V_XT = 12  # an RK4 stage's state
V_DX = 24  # the model's rates at it (_rhs_lanes)
V_SUM = 36  # RK4's weighted sum of the stage rates
V_NZ = 48  # sensor noise at the sample (12, the state's order)
V_TAU = 60  # the generalised force applied (X, Y, Z, K, M, N)
V_TL = 66  # T_loss accelerations at the sample (6)
V_CUR = 72  # the current at the sample, NED (3)
V_REF = 75  # the reference at the sample (N_CREF: the CR_* layout; open loop: tau)
V_P = V_REF + N_CREF  # the vehicle row's coefficients, P_NAMES up to Wzb (23)
V_IV = V_P + 23  # 1 / effective mass or inertia (6)
V_KP, V_KI, V_INT = V_IV + 6, V_IV + 7, V_IV + 8  # eq. (5)'s gains and the integral of e
V_KH, V_HH = V_INT + 1, V_INT + 4  # heading: k, h (3 each), then 1 / (h^T b), eta, phi
V_HBH, V_ETAH, V_PHIH = V_INT + 7, V_INT + 8, V_INT + 9
V_KD, V_HD = V_PHIH + 1, V_PHIH + 5  # diving: k, h (4 each), then 1 / (h^T b), eta, phi
V_HBD, V_ETAD, V_PHID = V_PHIH + 9, V_PHIH + 10, V_PHIH + 11
V_THR = V_PHID + 1  # eq. (10)'s thresholds of the three channels
V_DEM = V_THR + 3  # the demand tau_c's X, Z, N
V_ACC = V_DEM + 3  # the tracking sums of channel c at V_ACC + N_ACC c
V_F = V_ACC + 3 * N_ACC  # thrust of thruster t (a row each, MAX_THRUSTERS)
V_FP = V_F + _MT  # its thrust at the previous sample
V_LAG = V_FP + _MT  # its lag state
V_ST = V_LAG + _MT  # its statistics (3 rows each)
V_ALIVE = V_ST + 3 * _MT  # 1.0 while the candidate runs
V_K0, V_NK = V_ALIVE + 1, V_ALIVE + 2  # its first sample, the intervals it runs (exact)
N_VROWS = V_NK + 1


@njit(inline="always", **_OPTS)
def _vehicle_row(L, j, veh, vi, iv):
    """Lane j's rows of vehicle row ``vi``: its coefficients and inverse masses."""
    for c in range(23):
        L[(V_P + c) * BLOCK + j] = veh[vi, c]
    for c in range(6):
        L[(V_IV + c) * BLOCK + j] = iv[vi, c]


@njit(**_OPTS)
def _rhs_lanes(L, nl, real, cur):
    """The 6-DOF model for every lane: eq. (1) in full, eqs. (2)-(4) plus roll.

    The rates at the stage state (rows V_XT, in the state order of V_X) go to rows
    V_DX, under the force in V_TAU and the T_loss accelerations in V_TL. With
    ``cur`` the damping and coupling terms act on ``nu_r = nu - R^T v_c`` (v_c in
    V_CUR, NED); the kinematics keep ``nu``. Branch-free (:func:`_sincos`), so the
    loop vectorises; its reduction stays exact while |phi|, |psi| < 1.6e6 rad, far
    beyond anything but a candidate spinning out of control.
    """
    for j in range(nl):
        o = V_XT * BLOCK + j
        ph, th, ps = L[o + 3 * BLOCK], L[o + 4 * BLOCK], L[o + 5 * BLOCK]
        u, v, w = L[o + 6 * BLOCK], L[o + 7 * BLOCK], L[o + 8 * BLOCK]
        pr, q, r = L[o + 9 * BLOCK], L[o + 10 * BLOCK], L[o + 11 * BLOCK]
        sph, cph = _sincos(ph)
        sth, cth = _sincos(th)
        sps, cps = _sincos(ps)
        icth = 1.0 / cth
        tth = sth * icth
        d = V_DX * BLOCK + j
        L[d] = (
            u * cps * cth + v * (cps * sth * sph - sps * cph) + w * (sps * sph + cps * cph * sth)
        )
        L[d + BLOCK] = (
            u * sps * cth + v * (cps * cph + sph * sth * sps) + w * (sth * sps * cph - cps * sph)
        )
        L[d + 2 * BLOCK] = -u * sth + v * cth * sph + w * cth * cph
        L[d + 3 * BLOCK] = pr + q * sph * tth + r * cph * tth
        L[d + 4 * BLOCK] = q * cph - r * sph
        L[d + 5 * BLOCK] = (q * sph + r * cph) * icth
        if real is not None and cur:  # nu_r = nu - R^T v_c (R^T's rows: the rotation's columns)
            VN = L[V_CUR * BLOCK + j]
            VE = L[(V_CUR + 1) * BLOCK + j]
            VD = L[(V_CUR + 2) * BLOCK + j]
            u = u - (cps * cth * VN + sps * cth * VE - sth * VD)
            v = v - (
                (cps * sth * sph - sps * cph) * VN
                + (cps * cph + sph * sth * sps) * VE
                + cth * sph * VD
            )
            w = w - (
                (sps * sph + cps * cph * sth) * VN
                + (sth * sps * cph - cps * sph) * VE
                + cth * cph * VD
            )
        p = V_P * BLOCK + j
        t = V_TAU * BLOCK + j
        a = V_TL * BLOCK + j
        i = V_IV * BLOCK + j
        L[d + 6 * BLOCK] = ((L[p + X_U * BLOCK] + L[p + X_UU * BLOCK] * abs(u)) * u + L[t]) * L[
            i
        ] + L[a]
        L[d + 7 * BLOCK] = (
            (L[p + Y_V * BLOCK] + L[p + Y_VV * BLOCK] * abs(v)) * v
            + L[p + Y_R * BLOCK] * r
            + L[t + BLOCK]
        ) * L[i + BLOCK] + L[a + BLOCK]
        L[d + 8 * BLOCK] = (
            (L[p + Z_W * BLOCK] + L[p + Z_WW * BLOCK] * abs(w)) * w
            + L[p + Z_Q * BLOCK] * q
            + L[t + 2 * BLOCK]
        ) * L[i + 2 * BLOCK] + L[a + 2 * BLOCK]
        L[d + 9 * BLOCK] = (
            (L[p + K_P * BLOCK] + L[p + K_PP * BLOCK] * abs(pr)) * pr
            + L[p + WZB * BLOCK] * sph
            + L[t + 3 * BLOCK]
        ) * L[i + 3 * BLOCK] + L[a + 3 * BLOCK]
        L[d + 10 * BLOCK] = (
            (L[p + M_Q * BLOCK] + L[p + M_QQ * BLOCK] * abs(q)) * q
            + L[p + M_WW * BLOCK] * w
            + L[p + WZB * BLOCK] * sth
            + L[t + 4 * BLOCK]
        ) * L[i + 4 * BLOCK] + L[a + 4 * BLOCK]
        L[d + 11 * BLOCK] = (
            (L[p + N_R * BLOCK] + L[p + N_RR * BLOCK] * abs(r)) * r
            + L[p + N_V * BLOCK] * v
            + L[t + 5 * BLOCK]
        ) * L[i + 5 * BLOCK] + L[a + 5 * BLOCK]


@njit(**_OPTS)
def rates_kernel(x, tau, veh, vidx, dist, out):
    """The 6-DOF rates :func:`_rhs_lanes` gives at logged states: ``out[c, k]`` for the
    states ``x[k]`` and forces ``tau[k]`` with vehicle row ``vidx[c]`` and T_loss row
    ``dist[c, 0]`` (the vehicle's constant forces). The equation error of identification
    reads it: the model's own right-hand side, not a second copy of it."""
    iv = _inverses(veh)
    L = np.zeros(N_VROWS * BLOCK)
    K = x.shape[0]
    for c in range(vidx.shape[0]):
        for k0 in range(0, K, BLOCK):
            nl = min(BLOCK, K - k0)
            for j in range(nl):
                for r in range(12):
                    L[(V_XT + r) * BLOCK + j] = x[k0 + j, r]
                for r in range(6):
                    L[(V_TAU + r) * BLOCK + j] = tau[k0 + j, r]
                    L[(V_TL + r) * BLOCK + j] = dist[c, 0, r]
                _vehicle_row(L, j, veh, vidx[c], iv)
            _rhs_lanes(L, nl, None, False)
            for j in range(nl):
                for r in range(12):
                    out[c, k0 + j, r] = L[(V_DX + r) * BLOCK + j]


@njit(**_OPTS)
def _rk4_lanes(L, nl, h, nsub, method, real, cur):
    """Integrate every lane of the 6-DOF model over one sample interval (tau held).

    RK4 as a loop over its four stages around one copy of the model (:func:`_rhs_lanes`);
    each stage's update is a loop over the lanes per state row.
    """
    for _ in range(nsub):
        for r in range(12):
            for j in range(nl):
                L[(V_XT + r) * BLOCK + j] = L[(V_X + r) * BLOCK + j]
        for s in range(4):
            _rhs_lanes(L, nl, real, cur)
            if method == EULER:
                for r in range(12):
                    for j in range(nl):
                        L[(V_X + r) * BLOCK + j] += h * L[(V_DX + r) * BLOCK + j]
                break
            w = 2.0 if s == 1 or s == 2 else 1.0
            c = h if s == 2 else 0.5 * h
            for r in range(12):
                for j in range(nl):
                    dx = L[(V_DX + r) * BLOCK + j]
                    sm = dx if s == 0 else L[(V_SUM + r) * BLOCK + j] + w * dx
                    L[(V_SUM + r) * BLOCK + j] = sm
                    L[(V_XT + r) * BLOCK + j] = L[(V_X + r) * BLOCK + j] + c * dx
            if s == 3:
                for r in range(12):
                    for j in range(nl):
                        L[(V_X + r) * BLOCK + j] += h / 6.0 * L[(V_SUM + r) * BLOCK + j]


#: The tracked channels' desired and true values: u, psi, z_n (reference and state columns).
_TRACKED_REF = (CR_U, CR_H + 2, CR_D + 3)
_TRACKED_X = (6, 5, 2)


@njit(**_OPTS)
def _vehicle_control(L, nl, dt, real, noisy):
    """Fig. 1's three controllers for every lane: eq. (5)'s PI on u, eq. (7) on (v, r, psi),
    eq. (8) on (w, q, theta, z_n), on the measured states (the state plus the noise rows
    with ``noisy``); the demand tau_c's X, Z, N to rows V_DEM, the tracking sums of the
    three channels (true states: u, psi, z_n)."""
    for j in range(nl):
        x = V_X * BLOCK + j
        m2, m4, m5, m6 = L[x + 2 * BLOCK], L[x + 4 * BLOCK], L[x + 5 * BLOCK], L[x + 6 * BLOCK]
        m7, m8, m10, m11 = L[x + 7 * BLOCK], L[x + 8 * BLOCK], L[x + 10 * BLOCK], L[x + 11 * BLOCK]
        if real is not None and noisy:
            z = V_NZ * BLOCK + j
            m2 += L[z + 2 * BLOCK]
            m4 += L[z + 4 * BLOCK]
            m5 += L[z + 5 * BLOCK]
            m6 += L[z + 6 * BLOCK]
            m7 += L[z + 7 * BLOCK]
            m8 += L[z + 8 * BLOCK]
            m10 += L[z + 10 * BLOCK]
            m11 += L[z + 11 * BLOCK]
        g = V_REF * BLOCK + j
        hh = V_HH * BLOCK + j
        hd = V_HD * BLOCK + j
        sh = (
            L[hh] * (m7 - L[g + CR_H * BLOCK])
            + L[hh + BLOCK] * (m11 - L[g + (CR_H + 1) * BLOCK])
            + L[hh + 2 * BLOCK] * (m5 - L[g + (CR_H + 2) * BLOCK])
        )
        sd = (
            L[hd] * (m8 - L[g + CR_D * BLOCK])
            + L[hd + BLOCK] * (m10 - L[g + (CR_D + 1) * BLOCK])
            + L[hd + 2 * BLOCK] * (m4 - L[g + (CR_D + 2) * BLOCK])
            + L[hd + 3 * BLOCK] * (m2 - L[g + (CR_D + 3) * BLOCK])
        )
        swh = tanh(sh / L[V_PHIH * BLOCK + j])
        swd = tanh(sd / L[V_PHID * BLOCK + j])
        e = L[g + CR_U * BLOCK] - m6
        X = L[V_KP * BLOCK + j] * e + L[V_KI * BLOCK + j] * L[V_INT * BLOCK + j]
        L[V_INT * BLOCK + j] += e * dt
        kh = V_KH * BLOCK + j
        ueq = L[kh] * m7 + L[kh + BLOCK] * m11 + L[kh + 2 * BLOCK] * m5
        hxd = (
            L[hh] * L[g + (CR_H + 3) * BLOCK]
            + L[hh + BLOCK] * L[g + (CR_H + 4) * BLOCK]
            + L[hh + 2 * BLOCK] * L[g + (CR_H + 5) * BLOCK]
        )
        Nf = -ueq + L[V_HBH * BLOCK + j] * (hxd - L[V_ETAH * BLOCK + j] * swh)
        kd = V_KD * BLOCK + j
        ueq = L[kd] * m8 + L[kd + BLOCK] * m10 + L[kd + 2 * BLOCK] * m4 + L[kd + 3 * BLOCK] * m2
        hxd = (
            L[hd] * L[g + (CR_D + 4) * BLOCK]
            + L[hd + BLOCK] * L[g + (CR_D + 5) * BLOCK]
            + L[hd + 2 * BLOCK] * L[g + (CR_D + 6) * BLOCK]
            + L[hd + 3 * BLOCK] * L[g + (CR_D + 7) * BLOCK]
        )
        Zf = -ueq + L[V_HBD * BLOCK + j] * (hxd - L[V_ETAD * BLOCK + j] * swd)
        L[V_DEM * BLOCK + j] = X
        L[(V_DEM + 1) * BLOCK + j] = Zf
        L[(V_DEM + 2) * BLOCK + j] = Nf
    for c in range(3):  # a loop of its own: three calls in the one above kept it scalar
        d, a = V_REF + _TRACKED_REF[c], V_X + _TRACKED_X[c]
        for j in range(nl):
            _track_lane(L, V_ACC + c * N_ACC, V_THR + c, j, L[d * BLOCK + j], L[a * BLOCK + j])


@njit(**_OPTS)
def _vehicle_allocate(L, nl, nthr, Ta):
    """The demand tau_c = (X, 0, Z, 0, 0, N) allocated, ``f = Ta tau_c`` (eq. 9), every
    lane: thrusts to rows V_F."""
    for t in range(nthr):
        a0, a2, a5 = Ta[t, 0], Ta[t, 2], Ta[t, 5]
        for j in range(nl):
            L[(V_F + t) * BLOCK + j] = (
                a0 * L[V_DEM * BLOCK + j]
                + a2 * L[(V_DEM + 1) * BLOCK + j]
                + a5 * L[(V_DEM + 2) * BLOCK + j]
            )


@njit(**_OPTS)
def _vehicle_thrusters(L, m, nthr, Ta, rt, rf, groups, fw, dd, pq):
    """The demand through real thrusters, every candidate of the block: :func:`allocate_rt`
    (limits, strategy, priorities; a lane at a time: its branches do not vectorise), then
    each thruster's dead band and lag (:func:`_thrust`). Thrusts to rows V_F."""
    for j in range(m):
        sat = allocate_rt(
            L[V_DEM * BLOCK + j],
            L[(V_DEM + 1) * BLOCK + j],
            L[(V_DEM + 2) * BLOCK + j],
            Ta,
            rt,
            rf,
            groups,
            fw,
            dd,
            pq,
            j,
        )
        for ch in range(3):
            L[(V_ACC + ch * N_ACC + ACC_SAT) * BLOCK + j] += 1.0 if sat & (1 << ch) else 0.0
    for t in range(nthr):
        lo, hi = rt[RT_LO + t], rt[RT_HI + t]
        for j in range(m):
            L[(V_F + t) * BLOCK + j], L[(V_LAG + t) * BLOCK + j] = _thrust(
                fw[j, t], L[(V_LAG + t) * BLOCK + j], lo, hi, rt, rf
            )


@njit(**_OPTS)
def _vehicle_force(L, nl, nthr, Tm):
    """tau = T f (eq. 9) for every lane, to rows V_TAU."""
    for a in range(6):
        for j in range(nl):
            L[(V_TAU + a) * BLOCK + j] = 0.0
        for t in range(nthr):
            c = Tm[a, t]
            for j in range(nl):
                L[(V_TAU + a) * BLOCK + j] += c * L[(V_F + t) * BLOCK + j]


@njit(**_OPTS)
def _vehicle_stats(L, nl, nthr, s):
    """Each thruster's statistics over its thrust, every lane: :func:`_stat_lane` written
    out (called here, with its rows a function of the thruster, the loop ran scalar)."""
    for t in range(nthr):
        st, fr, fq = (V_ST + 3 * t) * BLOCK, (V_F + t) * BLOCK, (V_FP + t) * BLOCK
        for j in range(nl):
            f = L[fr + j]
            au = abs(f)
            pk = L[st + ST_PEAK * BLOCK + j]
            L[st + ST_PEAK * BLOCK + j] = au if au > pk else pk
            L[st + ST_TV * BLOCK + j] += abs(f - L[fq + j]) if s > 0 else 0.0
            L[st + ST_SQ * BLOCK + j] += f * f
            L[fq + j] = f


@njit(**_OPTS)
def _vfill(L, nl, row, arr, idx, ids, m, s, n, same, r0):
    """Rows ``row + c`` := ``arr[idx[i], k0[i] + s, c]``, c < n, of each candidate i of the
    block: one read broadcast when the block shares its row and first sample (then
    ``k0 + s`` is within every row: s is at most the block's longest run), else a gather
    (identification's candidates start at their own samples and run their own intervals)."""
    for c in range(n):
        if same:
            val = arr[r0, int(L[V_K0 * BLOCK]) + s, c]
            for j in range(nl):
                L[(row + c) * BLOCK + j] = val
        else:  # a lane that has run its intervals reads its last sample (masked, in bounds)
            for j in range(m):
                k = int(L[V_K0 * BLOCK + j]) + min(s, int(L[V_NK * BLOCK + j]))
                L[(row + c) * BLOCK + j] = arr[idx[ids[j]], k, c]


@njit(**_OPTS)
def _vehicle_load(L, ids, m, nl, ctl, plant, thr, ref_idx, span, acc, fst, nthr):
    """Rows of the block's candidates: their state (``x0`` or rest), vehicle row,
    controllers, thresholds, the sums they carry in; the lane runs.

    ``L`` is the thread's, reused from block to block: the rows a step reads before
    writing are set here for the lanes the loops run over (``nl``); the others are
    written first. A lane past the block's candidates keeps another's finite values and
    is masked. ``ctl``: the fields of :class:`Combined` in the kernel's order; ``plant``:
    the vehicle rows, each candidate's row and their inverse masses; ``span``: ``x0, k0,
    nk``."""
    kp, ki, kh, hh, hbh, etah, phih, kd, hd, hbd, etad, phid = ctl
    veh, veh_idx, iv = plant
    x0, k0, nk = span
    open_loop = kp.shape[0] == 0
    for j in range(BLOCK):
        L[V_ALIVE * BLOCK + j] = 1.0 if j < m else 0.0
    for j in range(m, nl):  # lanes past the end compute finite nothing
        for c in range(12):
            L[(V_X + c) * BLOCK + j] = 0.0
        L[V_PHIH * BLOCK + j] = 1.0
        L[V_PHID * BLOCK + j] = 1.0
    for j in range(nl):
        L[V_INT * BLOCK + j] = 0.0
        for t in range(nthr):
            L[(V_F + t) * BLOCK + j] = 0.0
            L[(V_FP + t) * BLOCK + j] = 0.0
            L[(V_LAG + t) * BLOCK + j] = 0.0
    for j in range(m):
        i = ids[j]
        L[V_K0 * BLOCK + j], L[V_NK * BLOCK + j] = k0[i], nk[i]
        for c in range(12):
            L[(V_X + c) * BLOCK + j] = x0[i, c] if x0.shape[0] > 0 else 0.0
        _vehicle_row(L, j, veh, veh_idx[i], iv)
        if not open_loop:
            L[V_KP * BLOCK + j], L[V_KI * BLOCK + j] = kp[i], ki[i]
            for c in range(3):
                L[(V_KH + c) * BLOCK + j] = kh[i, c]
                L[(V_HH + c) * BLOCK + j] = hh[i, c]
            for c in range(4):
                L[(V_KD + c) * BLOCK + j] = kd[i, c]
                L[(V_HD + c) * BLOCK + j] = hd[i, c]
            L[V_HBH * BLOCK + j], L[V_ETAH * BLOCK + j] = hbh[i], etah[i]
            L[V_PHIH * BLOCK + j] = phih[i]
            L[V_HBD * BLOCK + j], L[V_ETAD * BLOCK + j] = hbd[i], etad[i]
            L[V_PHID * BLOCK + j] = phid[i]
        for ch in range(3):
            L[(V_THR + ch) * BLOCK + j] = thr[ref_idx[i], ch]
            for c in range(N_ACC):
                L[(V_ACC + ch * N_ACC + c) * BLOCK + j] = acc[i, ch, c]
        for t in range(nthr):
            for c in range(3):
                L[(V_ST + 3 * t + c) * BLOCK + j] = fst[i, t, c]


@njit(**_OPTS)
def _vehicle_write(L, j, i, steps, acc, fst, xend, nthr, nrun):
    """Write lane j's figures and final state to candidate i and stop the lane."""
    for ch in range(3):
        for c in range(N_ACC):
            acc[i, ch, c] = L[(V_ACC + ch * N_ACC + c) * BLOCK + j]
    for t in range(nthr):
        for c in range(3):
            fst[i, t, c] = L[(V_ST + 3 * t + c) * BLOCK + j]
    for c in range(12):
        xend[i, c] = L[(V_X + c) * BLOCK + j]
    nrun[i] = steps
    L[V_ALIVE * BLOCK + j] = 0.0


@njit(inline="always", **_OPTS)
def _vwithin(L, j, bound):
    """Whether lane j's state is finite and within ``bound``, and theta inside
    (-pi/2, pi/2): eq. (1) is singular at +-pi/2, and a sample-time test of cos(theta)
    alone misses a crossing between samples."""
    ok = abs(L[(V_X + 4) * BLOCK + j]) < _THETA_MAX
    for c in range(12):
        ok = ok & (abs(L[(V_X + c) * BLOCK + j]) <= bound)  # false for NaN
    return ok


@njit(**_OPTS)
def _vehicle_end_sample(L, ids, m, nl, live, s, left, bound, acc, fst, xend, nthr, status, nrun):
    """After the interval of sample s: the lanes that left the bound stop, DIVERGED, their
    figures written as they stand; the loops are narrowed once half of the block has
    stopped and more than a few samples are ``left`` (:func:`_compact`). Returns the
    block's lanes, the loop width and the running lanes."""
    nb = 0
    for j in range(nl):
        nb += 1 if (not _vwithin(L, j, bound)) & (L[V_ALIVE * BLOCK + j] != 0.0) else 0
    if nb > 0:
        for j in range(m):
            if L[V_ALIVE * BLOCK + j] != 0.0 and not _vwithin(L, j, bound):
                status[ids[j]] = DIVERGED
                _vehicle_write(L, j, ids[j], s + 1, acc, fst, xend, nthr, nrun)
                live -= 1
    if live > 0 and 2 * live <= nl and nl > SIMD and left > 4:  # worth the copy
        m, nl = _compact(L, ids, m, N_VROWS, V_ALIVE)
    return m, nl, live


@njit(**_OPTS)
def _vehicle_record(L, ids, m, s, nthr, rec, open_loop):
    """Trajectories of the block's candidates below rec.shape[0] (ids increase): the
    state, the thrusts and (closed loop) the demand X, Z, N."""
    for j in range(m):
        i = ids[j]
        if i >= rec.shape[0]:
            break
        if L[V_ALIVE * BLOCK + j] == 0.0:
            continue
        for c in range(12):
            rec[i, s, c] = L[(V_X + c) * BLOCK + j]
        for t in range(nthr):
            rec[i, s, 12 + t] = L[(V_F + t) * BLOCK + j]
        if not open_loop:
            for c in range(3):
                rec[i, s, 12 + nthr + c] = L[(V_DEM + c) * BLOCK + j]


@njit(nogil=True, **_OPTS)
def vehicle_kernel(
    # the blocks to run (run_blocks)
    todo,
    starts,
    first,
    stride,
    # Combined: surge PI, heading SMC, diving SMC
    kp,
    ki,
    kh,
    hh,
    hbh,
    etah,
    phih,
    kd,
    hd,
    hbd,
    etad,
    phid,
    # Plant
    veh,
    veh_idx,
    # Desired
    ref,
    ref_idx,
    thr,
    # Conditions
    dist,
    cur,
    cur_on,
    noise,
    dist_idx,
    rt,
    rf,
    groups,
    Tm,
    Ta,
    real,
    # Integration
    dt,
    nsub,
    method,
    bound,
    zoh,
    # Span
    x0,
    k0,
    nk,
    # Outputs
    rec,
    acc,
    fst,
    xend,
    status,
    nrun,
    cut,
):
    """The combined vehicle of Fig. 1: PI surge, SMC heading, SMC diving, allocation, 6-DOF plant.

    Parameters: the blocks to run (as :func:`smc_kernel`), the fields of
    :class:`Combined` (surge ``kp, ki``; heading ``kh, hh, hbh, etah, phih``; diving
    ``kd, hd, hbd, etad, phid``), :class:`Plant`, :class:`Desired`, :class:`Conditions`
    (``cur_on`` unused), ``real`` (see RT_LIMITS), :class:`Integration` (``zoh``
    unused), :class:`Span`, :class:`Outputs` (records: :func:`crec_columns` columns;
    ``cut`` unused).

    Closed loop: the controllers demand tau_c = (X, 0, Z, 0, 0, N);
    the allocation gives ``f = Ta tau_c`` (Ta = pinv(T)) and the plant receives
    ``tau = T f`` (eq. 9 used both ways). Open loop (a controller without rows):
    ``ref[r, k, :6]`` is the generalised force applied at sample k (used by
    identification).

    Candidate ``i`` starts from ``x0[i]`` (if ``x0`` has rows) at sample ``k0[i]``
    and runs ``nk[i]`` intervals; ``xend`` receives its final state. The candidates of
    a block advance together, a step of each at a time (its own sample k0 + s); one
    that has run its intervals stops, as one that diverged does.

    Realistic features (``rf``): the controllers read the states plus
    ``noise[di, k]``; the demand goes through :func:`allocate_rt` (limits,
    strategy, ``groups``), then each thruster's dead band and lag
    (:func:`_thrust`); the damping acts on the velocity relative to the
    current ``cur[di, k]``. Open loop applies ``tau`` directly (no thrusters).
    """
    open_loop = kp.shape[0] == 0  # a controller group without rows
    if real is None:  # the ideal version: the realistic code is compiled out (see RT_LIMITS)
        rf = 0
    h = dt / nsub
    iv = _inverses(veh)
    nthr = Tm.shape[1]
    nref = 6 if open_loop else N_CREF
    ctl = (kp, ki, kh, hh, hbh, etah, phih, kd, hd, hbd, etad, phid)
    plant, span = (veh, veh_idx, iv), (x0, k0, nk)
    L = np.zeros(N_VROWS * BLOCK)  # a block's rows, reused (_vehicle_load)
    fw = np.zeros((BLOCK, nthr))  # allocation work arrays (real thrusters)
    dd = np.zeros((BLOCK, 6, nthr))
    pq = np.zeros((BLOCK, 5, nthr))
    for b in range(first, starts.shape[0] - 1, stride):
        ids, m = _block_of(todo, starts, b)
        nl = _width(m)
        _vehicle_load(L, ids, m, nl, ctl, plant, thr, ref_idx, span, acc, fst, nthr)
        kfix, nfix, smax = True, True, int(L[V_NK * BLOCK])
        for j in range(1, m):
            kfix = kfix and L[V_K0 * BLOCK + j] == L[V_K0 * BLOCK]
            nfix = nfix and L[V_NK * BLOCK + j] == L[V_NK * BLOCK]
            smax = max(smax, int(L[V_NK * BLOCK + j]))
        rsame, r0 = _uniform(ref_idx, ids, m)
        dsame, d0 = _uniform(dist_idx, ids, m)
        rsame, dsame = rsame and kfix, dsame and kfix
        cur_here = (rf & RT_CURRENT) != 0
        noisy = (rf & RT_NOISE) != 0 and not open_loop
        live = m
        for s in range(smax + 1):
            _vfill(L, nl, V_REF, ref, ref_idx, ids, m, s, nref, rsame, r0)
            if open_loop:
                for a in range(6):
                    for j in range(nl):
                        L[(V_TAU + a) * BLOCK + j] = L[(V_REF + a) * BLOCK + j]
            else:
                if real is not None and noisy:
                    _vfill(L, nl, V_NZ, noise, dist_idx, ids, m, s, 12, dsame, d0)
                _vehicle_control(L, nl, dt, real, noisy)
                if real is not None and rf & RT_THRUST:
                    _vehicle_thrusters(L, m, nthr, Ta, rt, rf, groups, fw, dd, pq)
                else:
                    _vehicle_allocate(L, nl, nthr, Ta)
                _vehicle_force(L, nl, nthr, Tm)
            _vehicle_stats(L, nl, nthr, s)
            if ids[0] < rec.shape[0]:
                _vehicle_record(L, ids, m, s, nthr, rec, open_loop)
            if s == smax:
                break
            if not nfix:  # candidates whose intervals are run stop here
                for j in range(m):
                    if L[V_ALIVE * BLOCK + j] != 0.0 and L[V_NK * BLOCK + j] == s:
                        _vehicle_write(L, j, ids[j], s + 1, acc, fst, xend, nthr, nrun)
                        live -= 1
                if live == 0:
                    break
            _vfill(L, nl, V_TL, dist, dist_idx, ids, m, s, 6, dsame, d0)
            if real is not None and cur_here:
                _vfill(L, nl, V_CUR, cur, dist_idx, ids, m, s, 3, dsame, d0)
            _rk4_lanes(L, nl, h, nsub, method, real, cur_here)
            left = smax - s
            m, nl, live = _vehicle_end_sample(
                L, ids, m, nl, live, s, left, bound, acc, fst, xend, nthr, status, nrun
            )
            if live == 0:
                break
        for j in range(m):
            if L[V_ALIVE * BLOCK + j] != 0.0:
                steps = int(L[V_NK * BLOCK + j]) + 1
                _vehicle_write(L, j, ids[j], steps, acc, fst, xend, nthr, nrun)
