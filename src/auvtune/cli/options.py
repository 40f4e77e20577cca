"""Options, checked once as click reads them.

Each option the CLI checks itself is declared with a constraint of
:mod:`auvtune.validation` (:data:`OPTIONS`, read through :class:`Checked`); options the
library checks itself are only read as numbers here, and the library's refusal names the
option the user typed (:data:`LIBRARY_FIELDS`, :func:`name_options`). Output paths are
checked before any work (:class:`OutputPath`). An option that several commands declare is
declared once (:data:`SHARED_OPTIONS`, stacked in each command's ``--help`` order by
:func:`options`); the options both searches share reach them as one value each
(:func:`gathered`). The checks across options (a trajectory the thrusters can follow, a
controller's overrides) are here too."""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path

import click
import numpy as np
from click.core import ParameterSource

from .. import reference as refmod
from .. import resources, search, sysid
from ..control import ANTIWINDUP, DEFAULT_ETA, DEFAULT_PHI
from ..dynamics import SUBSYSTEMS
from ..engine import METHODS, SETTINGS_FIELDS
from ..errors import ValidationError
from ..kernels import crec_columns
from ..scenarios import EFFORTS, STATISTICS
from ..simulation import trajectory_columns
from ..thrusters import load_model
from ..validation import Integer, ListOf, Options, Real, check, describe, invalid
from ..vehicle import load_vehicle

# ------------------------------------------------------------------ option constraints
#: Read as a number only: the library checks the value (and LIBRARY_FIELDS names the option).
NUMBER = Real(finite=False)


#: Read as an integer only: the library checks the value.
INTEGER = Integer()


#: Most rows a ranking prints (``--csv`` exports every trial).
MAX_TOP = 1_000_000


#: ``--controller``: the paper's controllers, the surge PI with an anti-windup, the
#: lag-aware sliding mode.
CONTROLLERS = ("paper", "antiwindup", "lag-aware")


SUBSYSTEM = Options(*SUBSYSTEMS)


#: What the options the CLI checks itself may hold (those no library check reaches before the
#: work starts), by option name, or ``"command --option"`` where commands differ.
OPTIONS = {
    "--dt": Real(lo=0, closed="neither", unit="s"),
    "--duration": Real(lo=0, closed="neither", unit="s"),
    "--substeps": SETTINGS_FIELDS["substeps"],
    "--omega-o": Real(lo=0, closed="neither", unit="rad/s"),
    "--eta": Real(lo=0),
    "--phi": Real(lo=0, closed="neither"),
    "--signal": Options(*refmod.SIGNALS),
    "--method": Options(*METHODS),
    "--desired": Options(*refmod.DESIRED_MODES),
    "--antiwindup": Options(*ANTIWINDUP),
    "--controller": Options(*CONTROLLERS),
    "--tracking-time": Real(lo=0, closed="neither", unit="s"),
    "--params": ListOf(NUMBER, nonempty=True, desc="comma-separated numbers"),
    "--current": ListOf(Real(unit="m/s"), length=3, desc="three finite numbers V_N,V_E,V_D (m/s)"),
    "--range": ListOf(NUMBER, length=2, desc="LO:HI, e.g. 0:-40"),
    "--grid": ListOf(NUMBER, length=3, desc="START:STOP:STEP, e.g. 0:-10:0.5"),
    "--top": Integer(lo=1, hi=MAX_TOP),
    "--level": Integer(lo=0),
    # the search checks it too, but only once the database is open
    "--chunk-size": Integer(lo=1),
    "--enumerate": Options(*search.MODES),
    "--constraint": Options(*search.CONSTRAINTS),
    "--error": Options(*search.ERRORS),
    "--executor": Options("local", "dask"),
    "--statistic": Options(*STATISTICS),
    "--effort": Options(*EFFORTS),
    "--model": Options(*sysid.model_names()),
    "--excitation": Options(*sysid.EXCITATIONS),
    "--inputs": Options("forces", "thrusts", "pwm"),
    "identify --method": Options(*sysid.METHODS, "both"),
}


