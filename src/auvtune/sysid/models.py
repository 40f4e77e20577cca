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
import tomllib
from importlib import resources

from ..dynamics import FULL_STATE
from ..errors import ValidationError
from ..vehicle import SCHEMA, Vehicle
from .logs import FORCES

_VEHICLE_FIELDS = tuple(f for sec in SCHEMA.values() for f in sec)
_FIXED_ALWAYS = ("m", "g")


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
    """Parameter values plus ``W = m g``: the names a combination's expression may use."""
    ns = dict(params)
    ns["W"] = params["m"] * params["g"]
    return ns


def _model_vehicle(vehicle: Vehicle, model: GreyBoxModel, values: dict | None = None) -> Vehicle:
    """The vehicle with the model's overrides and some parameter values (not validated:
    identification may visit values a vehicle file would refuse)."""
    return dataclasses.replace(vehicle, **{**(values or {}), **model.overrides})
