"""Scenarios beyond the paper: ocean current, thrust loss, sensor noise, uncertain parameters.

The paper tunes in still water, on an exact model, with perfect sensors. A
*scenario* changes that: one sample of the vehicle's parameters (Monte Carlo
over the coefficients of eqs. 2-4), one disturbance case (an ocean current in
the world frame and the T_loss terms of eqs. 2-4 as time series) and one
realisation of the sensor noise the controllers see. A :class:`ScenarioSet`
is the product of ``U`` uncertainty samples and ``D`` disturbance cases,
``S = U x D`` scenarios, scenario ``s = u D + d``; it is data (a TOML file,
``data/scenarios/realistic.toml``), seeded, and builds bit-for-bit the same
arrays on every run.

How the pieces enter the model (docs/realistic.md):

* **Current.** ``v_c = (V_N, V_E, V_D)`` in the NED frame, held per sample.
  Damping acts on the relative velocity ``nu_r = nu - R(Theta)^T v_c`` (Fossen
  2021, ch. 10: eqs. 2-4 with u, v, w replaced by u_r, v_r, w_r in every
  damping and coupling term); the kinematics (eq. 1) use ``nu``. The added
  mass stays on ``nu_dot`` (the paper's lumped ``m - X_udot``): that drops
  ``M_A nu_c_dot``, which is zero for a current constant in the body frame.
* **T_loss.** The paper's thrust-loss accelerations of eqs. (2)-(4), one time
  series per axis (u, v, w, p, q, r): constant, step, sinusoid, a seeded
  Ornstein-Uhlenbeck process or a CSV file.
* **Sensor noise.** White Gaussian noise added to the states the controllers
  read (never to the states the metrics score). Arrays are indexed by
  scenario and shared by every candidate (common random numbers): two
  candidates are compared on the same noise.
* **Uncertainty.** Each chosen coefficient uniform within +-p % of its value,
  or a multivariate normal from system identification (the estimator's
  ``estimates_`` and ``cov_``). The controllers are designed on the nominal
  vehicle; the plant of a scenario is the sample.

The robust objective (:func:`aggregate`) ranks a candidate by the mean, the
worst case or a percentile of its error over the scenarios, and
:func:`pareto_front` keeps the candidates no other beats on both error and
thrust effort.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import warnings
from pathlib import Path

import numpy as np

from .dynamics import FULL_STATE
from .environment import Environment
from .errors import ValidationError
from .files import packaged_toml, read_text, read_toml
from .resources import BoundedCache, preflight, read_only
from .validation import (
    MISSING,
    Array,
    Boolean,
    InstanceOf,
    Integer,
    ListOf,
    Options,
    PathLike,
    Real,
    String,
    Table,
    check,
    check_fields,
    invalid,
    resolve_path,
    sourced,
)
from .vehicle import SCHEMA, Vehicle

#: Axes of the T_loss series (eqs. 2-4 and roll), the columns of a disturbance array.
TLOSS_AXES = ("u", "v", "w", "p", "q", "r")
TLOSS_KINDS = ("constant", "step", "sine", "ou", "file")
STATISTICS = ("mean", "worst", "percentile")
EFFORTS = ("int_sq", "tv")
#: Coefficients perturbed by default: every hydrodynamic derivative, mass and
#: inertia of Table 1 (not g and not the lever arms, which are measured).
HYDRODYNAMIC = (
    "m",
    "I_x",
    "I_y",
    "I_z",
    "z_b",
    "X_u",
    "X_udot",
    "Y_v",
    "Y_vdot",
    "Y_r",
    "Z_w",
    "Z_wdot",
    "Z_q",
    "K_p",
    "K_pdot",
    "M_q",
    "M_qdot",
    "M_w",
    "N_r",
    "N_rdot",
    "N_v",
)
_NUMERIC = tuple(f for sec in SCHEMA.values() for f in sec)


# ====================================================================== declarations
_NUMBER = Real()
_NONNEGATIVE = Real(lo=0.0)
_SEED = Integer(lo=0)
_PERCENT = Real(lo=0.0, hi=100.0, closed="left", unit="%")
#: What a scenario may perturb: every numeric vehicle field but g.
_COEFFICIENTS = tuple(f for f in _NUMERIC if f != "g")
#: Most vehicle samples of a scenario set: each is a vehicle every candidate of a robust search
#: runs in (times the disturbance cases); 10,000 already take seconds to list.
MAX_VEHICLE_SAMPLES = 10_000
UNCERTAINTY_FIELDS = {
    "samples": Integer(
        lo=1, hi=MAX_VEHICLE_SAMPLES, desc=f"an integer >= 1, at most {MAX_VEHICLE_SAMPLES:,}"
    ),
    "percent": [_PERCENT, Table()],
    "parameters": [
        Options("hydrodynamic"),
        ListOf(Options(*_COEFFICIENTS, desc="a vehicle coefficient (not g)")),
    ],
    "include_nominal": Boolean(),
    "covariance": [None, Table()],
    "seed": _SEED,
}
# built in Python, the parameters are the names themselves
_UNCERTAINTY_ATTRIBUTES = {**UNCERTAINTY_FIELDS, "parameters": UNCERTAINTY_FIELDS["parameters"][1]}
COVARIANCE_FIELDS = {
    "names": ListOf(Options(*_NUMERIC, desc="a vehicle field name"), nonempty=True),
    "mean": [None, Array()],
    "matrix": Array((None, None)),
}
CURRENT_FIELDS = {
    "speed": Real(lo=0.0, unit="m/s; direction gives the sense"),
    "direction": Real(unit="deg"),
    "vertical": Real(unit="m/s"),
    "amplitude": Real(unit="m/s"),
    "period": Real(lo=0.0, closed="neither", unit="s"),
    "phase": Real(unit="rad"),
    "turn_rate": Real(unit="deg/s"),
}
TLOSS_FIELDS = {
    "axis": Options(*TLOSS_AXES),
    "kind": Options(*TLOSS_KINDS),
    "value": _NUMBER,
    "at": Real(unit="s"),
    "amplitude": _NUMBER,
    "period": Real(lo=0.0, closed="neither", unit="s"),
    "phase": Real(unit="rad"),
    "std": _NONNEGATIVE,
    "tau": Real(lo=0.0, closed="neither", unit="s"),
    "seed": _SEED,
    "file": PathLike(desc="a CSV path"),
}
NOISE_FIELDS = {"std": Table(), "seed": _SEED}
#: Standard deviation of the noise on each measured state (SI units, rad).
NOISE_STD = dict.fromkeys(FULL_STATE, _NONNEGATIVE)
DISTURBANCE_FIELDS = {
    "name": String(),
    "current": Table(),
    "t_loss": ListOf(Table(), desc="an array of tables"),
}
SET_FIELDS = {
    "name": String(),
    "description": String(),
    "uncertainty": Table(),
    "disturbances": ListOf(
        Table(), nonempty=True, desc="a non-empty array of tables [[disturbances]]"
    ),
    "noise": Table(),
}


def _times(K1: int, dt: float) -> np.ndarray:
    return np.arange(K1) * dt


# ========================================================================= uncertainty
@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Monte Carlo over the vehicle parameters.

    Attributes
    ----------
    samples : int
        Number of vehicle samples U (>= 1).
    percent : float or dict
        Half-width of the uniform distribution, in percent of each
        coefficient's nominal value (one number, or per parameter). A
        coefficient that is 0 stays 0.
    parameters : tuple of str
        The perturbed fields (default :data:`HYDRODYNAMIC`).
    include_nominal : bool
        Sample 0 is the nominal vehicle itself.
    covariance : dict, optional
        ``{"names": [...], "mean": [...], "matrix": [[...]]}``: a multivariate
        normal over those fields instead (e.g. from identification, see
        :meth:`from_estimator`); ``mean`` defaults to the nominal values.
    seed : int
    """

    samples: int = 1
    percent: float | dict = 0.0
    parameters: tuple = HYDRODYNAMIC
    include_nominal: bool = True
    covariance: dict | None = None
    seed: int = 0

    def __post_init__(self):
        own = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        check_fields(own, _UNCERTAINTY_ATTRIBUTES, prefix="uncertainty.")
        if isinstance(self.percent, dict):
            widths = dict.fromkeys(self.parameters, _PERCENT)
            check_fields(self.percent, widths, prefix="uncertainty.percent.")
        if self.covariance is not None:
            self._check_covariance()

    def _check_covariance(self) -> None:
        where = "uncertainty.covariance"
        c = check_fields(
            self.covariance, COVARIANCE_FIELDS, prefix=f"{where}.", required=("names", "matrix")
        )
        n = len(c["names"])
        M = check(f"{where}.matrix", c["matrix"], Array((n, n)))
        if not np.allclose(M, M.T):
            raise invalid(
                f"{where}.matrix", self.covariance["matrix"], f"a symmetric {n} x {n} matrix"
            )
        if np.min(np.linalg.eigvalsh(M)) < -1e-12 * max(1.0, np.abs(M).max()):
            raise invalid(
                f"{where}.matrix",
                self.covariance["matrix"],
                "a covariance matrix (positive semi-definite)",
            )
        if c.get("mean") is not None:
            check(f"{where}.mean", c["mean"], Array((n,)))

    def _percent(self, p: str) -> float:
        return float(self.percent.get(p, 0.0) if isinstance(self.percent, dict) else self.percent)

    @classmethod
    def from_estimator(cls, estimator, samples: int, seed: int = 0, include_nominal: bool = True):
        """Sample from an identification result: mean ``estimates_``, covariance ``cov_``."""
        names = list(estimator.free_)
        if not Array((None, None)).accepts(estimator.cov_):
            raise invalid(
                "estimator.cov_",
                estimator.cov_,
                "a finite covariance (a parameter that is not identifiable makes it infinite: "
                "free fewer parameters)",
            )
        return cls(
            samples=samples,
            parameters=tuple(names),
            include_nominal=include_nominal,
            seed=seed,
            covariance={
                "names": names,
                "mean": [estimator.estimates_[n] for n in names],
                "matrix": np.asarray(estimator.cov_).tolist(),
            },
        )

    def sample(self, vehicle: Vehicle) -> list[Vehicle]:
        """The U vehicles (validated), reproducible from ``seed``.

        Raises
        ------
        ValidationError
            A sample is not a valid vehicle (e.g. an effective mass through 0).
        """
        rng = np.random.default_rng([self.seed, 6])
        names = list(self.covariance["names"]) if self.covariance is not None else []
        have = vehicle.parameters()
        for p in [*self.parameters, *names]:
            if p not in have:  # eq. (9)'s lever arms on a vehicle given by [[thruster]] tables
                raise invalid(
                    "uncertainty.parameters",
                    p,
                    f"a parameter of vehicle {vehicle.name} (its thrusters are given by position "
                    "and direction: perturb those in its file instead)",
                )
        out = []
        for u in range(self.samples):
            if u == 0 and self.include_nominal:
                out.append(vehicle)
                continue
            changes = {}
            if self.covariance is not None:
                c = self.covariance
                names = list(c["names"])
                mean = np.asarray(c.get("mean") or [getattr(vehicle, n) for n in names], float)
                x = rng.multivariate_normal(mean, np.asarray(c["matrix"], float), method="eigh")
                changes = dict(zip(names, map(float, x)))
            else:
                for p in self.parameters:
                    # one draw per parameter, always, so a sample does not depend on the
                    # others' widths
                    z = rng.uniform(-1.0, 1.0)
                    changes[p] = float(getattr(vehicle, p) * (1.0 + self._percent(p) / 100.0 * z))
            try:
                out.append(vehicle.replace(name=f"{vehicle.name} sample {u}", **changes))
            except ValidationError as exc:
                raise ValidationError(f"uncertainty sample {u}: {exc}") from None
        return out

    def to_dict(self) -> dict:
        d = {
            "samples": self.samples,
            "percent": self.percent,
            "parameters": list(self.parameters),
            "include_nominal": self.include_nominal,
            "seed": self.seed,
        }
        if self.covariance is not None:
            d["covariance"] = {
                k: (np.asarray(v).tolist() if k == "matrix" else list(v))
                for k, v in self.covariance.items()
                if v is not None
            }
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str | None = None) -> Uncertainty:
        """The ``[uncertainty]`` table of a scenario file (:data:`UNCERTAINTY_FIELDS`)."""
        kw = check_fields(d, UNCERTAINTY_FIELDS, source=source, prefix="uncertainty.")
        if kw.get("parameters") == "hydrodynamic":
            kw["parameters"] = HYDRODYNAMIC
        if kw.get("covariance") is not None and "parameters" not in kw:
            names = kw["covariance"].get("names")
            kw["parameters"] = tuple(names) if isinstance(names, (list, tuple)) else ()
        with sourced(source):
            return cls(**kw)


