"""Grey-box system identification: the hydrodynamic parameters of Table 1 from logs.

The paper estimates its vehicle's unknown parameters with MATLAB's grey-box
tools (Table 1: initial guesses, NRMSE fit of the initial model "sim", of
``nlgreyest`` and of ``pem``, final estimates). This module does the same for
the models of Table 1's rows (:func:`get_model`: surge, heave, roll, pitch, yaw,
heading, diving), each a subsystem of the core model of eqs. (1)-(4) simulated
by the one engine, :func:`auvtune.engine.simulate_open_loop`:

* :class:`SimulationErrorEstimator` (like ``nlgreyest``): the parameters (and
  the measured states' initial values) minimise the error between the measured
  outputs and the model simulated from the measured inputs;
* :class:`PredictionErrorEstimator` (like ``pem``): the parameters minimise the
  k-step-ahead prediction error, each prediction started from the measured
  state (k = 1 by default).

Both use :func:`scipy.optimize.least_squares` (trust-region reflective, with
bounds), give standard errors and 95 % intervals from the Jacobian with the
noise variance estimated from the residuals, and check the Jacobian's rank
(SVD) to name, in words, the parameter directions the data do not determine.
Finite-difference Jacobian columns and k-step predictions are candidates of a
batched engine call, not separate simulations.

What the data can determine (docs/sysid.md): only the effective
masses and inertias ``m - X_udot``, ``I_z - N_rdot``... (m is fixed) and
``W z_b``; sway is never driven directly (eq. 9's Y row is zero), so its
derivatives appear only as ratios to ``m - Y_vdot``; from r and psi alone
``Y_r`` and ``N_v`` appear only as a product; ``M_w`` needs differential
vertical thrust (the diving model's input M). The default free sets are
identifiable; freeing both members of a pair is allowed, and then the
identifiable combination is estimated and reported.

Examples
--------
>>> from auvtune import sysid
>>> exp = sysid.experiment("surge", duration=60, noise=0.0, seed=1)
>>> est = sysid.SimulationErrorEstimator("surge").fit([exp])
>>> round(est.estimates_["X_u"], 6), round(est.estimates_["X_udot"], 6)
(-5.0, 2.0)
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import math
import time
import tomllib
from importlib import resources

import numba
import numpy as np
from scipy import stats
from scipy.optimize import least_squares

from .dynamics import FULL_STATE, thruster_matrix
from .engine import Settings, simulate_open_loop
from .errors import LogError, ValidationError
from .logs import FORCES, Experiment
from .thrusters import ThrustCurve, t200_16v
from .vehicle import SCHEMA, Vehicle, default_vehicle, vehicle_to_array

#: Stated realistic sensor noise (standard deviation, SI units): a DVL-class
#: velocity 0.01 m/s, a MEMS gyro 0.01 rad/s, an AHRS angle 0.5 degrees, a
#: pressure depth sensor 1 cm. Used by :func:`experiment` and the Table 1
#: reproduction; the estimators never assume it (they estimate the noise).
REALISTIC_NOISE = {
    "x_n": 0.1,
    "y_n": 0.1,
    "z_n": 0.01,
    "phi": math.radians(0.5),
    "theta": math.radians(0.5),
    "psi": math.radians(0.5),
    "u": 0.01,
    "v": 0.01,
    "w": 0.01,
    "p": 0.01,
    "q": 0.01,
    "r": 0.01,
}
EXCITATIONS = ("steps", "prbs", "multisine")
METHODS = ("sim", "pem")
#: Singular values below this fraction of the largest count as zero: the
#: central-difference Jacobian is accurate to about 1e-8 relative.
RANK_RTOL = 1e-6
#: Residual used for a candidate whose simulation diverged (rejects the step).
_PENALTY = 1e6
#: Engine calls with fewer simulated steps than this run on one thread (see _Problem._run).
_PARALLEL_MIN_STEPS = 400_000
_FORWARD_STEP = 1e-7
_CENTRAL_STEP = 1e-5
_VEHICLE_FIELDS = tuple(f for sec in SCHEMA.values() for f in sec)
_FIXED_ALWAYS = ("m", "g")


# ================================================================ BLAS threads
_BLAS_SET = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)
_BLAS_GET = (
    "scipy_openblas_get_num_threads64_",
    "scipy_openblas_get_num_threads",
    "openblas_get_num_threads64_",
    "openblas_get_num_threads",
)


@functools.lru_cache(maxsize=1)
def _openblas_handles() -> tuple:
    """(set, get) function pairs of every OpenBLAS loaded in this process (numpy's and scipy's)."""
    import ctypes

    paths = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                part = line.split()
                if len(part) >= 6 and "openblas" in part[-1].lower():
                    paths.add(part[-1])
    except OSError:  # not Linux: nothing to limit
        return ()
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sname, gname in zip(_BLAS_SET, _BLAS_GET):
            if hasattr(lib, sname) and hasattr(lib, gname):
                out.append((getattr(lib, sname), getattr(lib, gname)))
                break
    return tuple(out)


class _one_blas_thread:
    """Run a fit with single-threaded BLAS.

    Why: the engine's numba kernels run on an OpenMP pool; between two engine
    calls least_squares does its linear algebra in OpenBLAS, whose own threads
    keep spinning afterwards. On a 2-core machine the two pools then fight for
    the cores and a fit runs 3-5 times slower. The linear algebra here is on
    a tall, thin Jacobian, where more BLAS threads gain little.
    """

    def __enter__(self):
        np.dot(np.ones((2, 2)), np.ones((2, 2)))  # make sure numpy's BLAS is loaded
        self._saved = []
        for setf, getf in _openblas_handles():
            try:
                n = int(getf())
                setf(1)
                self._saved.append((setf, n))
            except Exception:  # noqa: BLE001 - an unexpected BLAS build: leave it alone
                continue
        return self

    def __exit__(self, *exc):
        for setf, n in self._saved:
            setf(n)
        return False


# ================================================================ model definitions
class _Expr:
    """A parameter expression such as ``Y_r * N_v / (m - Y_vdot)`` (+ - * / only)."""

    _NODES = (
        ast.Expression,
        ast.BinOp,
        ast.UnaryOp,
        ast.Name,
        ast.Constant,
        ast.Load,
        ast.Add,
        ast.Sub,
        ast.Mult,
        ast.Div,
        ast.USub,
        ast.UAdd,
    )

    def __init__(self, text: str):
        try:
            tree = ast.parse(text, mode="eval")
        except SyntaxError:
            raise ValidationError(
                f"expression {text!r}: expected arithmetic of parameter names"
            ) from None
        for node in ast.walk(tree):
            if not isinstance(node, self._NODES):
                raise ValidationError(
                    f"expression {text!r}: {type(node).__name__} not allowed: "
                    "expected + - * / of parameter names and numbers"
                )
        self.text = text
        self.names = frozenset(n.id for n in ast.walk(tree) if isinstance(n, ast.Name))
        self._code = compile(tree, "<combination>", "eval")

    def __call__(self, values: dict) -> float:
        return float(eval(self._code, {"__builtins__": {}}, values))  # noqa: S307 - AST checked above


@dataclasses.dataclass(frozen=True)
class Combination:
    """An identifiable quantity of a model: name, expression and why it is the identifiable one."""

    name: str
    expr: str
    why: str

    @functools.cached_property
    def _e(self) -> _Expr:
        return _Expr(self.expr)

    @property
    def variables(self) -> frozenset:
        return self._e.names

    def value(self, params: dict) -> float:
        return self._e(params)


@dataclasses.dataclass(frozen=True)
class GreyBoxModel:
    """One row of Table 1 as a grey-box model (data: ``data/sysid_models.toml``).

    Attributes
    ----------
    name, title, equations : str
    inputs : tuple of str
        Generalised forces (X, Y, Z, K, M, N) that drive it; the others are 0.
    states : tuple of str
        Dynamic states of the reduced model.
    outputs : tuple of str
        Measured outputs.
    parameters : tuple of str
        Vehicle fields a user may free.
    free : tuple of str
        Default free set (identifiable).
    overrides : dict
        Vehicle fields fixed to make the 6-DOF model the row's reduced model.
    combinations : tuple of Combination
    excitation : dict
        Default experiment: ``amplitude`` per input, ``hold`` (s), ``band`` (Hz), ``duration`` (s).
    table1 : dict
        The paper's row: ``params``, ``initial``, ``final``, ``fit``.
    """

    name: str
    title: str
    equations: str
    inputs: tuple
    states: tuple
    outputs: tuple
    parameters: tuple
    free: tuple
    overrides: dict
    combinations: tuple
    excitation: dict
    table1: dict


def _check_model(name: str, d: dict) -> GreyBoxModel:
    where = f"sysid_models.toml: {name}"
    for key in (
        "title",
        "inputs",
        "states",
        "outputs",
        "parameters",
        "free",
        "excitation",
        "table1",
    ):
        if key not in d:
            raise ValidationError(f"{where}: missing key '{key}'")
    for i in d["inputs"]:
        if i not in FORCES:
            raise ValidationError(f"{where}.inputs: {i!r}: expected one of {', '.join(FORCES)}")
    for s in list(d["states"]) + list(d["outputs"]):
        if s not in FULL_STATE:
            raise ValidationError(f"{where}: state {s!r}: expected one of {', '.join(FULL_STATE)}")
    for p in list(d["parameters"]) + list(d.get("overrides", {})):
        if p not in _VEHICLE_FIELDS or p in _FIXED_ALWAYS:
            raise ValidationError(
                f"{where}: parameter {p!r}: expected a vehicle field other than m, g"
            )
    for p in d["free"]:
        if p not in d["parameters"]:
            raise ValidationError(f"{where}.free: {p!r}: expected one of its parameters")
    combos = tuple(Combination(c["name"], c["expr"], c["why"]) for c in d.get("combinations", ()))
    for c in combos:
        unknown = c.variables - set(_VEHICLE_FIELDS) - {"W"}
        if unknown:
            raise ValidationError(
                f"{where}: combination {c.name!r}: unknown names {sorted(unknown)}"
            )
    return GreyBoxModel(
        name=name,
        title=d["title"],
        equations=d.get("equations", ""),
        inputs=tuple(d["inputs"]),
        states=tuple(d["states"]),
        outputs=tuple(d["outputs"]),
        parameters=tuple(d["parameters"]),
        free=tuple(d["free"]),
        overrides=dict(d.get("overrides", {})),
        combinations=combos,
        excitation=dict(d["excitation"]),
        table1=dict(d["table1"]),
    )


@functools.lru_cache(maxsize=1)
def _models() -> dict:
    text = resources.files("auvtune.data").joinpath("sysid_models.toml").read_text()
    return {k: _check_model(k, v) for k, v in tomllib.loads(text).items()}


def model_names() -> tuple:
    """Names of the models, in Table 1's order."""
    return tuple(_models())


