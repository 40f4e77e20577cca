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

import numba
import numpy as np

from . import kernels as kn
from .allocation import allocation_matrix
from .control import DEFAULT_ETA, DEFAULT_PHI, DIVERGED, OK, STATUS_NAMES, PIDesign, SMCDesign
from .dynamics import FORCE_AXIS, FULL_STATE, STATE_NAMES, TRACKED, thruster_matrix
from .errors import ValidationError
from .metrics import DEFAULT_EPSILON
from .reference import Reference, desired_state
from .thrusters import ThrusterModel, kernel_arrays
from .vehicle import Vehicle, vehicle_to_array

METHODS = {"rk4": kn.RK4, "euler": kn.EULER}
DIST_AXES = ("u", "v", "w", "p", "q", "r")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Engine settings recorded with every study.

    Attributes
    ----------
    dt : float
        Controller sample interval (s); the paper's 0.01.
    substeps : int
        Plant integration steps per sample interval.
    method : {"rk4", "euler"}
    bound : float
        A state whose magnitude exceeds this counts as diverged.
    epsilon : float
        Eq. (10) exclusion threshold as a fraction of max |d|.
    desired : {"paper", "feasible"}
        Desired state of the heading SMC (docs/model.md).
    """

    dt: float = 0.01
    substeps: int = 1
    method: str = "rk4"
    bound: float = 1e12
    epsilon: float = DEFAULT_EPSILON
    desired: str = "paper"

    def __post_init__(self):
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValidationError(f"dt = {self.dt!r}: expected a positive number of seconds")
        if not (isinstance(self.substeps, (int, np.integer)) and self.substeps >= 1):
            raise ValidationError(f"substeps = {self.substeps!r}: expected an integer >= 1")
        if self.method not in METHODS:
            raise ValidationError(
                f"method = {self.method!r}: expected one of {', '.join(METHODS)}"
            )
        if self.desired not in ("paper", "feasible"):
            raise ValidationError(f"desired = {self.desired!r}: expected paper or feasible")
        if not (0 <= self.epsilon < 1):
            raise ValidationError(f"epsilon = {self.epsilon!r}: expected a fraction in [0, 1)")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class BatchResult:
    """Outputs of a batch. Tracking arrays have shape (N, C): C = 1 channel for a
    subsystem, 3 (surge, heading, diving) for the combined vehicle."""

    subsystem: str
    dt: float
    samples: int
    status: np.ndarray
    acc: np.ndarray
    thrust_peak: np.ndarray  # (N, 5)
    thrust_tv: np.ndarray  # (N, 5)
    thrust_sq: np.ndarray  # (N, 5) sum f^2 over samples
    steps_run: np.ndarray
    records: np.ndarray | None = None
    record_meta: dict | None = None
    thrusters: object | None = None  # the ThrusterModel simulated; None: ideal thrusters

    def __len__(self) -> int:
        return len(self.status)

    def _chan(self, col):
        a = self.acc[:, :, col].copy()
        a[self.status != OK] = np.nan if col != kn.ACC_RCNT else 0
        return a

    def _squeeze(self, a):
        return a[:, 0] if a.shape[1] == 1 else a

    @property
    def sae(self) -> np.ndarray:
        """Bare sum of |d - a| over the samples (inf when not ok)."""
        a = self.acc[:, :, kn.ACC_SAE].copy()
        a[self.status != OK] = np.inf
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
        """dt * sum f_i^2 per thruster (N, 5)."""
        return self.thrust_sq * self.dt

    @property
    def saturated_samples(self) -> np.ndarray:
        """Samples whose demanded force the thrust limits cut, per channel (0 with ideal thrusters)."""
        a = self.acc[:, :, kn.ACC_SAT].copy()
        a[self.status != OK] = np.nan
        return self._squeeze(a)

    @property
    def time_in_saturation(self) -> np.ndarray:
        """Seconds in saturation per channel: ``saturated_samples * dt``."""
        return self.saturated_samples * self.dt

    @property
    def status_names(self) -> list[str]:
        return [STATUS_NAMES[int(s)] for s in self.status]

    def summary(self, i: int = 0, channel: int | None = None) -> dict:
        """Figures of candidate ``i`` as plain Python values (for JSON)."""
        c = 0 if channel is None else channel

        def pick(a):
            return float(a[i] if a.ndim == 1 else a[i, c])

        return {
            "status": STATUS_NAMES[int(self.status[i])],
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
        ``f1``..``f5`` and the demanded force(s).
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
            for j in range(5):
                out[f"f{j + 1}"] = meta["alloc"][j] * force
        out["desired"] = meta["desired"][i][:n]
        out["actual"] = out[meta["tracked"]]
        return out


#: Below this many candidate-steps a kernel runs on one thread: waking the
#: thread pool costs 10-30 ms per call on this kind of machine, more than the
#: whole simulation of a few candidates (a batch of one, a report cell).
SERIAL_BELOW = 400_000


def _real(rf: int):
    """The kernels' ``real`` argument: ``None`` (ideal version) or ``True`` (kernels.RT_LIMITS)."""
    return True if rf else None