# ============================================================================ current
@dataclasses.dataclass(frozen=True)
class Current:
    """A constant or slowly varying ocean current in the NED frame.

    Attributes
    ----------
    speed : float
        Horizontal speed (m/s).
    direction : float
        Where the water flows *towards*, degrees clockwise from north
        (oceanographic convention): 0 flows north, 90 east.
    vertical : float
        Vertical component (m/s, positive down).
    amplitude, period, phase : float
        Slow variation of the speed: ``speed + amplitude sin(2 pi t / period + phase)``.
    turn_rate : float
        Rotation of the direction (deg/s).
    """

    speed: float = 0.0
    direction: float = 0.0
    vertical: float = 0.0
    amplitude: float = 0.0
    period: float = 60.0
    phase: float = 0.0
    turn_rate: float = 0.0

    def series(self, K1: int, dt: float) -> np.ndarray:
        """``(K+1, 3)`` world-frame current (V_N, V_E, V_D) at the samples."""
        t = _times(K1, dt)
        sp = self.speed + self.amplitude * np.sin(2.0 * np.pi * t / self.period + self.phase)
        ang = np.deg2rad(self.direction + self.turn_rate * t)
        return np.column_stack([sp * np.cos(ang), sp * np.sin(ang), np.full(K1, self.vertical)])

    @classmethod
    def from_dict(cls, d: dict, where: str = "current", source: str | None = None) -> Current:
        """A ``current`` table (:data:`CURRENT_FIELDS`); ``where`` is its path in the file."""
        return cls(**check_fields(d, CURRENT_FIELDS, source=source, prefix=f"{where}."))

    def describe(self) -> str:
        if self.speed == 0 and self.vertical == 0 and self.amplitude == 0:
            return "none"
        s = f"{self.speed:g} m/s towards {self.direction:g} deg"
        if self.vertical:
            s += f", {self.vertical:g} m/s down"
        if self.amplitude:
            s += f" +- {self.amplitude:g} m/s (period {self.period:g} s)"
        if self.turn_rate:
            s += f", turning {self.turn_rate:g} deg/s"
        return s


