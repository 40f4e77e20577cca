"""What defines a study: the grid (step 2, Table 2), the refinement, the reference, the objective.

A :class:`StudyConfig` is recorded in full in the database; its
:meth:`~StudyConfig.identity` (a hash of everything that changes the trials)
decides whether running a configuration again resumes a stored study. Build
one from Table 2's rows (:func:`default_config`, ``data/studies/*.toml``), a
TOML study file (:func:`load_config`) or a dict.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path

from .. import reference as refmod
from .._version import __version__
from ..allocation import allocation_matrix
from ..control import DEFAULT_ETA, DEFAULT_PHI
from ..dynamics import FORCE_AXIS
from ..engine import Settings
from ..errors import ValidationError, read_toml
from ..scenarios import RobustSpec
from ..simulation import PARAM_NAMES
from ..vehicle import Vehicle, default_vehicle, load_vehicle, vehicle_from_dict
from .grid import Axis, CandidateSpace, ProductSpace, SetSpace
from .refine import refine_steps

MODES = ("combinations", "product", "multiset")
CONSTRAINTS = ("zero", "none")
ERRORS = ("sum", "integral")
EXTRA_PARAMS = ("eta", "phi", "omega_o")


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """Step 2 of the paper: the accuracy and range of the design parameters, and their enumeration.

    Attributes
    ----------
    accuracy : float
        The step (Table 2's "accuracy").
    range : (float, float)
        First and last value (``(0, -40)`` for Table 2's "-0 to -40").
    enumerate : {"combinations", "product", "multiset"}
    constraint : {"zero", "none"}
        ``zero``: only eigenvalue sets with exactly one zero (sliding mode);
        ``none``: everything, refusals recorded with their reason.
    params : dict
        Per-parameter grids ``name -> (start, stop, step)``; parameters not
        listed use ``range`` and ``accuracy``. Implies ``product``.
    search : dict
        Extra searched parameters ``eta``, ``phi``, ``omega_o`` -> (start, stop, step).
    """

    accuracy: float
    range: tuple[float, float]
    enumerate: str = "combinations"
    constraint: str = "zero"
    params: dict = dataclasses.field(default_factory=dict)
    search: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "range": list(self.range),
            "enumerate": self.enumerate,
            "constraint": self.constraint,
            "params": {k: list(v) for k, v in self.params.items()},
            "search": {k: list(v) for k, v in self.search.items()},
        }


@dataclasses.dataclass(frozen=True)
class RefineSpec:
    """Coarse-to-fine refinement.

    Level 0 is the complete grid at ``coarse``; each further level divides the
    step by at most ``factor`` and searches, around each of the ``keep`` best
    distinct candidates of the level before, every grid point within
    ``halfwidth`` of the previous step in each free parameter (the zero of an
    eigenvalue set stays 0; searched extras keep the centre's values), until
    the step is the grid's accuracy. When the best candidate of a level is not
    the one it was centred on, the optimum may lie beyond the window (a valley
    running across cells): the same step is searched again around the new best
    cells, at most ``moves`` times, before the step is divided again.
    ``verify`` also runs the complete grid at the final accuracy when it fits
    the candidate limit, and reports the gap.
    """

    coarse: float
    factor: int = 10
    keep: int = 3
    halfwidth: float = 1.0
    moves: int = 3
    verify: bool = False

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ReferenceSpec:
    """Step 3: the reference the candidates track (Table 2's schedule by default)."""

    signal: str = "schedule"
    smooth: bool = False
    omega_o: float = 2.0
    zeta_o: float = 1.0
    duration: float | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_TOP_KEYS = {
    "subsystem",
    "description",
    "vehicle",
    "grid",
    "refine",
    "reference",
    "objective",
    "controller",
    "engine",
    "table2",
    "auvtune_version",
    "robust",
}  # scenarios and the robust statistic (auvtune.scenarios.RobustSpec)
_SECTION_KEYS = {
    "grid": {"accuracy", "range", "enumerate", "constraint", "params", "search"},
    "refine": {"coarse", "factor", "keep", "halfwidth", "moves", "verify"},
    "reference": {"signal", "smooth", "omega_o", "zeta_o", "duration"},
    "objective": {"error"},
    "controller": {"eta", "phi"},
    "engine": {"dt", "substeps", "method", "bound", "epsilon", "desired"},
    "table2": {"error", "params", "accuracy", "range"},
}


def _num(where, v, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValidationError(f"{where} = {v!r}: expected a finite number")
    if positive and v <= 0:
        raise ValidationError(f"{where} = {v!r}: expected a positive number")
    if nonneg and v < 0:
        raise ValidationError(f"{where} = {v!r}: expected a number >= 0")
    return float(v)


def _triple(where, v):
    if not (isinstance(v, (list, tuple)) and len(v) == 3):
        raise ValidationError(f"{where} = {v!r}: expected [start, stop, step]")
    return tuple(_num(f"{where}[{i}]", x) for i, x in enumerate(v))


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Everything that defines a study; recorded in full in the database.

    Build one with :func:`default_config` (Table 2's rows), :func:`load_config`
    (a TOML study file) or :meth:`from_dict`; change it with :meth:`replace`.
    Two configurations with the same :meth:`identity` produce the same trials.
    """

    subsystem: str
    grid: GridSpec
    reference: ReferenceSpec = ReferenceSpec()
    error: str = "sum"
    eta: float = DEFAULT_ETA
    phi: float = DEFAULT_PHI
    settings: Settings = Settings()
    vehicle: Vehicle = dataclasses.field(default_factory=default_vehicle)
    refine: RefineSpec | None = None
    table2: dict | None = None
    description: str = ""
    # every candidate evaluated over a scenario set; None: the nominal vehicle only
    robust: RobustSpec | None = None

    def __post_init__(self):
        self.validate()

    # -- validation ------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return PARAM_NAMES[self.subsystem]

    def validate(self) -> None:
        """Check every field; raise :class:`ValidationError` naming the first bad one."""
        sub = self.subsystem
        if sub not in PARAM_NAMES:
            raise ValidationError(f"subsystem = {sub!r}: expected surge, heading or diving")
        g = self.grid
        if g.enumerate not in MODES:
            raise ValidationError(
                f"grid.enumerate = {g.enumerate!r}: expected one of {', '.join(MODES)}"
            )
        if g.constraint not in CONSTRAINTS:
            raise ValidationError(f"grid.constraint = {g.constraint!r}: expected zero or none")
        if sub == "surge" and g.constraint == "zero":
            raise ValidationError(
                "grid.constraint = 'zero' for surge: expected none (the PI design has no "
                "eigenvalue constraint)"
            )
        for name in g.params:
            if name not in self.names:
                raise ValidationError(
                    f"grid.params.{name}: unknown parameter of {sub}: expected one of "
                    f"{', '.join(self.names)} (extra searched parameters go in grid.search)"
                )
        allowed = EXTRA_PARAMS if sub != "surge" else ("omega_o",)
        for name in g.search:
            if name not in allowed:
                raise ValidationError(
                    f"grid.search.{name}: unknown searched parameter of {sub}: expected one of "
                    f"{', '.join(allowed)} (design parameters: {', '.join(self.names)})"
                )
        if "omega_o" in g.search and not self.reference.smooth:
            raise ValidationError(
                "grid.search.omega_o: the smoothing filter is off: expected --smooth "
                "(reference.smooth = true) to search omega_o"
            )
        if g.params and g.enumerate != "product":
            raise ValidationError(
                f"grid.enumerate = {g.enumerate!r} with per-parameter grids "
                f"({', '.join(g.params)}): expected product"
            )
        if self.error not in ERRORS:
            raise ValidationError(f"error = {self.error!r}: expected sum or integral")
        _num("eta", self.eta, nonneg=True)
        _num("phi", self.phi, positive=True)
        r = self.reference
        if r.signal not in refmod.SIGNALS:
            raise ValidationError(
                f"reference.signal = {r.signal!r}: expected one of {', '.join(refmod.SIGNALS)}"
            )
        _num("reference.omega_o", r.omega_o, positive=True)
        _num("reference.zeta_o", r.zeta_o, positive=True)
        if r.duration is not None:
            _num("reference.duration", r.duration, positive=True)
        self.space()  # validates every range and the constraint (nothing is enumerated)
        if self.robust is not None:
            if not isinstance(self.robust, RobustSpec):
                raise ValidationError(
                    f"robust = {self.robust!r}: expected an auvtune.scenarios.RobustSpec"
                )
        if self.refine is not None:
            rf = self.refine
            if g.params:
                raise ValidationError(
                    "refine with per-parameter grids: expected one shared range "
                    "(refinement works on --accuracy and --range)"
                )
            _num("refine.coarse", rf.coarse, positive=True)
            if not (
                isinstance(rf.factor, int) and not isinstance(rf.factor, bool) and rf.factor >= 2
            ):
                raise ValidationError(f"refine.factor = {rf.factor!r}: expected an integer >= 2")
            if not (isinstance(rf.keep, int) and not isinstance(rf.keep, bool) and rf.keep >= 1):
                raise ValidationError(f"refine.keep = {rf.keep!r}: expected an integer >= 1")
            _num("refine.halfwidth", rf.halfwidth, positive=True)
            if not (
                isinstance(rf.moves, int) and not isinstance(rf.moves, bool) and rf.moves >= 0
            ):
                raise ValidationError(f"refine.moves = {rf.moves!r}: expected an integer >= 0")
            if rf.coarse > g.accuracy:
                Axis(g.range[0], g.range[1], rf.coarse, "refine.coarse")
                refine_steps(rf.coarse, g.accuracy, rf.factor)

    def axes(self, accuracy: float | None = None) -> list[Axis]:
        """One axis per design parameter (shared range or per-parameter grid)."""
        g = self.grid
        acc = g.accuracy if accuracy is None else accuracy
        shared = Axis(g.range[0], g.range[1], acc, "--range/--accuracy")
        out = []
        for name in self.names:
            if name in g.params:
                lo, hi, st = g.params[name]
                out.append(Axis(lo, hi, st, f"--grid {name}", single=True))
            else:
                out.append(shared)
        return out

    def extra_axes(self) -> list[tuple[str, Axis]]:
        return [
            (name, Axis(*self.grid.search[name], f"--grid {name}", single=True))
            for name in EXTRA_PARAMS
            if name in self.grid.search
        ]

    def space(self, accuracy: float | None = None) -> CandidateSpace:
        """The complete candidate space at ``accuracy`` (default: the grid's)."""
        g = self.grid
        axes = self.axes(accuracy)
        zero = g.constraint == "zero"
        n = len(self.names)
        if g.params or g.enumerate == "product":
            design = ProductSpace(axes, zero=zero)
        else:
            design = SetSpace(axes[0], n, repeats=g.enumerate == "multiset", zero=zero)
        return CandidateSpace(design, self.extra_axes())

    @property
    def refining(self) -> bool:
        return self.refine is not None and self.refine.coarse > self.grid.accuracy * (1 + 1e-12)

    # -- (de)serialisation -----------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-able form; what the database records."""
        return {
            "subsystem": self.subsystem,
            "description": self.description,
            "grid": self.grid.to_dict(),
            "refine": None if self.refine is None else self.refine.to_dict(),
            "reference": self.reference.to_dict(),
            "objective": {"error": self.error},
            "controller": {"eta": self.eta, "phi": self.phi} if self.subsystem != "surge" else {},
            "engine": self.settings.as_dict(),
            "vehicle": {"name": self.vehicle.name, "toml": self.vehicle.to_toml()},
            "allocation": allocation_matrix(self.vehicle)[:, FORCE_AXIS[self.subsystem]].tolist(),
            "table2": self.table2,
            "auvtune_version": __version__,
        } | self._robust_dict()

    def _robust_dict(self) -> dict:
        """The scenario set (definition and what it drew), only for robust studies (identities
        of nominal studies are unchanged)."""
        if self.robust is None:
            return {}
        return {
            "robust": {
                **self.robust.to_dict(),
                "scenario_table": self.robust.scenarios.table(self.vehicle),
            }
        }

    def identity(self) -> str:
        """Hash of everything that changes the trials (not the description or Table 2 notes)."""
        d = self.to_dict()
        for k in ("description", "table2"):
            d.pop(k)
        return hashlib.sha256(
            json.dumps(d, sort_keys=True, separators=(",", ":")).encode()
        ).hexdigest()

    def default_name(self) -> str:
        """Study name used when none is given: subsystem and a short identity."""
        return f"{self.subsystem}-{self.identity()[:8]}"

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>", base: Path | None = None) -> StudyConfig:
        """Build from the TOML/JSON structure (a study file or a database record)."""
        if not isinstance(d, dict):
            raise ValidationError(f"{source}: top level = {type(d).__name__}: expected a table")
        for k in d:
            if k not in _TOP_KEYS and k != "allocation":
                raise ValidationError(
                    f"{source}: unknown key '{k}': expected one of {', '.join(sorted(_TOP_KEYS))}"
                )
        for sec, keys in _SECTION_KEYS.items():
            val = d.get(sec)
            if val is None:
                continue
            if not isinstance(val, dict):
                raise ValidationError(f"{source}: {sec} = {val!r}: expected a table [{sec}]")
            for k in val:
                if k not in keys:
                    raise ValidationError(
                        f"{source}: unknown key '{sec}.{k}': expected one of "
                        f"{', '.join(sorted(keys))}"
                    )
        sub = d.get("subsystem")
        if sub not in PARAM_NAMES:
            raise ValidationError(
                f"{source}: subsystem = {sub!r}: expected surge, heading or diving"
            )
        gd = d.get("grid") or {}
        if "accuracy" not in gd or "range" not in gd:
            raise ValidationError(
                f"{source}: grid = {gd!r}: expected grid.accuracy and grid.range"
            )
        rng = gd["range"]
        if not (isinstance(rng, (list, tuple)) and len(rng) == 2):
            raise ValidationError(f"{source}: grid.range = {rng!r}: expected [LO, HI]")
        for key in ("params", "search"):
            if not isinstance(gd.get(key, {}), dict):
                raise ValidationError(f"{source}: grid.{key} = {gd.get(key)!r}: expected a table")
        grid = GridSpec(
            accuracy=_num(f"{source}: grid.accuracy", gd["accuracy"]),
            range=(
                _num(f"{source}: grid.range[0]", rng[0]),
                _num(f"{source}: grid.range[1]", rng[1]),
            ),
            enumerate=gd.get("enumerate", "product" if sub == "surge" else "combinations"),
            constraint=gd.get("constraint", "none" if sub == "surge" else "zero"),
            params={
                k: _triple(f"{source}: grid.params.{k}", v)
                for k, v in gd.get("params", {}).items()
            },
            search={
                k: _triple(f"{source}: grid.search.{k}", v)
                for k, v in gd.get("search", {}).items()
            },
        )
        rf = d.get("refine")
        refine = None if not rf else RefineSpec(**rf)
        reference = ReferenceSpec(**(d.get("reference") or {}))
        obj = d.get("objective") or {}
        ctl = d.get("controller") or {}
        eng = d.get("engine") or {}
        try:
            settings = Settings(**eng)
        except TypeError as exc:
            raise ValidationError(f"{source}: engine: {exc}") from None
        veh = d.get("vehicle")
        if veh is None:
            vehicle = default_vehicle()
        elif isinstance(veh, str):
            p = Path(veh)
            if base is not None and not p.is_absolute():
                p = base / p
            vehicle = load_vehicle(p)
        elif isinstance(veh, dict) and "toml" in veh:
            vehicle = vehicle_from_dict(tomllib.loads(veh["toml"]), source=f"{source}: vehicle")
        else:
            raise ValidationError(f"{source}: vehicle = {veh!r}: expected a vehicle file path")
        robust = None
        if d.get("robust") is not None:
            rb = (
                {k: v for k, v in d["robust"].items() if k != "scenario_table"}
                if isinstance(d["robust"], dict)
                else d["robust"]
            )
            robust = RobustSpec.from_dict(rb, source=source, base=base)
        return cls(
            robust=robust,
            subsystem=sub,
            grid=grid,
            reference=reference,
            error=obj.get("error", "sum"),
            eta=ctl.get("eta", DEFAULT_ETA),
            phi=ctl.get("phi", DEFAULT_PHI),
            settings=settings,
            vehicle=vehicle,
            refine=refine,
            table2=d.get("table2"),
            description=d.get("description", ""),
        )

    def replace(self, **kw) -> StudyConfig:
        """A validated copy with some fields changed.

        Dataclass fields, or the shortcuts of :func:`default_config`.
        """
        return _override(self, **kw)


def load_config(path: str | Path) -> StudyConfig:
    """Load and validate a TOML study file (format: ``src/auvtune/data/studies/*.toml``)."""
    p = Path(path)
    data = read_toml(p, "study file")
    return StudyConfig.from_dict(data, source=str(p), base=p.parent)


def default_config(subsystem: str, **overrides) -> StudyConfig:
    """Table 2's row for ``subsystem`` (``data/studies/<subsystem>.toml``), with overrides.

    Overrides: any :class:`StudyConfig` field, or the shortcuts ``accuracy``,
    ``range``, ``enumerate``, ``constraint``, ``params``, ``search``,
    ``signal``, ``smooth``, ``omega_o``, ``duration``, ``dt``, ``desired``,
    ``refine`` (a coarse accuracy, a :class:`RefineSpec` or ``None``/``False``
    to switch it off), ``keep``, ``verify``.

    Examples
    --------
    >>> cfg = default_config("heading", error="integral", smooth=False)
    >>> cfg.grid.accuracy, cfg.grid.range
    (1.0, (0.0, -40.0))
    """
    if subsystem not in PARAM_NAMES:
        raise ValidationError(f"subsystem = {subsystem!r}: expected surge, heading or diving")
    text = (
        resources.files("auvtune.data")
        .joinpath("studies")
        .joinpath(f"{subsystem}.toml")
        .read_text()
    )
    cfg = StudyConfig.from_dict(tomllib.loads(text), source=f"studies/{subsystem}.toml")
    return _override(cfg, **overrides) if overrides else cfg


def _override(cfg: StudyConfig, **kw) -> StudyConfig:
    g = cfg.grid
    grid_kw = {}
    for k in ("accuracy", "enumerate", "constraint", "params", "search"):
        if k in kw and kw[k] is not None:
            grid_kw[k] = kw.pop(k)
        else:
            kw.pop(k, None)
    if kw.get("range") is not None:
        grid_kw["range"] = tuple(kw.pop("range"))
    kw.pop("range", None)
    if "accuracy" in grid_kw:
        grid_kw["accuracy"] = _num("--accuracy", grid_kw["accuracy"])
        if grid_kw["accuracy"] <= 0:
            raise ValidationError(
                f"--accuracy = {grid_kw['accuracy']:g}: expected a positive step"
            )
    if "params" in grid_kw and grid_kw["params"] and "enumerate" not in grid_kw:
        grid_kw["enumerate"] = "product"
    if "params" in grid_kw:
        grid_kw["params"] = {**g.params, **grid_kw["params"]}
    if "search" in grid_kw:
        grid_kw["search"] = {**g.search, **grid_kw["search"]}
    new = {}
    if grid_kw:
        new["grid"] = dataclasses.replace(g, **grid_kw)
    ref_kw = {
        k: kw.pop(k) for k in ("signal", "smooth", "omega_o", "zeta_o", "duration") if k in kw
    }
    ref_kw = {k: v for k, v in ref_kw.items() if v is not None}
    if ref_kw:
        new["reference"] = dataclasses.replace(cfg.reference, **ref_kw)
    set_kw = {
        k: kw.pop(k)
        for k in ("dt", "substeps", "method", "bound", "epsilon", "desired")
        if k in kw
    }
    set_kw = {k: v for k, v in set_kw.items() if v is not None}
    if set_kw:
        new["settings"] = dataclasses.replace(cfg.settings, **set_kw)
    refine = cfg.refine
    if "refine" in kw:
        r = kw.pop("refine")
        if r is None or r is False:
            refine = None
        elif isinstance(r, RefineSpec):
            refine = r
        else:
            refine = (
                dataclasses.replace(refine, coarse=_num("--refine", r))
                if refine
                else RefineSpec(coarse=_num("--refine", r))
            )
    for k in ("keep", "verify", "factor", "halfwidth", "moves"):
        if kw.get(k) is not None:
            if refine is None:
                raise ValidationError(
                    f"--{k} = {kw[k]!r}: only with refinement: expected --refine COARSE"
                )
            refine = dataclasses.replace(refine, **{k: kw.pop(k)})
        kw.pop(k, None)
    new["refine"] = refine
    if kw.get("vehicle") is not None and not isinstance(kw["vehicle"], Vehicle):
        kw["vehicle"] = load_vehicle(kw["vehicle"])
    for k, v in kw.items():
        if v is None:
            continue
        if k not in {f.name for f in dataclasses.fields(StudyConfig)}:
            raise ValidationError(
                f"{k} = {v!r}: unknown study setting: expected one of "
                + ", ".join(f.name for f in dataclasses.fields(StudyConfig))
            )
        new[k] = v
    out = dataclasses.replace(cfg, **new)
    # Table 2's figures belong only to Table 2's reference and range
    if out.table2 and (
        out.reference.signal != "schedule"
        or out.reference.duration not in (None, 30.0)
        or tuple(out.grid.range) != tuple(out.table2.get("range", out.grid.range))
    ):
        out = dataclasses.replace(out, table2=None)
    return out
