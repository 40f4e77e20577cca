"""Vehicle description: hydrodynamic parameters and thruster geometry.

A vehicle is data: one TOML file per vehicle, validated on load. The paper's
BlueROV prototype (Table 1 final estimates, eq. 9 geometry, mass assumption of
docs/model.md) ships as :func:`default_vehicle`; a 6-thruster BlueROV2 and an
8-thruster BlueROV2 Heavy ship beside it (:data:`PACKAGED`).

The thrusters are given in one of two forms: eq. (9)'s five thrusters by their
lever arms (the ``[thrusters]`` table, the paper's layout), or any number of
thrusters by position and direction (``[[thruster]]`` tables), from which the
configuration matrix of eq. (9) is built column by column as ``[d; r x d]``
(:func:`auvtune.dynamics.thruster_matrix`).

Symbols follow Fossen (2021) and the paper. The roll damping derivative is
``roll.K_p``; the PI controller's proportional gain is called
``proportional_gain`` everywhere, so the two never share a name.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from .files import packaged_toml, read_toml
from .thrusters import MAX_THRUSTERS, Mixer, ThrusterModel, mixer_from_dict, model_from_dict
from .validation import (
    MAX_MAGNITUDE,
    Array,
    InstanceOf,
    ListOf,
    Options,
    Real,
    String,
    Table,
    check,
    check_fields,
    invalid,
)

_COEFFICIENT = Real()
_INERTIA = Real(lo=0.0, unit="kg m^2")
_LEVER_ARM = Real(lo=0.0, closed="neither", unit="m")
#: Constant generalised forces (N, N m) added to eqs. (2)-(4): ``Z_0`` is the net weight in
#: water (W - B, positive down, NED), ``K_0`` and ``M_0`` trim moments, ``X_0``, ``Y_0``,
#: ``N_0`` biases (a tether, a thruster's offset). 0 in the paper's model.
OFFSETS = ("X_0", "Y_0", "Z_0", "K_0", "M_0", "N_0")
# Section -> field -> constraint, in file order. The single source of truth for
# loading, validation, printing and writing.
FIELDS: dict[str, dict[str, Real]] = {
    "rigid_body": {
        "m": Real(lo=0.0, closed="neither", unit="kg"),
        "g": Real(lo=0.0, closed="neither", unit="m/s^2"),
        "I_x": _INERTIA,
        "I_y": _INERTIA,
        "I_z": _INERTIA,
        "z_b": _COEFFICIENT,
    },
    "surge": dict.fromkeys(("X_u", "X_udot", "X_uu"), _COEFFICIENT),
    "sway": dict.fromkeys(("Y_v", "Y_vdot", "Y_r", "Y_vv"), _COEFFICIENT),
    "heave": dict.fromkeys(("Z_w", "Z_wdot", "Z_q", "Z_ww"), _COEFFICIENT),
    "roll": dict.fromkeys(("K_p", "K_pdot", "K_pp"), _COEFFICIENT),
    "pitch": dict.fromkeys(("M_q", "M_qdot", "M_w", "M_qq"), _COEFFICIENT),
    "yaw": dict.fromkeys(("N_r", "N_rdot", "N_v", "N_rr"), _COEFFICIENT),
    "thrusters": dict.fromkeys(
        ("l_y1", "l_y2", "l_y3", "l_y4", "l_x1", "l_x2", "l_x5"), _LEVER_ARM
    ),
    # constant generalised forces in the body frame: net buoyancy W - B in Z, trim moments
    "offsets": dict.fromkeys(OFFSETS, _COEFFICIENT),
}
#: Section -> ordered field names.
SCHEMA: dict[str, tuple[str, ...]] = {sec: tuple(fields) for sec, fields in FIELDS.items()}
# Fields that default to 0 when absent (quadratic damping is not in Table 1).
OPTIONAL_ZERO = {"X_uu", "Y_vv", "Z_ww", "K_pp", "M_qq", "N_rr", *OFFSETS}
# Optional table of real thrusters: limits, lag, saturating allocation.
# Absent: the paper's ideal thrusters. Validated by auvtune.thrusters.model_from_dict.
THRUSTER_MODEL = "thruster_model"
#: The top level of a vehicle file: the sections and the documentation.
TOP_LEVEL = {
    **dict.fromkeys(FIELDS, Table()),
    THRUSTER_MODEL: Table(),
    "name": String(),
    "description": String(),
    "assumptions": Table(),
    "provenance": Table(),
    "thruster": ListOf(Table(), nonempty=True, desc="a list of [[thruster]] tables"),
    "mixer": Table(),
}
# Trajectory columns a thruster's name must not shadow.
_RESERVED = {
    *("x_n", "y_n", "z_n", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r"),
    *("X", "Y", "Z", "K", "M", "N", "t", "desired", "actual", "thrusters"),
}
#: Largest thruster offset from the centre of gravity (m): a small vehicle's frame.
MAX_OFFSET = 100.0
#: One ``[[thruster]]`` table: position and direction in the body frame (x forward,
#: y starboard, z down, from the centre of gravity) and an optional name.
THRUSTER_FIELDS = {
    "name": String(),
    "position": Array((3,), lo=-MAX_OFFSET, hi=MAX_OFFSET, unit="m"),
    "direction": Array((3,), lo=-1e3, hi=1e3),
}
_THRUSTERS = [None, InstanceOf(ThrusterModel)]
#: A vehicle's number: the dynamics multiply and divide a few of them (W = m g,
#: W z_b / (I_y - M_qdot), the pseudo-inverse of eq. 9's matrix), which must stay finite and
#: well-conditioned in float64.
_MAGNITUDE = Real(
    lo=-MAX_MAGNITUDE,
    hi=MAX_MAGNITUDE,
    desc=f"a finite number of magnitude <= {MAX_MAGNITUDE:g} (the dynamics' products overflow)",
)
# Below this an effective mass/inertia is treated as zero (division by it).
_EFFECTIVE_MIN = 1e-9


@dataclasses.dataclass(frozen=True)
class Thruster:
    """One thruster of the geometry form: where it is and which way it pushes.

    Attributes
    ----------
    name : str
    position : tuple of 3 floats
        ``r`` (m) from the centre of gravity, body frame (x forward, y starboard, z down).
    direction : tuple of 3 floats
        ``d``, the unit vector of the force of a positive thrust (normalised on load).
    """

    name: str
    position: tuple
    direction: tuple

    def column(self) -> tuple:
        """Eq. (9)'s column of this thruster: ``[d; r x d]`` (force, then moment about the CG)."""
        (rx, ry, rz), (dx, dy, dz) = self.position, self.direction
        return (dx, dy, dz, ry * dz - rz * dy, rz * dx - rx * dz, rx * dy - ry * dx)