#: Options that apply to the sliding mode only (heading, diving): refused for surge rather than
#: silently ignored.
SLIDING_MODE_ONLY = ("--eta", "--phi", "--desired")


#: The library's name of a value an option gives, and the option: a refusal raised by the
#: library names what the user typed (when the option was typed).
LIBRARY_FIELDS = {
    "params": "--params",
    "zeta_s, omega_ns": "--params",
    "grid.accuracy": "--accuracy",
    "grid.range": "--range",
    "reference.duration": "--duration",
    "reference.omega_o": "--omega-o",
    "omega_o": "--omega-o",
    "controller.eta": "--eta",
    "controller.phi": "--phi",
    "engine.dt": "--dt",
    "engine.substeps": "--substeps",
    "substeps": "--substeps",
    "eta": "--eta",
    "phi": "--phi",
    "dt": "--dt",
    "refine.coarse": "--refine",
    "refine.keep": "--keep",
    "objective.prune": "--prune",
    "refine.moves": "--moves",
    "robust.percentile": "--percentile",
    "duration": "--duration",
    "rate": "--rate",
    "noise": "--noise",
    "seed": "--seed",
    "horizon": "--horizon",
    "max_gap": "--max-gap",
}


DESIRED_HELP = (
    "Desired state of the heading and diving SMC: as eqs. (7)-(8) imply, or feasible (the "
    "sway v_d, or the pitch q_d and theta_d, that the model follows)."
)


THRUSTERS_HELP = (
    "'t200', 'ideal' or a TOML file with [thruster_model] (default: the vehicle file's"
)


def _option_name(param: click.Parameter) -> str:
    """``--omega-o`` for an option, ``SUBSYSTEM`` for an argument."""
    longs = [o for o in param.opts if o.startswith("--")]
    return longs[0] if longs else param.human_readable_name


def read_value(text, spec):
    """Command-line text as the number it spells, for ``spec`` to check (else the text itself).

    An integer constraint reads ``"3"`` as 3 and ``"1e23"`` as 1e23 (refused with that value);
    any other reads a float, so ``"-0"`` keeps its sign (Table 2's ``-0``).
    """
    if not isinstance(text, str) or isinstance(spec, Options):
        return text
    readers = (int, float) if isinstance(spec, Integer) else (float,)
    for read in readers:
        try:
            return read(text)
        except ValueError:
            pass
    return text


def read_list(field: str, text, spec: ListOf, sep: str = ","):
    """``"0,-39,-40"`` (items split at ``sep``, empty ones skipped) checked by ``spec``.

    A refusal shows the text as typed: ``--current = '0.1,0': expected three ...``.
    """
    if not isinstance(text, str):
        return check(field, text, spec)
    item = spec.item[0]
    values = [read_value(x.strip(), item) for x in text.split(sep) if x.strip() != ""]
    try:
        return check(field, values, spec)
    except ValidationError:
        raise invalid(field, text, describe(spec)) from None


class Checked(click.ParamType):
    """A click type checked by a :mod:`auvtune.validation` constraint (one line on refusal).

    Parameters
    ----------
    spec : Constraint
        What the value may hold; a :class:`~auvtune.validation.ListOf` reads a
        ``sep``-separated list.
    sep : str
        Separator of a list's items.
    """

    def __init__(self, spec, sep: str = ","):
        self.spec, self.sep = spec, sep
        if isinstance(spec, Options):
            self.name = "choice"
        elif isinstance(spec, ListOf):
            self.name = "text"
        else:
            self.name = "integer" if isinstance(spec, Integer) else "float"

    def get_metavar(self, param, ctx=None):
        if not isinstance(self.spec, Options):
            return None
        text = "|".join(self.spec.choices)
        return f"{{{text}}}" if param.param_type_name == "argument" else f"[{text}]"

    def convert(self, value, param, ctx):
        field = _option_name(param)
        if isinstance(self.spec, ListOf):
            return read_list(field, value, self.spec, self.sep)
        return check(field, read_value(value, self.spec), self.spec)