# ============================================================================= T_loss
@dataclasses.dataclass(frozen=True)
class TLoss:
    """One axis's thrust-loss series (an acceleration, m/s^2 or rad/s^2, as in eqs. 2-4).

    ``kind``: ``constant`` (``value``), ``step`` (``value`` from ``at`` s on),
    ``sine`` (``amplitude``, ``period``, ``phase``, plus ``value`` as offset),
    ``ou`` (Ornstein-Uhlenbeck, stationary std ``std``, correlation time
    ``tau``, seeded by ``seed``), ``file`` (CSV with columns ``t`` and the axis,
    linearly interpolated).
    """

    axis: str
    kind: str = "constant"
    value: float = 0.0
    at: float = 0.0
    amplitude: float = 0.0
    period: float = 10.0
    phase: float = 0.0
    std: float = 0.0
    tau: float = 5.0
    seed: int = 0
    file: str = ""

    def series(self, K1: int, dt: float) -> np.ndarray:
        t = _times(K1, dt)
        if self.kind == "constant":
            return np.full(K1, self.value)
        if self.kind == "step":
            return np.where(t >= self.at - 1e-9 * dt, self.value, 0.0)
        if self.kind == "sine":
            return self.value + self.amplitude * np.sin(2.0 * np.pi * t / self.period + self.phase)
        if self.kind == "ou":
            # exact discretisation of dx = -x/tau dt + sigma sqrt(2/tau) dW, started stationary
            rng = np.random.default_rng([self.seed, 61])
            a = math.exp(-dt / self.tau)
            w = rng.standard_normal(K1) * self.std * math.sqrt(1.0 - a * a)
            x = np.empty(K1)
            x[0] = rng.standard_normal() * self.std
            for k in range(1, K1):
                x[k] = a * x[k - 1] + w[k]
            return x
        times, values = _tloss_table(self.file, self.axis, "t_loss.file")
        return np.interp(t, times, values)

    @classmethod
    def from_dict(
        cls, d: dict, where: str, base: Path | None = None, source: str | None = None
    ) -> TLoss:
        """A ``t_loss`` table (:data:`TLOSS_FIELDS`); a CSV file is relative to ``base``."""
        kw = check_fields(d, TLOSS_FIELDS, source=source, prefix=f"{where}.", required=("axis",))
        path = kw.pop("file", None)
        if kw.get("kind") == "file":
            axis = kw["axis"]
            if path is None:
                raise invalid(
                    f"{where}.file", MISSING, f"a CSV path (columns t, {axis})", source=source
                )
            p = resolve_path(path, base)
            _tloss_table(p, axis, f"{where}.file", source=source)
            kw["file"] = str(p)
        return cls(**kw)

    def describe(self) -> str:
        unit = "m/s^2" if self.axis in ("u", "v", "w") else "rad/s^2"
        return {
            "constant": f"{self.axis} {self.value:g} {unit}",
            "step": f"{self.axis} step {self.value:g} {unit} at {self.at:g} s",
            "sine": f"{self.axis} {self.value:g} + {self.amplitude:g} "
            f"sin(2 pi t / {self.period:g}) {unit}",
            "ou": f"{self.axis} random (std {self.std:g} {unit}, tau {self.tau:g} s)",
            "file": f"{self.axis} from {Path(self.file).name}",
        }[self.kind]