def _thruster_names(geometry) -> tuple[str, ...]:
    """The thrusters' names: ``f1``..``f5`` for eq. (9)'s layout (``geometry`` None)."""
    if geometry is None:
        return tuple(f"f{j + 1}" for j in range(5))
    return tuple(t.name for t in geometry)


_GEOMETRY = [None, ListOf(InstanceOf(Thruster), nonempty=True)]
_UNIT = Array((3,), lo=-1.0, hi=1.0, desc="a unit vector of 3 numbers")


def _thruster_from_dict(d: dict, i: int, source: str) -> Thruster:
    field = f"thruster[{i}]"
    if not isinstance(d, dict):
        raise invalid(field, d, "a [[thruster]] table", source=source)
    kw = check_fields(
        d, THRUSTER_FIELDS, source=source, prefix=f"{field}.", required=("position", "direction")
    )
    norm = float(sum(x * x for x in kw["direction"]) ** 0.5)
    if not norm > 1e-6:
        raise invalid(
            f"{field}.direction",
            [float(x) for x in kw["direction"]],
            "a non-zero direction vector (it is normalised)",
            source=source,
        )
    # a vector already of unit length to rounding is kept as written: normalising it again
    # would move it by an ulp, and a saved file would not load back to the same vehicle
    scale = 1.0 if abs(norm - 1.0) <= 1e-15 else norm
    return Thruster(
        name=str(kw.get("name", f"f{i + 1}")),
        position=tuple(float(x) for x in kw["position"]),
        direction=tuple(float(x) / scale for x in kw["direction"]),
    )


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """Parameters of a small AUV in the form of the paper's eqs. (1)-(4), (9).

    Attributes are the TOML fields (flattened, e.g. ``X_udot``); ``name``,
    ``description``, ``assumptions`` and ``provenance`` carry documentation.
    """

    m: float
    g: float
    I_x: float
    I_y: float
    I_z: float
    z_b: float
    X_u: float
    X_udot: float
    X_uu: float
    Y_v: float
    Y_vdot: float
    Y_r: float
    Y_vv: float
    Z_w: float
    Z_wdot: float
    Z_q: float
    Z_ww: float
    K_p: float
    K_pdot: float
    K_pp: float
    M_q: float
    M_qdot: float
    M_w: float
    M_qq: float
    N_r: float
    N_rdot: float
    N_v: float
    N_rr: float
    l_y1: float | None
    l_y2: float | None
    l_y3: float | None
    l_y4: float | None
    l_x1: float | None
    l_x2: float | None
    l_x5: float | None
    X_0: float = 0.0
    Y_0: float = 0.0
    Z_0: float = 0.0
    K_0: float = 0.0
    M_0: float = 0.0
    N_0: float = 0.0
    name: str = "vehicle"
    description: str = ""
    assumptions: dict = dataclasses.field(default_factory=dict)
    provenance: dict = dataclasses.field(default_factory=dict)
    source: str = "<memory>"
    #: Real thrusters (the ``[thruster_model]`` table, read once); ``None``: the paper's ideal.
    thrusters: ThrusterModel | None = None
    #: The thrusters by position and direction (``[[thruster]]``); ``None``: eq. (9)'s five
    #: thrusters by the lever arms of ``[thrusters]``.
    geometry: tuple[Thruster, ...] | None = None
    #: How the vehicle's autopilot turns normalised commands into thruster PWM (``[mixer]``):
    #: logs of joystick-style commands are inputs through it; ``None``: no mixer given.
    mixer: Mixer | None = None

    @property
    def n_thrusters(self) -> int:
        """How many thrusters: 5 in eq. (9)'s layout, else the ``[[thruster]]`` tables'."""
        return 5 if self.geometry is None else len(self.geometry)

    @property
    def thruster_names(self) -> tuple[str, ...]:
        """``f1``..``f5`` in eq. (9)'s layout, else the names of the ``[[thruster]]`` tables."""
        return _thruster_names(self.geometry)

    # -- derived quantities (eqs. 2-4 denominators) -------------------------
    @property
    def W(self) -> float:
        """Weight W = m g (N)."""
        return self.m * self.g

    @property
    def effective(self) -> dict[str, float]:
        """Effective masses and inertias, the denominators of eqs. (2)-(4)."""
        return {
            "m - X_udot": self.m - self.X_udot,
            "m - Y_vdot": self.m - self.Y_vdot,
            "m - Z_wdot": self.m - self.Z_wdot,
            "I_x - K_pdot": self.I_x - self.K_pdot,
            "I_y - M_qdot": self.I_y - self.M_qdot,
            "I_z - N_rdot": self.I_z - self.N_rdot,
        }

    def replace(self, **changes) -> Vehicle:
        """Return a validated copy with some parameters changed."""
        new = dataclasses.replace(self, **changes)
        new.validate()
        return new

    def with_thrusters(self, model: ThrusterModel | None) -> Vehicle:
        """A validated copy with real thrusters (a ThrusterModel); ``None``: ideal thrusters."""
        return self.replace(thrusters=model)

    def sections(self) -> dict[str, tuple[str, ...]]:
        """The numeric sections of this vehicle's file: :data:`SCHEMA`, without the
        ``[thrusters]`` lever arms when the geometry form gives the thrusters, and without
        ``[offsets]`` when they are all 0."""
        drop = {"thrusters"} if self.geometry is not None else set()
        if not any(getattr(self, f) for f in OFFSETS):
            drop.add("offsets")  # the paper's model: none, and its files do not list them
        return {k: v for k, v in SCHEMA.items() if k not in drop}

    def parameters(self) -> dict[str, float]:
        """All numeric parameters as a flat dict, in schema order."""
        return {f: getattr(self, f) for sec in self.sections().values() for f in sec}

    # -- validation -----------------------------------------------------------
    def validate(self) -> None:
        """Check every field against :data:`FIELDS`, and its magnitude against
        :data:`MAX_MAGNITUDE`.

        Raises
        ------
        ValidationError
            The first bad field, named with the vehicle's source.
        """
        for section in FIELDS:
            if section == "thrusters" and self.geometry is not None:
                continue  # the geometry form gives the thrusters
            for f, spec in FIELDS[section].items():
                value = check(f"{section}.{f}", getattr(self, f), spec, source=self.source)
                check(f"{section}.{f}", value, _MAGNITUDE, source=self.source)
        check(THRUSTER_MODEL, self.thrusters, _THRUSTERS, source=self.source)
        check("geometry", self.geometry, _GEOMETRY, source=self.source)
        for i, t in enumerate(self.geometry or ()):
            for name, spec in (("position", THRUSTER_FIELDS["position"]), ("direction", _UNIT)):
                check(f"thruster[{i}].{name}", getattr(t, name), spec, source=self.source)
            if abs(float(np.linalg.norm(t.direction)) - 1.0) > 1e-9:
                raise invalid(
                    f"thruster[{i}].direction", list(t.direction), _UNIT.desc, source=self.source
                )
        if self.geometry is not None and not 1 <= len(self.geometry) <= MAX_THRUSTERS:
            raise invalid(
                "thruster",
                f"{len(self.geometry)} tables",
                f"1 to {MAX_THRUSTERS} [[thruster]] tables",
                source=self.source,
            )
        if self.thrusters is not None:
            self.thrusters.limits_for(self.n_thrusters, source=self.source)
        check("mixer", self.mixer, [None, InstanceOf(Mixer)], source=self.source)
        if self.mixer is not None and len(self.mixer.matrix) != self.n_thrusters:
            raise invalid(
                "mixer.matrix",
                f"{len(self.mixer.matrix)} rows",
                f"one row per thruster ({self.n_thrusters})",
                source=self.source,
            )
        _check_controllable(self)
        for label, value in self.effective.items():
            if abs(value) < _EFFECTIVE_MIN:
                raise invalid(
                    f"effective {label}",
                    value,
                    "a non-zero effective mass/inertia (it divides eqs. 2-4)",
                    source=self.source,
                )

    # -- I/O ------------------------------------------------------------------
    def to_toml(self) -> str:
        """Serialise to the vehicle TOML format (round-trips through :func:`load_vehicle`)."""
        lines = [f"name = {_toml_str(self.name)}"]
        if self.description:
            lines.append(f"description = {_toml_str(self.description)}")
        for section, fields in self.sections().items():
            lines.append(f"\n[{section}]")
            for f in fields:
                lines.append(f"{f} = {float(getattr(self, f))!r}")
        for t in self.geometry or ():
            lines.append("\n[[thruster]]")
            lines.append(f"name = {_toml_str(t.name)}")
            lines.append(f"position = {_toml_value(list(t.position))}")
            lines.append(f"direction = {_toml_value(list(t.direction))}")
        model = {} if self.thrusters is None else self.thrusters.to_dict()
        if self.mixer is not None:
            mix = self.mixer.to_dict(self.thruster_names)
            lines.append("\n[mixer]")
            for k in ("commands", "neutral", "span", "curve"):
                lines.append(f"{k} = {_toml_value(mix[k])}")
            lines.append("[mixer.matrix]")
            for k, row in mix["matrix"].items():
                lines.append(f"{k} = {_toml_value(row)}")
        for table, data in (
            ("assumptions", self.assumptions),
            ("provenance", self.provenance),
            (THRUSTER_MODEL, model),
        ):
            if data:
                lines.append(f"\n[{table}]")
                for k, v in data.items():
                    lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml(), encoding="utf-8")


