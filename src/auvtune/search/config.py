"""What defines a study: the grid (step 2, Table 2), the refinement, the reference, the objective.

A :class:`StudyConfig` is recorded in full in the database; its
:meth:`~StudyConfig.identity` (a hash of everything that changes the trials)
decides whether running a configuration again resumes a stored study. Build
one from Table 2's rows (:func:`default_config`, ``data/studies/*.toml``), a
TOML study file (:func:`load_config`) or a dict.

What each table of a study file may hold is declared here as data
(:data:`TOP_FIELDS`, :data:`SECTIONS`: field -> constraint of
:mod:`auvtune.validation`), and so are the keywords of :func:`default_config`
(:data:`OVERRIDES`); :meth:`StudyConfig.validate` checks them and the
conditions between fields (a range and its accuracy, a refinement and the
accuracy it reaches). Every refusal reads ``[SOURCE: ]FIELD = VALUE: expected
...``, the field named as the file (``grid.accuracy``) or the keyword
(``--accuracy``) gave it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import tomllib
from pathlib import Path

from .. import reference as refmod
from .._version import __version__
from ..allocation import allocation_matrix
from ..control import ANTIWINDUP, DEFAULT_ETA, DEFAULT_PHI
from ..dynamics import FORCE_AXIS
from ..engine import SETTINGS_FIELDS, Settings
from ..errors import ValidationError
from ..files import packaged_toml, read_toml
from ..scenarios import RobustSpec
from ..simulation import LAG_AWARE_NAMES, PARAM_NAMES, param_names
from ..validation import (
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
from ..vehicle import Vehicle, default_vehicle, load_vehicle, vehicle_from_dict
from .grid import ENDS, STEP, TRIPLE, Axis, CandidateSpace, ProductSpace, SetSpace
from .refine import refine_steps

MODES = ("combinations", "product", "multiset")
CONSTRAINTS = ("zero", "none")
ERRORS = ("sum", "integral")
EXTRA_PARAMS = ("eta", "phi", "omega_o", "tracking_time")
#: The extra searched parameters of each kind of loop: the sliding mode's eta and phi, the
#: smoothing filter's omega_o, back-calculation's tracking time.
SEARCHABLE = {"smc": ("eta", "phi", "omega_o"), "surge": ("omega_o", "tracking_time")}


def _positive(unit: str = "") -> Real:
    """A finite number > 0 (``unit`` appended to the description)."""
    desc = "a positive finite number" + (f" ({unit})" if unit else "")
    return Real(lo=0.0, closed="neither", unit=unit, desc=desc)


# ============================================================ declared tables
#: The top level of a study file, or of a study's record in a database.
TOP_FIELDS = {
    "subsystem": Options(*PARAM_NAMES, desc="surge, heading or diving"),
    "description": String(),
    "vehicle": [
        None,
        String(nonempty=True, desc="a vehicle file path"),
        Table(desc="a table with the vehicle file's text as toml (a stored study)"),
    ],
    "grid": Table(),
    "refine": [None, Table()],
    "reference": [None, Table()],
    "objective": [None, Table()],
    "controller": [None, Table()],
    "engine": [None, Table()],
    # scenarios and the robust statistic: auvtune.scenarios.ROBUST_FIELDS
    "robust": [None, Table()],
    "table2": [None, Table()],
    # written by to_dict and not read back: the version, the allocation column and, where
    # the vehicle makes them fewer than the paper's, the design parameters' names
    "auvtune_version": String(),
    "allocation": Array(),
    "params": ListOf(String()),
}
#: ``[grid]``: step 2 of the paper (:class:`GridSpec`).
GRID_FIELDS = {
    "accuracy": STEP,
    "range": ENDS,
    "enumerate": Options(*MODES),
    "constraint": Options(*CONSTRAINTS, desc="zero or none"),
    "params": Table(),  # design parameter -> [START, STOP, STEP] (grid.TRIPLE)
    "search": Table(),  # eta, phi, omega_o -> [START, STOP, STEP]
}
#: ``[refine]``: coarse-to-fine refinement (:class:`RefineSpec`). The bounds keep the
#: pre-flight's arithmetic finite: no level can divide the step by more than 1000, keep
#: more cells than a grid may have candidates, or re-centre more than 1000 times.
REFINE_FIELDS = {
    "coarse": STEP,
    "factor": Integer(lo=2, hi=1000),
    "keep": Integer(lo=1, hi=1_000_000, desc="an integer >= 1, at most 1,000,000"),
    "halfwidth": Real(lo=0.0, hi=1e6, closed="right", unit="previous steps"),
    "moves": Integer(lo=0, hi=1000, desc="an integer >= 0, at most 1,000"),
    "verify": Boolean(),
}
#: ``[reference]``: step 3 (:class:`ReferenceSpec`).
REFERENCE_FIELDS = {
    "signal": Options(*refmod.SIGNALS),
    "smooth": Boolean(),
    "omega_o": _positive("rad/s"),
    "zeta_o": _positive(),
    "duration": [None, _positive("s")],
}
#: ``[objective]``: the ranking error, eq. (11) read as a bare sum or an integral.
OBJECTIVE_FIELDS = {
    "error": Options(*ERRORS, desc="sum or integral"),
    # stop a candidate once its running error passes the prune-th best finished one (the
    # bound keeps that many errors per level: a million is past any ranking anyone reads)
    "prune": [None, Integer(lo=1, hi=1_000_000)],
}
#: ``[controller]``: the sliding-mode switching gain and boundary layer (not for surge).
CONTROLLER_FIELDS = {
    "eta": Real(lo=0.0),
    "phi": _positive(),
    # surge only: the PI's anti-windup (control.ANTIWINDUP) and its tracking time (s)
    "antiwindup": Options(*ANTIWINDUP),
    "tracking_time": [None, _positive("s")],
    # heading, diving: the design on the plant with the thrust lag (one more eigenvalue),
    # and the switching term kept within the thrust
    "lag_aware": Boolean(),
    "bound_switching": Boolean(),
}
#: The controller fields of the surge PI and of the sliding-mode loops (the others refused).
PI_ONLY, SMC_ONLY = ("antiwindup", "tracking_time"), ("eta", "phi", "lag_aware", "bound_switching")
#: ``[engine]``: the :class:`~auvtune.engine.Settings` recorded with the study.
ENGINE_FIELDS = SETTINGS_FIELDS
#: ``[table2]``: the paper's figures for the row, printed next to the study's.
TABLE2_FIELDS = {
    "error": Real(lo=0.0),
    "params": ListOf(Real(), nonempty=True),
    "accuracy": STEP,
    "range": ENDS,
}
#: Table of a study file -> its fields.
SECTIONS = {
    "grid": GRID_FIELDS,
    "refine": REFINE_FIELDS,
    "reference": REFERENCE_FIELDS,
    "objective": OBJECTIVE_FIELDS,
    "controller": CONTROLLER_FIELDS,
    "engine": ENGINE_FIELDS,
    "table2": TABLE2_FIELDS,
}
#: The fields a table must have when it is given.
REQUIRED = {"grid": ("accuracy", "range"), "refine": ("coarse",), "table2": ("error", "params")}
#: ``vehicle`` in a study's record: the vehicle file's text.
VEHICLE_RECORD = {"name": String(), "toml": String()}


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
    # surge: the PI's anti-windup ("none": eq. (5), the paper's) and back-calculation's
    # tracking time (None: K_p / K_i)
    antiwindup: str = "none"
    tracking_time: float | None = None
    # heading, diving: the lag-aware design (the vehicle's thruster lag as a state of the
    # eigenvalue design) and the switching term bounded by the thrust
    lag_aware: bool = False
    bound_switching: bool = False
    settings: Settings = Settings()
    vehicle: Vehicle = dataclasses.field(default_factory=default_vehicle)
    refine: RefineSpec | None = None
    table2: dict | None = None
    description: str = ""
    # every candidate evaluated over a scenario set; None: the nominal vehicle only
    robust: RobustSpec | None = None
    # stop a candidate once its running error passes the prune-th best finished error (of
    # its level); None: every candidate runs to the end (the paper's way)
    prune: int | None = None

    def __post_init__(self):
        self.validate()

    # -- validation ------------------------------------------------------------
    @functools.cached_property
    def names(self) -> tuple[str, ...]:
        # once per configuration: every stored trial a study reads names its parameters
        return param_names(self.subsystem, self.vehicle, self.design_lag)

    @property
    def design_lag(self) -> float:
        """The thrust lag (s) the sliding-mode design models: the vehicle's with
        ``lag_aware``, else 0 (the paper's design)."""
        th = self.vehicle.thrusters
        return th.lag if self.lag_aware and th is not None else 0.0

    def validate(self) -> None:
        """Check every field (:data:`SECTIONS`) and the conditions between fields.

        Raises
        ------
        ValidationError
            The first bad field, named as in a study file (``grid.accuracy``).
        """
        check("subsystem", self.subsystem, TOP_FIELDS["subsystem"])
        for name, value, spec in (
            ("grid", self.grid, InstanceOf(GridSpec)),
            ("reference", self.reference, InstanceOf(ReferenceSpec)),
            ("engine", self.settings, InstanceOf(Settings)),
            ("vehicle", self.vehicle, InstanceOf(Vehicle)),
            ("refine", self.refine, [None, InstanceOf(RefineSpec)]),
            ("robust", self.robust, [None, InstanceOf(RobustSpec)]),
            ("table2", self.table2, TOP_FIELDS["table2"]),
            ("description", self.description, TOP_FIELDS["description"]),
            ("objective.error", self.error, OBJECTIVE_FIELDS["error"]),
            ("objective.prune", self.prune, OBJECTIVE_FIELDS["prune"]),
            ("controller.eta", self.eta, CONTROLLER_FIELDS["eta"]),
            ("controller.phi", self.phi, CONTROLLER_FIELDS["phi"]),
            ("controller.antiwindup", self.antiwindup, CONTROLLER_FIELDS["antiwindup"]),
            ("controller.tracking_time", self.tracking_time, CONTROLLER_FIELDS["tracking_time"]),
            ("controller.lag_aware", self.lag_aware, CONTROLLER_FIELDS["lag_aware"]),
            (
                "controller.bound_switching",
                self.bound_switching,
                CONTROLLER_FIELDS["bound_switching"],
            ),
        ):
            check(name, value, spec)
        for section, part in (
            ("grid", self.grid),
            ("reference", self.reference),
            ("engine", self.settings),
            ("refine", self.refine),
        ):
            if part is not None:
                for name, spec in SECTIONS[section].items():
                    check(f"{section}.{name}", getattr(part, name), spec)
        for kind in ("params", "search"):
            for name, triple in getattr(self.grid, kind).items():
                check(f"grid.{kind}.{name}", triple, TRIPLE)
        if self.table2 is not None:
            check_fields(self.table2, TABLE2_FIELDS, prefix="table2.", required=REQUIRED["table2"])
        self._check_relations()

    def _check_relations(self) -> None:
        """The conditions between fields, each refused naming the field that breaks it."""
        sub, g, names = self.subsystem, self.grid, self.names
        if sub != "surge" and self.antiwindup != "none":
            raise invalid(
                "controller.antiwindup",
                self.antiwindup,
                "'none' for a sliding-mode loop (the anti-windup is the surge PI's)",
            )
        for name in ("lag_aware", "bound_switching"):
            if sub == "surge" and getattr(self, name):
                raise invalid(
                    f"controller.{name}",
                    True,
                    "false for surge (an option of the sliding mode; the PI has an anti-windup "
                    "instead)",
                )
        th = self.vehicle.thrusters
        if self.lag_aware and (th is None or th.lag <= 0):
            raise invalid(
                "controller.lag_aware",
                True,
                f"a vehicle with a thrust lag to design on (vehicle {self.vehicle.name!r} has "
                + ("ideal thrusters" if th is None else "thruster_model.lag = 0")
                + ": give it real thrusters, a [thruster_model] with a lag in its file or "
                "--thrusters t200 on the command line)",
            )
        if self.bound_switching and (th is None or not th.limits):
            raise invalid(
                "controller.bound_switching",
                True,
                f"a vehicle with thrust limits to bound by (vehicle {self.vehicle.name!r} has "
                + ("ideal thrusters" if th is None else "its limits off")
                + ")",
            )
        if self.tracking_time is not None and not self.antiwindup.startswith("back-"):
            raise invalid(
                "controller.tracking_time",
                self.tracking_time,
                "a back-calculation anti-windup to apply to (controller.antiwindup)",
            )
        if sub == "surge" and g.constraint == "zero":
            raise invalid(
                "grid.constraint",
                g.constraint,
                "none for surge (the PI design has no eigenvalue constraint)",
            )
        for name, triple in g.params.items():
            if name not in names:
                lagged = not self.lag_aware and name in LAG_AWARE_NAMES.get(sub, ())
                raise invalid(
                    f"grid.params.{name}",
                    triple,
                    f"one of {', '.join(names)} ("
                    + (
                        f"{name} is the lag-aware design's: controller.lag_aware, --controller "
                        "lag-aware"
                        if lagged
                        else f"unknown parameter of {sub}; extra searched parameters go in "
                        "grid.search"
                    )
                    + ")",
                )
        allowed = SEARCHABLE["surge" if sub == "surge" else "smc"]
        for name, triple in g.search.items():
            if name not in allowed:
                raise invalid(
                    f"grid.search.{name}",
                    triple,
                    f"one of {', '.join(allowed)} (unknown searched parameter of {sub}; design "
                    f"parameters {', '.join(names)} go in grid.params)",
                )
        if "tracking_time" in g.search and not self.antiwindup.startswith("back-"):
            raise invalid(
                "grid.search.tracking_time",
                g.search["tracking_time"],
                "a back-calculation anti-windup to apply to (controller.antiwindup, --antiwindup)",
            )
        if "tracking_time" in g.search and min(g.search["tracking_time"][:2]) <= 0:
            raise invalid(
                "grid.search.tracking_time",
                g.search["tracking_time"],
                "tracking times > 0 (s): START and STOP both positive",
            )
        for name, spec in (
            ("eta", CONTROLLER_FIELDS["eta"]),
            ("phi", CONTROLLER_FIELDS["phi"]),
            ("omega_o", SECTIONS["reference"]["omega_o"]),
        ):
            # the ends bound every value between: one checked here names the field, where the
            # design of a candidate would name only the parameter, at some value of the axis
            for end in g.search.get(name, ())[:2]:
                try:
                    check(name, end, spec)
                except ValidationError as exc:
                    raise invalid(
                        f"grid.search.{name}",
                        list(g.search[name]),
                        f"START and STOP that {name} takes ({getattr(exc, 'expected', exc)})",
                    ) from None
        if "tracking_time" in g.search and self.tracking_time is not None:
            raise invalid(
                "controller.tracking_time",
                self.tracking_time,
                "nothing when grid.search.tracking_time searches it",
            )
        if "omega_o" in g.search and not self.reference.smooth:
            raise invalid(
                "grid.search.omega_o",
                g.search["omega_o"],
                "reference.smooth = true (--smooth): omega_o belongs to the smoothing filter, "
                "which is off",
            )
        if g.params and g.enumerate != "product":
            raise invalid(
                "grid.enumerate",
                g.enumerate,
                f"product with per-parameter grids ({', '.join(g.params)})",
            )
        self.space()  # every range with its accuracy, and the constraint (nothing is enumerated)
        rf = self.refine
        if rf is not None:
            if g.params:
                raise invalid(
                    "refine.coarse",
                    rf.coarse,
                    "no refinement with per-parameter grids (refinement works on one shared "
                    "accuracy and range)",
                )
            if rf.coarse < g.accuracy * (1 - 1e-12):
                raise invalid(
                    "refine.coarse",
                    rf.coarse,
                    f"a step >= the accuracy {g.accuracy:g} (a refinement starts from a coarse "
                    "complete grid and ends at the accuracy), or no refinement (--no-refine: "
                    "the complete grid at that accuracy)",
                )
            if rf.coarse > g.accuracy:
                Axis(g.range[0], g.range[1], rf.coarse, "grid.range", step_where="refine.coarse")
                refine_steps(rf.coarse, g.accuracy, rf.factor)
        if self.prune is not None:
            if self.robust is not None and self.robust.statistic == "percentile":
                raise invalid(
                    "objective.prune",
                    self.prune,
                    "no pruning with robust.statistic = percentile: a partial sum bounds one "
                    "scenario's error from below, not a percentile over the scenarios (use the "
                    "mean or the worst case, or no pruning)",
                )
            if self.refining and self.prune < self.refine.keep:
                raise invalid(
                    "objective.prune",
                    self.prune,
                    f">= refine.keep ({self.refine.keep}) with refinement: each level is "
                    f"re-centred on its best {self.refine.keep}, which pruning must not change",
                )
        if self.table2 is not None and len(self.table2["params"]) != len(names):
            raise invalid(
                "table2.params",
                self.table2["params"],
                f"{len(names)} numbers ({', '.join(names)})",
            )

    def axes(self, accuracy: float | None = None) -> list[Axis]:
        """One axis per design parameter (shared range or per-parameter grid)."""
        g = self.grid
        acc = g.accuracy if accuracy is None else accuracy
        step = "grid.accuracy" if accuracy is None else "accuracy"
        shared = Axis(g.range[0], g.range[1], acc, "grid.range", step_where=step)
        out = []
        for name in self.names:
            if name in g.params:
                lo, hi, st = g.params[name]
                out.append(Axis(lo, hi, st, f"grid.params.{name}", single=True))
            else:
                out.append(shared)
        return out

    def extra_axes(self) -> list[tuple[str, Axis]]:
        return [
            (name, Axis(*self.grid.search[name], f"grid.search.{name}", single=True))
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
        return (
            {
                "subsystem": self.subsystem,
                "description": self.description,
                "grid": self.grid.to_dict(),
                "refine": None if self.refine is None else self.refine.to_dict(),
                "reference": self.reference.to_dict(),
                # prune only when set: the identity of a study without it stays as it was
                "objective": {"error": self.error}
                | ({} if self.prune is None else {"prune": self.prune}),
                "controller": (
                    {"eta": self.eta, "phi": self.phi}
                    # the new options only when set: the paper's studies keep their identity
                    | ({"lag_aware": True} if self.lag_aware else {})
                    | ({"bound_switching": True} if self.bound_switching else {})
                )
                if self.subsystem != "surge"
                # an anti-windup only when set: the paper's surge studies keep their identity
                else (
                    {}
                    if self.antiwindup == "none"
                    else {"antiwindup": self.antiwindup, "tracking_time": self.tracking_time}
                ),
                "engine": self.settings.as_dict(),
                "vehicle": {"name": self.vehicle.name, "toml": self.vehicle.to_toml()},
                "allocation": allocation_matrix(self.vehicle)[
                    :, FORCE_AXIS[self.subsystem]
                ].tolist(),
                "table2": self.table2,
                "auvtune_version": __version__,
            }
            | self._robust_dict()
            | self._names_dict()
        )

    def _names_dict(self) -> dict:
        """The design parameters, only where the vehicle makes them fewer than the paper's
        (identities of the paper's designs are unchanged)."""
        if self.names == PARAM_NAMES[self.subsystem]:
            return {}
        return {"params": list(self.names)}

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
        """Build from the TOML/JSON structure (a study file or a database record).

        Every table is checked against its declaration (:data:`TOP_FIELDS`,
        :data:`SECTIONS`); a refusal names ``source``. A vehicle or scenario
        file named in it is relative to ``base`` (the study file's folder).
        """
        with sourced(source):
            top = check_fields(d, TOP_FIELDS, required=("subsystem", "grid"))
            sub = top["subsystem"]
            given = {name: top[name] for name in SECTIONS if top.get(name) is not None}
            sec = {
                name: check_fields(
                    table, SECTIONS[name], prefix=f"{name}.", required=REQUIRED.get(name, ())
                )
                for name, table in given.items()
            }
            ctl_given = sec.get("controller") or {}
            for key in SMC_ONLY if sub == "surge" else PI_ONLY:
                if key in ctl_given:
                    raise invalid(
                        f"controller.{key}",
                        given["controller"][key],
                        (
                            "nothing for surge (the PI design has no eta or phi)"
                            if key in ("eta", "phi")
                            else "nothing for surge (an option of the sliding mode; the PI "
                            "has an anti-windup instead)"
                        )
                        if sub == "surge"
                        else "nothing for a sliding-mode loop (the anti-windup is the surge PI's)",
                    )
            gd = sec["grid"]
            grid = GridSpec(
                accuracy=gd["accuracy"],
                range=gd["range"],
                enumerate=gd.get("enumerate", "product" if sub == "surge" else "combinations"),
                constraint=gd.get("constraint", "none" if sub == "surge" else "zero"),
                params=_triples("grid.params", gd.get("params", {})),
                search=_triples("grid.search", gd.get("search", {})),
            )
            # the other tables are recorded as written (the grid's numbers always were floats)
            kw = {
                name: {k: _as_written(given[name][k], v) for k, v in sec[name].items()}
                for name in ("refine", "reference", "controller", "engine")
                if name in sec
            }
            ctl = kw.get("controller", {})
            rb = top.get("robust")
            robust = None
            if rb is not None:  # a record also holds the scenarios it drew
                rb = {k: v for k, v in rb.items() if k != "scenario_table"}
                robust = RobustSpec.from_dict(rb, source=source, base=base)
            return cls(
                robust=robust,
                subsystem=sub,
                grid=grid,
                reference=ReferenceSpec(**kw.get("reference", {})),
                error=sec.get("objective", {}).get("error", "sum"),
                prune=sec.get("objective", {}).get("prune"),
                eta=ctl.get("eta", DEFAULT_ETA),
                phi=ctl.get("phi", DEFAULT_PHI),
                antiwindup=ctl.get("antiwindup", "none"),
                tracking_time=ctl.get("tracking_time"),
                lag_aware=ctl.get("lag_aware", False),
                bound_switching=ctl.get("bound_switching", False),
                settings=Settings(**kw.get("engine", {})),
                vehicle=_vehicle(top.get("vehicle"), source, base),
                refine=RefineSpec(**kw["refine"]) if "refine" in kw else None,
                table2=top.get("table2"),
                description=top.get("description", ""),
            )

    def replace(self, **kw) -> StudyConfig:
        """A validated copy with some fields changed.

        Dataclass fields, or the shortcuts of :func:`default_config`.
        """
        return _override(self, **kw)


def _triples(where: str, table: dict) -> dict:
    """``name -> (start, stop, step)`` of a ``grid.params`` or ``grid.search`` table."""
    return {k: check(f"{where}.{k}", v, TRIPLE) for k, v in table.items()}


def _as_written(value, checked):
    """``checked`` (``value`` as its constraint coerced it), with numbers written as ints kept.

    A study's identity hashes the JSON of its configuration, where ``1`` and
    ``1.0`` differ: what is recorded as written stays as written, so checking
    it does not change the identity of a stored study.
    """
    if isinstance(checked, tuple) and isinstance(value, (list, tuple)):
        return tuple(_as_written(v, c) for v, c in zip(value, checked))
    return value if type(value) is int and isinstance(checked, float) else checked


def _vehicle(value, source: str, base: Path | None) -> Vehicle:
    """The ``vehicle`` of a study: the paper's (absent), a file, or a record's TOML text."""
    if value is None:
        return default_vehicle()
    if isinstance(value, str):
        return load_vehicle(resolve_path(value, base))
    rec = check_fields(value, VEHICLE_RECORD, prefix="vehicle.", required=("toml",))
    try:
        data = tomllib.loads(rec["toml"])
    except tomllib.TOMLDecodeError as exc:
        raise invalid("vehicle.toml", rec["toml"], f"the text of a vehicle file ({exc})") from None
    return vehicle_from_dict(data, source=f"{source}: vehicle")


def load_config(path: str | Path) -> StudyConfig:
    """Load and validate a TOML study file (format: ``src/auvtune/data/studies/*.toml``)."""
    p = Path(path)
    data = read_toml(p, "study file")
    return StudyConfig.from_dict(data, source=str(p), base=p.parent)


def default_config(subsystem: str, **overrides) -> StudyConfig:
    """Table 2's row for ``subsystem`` (``data/studies/<subsystem>.toml``), with overrides.

    Overrides (:data:`OVERRIDES`): any :class:`StudyConfig` field, or the
    shortcuts ``accuracy``, ``range``, ``enumerate``, ``constraint``,
    ``params``, ``search``, ``signal``, ``smooth``, ``omega_o``, ``zeta_o``,
    ``duration``, ``dt``, ``substeps``, ``method``, ``bound``, ``epsilon``,
    ``desired``, ``refine`` (a coarse accuracy, a :class:`RefineSpec` or
    ``None``/``False`` to switch it off), ``keep``, ``verify``, ``factor``,
    ``halfwidth``, ``moves``. ``None`` leaves a setting as it is (except
    ``refine``). A refusal names the keyword as the command-line option
    (``--accuracy = 0.0: expected ...``).

    Examples
    --------
    >>> cfg = default_config("heading", error="integral", smooth=False)
    >>> cfg.grid.accuracy, cfg.grid.range
    (1.0, (0.0, -40.0))
    """
    check("subsystem", subsystem, TOP_FIELDS["subsystem"])
    name = f"studies/{subsystem}.toml"
    cfg = StudyConfig.from_dict(packaged_toml(name), source=name)
    return _override(cfg, **overrides) if overrides else cfg


#: The study field each shortcut keyword of :func:`default_config` sets (its constraint is
#: that field's in :data:`SECTIONS`).
SHORTCUTS = {
    "accuracy": "grid.accuracy",
    "range": "grid.range",
    "enumerate": "grid.enumerate",
    "constraint": "grid.constraint",
    "params": "grid.params",
    "search": "grid.search",
    "signal": "reference.signal",
    "smooth": "reference.smooth",
    "omega_o": "reference.omega_o",
    "zeta_o": "reference.zeta_o",
    "duration": "reference.duration",
    "dt": "engine.dt",
    "substeps": "engine.substeps",
    "method": "engine.method",
    "bound": "engine.bound",
    "epsilon": "engine.epsilon",
    "desired": "engine.desired",
    "keep": "refine.keep",
    "verify": "refine.verify",
    "factor": "refine.factor",
    "halfwidth": "refine.halfwidth",
    "moves": "refine.moves",
    "error": "objective.error",
    "prune": "objective.prune",
    "eta": "controller.eta",
    "phi": "controller.phi",
    "antiwindup": "controller.antiwindup",
    "tracking_time": "controller.tracking_time",
    "lag_aware": "controller.lag_aware",
    "bound_switching": "controller.bound_switching",
}
#: Keywords of :func:`default_config` and :meth:`StudyConfig.replace` -> constraint.
OVERRIDES = {
    **{k: SECTIONS[f.split(".")[0]][f.split(".")[1]] for k, f in SHORTCUTS.items()},
    "refine": [None, Options(False), InstanceOf(RefineSpec), STEP],
    "vehicle": [InstanceOf(Vehicle), PathLike(desc="a vehicle file path")],
    "subsystem": TOP_FIELDS["subsystem"],
    "grid": InstanceOf(GridSpec),
    "reference": InstanceOf(ReferenceSpec),
    "settings": InstanceOf(Settings),
    "robust": [None, InstanceOf(RobustSpec)],
    "table2": TOP_FIELDS["table2"],
    "description": TOP_FIELDS["description"],
}
# the keywords named as command-line options in refusals (the others are objects), and the
# study field each sets
_OPTIONS = {**SHORTCUTS, "refine": "refine.coarse", "vehicle": "vehicle"}
# keywords recorded as floats, as they always were (the others as written)
_AS_FLOAT = ("accuracy", "refine")


def _option(keyword: str) -> str:
    """How a refusal names a keyword: ``--omega-o`` for a shortcut, else the keyword."""
    return f"--{keyword.replace('_', '-')}" if keyword in _OPTIONS else keyword


def _override(cfg: StudyConfig, **kw) -> StudyConfig:
    # None leaves a setting as it is, except refine=None, which switches the refinement off
    kw = {k: v for k, v in kw.items() if v is not None or k == "refine"}
    for k, v in kw.items():
        if k not in OVERRIDES:
            raise invalid(k, v, "one of the known keywords " + ", ".join(OVERRIDES))
        checked = check(_option(k), v, OVERRIDES[k])
        kw[k] = checked if k in _AS_FLOAT else _as_written(v, checked)
    for k in ("params", "search"):
        if k in kw:
            kw[k] = {
                name: _as_written(t, check(f"--grid {name}", t, TRIPLE))
                for name, t in kw[k].items()
            }
    # a refusal of what the keywords changed names them as the caller wrote them
    names = {_OPTIONS[k]: _option(k) for k in kw if k in _OPTIONS}
    g = cfg.grid
    grid_kw = {k: kw.pop(k) for k in ("accuracy", "range", "enumerate", "constraint") if k in kw}
    if kw.get("params") and "enumerate" not in grid_kw:
        grid_kw["enumerate"] = "product"
    for k in ("params", "search"):
        if k in kw:
            grid_kw[k] = {**getattr(g, k), **kw.pop(k)}
    new = {}
    if grid_kw:
        new["grid"] = dataclasses.replace(g, **grid_kw)
    ref_kw = {
        k: kw.pop(k) for k in ("signal", "smooth", "omega_o", "zeta_o", "duration") if k in kw
    }
    if ref_kw:
        new["reference"] = dataclasses.replace(cfg.reference, **ref_kw)
    set_kw = {
        k: kw.pop(k)
        for k in ("dt", "substeps", "method", "bound", "epsilon", "desired")
        if k in kw
    }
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
            refine = dataclasses.replace(refine, coarse=r) if refine else RefineSpec(coarse=r)
    for k in ("keep", "verify", "factor", "halfwidth", "moves"):
        if k in kw:
            if refine is None:
                raise invalid(_option(k), kw[k], "a refinement to apply to (--refine COARSE)")
            refine = dataclasses.replace(refine, **{k: kw.pop(k)})
    new["refine"] = refine
    if "vehicle" in kw and not isinstance(kw["vehicle"], Vehicle):
        kw["vehicle"] = load_vehicle(kw["vehicle"])
    new.update(kw)
    t2 = cfg.table2
    if t2 and ("vehicle" in kw or kw.get("lag_aware")):
        v = kw.get("vehicle", cfg.vehicle)
        lag = v.thrusters.lag if kw.get("lag_aware") and v.thrusters is not None else 0.0
        if len(t2["params"]) != len(param_names(cfg.subsystem, v, lag)):
            new["table2"] = None  # the paper's optimum has another count than this design
    try:
        out = dataclasses.replace(cfg, **new)
    except ValidationError as exc:
        raise _renamed(exc, names) from None
    # Table 2's figures belong only to Table 2's reference and range
    if out.table2 and (
        out.reference.signal != "schedule"
        or out.reference.duration not in (None, 30.0)
        or tuple(out.grid.range) != tuple(out.table2.get("range", out.grid.range))
    ):
        out = dataclasses.replace(out, table2=None)
    return out


def _renamed(exc: ValidationError, names: dict[str, str]) -> ValidationError:
    """``exc`` naming its field as the keyword that set it (``grid.params.x``: ``--grid x``)."""
    field = exc.field
    if type(exc) is not ValidationError or field is None:
        return exc
    shown = names.get(field)
    for table in ("grid.params", "grid.search"):
        if shown is None and table in names and field.startswith(f"{table}."):
            shown = f"--grid {field[len(table) + 1 :]}"
    return exc if shown is None else invalid(shown, exc.value, exc.expected, source=exc.source)
