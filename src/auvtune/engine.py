"""The batched simulation engine: N candidates at once, one code path.

A single simulation is a batch of one. Every function here prepares arrays,
calls one kernel of :mod:`auvtune.kernels` and wraps the outputs in a
:class:`BatchResult`; none integrates anything itself.

Example
-------
>>> import auvtune as at
>>> v = at.default_vehicle()
>>> d = at.design_smc(v, "heading", [[0, -39, -40]])
>>> r = at.simulate_smc(v, d, at.reference.schedule("heading"))
>>> float(r.iae[0]) > 0
True
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
from scipy.linalg import expm

from . import kernels as kn
from .allocation import allocation_matrix
from .control import (
    AW_CODES,
    DEFAULT_ETA,
    DEFAULT_PHI,
    PIDesign,
    SMCDesign,
    Status,
    bounded_switching,
)
from .dynamics import FORCE_AXIS, FULL_STATE, STATE_NAMES, TRACKED, thruster_matrix
from .environment import NOMINAL, Environment
from .errors import ValidationError
from .metrics import DEFAULT_EPSILON
from .reference import Reference, desired_state
from .thrusters import ThrusterModel, default_model
from .validation import (
    Array,
    InstanceOf,
    Integer,
    ListOf,
    Options,
    Real,
    check,
    check_fields,
    invalid,
)
from .vehicle import OFFSETS, Vehicle

METHODS = {"rk4": kn.RK4, "euler": kn.EULER, "exact": kn.EXACT}


#: What each engine setting may be (:class:`Settings`, a study file's ``[engine]`` table).
SETTINGS_FIELDS = {
    "dt": Real(lo=0.0, closed="neither", unit="s", desc="a positive finite number (s)"),
    # more substeps than this would not change a figure beyond rounding, only the run time
    "substeps": Integer(lo=1, hi=10_000),
    "method": Options(*METHODS),
    "bound": Real(lo=0.0, closed="neither", desc="a positive finite number"),
    "epsilon": Real(lo=0.0, hi=1.0, closed="left"),
    "desired": Options("paper", "feasible"),
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Engine settings recorded with every study.

    Attributes
    ----------
    dt : float
        Controller sample interval (s); the paper's 0.01.
    substeps : int
        Plant integration steps per sample interval.
    method : {"rk4", "euler", "exact"}
        How the plant is integrated over a step. ``"exact"``: the heading subsystem's
        linear model (no quadratic damping, no current) by its matrix exponential,
        the force held over the step (zero-order hold): no integration error.
    bound : float
        A state whose magnitude exceeds this counts as diverged.
    epsilon : float
        Eq. (10) exclusion threshold as a fraction of max |d|.
    desired : {"paper", "feasible"}
        Desired state of the heading and diving SMC (docs/model.md).
    """

    dt: float = 0.01
    substeps: int = 1
    method: str = "rk4"
    bound: float = 1e12
    epsilon: float = DEFAULT_EPSILON
    desired: str = "paper"

    def __post_init__(self):
        for name, constraint in SETTINGS_FIELDS.items():
            value = check(name, getattr(self, name), constraint)
            # numbers stay as written (a study's identity hashes them); the kernels need an int
            if name == "substeps":
                object.__setattr__(self, name, value)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: The default engine settings (the paper's sample interval, RK4).
DEFAULT_SETTINGS = Settings()


@dataclasses.dataclass
class BatchResult:
    """Outputs of a batch. Tracking arrays have shape (N, C): C = 1 channel for a
    subsystem, 3 (surge, heading, diving) for the combined vehicle."""

    subsystem: str
    dt: float
    samples: int
    status: np.ndarray
    acc: np.ndarray
    thrust_peak: np.ndarray  # (N, n) per thruster
    thrust_tv: np.ndarray  # (N, n)
    thrust_sq: np.ndarray  # (N, n) sum f^2 over samples
    steps_run: np.ndarray
    records: np.ndarray | None = None
    record_meta: dict | None = None
    thrusters: object | None = None  # the ThrusterModel simulated; None: ideal thrusters

    def __len__(self) -> int:
        return len(self.status)

    def _chan(self, col):
        a = self.acc[:, :, col].copy()
        a[self.status != Status.OK] = np.nan if col != kn.ACC_RCNT else 0
        return a

    def _squeeze(self, a):
        return a[:, 0] if a.shape[1] == 1 else a

    @property
    def sae(self) -> np.ndarray:
        """Bare sum of |d - a| over the samples (inf when not ok)."""
        a = self.acc[:, :, kn.ACC_SAE].copy()
        a[self.status != Status.OK] = np.inf
        return self._squeeze(a)

    @property
    def iae(self) -> np.ndarray:
        """dt * sae: the integral reading of the paper's error."""
        return self.sae * self.dt

    @property
    def responsiveness(self) -> np.ndarray:
        """Eq. (10) in percent, excluded samples left out."""
        with np.errstate(invalid="ignore", divide="ignore"):
            r = 100.0 * (1.0 - self._chan(kn.ACC_RSUM) / self._chan(kn.ACC_RCNT))
        return self._squeeze(r)

    @property
    def excluded_samples(self) -> np.ndarray:
        return self._squeeze(self.samples - self._chan(kn.ACC_RCNT).astype(np.int64))

    @property
    def normalised_responsiveness(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            r = 100.0 * (1.0 - self._chan(kn.ACC_SAE) / self._chan(kn.ACC_DSUM))
        return self._squeeze(r)

    @property
    def thrust_integral_sq(self) -> np.ndarray:
        """dt * sum f_i^2 per thruster (N, n)."""
        return self.thrust_sq * self.dt

    @property
    def saturated_samples(self) -> np.ndarray:
        """Samples whose demanded force the thrust limits cut, per channel (0: ideal thrusters)."""
        a = self.acc[:, :, kn.ACC_SAT].copy()
        a[self.status != Status.OK] = np.nan
        return self._squeeze(a)

    @property
    def time_in_saturation(self) -> np.ndarray:
        """Seconds in saturation per channel: ``saturated_samples * dt``."""
        return self.saturated_samples * self.dt

    @property
    def status_names(self) -> list[str]:
        return [Status(int(s)).text for s in self.status]

    def summary(self, i: int = 0, channel: int | None = None) -> dict:
        """Figures of candidate ``i`` as plain Python values (for JSON)."""
        c = 0 if channel is None else channel

        def pick(a):
            return float(a[i] if a.ndim == 1 else a[i, c])

        return {
            "status": Status(int(self.status[i])).text,
            "sae": pick(self.sae),
            "iae": pick(self.iae),
            "responsiveness": pick(self.responsiveness),
            "normalised_responsiveness": pick(self.normalised_responsiveness),
            "excluded_samples": int(
                self.excluded_samples[i]
                if self.excluded_samples.ndim == 1
                else self.excluded_samples[i, c]
            ),
            "samples": int(self.samples),
            "peak_thrust": [float(x) for x in self.thrust_peak[i]],
            "thrust_total_variation": [float(x) for x in self.thrust_tv[i]],
            "thrust_integral_sq": [float(x) for x in self.thrust_integral_sq[i]],
            "steps_run": int(self.steps_run[i]),
            "time_in_saturation": pick(self.time_in_saturation),
        }

    def trajectory(self, i: int = 0) -> dict[str, np.ndarray]:
        """Recorded trajectory of candidate ``i`` (needs ``record > i``).

        Keys: ``t``, ``desired``, ``actual``, the subsystem's state names,
        the thrusts (``f1``..``f5`` in eq. (9)'s layout, else the thrusters' names)
        and the demanded force(s); ``thrusters`` holds the thrust columns' names.
        """
        if self.records is None or i >= self.records.shape[0]:
            raise ValidationError(
                f"trajectory {i}: expected a candidate recorded with record > {i}"
            )
        meta = self.record_meta
        n = int(self.steps_run[i])
        rec = self.records[i, :n]
        out = {"t": np.arange(n) * self.dt}
        for j, name in enumerate(meta["columns"]):
            out[name] = rec[:, j].copy()
        if "alloc" in meta:  # subsystem: thrusts follow the single force linearly
            force = out[meta["force"]]
            for name, a in zip(meta["thrusters"], meta["alloc"]):
                out[name] = a * force
        out["desired"] = meta["desired"][i][:n]
        out["actual"] = out[meta["tracked"]]
        out["thrusters"] = meta["thrusters"]
        return out


#: Below this many candidate-steps a kernel runs on one thread: waking the
#: thread pool costs 10-30 ms per call on this kind of machine, more than the
#: whole simulation of a few candidates (a batch of one, a report cell).
SERIAL_BELOW = 400_000


def _real(rf: int):
    """The kernels' ``real`` argument: ``None`` (ideal version) or ``True`` (kernels.RT_LIMITS)."""
    return True if rf else None


def _flat(a) -> list:
    """The kernel parameters of an argument: a group's fields in order (nested groups too).

    Every array goes in writeable and C-contiguous: numba compiles one version
    per argument type, and a read-only view (``np.broadcast_to``, a frozen
    scenario array) is another type, i.e. another full compile of the kernel.
    """
    if isinstance(a, tuple):  # an argument group (kernels.PI, kernels.Plant, ...)
        return [x for field in a for x in _flat(field)]
    if isinstance(a, np.ndarray):
        return [np.require(a, requirements=("C", "W"))]
    return [a]


def _launch(kernel, work: int, *groups) -> None:
    """Call a kernel with the fields of its argument groups, its blocks dealt to numba's
    number of threads, or on the calling thread when the batch is small (same code, same
    numbers)."""
    args = [x for g in groups for x in _flat(g)]
    assert len(args) + 4 == kernel.py_func.__code__.co_argcount, "groups do not match"
    kn.run_blocks(kernel, args, numba.get_num_threads() if work >= SERIAL_BELOW else 1)


#: The arguments every ``simulate_*`` function shares, checked once at its boundary.
CALL_FIELDS = {
    "vehicle": InstanceOf(Vehicle),
    "settings": InstanceOf(Settings),
    "record": Integer(lo=0),
    "environment": InstanceOf(Environment),
}
_REFERENCES = [
    InstanceOf(Reference),
    ListOf(InstanceOf(Reference), nonempty=True, desc="a non-empty list of Reference"),
]


def _check_call(vehicle, settings, record, environment) -> int:
    """Check the shared arguments (:data:`CALL_FIELDS`); returns ``record`` as an int (2.0 and
    ``np.int64(2)`` are records of 2)."""
    got = check_fields(
        {"vehicle": vehicle, "settings": settings, "record": record, "environment": environment},
        CALL_FIELDS,
    )
    return got["record"]


def _as_refs(references) -> list[Reference]:
    references = check("references", references, _REFERENCES)
    refs = [references] if isinstance(references, Reference) else list(references)
    n = refs[0].steps
    for r in refs:
        if r.steps != n or abs(r.dt - refs[0].dt) > 1e-15:
            raise ValidationError(
                f"reference {r.name!r}: {r.steps} samples at dt = {r.dt}: expected all references "
                f"on the same grid ({n} samples at dt = {refs[0].dt})"
            )
    return refs


def _index(idx, N, R, what):
    if idx is None:
        if R != 1 and R != N:
            raise ValidationError(
                f"{what}: {R} given for {N} candidates: expected 1, {N} or an index array"
            )
        return np.zeros(N, np.int64) if R == 1 else np.arange(N, dtype=np.int64)
    return _integers(f"{what} index", idx, N, 0, R - 1)


def _length(name, value) -> int:
    """The number of entries of an array argument (one per candidate)."""
    try:
        shape = np.shape(value) if not isinstance(value, (str, bytes, dict)) else ()
    except ValueError:  # a ragged list
        shape = ()
    if len(shape) < 1:
        raise invalid(name, value, "an array with one entry per candidate")
    return int(shape[0])


def _integers(name, value, N, lo, hi) -> np.ndarray:
    """``value`` as N int64 integers in [lo, hi], or a one-line ValidationError."""
    a = np.asarray(value) if not isinstance(value, (str, bytes, dict)) else np.asarray(None)
    expected = f"{N} integers in [{lo}, {hi}]" if N else "an empty index array"
    if a.dtype.kind not in "iu" or a.shape != (N,):
        raise invalid(name, value, expected)
    if N and (int(a.min()) < lo or int(a.max()) > hi):
        raise invalid(name, value, expected)
    return a.astype(np.int64)


def vehicle_rows(vehicles) -> np.ndarray:
    """The kernels' parameter rows of a sequence of vehicles: shape (V, len(kernels.P_NAMES)).

    Row ``j`` holds ``vehicles[j]``'s parameters in the order of
    :data:`auvtune.kernels.P_NAMES` (:class:`auvtune.kernels.Plant`): the
    effective masses and inertias (``m_u`` = m - X_udot ...), the damping and
    coupling coefficients, and ``Wzb`` = W z_b. The ``vehicles`` field of an
    :class:`~auvtune.environment.Environment` takes these rows or the vehicles themselves.
    """
    rows = np.empty((len(vehicles), len(kn.P_NAMES)))
    for j, v in enumerate(vehicles):
        eff = v.effective
        values = {
            "m_u": eff["m - X_udot"],
            "X_u": v.X_u,
            "X_uu": v.X_uu,
            "m_v": eff["m - Y_vdot"],
            "Y_v": v.Y_v,
            "Y_vv": v.Y_vv,
            "Y_r": v.Y_r,
            "m_w": eff["m - Z_wdot"],
            "Z_w": v.Z_w,
            "Z_ww": v.Z_ww,
            "Z_q": v.Z_q,
            "I_xe": eff["I_x - K_pdot"],
            "K_p": v.K_p,
            "K_pp": v.K_pp,
            "I_ye": eff["I_y - M_qdot"],
            "M_q": v.M_q,
            "M_qq": v.M_qq,
            "M_w": v.M_w,
            "I_ze": eff["I_z - N_rdot"],
            "N_r": v.N_r,
            "N_rr": v.N_rr,
            "N_v": v.N_v,
            "Wzb": v.W * v.z_b,
            **{f: getattr(v, f) for f in OFFSETS},
        }
        rows[j] = [values[n] for n in kn.P_NAMES]
    return rows


def _plant(vehicle, environment: Environment, N) -> kn.Plant:
    """The vehicle rows: one vehicle, or per-candidate vehicles (uncertainty, identification)."""
    vehicles = environment.vehicles
    if vehicles is None:
        rows = vehicle_rows([vehicle])
    elif isinstance(vehicles, np.ndarray):
        rows = np.ascontiguousarray(vehicles, dtype=np.float64)
        if rows.shape[1] != len(kn.P_NAMES):
            raise invalid(
                "environment.vehicles shape",
                rows.shape,
                f"(V, {len(kn.P_NAMES)}) parameter rows (vehicle_rows)",
            )
    else:
        rows = vehicle_rows(vehicles)
    return kn.Plant(rows, _index(environment.veh_idx, N, rows.shape[0], "vehicles"))


# ---- realistic thrusters and environment ----
def thruster_arrays(model: ThrusterModel | None, vehicle: Vehicle, axis: int | None, dt: float):
    """The kernels' view of a thruster model: the vector ``rt``, feature bits, priority groups.

    ``axis`` is a subsystem's single force (0 X, 2 Z, 5 N) or ``None`` for the
    combined vehicle. ``None`` as model: ideal thrusters (no bit set).
    Layout: :data:`auvtune.kernels.N_RT` and the ``RT_*`` constants
    (:class:`auvtune.kernels.Conditions`).
    """
    rt = np.zeros(kn.N_RT)
    groups = np.full((1, 3), -1, np.int64)
    if model is None:
        return rt, 0, groups
    Ta, T = allocation_matrix(vehicle), thruster_matrix(vehicle)
    n = vehicle.n_thrusters
    rt[kn.RT_NT] = n
    rt[kn.RT_LO : kn.RT_LO + n], rt[kn.RT_HI : kn.RT_HI + n] = model.limits_for(n)
    rt[kn.RT_E], rt[kn.RT_G] = model.lag_coefficients(dt)
    rt[kn.RT_DB] = model.dead_band
    rf = (
        (kn.RT_LIMITS if model.limits else 0)
        | (kn.RT_LAG if model.lag > 0 else 0)
        | (kn.RT_DEADBAND if model.dead_band > 0 else 0)
        | (kn.RT_SCALE if model.allocation == "scale" else 0)
    )
    if axis is not None:
        rt[kn.RT_FLO], rt[kn.RT_FHI] = model.force_interval(Ta[:, axis])
        rt[kn.RT_A : kn.RT_A + n] = Ta[:, axis]
        rt[kn.RT_T : kn.RT_T + n] = T[axis]
    elif model.allocation == "priority":
        groups = model.groups(Ta)
    return rt, rf, groups


def allocate_limited(vehicle: Vehicle, tau_c, model: ThrusterModel | None = None):
    """Thrusts for demands within the thrust limits (the simulation's own allocation).

    Parameters
    ----------
    vehicle : Vehicle
    tau_c : array_like (M, 3)
        Demanded (X, Z, N): the generalised forces the controllers ask for
        (tau_c = (X, 0, Z, 0, 0, N), eq. 9).
    model : ThrusterModel, optional
        Default: the vehicle file's, else the packaged T200 model.

    Returns
    -------
    f : ndarray (M, n)
        ``Ta tau_c`` whenever that is within the limits (the demand is met
        exactly); otherwise what the model's strategy decides
        (``kernels.allocate_rt``). Always within the limits.
    saturated : ndarray (M,) of int
        Bits of the channels whose demand was cut: 1 surge, 2 heading, 4 diving.
    """
    model = model or vehicle.thrusters or default_model()
    tau = np.ascontiguousarray(np.atleast_2d(np.asarray(tau_c, np.float64)))
    if tau.ndim != 2 or tau.shape[1] != 3 or not np.all(np.isfinite(tau)):
        raise ValidationError(f"tau_c shape {tau.shape}: expected finite rows of (X, Z, N)")
    rt, rf, groups = thruster_arrays(model, vehicle, None, 0.01)
    f = np.zeros((tau.shape[0], vehicle.n_thrusters))
    sat = np.zeros(tau.shape[0], np.int64)
    kn.allocate_batch(
        tau, allocation_matrix(vehicle), rt, rf | kn.RT_LIMITS * model.limits, groups, f, sat
    )
    return f, sat


def _series(a, K1, width, name):
    """A validated series (:class:`Environment`) as (E, K+1, width); K+1 is checked here."""
    if a.ndim == 1:
        return np.broadcast_to(a, (1, K1, width))
    if a.shape[-2] != K1:
        raise invalid(
            f"environment.{name} shape",
            a.shape,
            f"({width},), ({K1}, {width}) or (E, {K1}, {width}) on the {K1} samples",
        )
    return a[None] if a.ndim == 2 else a


def _kernel_environment(
    vehicle: Vehicle, environment: Environment, K1: int, N: int, subsystem: str, dt: float
):
    """The kernels' plant and conditions of ``N`` runs of ``K1`` samples in ``environment``.

    ``subsystem``: ``"surge"``, ``"heading"``, ``"diving"`` (the kernel reads
    that subsystem's force, T_loss axes and noise columns), ``"combined"`` (6-DOF)
    or ``"open loop"`` (no thrusters: the generalised force is applied as given).

    Returns
    -------
    plant : kernels.Plant
    conditions : kernels.Conditions
        T_loss, current (NED, m/s) and sensor noise on a common row count E
        (run ``i`` reads row ``dist_idx[i]`` of all three), the thruster arrays
        and the feature bits ``rf``.
    model : ThrusterModel or None
        The thrusters simulated (``None``: ideal).
    """
    env = check("environment", environment, InstanceOf(Environment))
    plant = _plant(vehicle, env, N)
    parts = [
        None if a is None else _series(a, K1, w, name)
        for a, w, name in (
            (env.tloss, 6, "tloss"),
            (env.current, 3, "current"),
            (env.noise, 12, "noise"),
        )
    ]
    E = env.rows
    rf = 0
    if parts[1] is not None and np.any(parts[1] != 0):
        rf |= kn.RT_CURRENT
    if parts[2] is not None and np.any(parts[2] != 0):
        rf |= kn.RT_NOISE
    if parts[0] is None:
        dist = np.zeros((E, K1, 6)) if E > 1 else np.zeros((1, K1, 6))
    else:
        dist = np.ascontiguousarray(np.broadcast_to(parts[0], (E, K1, 6)))
    cur = (
        np.ascontiguousarray(np.broadcast_to(parts[1], (E, K1, 3)))
        if rf & kn.RT_CURRENT
        else np.zeros((1, 1, 3))
    )
    nz = (
        np.ascontiguousarray(np.broadcast_to(parts[2], (E, K1, 12)))
        if rf & kn.RT_NOISE
        else np.zeros((1, 1, 12))
    )
    if env.dist_idx is None and E == 1:
        didx = np.zeros(N, np.int64)
    else:
        didx = _index(env.dist_idx, N, E, "environment.dist_idx")
    dist, cur, nz, didx = _with_offsets(plant, dist, cur, nz, didx, rf)
    if subsystem == "open loop" or env.thrusters is False:
        model = None
    else:
        model = vehicle.thrusters if env.thrusters is None else env.thrusters
    axis = FORCE_AXIS.get(subsystem)
    rt, rf_thr, groups = thruster_arrays(model, vehicle, axis, dt)
    rf |= rf_thr
    if subsystem in STATE_NAMES:
        nz = _noise_columns(nz, subsystem, rf)
    if subsystem in ("heading", "diving"):
        # the subsystem's two T_loss axes only (sway, yaw or heave, pitch): a third of the
        # memory traffic
        dist = np.ascontiguousarray(dist[:, :, [1, 5] if subsystem == "heading" else [2, 4]])
    conditions = kn.Conditions(
        tloss=dist,
        current=cur,
        current_on=np.any(cur != 0, axis=(1, 2)).astype(np.int8),
        noise=nz,
        idx=didx,
        rt=rt,
        rf=rf,
        groups=groups,
        T=thruster_matrix(vehicle),
        Ta=allocation_matrix(vehicle),
    )
    return plant, conditions, model


_OFFSET_COLS = [kn.P_NAMES.index(f) for f in OFFSETS]
_MASS_COLS = [kn.P_NAMES.index(f) for f in ("m_u", "m_v", "m_w", "I_xe", "I_ye", "I_ze")]


def _offset_accelerations(rows: np.ndarray) -> np.ndarray:
    """(V, 6): each vehicle row's constant forces over its effective masses (the T_loss
    accelerations they are)."""
    return rows[:, _OFFSET_COLS] / rows[:, _MASS_COLS]


def _with_offsets(plant: kn.Plant, dist, cur, nz, didx, rf):
    """T_loss rows with the vehicles' constant forces added, divided by their effective masses.

    A constant generalised force F in a rate equation ``nu_dot = (... + tau) / m_e`` is the
    acceleration F / m_e, which is what a T_loss row adds: every kernel then applies it
    with no code of its own. Candidates whose (condition row, vehicle row) pairs differ get
    a row each; the current and noise rows (read with the same index) follow.
    """
    acc = _offset_accelerations(plant.rows)
    if not np.any(acc):
        return dist, cur, nz, didx
    pairs, inverse = np.unique(np.column_stack([didx, plant.idx]), axis=0, return_inverse=True)
    rows = dist[pairs[:, 0]] + acc[pairs[:, 1]][:, None, :]

    def follow(a, on):  # a feature that is off has one row that no kernel reads
        return np.ascontiguousarray(a[pairs[:, 0]]) if on else a

    return (
        np.ascontiguousarray(rows),
        follow(cur, rf & kn.RT_CURRENT),
        follow(nz, rf & kn.RT_NOISE),
        inverse.reshape(-1).astype(np.int64),
    )


def rates(vehicles, x, tau) -> np.ndarray:
    """The model's rates at logged states: (V, K, 12) for ``vehicles`` (or their parameter rows),
    states ``x`` (K, 12) and generalised forces ``tau`` (K, 6), eqs. (1)-(4) with the
    vehicles' constant forces; T_loss and current 0."""
    rows = (
        np.ascontiguousarray(vehicles, np.float64)
        if isinstance(vehicles, np.ndarray)
        else vehicle_rows(vehicles)
    )
    acc = _offset_accelerations(rows)
    out = np.empty((rows.shape[0], len(x), 12))
    kn.rates_kernel(
        np.ascontiguousarray(x, np.float64),
        np.ascontiguousarray(tau, np.float64),
        rows,
        np.arange(rows.shape[0], dtype=np.int64),
        np.ascontiguousarray(acc[:, None, :]),
        out,
    )
    return out


def _noise_columns(nz, subsystem, rf):
    """A subsystem's columns of the 6-DOF sensor noise, in its state order (the kernel reads them
    contiguously: a quarter of the memory traffic of the full rows)."""
    if not rf & kn.RT_NOISE:
        return nz[:, :, : len(STATE_NAMES[subsystem])].copy()
    return np.ascontiguousarray(nz[:, :, [FULL_STATE.index(n) for n in STATE_NAMES[subsystem]]])


def _subsystem_thrusts(vehicle, subsystem, ust, J):
    """Thrust figures (N, n) of a subsystem: per thruster from the kernel, or expanded (ideal)."""
    if J > 1:
        return (
            ust[:, :, kn.ST_PEAK].copy(),
            ust[:, :, kn.ST_TV].copy(),
            ust[:, :, kn.ST_SQ].copy(),
        ), None
    return _expand_forces(vehicle, subsystem, ust)


def _bcast(x, N, name):
    a = check(name, x, [Real(finite=False), Array((None,), finite=False)])
    a = np.asarray(a, np.float64)
    if a.ndim == 0:
        a = np.full(N, float(a))
    if a.shape != (N,):
        raise ValidationError(f"{name}: {a.shape[0]} values for {N} candidates: expected 1 or {N}")
    if not np.all(np.isfinite(a)):
        raise ValidationError(
            f"{name} = {float(a[~np.isfinite(a)][0])!r}: expected finite numbers"
        )
    return np.ascontiguousarray(a)


def _thresholds(desired_tracked: list[np.ndarray], eps: float) -> np.ndarray:
    return np.array([[eps * (np.max(np.abs(d)) if d.size else 0.0)] for d in desired_tracked])


def exact_heading(rows: np.ndarray, h: float) -> np.ndarray:
    """The heading model of eq. (3) discretised exactly over a step ``h`` (zero-order hold).

    With Y_v|v| = N_r|r| = 0 the model is linear, xdot = A x + b N + G t_loss for
    x = (v, r, psi), and over a step with N and t_loss held it is exactly
    x+ = A_d x + b_d N + G_d t_loss, [A_d, b_d, G_d] = the top rows of
    expm([[A, b, G], [0, 0, 0]] h).

    Parameters
    ----------
    rows : ndarray (V, len(kernels.P_NAMES))
        Vehicle parameter rows (:func:`vehicle_rows`).
    h : float
        Step (s).

    Returns
    -------
    ndarray (V, kernels.N_ZOH)
        A_d row by row, b_d, G_d row by row (the layout of ``kernels.N_ZOH``).
    """
    out = np.empty((rows.shape[0], kn.N_ZOH))
    for i, p in enumerate(rows):
        imv, iiz = 1.0 / p[kn.M_V], 1.0 / p[kn.I_ZE]
        M = np.zeros((6, 6))
        M[0, :2] = p[kn.Y_V] * imv, p[kn.Y_R] * imv
        M[1, :2] = p[kn.N_V] * iiz, p[kn.N_R] * iiz
        M[2, 1] = 1.0  # psi_dot = r
        M[1, 3] = iiz  # N
        M[0, 4] = M[1, 5] = 1.0  # T_loss accelerations on v and r
        E = expm(M * h)
        out[i, :9] = E[:3, :3].ravel()
        out[i, 9:12] = E[:3, 3]
        out[i, 12:] = E[:3, 4:6].ravel()
    return out


def _integration(settings: Settings, dt: float, plant=None, subsystem=None, rf=0):
    """The kernels' integration group; ``dt`` is the grid's (the open loop's own argument).

    ``method = "exact"`` is the heading subsystem's only (``subsystem``, its ``plant``
    and feature bits ``rf`` given): refused, with the reason, anywhere else.
    """
    zoh = np.zeros((0, kn.N_ZOH))
    if settings.method == "exact":
        why = None
        if subsystem != "heading":
            why = f"the {subsystem} model is integrated by rk4 or euler only"
        elif np.any(plant.rows[:, [kn.Y_VV, kn.N_RR]] != 0):
            why = "the heading model has quadratic damping (Y_v|v|, N_r|r|): it is not linear"
        elif rf & kn.RT_CURRENT:
            why = "a current makes the heading model nonlinear (the damping acts on v - v_c(psi))"
        if why:
            raise invalid("settings.method", "exact", f"'rk4' or 'euler' here: {why}")
        zoh = exact_heading(plant.rows, float(dt) / int(settings.substeps))
    return kn.Integration(
        dt=float(dt),
        nsub=int(settings.substeps),
        method=METHODS[settings.method],
        bound=float(settings.bound),
        zoh=zoh,
    )


def _outputs(N, C, J, record_shape, final_state=False, prune=None) -> kn.Outputs:
    """Zeroed outputs: N candidates, C tracking channels, J thrust statistics (kernels.Outputs);
    ``prune``: the running sum |e| at which each candidate stops (None: never)."""
    cut = np.full(N, np.inf)
    if prune is not None:
        try:
            a = np.asarray(prune, np.float64)
        except (TypeError, ValueError):
            raise invalid("prune", prune, "a number or one per candidate") from None
        if a.ndim > 1 or (a.ndim == 1 and a.shape[0] != N):
            raise invalid("prune", prune, f"a number or {N} numbers (one per candidate)")
        cut[:] = a
        if np.any(np.isnan(cut) | (cut < 0)):
            bad = float(cut[np.isnan(cut) | (cut < 0)][0])
            raise invalid("prune", bad, "a bound >= 0 on the running sum |e| (inf: never)")
    return kn.Outputs(
        rec=np.zeros(record_shape),
        acc=np.zeros((N, C, kn.N_ACC)),
        thrust=np.zeros((N, J, 3)),
        xend=np.zeros((N if final_state else 0, 12)),
        status=np.zeros(N, np.int8),
        steps=np.zeros(N, np.int64),
        cut=cut,
    )


#: The controller group of an open-loop run of the vehicle kernel: no rows, hence no
#: controller; the reference holds the generalised force (kernels.Combined).
_OPEN_LOOP = kn.Combined(
    surge=kn.PI(kp=np.zeros(0), ki=np.zeros(0)),
    heading=kn.SMC(
        k=np.zeros((0, 3)), h=np.zeros((0, 3)), hbinv=np.zeros(0), eta=np.zeros(0), phi=np.zeros(0)
    ),
    diving=kn.SMC(
        k=np.zeros((0, 4)), h=np.zeros((0, 4)), hbinv=np.zeros(0), eta=np.zeros(0), phi=np.zeros(0)
    ),
)


def _expand_forces(vehicle, subsystem, ust):
    """Thrust figures of a subsystem from the statistics of its single force.

    The allocation is linear (f_i = a_i F), so peak, total variation and sum of
    squares scale exactly: |a_i| peak|F|, |a_i| TV(F), a_i^2 sum F^2.
    """
    a = allocation_matrix(vehicle)[:, FORCE_AXIS[subsystem]]
    s = ust[:, 0, :]

    def scaled(w, col):
        # a thruster with no share of the force gives none of it, even of a diverged run's
        # infinite force (0 x inf would be NaN)
        with np.errstate(invalid="ignore"):
            return np.where(w == 0.0, 0.0, w * s[:, None, col])

    return (scaled(np.abs(a), kn.ST_PEAK), scaled(np.abs(a), kn.ST_TV), scaled(a**2, kn.ST_SQ)), a


def simulate_surge(
    vehicle: Vehicle,
    design: PIDesign,
    references,
    ref_idx=None,
    *,
    settings: Settings = DEFAULT_SETTINGS,
    record: int = 0,
    environment: Environment = NOMINAL,
    prune=None,
) -> BatchResult:
    """Simulate the PI surge loop (eqs. 2, 5, 6) for every candidate of ``design``.

    ``environment`` (:class:`auvtune.environment.Environment`): the simulated
    vehicles, T_loss, ocean current, sensor noise and thrusters of the runs;
    default the design vehicle in still water, perfect sensors, the vehicle
    file's thrusters (docs/realistic.md).

    ``prune`` (a number, or one per candidate): a candidate whose running sum of
    |e| over the samples (``sae``, which only grows) passes it stops with status
    ``PRUNED``; its figures are then lower bounds, its ``steps_run`` where it stopped.
    Default: none stops (every figure complete).
    """
    record = _check_call(vehicle, settings, record, environment)
    design = check("design", design, InstanceOf(PIDesign))
    refs = _as_refs(references)
    N, K1 = len(design), refs[0].steps
    ref = np.ascontiguousarray(np.stack([r.value for r in refs])[:, :, None])
    ridx = _index(ref_idx, N, len(refs), "references")
    plant, conditions, model = _kernel_environment(
        vehicle, environment, K1, N, "surge", settings.dt
    )
    rf = conditions.rf
    # per-thruster statistics only with a dead band (kernels._thrust_lanes)
    J = vehicle.n_thrusters if rf & kn.RT_DEADBAND else 1
    thr = _thresholds([r.value for r in refs], settings.epsilon)
    nthr = vehicle.n_thrusters
    width = 2 + (1 + nthr if rf & kn.RT_THRUST else 0)
    out = _outputs(N, 1, J, (min(record, N), K1, width), prune=prune)
    finite = np.isfinite(design.proportional_gain) & np.isfinite(design.integral_gain)
    out.status[~finite] = Status.DIVERGED
    _launch(
        kn.surge_kernel,
        N * K1,
        kn.SurgePI(
            kp=_bcast(design.proportional_gain, N, "K_p"),
            ki=_bcast(design.integral_gain, N, "K_i"),
            kt=_bcast(design.tracking_gain, N, "K_t"),
            aw=np.full(N, float(AW_CODES[design.antiwindup])),
        ),
        plant,
        kn.Desired(ref, ridx, thr),
        conditions,
        _real(rf),
        _integration(settings, settings.dt, plant, "surge", rf),
        out,
    )
    status, acc, nrun, rec = out.status, out.acc, out.steps, out.rec
    (pk, tv, sq), a = _subsystem_thrusts(vehicle, "surge", out.thrust, J)
    meta = {
        "columns": ("u", "X")
        + (("X_applied",) + vehicle.thruster_names if rf & kn.RT_THRUST else ()),
        "thrusters": vehicle.thruster_names,
        "tracked": "u",
        "force": "X",
        "desired": [refs[ridx[i]].value for i in range(rec.shape[0])],
    }
    if a is not None and not rf & kn.RT_THRUST:
        meta["alloc"] = a
    return BatchResult("surge", settings.dt, K1, status, acc, pk, tv, sq, nrun, rec, meta, model)


def simulate_smc(
    vehicle: Vehicle,
    design: SMCDesign,
    references,
    ref_idx=None,
    *,
    eta=DEFAULT_ETA,
    phi=DEFAULT_PHI,
    settings: Settings = DEFAULT_SETTINGS,
    record: int = 0,
    environment: Environment = NOMINAL,
    prune=None,
    bound_switching: bool = False,
) -> BatchResult:
    """Simulate the heading (eq. 7) or diving (eq. 8) sliding-mode loop.

    ``environment``, ``prune``: as :func:`simulate_surge`.

    Candidates whose design failed keep ``status == Status.DESIGN_FAILED`` and cost
    nothing. ``eta`` and ``phi`` are scalars or one value per candidate.
    ``bound_switching``: lower eta and phi together where the switching term could ask
    more than the vehicle's thrusters deliver on the axis
    (:func:`auvtune.control.bounded_switching`). A lag-aware design (``design.lag``)
    also models the applied force (:class:`auvtune.kernels.LagModel`).
    """
    record = _check_call(vehicle, settings, record, environment)
    design = check("design", design, InstanceOf(SMCDesign))
    sub = design.subsystem
    refs = _as_refs(references)
    N, K1 = len(design), refs[0].steps
    n = design.k.shape[1] - (1 if design.lag_aware else 0)  # the subsystem's states
    des = [desired_state(sub, r, vehicle, settings.desired) for r in refs]
    ref = np.stack([np.concatenate([xd, xdd], axis=1) for xd, xdd in des])
    if design.lag_aware:
        ref = np.concatenate([ref, lag_desired(design, des, settings.dt)], axis=2)
    ref = np.ascontiguousarray(ref)
    ridx = _index(ref_idx, N, len(refs), "references")
    plant, conditions, model = _kernel_environment(vehicle, environment, K1, N, sub, settings.dt)
    rf = conditions.rf
    # per-thruster statistics only with a dead band (kernels._thrust_lanes)
    J = vehicle.n_thrusters if rf & kn.RT_DEADBAND else 1
    tracked = TRACKED[sub]
    thr = _thresholds([xd[:, tracked] for xd, _ in des], settings.epsilon)
    eta_a, phi_a = _bcast(eta, N, "eta"), _bcast(phi, N, "phi")
    if np.any(phi_a <= 0):
        raise ValidationError(
            f"phi = {float(phi_a[phi_a <= 0][0])!r}: expected a positive boundary layer"
        )
    if np.any(eta_a < 0):
        # a negative switching gain pushes s away from the surface: not a sliding-mode controller
        raise ValidationError(
            f"eta = {float(eta_a[eta_a < 0][0])!r}: expected a switching gain >= 0"
        )
    if bound_switching:
        eta_a, phi_a = bounded_switching(design, eta_a, phi_a, design_force(vehicle, sub))
    width = n + 1 + (1 + vehicle.n_thrusters if rf & kn.RT_THRUST else 0)
    out = _outputs(N, 1, J, (min(record, N), K1, width), prune=prune)
    out.status[:] = design.status
    with np.errstate(divide="ignore"):
        hbinv = np.where(
            design.status == Status.OK, 1.0 / np.where(design.hb == 0, 1.0, design.hb), 0.0
        )
    lagm = kn.LagModel(kf=np.zeros(0), hf=np.zeros(0), le=np.zeros(0))
    if design.lag_aware:
        lagm = kn.LagModel(
            kf=np.ascontiguousarray(design.k[:, n]),
            hf=np.ascontiguousarray(design.h[:, n]),
            le=np.full(N, math.exp(-settings.dt / design.lag)),
        )
    _launch(
        kn.smc_kernel,
        int(np.sum(out.status == Status.OK)) * K1,
        None if sub == "heading" else True,  # a type switch: kernels.smc_kernel
        kn.SMC(
            k=np.ascontiguousarray(design.k[:, :n]),
            h=np.ascontiguousarray(design.h[:, :n]),
            hbinv=hbinv,
            eta=eta_a,
            phi=phi_a,
        ),
        lagm,
        plant,
        kn.Desired(ref, ridx, thr),
        conditions,
        _real(rf),
        _integration(settings, settings.dt, plant, sub, rf),
        out,
    )
    status, acc, nrun, rec = out.status, out.acc, out.steps, out.rec
    (pk, tv, sq), a = _subsystem_thrusts(vehicle, sub, out.thrust, J)
    force = "N" if sub == "heading" else "Z"
    extra = (f"{force}_applied",) + vehicle.thruster_names if rf & kn.RT_THRUST else ()
    meta = {
        "columns": STATE_NAMES[sub] + (force,) + extra,
        "thrusters": vehicle.thruster_names,
        "tracked": STATE_NAMES[sub][tracked],
        "force": force,
        "desired": [des[ridx[i]][0][:, tracked] for i in range(rec.shape[0])],
    }
    if a is not None and not rf & kn.RT_THRUST:
        meta["alloc"] = a
    return BatchResult(sub, settings.dt, K1, status, acc, pk, tv, sq, nrun, rec, meta, model)


def lag_desired(design: SMCDesign, des: list, dt: float) -> np.ndarray:
    """(R, K + 1, 2): the lag-aware design's desired applied force and its derivative.

    F_d is the force that makes the desired state's derivative the model's on the input's
    row, ``F_d = b^T (xdot_d - A x_d) / b^T b`` (A, b the design's model without the lag).
    Its derivative at sample k is the forward difference ``(F_d[k+1] - F_d[k]) / dt`` over the
    interval the command is held for (the reference is known in advance, as its own
    derivatives are; 0 at the last sample): a jump of F_d (a smoothed step's acceleration
    jumps) is one sample's impulse whose sum is the jump itself, ``sum F_d_dot dt = Delta F``.
    """
    n = design.A.shape[0] - 1
    A, b = design.A[:n, :n], design.A[:n, n]
    out = []
    for xd, xdd in des:
        fd = (xdd - xd @ A.T) @ b / (b @ b)
        fdd = np.zeros_like(fd)
        fdd[:-1] = np.diff(fd) / dt
        out.append(np.stack([fd, fdd], axis=1))
    return np.stack(out)


def design_force(vehicle: Vehicle, subsystem: str) -> float:
    """The force (N, N m) the vehicle's thrusters can deliver on a subsystem's axis in either
    direction, ``min(-F_lo, F_hi)`` (inf with ideal thrusters or without limits)."""
    model = vehicle.thrusters
    if model is None or not model.limits:
        return math.inf
    lo, hi = model.force_interval(allocation_matrix(vehicle)[:, FORCE_AXIS[subsystem]])
    return min(-lo, hi)


@dataclasses.dataclass(frozen=True)
class CombinedDesign:
    """The three controllers of Fig. 1 for a batch (each design of length 1 or N)."""

    surge: PIDesign
    heading: SMCDesign
    diving: SMCDesign
    eta_heading: float | np.ndarray = DEFAULT_ETA
    phi_heading: float | np.ndarray = DEFAULT_PHI
    eta_diving: float | np.ndarray = DEFAULT_ETA
    phi_diving: float | np.ndarray = DEFAULT_PHI

    def __len__(self) -> int:
        return max(len(self.surge), len(self.heading), len(self.diving))


def _rows(a, N, name):
    a = np.asarray(a, np.float64)
    if a.shape[0] == 1 and N != 1:
        a = np.repeat(a, N, axis=0)
    if a.shape[0] != N:
        raise ValidationError(
            f"{name}: {a.shape[0]} designs for {N} candidates: expected 1 or {N}"
        )
    return np.ascontiguousarray(a)


def simulate_vehicle(
    vehicle: Vehicle,
    design: CombinedDesign,
    surge=None,
    heading=None,
    diving=None,
    *,
    settings: Settings = DEFAULT_SETTINGS,
    record: int = 0,
    environment: Environment = NOMINAL,
) -> BatchResult:
    """Simulate the combined vehicle of Fig. 1 (6-DOF, allocation, three controllers).

    ``surge``, ``heading``, ``diving`` are the references of each channel (a
    channel without one is commanded to zero). Tracking metrics are returned
    per channel: column 0 surge (u), 1 heading (psi), 2 diving (z_n).
    ``environment``: as :func:`simulate_surge`; with real thrusters the
    recorded f1..f5 are the thrusts applied.
    """
    record = _check_call(vehicle, settings, record, environment)
    design = check("design", design, InstanceOf(CombinedDesign))
    if design.surge.antiwindup != "none":
        raise invalid(
            "design.surge.antiwindup",
            design.surge.antiwindup,
            "'none': the combined vehicle runs eq. (5)'s PI (anti-windup is the surge "
            "subsystem's)",
        )
    for name in ("heading", "diving"):
        if getattr(design, name).lag_aware:
            raise invalid(
                f"design.{name}.lag",
                getattr(design, name).lag,
                "0: the combined vehicle runs eqs. (7)-(8)'s design (the lag-aware design is "
                "the subsystem's)",
            )
    for name, r in (("surge", surge), ("heading", heading), ("diving", diving)):
        check(name, r, [None, InstanceOf(Reference)])
    given = [r for r in (surge, heading, diving) if r is not None]
    if not given:
        raise ValidationError("references: expected at least one of surge, heading, diving")
    K1, dt = given[0].steps, given[0].dt
    zero = Reference("zero", dt, np.zeros(K1), np.zeros(K1), np.zeros(K1))
    su, he, di = (r if r is not None else zero for r in (surge, heading, diving))
    _as_refs([su, he, di])
    xh, xhd = desired_state("heading", he, vehicle, settings.desired)
    xd, xdd = desired_state("diving", di, vehicle, settings.desired)
    ref = np.ascontiguousarray(np.concatenate([su.value[:, None], xh, xhd, xd, xdd], axis=1)[None])
    eps = settings.epsilon
    thr = np.array(
        [
            [
                eps * np.max(np.abs(su.value)),
                eps * np.max(np.abs(he.value)),
                eps * np.max(np.abs(di.value)),
            ]
        ]
    )
    N = len(design)
    plant, conditions, model = _kernel_environment(
        vehicle, environment, K1, N, "combined", settings.dt
    )
    rf = conditions.rf
    nthr = vehicle.n_thrusters
    out = _outputs(N, 3, nthr, (min(record, N), K1, kn.crec_columns(nthr)), final_state=True)
    hd, dd = design.heading, design.diving
    out.status[:] = np.maximum(
        _rows(hd.status, N, "heading").astype(np.int8),
        _rows(dd.status, N, "diving").astype(np.int8),
    )
    with np.errstate(divide="ignore"):
        hbh = np.where(
            _rows(hd.hb, N, "heading") != 0,
            1.0 / _rows(np.where(hd.hb == 0, 1, hd.hb), N, "heading"),
            0.0,
        )
        hbd = np.where(
            _rows(dd.hb, N, "diving") != 0,
            1.0 / _rows(np.where(dd.hb == 0, 1, dd.hb), N, "diving"),
            0.0,
        )
    _launch(
        kn.vehicle_kernel,
        N * K1,
        kn.Combined(
            surge=kn.PI(
                kp=_rows(design.surge.proportional_gain, N, "surge"),
                ki=_rows(design.surge.integral_gain, N, "surge"),
            ),
            heading=kn.SMC(
                k=_rows(hd.k, N, "heading"),
                h=_rows(hd.h, N, "heading"),
                hbinv=hbh,
                eta=_bcast(design.eta_heading, N, "eta_heading"),
                phi=_bcast(design.phi_heading, N, "phi_heading"),
            ),
            diving=kn.SMC(
                k=_rows(dd.k, N, "diving"),
                h=_rows(dd.h, N, "diving"),
                hbinv=hbd,
                eta=_bcast(design.eta_diving, N, "eta_diving"),
                phi=_bcast(design.phi_diving, N, "phi_diving"),
            ),
        ),
        plant,
        kn.Desired(ref, np.zeros(N, np.int64), thr),
        conditions,
        _real(rf),
        _integration(settings, settings.dt, subsystem="combined vehicle"),
        kn.Span(
            x0=np.zeros((0, 12)),
            k0=np.zeros(N, np.int64),
            nk=np.full(N, K1 - 1, np.int64),
        ),
        out,
    )
    fst = out.thrust
    meta = {
        "columns": FULL_STATE + vehicle.thruster_names + ("X", "Z", "N"),
        "thrusters": vehicle.thruster_names,
        "tracked": "psi" if heading is not None else ("z_n" if diving is not None else "u"),
        "desired": [
            (he.value if heading is not None else di.value if diving is not None else su.value)
        ]
        * out.rec.shape[0],
    }
    return BatchResult(
        "combined",
        dt,
        K1,
        out.status,
        out.acc,
        fst[:, :, kn.ST_PEAK].copy(),
        fst[:, :, kn.ST_TV].copy(),
        fst[:, :, kn.ST_SQ].copy(),
        out.steps,
        out.rec,
        meta,
        model,
    )


def simulate_open_loop(
    vehicle: Vehicle,
    tau,
    dt: float,
    *,
    x0=None,
    k0=None,
    steps=None,
    ref_idx=None,
    settings: Settings | None = None,
    record: int = 0,
    environment: Environment = NOMINAL,
):
    """Drive the 6-DOF model with given generalised forces (no controller).

    Used by identification: ``tau`` has shape (E, K+1, 6) (E experiments) and
    candidate i runs experiment ``ref_idx[i]`` from sample ``k0[i]`` for
    ``steps[i]`` intervals, starting at ``x0[i]``. ``environment``: the
    vehicles, T_loss and current as in :func:`simulate_surge`; no sensor noise
    and no thrusters (``tau`` is the force applied), so ``noise`` must be
    ``None`` and ``thrusters`` ``None`` or ``False``.

    Returns
    -------
    xend : ndarray (N, 12)
        Final state of each candidate.
    records : ndarray (record, K+1, 12 + n + 3)
        Recorded states (columns 0..11) of the first ``record`` candidates.
    status : ndarray (N,)
    """
    dt = check("dt", dt, Real(lo=0.0, closed="neither", unit="s"))
    settings = settings or Settings(dt=dt)
    record = _check_call(vehicle, settings, record, environment)
    if environment.noise is not None:
        raise invalid(
            "environment.noise", environment.noise, "None for an open-loop run (no sensors)"
        )
    if environment.thrusters not in (None, False):
        raise invalid(
            "environment.thrusters",
            environment.thrusters,
            "None or False for an open-loop run (tau is the force applied)",
        )
    tau = check("tau", tau, [Array((None, None, 6), min_size=6), Array((None, 6), min_size=6)])
    if tau.ndim == 2:
        tau = tau[None]
    E, K1 = tau.shape[0], tau.shape[1]
    ref = np.zeros((E, K1, kn.N_CREF))
    ref[:, :, :6] = tau
    x0 = check("x0", x0, [None, Array((None, 12), desc="an array of N rows of 12 states")])
    vehicles, veh_idx = environment.vehicles, environment.veh_idx
    N = max(1, 0 if vehicles is None else (len(vehicles) if veh_idx is None else len(veh_idx)))
    for name, arr in (("x0", x0), ("k0", k0), ("steps", steps), ("ref_idx", ref_idx)):
        if arr is not None:
            N = _length(name, arr)
            break
    ridx = _index(ref_idx, N, E, "experiments")
    k0a = np.zeros(N, np.int64) if k0 is None else _integers("k0", k0, N, 0, K1 - 1)
    if steps is None:
        nk = np.full(N, K1 - 1, np.int64) - k0a
    else:
        nk = _integers("steps", steps, N, 0, K1 - 1)
    if np.any(k0a + nk > K1 - 1):
        i = int(np.argmax(k0a + nk > K1 - 1))
        raise invalid(
            f"k0[{i}] + steps[{i}]",
            int(k0a[i] + nk[i]),
            f"at most {K1 - 1}, the last sample of the experiment",
        )
    if x0 is not None and x0.shape[0] != N:
        raise invalid("x0", f"{x0.shape[0]} rows", f"{N} rows of 12 states, one per candidate")
    x0a = np.zeros((0, 12)) if x0 is None else np.ascontiguousarray(x0)
    plant, conditions, _ = _kernel_environment(vehicle, environment, K1, N, "open loop", dt)
    nthr = vehicle.n_thrusters
    out = _outputs(N, 3, nthr, (min(record, N), K1, kn.crec_columns(nthr)), final_state=True)
    _launch(
        kn.vehicle_kernel,
        int(np.sum(nk)) + N,
        _OPEN_LOOP,
        plant,
        kn.Desired(ref, ridx, np.zeros((E, 3))),
        conditions,
        _real(conditions.rf),
        _integration(settings, dt, subsystem="open-loop"),
        kn.Span(x0=x0a, k0=k0a, nk=nk),
        out,
    )
    return out.xend, out.rec, out.status
