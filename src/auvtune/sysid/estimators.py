"""Grey-box estimators: Table 1's parameters from experiments, scikit-learn style.

Two estimators, each ``fit`` on a list of :class:`~auvtune.sysid.Experiment`,
then the learned attributes ending in ``_`` (``estimates_``, ``std_errors_``,
``conf_int_``, ``fit_``, ``combinations_``, ``warnings_``...):

* :class:`SimulationErrorEstimator` (like ``nlgreyest``): the parameters (and
  the measured states' initial values) minimise the error between the measured
  outputs and the model simulated from the measured inputs;
* :class:`PredictionErrorEstimator` (like ``pem``): the parameters minimise the
  k-step-ahead prediction error, each prediction started from the measured
  state (k = 1 by default).

Both use :func:`scipy.optimize.least_squares` (trust-region reflective, with
bounds), give standard errors and 95 % intervals from the Jacobian with the
noise variance estimated from the residuals, and check the Jacobian's rank
(SVD, :mod:`auvtune.sysid.analysis`) to name, in words, the parameter
directions the data do not determine. Finite-difference Jacobian columns and
k-step predictions are candidates of a batched engine call
(:func:`auvtune.engine.simulate_open_loop`), not separate simulations.

:func:`identify` fits one or both and returns plain data (the CLI's
``identify`` command); :func:`identified_vehicle` turns that into a vehicle
with a provenance record.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.special import chdtri

from .. import kernels as kn
from ..dynamics import FULL_STATE
from ..engine import Settings, rates, simulate_open_loop, vehicle_rows
from ..environment import Environment
from ..errors import ValidationError
from ..resources import max_memory, preflight, total_bytes
from ..validation import (
    MAX_MAGNITUDE,
    MISSING,
    Array,
    Boolean,
    InstanceOf,
    Integer,
    ListOf,
    Options,
    Real,
    String,
    Table,
    check,
    check_fields,
    invalid,
)
from ..vehicle import Vehicle, default_vehicle
from ._threads import engine_threads, one_blas_thread
from .analysis import _analyse, coloured_covariance, fit_by_output, interval
from .experiments import NOISE, REALISTIC_NOISE, noise_levels
from .logs import FORCES, Experiment, delay_inputs, log_error
from .models import _VEHICLE_FIELDS, GreyBoxModel, _model_vehicle, _namespace, get_model

METHODS = ("sim", "pem")
INITIAL_STATES = ("estimate", "measured", "zero")
#: Residual used for a candidate whose simulation diverged (rejects the step).
_PENALTY = 1e6
#: Most values the engine records in one call of a full-length simulation (8 bytes each).
RECORD_BUDGET = 10_000_000
#: Most one-step predictions in one engine call (the prediction-error method).
PREDICTION_BLOCK = 131_072
_FORWARD_STEP = 1e-7
_CENTRAL_STEP = 1e-5

# ====================================================================== declarations
#: The experiments a fit takes: one, or a non-empty list.
EXPERIMENTS = [InstanceOf(Experiment), ListOf(InstanceOf(Experiment), nonempty=True)]
#: The options of an estimator, checked when it is fitted (scikit-learn's convention);
#: ``free``, ``initial`` and ``bounds`` are checked again against the model's parameters.
#: Where the simulation-error fit starts: the vehicle's values (with ``initial``), or the
#: equation-error estimate (:func:`equation_error`).
STARTS = ("vehicle", "equation-error")
#: Most RK4 steps per sample interval (``substeps``; "auto" stops doubling there).
MAX_SUBSTEPS = 64
#: Most RK4 steps per sample "auto" tries (a sample of 0.2 s in steps of 0.0125 s).
MAX_AUTO_SUBSTEPS = 16
#: An estimate the data do not determine (:attr:`drifted_`) that ends farther than this
#: many times its start's size from its start.
DRIFT_FACTOR = 10.0
#: "auto" substeps: the fit is done again with twice the steps until halving the step moves
#: the fitted model's simulation by at most this fraction of its misfit (RMS, per output).
STEP_TOLERANCE = 0.05
ESTIMATOR_FIELDS = {
    "model": [InstanceOf(GreyBoxModel), String()],
    "vehicle": [None, InstanceOf(Vehicle)],
    "free": [None, ListOf(String(), nonempty=True, unique=True)],
    "bounds": [None, Table()],
    "initial": [None, Table()],
    "noise_std": [None, *NOISE],
    "substeps": [Options("auto"), Integer(lo=1, hi=MAX_SUBSTEPS)],
    "max_nfev": Integer(lo=1),
    "reweight": Boolean(),
    "physical": Boolean(),
    "initial_state": Options(*INITIAL_STATES),
    "horizon": Integer(lo=1),
    "start": Options(*STARTS),
}
#: The bounds of one free parameter: (lower, upper), either end may be infinite.
_BOUND = Array((2,), finite=False, lo=-math.inf, hi=math.inf)
#: A starting value: a vehicle's number (:data:`auvtune.validation.MAX_MAGNITUDE`).
_START = Real(
    lo=-MAX_MAGNITUDE,
    hi=MAX_MAGNITUDE,
    desc=f"a finite number of magnitude <= {MAX_MAGNITUDE:g} (a vehicle's number)",
)
#: Per axis: its added mass (or inertia), the rigid-body value it is taken from, and its
#: damping derivatives. Physical (Fossen's signs): the effective mass positive, the damping
#: not negative work, i.e. every damping derivative <= 0.
PHYSICAL_AXES = {
    "surge": ("X_udot", "m", ("X_u", "X_uu")),
    "sway": ("Y_vdot", "m", ("Y_v", "Y_vv")),
    "heave": ("Z_wdot", "m", ("Z_w", "Z_ww")),
    "roll": ("K_pdot", "I_x", ("K_p", "K_pp")),
    "pitch": ("M_qdot", "I_y", ("M_q", "M_qq")),
    "yaw": ("N_rdot", "I_z", ("N_r", "N_rr")),
}
#: The smallest effective mass physical bounds allow, as a share of the rigid-body value.
MIN_EFFECTIVE = 0.01


def _least_squares():
    """:func:`scipy.optimize.least_squares`, imported when first used: scipy.optimize costs
    every CLI start about 0.2 s, and only identification needs it."""
    from scipy.optimize import least_squares

    return least_squares


def physical_bounds(init: dict, free: list, given=()) -> tuple[dict, list[str]]:
    """Default bounds that keep an axis physical where its start is (Fossen's signs).

    For every axis with a free added mass or damping derivative whose starting values are
    physical (rigid-body value minus added mass >= ``MIN_EFFECTIVE`` times the rigid-body
    value, damping derivatives <= 0): the added
    mass at most ``(1 - MIN_EFFECTIVE)`` times the rigid-body value, the damping derivatives
    at most 0. An axis that starts outside (the paper's Table 1 has negative effective
    inertias in yaw and pitch with positive damping derivatives, and a positive roll
    damping: the same physics in
    other signs) is left unbounded, and said so. Parameters in ``given`` (the user's own
    bounds) are left to them.

    Returns the bounds ``{name: (lower, upper)}`` and one note per axis.
    """
    out, notes = {}, []
    for axis, (added, rigid, damping) in PHYSICAL_AXES.items():
        names = [p for p in (added, *damping) if p in free and p not in given]
        if not names:
            continue
        effective = init[rigid] - init[added]
        if effective >= MIN_EFFECTIVE * init[rigid] and all(init[d] <= 0 for d in damping):
            if added in names:
                out[added] = (-math.inf, (1.0 - MIN_EFFECTIVE) * init[rigid])
            out.update({d: (-math.inf, 0.0) for d in damping if d in names})
            notes.append(
                f"physical bounds on {axis}: "
                + ", ".join(f"{p} <= {out[p][1]:.4g}" for p in names)
                + f" ({rigid} - {added} >= {MIN_EFFECTIVE:g} {rigid}, damping <= 0)"
            )
        else:
            notes.append(
                f"no physical bounds on {axis}: its start is not in Fossen's signs "
                f"({rigid} - {added} = {effective:.4g}, "
                + ", ".join(f"{d} = {init[d]:.4g}" for d in damping)
                + ")"
            )
    return out, notes


#: A known sensor noise (SI units) fixes the weights 1 / std: past these bounds they
#: overflow the fit or underflow its covariance.
_KNOWN_STD = Real(lo=1e-12, hi=1e9)


# ================================================================ the problem (engine interface)
class _Problem:
    """Data of a model and its experiments, arranged for batched engine calls."""

    def __init__(self, model: GreyBoxModel, base: Vehicle, free: list, exps: list, substeps: int):
        self.model, self.base, self.free = model, base, list(free)
        for e in exps:
            e.check()
        dt = exps[0].dt
        for i, e in enumerate(exps):
            if abs(e.dt - dt) > 1e-9 * dt:
                raise invalid(
                    f"experiments[{i}].dt",
                    e.dt,
                    f"the sample interval of experiments[0], {exps[0].source} ({dt:g} s)",
                    source=e.source,
                )
            for o in model.outputs:
                if o not in e.outputs:
                    raise log_error(
                        f"outputs.{o}",
                        MISSING,
                        f"the outputs of model {model.name} ({', '.join(model.outputs)})",
                        source=e.source,
                    )
        self.dt = dt
        self.E = len(exps)
        self.K = np.array([e.samples - 1 for e in exps], np.int64)
        self.K1 = int(self.K.max()) + 1
        # the experiments' own arrays, not a copy: a window is copied per engine call
        self.input_idx = [FORCES.index(i) for i in model.inputs]
        self.tau = [ex.tau for ex in exps]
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
        #: The measured states at each experiment's first sample (the x0 of "measured").
        self.x0_measured = [self.measured_states(e, 0, 1)[0] for e in range(self.E)]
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
        return vehicle_rows(
            [
                dataclasses.replace(self.base, **dict(zip(self.free, map(float, th))))
                for th in np.atleast_2d(thetas)
            ]
        )

    def measured_states(self, e: int, a: int, b: int) -> np.ndarray:
        """Full states (b - a, 12) of samples ``a..b-1`` of experiment ``e``: the measured
        ones from the log, the others zero."""
        X = np.zeros((b - a, 12))
        X[:, self.meas_idx] = self.y[e][a:b, self.meas_cols]
        return X

    def _run(self, rows, veh_idx, e, a, b, x0, k0, steps, record):
        """One engine call on samples ``a..b-1`` of experiment ``e`` (``k0`` counts from ``a``).

        Only that window of the inputs reaches the engine, whose per-call arrays grow with
        the samples it is given: a long log is simulated a window at a time.
        """
        work = int(np.sum(steps))
        self.n_calls += 1
        self.n_steps += work
        self.n_candidates += len(veh_idx)
        tau = np.zeros((1, b - a, 6))
        tau[0][:, self.input_idx] = self.tau[e][a:b, self.input_idx]  # the model's inputs only
        with engine_threads(work), np.errstate(all="ignore"):
            return simulate_open_loop(
                self.base,
                tau,
                self.dt,
                x0=x0,
                k0=k0,
                steps=steps,
                ref_idx=np.zeros(len(veh_idx), np.int64),
                settings=self.settings,
                record=record,
                environment=Environment(vehicles=rows, veh_idx=veh_idx),
            )

    def x0_vector(self, e: int, x0p) -> np.ndarray:
        x = np.zeros(12)
        x[self.meas_idx] = x0p
        return x

    def simulate(self, rows, cand_set, cand_exp, cand_x0):
        """Full-length simulations, a window of samples at a time.

        The state at the end of a window starts the next one: the open loop has no
        other state (no controller, sensor or thruster), so the result is the same
        as one call over the whole experiment, with the engine's record bounded by
        :data:`RECORD_BUDGET` values.

        Returns outputs (C, K1, ny), latent states (C, K1, nl) and ok flags (C,).
        """
        cand_set = np.asarray(cand_set, np.int64)
        cand_exp = np.asarray(cand_exp, np.int64)
        cand_x0 = np.asarray(cand_x0, np.float64)
        C = len(cand_set)
        out = np.zeros((C, self.K1, self.ny))
        lat = np.zeros((C, self.K1, len(self.latent_idx)))
        ok = np.zeros(C, bool)
        for e in range(self.E):
            K = int(self.K[e])
            ncol = kn.crec_columns(self.base.n_thrusters)
            window = max(1, min(K, RECORD_BUDGET // ncol // 4))
            per = max(1, RECORD_BUDGET // ((window + 1) * ncol))
            mine = np.flatnonzero(cand_exp == e)
            for g in range(0, len(mine), per):
                cands = mine[g : g + per]
                x = cand_x0[cands]
                good = np.ones(len(cands), bool)
                for a in range(0, K, window):
                    b = min(K, a + window)
                    x, rec, status = self._run(
                        rows,
                        cand_set[cands],
                        e,
                        a,
                        b + 1,
                        x,
                        np.zeros(len(cands), np.int64),
                        np.full(len(cands), b - a, np.int64),
                        len(cands),
                    )
                    out[cands, a : b + 1] = rec[:, :, self.out_idx]
                    if len(self.latent_idx):
                        lat[cands, a : b + 1] = rec[:, :, self.latent_idx]
                    good &= status == 0
                ok[cands] = good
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
            x0s = [self.p.x0_measured[e].copy() for e in range(self.p.E)]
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
            raise invalid(
                "horizon",
                horizon,
                f"at most {int(prob.K.min())}, the sample intervals of the shortest experiment",
            )
        self.P = len(prob.free)
        self.n0 = [int(K - self.k + 1) for K in prob.K]  # predictions per experiment
        sizes = [n * prob.ny for n in self.n0]
        self.off = np.concatenate([[0], np.cumsum(sizes)])
        self.m = int(self.off[-1])
        self._cache = None

    def _predict(self, thetas):
        """Residual vectors (S, m) and ok flags (S,) for parameter sets ``thetas``.

        The predictions of all sets from a block of start samples share one engine
        call, which sees only that block's inputs: the engine's arrays stay bounded
        (:data:`PREDICTION_BLOCK` candidates) however long the log.
        """
        p = self.p
        S = thetas.shape[0]
        rows = p.rows(thetas)
        lat = None
        if len(p.latent_idx):
            cs = np.repeat(np.arange(S), p.E)
            ce = np.tile(np.arange(p.E), S)
            cx = np.array([p.x0_measured[e] for e in ce])
            _, lat, okl = p.simulate(rows, cs, ce, cx)
        else:
            okl = np.ones(S * p.E, bool)
        R = np.empty((S, self.m))
        ok = np.ones(S, bool)
        block = max(1, PREDICTION_BLOCK // S)
        for e in range(p.E):
            n = self.n0[e]
            good = okl[np.arange(S) * p.E + e].copy()
            for a in range(0, n, block):
                b = min(n, a + block)
                X = np.tile(p.measured_states(e, a, b), (S, 1))
                if lat is not None:
                    X[:, p.latent_idx] = lat[np.arange(S) * p.E + e, a:b].reshape(S * (b - a), -1)
                xend, _, status = p._run(
                    rows,
                    np.repeat(np.arange(S), b - a),
                    e,
                    a,
                    b + self.k,
                    X,
                    np.tile(np.arange(b - a), S),
                    np.full(S * (b - a), self.k, np.int64),
                    0,
                )
                good &= ~np.any(status.reshape(S, b - a) != 0, axis=1)
                pred = xend[:, p.out_idx].reshape(S, b - a, p.ny)
                lo = self.off[e] + a * p.ny
                R[:, lo : lo + (b - a) * p.ny] = (
                    (p.y[e][a + self.k : b + self.k] - pred) * self.w
                ).reshape(S, -1)
            R[~good, self.off[e] : self.off[e + 1]] = _PENALTY
            ok &= good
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


def _preflight(model: GreyBoxModel, free: list, exps: list) -> None:
    """Refuse a fit whose arrays would exceed the memory limit (:mod:`auvtune.resources`).

    A fit holds, beside the experiments, a few residual vectors and its Jacobian
    (samples x outputs rows, one column per free parameter and estimated initial
    state), which least_squares copies while it factorises; the engine's own
    arrays are bounded per call (:data:`RECORD_BUDGET`, :data:`PREDICTION_BLOCK`).
    """
    samples = sum(e.samples for e in exps)
    rows = samples * len(model.outputs)
    columns = len(free) + len(exps) * len([s for s in model.states if s in model.outputs])
    arrays = [
        ("Jacobian and least_squares' copies of it", (5, rows, columns)),
        ("residual vectors and simulated outputs", (2 * columns + 4, rows)),
    ]
    nbytes = total_bytes(arrays)
    fit = int(samples * max_memory() / max(nbytes, 1))
    preflight(
        "experiments",
        f"{samples:,} samples",
        arrays,
        counts=f"{samples:,} samples x {len(model.outputs)} outputs x {columns} free values",
        alternative=f"at most {fit:,} samples in all: a coarser dt (every k-th sample) or "
        "shorter logs",
    )


def _as_list(experiments) -> list:
    exps = check("experiments", experiments, EXPERIMENTS)
    return [exps] if isinstance(exps, Experiment) else list(exps)


def _compare_sim(prob, theta, w, x0=None):
    """Simulation fit (%) per output, pooled and per experiment, with the initial
    state estimated as MATLAB's compare does (unless ``x0`` is given)."""
    if x0 is None:
        fx = _SimResidual(prob, w, theta_fixed=np.asarray(theta, float))
        z0 = np.concatenate([prob.x0_measured[e][prob.meas_idx] for e in range(prob.E)])
        if z0.size:
            sc = np.concatenate([prob.y_std[prob.meas_cols]] * prob.E)
            res = _least_squares()(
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
        per.append(fit_by_output(prob.outputs, prob.y[e], out[e, :k1]))
        ys.append(prob.y[e])
        yh.append(out[e, :k1])
    pooled = fit_by_output(prob.outputs, np.vstack(ys), np.vstack(yh))
    return pooled, per, x0, [out[e, : prob.K[e] + 1] for e in range(prob.E)]


#: An effective mass or inertia past this many times the rigid body's is warned of.
ADDED_MASS_RATIO = 10.0


def _large_added_masses(v: Vehicle, free) -> list[str]:
    """Warnings for the freed added masses whose effective mass is more than
    :data:`ADDED_MASS_RATIO` times the rigid body's (a positive one: a negative one is
    another matter, said by the physical bounds)."""
    rigid_of = {added: rigid for added, rigid, _ in PHYSICAL_AXES.values()}
    eff = v.effective
    out = []
    for p in (p for p in free if p in rigid_of):
        rigid = rigid_of[p]
        name = f"{rigid} - {p}"  # as Vehicle.effective names it
        r, e = getattr(v, rigid), eff[name]
        if r > 0 and e > ADDED_MASS_RATIO * r:
            out.append(
                f"{name} = {e:.4g} is {e / r:.0f} times the rigid body's {rigid} = {r:g}: an "
                "added mass that large is rarely the vehicle's (logs that hardly excite the "
                "axis, such as closed-loop holds, trade it against damping), and a controller "
                "tuned on it asks for more force than the vehicle needs"
            )
    return out


def step_gap(prob: _Problem, exps, theta, w, x0, outs) -> float:
    """How far a simulation (``outs``, from initial states ``x0``) moves when the step of
    ``prob``'s integration is halved: the RMS change per output over the RMS misfit to
    the measured outputs (floored at 1e-3 of the output's std), the largest of the outputs
    (``inf`` when a run diverges)."""
    fine = _Problem(prob.model, prob.base, prob.free, exps, 2 * prob.settings.substeps)
    outs2 = _compare_sim(fine, theta, w, x0=x0)[3]
    sim = np.vstack(outs)
    dy, res = np.vstack(outs2) - sim, np.vstack(prob.y) - sim
    with np.errstate(all="ignore"):  # a diverged run: inf, said as such
        gap = np.sqrt(np.mean(dy**2, axis=0)) / np.maximum(
            np.sqrt(np.mean(res**2, axis=0)), 1e-3 * prob.y_std
        )
    return float(np.max(gap)) if np.all(np.isfinite(gap)) else math.inf


#: Window (s) of the integrated equation error (:func:`equation_error`).
EQUATION_WINDOW = 2.0


def equation_error(prob: _Problem, theta0, lb, ub) -> tuple[np.ndarray | None, str]:
    """The equation-error estimate: least squares of the model's rate equations at the
    logged states, in integrated form.

    For each rate state s of the model (u, v, w, p, q, r) and each window of
    :data:`EQUATION_WINDOW` seconds (half overlapping), the change of the measured s over
    the window against the integral (trapezoidal) of ``f_s(x(t), tau(t); theta)`` at the
    measured states, each rate weighted by 1 / std of its changes; ``f`` is the engine's own
    right-hand side (:func:`auvtune.engine.rates`). The integral form differentiates
    nothing (a rate derived from an angle is already one derivative: a second one is mostly
    noise, and least squares then prefers an infinite inertia). No simulation: it cannot
    diverge, and it is the usual start of an output-error fit. It needs every state of the
    model measured (or derived). Returns (theta or None, why not).
    """
    rate = [s for s in prob.model.states if s in ("u", "v", "w", "p", "q", "r")]
    missing = [s for s in prob.model.states if s not in prob.outputs]
    if missing or not rate:
        return None, (
            f"the equation error needs every state of model {prob.model.name} measured "
            f"({', '.join(missing)} is not): the fit starts from the vehicle's values"
        )
    idx = [FULL_STATE.index(s) for s in rate]
    L = max(2, int(round(EQUATION_WINDOW / prob.dt)))
    data = []
    for e in range(prob.E):
        K1 = prob.K[e] + 1
        x = prob.measured_states(e, 0, K1)
        tau = np.zeros((K1, 6))
        tau[:, prob.input_idx] = prob.tau[e][:, prob.input_idx]
        starts = np.arange(0, max(K1 - L, 1), max(1, L // 2))
        ends = np.minimum(starts + L, K1 - 1)
        change = x[ends][:, idx] - x[starts][:, idx]
        data.append((x, tau, starts, ends, change))
    scale = np.maximum(np.concatenate([c for *_, c in data]).std(axis=0), 1e-12)

    def residual(theta):
        rows = prob.rows(np.asarray(theta)[None])
        out = []
        for x, tau, starts, ends, change in data:
            with np.errstate(all="ignore"):
                f = rates(rows, x, tau)[0][:, idx]
                # trapezoidal integral of f from sample a to sample b, by cumulative sums
                c = np.concatenate([np.zeros((1, f.shape[1])), np.cumsum(f, axis=0)])
                integral = prob.dt * (c[ends + 1] - c[starts] - 0.5 * (f[starts] + f[ends]))
            out.append(((change - integral) / scale).ravel())
        r = np.concatenate(out)
        return np.where(np.isfinite(r), r, 1e6)

    x0 = np.clip(np.asarray(theta0, float), lb, ub)
    sc = np.where(x0 != 0, np.abs(x0), 1.0)
    try:
        res = _least_squares()(
            residual, x0, bounds=(lb, ub), x_scale=sc, method="trf", max_nfev=200
        )
    except ValueError as exc:  # a degenerate start (a bound hit exactly) or a NaN model
        return None, f"the equation error did not run ({exc}): the fit starts from the vehicle's"
    if not np.all(np.isfinite(res.x)):
        return (
            None,
            "the equation error gave no finite estimate: the fit starts from the vehicle's",
        )
    return res.x, ""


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
        substeps: int | str = "auto",
        max_nfev: int = 200,
        reweight: bool = True,
        physical: bool = True,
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
        self.physical = physical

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
                "physical",
            )
        }

    def fit(self, experiments):
        """Estimate the free parameters from ``experiments``.

        ``experiments`` is an :class:`~auvtune.sysid.Experiment` or a list of them. With
        ``substeps="auto"`` the fit is repeated (from the same start) with twice the RK4
        steps per sample until the estimate's simulation no longer depends on the step
        (:data:`STEP_TOLERANCE`): an estimate that fits the integrator's error instead of
        the vehicle is not kept.
        """
        steps = check("substeps", self.substeps, ESTIMATOR_FIELDS["substeps"])
        with one_blas_thread():
            n, before = (1 if steps == "auto" else steps), 0.0
            while True:
                self._fit(experiments, n)
                self.substeps_, self.step_gap_ = n, self._step_gap()
                if (
                    steps != "auto"
                    or self.step_gap_ <= STEP_TOLERANCE
                    or n >= MAX_AUTO_SUBSTEPS
                    # diverged twice: a finer step is not what the fit lacks
                    or math.isinf(self.step_gap_)
                    and math.isinf(before)
                ):
                    break
                n, before = 2 * n, self.step_gap_
        worse = {o: f for o, f in self.fit_.items() if f < 0.0}
        if worse and not any("diverges" in w for w in self.warnings_):
            self.warnings_.append(
                "the fitted model predicts "
                + ", ".join(f"{o} ({f:.0f} %)" for o, f in worse.items())
                + " worse than a constant at the mean: the model does not describe these "
                "logs, and its intervals say nothing"
            )
        if math.isfinite(self.step_gap_) and self.step_gap_ > STEP_TOLERANCE:
            self.warnings_.append(
                f"the fitted model's simulation moves by {self.step_gap_:.2g} of its misfit "
                f"when the integration step is halved ({n} RK4 steps per sample of "
                f"{self._prob.dt:g} s): the estimates depend on the step"
                + (", raise substeps" if steps != "auto" else "")
            )
        return self

    def _step_gap(self) -> float:
        theta = np.array([self.estimates_[k] for k in self.free_])
        return step_gap(self._prob, self._exps, theta, self._w_final, self._x0_fitted, self._outs)

    # -- set-up ----------------------------------------------------------------
    def _setup(self, experiments, substeps: int = 1):
        opts = check_fields(self.get_params(), ESTIMATOR_FIELDS)
        model = get_model(self.model)
        exps = _as_list(experiments)
        vehicle = self.vehicle or default_vehicle()
        params = model.parameters
        own = f"a parameter of model {model.name} ({', '.join(params)})"
        free = list(model.free if self.free is None else opts["free"])
        check("free", free, ListOf(Options(*params, desc=own), nonempty=True, unique=True))
        init = {p: getattr(vehicle, p) for p in params}
        # the mass is never estimated (it enters only with the added masses) but may be set
        init.update(
            check_fields(
                self.initial or {},
                {
                    **dict.fromkeys(params, _START),
                    "m": Real(lo=0.0, hi=MAX_MAGNITUDE, closed="right", unit="kg"),
                },
                prefix="initial.",
            )
        )
        try:  # a start that is no vehicle (an effective inertia of 0) cannot be fitted from
            dataclasses.replace(vehicle, **init).validate()
        except ValidationError as exc:
            raise type(exc)(f"the starting values (initial and the vehicle's): {exc}") from None
        lb = np.full(len(free), -np.inf)
        ub = np.full(len(free), np.inf)
        bounds = check_fields(self.bounds or {}, dict.fromkeys(free, _BOUND), prefix="bounds.")
        self.bound_notes_ = []
        if opts["physical"]:
            values = {**{n: getattr(vehicle, n) for n in ("m", "I_x", "I_y", "I_z")}, **init}
            values.update(
                {
                    n: getattr(vehicle, n)
                    for ax in PHYSICAL_AXES.values()
                    for n in (ax[0], *ax[2])
                    if n not in values
                }
            )
            phys, self.bound_notes_ = physical_bounds(values, free, given=bounds)
            bounds = {**phys, **bounds}
        for k, (lo, hi) in bounds.items():
            lo, hi = float(lo), float(hi)
            if not lo < hi:
                raise invalid(f"bounds.{k}", self.bounds[k], "(lower, upper) with lower < upper")
            # a finite bound past a vehicle's range is held to it (past it the dynamics
            # overflow in the fit); an infinite one stays open, as the optimiser treats an
            # open side on its own terms (its scaling differs for a finite bound)
            lo = max(lo, -MAX_MAGNITUDE) if math.isfinite(lo) else lo
            hi = min(hi, MAX_MAGNITUDE) if math.isfinite(hi) else hi
            if not lo < hi:  # the whole range past a vehicle's numbers
                raise invalid(
                    f"bounds.{k}",
                    self.bounds[k],
                    f"a range that overlaps a vehicle's numbers, [-{MAX_MAGNITUDE:g}, "
                    f"{MAX_MAGNITUDE:g}]",
                )
            j = free.index(k)
            lb[j], ub[j] = lo, hi
            if not lo <= init[k] <= hi:
                raise invalid(
                    f"initial.{k}", init[k], f"within its bounds [{lo:g}, {hi:g}] (bounds.{k})"
                )
        _preflight(model, free, exps)
        base = _model_vehicle(vehicle, model, {k: v for k, v in init.items() if k not in free})
        prob = _Problem(model, base, free, exps, substeps)
        self._exps = exps
        theta0 = np.array([init[p] for p in free])
        if self.noise_std is not None:
            sig = noise_levels(self.noise_std, model.outputs, field="noise_std", std=_KNOWN_STD)
            self._fixed_w = 1.0 / np.array([sig[o] for o in model.outputs])
        else:
            self._fixed_w = None
        self._opts = opts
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
        res = _least_squares()(
            fun,
            z0,
            jac=lambda z: fun.jacobian(z, scale=scale),
            bounds=(lb, ub),
            x_scale=scale,
            method="trf",
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-12,
            max_nfev=self._opts["max_nfev"],
        )
        return res

    def _solve_reweighted(self, prob, residual, w, z0, lb, ub):
        """Least squares with weights ``w``, then once more with the noise weights.

        Unless the weights are fixed, the second pass weights each output by
        1 / (its estimated noise std), the maximum-likelihood weighting for white
        sensor noise. ``residual(w)`` builds the residual; returns ``(fun, res, w)``.
        """
        fun = residual(w)
        res = self._solve(fun, z0, self._scale_z(z0), lb, ub)
        if self._opts["reweight"] and self._fixed_w is None and prob.ny > 1:
            sig = np.maximum(self._residual_std(prob, fun(res.x), w, fun.off), prob.noise_floor)
            w = 1.0 / sig
            fun = residual(w)
            res = self._solve(fun, res.x, self._scale_z(res.x), lb, ub)
        return fun, res, w

    # -- the fit measure of a parameter set -------------------------------------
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
            # back as far as the data allow: the start may cost misfit, but no more than
            # the 95 % likelihood-ratio region of the directions admits
            allowed = s2 * chdtri(null.shape[1], 0.05) if s2 > 0 else 0.0
            if not (rp @ rp <= (r @ r) * (1 + 1e-8) + allowed + 1e-300):
                fun(z)
                break
            z = zp
        self.estimates_ = dict(zip(self._free, map(float, theta)))
        self.std_errors_ = dict(zip(self._free, map(float, se[:P])))
        self.conf_int_ = {
            k: interval(v, s, tq) for (k, v), s in zip(self.estimates_.items(), se[:P])
        }
        # the same estimates' intervals for coloured residuals (the sim residual's layout)
        self.coloured_std_errors_, self.coloured_conf_int_, self.hac_lags_ = {}, {}, 0
        if hasattr(fun, "off"):
            Ch, lags = coloured_covariance(J, r, scale, fun.off, prob.ny)
            seh = np.sqrt(np.maximum(np.diag(Ch), 0.0))[:P]
            seh = np.where(np.isfinite(se[:P]), seh, np.inf)
            self.coloured_std_errors_ = dict(zip(self._free, map(float, seh)))
            self.coloured_conf_int_ = {
                k: interval(v, s, tq) for (k, v), s in zip(self.estimates_.items(), seh)
            }
            self.hac_lags_ = int(lags)
        self.cov_ = C[:P, :P]
        self.combinations_ = combos
        self.identifiability_ = info
        self.identifiable_ = {k: info["identifiable"][k] for k in self._free}
        self.warnings_ = list(info["messages"])
        # an undetermined estimate left far from its start was taken there by the model's
        # fixed terms or by the optimiser's path, not by the data
        self.drifted_ = [
            k
            for k in self._free
            if not info["identifiable"][k]
            and abs(self.estimates_[k] - self._init[k])
            > DRIFT_FACTOR * max(abs(self._init[k]), self._theta_scale[self._free.index(k)])
        ]
        if self.drifted_:
            one = len(self.drifted_) == 1
            are, them, their = ("is", "it", "its") if one else ("are", "them", "their")
            self.warnings_.append(
                f"{', '.join(self.drifted_)} = "
                + ", ".join(f"{self.estimates_[p]:.4g}" for p in self.drifted_)
                + f" {are} not determined by the logs: the fit took {them} along a direction "
                f"the outputs hardly depend on, more than {DRIFT_FACTOR:g} times {their} "
                f"start's size away, and no point nearer the start fits as well; fix {them} "
                f"(leave {them} out of --free) or fit logs that excite {their} axis"
            )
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
            self.warnings_ += _large_added_masses(v, self._free)
        except ValidationError as exc:
            self.vehicle_ = None
            self.warnings_.append(f"the estimates do not make a valid vehicle: {exc}")
        if not res.success:
            self.warnings_.append(f"least_squares stopped without converging: {res.message}")
        if hasattr(fun, "off"):
            gone = [
                prob.sources[e]
                for e in range(prob.E)
                if np.all(r[fun.off[e] : fun.off[e + 1]] == _PENALTY)
            ]
            if gone:
                # a diverged simulation leaves a constant residual: the Jacobian is zero there
                # and every parameter would be called "not identifiable", which is not the cause
                self.warnings_.insert(
                    0,
                    f"the model simulated with these estimates diverges on {len(gone)} of "
                    f"{prob.E} experiment(s) ({gone[0]}): they are not a fit; start from other "
                    "values (--initial), bound the parameters (--bound) or take more "
                    "integration steps per sample (--substeps)",
                )
        self.unexcited_ = [
            name
            for name in self._model.inputs
            if not any(np.any(tau[:, FORCES.index(name)]) for tau in prob.tau)
        ]
        for name in self.unexcited_:
            self.warnings_.insert(
                0,
                f"input {name} is zero in every experiment: the axis it drives is "
                "not excited, and parameters only it reveals cannot be identified",
            )
        return z

    def _scale_z(self, z):
        P = len(self._free)
        # an estimate near 0 (a bound at 0) keeps a step the Jacobian can see
        th = np.where(
            z[:P] != 0, np.maximum(np.abs(z[:P]), 1e-3 * self._theta_scale), self._theta_scale
        )
        rest = z[P:]
        if rest.size:
            sc_x0 = np.concatenate([self._prob.y_std[self._prob.meas_cols]] * self._prob.E)
            return np.concatenate([th, sc_x0])
        return th

    def _record(self, prob, t_start, fun, r, w, initial_fit, compared):
        """Learned attributes every fit sets: noise, fits, simulated outputs, work, time."""
        sig = self._residual_std(prob, r, w, fun.off)
        self.noise_std_ = dict(zip(prob.outputs, map(float, sig)))
        pooled, per, x0, outs = compared
        self._x0_fitted, self._outs = x0, outs
        self.dt_ = prob.dt
        self.fit_, self.fit_per_experiment_ = pooled, per
        self.initial_fit_ = initial_fit
        self.simulated_ = [dict(zip(prob.outputs, o.T)) for o in outs]
        self._w_final = w
        self.n_engine_calls_ = prob.n_calls
        self.n_candidates_ = prob.n_candidates
        self.n_steps_ = prob.n_steps
        self.n_simulations_ = prob.n_simulations()
        self.fit_time_ = time.perf_counter() - t_start
        self.experiments_ = list(prob.sources)

    def predict(self, experiments) -> list[dict]:
        """Simulated outputs of the fitted model for ``experiments`` (initial state estimated)."""
        prob, (_, _, _, outs) = self._compare_fitted(experiments)
        return [dict(zip(prob.outputs, o.T)) for o in outs]

    def score(self, experiments) -> float:
        """Mean simulation fit (%) over the outputs (MATLAB's compare)."""
        _, (pooled, _, _, _) = self._compare_fitted(experiments)
        return float(np.mean(list(pooled.values())))

    def _compare_fitted(self, experiments):
        """:meth:`_compare` of the estimate on other experiments: (problem, its result)."""
        self._check_fitted()
        exps = _as_list(experiments)
        prob = _Problem(self._model, self._prob.base, self._free, exps, self.substeps_)
        theta = np.array([self.estimates_[k] for k in self.free_])
        return prob, _compare_sim(prob, theta, self._w_final)

    def _check_fitted(self):
        if not hasattr(self, "estimates_"):
            raise invalid(
                f"{type(self).__name__}.estimates_",
                MISSING,
                "fit(...) first (the estimator is not fitted)",
            )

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
            "drifted": self.drifted_,
            "unexcited": self.unexcited_,
            "combinations": self.combinations_,
            "fit": self.fit_,
            "fit_per_experiment": self.fit_per_experiment_,
            "initial_fit": self.initial_fit_,
            "noise_std": self.noise_std_,
            "warnings": self.warnings_,
            "bounds": self.bound_notes_,
            "identifiability": {k: v for k, v in self.identifiability_.items() if k != "messages"},
            "n_simulations": self.n_simulations_,
            "n_engine_calls": self.n_engine_calls_,
            "n_steps": self.n_steps_,
            "substeps": self.substeps_,
            "step_gap": self.step_gap_,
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
        ``{name: (lower, upper)}`` for free parameters; they replace the physical ones.
    physical : bool
        Bound an axis's free added mass and damping derivatives so that it stays physical
        where its start is (:func:`physical_bounds`; ``bound_notes_`` says what was done).
        Table 1 read literally has negative effective inertias in yaw and pitch and a
        positive roll damping: those axes start outside and stay unbounded.
    initial : dict, optional
        Starting values of free parameters and values of fixed ones.
    noise_std : float, dict or "realistic", optional
        Known sensor noise; fixes the weights.
    initial_state : {"estimate", "measured", "zero"}
        Initial state of each experiment's simulation.
    start : {"vehicle", "equation-error"}
        Where the fit starts: the vehicle's (and ``initial``'s) values, or the
        equation-error estimate (:func:`equation_error`; ``start_`` records it), which
        needs no simulation and so cannot run away from a poor first guess.
    substeps : int or "auto"
        RK4 steps per sample interval; "auto" (the default) finds the fewest, 1, 2, 4, ...,
        at which the estimate no longer depends on them (:meth:`fit`; ``substeps_`` and
        ``step_gap_`` record it).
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
    drifted_ : list of str
        Free parameters the data do not determine whose estimates ended more than
        :data:`DRIFT_FACTOR` times their start's size from it: arbitrary, and not written
        by ``identify --out``.
    unexcited_ : list of str
        The model's inputs that are zero in every experiment: the axes they drive are
        not excited (with every input zero, ``identify --out`` writes no vehicle file).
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

    def __init__(
        self, model="surge", *, initial_state: str = "estimate", start: str = "vehicle", **kw
    ):
        super().__init__(model, **kw)
        self.initial_state = initial_state
        self.start = start

    def get_params(self) -> dict:
        return {**super().get_params(), "initial_state": self.initial_state, "start": self.start}

    def _fit(self, experiments, substeps: int):
        t0 = time.perf_counter()
        prob = self._setup(experiments, substeps)
        w = self._weights0(prob)
        init_pooled, _, _, _ = _compare_sim(prob, self._theta0, w)
        mode = self.initial_state
        nm = len(prob.meas_idx)
        names = list(self._free)
        z0 = self._theta0.copy()
        self.start_ = {"start": "vehicle", "values": dict(zip(names, map(float, z0)))}
        if self.start == "equation-error":
            theta, note = equation_error(prob, self._theta0, self._lb, self._ub)
            if theta is None:
                self.start_["note"] = note
            else:
                z0 = theta
                self.start_ = {
                    "start": "equation-error",
                    "values": dict(zip(names, map(float, theta))),
                }
        if mode == "estimate" and nm:
            z0 = np.concatenate([z0] + [prob.x0_measured[e][prob.meas_idx] for e in range(prob.E)])
            names += [f"x0[{e + 1}].{s}" for e in range(prob.E) for s in prob.meas_names]
        elif mode == "estimate":
            mode = "zero"
        lb = np.concatenate([self._lb, np.full(z0.size - len(self._free), -np.inf)])
        ub = np.concatenate([self._ub, np.full(z0.size - len(self._free), np.inf)])
        fun, res, w = self._solve_reweighted(
            prob, lambda wt: _SimResidual(prob, wt, x0_mode=mode), w, z0, lb, ub
        )
        zf = self._finish(prob, fun, res, w, names, z0)
        theta = zf[: len(self._free)]
        r = fun(zf)
        _, x0s = fun.split(zf)
        self.x0_ = [{s: float(x[FULL_STATE.index(s)]) for s in self._model.states} for x in x0s]
        compared = _compare_sim(prob, theta, w, x0=[x[prob.meas_idx] for x in x0s])
        self._record(prob, t0, fun, r, w, init_pooled, compared)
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

    def _fit(self, experiments, substeps: int):
        t0 = time.perf_counter()
        prob = self._setup(experiments, substeps)
        w = self._weights0(prob)
        init_pooled, _, _, _ = _compare_sim(prob, self._theta0, w)
        z0 = self._theta0.copy()
        horizon = self._opts["horizon"]
        fun, res, w = self._solve_reweighted(
            prob, lambda wt: _PemResidual(prob, wt, horizon), w, z0, self._lb, self._ub
        )
        theta = self._finish(prob, fun, res, w, list(self._free), z0)
        r = fun(theta)
        ys = np.vstack([prob.y[e][horizon:] for e in range(prob.E)])
        err = np.vstack(
            [r[fun.off[e] : fun.off[e + 1]].reshape(-1, prob.ny) / w for e in range(prob.E)]
        )
        self.prediction_fit_ = fit_by_output(prob.outputs, ys, ys - err)
        compared = _compare_sim(prob, theta, w)
        self.x0_ = [{s: float(v) for s, v in zip(prob.meas_names, x)} for x in compared[2]]
        self._record(prob, t0, fun, r, w, init_pooled, compared)
        return self


ESTIMATORS = {"sim": SimulationErrorEstimator, "pem": PredictionErrorEstimator}


def make_estimator(method: str, model, *, horizon: int = 1, **kw) -> _GreyBoxEstimator:
    """An unfitted estimator of ``method`` (``sim`` or ``pem``; ``horizon`` is pem's only)."""
    if method == "pem":
        kw["horizon"] = horizon
    return ESTIMATORS[method](model, **kw)


def final_method(result: dict) -> str:
    """The method whose estimates a result reports as final: sim if it ran, else the first."""
    return "sim" if "sim" in result["methods"] else result["methods"][0]


#: Longest input delay :func:`search_delay` tries by default (s).
MAX_SEARCHED_DELAY = 0.5


def search_delay(
    experiments, model, *, max_delay: float = MAX_SEARCHED_DELAY, **identify_args
) -> tuple[float, list[tuple[float, float]], dict]:
    """The input delay at which a model fits the logs best, in whole samples from 0 to
    ``max_delay`` s.

    Each delay shifts the inputs (:func:`~auvtune.sysid.logs.delay_inputs`) and refits
    (:func:`identify`, with ``identify_args``, without the across-experiment intervals);
    the score is the final method's fit % averaged over the outputs.

    Returns
    -------
    delay : float
        The delay with the best score (the shortest of equal ones; scores that are not a
        number are passed over), s.
    searched : list of (float, float)
        Each delay tried and its score.
    result : dict
        :func:`identify`'s result at that delay, so that a caller need not fit it again
        (without the across-experiment intervals: refit with ``across=True`` for them).
    """
    experiments = list(experiments)
    if not experiments:
        raise invalid("experiments", experiments, "at least one experiment")
    check("max_delay", max_delay, Real(lo=0.0, hi=60.0, unit="s"))
    step = experiments[0].dt
    searched, results = [], []
    for k in range(int(round(max_delay / step)) + 1):
        delayed = [delay_inputs(e, k * step) for e in experiments]
        r = identify(delayed, model, **{**identify_args, "across": False})
        searched.append((k * step, float(np.mean(list(r["fit"][final_method(r)].values())))))
        results.append(r)
    # a delay whose score is not a number (a constant output) is no candidate
    scored = [i for i, x in enumerate(searched) if math.isfinite(x[1])] or [0]
    best = max(scored, key=lambda i: searched[i][1])
    return searched[best][0], searched, results[best]


def not_determined(result: dict, method: str | None = None) -> str | None:
    """Why a result's estimates are no vehicle to use, or ``None`` if they may be.

    Three cases: every input of the model is zero in every experiment (nothing excites
    it, so its parameters keep their start or go anywhere; with one input of two at zero
    the identifiability analysis and the drift test judge each parameter); the fitted
    model predicts no output better than a constant at its mean (fit % <= 0, or not a
    number, for every output); or a free parameter the data do not determine ended far
    from its start (``drifted_`` of :class:`SimulationErrorEstimator`). The command line
    writes no vehicle file for any of them; :func:`identified_vehicle` still makes the
    vehicle for a library caller, with the case in its provenance.
    """
    meth = check("method", method, [None, Options(*result["methods"])]) or final_method(result)
    zero = result.get("unexcited", [])
    if zero and "inputs" in result and len(zero) == len(result["inputs"]):
        return (
            f"input{'s' if len(zero) > 1 else ''} {', '.join(zero)} "
            f"{'are' if len(zero) > 1 else 'is'} zero in every log, so nothing excites the "
            "model; fit logs in which the vehicle is driven"
        )
    fit = result["fit"][meth]
    if fit and all(not (f > 0) for f in fit.values()):  # NaN (a constant output) explains none
        return (
            "the fitted model predicts no output better than a constant at its mean (fit % "
            + ", ".join(f"{o} {f:.1f}" for o, f in fit.items())
            + "); the model does not describe these logs"
        )
    drifted = result["drifted"][meth]
    if drifted:
        one = len(drifted) == 1
        return (
            f"{', '.join(drifted)} {'is' if one else 'are'} not determined by the logs, as "
            f"the warnings say; leave {'it' if one else 'them'} out of the free parameters "
            f"(--free) or fit logs that excite {'its' if one else 'their'} axis"
        )
    return None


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
    start: str = "vehicle",
    across: bool = False,
    physical: bool = True,
    substeps: int | str = "auto",
) -> dict:
    """Fit a model with one or both estimators and return plain data (``start``: where the
    simulation-error fit starts, :class:`SimulationErrorEstimator`; ``physical``: default
    bounds that keep the axes physical where they start so, :func:`physical_bounds`).

    Returns
    -------
    dict
        ``estimates``, ``std_errors``, ``conf_int``, ``fit`` (per method, per
        output, %; ``fit["initial"]`` is the initial model's), ``combinations``,
        ``warnings``, ``identifiability``, ``noise_std``, work counters, the RK4
        ``substeps`` per sample each fit used (``substeps``: a number, or "auto",
        :meth:`SimulationErrorEstimator.fit`) and ``estimators`` (the fitted objects, not
        JSON data).
    """
    check("method", method, Options(*METHODS, "both"))
    methods = list(METHODS) if method == "both" else [method]
    m = get_model(model)
    kw = dict(
        vehicle=vehicle,
        free=free,
        bounds=bounds,
        initial=initial,
        noise_std=noise_std,
        physical=physical,
        substeps=substeps,
    )
    fitted = {}
    check("start", start, Options(*STARTS))
    for meth in methods:
        extra = {"start": start} if meth == "sim" else {}
        fitted[meth] = make_estimator(meth, m, horizon=horizon, **kw, **extra).fit(experiments)
    first = fitted[methods[0]]
    out = {
        "model": m.name,
        "title": m.title,
        "methods": methods,
        "free": first.free_,
        "initial": first.initial_,
        "fixed": first.fixed_,
        "inputs": list(m.inputs),
        "outputs": list(m.outputs),
        "experiments": first.experiments_,
        "estimates": {k: e.estimates_ for k, e in fitted.items()},
        "std_errors": {k: e.std_errors_ for k, e in fitted.items()},
        "conf_int": {k: {p: list(ci) for p, ci in e.conf_int_.items()} for k, e in fitted.items()},
        # intervals for coloured residuals (Newey-West; simulation error only)
        "coloured_std_errors": {
            k: e.coloured_std_errors_ for k, e in fitted.items() if e.coloured_std_errors_
        },
        "coloured_conf_int": {
            k: {p: [float(x) for x in ci] for p, ci in e.coloured_conf_int_.items()}
            for k, e in fitted.items()
            if e.coloured_conf_int_
        },
        "coloured_lags": {k: e.hac_lags_ for k, e in fitted.items() if e.coloured_conf_int_},
        "start": {k: e.start_ for k, e in fitted.items() if hasattr(e, "start_")},
        "identifiable": {k: e.identifiable_ for k, e in fitted.items()},
        "drifted": {k: e.drifted_ for k, e in fitted.items()},
        "unexcited": first.unexcited_,
        "fit": {"initial": first.initial_fit_, **{k: e.fit_ for k, e in fitted.items()}},
        "fit_per_experiment": {k: e.fit_per_experiment_ for k, e in fitted.items()},
        "combinations": {k: e.combinations_ for k, e in fitted.items()},
        "noise_std": {k: e.noise_std_ for k, e in fitted.items()},
        "warnings": {k: e.warnings_ for k, e in fitted.items()},
        "bounds": first.bound_notes_,
        "identifiability": {
            k: {kk: vv for kk, vv in e.identifiability_.items() if kk != "messages"}
            for k, e in fitted.items()
        },
        "n_simulations": {k: e.n_simulations_ for k, e in fitted.items()},
        "n_engine_calls": {k: e.n_engine_calls_ for k, e in fitted.items()},
        "seconds": {k: e.fit_time_ for k, e in fitted.items()},
        "dt": first.dt_,
        "substeps": {k: e.substeps_ for k, e in fitted.items()},
        "step_gap": {k: e.step_gap_ for k, e in fitted.items()},
        "estimators": fitted,
    }
    if "pem" in fitted:
        out["prediction_fit"] = {"pem": fitted["pem"].prediction_fit_, "horizon": horizon}
    if across:
        out["across"] = across_experiments(experiments, m, fitted, kw, start)
    return out