def _tloss_table(path, axis: str, field: str, source: str | None = None):
    """The columns ``t`` and ``axis`` of a ``t_loss`` CSV file (read as UTF-8), checked.

    Raises
    ------
    ValidationError
        The file missing, not UTF-8 (naming the line and byte), malformed, or
        without two or more rows of increasing ``t`` and finite values.
    """
    expected = f"a CSV file with columns t (increasing) and {axis}, two or more rows of numbers"
    with sourced(source):
        text = read_text(path, field, expected)
    if not any(ln.strip() and not ln.lstrip().startswith("#") for ln in text.splitlines()):
        # genfromtxt warns, then fails with an IndexError, on a file of nothing but comments
        raise invalid(field, str(path), f"{expected} (the file has none)", source=source)
    try:
        with warnings.catch_warnings():
            # a header ending in '#' and nothing after it: genfromtxt takes the text after
            # the '#' as the header, finds no rows, and only warns
            warnings.filterwarnings("error", message=".*Empty input file", category=UserWarning)
            # one row reads as a 0-d array
            data = np.atleast_1d(
                np.genfromtxt(io.StringIO(text, newline=None), delimiter=",", names=True)
            )
    except UserWarning:
        raise invalid(field, str(path), f"{expected} (the file has none)", source=source) from None
    except (ValueError, IndexError):  # rows of different lengths; a header it cannot split
        raise invalid(field, str(path), "a readable CSV file", source=source) from None
    names = data.dtype.names or ()
    if not (
        "t" in names
        and axis in names
        and Array(min_size=2, monotonic="increasing").accepts(data["t"])
        and Array().accepts(data[axis])
    ):
        raise invalid(
            field,
            str(path),
            f"{expected} (its columns: {', '.join(names) or 'none'})",
            source=source,
        )
    return data["t"], data[axis]