def _toml_str(s: str) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return repr(int(v))
    if isinstance(v, (float, np.floating)):  # numpy's repr (np.float64(1.5)) is not TOML
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return _toml_str(str(v))


def vehicle_from_dict(data: dict, source: str = "<dict>") -> Vehicle:
    """Build and validate a :class:`Vehicle` from the nested TOML structure (:data:`FIELDS`)."""
    top = check_fields(data, TOP_LEVEL, source=source)
    geometry = None
    if "thruster" in top:
        if "thrusters" in top:
            raise invalid(
                "thrusters",
                "a table beside [[thruster]] tables",
                "one form of the thrusters: eq. (9)'s lever arms [thrusters] or "
                "[[thruster]] tables with position and direction",
                source=source,
            )
        geometry = tuple(_thruster_from_dict(d, i, source) for i, d in enumerate(top["thruster"]))
        names = _thruster_names(geometry)
        for i, n in enumerate(names):
            if n in names[:i]:
                raise invalid(
                    f"thruster[{i}].name", n, "a name no other thruster has", source=source
                )
            if n in _RESERVED or not n.isidentifier() or n.endswith("_applied"):
                raise invalid(
                    f"thruster[{i}].name",
                    n,
                    "a name of letters, digits and _ that is not a state, force or column "
                    "name (u, psi, X, t, desired ...)",
                    source=source,
                )
    kwargs: dict[str, Any] = {}
    for section, fields in FIELDS.items():
        if section == "thrusters" and geometry is not None:
            kwargs.update(dict.fromkeys(fields))
            continue
        required = [f for f in fields if f not in OPTIONAL_ZERO]
        given = check_fields(
            top.get(section, {}), fields, source=source, prefix=f"{section}.", required=required
        )
        kwargs.update({f: given.get(f, 0.0) for f in fields})
    # a curve file named in the thruster model or the mixer is relative to the vehicle file
    base = Path(source).parent if source and not source.startswith("<") else None
    model = None
    if THRUSTER_MODEL in top:
        model = model_from_dict(top[THRUSTER_MODEL], source=source, base=base)
    mixer = None
    if "mixer" in top:
        mixer = mixer_from_dict(top["mixer"], _thruster_names(geometry), source=source, base=base)
    veh = Vehicle(
        **kwargs,
        thrusters=model,
        geometry=geometry,
        mixer=mixer,
        name=top.get("name", Path(source).stem),
        description=top.get("description", ""),
        assumptions=dict(top.get("assumptions", {})),
        provenance=dict(top.get("provenance", {})),
        source=source,
    )
    veh.validate()
    return veh