def across_experiments(experiments, model, fitted: dict, kw: dict, start: str) -> dict:
    """Intervals from the spread of the estimates across experiments (leave one out).

    Each experiment is left out in turn and the rest refitted (from the full fit's
    estimates); the jackknife standard error ``sqrt((E - 1) / E sum (theta_-e - mean)^2)``
    says how much the estimates move between experiments, whatever the noise, the model's
    errors or the closed loop that made them: what the white-noise and coloured-residual
    intervals, both computed from within each experiment, cannot see. 95 % intervals with
    the t quantile on E - 1 degrees of freedom. Needs three experiments or more.
    """
    exps = _as_list(experiments)
    E = len(exps)
    if E < 3:
        raise invalid(
            "experiments",
            f"{E} experiment(s)",
            "at least 3 experiments (logs or segments) to leave one out at a time",
        )
    out = {}
    for meth, est in fitted.items():
        names = est.free_
        init = {**(kw.get("initial") or {}), **est.estimates_}
        extra = {"start": start} if meth == "sim" else {}
        thetas = []
        for e in range(E):
            rest = exps[:e] + exps[e + 1 :]
            refit = make_estimator(
                meth,
                model,
                horizon=est.get_params().get("horizon", 1),
                # the whole fit's step: the spread is the data's, not the integrator's
                **{**kw, "initial": init, "substeps": est.substeps_},
                **extra,
            ).fit(rest)
            thetas.append([refit.estimates_[p] for p in names])
        th = np.array(thetas)
        se = np.sqrt((E - 1) / E * np.sum((th - th.mean(axis=0)) ** 2, axis=0))
        # stdtrit is what scipy.stats.t.ppf evaluates, without importing scipy.stats (0.4-0.6 s)
        from scipy.special import stdtrit

        tq = float(stdtrit(E - 1, 0.975))
        out[meth] = {
            "experiments": E,
            "estimates_left_out": {p: th[:, j].tolist() for j, p in enumerate(names)},
            "std_errors": dict(zip(names, map(float, se))),
            "conf_int": {
                p: [est.estimates_[p] - tq * s, est.estimates_[p] + tq * s]
                for p, s in zip(names, map(float, se))
            },
        }
    return out


