"""Grey-box models: the rows of Table 1 as data (``data/sysid_models.toml``).

Every model is a subsystem of the core model of eqs. (1)-(4), simulated by
the one engine (:func:`auvtune.engine.simulate_open_loop`) and driven only by
its own generalised forces (the others are held at zero). A model names its
inputs, states and measured outputs, the vehicle fields a user may free, the
default (identifiable) free set, the vehicle fields it fixes to become the
row's reduced model, its identifiable combinations (+ - * / of parameter
names and numbers, evaluated only after their syntax tree is checked to hold
nothing else, without builtins), its default experiment and the paper's
printed row.
"""

from __future__ import annotations

import ast
import dataclasses
import functools

from ..dynamics import FULL_STATE
from ..errors import ValidationError
from ..files import packaged_toml, read_toml
from ..validation import (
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
from ..vehicle import SCHEMA, Vehicle
from .logs import FORCES

_VEHICLE_FIELDS = tuple(f for sec in SCHEMA.values() for f in sec)
_FIXED_ALWAYS = ("m", "g")
#: Vehicle fields a model may free or fix (every one but m and g).
_MODEL_PARAMETERS = tuple(f for f in _VEHICLE_FIELDS if f not in _FIXED_ALWAYS)
#: The packaged model table.
MODELS_FILE = "sysid_models.toml"
#: An input amplitude of an experiment (a force or a moment): no larger than a log's cell
#: may hold, which also keeps the excitation's arithmetic finite.
AMPLITUDE = Real(lo=-MAX_MAGNITUDE, hi=MAX_MAGNITUDE, unit="N or N m")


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

    def __init__(self, text: str, field: str = "expr"):
        expected = "+ - * / of parameter names and numbers"
        try:
            tree = ast.parse(text, mode="eval")
        except SyntaxError:
            raise invalid(field, text, expected) from None
        for node in ast.walk(tree):
            if not isinstance(node, self._NODES):
                raise invalid(field, text, f"{expected} (not {type(node).__name__})")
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


# ====================================================================== declarations
_NAMES = ListOf(String(nonempty=True), unique=True)
#: One model of ``data/sysid_models.toml`` (a table per row of Table 1).
MODEL_FIELDS = {
    "title": String(nonempty=True),
    "equations": String(),
    "inputs": ListOf(Options(*FORCES), nonempty=True, unique=True),
    "states": ListOf(Options(*FULL_STATE), nonempty=True, unique=True),
    "outputs": ListOf(Options(*FULL_STATE), nonempty=True, unique=True),
    "parameters": ListOf(
        Options(*_MODEL_PARAMETERS, desc="a vehicle field other than m, g"),
        nonempty=True,
        unique=True,
    ),
    "free": _NAMES,
    "overrides": Table(),
    "combinations": ListOf(Table(), desc="an array of tables [[NAME.combinations]]"),
    "excitation": Table(),
    "table1": Table(),
}
_MODEL_REQUIRED = tuple(
    k for k in MODEL_FIELDS if k not in ("equations", "overrides", "combinations")
)
COMBINATION_FIELDS = {"name": String(nonempty=True), "expr": String(), "why": String()}
EXCITATION_FIELDS = {
    "amplitude": Table(),
    "hold": Real(lo=0.0, closed="neither", unit="s"),
    "band": Array((2,), lo=0.0, closed="neither", monotonic="increasing", unit="Hz"),
    "duration": Real(lo=0.0, closed="neither", unit="s"),
}
TABLE1_FIELDS = {"params": _NAMES, "initial": Table(), "final": Table(), "fit": Table()}
_FIT_COLUMNS = ("sim", "nlgreyest", "pem")


def _subset(field: str, names, allowed, what: str, source: str) -> tuple:
    """``names`` checked to be distinct members of ``allowed`` (``what`` says which)."""
    spec = ListOf(Options(*allowed, desc=f"{what} ({', '.join(allowed)})"), unique=True)
    return check(field, names, spec, source=source)


def _check_model(name: str, d: dict, source: str = MODELS_FILE) -> GreyBoxModel:
    """One table of the model file, checked by :data:`MODEL_FIELDS` and the tables below it."""
    at = f"{name}."
    f = check_fields(d, MODEL_FIELDS, source=source, prefix=at, required=_MODEL_REQUIRED)
    params = f["parameters"]
    # the lists as written are shown when refused
    _subset(f"{at}outputs", d["outputs"], f["states"], "one of its states", source)
    free = _subset(f"{at}free", d["free"], params, "one of its parameters", source)
    numbers = dict.fromkeys(_MODEL_PARAMETERS, Real())
    overrides = check_fields(
        f.get("overrides", {}), numbers, source=source, prefix=f"{at}overrides."
    )
    exc = check_fields(
        f["excitation"],
        EXCITATION_FIELDS,
        source=source,
        prefix=f"{at}excitation.",
        required=tuple(EXCITATION_FIELDS),
    )
    check_fields(
        exc["amplitude"],
        dict.fromkeys(f["inputs"], AMPLITUDE),
        source=source,
        prefix=f"{at}excitation.amplitude.",
        required=f["inputs"],
    )
    tb = check_fields(
        f["table1"],
        TABLE1_FIELDS,
        source=source,
        prefix=f"{at}table1.",
        required=tuple(TABLE1_FIELDS),
    )
    printed = _subset(
        f"{at}table1.params", d["table1"]["params"], params, "one of its parameters", source
    )
    for key, columns in (("initial", printed), ("final", printed), ("fit", _FIT_COLUMNS)):
        check_fields(
            tb[key],
            dict.fromkeys(columns, Real()),
            source=source,
            prefix=f"{at}table1.{key}.",
            required=columns,
        )
    combos = []
    for i, c in enumerate(f.get("combinations", ())):
        where = f"{at}combinations[{i}]."
        c = check_fields(
            c, COMBINATION_FIELDS, source=source, prefix=where, required=tuple(COMBINATION_FIELDS)
        )
        combo = Combination(c["name"], c["expr"], c["why"])
        try:
            names = _Expr(c["expr"], field=f"{where}expr").names
        except ValidationError as exc:
            raise invalid(exc.field, exc.value, exc.expected, source=source) from None
        unknown = names - set(_VEHICLE_FIELDS) - {"W"}
        if unknown:
            raise invalid(
                f"{where}expr",
                c["expr"],
                f"names of vehicle fields or W = m g (not {', '.join(sorted(unknown))})",
                source=source,
            )
        combos.append(combo)
    return GreyBoxModel(
        name=name,
        title=d["title"],
        equations=d.get("equations", ""),
        inputs=tuple(d["inputs"]),
        states=tuple(d["states"]),
        outputs=tuple(d["outputs"]),
        parameters=tuple(d["parameters"]),
        free=tuple(free),
        overrides=dict(overrides),
        combinations=tuple(combos),
        excitation=dict(d["excitation"]),
        table1=dict(d["table1"]),
    )


def load_models(path=None) -> dict:
    """The grey-box models of a model file (default: the packaged ``data/sysid_models.toml``).

    Raises
    ------
    ValidationError
        The file is missing, not UTF-8 (naming the byte), not TOML, or a model
        breaks :data:`MODEL_FIELDS`; one line naming the file.
    """
    if path is None:
        source = MODELS_FILE
        data = packaged_toml(MODELS_FILE)
    else:
        source = str(path)
        data = read_toml(path, "model file", "an existing TOML file of grey-box models")
    models = {}
    for name, d in data.items():
        check(name, d, Table(desc="a table [NAME] of one model"), source=source)
        models[name] = _check_model(name, d, source)
    return models


@functools.lru_cache(maxsize=1)
def _models() -> dict:
    return load_models()


def model_names() -> tuple:
    """Names of the models, in Table 1's order."""
    return tuple(_models())


def get_model(name) -> GreyBoxModel:
    """The grey-box model of one Table 1 row (``surge``, ``heave``, ``roll``, ``pitch``,
    ``yaw``, ``heading``, ``diving``)."""
    m = _models()
    got = check("model", name, [InstanceOf(GreyBoxModel), Options(*m)])
    return got if isinstance(got, GreyBoxModel) else m[got]


def _namespace(params: dict) -> dict:
    """Parameter values plus ``W = m g``: the names a combination's expression may use."""
    ns = dict(params)
    ns["W"] = params["m"] * params["g"]
    return ns


def _model_vehicle(vehicle: Vehicle, model: GreyBoxModel, values: dict | None = None) -> Vehicle:
    """The vehicle with the model's overrides and some parameter values (not validated:
    identification may visit values a vehicle file would refuse)."""
    return dataclasses.replace(vehicle, **{**(values or {}), **model.overrides})