# ======================================================================= disturbances
@dataclasses.dataclass(frozen=True)
class Disturbance:
    """One disturbance case: a current and T_loss series."""

    name: str = "still water"
    current: Current = Current()
    t_loss: tuple = ()

    def tloss_series(self, K1: int, dt: float) -> np.ndarray:
        out = np.zeros((K1, 6))
        for tl in self.t_loss:
            out[:, TLOSS_AXES.index(tl.axis)] += tl.series(K1, dt)
        return out

    def describe(self) -> str:
        parts = []
        c = self.current.describe()
        if c != "none":
            parts.append(f"current {c}")
        if self.t_loss:
            parts.append("T_loss " + "; ".join(t.describe() for t in self.t_loss))
        return ", ".join(parts) or "none"


@dataclasses.dataclass(frozen=True)
class Noise:
    """White Gaussian sensor noise: standard deviation per measured state (SI units, rad)."""

    std: dict = dataclasses.field(default_factory=dict)
    seed: int = 0

    @property
    def on(self) -> bool:
        return any(v > 0 for v in self.std.values())

    def vector(self) -> np.ndarray:
        return np.array([float(self.std.get(n, 0.0)) for n in FULL_STATE])

    @classmethod
    def from_dict(cls, d: dict, where: str = "noise", source: str | None = None) -> Noise:
        """A ``[noise]`` table (:data:`NOISE_FIELDS`, standard deviations :data:`NOISE_STD`)."""
        kw = check_fields(d, NOISE_FIELDS, source=source, prefix=f"{where}.")
        std = check_fields(kw.get("std", {}), NOISE_STD, source=source, prefix=f"{where}.std.")
        return cls(std, kw.get("seed", 0))