def _launch(kernel, work: int, *args) -> None:
    """Call a kernel, on one thread when the batch is small (same code, same numbers).

    Every array goes in writeable and C-contiguous: numba compiles one version
    per argument type, and a read-only view (``np.broadcast_to``, a frozen
    scenario array) is another type, i.e. another full compile of the kernel.
    """
    args = tuple(
        np.require(a, requirements=("C", "W")) if isinstance(a, np.ndarray) else a for a in args
    )
    n = numba.get_num_threads()
    if work >= SERIAL_BELOW or n == 1:
        kernel(*args)
        return
    numba.set_num_threads(1)
    try:
        kernel(*args)
    finally:
        numba.set_num_threads(n)


def _as_refs(references) -> list[Reference]:
    refs = [references] if isinstance(references, Reference) else list(references)
    if not refs:
        raise ValidationError("references = []: expected at least one Reference")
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
    idx = np.asarray(idx, np.int64)
    if idx.shape != (N,) or (N and (idx.min() < 0 or idx.max() >= R)):
        raise ValidationError(f"{what} index: expected {N} integers in [0, {R})")
    return idx


def _vehicles(vehicle, vehicles, veh_idx, N):
    """Vehicle parameter rows: one vehicle, or per-candidate vehicles (uncertainty, identification)."""
    if vehicles is None:
        rows = vehicle_to_array(vehicle)[None]
    elif isinstance(vehicles, np.ndarray):
        rows = np.ascontiguousarray(vehicles, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(kn.P_NAMES):
            raise ValidationError(
                f"vehicles array shape {rows.shape}: expected (V, {len(kn.P_NAMES)})"
            )
    else:
        rows = np.stack([vehicle_to_array(v) for v in vehicles])
    return rows, _index(veh_idx, N, rows.shape[0], "vehicles")


# ---- realistic thrusters and environment ----
def _thrusters(vehicle, thrusters, axis, dt):
    """The thrusters simulated and the kernels' view of them (``rt``, feature bits, priority groups).

    ``thrusters``: a ThrusterModel, ``False`` (ideal) or ``None`` (the vehicle
    file's); ``axis``: a subsystem's force (0 X, 2 Z, 5 N) or ``None`` for the
    combined vehicle (:func:`auvtune.thrusters.kernel_arrays`).
    """
    if thrusters is False:
        model = None
    elif thrusters is None:
        model = vehicle.thrusters
    elif isinstance(thrusters, ThrusterModel):
        model = thrusters
    else:
        raise ValidationError(
            f"thrusters = {thrusters!r}: expected a ThrusterModel, None (the vehicle's) or False"
        )
    return (model,) + kernel_arrays(model, vehicle, axis, dt)


def _series(a, K1, width, name):
    a = np.asarray(a, np.float64)
    if a.ndim == 1 and a.shape == (width,):
        a = np.broadcast_to(a, (1, K1, width))
    elif a.ndim == 2 and a.shape == (K1, width):
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (K1, width):
        raise ValidationError(
            f"{name} shape {a.shape}: expected ({width},), ({K1}, {width}) or (E, {K1}, {width})"
        )
    if not np.all(np.isfinite(a)):
        raise ValidationError(f"{name}: expected finite values")
    return a


def _environment(disturbance, current, noise, K1, N, dist_idx):
    """T_loss, current (NED, m/s) and sensor noise (6-DOF state order) on a common row count.

    Every array has 1 row or E rows; run ``i`` reads row ``dist_idx[i]`` of all
    three. Returns the arrays, the index and the feature bits.
    """
    parts = [
        _series(disturbance, K1, 6, "disturbance") if disturbance is not None else None,
        _series(current, K1, 3, "current") if current is not None else None,
        _series(noise, K1, 12, "noise") if noise is not None else None,
    ]
    rows = {p.shape[0] for p in parts if p is not None} - {1}
    if len(rows) > 1:
        raise ValidationError(
            f"disturbance, current, noise: {sorted(rows)} rows: expected 1 or one common count"
        )
    E = rows.pop() if rows else 1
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
    if dist_idx is None and E == 1:
        return dist, cur, nz, np.zeros(N, np.int64), rf
    return dist, cur, nz, _index(dist_idx, N, E, "disturbance"), rf


def _noise_columns(nz, subsystem, rf):
    """A subsystem's columns of the 6-DOF sensor noise, in its state order (the kernel reads them
    contiguously: a quarter of the memory traffic of the full rows)."""
    if not rf & kn.RT_NOISE:
        return nz[:, :, : len(STATE_NAMES[subsystem])].copy()
    return np.ascontiguousarray(nz[:, :, [FULL_STATE.index(n) for n in STATE_NAMES[subsystem]]])


def _subsystem_thrusts(vehicle, subsystem, ust, J):
    """Thrust figures (N, 5) of a subsystem: per thruster from the kernel (real thrusters) or expanded."""
    if J == 5:
        return (
            ust[:, :, kn.ST_PEAK].copy(),
            ust[:, :, kn.ST_TV].copy(),
            ust[:, :, kn.ST_SQ].copy(),
        ), None
    return _expand_forces(vehicle, subsystem, ust)


def _bcast(x, N, name):
    a = np.asarray(x, np.float64)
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


def _new_outputs(N, C, J):
    return (
        np.zeros((N, C, kn.N_ACC)),
        np.zeros((N, J, 3)),
        np.zeros(N, np.int8),
        np.zeros(N, np.int64),
    )


def _expand_forces(vehicle, subsystem, ust):
    """Thrust figures of a subsystem from the statistics of its single force.

    The allocation is linear (f_i = a_i F), so peak, total variation and sum of
    squares scale exactly: |a_i| peak|F|, |a_i| TV(F), a_i^2 sum F^2.
    """
    a = allocation_matrix(vehicle)[:, FORCE_AXIS[subsystem]]
    s = ust[:, 0, :]
    return (
        np.abs(a) * s[:, None, kn.ST_PEAK],
        np.abs(a) * s[:, None, kn.ST_TV],
        a**2 * s[:, None, kn.ST_SQ],
    ), a


def simulate_surge(
    vehicle: Vehicle,
    design: PIDesign,
    references,
    ref_idx=None,
    *,
    settings: Settings = Settings(),
    record: int = 0,
    disturbance=None,
    dist_idx=None,
    vehicles=None,
    veh_idx=None,
    thrusters=None,
    current=None,
    noise=None,
) -> BatchResult:
    """Simulate the PI surge loop (eqs. 2, 5, 6) for every candidate of ``design``.

    Realistic features (all off by default): ``thrusters`` (a ThrusterModel, ``False``
    for ideal, default the vehicle file's), ``current`` (NED m/s: (3,),
    (K+1, 3) or (E, K+1, 3)) and ``noise`` (sensor noise in the 6-DOF state
    order, (K+1, 12) or (E, K+1, 12)); row ``dist_idx[i]`` of the T_loss,
    current and noise arrays goes to run ``i`` (docs/realistic.md).
    """
    refs = _as_refs(references)
    N, K1 = len(design), refs[0].steps
    ref = np.ascontiguousarray(np.stack([r.value for r in refs])[:, :, None])
    ridx = _index(ref_idx, N, len(refs), "references")
    veh, vidx = _vehicles(vehicle, vehicles, veh_idx, N)
    dist, cur, nz, didx, rf_env = _environment(disturbance, current, noise, K1, N, dist_idx)
    model, rt, rf, _ = _thrusters(vehicle, thrusters, FORCE_AXIS["surge"], settings.dt)
    rf |= rf_env
    nz = _noise_columns(nz, "surge", rf)
    J = (
        5 if rf & kn.RT_DEADBAND else 1
    )  # per-thruster statistics only with a dead band (kernels._sub_force)
    thr = _thresholds([r.value for r in refs], settings.epsilon)
    acc, ust, status, nrun = _new_outputs(N, 1, J)
    status[~(np.isfinite(design.proportional_gain) & np.isfinite(design.integral_gain))] = DIVERGED
    rec = np.zeros((min(record, N), K1, 2 + (6 if rf & kn.RT_THRUST else 0)))
    _launch(
        kn.surge_kernel,
        N * K1,
        _bcast(design.proportional_gain, N, "K_p"),
        _bcast(design.integral_gain, N, "K_i"),
        veh,
        vidx,
        ref,
        ridx,
        thr,
        dist,
        didx,
        cur,
        nz,
        rt,
        rf,
        _real(rf),
        settings.dt,
        settings.substeps,
        METHODS[settings.method],
        settings.bound,
        rec,
        acc,
        ust,
        status,
        nrun,
    )
    (pk, tv, sq), a = _subsystem_thrusts(vehicle, "surge", ust, J)
    meta = {
        "columns": ("u", "X")
        + (("X_applied", "f1", "f2", "f3", "f4", "f5") if rf & kn.RT_THRUST else ()),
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
    settings: Settings = Settings(),
    record: int = 0,
    disturbance=None,
    dist_idx=None,
    vehicles=None,
    veh_idx=None,
    thrusters=None,
    current=None,
    noise=None,
) -> BatchResult:
    """Simulate the heading (eq. 7) or diving (eq. 8) sliding-mode loop.

    ``thrusters``, ``current``, ``noise``: as :func:`simulate_surge`.

    Candidates whose design failed keep ``status == DESIGN_FAILED`` and cost
    nothing. ``eta`` and ``phi`` are scalars or one value per candidate.
    """
    sub = design.subsystem
    refs = _as_refs(references)
    N, K1, n = len(design), refs[0].steps, design.k.shape[1]
    des = [desired_state(sub, r, vehicle, settings.desired) for r in refs]
    ref = np.ascontiguousarray(np.stack([np.concatenate([xd, xdd], axis=1) for xd, xdd in des]))
    ridx = _index(ref_idx, N, len(refs), "references")
    veh, vidx = _vehicles(vehicle, vehicles, veh_idx, N)
    dist, cur, nz, didx, rf_env = _environment(disturbance, current, noise, K1, N, dist_idx)
    model, rt, rf, _ = _thrusters(vehicle, thrusters, FORCE_AXIS[sub], settings.dt)
    rf |= rf_env
    nz = _noise_columns(nz, sub, rf)
    # the subsystem's two T_loss axes only (sway, yaw or heave, pitch): a third of the memory traffic
    dist = np.ascontiguousarray(dist[:, :, [1, 5] if sub == "heading" else [2, 4]])
    J = (
        5 if rf & kn.RT_DEADBAND else 1
    )  # per-thruster statistics only with a dead band (kernels._sub_force)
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
    acc, ust, status, nrun = _new_outputs(N, 1, J)
    status[:] = design.status
    with np.errstate(divide="ignore"):
        hbinv = np.where(design.status == OK, 1.0 / np.where(design.hb == 0, 1.0, design.hb), 0.0)
    rec = np.zeros((min(record, N), K1, n + 1 + (6 if rf & kn.RT_THRUST else 0)))
    kmodel = kn.HEADING if sub == "heading" else kn.DIVING
    _launch(
        kn.smc_kernel,
        int(np.sum(status == OK)) * K1,
        kmodel,
        np.ascontiguousarray(design.k),
        np.ascontiguousarray(design.h),
        hbinv,
        eta_a,
        phi_a,
        veh,
        vidx,
        ref,
        ridx,
        thr,
        dist,
        didx,
        cur,
        np.any(cur != 0, axis=(1, 2)).astype(np.int8),
        nz,
        rt,
        rf,
        _real(rf),
        settings.dt,
        settings.substeps,
        METHODS[settings.method],
        settings.bound,
        rec,
        acc,
        ust,
        status,
        nrun,
    )
    (pk, tv, sq), a = _subsystem_thrusts(vehicle, sub, ust, J)
    force = "N" if sub == "heading" else "Z"
    extra = (f"{force}_applied", "f1", "f2", "f3", "f4", "f5") if rf & kn.RT_THRUST else ()
    meta = {
        "columns": STATE_NAMES[sub] + (force,) + extra,
        "tracked": STATE_NAMES[sub][tracked],
        "force": force,
        "desired": [des[ridx[i]][0][:, tracked] for i in range(rec.shape[0])],
    }
    if a is not None and not rf & kn.RT_THRUST:
        meta["alloc"] = a
    return BatchResult(sub, settings.dt, K1, status, acc, pk, tv, sq, nrun, rec, meta, model)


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
    settings: Settings = Settings(),
    record: int = 0,
    disturbance=None,
    dist_idx=None,
    vehicles=None,
    veh_idx=None,
    thrusters=None,
    current=None,
    noise=None,
) -> BatchResult:
    """Simulate the combined vehicle of Fig. 1 (6-DOF, allocation, three controllers).

    ``surge``, ``heading``, ``diving`` are the references of each channel (a
    channel without one is commanded to zero). Tracking metrics are returned
    per channel: column 0 surge (u), 1 heading (psi), 2 diving (z_n).
    ``thrusters``, ``current``, ``noise``: as :func:`simulate_surge`;
    with real thrusters the recorded f1..f5 are the thrusts applied.
    """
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
    veh, vidx = _vehicles(vehicle, vehicles, veh_idx, N)
    dist, cur, nz, didx, rf_env = _environment(disturbance, current, noise, K1, N, dist_idx)
    model, rt, rf, groups = _thrusters(vehicle, thrusters, None, settings.dt)
    rf |= rf_env
    acc, fst, status, nrun = _new_outputs(N, 3, 5)
    hd, dd = design.heading, design.diving
    st = np.maximum(
        _rows(hd.status, N, "heading").astype(np.int8),
        _rows(dd.status, N, "diving").astype(np.int8),
    )
    status[:] = st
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
    rec = np.zeros((min(record, N), K1, kn.N_CREC))
    xend = np.zeros((N, 12))
    _launch(
        kn.vehicle_kernel,
        N * K1,
        0,
        _rows(design.surge.proportional_gain, N, "surge"),
        _rows(design.surge.integral_gain, N, "surge"),
        _rows(hd.k, N, "heading"),
        _rows(hd.h, N, "heading"),
        hbh,
        _bcast(design.eta_heading, N, "eta_heading"),
        _bcast(design.phi_heading, N, "phi_heading"),
        _rows(dd.k, N, "diving"),
        _rows(dd.h, N, "diving"),
        hbd,
        _bcast(design.eta_diving, N, "eta_diving"),
        _bcast(design.phi_diving, N, "phi_diving"),
        thruster_matrix(vehicle),
        allocation_matrix(vehicle),
        veh,
        vidx,
        ref,
        np.zeros(N, np.int64),
        thr,
        dist,
        didx,
        cur,
        nz,
        rt,
        rf,
        _real(rf),
        groups,
        np.zeros((0, 12)),
        np.zeros(N, np.int64),
        np.full(N, K1 - 1, np.int64),
        settings.dt,
        settings.substeps,
        METHODS[settings.method],
        settings.bound,
        rec,
        acc,
        fst,
        xend,
        status,
        nrun,
    )
    meta = {
        "columns": FULL_STATE + ("f1", "f2", "f3", "f4", "f5", "X", "Z", "N"),
        "tracked": "psi" if heading is not None else ("z_n" if diving is not None else "u"),
        "desired": [
            (he.value if heading is not None else di.value if diving is not None else su.value)
        ]
        * rec.shape[0],
    }
    return BatchResult(
        "combined",
        dt,
        K1,
        status,
        acc,
        fst[:, :, kn.ST_PEAK].copy(),
        fst[:, :, kn.ST_TV].copy(),
        fst[:, :, kn.ST_SQ].copy(),
        nrun,
        rec,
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
    vehicles=None,
    veh_idx=None,
    record: int = 0,
    disturbance=None,
    dist_idx=None,
    current=None,
):
    """Drive the 6-DOF model with given generalised forces (no controller).

    Used by identification: ``tau`` has shape (E, K+1, 6) (E experiments) and
    candidate i runs experiment ``ref_idx[i]`` from sample ``k0[i]`` for
    ``steps[i]`` intervals, starting at ``x0[i]``. ``current``: an
    ocean current as in :func:`simulate_surge`, indexed like ``disturbance``.

    Returns
    -------
    xend : ndarray (N, 12)
        Final state of each candidate.
    records : ndarray (record, K+1, 20)
        Recorded states (columns 0..11) of the first ``record`` candidates.
    status : ndarray (N,)
    """
    settings = settings or Settings(dt=dt)
    tau = np.asarray(tau, np.float64)
    if tau.ndim == 2:
        tau = tau[None]
    E, K1 = tau.shape[0], tau.shape[1]
    if tau.shape[2] != 6:
        raise ValidationError(f"tau shape {tau.shape}: expected (E, K+1, 6)")
    ref = np.zeros((E, K1, kn.N_CREF))
    ref[:, :, :6] = tau
    N = max(1, 0 if vehicles is None else (len(vehicles) if veh_idx is None else len(veh_idx)))
    for arr in (x0, k0, steps, ref_idx, veh_idx):
        if arr is not None:
            N = len(arr)
            break
    veh, vidx = _vehicles(vehicle, vehicles, veh_idx, N)
    ridx = _index(ref_idx, N, E, "experiments")
    k0a = np.zeros(N, np.int64) if k0 is None else np.asarray(k0, np.int64)
    nk = np.full(N, K1 - 1, np.int64) - k0a if steps is None else np.asarray(steps, np.int64)
    if np.any(k0a + nk > K1 - 1) or np.any(nk < 0) or np.any(k0a < 0):
        raise ValidationError(f"k0 + steps: expected within the {K1} samples of the experiment")
    x0a = np.zeros((0, 12)) if x0 is None else np.ascontiguousarray(x0, np.float64)
    dist, cur, nz, didx, rf = _environment(disturbance, current, None, K1, N, dist_idx)
    acc, fst, status, nrun = _new_outputs(N, 3, 5)
    rec = np.zeros((min(record, N), K1, kn.N_CREC))
    xend = np.zeros((N, 12))
    z1, z3, z4 = np.zeros(N), np.zeros((N, 3)), np.zeros((N, 4))
    eye = np.zeros((5, 6))
    _launch(
        kn.vehicle_kernel,
        int(np.sum(nk)) + N,
        1,
        z1,
        z1,
        z3,
        z3,
        z1,
        z1,
        np.ones(N),
        z4,
        z4,
        z1,
        z1,
        np.ones(N),
        np.zeros((6, 5)),
        eye,
        veh,
        vidx,
        ref,
        ridx,
        np.zeros((E, 3)),
        dist,
        didx,
        cur,
        nz,
        np.zeros(kn.N_RT),
        rf,
        _real(rf),
        np.full((1, 2), -1, np.int64),
        x0a,
        k0a,
        nk,
        dt,
        settings.substeps,
        METHODS[settings.method],
        settings.bound,
        rec,
        acc,
        fst,
        xend,
        status,
        nrun,
    )
    return xend, rec, status
