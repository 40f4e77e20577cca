"""Designing and simulating the candidates of a study (steps 7-8), nominal or robust.

An :class:`Evaluator` turns a chunk of candidates (parameter rows and the
searched extras) into the trial columns of :data:`auvtune.store.TRIAL_COLUMNS`.
A nominal study runs every candidate once on the study's vehicle; a robust one
(``StudyConfig.robust``) runs it once per scenario of its set, in the same
batched engine call, and ranks it by a statistic over the scenarios
(:func:`auvtune.scenarios.aggregate`). Both design and simulate through
:func:`auvtune.simulation.simulate`, the path of a single run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time

import numpy as np

from .. import kernels as kn
from .. import reference as refmod
from ..control import SMCDesign, Status
from ..engine import BatchResult
from ..environment import NOMINAL
from ..resources import BoundedCache
from ..scenarios import ScenarioArrays, aggregate
from ..simulation import design_candidates, simulate
from ..store import MAX_PARAMS, TRIAL_COLUMNS
from ..validation import invalid
from .config import StudyConfig
from .grid import DIGITS

#: The columns of a trial row that a simulation measures (the others are the
#: candidate, its status and the reason); NaN unless the candidate is ok.
FIGURES = (
    "sae",
    "iae",
    "responsiveness",
    "normalised_responsiveness",
    "excluded_samples",
    "thrust_peak",
    "thrust_tv",
    "thrust_int_sq",
)


def run_figures(res: BatchResult) -> dict[str, np.ndarray]:
    """The :data:`FIGURES` of every run of ``res``: thrust over the five thrusters (the
    largest peak, the summed total variation and the summed integral of f^2)."""
    return {
        "sae": res.sae,
        "iae": res.iae,
        "responsiveness": res.responsiveness,
        "normalised_responsiveness": res.normalised_responsiveness,
        "excluded_samples": np.asarray(res.excluded_samples, np.float64),
        "thrust_peak": res.thrust_peak.max(axis=1),
        "thrust_tv": res.thrust_tv.sum(axis=1),
        "thrust_int_sq": res.thrust_integral_sq.sum(axis=1),
    }


def trial_columns(
    params: np.ndarray, omega_o, eta, phi, status, reason: list, figures: dict, tracking_time=None
) -> dict:
    """The columns of :data:`auvtune.store.TRIAL_COLUMNS` of ``N`` candidates.

    ``p1..p5`` are the parameter rows (NaN past the subsystem's count), the
    ``figures`` (one value per candidate) are kept only where ``status`` is ok; a
    pruned candidate keeps ``sae`` and ``iae``, lower bounds of its error.
    """
    N = params.shape[0]
    ok = np.asarray(status) == Status.OK
    bounded = ok | (np.asarray(status) == Status.PRUNED)
    nan = np.full(N, np.nan)
    cols = {f"p{j + 1}": (params[:, j] if j < params.shape[1] else nan) for j in range(MAX_PARAMS)}
    # copies: a remembered robust run (_ROBUST_RUNS) holds the per-candidate arrays
    cols.update(
        eta=np.array(eta, np.float64),
        phi=np.array(phi, np.float64),
        omega_o=np.array(omega_o, np.float64),
        tracking_time=nan if tracking_time is None else np.array(tracking_time, np.float64),
        status=np.asarray(status).astype(np.int8),
        reason=reason,
    )
    for k in FIGURES:
        keep = bounded if k in ("sae", "iae") else ok
        cols[k] = np.where(keep, np.asarray(figures[k], np.float64), np.nan)
    return {c: cols[c] for c in TRIAL_COLUMNS}


@dataclasses.dataclass(frozen=True, eq=False)
class ScenarioRun:
    """Candidates designed and simulated in every scenario of a study (:func:`run_scenarios`).

    Attributes
    ----------
    result : BatchResult
        The ``N x S`` runs, scenario-major: run ``s N + c`` is candidate ``c``
        in scenario ``s`` (runs in flight together mostly share a scenario's
        arrays in cache). :meth:`per_candidate` turns a per-run array into
        (N, S, ...).
    arrays : ScenarioArrays or None
        The scenarios; None for the nominal vehicle (S = 1).
    failed : ndarray (N,) of bool
        Candidates whose design failed.
    design : PIDesign or SMCDesign
        The design of every run, on the nominal vehicle: its first N rows are
        the candidates'.
    omega_o, eta, phi, tracking_time : ndarray (N,)
        Per candidate: the smoothing filter's omega_o (NaN when raw), eta and
        phi (NaN for surge), the searched tracking time of back-calculation (NaN where
        it is not searched).
    seconds : dict
        Seconds spent in ``"design"`` and ``"simulate"``.
    """

    result: BatchResult
    arrays: ScenarioArrays | None
    failed: np.ndarray
    design: object
    omega_o: np.ndarray
    eta: np.ndarray
    phi: np.ndarray
    seconds: dict
    tracking_time: np.ndarray | None = None

    @property
    def N(self) -> int:
        return len(self.failed)

    @property
    def S(self) -> int:
        return 1 if self.arrays is None else self.arrays.S

    def per_candidate(self, a) -> np.ndarray:
        """A per-run array (length ``N S``, or ``N S`` rows) as (N, S, ...)."""
        a = np.asarray(a)
        return np.swapaxes(a.reshape((-1, self.N) + a.shape[1:]), 0, 1)

    def reasons(self) -> list:
        """Per candidate: why its design failed, else None."""
        reason = [None] * self.N
        for i in np.flatnonzero(self.failed):
            reason[i] = "design failed: " + self.design.reason(int(i))
        return reason


class Evaluator:
    """Designs and simulates candidates of a study (steps 7-8), one chunk at a time.

    Built from a :class:`StudyConfig`; holds the vehicle and the reference(s)
    (one per searched omega_o). Calling it returns the trial columns of
    :data:`auvtune.store.TRIAL_COLUMNS` and the seconds spent designing and
    simulating.
    """

    def __init__(self, config: StudyConfig):
        self.config = config
        self.vehicle = config.vehicle
        self.sub = config.subsystem
        self.settings = config.settings
        self._refs: dict[float, int] = {}
        self._arrays: ScenarioArrays | None = None
        self.refs: list[refmod.Reference] = []
        for name, ax in config.extra_axes():
            if name == "omega_o":
                for w in ax.values():
                    self._ref(float(w))
        self._ref(float(config.reference.omega_o))

    def _ref(self, omega_o: float) -> int:
        key = round(omega_o, DIGITS)
        if key not in self._refs:
            r = self.config.reference
            self.refs.append(
                refmod.make(
                    r.signal,
                    self.sub,
                    dt=self.settings.dt,
                    duration=r.duration,
                    smooth=r.smooth,
                    omega_o=omega_o,
                    zeta_o=r.zeta_o,
                )
            )
            self._refs[key] = len(self.refs) - 1
        return self._refs[key]

    def candidate_inputs(self, extras: dict, N: int):
        """Per candidate: reference index, omega_o (NaN when raw), eta and phi (NaN for surge).

        From the searched extras where the grid has them, else the study's values.
        """
        cfg = self.config
        omega = extras.get("omega_o")
        if omega is None:
            ref_idx = np.full(N, self._ref(cfg.reference.omega_o), np.int64)
            omega = np.full(N, cfg.reference.omega_o if cfg.reference.smooth else np.nan)
        else:
            ref_idx = np.array([self._ref(float(w)) for w in omega], np.int64)
        if self.sub == "surge":
            eta = phi = np.full(N, np.nan)
        else:
            eta = np.asarray(extras.get("eta", np.full(N, cfg.eta)), np.float64)
            phi = np.asarray(extras.get("phi", np.full(N, cfg.phi)), np.float64)
        return ref_idx, omega, eta, phi

    @functools.cached_property
    def runs_key(self) -> str:
        """Everything in the configuration that decides a robust chunk's runs: not its
        ranking nor the statistic over the scenarios (:func:`_runs_key`)."""
        return _runs_key(self.config.to_dict(), aggregation=True)

    def scenario_arrays(self) -> ScenarioArrays:
        """The arrays of the robust study's scenarios on its reference grid (built once)."""
        if self._arrays is None:
            if self.config.robust is None:
                raise invalid("robust", None, "a robust study (StudyConfig.robust, a RobustSpec)")
            ref = self.refs[0]
            self._arrays = self.config.robust.scenarios.build(self.vehicle, ref.steps, ref.dt)
        return self._arrays

    def cut(self, bound: float | None) -> float:
        """The engine's prune bound (on the running sum |e|) for a bound on the study's error.

        The error is the sum (``sae``) or the integral (``sae dt``); the relative margin
        of 1e-12 keeps the division's rounding from pruning a candidate that ties.
        """
        if bound is None or not np.isfinite(bound):
            return np.inf
        per = 1.0 if self.config.error == "sum" else self.settings.dt
        return float(bound) / per * (1.0 + 1e-12)

    def __call__(
        self, params: np.ndarray, extras: dict, bound: float | None = None
    ) -> tuple[dict, dict]:
        """Evaluate a chunk. ``bound``: a candidate whose error is sure to exceed it stops
        early, stored as pruned (its error columns then hold lower bounds)."""
        if self.config.robust is not None:  # every candidate over the scenario set
            return evaluate_robust(self, params, extras, bound)
        run = _design_and_simulate(self, params, extras, None, self.cut(bound))
        res, dt = run.result, self.settings.dt
        reason = run.reasons()
        st = np.asarray(res.status)
        for i in np.flatnonzero(st == Status.DIVERGED):
            reason[i] = (
                f"diverged at t = {(int(res.steps_run[i]) - 1) * dt:.2f} s "
                f"(a state left the bound |x| <= {self.settings.bound:.3g} or became non-finite)"
            )
        pruned = np.flatnonzero(st == Status.PRUNED)
        for i, text in zip(pruned, _pruned_reasons(res.steps_run[pruned], res.samples, dt, bound)):
            reason[i] = text
        cols = trial_columns(
            np.asarray(params, np.float64),
            run.omega_o,
            run.eta,
            run.phi,
            st,
            reason,
            _with_bounds(run_figures(res), res),
            run.tracking_time,
        )
        return cols, run.seconds


def _pruned_reason(steps: int, samples: int, dt: float, bound: float) -> str:
    return (
        f"pruned at t = {(steps - 1) * dt:.2f} s (sample {steps} of {samples}): error past "
        f"the bound {bound:.6g}; sae and iae are lower bounds"
    )


def _pruned_reasons(steps: np.ndarray, samples: int, dt: float, bound: float) -> list[str]:
    """:func:`_pruned_reason` of every pruned run, each text made once per sample stopped at
    (a chunk's thousands of pruned runs stop at a few hundred samples)."""
    at, which = np.unique(np.asarray(steps, np.int64), return_inverse=True)
    texts = [_pruned_reason(int(k), samples, dt, bound) for k in at]
    return [texts[w] for w in which.ravel()]


def _with_bounds(figures: dict, res: BatchResult) -> dict:
    """``figures`` with the running sums of the pruned runs as their sae and iae."""
    pr = np.asarray(res.status) == Status.PRUNED
    if np.any(pr):
        part = res.acc[:, 0, kn.ACC_SAE]
        figures["sae"] = np.where(pr, part, figures["sae"])
        figures["iae"] = np.where(pr, part * res.dt, figures["iae"])
    return figures


def _design_and_simulate(
    evaluator: Evaluator, params, extras: dict, arrays: ScenarioArrays | None, cut=None
) -> ScenarioRun:
    """Every candidate in every scenario of ``arrays`` (None: once, on the study's vehicle)."""
    params = np.asarray(params, np.float64)
    N = params.shape[0]
    S = 1 if arrays is None else arrays.S
    environment = NOMINAL if arrays is None else arrays.environment(N)
    t0 = time.perf_counter()
    ref_idx, omega, eta, phi = evaluator.candidate_inputs(extras, N)
    tt = extras.get("tracking_time")
    tt = None if tt is None else np.asarray(tt, np.float64)
    rep = np.tile(np.arange(N), S)  # the candidate of each run
    # designed on the nominal vehicle, so run c (scenario 0) holds candidate c's design and reason
    cfg = evaluator.config
    design = design_candidates(
        evaluator.vehicle,
        evaluator.sub,
        params[rep],
        antiwindup=cfg.antiwindup,
        tracking_time=cfg.tracking_time if tt is None else tt[rep],
        lag=cfg.design_lag,
    )
    t1 = time.perf_counter()
    res = simulate(
        evaluator.vehicle,
        evaluator.sub,
        params[rep],
        evaluator.refs,
        ref_idx=ref_idx[rep],
        eta=eta[rep],
        phi=phi[rep],
        settings=evaluator.settings,
        design=design,
        environment=environment,
        prune=cut,
        bound_switching=cfg.bound_switching,
    )
    t2 = time.perf_counter()
    if isinstance(design, SMCDesign):
        failed = design.status[:N] == Status.DESIGN_FAILED
    else:  # a PI design is never refused: non-finite gains diverge in the engine
        failed = np.zeros(N, bool)
    return ScenarioRun(
        res,
        arrays,
        failed,
        design,
        omega,
        eta,
        phi,
        {"design": t1 - t0, "simulate": t2 - t1},
        tt,
    )


def run_scenarios(
    evaluator: Evaluator, params: np.ndarray, extras: dict | None = None
) -> ScenarioRun:
    """Every candidate of ``params`` over every scenario of the evaluator's study, one engine call.

    Returns
    -------
    ScenarioRun
        The ``N x S`` runs (scenario-major), which designs failed, the
        searched extras per candidate and the seconds per stage.
    """
    return _design_and_simulate(evaluator, params, extras or {}, evaluator.scenario_arrays())


#: The robust statistics a partial sum bounds below, and the bound a single run must pass
#: for its candidate's statistic to pass ``b``: the mean of S runs passes b once one run
#: passes S b (the others are >= 0); the worst case once one passes b.
PRUNABLE = {"mean": lambda b, S: b * S, "worst": lambda b, S: b}


def evaluate_robust(
    evaluator: Evaluator, params: np.ndarray, extras: dict, bound: float | None = None
) -> tuple[dict, dict]:
    """Evaluate candidates over every scenario of the study (the robust :class:`Evaluator`).

    Every candidate runs once per scenario in the same batched engine call
    (``N x S`` runs through the engine's index arrays: scenario ``s``'s
    vehicle row, T_loss, current and noise rows), on the vehicle's thrusters.
    The columns of :data:`auvtune.store.TRIAL_COLUMNS` then hold, per
    candidate: ``sae``, ``iae``, ``thrust_tv`` and ``thrust_int_sq`` the
    chosen statistic over the scenarios (:func:`~auvtune.scenarios.aggregate`),
    ``thrust_peak`` the worst peak, the responsiveness columns their mean. A
    candidate that diverges in one scenario is ``diverged`` (the reason says
    in how many).
    """
    rs = evaluator.config.robust
    arrays = evaluator.scenario_arrays()
    cut = evaluator.cut(bound)
    if np.isfinite(cut):
        if rs.statistic not in PRUNABLE:
            raise invalid(
                "objective.prune", bound, "no pruning with the percentile statistic (robust)"
            )
        cut = PRUNABLE[rs.statistic](cut, arrays.S)
    run = _robust_runs(evaluator, params, extras, arrays, cut)
    res, names, N, S = run.result, run.arrays.names, run.N, run.S
    reason = run.reasons()
    st = run.per_candidate(res.status)
    div = np.any(st == Status.DIVERGED, axis=1) & ~run.failed
    pruned = np.any(st == Status.PRUNED, axis=1) & ~div & ~run.failed
    status = np.where(div, Status.DIVERGED, np.where(pruned, Status.PRUNED, Status.OK))
    status = np.where(run.failed, Status.DESIGN_FAILED, status).astype(np.int8)
    for i in np.flatnonzero(div):
        bad = np.flatnonzero(st[i] == Status.DIVERGED)
        reason[i] = (
            f"diverged in {len(bad)} of {S} scenarios (first: {names[bad[0]]}, at t = "
            f"{(int(res.steps_run[bad[0] * N + i]) - 1) * evaluator.settings.dt:.2f} s)"
        )
    for i in np.flatnonzero(pruned):
        cut_runs = np.flatnonzero(st[i] == Status.PRUNED)
        j = cut_runs[0] * N + i
        reason[i] = (
            _pruned_reason(int(res.steps_run[j]), res.samples, evaluator.settings.dt, bound)
            + f"; {len(cut_runs)} of {S} scenarios passed it (first: {names[cut_runs[0]]})"
        )
    per = {
        k: run.per_candidate(np.asarray(v, np.float64))
        for k, v in _with_bounds(run_figures(res), res).items()
    }
    figures = {
        k: aggregate(per[k], rs.statistic, rs.percentile)
        for k in ("sae", "iae", "thrust_tv", "thrust_int_sq")
    }
    figures["thrust_peak"] = per["thrust_peak"].max(axis=1)
    for k in ("responsiveness", "normalised_responsiveness", "excluded_samples"):
        figures[k] = per[k].mean(axis=1)
    cols = trial_columns(
        np.asarray(params, np.float64),
        run.omega_o,
        run.eta,
        run.phi,
        status,
        reason,
        figures,
        run.tracking_time,
    )
    return cols, run.seconds


def _robust_runs(
    evaluator: Evaluator, params, extras: dict, arrays: ScenarioArrays, cut: float
) -> ScenarioRun:
    """:func:`_design_and_simulate` of a robust chunk, or the same runs done lately.

    Remembered (:data:`_ROBUST_RUNS`) by the evaluator's :attr:`~Evaluator.runs_key`, the
    candidates and the engine's prune cut: a study ranked by another statistic over the
    same scenarios (the report's mean and worst-case sweeps) simulates nothing again. A
    run taken from there reports no time designing or simulating.
    """
    key = (evaluator.runs_key, *_chunk_key(params, extras), float(cut))
    run = _ROBUST_RUNS.get(key)
    if run is not None:
        return dataclasses.replace(run, seconds={"design": 0.0, "simulate": 0.0})
    run = _design_and_simulate(evaluator, params, extras, arrays, cut)
    _ROBUST_RUNS.put(key, run, run.N * run.S)
    return run


_EVALUATORS: dict[str, Evaluator] = {}

#: The parts of a study's configuration that decide which candidates it runs and how it
#: ranks them, not what a candidate's run gives (a trial holds sae and iae both).
_RANKING_ONLY = ("description", "grid", "refine", "objective")
#: Chunks evaluated lately, by everything that decides their figures: studies that differ
#: only in their ranking or their grid run the same candidates the same way (Table 2's
#: readings of the error as a sum and as an integral), and the second takes the first's
#: trial columns instead of simulating them again. The most recently used kept, up to this
#: many candidates (:class:`~auvtune.resources.BoundedCache`: dask threads share it).
SAME_RUNS_MAX = 200_000
_SAME_RUNS = BoundedCache(SAME_RUNS_MAX)
_RUN_KEYS: dict[str, str] = {}
#: The parts of a robust study's configuration that only aggregate its runs over the
#: scenarios: studies that differ there (and in ``_RANKING_ONLY``) simulate the same runs.
_AGGREGATION_ONLY = ("statistic", "percentile")
#: Robust chunks' runs simulated lately (:func:`_robust_runs`), up to this many runs (a
#: candidate in a scenario).
ROBUST_RUNS_MAX = 200_000
_ROBUST_RUNS = BoundedCache(ROBUST_RUNS_MAX)


def forget_same_runs() -> None:
    """Drop the chunks and runs kept for reuse (a benchmark timing a study from scratch)."""
    _SAME_RUNS.clear()
    _ROBUST_RUNS.clear()


def _runs_key(config: dict, aggregation: bool = False) -> str:
    """A study configuration (its dict) without what does not decide its runs: its ranking
    (``_RANKING_ONLY``) and, with ``aggregation``, the statistic of a robust study over its
    scenarios (``_AGGREGATION_ONLY``)."""
    kept = {k: v for k, v in config.items() if k not in _RANKING_ONLY}
    if aggregation and kept.get("robust") is not None:
        kept["robust"] = {k: v for k, v in kept["robust"].items() if k not in _AGGREGATION_ONLY}
    return json.dumps(kept, sort_keys=True, default=str)


def _copy_columns(cols: dict) -> dict:
    return {k: list(v) if isinstance(v, list) else np.array(v, copy=True) for k, v in cols.items()}


def _same_runs_key(config: dict, identity: str, params, extras: dict, bound) -> tuple:
    sim = _RUN_KEYS.get(identity)
    if sim is None:
        if len(_RUN_KEYS) > 64:
            _RUN_KEYS.clear()
        sim = _RUN_KEYS[identity] = _runs_key(config)
    return sim, *_chunk_key(params, extras), None if bound is None else float(bound)


def _chunk_key(params, extras: dict) -> tuple:
    """A chunk's candidates as a key: the parameter rows and the searched extras, bytes."""
    p = np.ascontiguousarray(params, np.float64)
    ex = tuple(
        (k, np.ascontiguousarray(v, np.float64).tobytes()) for k, v in sorted(extras.items())
    )
    return p.shape, p.tobytes(), ex


def evaluate_task(
    config: dict, identity: str, params: np.ndarray, extras: dict, bound: float | None = None
) -> tuple[dict, dict]:
    """Evaluate one chunk from a configuration dict: the function executors (dask) run remotely.

    The :class:`Evaluator` is cached per study identity, so a worker builds the
    references once per study, not once per chunk. A chunk this process evaluated
    lately under a configuration that differs only in ranking or grid (``_RANKING_ONLY``)
    returns that evaluation's columns, with no time spent designing or simulating.
    """
    key = _same_runs_key(config, identity, params, extras, bound)
    hit = _SAME_RUNS.get(key)
    if hit is not None:
        return _copy_columns(hit), {"design": 0.0, "simulate": 0.0}
    ev = _EVALUATORS.get(identity)
    if ev is None:
        if len(_EVALUATORS) > 8:
            _EVALUATORS.clear()
        ev = _EVALUATORS[identity] = Evaluator(StudyConfig.from_dict(config, source="study"))
    cols, seconds = ev(params, extras, bound)
    _SAME_RUNS.put(key, _copy_columns(cols), len(cols["status"]))
    return cols, seconds