# ======================================================================== scenario set
@dataclasses.dataclass
class ScenarioArrays:
    """The arrays of a scenario set on one sample grid, ready for the engine.

    Scenario ``s`` is vehicle ``vehicles[veh_idx[s]]`` with row ``s`` of
    ``tloss``, ``current`` and ``noise``; :meth:`environment` and
    :meth:`scenario` give the engine's :class:`~auvtune.environment.Environment`.
    """

    names: list
    vehicles: tuple  # the U vehicle samples (the engine lays out their parameter rows)
    veh_idx: np.ndarray  # (S,)
    tloss: np.ndarray  # (S, K+1, 6)
    current: np.ndarray  # (S, K+1, 3) NED
    noise: np.ndarray  # (S, K+1, 12) in FULL_STATE order

    @property
    def S(self) -> int:
        return len(self.names)

    @property
    def has_current(self) -> bool:
        return bool(np.any(self.current != 0))

    @property
    def has_noise(self) -> bool:
        return bool(np.any(self.noise != 0))

    def environment(self, N: int, thrusters=None) -> Environment:
        """The environment running ``N`` candidates x every scenario, scenario-major.

        Run ``s N + c`` is candidate ``c`` in scenario ``s``: its vehicle,
        T_loss, current and noise are scenario ``s``'s. ``thrusters``: as
        :class:`~auvtune.environment.Environment` (None: the vehicle file's).
        """
        s = np.repeat(np.arange(self.S, dtype=np.int64), N)
        return Environment(
            vehicles=self.vehicles,
            veh_idx=self.veh_idx[s],
            tloss=self.tloss,
            current=self.current if self.has_current else None,
            noise=self.noise if self.has_noise else None,
            dist_idx=s,
            thrusters=thrusters,
        )

    def scenario(self, s: int, thrusters=None) -> Environment:
        """The environment of scenario ``s`` alone (every run of a batch in it)."""
        return Environment(
            vehicles=(self.vehicles[self.veh_idx[s]],),
            tloss=self.tloss[s],
            current=self.current[s],
            noise=self.noise[s],
            thrusters=thrusters,
        )


#: Scenario series by what decides them: every robust study, and every comparison after it,
#: builds the same set on the same grid (32 scenarios of noise drawn per build).
_SERIES = BoundedCache(256 * 2**20)