def get_model(name) -> GreyBoxModel:
    """The grey-box model of one Table 1 row (``surge``, ``heave``, ``roll``, ``pitch``,
    ``yaw``, ``heading``, ``diving``)."""
    if isinstance(name, GreyBoxModel):
        return name
    m = _models()
    if name not in m:
        raise ValidationError(f"model = {name!r}: expected one of {', '.join(m)}")
    return m[name]


def _namespace(params: dict) -> dict:
    ns = dict(params)
    ns["W"] = params["m"] * params["g"]
    return ns


# ================================================================ fit measure
def fit_percent(y, yhat) -> np.ndarray | float:
    """NRMSE fit in percent, as MATLAB's ``compare``: ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``.

    Per column for 2-D input (one value per output). 100 is a perfect fit, 0 is
    no better than the mean, and it is unbounded below (Table 1's -16.8 %).
    A constant output gives NaN (the measure is undefined).
    """
    y = np.asarray(y, float)
    yh = np.asarray(yhat, float)
    if y.shape != yh.shape:
        raise ValidationError(
            f"fit_percent: shapes {y.shape} and {yh.shape}: expected equal shapes"
        )
    num = np.linalg.norm(y - yh, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, 100.0 * (1.0 - num / np.where(den > 0, den, 1.0)), np.nan)
    return float(out) if out.ndim == 0 else out


# ================================================================ experiments
def _lfsr_prbs(n_bits: int, rng) -> np.ndarray:
    """Maximum-length binary sequence (x^10 + x^7 + 1, period 1023) as +-1, random start."""
    state = int(rng.integers(1, 1 << 10))
    out = np.empty(n_bits)
    for i in range(n_bits):
        bit = ((state >> 9) ^ (state >> 6)) & 1
        state = ((state << 1) | bit) & 0x3FF
        out[i] = 1.0 if bit else -1.0
    return out