def declared(key: str) -> Checked:
    """The click type of an option declared in :data:`OPTIONS` (``"--dt"``,
    ``"identify --method"``)."""
    return Checked(OPTIONS[key], sep=":" if key in ("--range", "--grid") else ",")


class OutputPath(click.ParamType):
    """A file (or directory) the command writes, checked before any work.

    A file needs an existing, writable folder and must not be a directory; a
    directory is created with its missing parents, so the nearest existing
    one must be a writable directory, and the path must not be a file.
    """

    def __init__(self, directory: bool = False):
        self.directory = directory
        self.name = "directory" if directory else "file"

    def convert(self, value, param, ctx):
        check_output(_option_name(param), value, directory=self.directory)
        return value


def check_output(option: str, value, directory: bool = False) -> None:
    """Refuse an output path that cannot be written (see :class:`OutputPath`)."""
    p = Path(value)
    kind = "a directory" if directory else "a file path"
    if p.exists() and p.is_dir() != directory:
        what = "a file" if directory else "a directory"
        raise invalid(option, str(value), f"{kind} ('{p}' is {what})")
    if directory:
        folder = next((a for a in (p, *p.parents) if a.exists()), Path("."))
    else:
        folder = p.parent
        if not folder.is_dir():
            why = "is a file" if folder.exists() else "does not exist"
            raise invalid(
                option, str(value), f"{kind} in an existing directory ('{folder}' {why})"
            )
    if not folder.is_dir():
        raise invalid(option, str(value), f"{kind} ('{folder}' is a file)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise invalid(option, str(value), f"{kind} in a writable directory ('{folder}' is not)")


def _param(ctx: click.Context, option: str) -> click.Parameter | None:
    return next((p for p in ctx.command.params if option in p.opts), None)


def given(option: str, ctx: click.Context | None = None) -> bool:
    """Whether the user typed ``option`` (not its default) for the running command."""
    ctx = ctx or click.get_current_context()
    p = _param(ctx, option)
    return p is not None and ctx.get_parameter_source(p.name) is ParameterSource.COMMANDLINE


def _typed(option: str):
    ctx = click.get_current_context()
    return ctx.params[_param(ctx, option).name]


def name_options(exc: ValidationError, ctx: click.Context) -> ValidationError:
    """The library's refusal of a value the user typed, naming the option
    (:data:`LIBRARY_FIELDS`)."""
    text = str(exc)
    for field, option in LIBRARY_FIELDS.items():
        if text.startswith(f"{field} = ") and given(option, ctx):
            out = type(exc)(option + text[len(field) :])
            out.field = None if exc.field is None else option
            out.value, out.expected, out.source = exc.value, exc.expected, exc.source
            return out
    return exc


def check_sliding_mode(subsystem: str) -> None:
    """Refuse eta, phi or the desired state typed for surge: they belong to the sliding mode
    of heading and diving, and would be silently ignored."""
    if subsystem != "surge":
        return
    for option in SLIDING_MODE_ONLY:
        if given(option):
            raise invalid(
                option,
                _typed(option),
                "nothing for surge (eta, phi and --desired apply to heading and diving only)",
            )


def controller_overrides(subsystem: str, controller, antiwindup, bound_switching) -> dict:
    """The study keywords of ``--controller``, ``--antiwindup`` and ``--bound-switching``."""
    over = {"antiwindup": antiwindup}
    if bound_switching:
        over["bound_switching"] = True
    if controller is None:
        return over
    surge = subsystem == "surge"
    if controller == "antiwindup" and not surge or controller == "lag-aware" and surge:
        raise invalid(
            "--controller",
            controller,
            "paper or antiwindup for surge (the lag-aware design is the sliding mode's)"
            if surge
            else "paper or lag-aware for a sliding-mode loop (the anti-windup is the surge PI's)",
        )
    if controller == "paper" and antiwindup not in (None, "none"):
        raise invalid(
            "--antiwindup",
            antiwindup,
            "none with --controller paper (eq. 5's PI has none)"
            if surge
            else "nothing for a sliding-mode loop (the anti-windup is the surge PI's)",
        )
    if controller == "antiwindup" and antiwindup == "none":
        raise invalid(
            "--antiwindup",
            antiwindup,
            "an anti-windup kind with --controller antiwindup (back-calculation, "
            "back-calculation-delivered or conditional; none is --controller paper)",
        )
    if controller == "antiwindup":
        over["antiwindup"] = antiwindup or "back-calculation-delivered"
    elif controller == "lag-aware":
        over["lag_aware"] = True
    elif not surge:
        over["lag_aware"] = False
    else:
        over["antiwindup"] = "none"
    return over


def with_overrides(cfg, over: dict):
    """``cfg.replace(**over)``, a refusal of what ``--controller`` set naming that option."""
    try:
        return cfg.replace(**over)
    except ValidationError as exc:
        if exc.field in ("--lag-aware", "--bound-switching") and type(exc) is ValidationError:
            shown = (
                ("--controller", "lag-aware") if exc.field == "--lag-aware" else (exc.field, True)
            )
            raise invalid(*shown, exc.expected) from None
        raise


def check_smoothing(smooth: bool) -> None:
    """Refuse --omega-o typed for a raw reference: the smoothing filter's, it would be ignored."""
    if not smooth and given("--omega-o"):
        raise invalid(
            "--omega-o", _typed("--omega-o"), "--smooth with it (the smoothing filter's omega_o)"
        )


def check_samples(
    signal: str, duration: float | None, dt: float, study_file: str | None = None
) -> None:
    """Refuse a reference of fewer than MIN_SAMPLES samples: the command's final one, after
    ``--study-file`` and the options typed over it.

    The floor is the identification's (:data:`auvtune.sysid.MIN_SAMPLES`): fewer samples show
    no response, and a sweep over them ranks noise. A typed --dt or --duration is named;
    otherwise the study file's ``engine.dt`` (or its ``reference.duration``, where it gives
    one).
    """
    stated = duration is not None  # typed, or the study file's
    if duration is None:
        duration = refmod.SCHEDULE_DURATION if signal == "schedule" else refmod.TEST_DURATION
    intervals = duration / dt
    if not np.isfinite(intervals) or round(intervals) + 1 >= sysid.MIN_SAMPLES:
        return
    need = f"at least {sysid.MIN_SAMPLES} samples"
    most = (
        f"at most {duration / (sysid.MIN_SAMPLES - 1):.4g} s (the {duration:g} s reference "
        f"needs {need})"
    )
    least = f"at least {(sysid.MIN_SAMPLES - 1) * dt:.4g} s (at dt = {dt:g} s, {need})"
    if given("--dt"):
        raise invalid("--dt", dt, most)
    if given("--duration"):
        raise invalid("--duration", duration, least)
    if stated:
        raise invalid("reference.duration", duration, least, source=study_file)
    raise invalid("engine.dt", dt, most, source=study_file)


def check_trajectory(subsystem: str, ref: refmod.Reference, thrusters: tuple[str, ...]) -> None:
    """Refuse a simulation whose recorded trajectory would exceed the memory limit.

    One run records every sample (:func:`auvtune.kernels.crec_columns` columns), the
    desired states and the trajectory table printed or written from them (``thrusters``:
    the vehicle's thruster names, its columns).
    """
    K1, cols = ref.steps, len(trajectory_columns(subsystem, thrusters))
    N_CREC = crec_columns(len(thrusters))
    resources.preflight(
        "--duration / --dt",
        f"{(K1 - 1) * ref.dt:g} s / {ref.dt:g} s",
        [
            ("recorded trajectory", (1, K1, N_CREC)),
            ("desired states", (2, K1, 4)),
            ("trajectory table", (K1, cols)),
        ],
        samples=K1,
        counts=f"1 run x {K1:,} samples x {N_CREC + 8 + cols} columns",
        alternative=resources.grid_alternative((K1 - 1) * ref.dt, ref.dt),
    )


def vehicle_option(vehicle_file, thrusters=None, *, default=None, fallback=None):
    """``--vehicle`` with ``--thrusters`` applied: the vehicle both options describe.

    Parameters
    ----------
    vehicle_file : str or None
        Vehicle TOML file; None: ``default`` (a Vehicle), else the paper's BlueROV.
    thrusters : str or None
        'ideal', 't200' or a TOML file with [thruster_model]; None: the
        vehicle file's model, else ``fallback`` (same forms; None: ideal thrusters).
    """
    v = load_vehicle(vehicle_file) if vehicle_file or default is None else default
    if thrusters is None:
        if v.thrusters is not None or fallback is None:
            return v
        thrusters = fallback
    if thrusters == "ideal":
        return v.with_thrusters(None)
    return v.with_thrusters(load_model(thrusters))


# ------------------------------------------------------------------ shared options
def _shared(*decls, **attrs):
    """An option declared once: call it, with the attributes a command changes, for the
    command's ``click.option`` decorator."""
    return functools.partial(click.option, *decls, **attrs)


#: Options that several commands declare, by option name, or ``"search --option"`` for the
#: form of the searches (tune, robust: None keeps the study's value) where the other commands
#: give it a default.
SHARED_OPTIONS = {
    "--json": _shared("--json", "as_json", is_flag=True, help="Print one JSON object."),
    "--vehicle": _shared(
        "--vehicle",
        "vehicle_file",
        default=None,
        type=click.Path(),
        help="Vehicle TOML file, or a packaged vehicle: bluerov-paper (the default, the "
        "paper's BlueROV), bluerov2, bluerov2-heavy.",
    ),
    "--thrusters": _shared("--thrusters", default=None, help=f"{THRUSTERS_HELP}, else ideal)."),
    "--signal": _shared(
        "--signal",
        default=None,
        type=declared("--signal"),
        metavar="SIGNAL",
        help="schedule (Table 2), step, ramp, parabolic or sinusoid.",
    ),
    "--eta": _shared(
        "--eta",
        default=DEFAULT_ETA,
        type=declared("--eta"),
        help="SMC switching gain eta (default 1).",
    ),
    "--phi": _shared(
        "--phi",
        default=DEFAULT_PHI,
        type=declared("--phi"),
        help="SMC boundary layer phi (default 1, the paper's tanh(s)).",
    ),
    "--desired": _shared("--desired", default=None, type=declared("--desired"), help=DESIRED_HELP),
    "--antiwindup": _shared(
        "--antiwindup",
        default=None,
        type=declared("--antiwindup"),
        help="Surge: the PI's anti-windup: none (eq. 5, the paper's), back-calculation (on "
        "the force the limits let through), back-calculation-delivered (on the force the "
        "lagged thrusters apply) or conditional (the integral held while saturated).",
    ),
    "--controller": _shared(
        "--controller",
        default=None,
        type=declared("--controller"),
        help="paper (eqs. 5-8), antiwindup (surge: the PI with --antiwindup, default "
        "back-calculation-delivered) or lag-aware (heading, diving: designed on the plant with "
        "the thrust lag, one more eigenvalue). Default: a study file's setting, else paper.",
    ),
    "--bound-switching": _shared(
        "--bound-switching",
        is_flag=True,
        default=False,
        help="Heading, diving: lower eta and phi together where the switching term could ask "
        "more than the thrusters deliver.",
    ),
    "--refine": _shared(
        "--refine",
        "refine",
        default=None,
        type=Checked(NUMBER),
        metavar="COARSE",
        help="Coarse-to-fine: complete grid at COARSE, refined down to --accuracy.",
    ),
    "--no-refine": _shared(
        "--no-refine",
        is_flag=True,
        help="The complete grid at --accuracy (diving's default refines).",
    ),
    "--tracking-time": _shared(
        "--tracking-time",
        default=None,
        type=declared("--tracking-time"),
        help="Back-calculation's tracking time T_t (s; default K_p / K_i).",
    ),
    "--model": _shared(
        "--model", required=True, type=declared("--model"), help="Table 1 row to excite."
    ),
    "--top": _shared(
        "--top",
        "k",
        default=10,
        show_default=True,
        type=declared("--top"),
        help="How many to rank.",
    ),
    "--study": _shared(
        "--study",
        "study_name",
        default=None,
        help="Study name (default: subsystem and config hash).",
    ),
    # the searches' (tune, robust)
    "--accuracy": _shared(
        "--accuracy", type=Checked(NUMBER), default=None, help="Grid step (Table 2's accuracy)."
    ),
    "--range": _shared(
        "--range",
        "range_",
        default=None,
        type=declared("--range"),
        help="LO:HI of the design parameters, e.g. 0:-40.",
    ),
    "--grid": _shared(
        "--grid",
        "grids",
        multiple=True,
        metavar="NAME=START:STOP:STEP",
        help="Per-parameter grid (implies product) or an extra searched parameter (eta, phi, "
        "omega_o). Repeatable.",
    ),
    "--error": _shared(
        "--error",
        default=None,
        type=declared("--error"),
        help="Ranking error: bare sum of |e| over the samples, or its integral (sum x dt).",
    ),
    "--smooth": _shared(
        "--smooth/--raw",
        default=None,
        help="Track the smoothed or the raw reference (default: the study's).",
    ),
    "search --eta": _shared(
        "--eta", default=None, type=Checked(NUMBER), help="SMC switching gain eta."
    ),
    "--study-file": _shared(
        "--study-file", default=None, type=click.Path(), help="TOML study file."
    ),
    "--db": _shared(
        "--db", default="auvtune.db", show_default=True, help="Results database (SQLite file)."
    ),
    "--executor": _shared(
        "--executor", default="local", show_default=True, type=declared("--executor")
    ),
    "--scheduler": _shared(
        "--scheduler", default=None, help="dask scheduler address (with --executor dask)."
    ),
    "--max-candidates": _shared(
        "--max-candidates",
        default=None,
        type=Checked(INTEGER),
        help="Refuse grids larger than this (default 5,000,000).",
    ),
    "--chunk-size": _shared(
        "--chunk-size",
        default=None,
        type=declared("--chunk-size"),
        help="Candidates per chunk (commit unit).",
    ),
}


def option(name: str, **changes):
    """The decorator of the shared option ``name`` (:data:`SHARED_OPTIONS`), with ``changes``
    to its attributes (``help=...``)."""
    return SHARED_OPTIONS[name](**changes)


def options(*items):
    """One decorator for several options, in the order ``--help`` lists them: names of shared
    options, or option decorators."""
    decorators = [option(item) if isinstance(item, str) else item for item in items]

    def stack(f):
        for decorate in reversed(decorators):
            f = decorate(f)
        return f

    return stack


def gathered(**groups):
    """Hand a command the values of the options that fill a dataclass's fields as one argument:
    ``gathered(run=RunOptions)`` calls it with ``run=RunOptions(db=..., ...)``."""

    def decorate(f):
        @functools.wraps(f)
        def command(**values):
            for name, cls in groups.items():
                fields = dataclasses.fields(cls)
                values[name] = cls(**{fd.name: values.pop(fd.name) for fd in fields})
            return f(**values)

        return command

    return decorate