def identified_vehicle(
    result: dict, method: str | None = None, logs=(), name: str | None = None
) -> Vehicle:
    """The vehicle with a method's estimates and a provenance record.

    The record names the logs, the method, the parameters estimated and the ones
    inherited (and from which file), the fit (and the held-out fit, where the result
    has one), the intervals and the date. ``name``: the new vehicle's name (default: the
    base vehicle's with ``-identified``).
    """
    meth = check("method", method, [None, Options(*result["methods"])]) or final_method(result)
    est = result["estimators"][meth]
    horizon = result.get("prediction_fit", {}).get("horizon", 1)
    if est.vehicle_ is None:
        raise invalid(
            "method",
            meth,
            f"a method whose estimates make a valid vehicle ({est.warnings_[-1]})",
        )
    prov = {
        "identified_by": "auvtune identify",
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "model": result["model"],
        "method": meth,
        "estimator": "simulation error (nlgreyest-like)"
        if meth == "sim"
        else f"{horizon}-step prediction error (pem-like)",
        "logs": [str(x) for x in logs] or result["experiments"],
        "free": result["free"],
        "fit_percent": {k: round(v, 3) for k, v in result["fit"][meth].items()},
        "initial_fit_percent": {k: round(v, 3) for k, v in result["fit"]["initial"].items()},
        "std_errors": result["std_errors"][meth],
        "intervals_95": {k: [float(x) for x in v] for k, v in result["conf_int"][meth].items()},
        "intervals_95_coloured": result.get("coloured_conf_int", {}).get(meth, {}),
        "intervals_95_across_experiments": result.get("across", {})
        .get(meth, {})
        .get("conf_int", {}),
        "bounds": result.get("bounds", []),
        "based_on": est.vehicle_.source,
        "inherited": [p for p in est.vehicle_.parameters() if p not in result["free"]],
    }
    if est.drifted_:
        # a library caller may still make the vehicle (the CLI refuses to write it)
        prov["arbitrary"] = list(est.drifted_)
    if result.get("unexcited"):
        prov["unexcited_inputs"] = list(result["unexcited"])
    if result.get("input_delay"):
        prov["input_delay_s"] = float(result["input_delay"])
    if "test_fit" in result:
        prov["holdout_logs"] = result.get("holdout", [])
        prov["test_fit_percent"] = {k: round(v, 3) for k, v in result["test_fit"].items()}
    unident = [k for k, ok in result["identifiable"][meth].items() if not ok]
    if unident:
        prov["not_identifiable"] = unident
    new_name = name or f"{est.vehicle_.name}-identified"
    check("name", new_name, String(nonempty=True))
    return dataclasses.replace(
        est.vehicle_,
        provenance=prov,
        name=new_name,
        description=f"{result['model']} identified from {len(prov['logs'])} log(s) by "
        f"auvtune identify ({meth}), on {est.vehicle_.name}",
    )