@dataclasses.dataclass(frozen=True)
class ScenarioSet:
    """Uncertainty samples x disturbance cases, with sensor noise (a TOML file)."""

    name: str = "scenarios"
    description: str = ""
    uncertainty: Uncertainty = Uncertainty()
    disturbances: tuple = (Disturbance(),)
    noise: Noise = Noise()

    @property
    def size(self) -> int:
        return self.uncertainty.samples * len(self.disturbances)

    def scenario_names(self) -> list[str]:
        return [
            f"vehicle {u} / {d.name}"
            for u in range(self.uncertainty.samples)
            for d in self.disturbances
        ]

    def build(self, vehicle: Vehicle, K1: int, dt: float) -> ScenarioArrays:
        """Arrays of every scenario on a grid of ``K1`` samples at ``dt`` (deterministic)."""
        U, D = self.uncertainty.samples, len(self.disturbances)
        S = U * D

        def fewer(fit: int) -> str:
            # the series grow with scenarios x samples: fit / K1 of the vehicle samples fit
            grid = f"at most {fit:,} samples per signal"
            if U * fit // K1 < 1:
                return grid
            return f"at most {U * fit // K1:,} vehicle samples (uncertainty.samples), or {grid}"

        preflight(
            "uncertainty.samples",
            U,
            [
                ("T_loss series", (S, K1, 6)),
                ("current series", (S, K1, 3)),
                ("noise series", (S, K1, len(FULL_STATE))),
            ],
            samples=K1,
            counts=f"{U:,} vehicle samples x {D:,} disturbance cases x {K1:,} samples",
            alternative=fewer,
        )
        # the vehicle samples are cheap and carry the caller's vehicle (sample 0, and every
        # sample's source): drawn anew, only the series are remembered
        samples = self.uncertainty.sample(vehicle)
        tl, cu, noise = self._series(K1, dt)
        return ScenarioArrays(
            self.scenario_names(),
            tuple(samples),
            np.arange(S, dtype=np.int64) // D,
            tl,
            cu,
            noise,
        )

    def _series(self, K1: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The T_loss, current and noise series of every scenario, read-only.

        Remembered (:data:`_SERIES`) by the disturbances, the noise, the number of vehicle
        samples and the grid, which are all they depend on; not for a ``t_loss`` file,
        which may change on disk between two calls.
        """
        if any(t.kind == "file" for d in self.disturbances for t in d.t_loss):
            return self._compute_series(K1, dt)
        d = self.to_dict()
        what = {k: d[k] for k in ("disturbances", "noise")}
        key = (json.dumps(what, sort_keys=True, default=repr), self.uncertainty.samples, K1, dt)
        out = _SERIES.get(key)
        if out is None:
            out = self._compute_series(K1, dt)
            read_only(*out)
            _SERIES.put(key, out, sum(a.nbytes for a in out))
        return out

    def _compute_series(self, K1: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_series`, computed: (S, K1, 6) T_loss, (S, K1, 3) current, (S, K1, 12) noise."""
        D = len(self.disturbances)
        S = self.uncertainty.samples * D
        tl = np.stack([d.tloss_series(K1, dt) for d in self.disturbances])
        cu = np.stack([d.current.series(K1, dt) for d in self.disturbances])
        sd = self.noise.vector()
        noise = np.zeros((S, K1, len(FULL_STATE)))
        if self.noise.on:
            for s in range(S):
                # one generator per scenario: scenario s's noise does not depend on how many
                # there are
                rng = np.random.default_rng([self.noise.seed, 7, s])
                noise[s] = rng.standard_normal((K1, len(FULL_STATE))) * sd
        d_of = np.arange(S) % D
        return np.ascontiguousarray(tl[d_of]), np.ascontiguousarray(cu[d_of]), noise

    def table(self, vehicle: Vehicle | None = None) -> list[dict]:
        """One row per scenario: what it contains (for the report and the study record)."""
        out = []
        samples = self.uncertainty.sample(vehicle) if vehicle is not None else None
        for u in range(self.uncertainty.samples):
            for d in self.disturbances:
                row = {
                    "scenario": len(out),
                    "vehicle_sample": u,
                    "disturbance": d.name,
                    "disturbance_detail": d.describe(),
                    "noise": self.noise.on,
                }
                if samples is not None:
                    base = samples[0] if self.uncertainty.include_nominal else vehicle
                    row["parameters"] = {
                        p: getattr(samples[u], p)
                        for p in self.uncertainty.parameters
                        if getattr(base, p) != getattr(samples[u], p) or u == 0
                    }
                out.append(row)
        return out

    def to_dict(self) -> dict:
        """The scenario file's content (recorded in a study's configuration)."""

        def cur(c: Current):
            return {k: v for k, v in dataclasses.asdict(c).items() if v != getattr(Current(), k)}

        def tls(t: TLoss):
            return {
                k: v
                for k, v in dataclasses.asdict(t).items()
                if k in ("axis", "kind") or v != getattr(TLoss(t.axis), k)
            }

        return {
            "name": self.name,
            "description": self.description,
            "uncertainty": self.uncertainty.to_dict(),
            "noise": {"std": dict(self.noise.std), "seed": self.noise.seed},
            "disturbances": [
                {"name": d.name, "current": cur(d.current), "t_loss": [tls(t) for t in d.t_loss]}
                for d in self.disturbances
            ],
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>", base: Path | None = None) -> ScenarioSet:
        """Validate a scenario set (the TOML structure, :data:`SET_FIELDS`).

        Errors name ``source``, the file, and the key.
        """
        top = check_fields(d, SET_FIELDS, source=source)
        dists = []
        for i, x in enumerate(top.get("disturbances", ({},))):
            w = f"disturbances[{i}]"
            x = check_fields(x, DISTURBANCE_FIELDS, source=source, prefix=f"{w}.")
            t_loss = x.get("t_loss", ())
            dists.append(
                Disturbance(
                    x.get("name", f"case {i}"),
                    Current.from_dict(x.get("current", {}), f"{w}.current", source=source),
                    tuple(
                        TLoss.from_dict(t, f"{w}.t_loss[{j}]", base, source=source)
                        for j, t in enumerate(t_loss)
                    ),
                )
            )
        return cls(
            top.get("name", Path(source).stem),
            top.get("description", ""),
            Uncertainty.from_dict(top.get("uncertainty", {}), source=source),
            tuple(dists),
            Noise.from_dict(top.get("noise", {}), source=source),
        )


def load_scenarios(path: str | Path | None = None) -> ScenarioSet:
    """A scenario-set TOML file; ``None`` or ``"realistic"`` gives the packaged 32 scenarios."""
    if path is None or str(path) == "realistic":
        name = "scenarios/realistic.toml"
        return ScenarioSet.from_dict(packaged_toml(name), source=name)
    p = Path(path)
    data = read_toml(p, "scenario file", expected="'realistic' or an existing TOML file")
    return ScenarioSet.from_dict(data, source=str(p), base=p.parent)


# ===================================================================== robust objective
def aggregate(values, statistic: str = "mean", percentile: float = 90.0) -> np.ndarray:
    """The robust statistic of each row of ``values`` (N, S) over its S scenarios.

    ``mean``, ``worst`` (the largest: errors and efforts are minimised) or
    ``percentile`` (linear interpolation between order statistics, numpy's
    default). A row with a non-finite value (a diverged scenario) gets
    ``inf``: a candidate that fails in one scenario is not robust.
    """
    v = np.asarray(values, np.float64)
    bad = ~np.all(np.isfinite(v), axis=1)
    w = np.where(np.isfinite(v), v, 0.0)
    if statistic == "mean":
        out = w.mean(axis=1)
    elif statistic == "worst":
        out = w.max(axis=1)
    elif statistic == "percentile":
        out = np.percentile(w, percentile, axis=1)
    else:
        raise invalid("statistic", statistic, ROBUST_FIELDS["statistic"].describe())
    return np.where(bad, np.inf, out)


def pareto_front(error, effort) -> np.ndarray:
    """Indices of the non-dominated points when both ``error`` and ``effort`` are minimised.

    A point is dominated when another is no worse in both and better in one.
    Points with a non-finite value are never on the front. Equal points are
    all kept (neither dominates the other). Returned in ascending error
    (ties by effort, then index). O(n log n): one sort and a sweep.
    """
    e = np.asarray(error, np.float64)
    f = np.asarray(effort, np.float64)
    if e.shape != f.shape or e.ndim != 1:
        raise invalid("pareto_front shapes", (e.shape, f.shape), "two equal 1-D arrays")
    ok = np.flatnonzero(np.isfinite(e) & np.isfinite(f))
    order = ok[np.lexsort((ok, f[ok], e[ok]))]
    keep = []
    best_before = math.inf  # least effort among points of strictly smaller error
    i, n = 0, len(order)
    while i < n:
        j = i
        while j < n and e[order[j]] == e[order[i]]:
            j += 1
        gmin = f[order[i]]  # group sorted by effort: its first has the least
        if gmin < best_before:
            keep.extend(int(order[m]) for m in range(i, j) if f[order[m]] == gmin)
        best_before = min(best_before, gmin)
        i = j
    return np.array(keep, np.int64)


ROBUST_FIELDS = {
    "scenarios": [Options("realistic"), String(desc="a scenario file"), Table()],
    "statistic": Options(*STATISTICS),
    "percentile": Real(lo=0.0, hi=100.0),
    "effort": Options(*EFFORTS, desc="'int_sq' (integral of f^2) or 'tv' (total variation)"),
}


@dataclasses.dataclass(frozen=True)
class RobustSpec:
    """The robust part of a study: scenarios, the ranking statistic, the effort measure."""

    scenarios: ScenarioSet
    statistic: str = "mean"
    percentile: float = 90.0
    effort: str = "int_sq"
    source: str = ""

    def __post_init__(self):
        check("robust.scenarios", self.scenarios, InstanceOf(ScenarioSet))
        for k in ("statistic", "percentile", "effort"):
            check(f"robust.{k}", getattr(self, k), ROBUST_FIELDS[k])

    @property
    def label(self) -> str:
        return {"mean": "mean", "worst": "worst case"}.get(
            self.statistic, f"{self.percentile:g}th percentile"
        )

    def to_dict(self) -> dict:
        return {
            "scenarios": self.scenarios.to_dict(),
            "statistic": self.statistic,
            "percentile": self.percentile,
            "effort": self.effort,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str | None = None, base: Path | None = None) -> RobustSpec:
        """The ``[robust]`` table of a study (:data:`ROBUST_FIELDS`).

        A scenario file it names is relative to ``base``, the study file's folder.
        """
        check_fields(d, ROBUST_FIELDS, source=source, prefix="robust.")
        sc = d.get("scenarios", "realistic")
        if isinstance(sc, str):
            scen = load_scenarios(sc if sc == "realistic" else resolve_path(sc, base))
        else:
            inline = f"{source}: robust.scenarios" if source else "robust.scenarios"
            scen = ScenarioSet.from_dict(sc, source=inline, base=base)
        # the values as written (not coerced): the study record keeps what the file says
        kw = {k: d[k] for k in ("statistic", "percentile", "effort") if k in d}
        with sourced(source):
            return cls(scen, **kw)