def configuration_matrix(v: Vehicle) -> np.ndarray:
    """Eq. (9)'s T (6 x n) of ``v``: :func:`auvtune.dynamics.thruster_matrix` documents it."""
    if v.geometry is not None:
        return np.array([t.column() for t in v.geometry], np.float64).T
    return np.array(
        [
            [0.0, 0.0, 1.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [-1.0, -1.0, 0.0, 0.0, -1.0],
            [v.l_y1, -v.l_y2, 0.0, 0.0, 0.0],
            [-v.l_x1, -v.l_x2, 0.0, 0.0, v.l_x5],
            [0.0, 0.0, -v.l_y3, v.l_y4, 0.0],
        ]
    )


def _check_controllable(v: Vehicle) -> None:
    """The thrusters must produce X, Z and N independently (the three controllers' forces)."""
    T = configuration_matrix(v)
    demanded = T[[0, 2, 5]]
    scale = max(float(np.abs(demanded).max()), 1e-300)
    rank = int(np.linalg.matrix_rank(demanded / scale, tol=1e-9))
    if rank < 3:
        axes = [a for a, row in zip("XZN", demanded) if not np.any(row)]
        what = (
            f"no thruster produces {', '.join(axes)}"
            if axes
            else f"X, Z and N are not independent (rank {rank} of 3)"
        )
        raise invalid(
            "thruster" if v.geometry is not None else "thrusters",
            what,
            "thrusters that produce surge force X, heave force Z and yaw moment N independently",
            source=v.source,
        )


#: The packaged vehicles by name: ``--vehicle bluerov2`` and ``vehicle init --from``.
PACKAGED = {
    "bluerov-paper": "bluerov_paper.toml",
    "bluerov2": "bluerov2.toml",
    "bluerov2-heavy": "bluerov2_heavy.toml",
}


def packaged_vehicle(name: str) -> Vehicle:
    """A packaged vehicle by name (:data:`PACKAGED`)."""
    check("vehicle", name, Options(*PACKAGED))
    f = PACKAGED[name]
    return vehicle_from_dict(packaged_toml(f), source=f)


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle TOML file; ``None`` gives the default vehicle.

    A packaged vehicle's name (:data:`PACKAGED`: ``bluerov-paper``, ``bluerov2``,
    ``bluerov2-heavy``) loads it, unless a file of that name exists.

    Raises
    ------
    ValidationError
        One line naming the file, the field, the value and what was expected.
    """
    if path is None:
        return default_vehicle()
    p = Path(path)
    if str(path) in PACKAGED and not p.exists():
        return packaged_vehicle(str(path))
    data = read_toml(p, "vehicle file")
    return vehicle_from_dict(data, source=str(p))


def default_vehicle() -> Vehicle:
    """The paper's BlueROV prototype (Table 1 final estimates, m = 10 kg assumed)."""
    return vehicle_from_dict(packaged_toml("bluerov_paper.toml"), source="bluerov_paper.toml")
