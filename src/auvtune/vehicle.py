"""Vehicle description: hydrodynamic parameters and thruster geometry.

A vehicle is data: one TOML file per vehicle, validated on load. The paper's
BlueROV prototype (Table 1 final estimates, eq. 9 geometry, mass assumption of
docs/model.md) ships as :func:`default_vehicle`.

Symbols follow Fossen (2021) and the paper. The roll damping derivative is
``roll.K_p``; the PI controller's proportional gain is called
``proportional_gain`` everywhere, so the two never share a name.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .files import packaged_toml, read_toml
from .thrusters import ThrusterModel, model_from_dict
from .validation import InstanceOf, Real, String, Table, check, check_fields, invalid

_COEFFICIENT = Real()
_INERTIA = Real(lo=0.0, unit="kg m^2")
_LEVER_ARM = Real(lo=0.0, closed="neither", unit="m")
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
}
#: Section -> ordered field names.
SCHEMA: dict[str, tuple[str, ...]] = {sec: tuple(fields) for sec, fields in FIELDS.items()}
# Fields that default to 0 when absent (quadratic damping is not in Table 1).
OPTIONAL_ZERO = {"X_uu", "Y_vv", "Z_ww", "K_pp", "M_qq", "N_rr"}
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
}
_THRUSTERS = [None, InstanceOf(ThrusterModel)]
#: Largest magnitude of a vehicle's number: the dynamics multiply and divide a few of them
#: (W = m g, W z_b / (I_y - M_qdot), the pseudo-inverse of eq. 9's matrix), which must stay
#: finite and well-conditioned in float64.
MAX_MAGNITUDE = 1e9
_MAGNITUDE = Real(
    lo=-MAX_MAGNITUDE,
    hi=MAX_MAGNITUDE,
    desc=f"a finite number of magnitude <= {MAX_MAGNITUDE:g} (the dynamics' products overflow)",
)
# Below this an effective mass/inertia is treated as zero (division by it).
_EFFECTIVE_MIN = 1e-9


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
    l_y1: float
    l_y2: float
    l_y3: float
    l_y4: float
    l_x1: float
    l_x2: float
    l_x5: float
    name: str = "vehicle"
    description: str = ""
    assumptions: dict = dataclasses.field(default_factory=dict)
    provenance: dict = dataclasses.field(default_factory=dict)
    source: str = "<memory>"
    #: Real thrusters (the ``[thruster_model]`` table, read once); ``None``: the paper's ideal.
    thrusters: ThrusterModel | None = None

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

    def parameters(self) -> dict[str, float]:
        """All numeric parameters as a flat dict, in schema order."""
        return {f: getattr(self, f) for sec in SCHEMA.values() for f in sec}

    # -- validation -----------------------------------------------------------
    def validate(self) -> None:
        """Check every field against :data:`FIELDS`, and its magnitude against
        :data:`MAX_MAGNITUDE`.

        Raises
        ------
        ValidationError
            The first bad field, named with the vehicle's source.
        """
        for section, fields in FIELDS.items():
            for f, spec in fields.items():
                value = check(f"{section}.{f}", getattr(self, f), spec, source=self.source)
                check(f"{section}.{f}", value, _MAGNITUDE, source=self.source)
        check(THRUSTER_MODEL, self.thrusters, _THRUSTERS, source=self.source)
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
        for section, fields in SCHEMA.items():
            lines.append(f"\n[{section}]")
            for f in fields:
                lines.append(f"{f} = {float(getattr(self, f))!r}")
        model = {} if self.thrusters is None else self.thrusters.to_dict()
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
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return _toml_str(str(v))


def vehicle_from_dict(data: dict, source: str = "<dict>") -> Vehicle:
    """Build and validate a :class:`Vehicle` from the nested TOML structure (:data:`FIELDS`)."""
    top = check_fields(data, TOP_LEVEL, source=source)
    kwargs: dict[str, Any] = {}
    for section, fields in FIELDS.items():
        required = [f for f in fields if f not in OPTIONAL_ZERO]
        given = check_fields(
            top.get(section, {}), fields, source=source, prefix=f"{section}.", required=required
        )
        kwargs.update({f: given.get(f, 0.0) for f in fields})
    model = None
    if THRUSTER_MODEL in top:
        # a curve file named in the table is relative to the vehicle file
        base = Path(source).parent if source and not source.startswith("<") else None
        model = model_from_dict(top[THRUSTER_MODEL], source=source, base=base)
    veh = Vehicle(
        **kwargs,
        thrusters=model,
        name=top.get("name", Path(source).stem),
        description=top.get("description", ""),
        assumptions=dict(top.get("assumptions", {})),
        provenance=dict(top.get("provenance", {})),
        source=source,
    )
    veh.validate()
    return veh


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle TOML file; ``None`` gives the default vehicle.

    Raises
    ------
    ValidationError
        One line naming the file, the field, the value and what was expected.
    """
    if path is None:
        return default_vehicle()
    p = Path(path)
    data = read_toml(p, "vehicle file")
    return vehicle_from_dict(data, source=str(p))


def default_vehicle() -> Vehicle:
    """The paper's BlueROV prototype (Table 1 final estimates, m = 10 kg assumed)."""
    return vehicle_from_dict(packaged_toml("bluerov_paper.toml"), source="bluerov_paper.toml")
