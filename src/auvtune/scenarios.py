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
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from .dynamics import FULL_STATE
from .errors import ValidationError, read_toml
from .vehicle import SCHEMA, Vehicle, vehicle_to_array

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


# ============================================================================ helpers
def _num(where: str, v, *, positive=False, nonneg=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValidationError(f"{where} = {v!r}: expected a finite number")
    if positive and v <= 0:
        raise ValidationError(f"{where} = {v!r}: expected a positive number")
    if nonneg and v < 0:
        raise ValidationError(f"{where} = {v!r}: expected a number >= 0")
    return float(v)


def _int(where: str, v, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValidationError(f"{where} = {v!r}: expected an integer >= {lo}")
    return int(v)


def _keys(where: str, d, allowed) -> dict:
    if not isinstance(d, dict):
        raise ValidationError(f"{where} = {d!r}: expected a table")
    for k in d:
        if k not in allowed:
            raise ValidationError(
                f"{where}.{k}: unknown key: expected one of {', '.join(allowed)}"
            )
    return d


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
        _int("uncertainty.samples", self.samples, 1)
        _int("uncertainty.seed", self.seed, 0)
        for p in self.parameters:
            if p not in _NUMERIC or p == "g":
                raise ValidationError(
                    f"uncertainty.parameters: {p!r}: expected vehicle coefficients "
                    f"({', '.join(HYDRODYNAMIC)}, ...)"
                )
        pct = (
            self.percent
            if isinstance(self.percent, dict)
            else {p: self.percent for p in self.parameters}
        )
        for p, v in pct.items():
            if p not in self.parameters:
                raise ValidationError(
                    f"uncertainty.percent.{p}: expected one of uncertainty.parameters"
                )
            v = _num(
                f"uncertainty.percent.{p}"
                if isinstance(self.percent, dict)
                else "uncertainty.percent",
                v,
                nonneg=True,
            )
            if v >= 100:
                raise ValidationError(
                    f"uncertainty.percent = {v!r}: expected less than 100 (a coefficient "
                    "must keep its sign)"
                )
        if self.covariance is not None:
            c = _keys("uncertainty.covariance", self.covariance, ("names", "mean", "matrix"))
            names = c.get("names")
            if not (
                isinstance(names, (list, tuple)) and names and all(n in _NUMERIC for n in names)
            ):
                raise ValidationError(
                    f"uncertainty.covariance.names = {names!r}: expected vehicle field names"
                )
            n = len(names)
            M = np.asarray(c.get("matrix"), dtype=float) if c.get("matrix") is not None else None
            if (
                M is None
                or M.shape != (n, n)
                or not np.all(np.isfinite(M))
                or not np.allclose(M, M.T)
            ):
                raise ValidationError(
                    f"uncertainty.covariance.matrix: expected a symmetric {n} x {n} matrix of "
                    "finite numbers"
                )
            if np.min(np.linalg.eigvalsh(M)) < -1e-12 * max(1.0, np.abs(M).max()):
                raise ValidationError(
                    "uncertainty.covariance.matrix: not positive semi-definite: expected a "
                    "covariance matrix"
                )
            if c.get("mean") is not None and len(c["mean"]) != n:
                raise ValidationError(
                    f"uncertainty.covariance.mean: {len(c['mean'])} values: expected {n}"
                )

    def _percent(self, p: str) -> float:
        return float(self.percent.get(p, 0.0) if isinstance(self.percent, dict) else self.percent)

    @classmethod
    def from_estimator(cls, estimator, samples: int, seed: int = 0, include_nominal: bool = True):
        """Sample from an identification result: ``estimates_`` as the mean, ``cov_`` as the covariance."""
        names = list(estimator.free_)
        if not np.all(np.isfinite(estimator.cov_)):
            raise ValidationError(
                "estimator.cov_: not finite (a parameter is not identifiable): expected an "
                "identifiable set of free parameters"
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
                    # one draw per parameter, always, so a sample does not depend on the others' widths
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
    def from_dict(cls, d: dict, where: str = "uncertainty") -> Uncertainty:
        d = _keys(
            where, d, ("samples", "percent", "parameters", "include_nominal", "covariance", "seed")
        )
        kw = dict(d)
        if "parameters" in kw:
            ps = kw["parameters"]
            if ps == "hydrodynamic":
                kw["parameters"] = HYDRODYNAMIC
            elif isinstance(ps, (list, tuple)):
                kw["parameters"] = tuple(ps)
            else:
                raise ValidationError(
                    f'{where}.parameters = {ps!r}: expected "hydrodynamic" or a list of names'
                )
        if "covariance" in kw and "parameters" not in d:
            kw["parameters"] = tuple(kw["covariance"].get("names") or ())
        if "include_nominal" in kw and not isinstance(kw["include_nominal"], bool):
            raise ValidationError(
                f"{where}.include_nominal = {kw['include_nominal']!r}: expected true or false"
            )
        if "percent" in kw and not isinstance(kw["percent"], dict):
            kw["percent"] = _num(f"{where}.percent", kw["percent"], nonneg=True)
        try:
            return cls(**kw)
        except ValidationError as exc:
            raise ValidationError(f"{where}: {exc}") from None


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
    def from_dict(cls, d: dict, where: str) -> Current:
        d = _keys(
            where,
            d,
            ("speed", "direction", "vertical", "amplitude", "period", "phase", "turn_rate"),
        )
        kw = {k: _num(f"{where}.{k}", v) for k, v in d.items()}
        if "period" in kw and kw["period"] <= 0:
            raise ValidationError(
                f"{where}.period = {kw['period']!r}: expected a positive number of seconds"
            )
        if kw.get("speed", 0.0) < 0:
            raise ValidationError(
                f"{where}.speed = {kw['speed']!r}: expected a speed >= 0 m/s (direction "
                "gives the sense)"
            )
        return cls(**kw)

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
        data = np.genfromtxt(self.file, delimiter=",", names=True)
        return np.interp(t, data["t"], data[self.axis])

    @classmethod
    def from_dict(cls, d: dict, where: str, base: Path | None = None) -> TLoss:
        d = _keys(where, d, tuple(f.name for f in dataclasses.fields(cls)))
        axis = d.get("axis")
        if axis not in TLOSS_AXES:
            raise ValidationError(
                f"{where}.axis = {axis!r}: expected one of {', '.join(TLOSS_AXES)}"
            )
        kind = d.get("kind", "constant")
        if kind not in TLOSS_KINDS:
            raise ValidationError(
                f"{where}.kind = {kind!r}: expected one of {', '.join(TLOSS_KINDS)}"
            )
        kw = {"axis": axis, "kind": kind}
        for k in ("value", "at", "amplitude", "phase"):
            if k in d:
                kw[k] = _num(f"{where}.{k}", d[k])
        for k in ("period", "tau"):
            if k in d:
                kw[k] = _num(f"{where}.{k}", d[k], positive=True)
        if "std" in d:
            kw["std"] = _num(f"{where}.std", d["std"], nonneg=True)
        if "seed" in d:
            kw["seed"] = _int(f"{where}.seed", d["seed"])
        if kind == "file":
            f = d.get("file")
            if not isinstance(f, str):
                raise ValidationError(
                    f"{where}.file = {f!r}: expected a CSV path (columns t, {axis})"
                )
            p = Path(f)
            if base is not None and not p.is_absolute():
                p = base / p
            try:
                data = np.genfromtxt(p, delimiter=",", names=True)
            except OSError:
                raise ValidationError(
                    f"{where}.file = '{p}': cannot be read: expected a CSV file"
                ) from None
            if (
                data.dtype.names is None
                or "t" not in data.dtype.names
                or axis not in data.dtype.names
            ):
                raise ValidationError(
                    f"{where}.file = '{p}': columns {data.dtype.names}: expected t and {axis}"
                )
            if not (
                np.all(np.isfinite(data["t"]))
                and np.all(np.isfinite(data[axis]))
                and np.all(np.diff(data["t"]) > 0)
            ):
                raise ValidationError(
                    f"{where}.file = '{p}': expected finite values and increasing t"
                )
            kw["file"] = str(p)
        return cls(**kw)

    def describe(self) -> str:
        unit = "m/s^2" if self.axis in ("u", "v", "w") else "rad/s^2"
        return {
            "constant": f"{self.axis} {self.value:g} {unit}",
            "step": f"{self.axis} step {self.value:g} {unit} at {self.at:g} s",
            "sine": f"{self.axis} {self.value:g} + {self.amplitude:g} sin(2 pi t / {self.period:g}) {unit}",
            "ou": f"{self.axis} random (std {self.std:g} {unit}, tau {self.tau:g} s)",
            "file": f"{self.axis} from {Path(self.file).name}",
        }[self.kind]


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
    def from_dict(cls, d: dict, where: str = "noise") -> Noise:
        d = _keys(where, d, ("std", "seed"))
        std = _keys(f"{where}.std", d.get("std", {}), FULL_STATE)
        return cls(
            {k: _num(f"{where}.std.{k}", v, nonneg=True) for k, v in std.items()},
            _int(f"{where}.seed", d.get("seed", 0)),
        )


# ======================================================================== scenario set
@dataclasses.dataclass
class ScenarioArrays:
    """The arrays of a scenario set on one sample grid, ready for the engine.

    Run ``i`` of scenario ``s`` uses ``vehicles[veh_idx[s]]`` and row ``s`` of
    ``tloss``, ``current`` and ``noise`` (the engine's ``dist_idx``).
    """

    names: list
    vehicles: np.ndarray  # (U, P) vehicle parameter rows
    veh_idx: np.ndarray  # (S,)
    tloss: np.ndarray  # (S, K+1, 6)
    current: np.ndarray  # (S, K+1, 3) NED
    noise: np.ndarray  # (S, K+1, 12) in FULL_STATE order
    samples: list  # the U vehicles

    @property
    def S(self) -> int:
        return len(self.names)

    @property
    def has_current(self) -> bool:
        return bool(np.any(self.current != 0))

    @property
    def has_noise(self) -> bool:
        return bool(np.any(self.noise != 0))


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
        samples = self.uncertainty.sample(vehicle)
        rows = np.stack([vehicle_to_array(v) for v in samples])
        tl = np.stack([d.tloss_series(K1, dt) for d in self.disturbances])
        cu = np.stack([d.current.series(K1, dt) for d in self.disturbances])
        sd = self.noise.vector()
        noise = np.zeros((S, K1, len(FULL_STATE)))
        if self.noise.on:
            for s in range(S):
                # one generator per scenario: scenario s's noise does not depend on how many there are
                rng = np.random.default_rng([self.noise.seed, 7, s])
                noise[s] = rng.standard_normal((K1, len(FULL_STATE))) * sd
        d_of = np.arange(S) % D
        return ScenarioArrays(
            self.scenario_names(),
            rows,
            np.arange(S, dtype=np.int64) // D,
            np.ascontiguousarray(tl[d_of]),
            np.ascontiguousarray(cu[d_of]),
            noise,
            samples,
        )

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
        """Validate a scenario set (the TOML structure); errors name the file and the key."""
        try:
            d = _keys(source, d, ("name", "description", "uncertainty", "disturbances", "noise"))
            unc = Uncertainty.from_dict(d.get("uncertainty", {}))
            dl = d.get("disturbances", [{}])
            if not isinstance(dl, list) or not dl:
                raise ValidationError(
                    f"disturbances = {dl!r}: expected a non-empty array of tables [[disturbances]]"
                )
            dists = []
            for i, x in enumerate(dl):
                w = f"disturbances[{i}]"
                x = _keys(w, x, ("name", "current", "t_loss"))
                tl = x.get("t_loss", [])
                if not isinstance(tl, list):
                    raise ValidationError(f"{w}.t_loss = {tl!r}: expected an array of tables")
                name = x.get("name", f"case {i}")
                if not isinstance(name, str):
                    raise ValidationError(f"{w}.name = {name!r}: expected a string")
                dists.append(
                    Disturbance(
                        name,
                        Current.from_dict(x.get("current", {}), f"{w}.current"),
                        tuple(
                            TLoss.from_dict(t, f"{w}.t_loss[{j}]", base) for j, t in enumerate(tl)
                        ),
                    )
                )
            noise = Noise.from_dict(d.get("noise", {}))
            for k in ("name", "description"):
                if k in d and not isinstance(d[k], str):
                    raise ValidationError(f"{k} = {d[k]!r}: expected a string")
        except ValidationError as exc:
            msg = str(exc)
            raise ValidationError(msg if msg.startswith(source) else f"{source}: {msg}") from None
        return cls(
            d.get("name", Path(source).stem), d.get("description", ""), unc, tuple(dists), noise
        )


def load_scenarios(path: str | Path | None = None) -> ScenarioSet:
    """A scenario-set TOML file; ``None`` or ``"realistic"`` gives the packaged 32 scenarios."""
    if path is None or str(path) == "realistic":
        text = (
            resources.files("auvtune.data")
            .joinpath("scenarios")
            .joinpath("realistic.toml")
            .read_text()
        )
        return ScenarioSet.from_dict(tomllib.loads(text), source="scenarios/realistic.toml")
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
        raise ValidationError(
            f"statistic = {statistic!r}: expected one of {', '.join(STATISTICS)}"
        )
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
        raise ValidationError(
            f"pareto_front: shapes {e.shape} and {f.shape}: expected two equal 1-D arrays"
        )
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


@dataclasses.dataclass(frozen=True)
class RobustSpec:
    """The robust part of a study: scenarios, the ranking statistic, the effort measure."""

    scenarios: ScenarioSet
    statistic: str = "mean"
    percentile: float = 90.0
    effort: str = "int_sq"
    source: str = ""

    def __post_init__(self):
        if self.statistic not in STATISTICS:
            raise ValidationError(
                f"robust.statistic = {self.statistic!r}: expected one of {', '.join(STATISTICS)}"
            )
        if not (0 <= _num("robust.percentile", self.percentile) <= 100):
            raise ValidationError(f"robust.percentile = {self.percentile!r}: expected 0..100")
        if self.effort not in EFFORTS:
            raise ValidationError(
                f"robust.effort = {self.effort!r}: expected int_sq (integral of f^2) or tv "
                "(total variation)"
            )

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
    def from_dict(cls, d: dict, source: str = "robust", base: Path | None = None) -> RobustSpec:
        d = _keys(source, d, ("scenarios", "statistic", "percentile", "effort"))
        sc = d.get("scenarios", "realistic")
        if isinstance(sc, str):
            p = (
                sc
                if sc == "realistic" or base is None or Path(sc).is_absolute()
                else str(base / sc)
            )
            scen = load_scenarios(p)
        elif isinstance(sc, dict):
            scen = ScenarioSet.from_dict(sc, source=f"{source}.scenarios", base=base)
        else:
            raise ValidationError(
                f"{source}.scenarios = {sc!r}: expected 'realistic', a file or a table"
            )
        kw = {k: d[k] for k in ("statistic", "percentile", "effort") if k in d}
        return cls(scen, **kw)


# ================================================================ robust evaluation
def study_arrays(evaluator) -> ScenarioArrays:
    """The scenario arrays of a study's evaluator, built once on its reference grid."""
    arr = getattr(evaluator, "_scenario_arrays", None)
    if arr is None:
        ref = evaluator.refs[0]
        arr = evaluator.config.robust.scenarios.build(evaluator.vehicle, ref.steps, ref.dt)
        evaluator._scenario_arrays = arr
    return arr


def scenario_kwargs(arr: ScenarioArrays, N: int) -> dict:
    """Engine keywords running ``N`` candidates x every scenario: run ``s N + c`` is candidate ``c`` in
    scenario ``s`` (scenario-major: runs in flight together mostly share a scenario's arrays in cache)."""
    S = arr.S
    s = np.repeat(np.arange(S, dtype=np.int64), N)
    return {
        "vehicles": arr.vehicles,
        "veh_idx": arr.veh_idx[s],
        "disturbance": arr.tloss,
        "current": arr.current if arr.has_current else None,
        "noise": arr.noise if arr.has_noise else None,
        "dist_idx": s,
    }


def run_scenarios(evaluator, params: np.ndarray, extras: dict | None = None):
    """Every candidate of ``params`` over every scenario of the evaluator's study, one engine call.

    Returns ``(result, failed, omega, eta, phi, seconds)``: the :class:`~auvtune.engine.BatchResult`
    of the ``N x S`` runs (run ``s N + c`` is candidate ``c`` in scenario ``s``; :func:`per_candidate`
    turns a per-run array into (N, S)), ``(failed, design)`` (which candidates' designs failed and the
    design of the runs, whose first N rows are the candidates'), the searched extras per candidate and
    ``(design, simulate)`` seconds.
    """
    import time

    from .control import DESIGN_FAILED, design_pi, design_smc
    from .engine import simulate_smc, simulate_surge

    extras = extras or {}
    arr = study_arrays(evaluator)
    S = arr.S
    params = np.asarray(params, np.float64)
    N = params.shape[0]
    t0 = time.perf_counter()
    ref_idx, omega, eta, phi = evaluator.candidate_inputs(extras, N)
    rep = np.tile(np.arange(N), S)  # the candidate of each run
    kw = scenario_kwargs(arr, N)
    if evaluator.sub == "surge":
        design = design_pi(evaluator.vehicle, params[rep, 0], params[rep, 1])
        t1 = time.perf_counter()
        res = simulate_surge(
            evaluator.vehicle,
            design,
            evaluator.refs,
            ref_idx[rep],
            settings=evaluator.settings,
            **kw,
        )
        failed = np.zeros(N, bool), None
    else:
        # designed on the nominal vehicle, so run c (scenario 0) holds candidate c's design and reason
        design = design_smc(evaluator.vehicle, evaluator.sub, params[rep])
        failed = design.status[:N] == DESIGN_FAILED, design
        t1 = time.perf_counter()
        res = simulate_smc(
            evaluator.vehicle,
            design,
            evaluator.refs,
            ref_idx[rep],
            eta=eta[rep],
            phi=phi[rep],
            settings=evaluator.settings,
            **kw,
        )
    return res, failed, omega, eta, phi, (t1 - t0, time.perf_counter() - t1)


def per_candidate(a, N: int) -> np.ndarray:
    """A per-run array of :func:`run_scenarios` (length ``N S`` or ``N S`` rows) as (N, S[, ...])."""
    a = np.asarray(a)
    return np.swapaxes(a.reshape((-1, N) + a.shape[1:]), 0, 1)


def evaluate_robust(evaluator, params: np.ndarray, extras: dict) -> tuple[dict, dict]:
    """Evaluate candidates over every scenario of the study (the robust :class:`~auvtune.search.Evaluator`).

    Every candidate runs once per scenario in the same batched engine call
    (``N x S`` runs through the engine's index arrays: scenario ``s``'s
    vehicle row, T_loss, current and noise rows), on the vehicle's thrusters.
    The columns of :data:`auvtune.store.TRIAL_COLUMNS` then hold, per
    candidate: ``sae``, ``iae``, ``thrust_tv`` and ``thrust_int_sq`` the
    chosen statistic over the scenarios (:func:`aggregate`), ``thrust_peak``
    the worst peak, the responsiveness columns their mean. A candidate that
    diverges in one scenario is ``diverged`` (the reason says in how many).
    """
    from .control import DESIGN_FAILED, DIVERGED, OK

    rs = evaluator.config.robust
    arr = study_arrays(evaluator)
    S = arr.S
    params = np.asarray(params, np.float64)
    N = params.shape[0]
    res, (failed, d1), omega, eta, phi, (t_design, t_sim) = run_scenarios(
        evaluator, params, extras
    )
    reason = [None] * N
    for i in np.flatnonzero(failed):
        reason[i] = "design failed: " + d1.reason(int(i))
    st = per_candidate(res.status, N)
    div = np.any(st == DIVERGED, axis=1) & ~failed
    status = np.where(failed, DESIGN_FAILED, np.where(div, DIVERGED, OK)).astype(np.int8)
    for i in np.flatnonzero(div):
        bad = np.flatnonzero(st[i] == DIVERGED)
        reason[i] = (
            f"diverged in {len(bad)} of {S} scenarios (first: {arr.names[bad[0]]}, at t = "
            f"{(int(res.steps_run[bad[0] * N + i]) - 1) * evaluator.settings.dt:.2f} s)"
        )
    ok = status == OK
    stat, q = rs.statistic, rs.percentile

    def agg(a):
        return np.where(
            ok, aggregate(per_candidate(np.asarray(a, np.float64), N), stat, q), np.nan
        )

    def mean(a):
        return np.where(ok, per_candidate(np.asarray(a, np.float64), N).mean(axis=1), np.nan)

    nan = np.full(N, np.nan)
    cols = {f"p{j + 1}": (params[:, j] if j < params.shape[1] else nan) for j in range(4)}
    cols.update(
        eta=eta,
        phi=phi,
        omega_o=np.asarray(omega, np.float64),
        sae=agg(res.sae),
        iae=agg(res.iae),
        responsiveness=mean(res.responsiveness),
        normalised_responsiveness=mean(res.normalised_responsiveness),
        excluded_samples=mean(np.asarray(res.excluded_samples, np.float64)),
        status=status,
        reason=reason,
        thrust_peak=np.where(
            ok, per_candidate(res.thrust_peak.max(axis=1), N).max(axis=1), np.nan
        ),
        thrust_tv=agg(res.thrust_tv.sum(axis=1)),
        thrust_int_sq=agg(res.thrust_integral_sq.sum(axis=1)),
    )
    return cols, {"design": t_design, "simulate": t_sim}