def excitation_signal(
    kind: str, t: np.ndarray, amplitude: float, hold: float, band, rng
) -> np.ndarray:
    """An input signal sampled at ``t``.

    * ``steps``: piecewise constant, levels from {-1, -1/2, 0, 1/2, 1} x amplitude,
      each held 0.5..1.5 x ``hold`` seconds;
    * ``prbs``: a maximum-length pseudo-random binary sequence of +-amplitude
      with a bit time of ``hold / 2``;
    * ``multisine``: 12 sines log-spaced over ``band`` (Hz) with random phases,
      scaled to peak ``amplitude``.
    """
    n = t.shape[0]
    T = float(t[-1] - t[0]) if n > 1 else 0.0
    if kind == "steps":
        levels = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
        out = np.empty(n)
        t0, last = 0.0, None
        k = 0
        while k < n:
            d = hold * rng.uniform(0.5, 1.5)
            lv = rng.choice(levels)
            while lv == last:
                lv = rng.choice(levels)
            last = lv
            j = int(np.searchsorted(t, t[0] + t0 + d - 1e-12))
            out[k : max(j, k + 1)] = lv * amplitude
            k = max(j, k + 1)
            t0 += d
        return out
    if kind == "prbs":
        tb = hold / 2.0
        nb = int(T // tb) + 2
        bits = _lfsr_prbs(nb, rng)
        return amplitude * bits[np.minimum(((t - t[0]) // tb).astype(int), nb - 1)]
    if kind == "multisine":
        lo, hi = float(band[0]), float(band[1])
        freqs = np.geomspace(lo, hi, 12)
        ph = rng.uniform(0, 2 * np.pi, freqs.size)
        s = np.sum(np.cos(2 * np.pi * freqs[None, :] * (t[:, None] - t[0]) + ph[None, :]), axis=1)
        return amplitude * s / np.max(np.abs(s))
    raise ValidationError(f"excitation = {kind!r}: expected one of {', '.join(EXCITATIONS)}")


def noise_levels(noise, outputs) -> dict:
    """Resolve a noise specification: ``"realistic"``, one std for every output (SI
    units), or a dict ``{output: std}`` (missing outputs get 0)."""
    if isinstance(noise, str):
        s = noise.strip()
        if s == "realistic":
            return {o: REALISTIC_NOISE[o] for o in outputs}
        if "=" in s:
            out = {o: 0.0 for o in outputs}
            for part in s.split(","):
                k, _, v = part.partition("=")
                k = k.strip()
                if k not in outputs:
                    raise ValidationError(
                        f"noise {part!r}: output {k!r}: expected one of {', '.join(outputs)}"
                    )
                try:
                    out[k] = float(v)
                except ValueError:
                    raise ValidationError(f"noise {part!r}: expected OUTPUT=STD") from None
            noise = out
        else:
            try:
                noise = float(s)
            except ValueError:
                raise ValidationError(
                    f"noise = {noise!r}: expected a number, 'realistic' or OUTPUT=STD,..."
                ) from None
    if isinstance(noise, dict):
        out = {o: float(noise.get(o, 0.0)) for o in outputs}
    else:
        out = {o: float(noise) for o in outputs}
    for o, v in out.items():
        if not (math.isfinite(v) and v >= 0):
            raise ValidationError(f"noise {o} = {v!r}: expected a non-negative standard deviation")
    return out


def _model_vehicle(vehicle: Vehicle, model: GreyBoxModel, values: dict | None = None) -> Vehicle:
    """The vehicle with the model's overrides and some parameter values (not validated:
    identification may visit values a vehicle file would refuse)."""
    return dataclasses.replace(vehicle, **{**(values or {}), **model.overrides})


def experiment(
    model,
    vehicle: Vehicle | None = None,
    *,
    excitation: str = "prbs",
    duration: float | None = None,
    rate: float = 50.0,
    noise="realistic",
    seed: int = 0,
    amplitude: dict | None = None,
    pwm: bool = False,
    curve: ThrustCurve | None = None,
    substeps: int = 4,
) -> Experiment:
    """A synthetic experiment: excite a model, simulate it, add sensor noise.

    Parameters
    ----------
    model : str or GreyBoxModel
        Which Table 1 row; its inputs are excited, its outputs recorded.
    vehicle : Vehicle, optional
        The "true" vehicle (default: the paper's, i.e. Table 1's final estimates).
    excitation : {"steps", "prbs", "multisine"}
        See :func:`excitation_signal`; each input gets an independent signal.
    duration, rate : float
        Length (s; default the model's) and sampling rate (Hz).
    noise : "realistic", float or dict
        Sensor noise standard deviations (:func:`noise_levels`; ``REALISTIC_NOISE``).
    seed : int
        Seeds the excitation and the noise.
    amplitude : dict, optional
        Input amplitudes (N, N m) replacing the model's defaults.
    pwm : bool
        Apply the thrust the five thrusters make from whole-microsecond PWM
        commands (T200 curve) instead of the exact demanded forces, so that a
        log written with PWM columns reproduces the simulated forces.
    substeps : int
        RK4 steps per sample for the "true" plant (the estimators use 1): the
        data are not made by the estimators' own discretisation.

    Returns
    -------
    Experiment
        ``truth`` holds the true parameters, the noise-free outputs and the noise levels.
    """
    m = get_model(model)
    v = vehicle or default_vehicle()
    if not (math.isfinite(rate) and rate > 0):
        raise ValidationError(f"rate = {rate!r}: expected a positive sampling rate (Hz)")
    duration = float(m.excitation["duration"] if duration is None else duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValidationError(f"duration = {duration!r}: expected a positive duration (s)")
    dt = 1.0 / rate
    K = int(round(duration * rate))
    if K + 1 < 20:
        raise ValidationError(f"duration x rate = {K + 1} samples: expected at least 20")
    t = np.arange(K + 1) * dt
    amps = dict(m.excitation["amplitude"])
    for k, a in (amplitude or {}).items():
        if k not in m.inputs:
            raise ValidationError(
                f"amplitude {k!r}: expected one of the model's inputs {', '.join(m.inputs)}"
            )
        amps[k] = float(a)
    ss = np.random.SeedSequence(int(seed))
    streams = [np.random.default_rng(s) for s in ss.spawn(len(m.inputs) + 1)]
    tau = np.zeros((K + 1, 6))
    for i, name in enumerate(m.inputs):
        tau[:, FORCES.index(name)] = excitation_signal(
            excitation, t, amps[name], m.excitation["hold"], m.excitation["band"], streams[i]
        )
    if pwm:
        from .allocation import allocation_matrix

        curve = curve or t200_16v()
        f = tau @ allocation_matrix(v).T
        f = curve.thrust(np.rint(curve.pwm(f)))
        tau = f @ thruster_matrix(v).T
    applied = np.zeros_like(tau)
    idx = [FORCES.index(i) for i in m.inputs]
    applied[:, idx] = tau[:, idx]  # the model is the subsystem driven by its own inputs
    truev = _model_vehicle(v, m)
    _, rec, status = simulate_open_loop(
        truev, applied[None], dt, record=1, settings=Settings(dt=dt, substeps=substeps, bound=1e8)
    )
    if status[0] != 0:
        raise ValidationError(
            f"experiment {m.name}: the simulation diverged: expected smaller input amplitudes"
        )
    states = rec[0, :, :12]
    sig = noise_levels(noise, m.outputs)
    rng = streams[-1]
    outs, clean = {}, {}
    for o in m.outputs:
        y = states[:, FULL_STATE.index(o)].copy()
        clean[o] = y
        outs[o] = y + sig[o] * rng.standard_normal(K + 1)
    truth = {
        "parameters": {p: getattr(v, p) for p in m.parameters},
        "overrides": dict(m.overrides),
        "outputs": clean,
        "noise_std": sig,
        "excitation": excitation,
        "seed": int(seed),
        "amplitude": amps,
        "vehicle": v.name,
    }
    return Experiment(
        t=t,
        tau=tau,
        outputs=outs,
        truth=truth,
        source=f"synthetic {m.name} ({excitation}, {duration:g} s at {rate:g} Hz, seed {seed})",
    )


# ================================================================ the problem (engine interface)
class _Problem:
    """Data of a model and its experiments, arranged for batched engine calls."""

    def __init__(self, model: GreyBoxModel, base: Vehicle, free: list, exps: list, substeps: int):
        if not exps:
            raise ValidationError("experiments = []: expected at least one experiment")
        self.model, self.base, self.free = model, base, list(free)
        dt = exps[0].dt
        for e in exps:
            e.check()
            if abs(e.dt - dt) > 1e-9 * dt:
                raise ValidationError(
                    f"{e.source}: sample interval {e.dt:g} s: expected the same as "
                    f"{exps[0].source} ({dt:g} s)"
                )
            for o in model.outputs:
                if o not in e.outputs:
                    raise LogError(
                        f"{e.source}: no output '{o}': expected the outputs of model "
                        f"{model.name} ({', '.join(model.outputs)})"
                    )
        self.dt = dt
        self.E = len(exps)
        self.K = np.array([e.samples - 1 for e in exps], np.int64)
        self.K1 = int(self.K.max()) + 1
        self.tau = np.zeros((self.E, self.K1, 6))
        idx = [FORCES.index(i) for i in model.inputs]
        for e, ex in enumerate(exps):
            self.tau[e, : ex.samples, idx] = ex.tau[:, idx].T
        self.outputs = model.outputs
        self.ny = len(self.outputs)
        self.out_idx = np.array([FULL_STATE.index(o) for o in self.outputs])
        self.y = [np.column_stack([ex.outputs[o] for o in self.outputs]) for ex in exps]
        meas = [s for s in model.states if s in self.outputs]
        self.meas_names = meas
        self.meas_idx = np.array([FULL_STATE.index(s) for s in meas], np.int64)
        self.meas_cols = np.array([self.outputs.index(s) for s in meas], np.int64)
        self.latent_idx = np.array(
            [FULL_STATE.index(s) for s in model.states if s not in self.outputs], np.int64
        )
        self.Xmeas = []
        for y in self.y:
            X = np.zeros((y.shape[0], 12))
            X[:, self.meas_idx] = y[:, self.meas_cols]
            self.Xmeas.append(X)
        self.settings = Settings(dt=dt, substeps=substeps, bound=1e8)
        pooled = np.vstack(self.y)
        floor = np.array([1e-3 * REALISTIC_NOISE[o] for o in self.outputs])
        self.y_std = np.maximum(pooled.std(axis=0), floor)
        self.noise_floor = np.array([1e-9 * REALISTIC_NOISE[o] for o in self.outputs])
        self.sources = [e.source for e in exps]
        self.n_calls = 0
        self.n_steps = 0
        self.n_candidates = 0

    # -- engine -------------------------------------------------------------
    def rows(self, thetas) -> np.ndarray:
        thetas = np.atleast_2d(thetas)
        out = np.empty((thetas.shape[0], 23))
        for s, th in enumerate(thetas):
            out[s] = vehicle_to_array(
                dataclasses.replace(self.base, **dict(zip(self.free, map(float, th))))
            )
        return out

    def _run(self, rows, veh_idx, ref_idx, x0, k0, steps, record):
        work = int(np.sum(steps))
        self.n_calls += 1
        self.n_steps += work
        self.n_candidates += len(veh_idx)
        # A fit makes hundreds of small engine calls. The kernels' parallel region
        # needs every pool thread scheduled; on a busy 2-core machine that costs a
        # scheduler time slice (10-20 ms) per call, far more than a small batch's
        # work (~1 ms), so small batches run on one thread.
        threads = numba.get_num_threads()
        if work < _PARALLEL_MIN_STEPS and threads > 1:
            numba.set_num_threads(1)
        try:
            with np.errstate(all="ignore"):
                return simulate_open_loop(
                    self.base,
                    self.tau,
                    self.dt,
                    x0=x0,
                    k0=k0,
                    steps=steps,
                    ref_idx=ref_idx,
                    settings=self.settings,
                    vehicles=rows,
                    veh_idx=veh_idx,
                    record=record,
                )
        finally:
            numba.set_num_threads(threads)

    def x0_vector(self, e: int, x0p) -> np.ndarray:
        x = np.zeros(12)
        x[self.meas_idx] = x0p
        return x

    def simulate(self, rows, cand_set, cand_exp, cand_x0):
        """Full-length simulations; returns outputs (C, K1, ny), latent states (C, K1, nl), ok (C,)."""
        C = len(cand_set)
        out = np.zeros((C, self.K1, self.ny))
        lat = np.zeros((C, self.K1, len(self.latent_idx)))
        ok = np.zeros(C, bool)
        per = max(1, int(4e7 // (self.K1 * 20)))  # keep the engine's record under ~320 MB
        for a in range(0, C, per):
            b = min(C, a + per)
            _, rec, status = self._run(
                rows,
                np.asarray(cand_set[a:b], np.int64),
                np.asarray(cand_exp[a:b], np.int64),
                np.asarray(cand_x0[a:b]),
                np.zeros(b - a, np.int64),
                self.K[np.asarray(cand_exp[a:b])],
                b - a,
            )
            out[a:b] = rec[:, :, self.out_idx]
            if len(self.latent_idx):
                lat[a:b] = rec[:, :, self.latent_idx]
            ok[a:b] = status == 0
        return out, lat, ok

    def n_simulations(self) -> float:
        """Simulated sample intervals expressed as full-length simulations of all experiments."""
        return self.n_steps / max(1, int(np.sum(self.K)))


# ---------------------------------------------------------------- simulation-error residuals
class _SimResidual:
    """r(z) = w (y - y_sim), z = (theta, x0 of the measured states per experiment)."""

    def __init__(
        self, prob: _Problem, weights, theta_fixed=None, x0_mode="estimate", x0_fixed=None
    ):
        self.p = prob
        self.w = np.asarray(weights, float)
        self.P = len(prob.free)
        self.nm = len(prob.meas_idx)
        self.x0_mode = x0_mode
        self.theta_fixed = theta_fixed  # only x0 free when given
        self.x0_fixed = x0_fixed
        self._cache = None
        sizes = [(k + 1) * prob.ny for k in prob.K]
        self.off = np.concatenate([[0], np.cumsum(sizes)])
        self.m = int(self.off[-1])

    # z <-> (theta, x0)
    def split(self, z):
        if self.theta_fixed is not None:
            theta, x0 = self.theta_fixed, z
        else:
            theta, x0 = z[: self.P], z[self.P :]
        if self.x0_mode == "estimate":
            x0s = [
                self.p.x0_vector(e, x0[e * self.nm : (e + 1) * self.nm]) for e in range(self.p.E)
            ]
        elif self.x0_mode == "given":
            x0s = [self.p.x0_vector(e, self.x0_fixed[e]) for e in range(self.p.E)]
        elif self.x0_mode == "measured":
            x0s = [self.p.Xmeas[e][0].copy() for e in range(self.p.E)]
        else:
            x0s = [np.zeros(12) for _ in range(self.p.E)]
        return np.asarray(theta, float), x0s

    def n_theta_free(self):
        return 0 if self.theta_fixed is not None else self.P

    def _resid(self, out_c, e):
        k1 = self.p.K[e] + 1
        return ((self.p.y[e] - out_c[:k1]) * self.w).ravel()

    def _assemble(self, rows, cands):
        """cands: list of (set index, experiment, x0 vector)."""
        cs = np.array([c[0] for c in cands], np.int64)
        ce = np.array([c[1] for c in cands], np.int64)
        cx = np.array([c[2] for c in cands])
        return self.p.simulate(rows, cs, ce, cx)

    def __call__(self, z):
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        theta, x0s = self.split(z)
        rows = self.p.rows(theta[None])
        out, _, ok = self._assemble(rows, [(0, e, x0s[e]) for e in range(self.p.E)])
        r = np.empty(self.m)
        for e in range(self.p.E):
            r[self.off[e] : self.off[e + 1]] = self._resid(out[e], e) if ok[e] else _PENALTY
        self._cache = (key, r, out)
        return r

    def outputs(self, z):
        self(z)
        return self._cache[2]

    def jacobian(self, z, central=False, scale=None):
        theta, x0s = self.split(z)
        P = self.n_theta_free()
        nz = z.size
        rel = _CENTRAL_STEP if central else _FORWARD_STEP
        sc = np.ones(nz) if scale is None else scale
        h = rel * np.maximum(np.abs(z), sc)
        signs = (1.0, -1.0) if central else (1.0,)
        thetas = [theta]
        cands = []
        cols = []  # (column, sign, candidate indices, experiments)
        for j in range(P):
            for sg in signs:
                th = theta.copy()
                th[j] += sg * h[j]
                thetas.append(th)
                s = len(thetas) - 1
                idx = list(range(len(cands), len(cands) + self.p.E))
                cands += [(s, e, x0s[e]) for e in range(self.p.E)]
                cols.append((j, sg, idx, list(range(self.p.E))))
        if self.x0_mode == "estimate":
            for e in range(self.p.E):
                for i in range(self.nm):
                    j = P + e * self.nm + i
                    for sg in signs:
                        x = x0s[e].copy()
                        x[self.p.meas_idx[i]] += sg * h[j]
                        cols.append((j, sg, [len(cands)], [e]))
                        cands.append((0, e, x))
        base = None
        if not central:
            base = self(z)
        rows = self.p.rows(np.array(thetas))
        out, _, ok = self._assemble(rows, cands)
        J = np.zeros((self.m, nz))
        plus = {}
        for j, sg, idx, exps in cols:
            block = np.zeros(self.m)
            good = True
            for c, e in zip(idx, exps):
                if not ok[c]:
                    good = False
                    break
                block[self.off[e] : self.off[e + 1]] = self._resid(out[c], e)
            if not good:
                continue
            if central:
                if sg > 0:
                    plus[j] = (block, exps)
                else:
                    bp, _ = plus.pop(j, (None, None))
                    if bp is not None:
                        J[:, j] = (bp - block) / (2 * h[j])
            else:
                d = np.zeros(self.m)
                for e in exps:
                    sl = slice(self.off[e], self.off[e + 1])
                    d[sl] = block[sl] - base[sl]
                J[:, j] = d / h[j]
        # an x0 column touches one experiment only: the rows of the others stay exactly zero
        return J


# ---------------------------------------------------------------- prediction-error residuals
class _PemResidual:
    """r(theta) = w (y[k0 + k] - prediction from the measured state at k0), k = horizon.

    States that are not measured (sway v of the heading model) come from the
    model's own simulation with the same parameters.
    """

    def __init__(self, prob: _Problem, weights, horizon: int):
        self.p = prob
        self.w = np.asarray(weights, float)
        self.k = int(horizon)
        if np.any(prob.K < self.k):
            raise ValidationError(
                f"horizon = {horizon}: expected fewer steps than an experiment has samples"
            )
        self.P = len(prob.free)
        self.n0 = [int(K - self.k + 1) for K in prob.K]  # predictions per experiment
        sizes = [n * prob.ny for n in self.n0]
        self.off = np.concatenate([[0], np.cumsum(sizes)])
        self.m = int(self.off[-1])
        self._cache = None

    def _predict(self, thetas):
        """Residual vectors (S, m) and ok flags (S,) for parameter sets ``thetas``."""
        p = self.p
        S = thetas.shape[0]
        rows = p.rows(thetas)
        lat = None
        if len(p.latent_idx):
            cs = np.repeat(np.arange(S), p.E)
            ce = np.tile(np.arange(p.E), S)
            cx = np.array([p.Xmeas[e][0] for e in ce])
            _, lat, okl = p.simulate(rows, cs, ce, cx)
        else:
            okl = np.ones(S * p.E, bool)
        veh, ref, k0s, x0s = [], [], [], []
        for s in range(S):
            for e in range(p.E):
                n = self.n0[e]
                X = p.Xmeas[e][:n].copy()
                if lat is not None:
                    X[:, p.latent_idx] = lat[s * p.E + e, :n]
                veh.append(np.full(n, s))
                ref.append(np.full(n, e))
                k0s.append(np.arange(n))
                x0s.append(X)
        veh = np.concatenate(veh)
        ref = np.concatenate(ref)
        k0 = np.concatenate(k0s)
        x0 = np.concatenate(x0s)
        xend, _, status = p._run(rows, veh, ref, x0, k0, np.full(veh.size, self.k, np.int64), 0)
        pred = xend[:, p.out_idx]
        R = np.empty((S, self.m))
        ok = np.ones(S, bool)
        pos = 0
        for s in range(S):
            for e in range(p.E):
                n = self.n0[e]
                sl = slice(pos, pos + n)
                pos += n
                bad = np.any(status[sl] != 0) or not okl[s * p.E + e]
                if bad:
                    ok[s] = False
                    R[s, self.off[e] : self.off[e + 1]] = _PENALTY
                    continue
                R[s, self.off[e] : self.off[e + 1]] = (
                    (p.y[e][self.k :] - pred[sl]) * self.w
                ).ravel()
        return R, ok

    def __call__(self, z):
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        R, _ = self._predict(np.asarray(z, float)[None])
        self._cache = (key, R[0])
        return R[0]

    def jacobian(self, z, central=False, scale=None):
        z = np.asarray(z, float)
        P = z.size
        rel = _CENTRAL_STEP if central else _FORWARD_STEP
        sc = np.ones(P) if scale is None else scale
        h = rel * np.maximum(np.abs(z), sc)
        sets = []
        for j in range(P):
            for sg in (1.0, -1.0) if central else (1.0,):
                th = z.copy()
                th[j] += sg * h[j]
                sets.append(th)
        R, ok = self._predict(np.array(sets))
        J = np.zeros((self.m, P))
        if central:
            for j in range(P):
                if ok[2 * j] and ok[2 * j + 1]:
                    J[:, j] = (R[2 * j] - R[2 * j + 1]) / (2 * h[j])
        else:
            base = self(z)
            for j in range(P):
                if ok[j]:
                    J[:, j] = (R[j] - base) / h[j]
        return J


# ================================================================ identifiability
def _components(mask_idx, P, tol=1e-4):
    """Connected groups of parameters that share null directions."""
    n = len(mask_idx)
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in range(n):
        for b in range(a + 1, n):
            if abs(P[mask_idx[a], mask_idx[b]]) > tol:
                parent[find(a)] = find(b)
    groups = {}
    for a in range(n):
        groups.setdefault(find(a), []).append(mask_idx[a])
    return list(groups.values())


def _analyse(J, r, names, scale, n_theta, model, params_ns, free, lb, ub, z):
    """Rank check, covariance and words for the directions the data do not determine.

    ``J`` is the weighted Jacobian at the optimum, ``scale`` the parameter
    scales: singular values are those of ``J diag(scale)`` (relative changes).
    """
    m, nz = J.shape
    Js = J * scale[None, :]
    colnorm = np.linalg.norm(Js, axis=0)
    U, s, Vt = np.linalg.svd(Js, full_matrices=False)
    smax = s[0] if s.size and s[0] > 0 else 1.0
    rank = int(np.sum(s > RANK_RTOL * smax))
    dof = max(m - rank, 1)
    s2 = float(r @ r) / dof
    V = Vt.T
    Vk = V[:, :rank]
    Cs = s2 * (Vk / s[:rank] ** 2) @ Vk.T  # pseudo-inverse covariance, scaled coordinates
    C = Cs * np.outer(scale, scale)
    null = V[:, rank:]
    Pnull = null @ null.T
    involved = np.linalg.norm(null, axis=1) > 1e-4 if null.size else np.zeros(nz, bool)
    se = np.sqrt(np.maximum(np.diag(C), 0.0))
    se[involved] = np.inf
    tq = float(stats.t.ppf(0.975, dof))
    messages, directions = [], []
    zero_effect = [j for j in range(nz) if colnorm[j] <= RANK_RTOL * smax]
    for j in zero_effect:
        messages.append(
            f"{names[j]} is not identifiable: it has no effect on the outputs at the estimate "
            "(the inputs never excite it, or the fit ended where it drops out, such as a coupling "
            "pair at zero: check that the experiment drives this axis, try other initial values)"
        )
        directions.append(
            {
                "parameters": [names[j]],
                "direction": {names[j]: 1.0},
                "kind": "no effect",
                "text": messages[-1],
            }
        )
    # identifiable quantities of the model and their uncertainty (delta method)
    combos = {}
    for c in model.combinations:
        vars_free = [v for v in c.variables if v in free]
        if not vars_free:
            continue
        val = c.value(params_ns)
        g = np.zeros(nz)
        for v in vars_free:
            j = free.index(v)
            hj = 1e-6 * max(abs(params_ns[v]), scale[j])
            up, dn = dict(params_ns), dict(params_ns)
            up[v] += hj
            dn[v] -= hj
            g[j] = (c.value(_namespace(up)) - c.value(_namespace(dn))) / (2 * hj)
        gs = g * scale
        leak = np.linalg.norm(null.T @ gs) / max(np.linalg.norm(gs), 1e-300) if null.size else 0.0
        ident = leak < 1e-4
        var = float(g @ C @ g) if ident else np.inf
        sd = math.sqrt(max(var, 0.0)) if ident else math.inf
        combos[c.name] = {
            "estimate": val,
            "std_error": sd,
            "conf_int": (val - tq * sd, val + tq * sd),
            "identifiable": bool(ident),
            "variables": sorted(c.variables),
            "why": c.why,
        }
    cand = [j for j in np.flatnonzero(involved) if j not in zero_effect]
    for grp in _components(cand, Pnull):
        gnames = [names[j] for j in grp]
        sub = null[grp]
        dim = int(np.linalg.matrix_rank(sub, tol=1e-6)) if sub.size else 0
        if len(grp) == 1:
            messages.append(
                f"{gnames[0]} is not identifiable: the outputs do not depend on it "
                "independently of the other parameters"
            )
            directions.append(
                {
                    "parameters": gnames,
                    "direction": {gnames[0]: 1.0},
                    "kind": "null",
                    "text": messages[-1],
                }
            )
            continue
        # the dominant null direction restricted to the group, in parameter units
        u, sv, vt = np.linalg.svd(sub, full_matrices=False)
        d = u[:, 0] * scale[grp]
        d = d / d[np.argmax(np.abs(d))]
        dirtext = ", ".join(f"{n} {x:+.3g}" for n, x in zip(gnames, d))
        related = [
            k for k, v in combos.items() if v["identifiable"] and set(v["variables"]) & set(gnames)
        ]
        why = "; ".join(combos[k]["why"] for k in related)
        text = (
            f"not identifiable: {', '.join(gnames)} cannot be told apart"
            + (f" ({dim} directions)" if dim > 1 else "")
            + f": moving them together ({dirtext}, any multiple) leaves every output unchanged; "
            + (
                f"the data determine only {', '.join(related)} ({why})"
                if related
                else "the data determine only a combination of them"
            )
        )
        messages.append(text)
        directions.append(
            {
                "parameters": gnames,
                "direction": dict(zip(gnames, map(float, d))),
                "kind": "null",
                "dimension": dim,
                "text": text,
            }
        )
    for j in range(min(n_theta, nz)):
        if involved[j] or j in zero_effect:
            continue
        lo, hi = z[j] - tq * se[j], z[j] + tq * se[j]
        if abs(se[j]) > abs(z[j]) and se[j] > 0:
            messages.append(
                f"{names[j]} is poorly determined: {z[j]:.4g} +- {se[j]:.2g} (95 % interval "
                f"{lo:.3g} .. {hi:.3g}); the data barely excite it"
            )
        if (np.isfinite(lb[j]) and z[j] - lb[j] <= 1e-9 * max(abs(z[j]), scale[j])) or (
            np.isfinite(ub[j]) and ub[j] - z[j] <= 1e-9 * max(abs(z[j]), scale[j])
        ):
            messages.append(
                f"{names[j]} = {z[j]:.4g} is at its bound: its interval is not meaningful"
            )
    ident = {names[j]: bool(not involved[j] and j not in zero_effect) for j in range(nz)}
    return (
        {
            "rank": rank,
            "n_parameters": nz,
            "singular_values": (s / smax).tolist(),
            "condition_number": float(smax / s[rank - 1]) if rank else math.inf,
            "identifiable": ident,
            "directions": directions,
            "messages": messages,
        },
        C,
        se,
        tq,
        s2,
        combos,
        null,
    )


# ================================================================ estimators
class _GreyBoxEstimator:
    """Common machinery of the two estimators (scikit-learn style: ``fit`` then the
    learned attributes ending in ``_``)."""

    method = ""

    def __init__(
        self,
        model="surge",
        *,
        vehicle: Vehicle | None = None,
        free=None,
        bounds=None,
        initial=None,
        noise_std=None,
        substeps: int = 1,
        max_nfev: int = 200,
        reweight: bool = True,
    ):
        self.model = model
        self.vehicle = vehicle
        self.free = free
        self.bounds = bounds
        self.initial = initial
        self.noise_std = noise_std
        self.substeps = substeps
        self.max_nfev = max_nfev
        self.reweight = reweight

    def get_params(self) -> dict:
        return {
            k: getattr(self, k)
            for k in (
                "model",
                "vehicle",
                "free",
                "bounds",
                "initial",
                "noise_std",
                "substeps",
                "max_nfev",
                "reweight",
            )
        }

    # -- set-up ----------------------------------------------------------------
    def _setup(self, experiments):
        model = get_model(self.model)
        exps = [experiments] if isinstance(experiments, Experiment) else list(experiments)
        vehicle = self.vehicle or default_vehicle()
        free = list(model.free if self.free is None else self.free)
        if not free:
            raise ValidationError("free = []: expected at least one free parameter")
        for p in free:
            if p not in model.parameters:
                raise ValidationError(
                    f"free parameter {p!r}: expected one of model {model.name}'s "
                    f"parameters ({', '.join(model.parameters)})"
                )
        if len(set(free)) != len(free):
            raise ValidationError(f"free = {free}: expected each parameter once")
        init = {p: getattr(vehicle, p) for p in model.parameters}
        for k, v in (self.initial or {}).items():
            if k not in model.parameters:
                raise ValidationError(
                    f"initial {k!r}: expected one of model {model.name}'s parameters "
                    f"({', '.join(model.parameters)})"
                )
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValidationError(f"initial {k} = {v!r}: expected a finite number")
            init[k] = float(v)
        lb = np.full(len(free), -np.inf)
        ub = np.full(len(free), np.inf)
        for k, b in (self.bounds or {}).items():
            if k not in free:
                raise ValidationError(
                    f"bound on {k!r}: expected a free parameter ({', '.join(free)})"
                )
            lo, hi = float(b[0]), float(b[1])
            if not lo < hi:
                raise ValidationError(f"bound on {k} = ({lo}, {hi}): expected lower < upper")
            j = free.index(k)
            lb[j], ub[j] = lo, hi
            if not lo <= init[k] <= hi:
                raise ValidationError(
                    f"initial {k} = {init[k]!r}: expected within its bounds ({lo}, {hi})"
                )
        base = _model_vehicle(vehicle, model, {k: v for k, v in init.items() if k not in free})
        prob = _Problem(model, base, free, exps, self.substeps)
        theta0 = np.array([init[p] for p in free])
        if self.noise_std is not None:
            sig = noise_levels(self.noise_std, model.outputs)
            if any(v <= 0 for v in sig.values()):
                raise ValidationError(
                    f"noise_std = {self.noise_std!r}: expected a positive std for every output"
                )
            self._fixed_w = 1.0 / np.array([sig[o] for o in model.outputs])
        else:
            self._fixed_w = None
        self._model, self._vehicle, self._free, self._init = model, vehicle, free, init
        self._prob, self._theta0, self._lb, self._ub = prob, theta0, lb, ub
        self._theta_scale = np.where(theta0 != 0, np.abs(theta0), 1.0)
        return prob

    def _weights0(self, prob):
        return self._fixed_w if self._fixed_w is not None else 1.0 / prob.y_std

    def _residual_std(self, prob, r, w, offsets):
        """Raw RMS of each output's residual (the noise estimate)."""
        sq = np.zeros(prob.ny)
        n = 0
        for e in range(prob.E):
            blk = r[offsets[e] : offsets[e + 1]].reshape(-1, prob.ny) / w
            sq += np.sum(blk**2, axis=0)
            n += blk.shape[0]
        return np.sqrt(sq / max(n, 1))

    def _solve(self, fun, z0, scale, lb, ub):
        res = least_squares(
            fun,
            z0,
            jac=lambda z: fun.jacobian(z, scale=scale),
            bounds=(lb, ub),
            x_scale=scale,
            method="trf",
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-12,
            max_nfev=self.max_nfev,
        )
        return res

    # -- the fit measure of a parameter set -------------------------------------
    def _compare(self, prob, theta, w, x0=None):
        """Simulation fit (%) per output, pooled and per experiment, with the initial
        state estimated as MATLAB's compare does (unless ``x0`` is given)."""
        if x0 is None:
            fx = _SimResidual(prob, w, theta_fixed=np.asarray(theta, float))
            z0 = np.concatenate([prob.Xmeas[e][0, prob.meas_idx] for e in range(prob.E)])
            if z0.size:
                sc = np.concatenate([prob.y_std[prob.meas_cols]] * prob.E)
                res = least_squares(
                    fx,
                    z0,
                    jac=lambda z: fx.jacobian(z, scale=sc),
                    x_scale=sc,
                    method="trf",
                    ftol=1e-10,
                    xtol=1e-10,
                    gtol=1e-10,
                    max_nfev=30,
                )
                z = res.x
            else:
                z = z0
            out = fx.outputs(z)
            x0 = [z[e * len(prob.meas_idx) : (e + 1) * len(prob.meas_idx)] for e in range(prob.E)]
        else:
            fx = _SimResidual(
                prob, w, theta_fixed=np.asarray(theta, float), x0_mode="given", x0_fixed=x0
            )
            out = fx.outputs(np.zeros(0))
        per = []
        ys, yh = [], []
        for e in range(prob.E):
            k1 = prob.K[e] + 1
            per.append(
                dict(
                    zip(
                        prob.outputs,
                        map(float, np.atleast_1d(fit_percent(prob.y[e], out[e, :k1]))),
                    )
                )
            )
            ys.append(prob.y[e])
            yh.append(out[e, :k1])
        pooled = dict(
            zip(prob.outputs, map(float, np.atleast_1d(fit_percent(np.vstack(ys), np.vstack(yh)))))
        )
        return pooled, per, x0, [out[e, : prob.K[e] + 1] for e in range(prob.E)]

    def _finish(self, prob, fun, res, w, z_names, z0):
        """Covariance and identifiability at the optimum; returns the final z.

        Along a direction the data do not determine the optimum is anywhere on
        a line; the estimate is moved back along it to the starting point, so
        that an unidentifiable member of a pair keeps its initial value (as far
        as that leaves the residual unchanged) instead of drifting.
        """
        z = res.x
        P = len(self._free)
        lb = np.concatenate([self._lb, np.full(z.size - P, -np.inf)])
        ub = np.concatenate([self._ub, np.full(z.size - P, np.inf)])
        for attempt in range(2):
            scale = self._scale_z(z)
            J = fun.jacobian(z, central=True, scale=scale)
            r = fun(z)
            theta = z[:P]
            params = {f: getattr(self._vehicle, f) for f in _VEHICLE_FIELDS}
            params.update({k: v for k, v in self._init.items()})
            params.update(dict(zip(self._free, map(float, theta))))
            ns = _namespace(params)
            info, C, se, tq, s2, combos, null = _analyse(
                J, r, z_names, scale, P, self._model, ns, self._free, lb, ub, z
            )
            if attempt or not null.size:
                break
            d = (z - z0) / scale
            zp = np.clip(z - scale * (null @ (null.T @ d)), lb, ub)
            rp = fun(zp)
            if not (rp @ rp <= (r @ r) * (1 + 1e-8) + 1e-300):
                fun(z)
                break
            z = zp
        self.estimates_ = dict(zip(self._free, map(float, theta)))
        self.std_errors_ = dict(zip(self._free, map(float, se[:P])))
        self.conf_int_ = {
            k: (v - tq * s, v + tq * s) for (k, v), s in zip(self.estimates_.items(), se[:P])
        }
        self.cov_ = C[:P, :P]
        self.combinations_ = combos
        self.identifiability_ = info
        self.identifiable_ = {k: info["identifiable"][k] for k in self._free}
        self.warnings_ = list(info["messages"])
        self.residual_variance_ = s2
        self.result_ = res
        self.initial_ = {k: float(self._init[k]) for k in self._free}
        self.fixed_ = {k: float(v) for k, v in self._init.items() if k not in self._free}
        self.free_ = list(self._free)
        self.model_ = self._model
        vals = {**{k: v for k, v in self._init.items() if k not in self._free}, **self.estimates_}
        v = dataclasses.replace(self._vehicle, **vals)
        try:
            v.validate()
            self.vehicle_ = v
        except ValidationError as exc:
            self.vehicle_ = None
            self.warnings_.append(f"the estimates do not make a valid vehicle: {exc}")
        if not res.success:
            self.warnings_.append(f"least_squares stopped without converging: {res.message}")
        for name in self._model.inputs:
            if not np.any(prob.tau[:, :, FORCES.index(name)]):
                self.warnings_.insert(
                    0,
                    f"input {name} is zero in every experiment: the axis it drives is "
                    "not excited, and parameters only it reveals cannot be identified",
                )
        return z

    def _scale_z(self, z):
        P = len(self._free)
        th = np.where(z[:P] != 0, np.abs(z[:P]), self._theta_scale)
        rest = z[P:]
        if rest.size:
            sc_x0 = np.concatenate([self._prob.y_std[self._prob.meas_cols]] * self._prob.E)
            return np.concatenate([th, sc_x0])
        return th

    def _stats(self, prob, t_start):
        self.n_engine_calls_ = prob.n_calls
        self.n_candidates_ = prob.n_candidates
        self.n_steps_ = prob.n_steps
        self.n_simulations_ = prob.n_simulations()
        self.fit_time_ = time.perf_counter() - t_start
        self.experiments_ = list(prob.sources)

    def predict(self, experiments) -> list[dict]:
        """Simulated outputs of the fitted model for ``experiments`` (initial state estimated)."""
        self._check_fitted()
        prob = self._setup_like(experiments)
        _, _, _, outs = self._compare(
            prob, np.array([self.estimates_[k] for k in self.free_]), self._w_final
        )
        return [dict(zip(prob.outputs, o.T)) for o in outs]

    def score(self, experiments) -> float:
        """Mean simulation fit (%) over the outputs (MATLAB's compare)."""
        self._check_fitted()
        prob = self._setup_like(experiments)
        pooled, _, _, _ = self._compare(
            prob, np.array([self.estimates_[k] for k in self.free_]), self._w_final
        )
        return float(np.mean(list(pooled.values())))

    def _setup_like(self, experiments):
        exps = [experiments] if isinstance(experiments, Experiment) else list(experiments)
        return _Problem(self._model, self._prob.base, self._free, exps, self.substeps)

    def _check_fitted(self):
        if not hasattr(self, "estimates_"):
            raise ValidationError(f"{type(self).__name__}: not fitted: expected fit(...) first")

    def summary(self) -> dict:
        """Plain-data summary (JSON-ready) of the fit."""
        self._check_fitted()
        return {
            "method": self.method,
            "model": self.model_.name,
            "free": self.free_,
            "initial": self.initial_,
            "fixed": self.fixed_,
            "estimates": self.estimates_,
            "std_errors": self.std_errors_,
            "conf_int": {k: list(v) for k, v in self.conf_int_.items()},
            "identifiable": self.identifiable_,
            "combinations": self.combinations_,
            "fit": self.fit_,
            "fit_per_experiment": self.fit_per_experiment_,
            "initial_fit": self.initial_fit_,
            "noise_std": self.noise_std_,
            "warnings": self.warnings_,
            "identifiability": {k: v for k, v in self.identifiability_.items() if k != "messages"},
            "n_simulations": self.n_simulations_,
            "n_engine_calls": self.n_engine_calls_,
            "n_steps": self.n_steps_,
            "fit_time": self.fit_time_,
            "experiments": self.experiments_,
        }


class SimulationErrorEstimator(_GreyBoxEstimator):
    """Simulation-error (output-error) grey-box estimator, in the spirit of ``nlgreyest``.

    The free parameters and the initial values of the measured states of each
    experiment minimise ``sum_j w_j^2 ||y_j - y_sim,j||^2``, where ``y_sim`` is
    the model (eqs. 1-4, Table 1's row) simulated from the measured inputs.
    The weights ``w_j`` are 1/std of each output at first, then 1/(estimated
    noise std) in a second pass (the maximum-likelihood weighting for white
    sensor noise), unless ``noise_std`` is given. With white measurement noise
    and exactly known inputs this is the maximum-likelihood estimator, so the
    Jacobian's covariance gives honest intervals.

    Parameters
    ----------
    model : str or GreyBoxModel
        Table 1 row: surge, heave, roll, pitch, yaw, heading, diving.
    vehicle : Vehicle, optional
        Values of every parameter not freed (default: the paper's vehicle).
    free : list of str, optional
        Parameters to estimate (default: the model's identifiable set).
    bounds : dict, optional
        ``{name: (lower, upper)}`` for free parameters (default unbounded:
        Table 1 read literally has negative effective inertias, so no sign is
        assumed).
    initial : dict, optional
        Starting values of free parameters and values of fixed ones.
    noise_std : float, dict or "realistic", optional
        Known sensor noise; fixes the weights.
    initial_state : {"estimate", "measured", "zero"}
        Initial state of each experiment's simulation.
    substeps : int
        RK4 steps per sample interval.
    max_nfev : int
        Iteration limit of each least-squares pass.

    Attributes
    ----------
    estimates_, std_errors_, conf_int_ : dict
        Estimates, standard errors and 95 % intervals (t quantile) of the free
        parameters; ``inf`` where a parameter is not identifiable.
    cov_ : ndarray
        Covariance of the free parameters.
    combinations_ : dict
        Identifiable combinations (``I_z - N_rdot``...) with estimate, std_error, conf_int.
    identifiability_ : dict
        Jacobian rank, singular values, unidentifiable directions in words.
    identifiable_ : dict
        Per free parameter.
    fit_, initial_fit_ : dict
        Simulation NRMSE fit % per output (MATLAB ``compare``) of the estimate and
        of the initial model; ``fit_per_experiment_`` per experiment.
    x0_ : list of dict
        Estimated initial states.
    noise_std_ : dict
        Estimated sensor noise per output (residual RMS).
    warnings_ : list of str
    vehicle_ : Vehicle
        The vehicle with the estimates (``None`` if they make an invalid vehicle).
    n_simulations_, n_engine_calls_ : float, int
        Work done (full-length simulations of all experiments; batched engine calls).
    result_ : scipy.optimize.OptimizeResult
    """

    method = "sim"

    def __init__(self, model="surge", *, initial_state: str = "estimate", **kw):
        super().__init__(model, **kw)
        self.initial_state = initial_state

    def get_params(self) -> dict:
        return {**super().get_params(), "initial_state": self.initial_state}

    def fit(self, experiments):
        """Estimate the free parameters from experiments (list of :class:`~auvtune.logs.Experiment`)."""
        with _one_blas_thread():
            return self._fit(experiments)

    def _fit(self, experiments):
        t0 = time.perf_counter()
        if self.initial_state not in ("estimate", "measured", "zero"):
            raise ValidationError(
                f"initial_state = {self.initial_state!r}: expected estimate, measured or zero"
            )
        prob = self._setup(experiments)
        w = self._weights0(prob)
        init_pooled, _, _, _ = self._compare(prob, self._theta0, w)
        mode = self.initial_state
        nm = len(prob.meas_idx)
        names = list(self._free)
        z0 = self._theta0.copy()
        if mode == "estimate" and nm:
            z0 = np.concatenate([z0] + [prob.Xmeas[e][0, prob.meas_idx] for e in range(prob.E)])
            names += [f"x0[{e + 1}].{s}" for e in range(prob.E) for s in prob.meas_names]
        elif mode == "estimate":
            mode = "zero"
        lb = np.concatenate([self._lb, np.full(z0.size - len(self._free), -np.inf)])
        ub = np.concatenate([self._ub, np.full(z0.size - len(self._free), np.inf)])
        fun = _SimResidual(prob, w, x0_mode=mode)
        res = self._solve(fun, z0, self._scale_z(z0), lb, ub)
        if self.reweight and self._fixed_w is None and prob.ny > 1:
            sig = np.maximum(self._residual_std(prob, fun(res.x), w, fun.off), prob.noise_floor)
            w = 1.0 / sig
            fun = _SimResidual(prob, w, x0_mode=mode)
            res = self._solve(fun, res.x, self._scale_z(res.x), lb, ub)
        zf = self._finish(prob, fun, res, w, names, z0)
        theta = zf[: len(self._free)]
        sig = self._residual_std(prob, fun(zf), w, fun.off)
        self.noise_std_ = dict(zip(prob.outputs, map(float, sig)))
        _, x0s = fun.split(zf)
        self.x0_ = [{s: float(x[FULL_STATE.index(s)]) for s in self._model.states} for x in x0s]
        pooled, per, _, outs = self._compare(prob, theta, w, x0=[x[prob.meas_idx] for x in x0s])
        self.fit_, self.fit_per_experiment_ = pooled, per
        self.initial_fit_ = init_pooled
        self.simulated_ = [dict(zip(prob.outputs, o.T)) for o in outs]
        self._w_final = w
        self._stats(prob, t0)
        return self


class PredictionErrorEstimator(_GreyBoxEstimator):
    """k-step prediction-error grey-box estimator, in the spirit of ``pem``.

    Every sample k0 starts a prediction from the measured state (states that
    are not measured come from the model's own simulation with the same
    parameters) and runs the model ``horizon`` steps with the measured inputs;
    the free parameters minimise the weighted prediction errors. With k = 1
    this is one-step-ahead prediction error minimisation.

    On noisy data this estimator is biased: the measured states it starts from
    are regressors carrying the sensor noise, an errors-in-variables problem,
    so the fit pulls the damping and the effective masses (the coefficients of
    the noisy states) and the residuals of neighbouring predictions are
    correlated; its intervals do not have their nominal coverage. A longer
    horizon reduces the bias; ``horizon`` = the experiment length is the
    simulation-error estimator. See docs/sysid.md.

    Parameters
    ----------
    model, vehicle, free, bounds, initial, noise_std, substeps, max_nfev
        As :class:`SimulationErrorEstimator`.
    horizon : int
        Prediction horizon k in samples (1 by default).

    Attributes
    ----------
    As :class:`SimulationErrorEstimator` (``fit_`` is the simulation fit of the
    estimate, as MATLAB's compare reports it), plus ``prediction_fit_``: the
    k-step prediction fit % per output.
    """

    method = "pem"

    def __init__(self, model="surge", *, horizon: int = 1, **kw):
        super().__init__(model, **kw)
        self.horizon = horizon

    def get_params(self) -> dict:
        return {**super().get_params(), "horizon": self.horizon}

    def fit(self, experiments):
        """Estimate the free parameters from experiments (list of :class:`~auvtune.logs.Experiment`)."""
        with _one_blas_thread():
            return self._fit(experiments)

    def _fit(self, experiments):
        t0 = time.perf_counter()
        if not (isinstance(self.horizon, (int, np.integer)) and self.horizon >= 1):
            raise ValidationError(f"horizon = {self.horizon!r}: expected an integer >= 1")
        prob = self._setup(experiments)
        w = self._weights0(prob)
        init_pooled, _, _, _ = self._compare(prob, self._theta0, w)
        fun = _PemResidual(prob, w, self.horizon)
        z0 = self._theta0.copy()
        res = self._solve(fun, z0, self._scale_z(z0), self._lb, self._ub)
        if self.reweight and self._fixed_w is None and prob.ny > 1:
            sig = np.maximum(self._residual_std(prob, fun(res.x), w, fun.off), prob.noise_floor)
            w = 1.0 / sig
            fun = _PemResidual(prob, w, self.horizon)
            res = self._solve(fun, res.x, self._scale_z(res.x), self._lb, self._ub)
        theta = self._finish(prob, fun, res, w, list(self._free), z0)
        r = fun(theta)
        sig = self._residual_std(prob, r, w, fun.off)
        self.noise_std_ = dict(zip(prob.outputs, map(float, sig)))
        ys = np.vstack([prob.y[e][self.horizon :] for e in range(prob.E)])
        err = np.vstack(
            [r[fun.off[e] : fun.off[e + 1]].reshape(-1, prob.ny) / w for e in range(prob.E)]
        )
        self.prediction_fit_ = dict(
            zip(prob.outputs, map(float, np.atleast_1d(fit_percent(ys, ys - err))))
        )
        pooled, per, x0, outs = self._compare(prob, theta, w)
        self.fit_, self.fit_per_experiment_ = pooled, per
        self.initial_fit_ = init_pooled
        self.x0_ = [{s: float(v) for s, v in zip(prob.meas_names, x)} for x in x0]
        self.simulated_ = [dict(zip(prob.outputs, o.T)) for o in outs]
        self._w_final = w
        self._stats(prob, t0)
        return self


ESTIMATORS = {"sim": SimulationErrorEstimator, "pem": PredictionErrorEstimator}


# ================================================================ one call for the CLI
def identify(
    experiments,
    model,
    *,
    method: str = "both",
    free=None,
    bounds=None,
    initial=None,
    vehicle: Vehicle | None = None,
    horizon: int = 1,
    noise_std=None,
) -> dict:
    """Fit a model with one or both estimators and return plain data.

    Returns
    -------
    dict
        ``estimates``, ``std_errors``, ``conf_int``, ``fit`` (per method, per
        output, %; ``fit["initial"]`` is the initial model's), ``combinations``,
        ``warnings``, ``identifiability``, ``noise_std``, work counters, and
        ``estimators`` (the fitted objects, not JSON data).
    """
    if method not in ("sim", "pem", "both"):
        raise ValidationError(f"method = {method!r}: expected sim, pem or both")
    methods = list(METHODS) if method == "both" else [method]
    m = get_model(model)
    kw = dict(vehicle=vehicle, free=free, bounds=bounds, initial=initial, noise_std=noise_std)
    fitted = {}
    for meth in methods:
        est = (
            SimulationErrorEstimator(m, **kw)
            if meth == "sim"
            else PredictionErrorEstimator(m, horizon=horizon, **kw)
        )
        fitted[meth] = est.fit(experiments)
    first = fitted[methods[0]]
    out = {
        "model": m.name,
        "title": m.title,
        "methods": methods,
        "free": first.free_,
        "initial": first.initial_,
        "fixed": first.fixed_,
        "outputs": list(m.outputs),
        "experiments": first.experiments_,
        "estimates": {k: e.estimates_ for k, e in fitted.items()},
        "std_errors": {k: e.std_errors_ for k, e in fitted.items()},
        "conf_int": {k: {p: list(ci) for p, ci in e.conf_int_.items()} for k, e in fitted.items()},
        "identifiable": {k: e.identifiable_ for k, e in fitted.items()},
        "fit": {"initial": first.initial_fit_, **{k: e.fit_ for k, e in fitted.items()}},
        "fit_per_experiment": {k: e.fit_per_experiment_ for k, e in fitted.items()},
        "combinations": {k: e.combinations_ for k, e in fitted.items()},
        "noise_std": {k: e.noise_std_ for k, e in fitted.items()},
        "warnings": {k: e.warnings_ for k, e in fitted.items()},
        "identifiability": {
            k: {kk: vv for kk, vv in e.identifiability_.items() if kk != "messages"}
            for k, e in fitted.items()
        },
        "n_simulations": {k: e.n_simulations_ for k, e in fitted.items()},
        "n_engine_calls": {k: e.n_engine_calls_ for k, e in fitted.items()},
        "seconds": {k: e.fit_time_ for k, e in fitted.items()},
        "estimators": fitted,
    }
    if "pem" in fitted:
        out["prediction_fit"] = {"pem": fitted["pem"].prediction_fit_, "horizon": horizon}
    return out


def identified_vehicle(result: dict, method: str | None = None, logs=()) -> Vehicle:
    """The vehicle with a method's estimates and a provenance record (logs, method, fit)."""
    meth = method or ("sim" if "sim" in result["methods"] else result["methods"][0])
    est = result["estimators"][meth]
    if est.vehicle_ is None:
        raise ValidationError(
            f"method {meth}: the estimates do not make a valid vehicle: {est.warnings_[-1]}"
        )
    prov = {
        "identified_by": "auvtune identify",
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "model": result["model"],
        "method": meth,
        "estimator": "simulation error (nlgreyest-like)"
        if meth == "sim"
        else f"{result.get('prediction_fit', {}).get('horizon', 1)}-step prediction error (pem-like)",
        "logs": [str(x) for x in logs] or result["experiments"],
        "free": result["free"],
        "fit_percent": {k: round(v, 3) for k, v in result["fit"][meth].items()},
        "initial_fit_percent": {k: round(v, 3) for k, v in result["fit"]["initial"].items()},
        "std_errors": result["std_errors"][meth],
        "based_on": est.vehicle_.source,
    }
    unident = [k for k, ok in result["identifiable"][meth].items() if not ok]
    if unident:
        prov["not_identifiable"] = unident
    return dataclasses.replace(est.vehicle_, provenance=prov)


def table1_row(result: dict) -> dict:
    """One line in the shape of Table 1: motion, initial guesses, the three fit columns, final estimates.

    A column with several outputs shows each output's fit; the single number
    is their mean.
    """

    def fmt(d):
        return ", ".join(f"{k} = {v:.4g}" for k, v in d.items())

    def col(f):
        return float(np.mean(list(f.values()))) if f else math.nan

    final_m = "sim" if "sim" in result["methods"] else result["methods"][0]
    return {
        "motion": result["title"],
        "initial": fmt(result["initial"]),
        "sim": col(result["fit"]["initial"]),
        "nlgreyest": col(result["fit"].get("sim", {})),
        "pem": col(result["fit"].get("pem", {})),
        "final": fmt(result["estimates"][final_m]),
        "final_method": final_m,
    }


# ================================================================ Table 1 reproduction
def reproduce_table1(
    seed: int = 0,
    *,
    noise="realistic",
    excitation: str = "prbs",
    rate: float = 50.0,
    duration: float | None = None,
    hold: str = "final",
    models=None,
    horizon: int = 1,
) -> dict:
    """Reproduce Table 1 on synthetic experiments.

    For each row: a synthetic experiment of the row's model is generated from
    Table 1's final estimates (the default vehicle) with sensor noise; both
    estimators start from Table 1's initial guesses and estimate the model's
    default free set restricted to the row's printed parameters (the
    identifiable ones). A printed parameter the data cannot separate from its
    partner (I_x from K_pdot...) is held at its final value (``hold="final"``,
    as a user supplies it from CAD or a swing test) or at its initial guess
    (``hold="initial"``: then its partner absorbs the difference and only the
    identifiable combination is recovered; the paper's heading row does this).

    The three fit columns are the simulation NRMSE fit % (MATLAB ``compare``)
    of the initial model with every printed initial guess ("sim"), of the
    simulation-error estimate ("nlgreyest") and of the prediction-error
    estimate ("pem"), per output and as their mean, next to the paper's.

    Parameters
    ----------
    seed : int
        Row i uses ``seed + i`` for its excitation and noise.
    noise : "realistic", float or dict
        Sensor noise (:data:`REALISTIC_NOISE`: 0.01 m/s, 0.01 rad/s, 0.5 deg, 1 cm).
    excitation, rate, duration
        Experiment design (:func:`experiment`; default the model's duration).
    hold : {"final", "initial"}
    models : list of str, optional
        Rows to run (default all seven).
    horizon : int
        Prediction horizon of the pem-like estimator.

    Returns
    -------
    dict
        ``rows``: list of dicts (motion, model, free, held, initial, true, estimates,
        std_errors, conf_int, relative_error, covered, combinations, fit, fit_mean,
        paper_fit, warnings, seconds, n_simulations); plus the settings used.
    """
    if hold not in ("final", "initial"):
        raise ValidationError(f"hold = {hold!r}: expected final or initial")
    names = list(models or model_names())
    truth_v = default_vehicle()
    rows = []
    t_all = time.perf_counter()
    for i, name in enumerate(names):
        t0 = time.perf_counter()
        m = get_model(name)
        tb = m.table1
        exp = experiment(
            m,
            truth_v,
            excitation=excitation,
            duration=duration,
            rate=rate,
            noise=noise,
            seed=seed + i,
        )
        free = [p for p in m.free if p in tb["params"]]
        held = [p for p in tb["params"] if p not in free]
        initial = {p: float(tb["initial"][p]) for p in free}
        for p in held:
            initial[p] = float(tb[hold][p])
        fitted = {}
        for meth in METHODS:
            cls = ESTIMATORS[meth]
            kw = {"horizon": horizon} if meth == "pem" else {}
            fitted[meth] = cls(m, vehicle=truth_v, free=free, initial=initial, **kw).fit([exp])
        # the "sim" column: every printed initial guess, as the paper's initial model
        init_est = SimulationErrorEstimator(
            m,
            vehicle=truth_v,
            free=free,
            initial={p: float(tb["initial"][p]) for p in tb["params"]},
        )
        prob = init_est._setup([exp])
        fit_init, _, _, _ = init_est._compare(prob, init_est._theta0, 1.0 / prob.y_std)
        true = {p: float(getattr(truth_v, p)) for p in tb["params"]}
        params_true = _namespace({f: getattr(truth_v, f) for f in _VEHICLE_FIELDS})
        row = {
            "motion": m.title,
            "model": name,
            "free": free,
            "held": {p: initial[p] for p in held},
            "initial": {p: float(tb["initial"][p]) for p in tb["params"]},
            "true": true,
            "estimates": {k: e.estimates_ for k, e in fitted.items()},
            "std_errors": {k: e.std_errors_ for k, e in fitted.items()},
            "conf_int": {
                k: {p: list(v) for p, v in e.conf_int_.items()} for k, e in fitted.items()
            },
            "relative_error": {
                k: {p: (v - true[p]) / abs(true[p]) for p, v in e.estimates_.items()}
                for k, e in fitted.items()
            },
            "covered": {
                k: {p: bool(e.conf_int_[p][0] <= true[p] <= e.conf_int_[p][1]) for p in free}
                for k, e in fitted.items()
            },
            "combinations": {
                c.name: {
                    "true": c.value(params_true),
                    **{
                        k: e.combinations_.get(c.name, {}).get("estimate")
                        for k, e in fitted.items()
                    },
                    **{
                        f"{k}_std_error": e.combinations_.get(c.name, {}).get("std_error")
                        for k, e in fitted.items()
                    },
                }
                for c in m.combinations
            },
            "fit": {"sim": fit_init, "nlgreyest": fitted["sim"].fit_, "pem": fitted["pem"].fit_},
            "fit_mean": {
                "sim": float(np.mean(list(fit_init.values()))),
                "nlgreyest": float(np.mean(list(fitted["sim"].fit_.values()))),
                "pem": float(np.mean(list(fitted["pem"].fit_.values()))),
            },
            "paper_fit": dict(tb["fit"]),
            "paper_final": dict(tb["final"]),
            "noise_std": exp.truth["noise_std"],
            "warnings": {k: e.warnings_ for k, e in fitted.items()},
            "n_simulations": {k: e.n_simulations_ for k, e in fitted.items()},
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
    return {
        "description": "Table 1 reproduced on synthetic experiments generated from Table 1's final "
        "estimates (the default vehicle, m = 10 kg assumed) with sensor noise; estimators "
        "start from Table 1's initial guesses.",
        "seed": seed,
        "noise": noise,
        "excitation": excitation,
        "rate": rate,
        "duration": duration,
        "hold": hold,
        "horizon": horizon,
        "rows": rows,
        "seconds": time.perf_counter() - t_all,
    }