def compare(experiments, model, vehicle: Vehicle | None = None) -> dict:
    """MATLAB's ``compare``: ``model`` with ``vehicle``'s parameters, simulated on logs.

    Nothing is fitted but each experiment's initial state (estimated on the measured
    outputs, as ``compare`` does): the fit says how well the vehicle file predicts data it
    was not identified on.

    Returns
    -------
    dict
        ``outputs``; ``fit`` (% per output, all experiments pooled); ``experiments``: per
        experiment its ``source``, ``samples``, ``fit``, and the arrays ``t``, ``measured``
        and ``simulated`` (samples x outputs); ``substeps``, the RK4 steps per sample the
        simulation needed (1, 2, 4, ...: halving the step moves it by at most
        :data:`STEP_TOLERANCE` of its misfit, ``step_gap``).
    """
    m = get_model(model)
    exps = _as_list(experiments)
    v = vehicle or default_vehicle()
    base = _model_vehicle(v, m, {})
    free = [m.free[0]]  # the problem's shape; its value stays the vehicle's
    theta = np.array([getattr(base, free[0])], float)
    n = 1  # as the estimators' "auto": the fewest steps the simulation no longer depends on
    while True:
        prob = _Problem(m, base, free, exps, n)
        w = 1.0 / prob.y_std
        pooled, per, x0, outs = _compare_sim(prob, theta, w)
        gap = step_gap(prob, exps, theta, w, x0, outs)
        if gap <= STEP_TOLERANCE or n >= MAX_AUTO_SUBSTEPS:
            break
        n *= 2
    cols = [FORCES.index(f) for f in m.inputs]
    return {
        "model": m.name,
        "vehicle": v.name,
        "outputs": list(m.outputs),
        "inputs": list(m.inputs),
        "fit": pooled,
        "substeps": n,
        "step_gap": gap,
        "experiments": [
            {
                "source": e.source,
                "samples": e.samples,
                "fit": per[i],
                "t": e.t,
                "measured": prob.y[i],
                "simulated": outs[i],
                "input": e.tau[:, cols],
            }
            for i, e in enumerate(exps)
        ],
    }
