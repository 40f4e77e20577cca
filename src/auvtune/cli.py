"""Command-line interface: a thin layer over the library API.

Every deliberate error (:class:`~auvtune.errors.AuvtuneError`) becomes one line
on stderr and exit code 2; click's own usage errors also exit with 2.

Options are checked once, as click reads them, against the constraints of
:mod:`auvtune.validation` declared below (:class:`Checked`); options the
library checks itself (a study's configuration, the identification's
settings) are only read as numbers here, and the library's refusal names the
option the user typed (:data:`LIBRARY_FIELDS`). Output paths are checked
before any work (:class:`OutputPath`).

An option that several commands declare is declared once (:data:`SHARED_OPTIONS`, stacked in
each command's ``--help`` order by :func:`options`); the options both searches (tune, robust)
share reach them as one value each (:class:`StudyOptions`, :class:`RunOptions`).
"""

from __future__ import annotations

import collections
import contextlib
import csv
import dataclasses
import datetime
import functools
import io
import itertools
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import click
import numpy as np
from click.core import ParameterSource
from rich.console import Console
from rich.markup import escape
from rich.measure import Measurement
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from . import reference as refmod
from . import report, resources, search, sysid
from ._version import __version__
from .allocation import allocation_matrix
from .control import ANTIWINDUP, DEFAULT_ETA, DEFAULT_PHI, Status
from .dynamics import SUBSYSTEMS, linear_model, thruster_matrix, velocity_model
from .engine import METHODS, SETTINGS_FIELDS, STATE_NAMES, Settings
from .environment import Environment
from .errors import AuvtuneError, DesignError, StudyMismatchError, ValidationError
from .files import packaged_text
from .kernels import crec_columns
from .plots import (
    active_output,
    plot_compare,
    plot_residual_correlation,
    plot_response,
)
from .report.explain import NAMES as ASSUMPTIONS
from .report.explain import check_search_db, ranked_sets, set_text, stored_searches, stored_sets
from .scenarios import EFFORTS, STATISTICS, RobustSpec, load_scenarios
from .simulation import (
    LAG_AWARE_NAMES,
    PARAM_NAMES,
    check_params,
    design_candidates,
    param_names,
    trajectory_columns,
)
from .simulation import simulate as simulate_one
from .store import EFFORT_COLUMN, check_database_path
from .thrusters import load_model
from .validation import Integer, ListOf, Options, Real, check, describe, invalid
from .vehicle import PACKAGED, default_vehicle, load_vehicle


def _console(stderr: bool = False) -> Console:
    """A console that does not wrap at 80 columns where nobody reads it at 80 columns: a
    pipe or a log gets 200 (COLUMNS, when set, wins; a terminal gets its own width)."""
    stream = sys.stderr if stderr else sys.stdout
    piped = not (hasattr(stream, "isatty") and stream.isatty())
    return Console(stderr=stderr, width=200 if piped and "COLUMNS" not in os.environ else None)


console = _console()
err_console = _console(stderr=True)


class _PlainLog:
    """Progress as plain lines on stderr where it is not a terminal (a pipe, a CI log): a
    line per stage, and per tenth of a sweep, each with the seconds since the start; a
    terminal gets the live bar instead."""

    def __init__(self):
        self.on = not err_console.is_terminal
        self.t0 = time.perf_counter()
        self.last = None

    def stage(self, text: str) -> None:
        if self.on and text != self.last:
            self.last = text
            # one line whatever its length: a log is read by lines, not at 80 columns
            err_console.print(
                f"[{time.perf_counter() - self.t0:7.1f} s] {escape(text)}", soft_wrap=True
            )

    def sweep(
        self, label: str, done: int, total: int, eta: float = math.inf, tail: str = ""
    ) -> None:
        """A line per tenth of ``total`` (per label: a refinement's levels each have theirs),
        with the time left at the current rate."""
        if self.on and total:
            tenth = min(10, int(10 * done / total))
            if (label, tenth) != getattr(self, "_tenth", None):
                self._tenth = (label, tenth)
                left = f"; {eta:,.1f} s left" if math.isfinite(eta) and done < total else ""
                self.stage(f"{label}: {10 * tenth} % ({done:,} of {total:,}{left}{tail})")


def _fits(table: Table, width: int) -> bool:
    """Whether ``table`` printed ``width`` columns wide shows every cell and every word of
    its headers: rich's own minimum can be short of what its layout then needs, and it cuts
    the last column rather than wrap a header."""
    wide = console.options.update_width(1_000_000)  # the table's own minimum, not clamped
    if Measurement.get(console, wide, table).minimum > width:
        return False
    probe = Console(width=width, record=True, file=io.StringIO(), color_system=None)
    probe.print(table)
    shown = probe.export_text()
    words = [w for c in table.columns for w in Text.from_markup(str(c.header)).plain.split()]
    cells = [Text.from_markup(str(x)).plain for c in table.columns for x in c.cells]
    return all(w in shown for w in words + cells)


def _apart(value: float, limit: float) -> tuple[str, str]:
    """``value`` and ``limit`` with the fewest significant digits (at least 2) that tell
    their magnitudes apart, so that "0.034 outside +-0.033" never prints as 0.03 and 0.033."""
    for d in range(2, 8):
        a, b = f"{abs(value):.{d}g}", f"{limit:.{d}g}"
        if a != b:
            break
    return f"{value:.{d}g}", b


def _show(table: Table) -> None:
    """Print a table whole: where the terminal is narrower than its narrowest layout, one
    block per row, ``column: value`` per line, so that no column or cell is cut."""
    if _fits(table, console.width):
        console.print(table)
        return
    if table.title:
        console.print(table.title)
    columns = [(c.header, list(c.cells)) for c in table.columns]
    for i in range(table.row_count):
        for header, cells in columns:
            console.print(f"  {header}: {cells[i] if i < len(cells) else ''}")
        console.print()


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


def _read(text, spec):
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
    values = [_read(x.strip(), item) for x in text.split(sep) if x.strip() != ""]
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
        return check(field, _read(value, self.spec), self.spec)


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


def _named(exc: ValidationError, ctx: click.Context) -> ValidationError:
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


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises KeyboardInterrupt (:func:`main` installs it):
    a sweep stops the same way, its committed chunks kept and its run recorded as
    interrupted."""


#: Seconds after a signal during which the next one is ignored: long enough for the
#: clean-up the first one began (claims given back, the run recorded), short enough that a
#: Ctrl-C pressed again later still stops a command that went on.
SIGNAL_GRACE = 2.0
_last_signal: list[float] = []


def _first_signal(exc_type):
    """A handler that raises ``exc_type``, but not again within :data:`SIGNAL_GRACE` s of
    the last signal it raised for: a second Ctrl-C cannot break the first one's clean-up
    into a traceback, and one that comes later (the first was lost, say in a library's
    callback) still stops the command."""

    def handler(signum, frame):
        now = time.monotonic()
        if _last_signal and now - _last_signal[-1] < SIGNAL_GRACE:
            return
        _last_signal[:] = [now]
        raise exc_type

    return handler


_terminate = _first_signal(Terminated)
_interrupt = _first_signal(KeyboardInterrupt)


def _interrupt_code(exc: BaseException) -> int:
    """128 + the signal's number, as a shell reports a process the signal ended: 130 for
    Ctrl-C (SIGINT), 143 for SIGTERM."""
    return 128 + (signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


def _stop(exc: KeyboardInterrupt, text: str = "interrupted"):
    """Answer an interrupt with one line on stderr and its exit code."""
    _say_err(escape(text))
    sys.exit(_interrupt_code(exc))


class _Command(click.Command):
    """A command whose library refusals name the options the user typed, and which answers
    an interrupt with one line (click's own answer is a blank line and "aborted")."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ValidationError as exc:
            named = _named(exc, ctx)
            if named is exc:
                raise
            raise named from None
        except KeyboardInterrupt as exc:
            _stop(exc)


class _Group(click.Group):
    command_class = _Command
    group_class = type  # subgroups are _Group too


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


def check_samples(signal: str, duration: float | None, dt: float) -> None:
    """Refuse a typed --dt or --duration that leaves the reference fewer than MIN_SAMPLES samples.

    The floor is the identification's (:data:`auvtune.sysid.MIN_SAMPLES`): fewer samples show
    no response. Values from a study file are the study's business.
    """
    if not (given("--dt") or given("--duration")):
        return
    if duration is None:
        duration = refmod.SCHEDULE_DURATION if signal == "schedule" else refmod.TEST_DURATION
    intervals = duration / dt
    if not np.isfinite(intervals) or round(intervals) + 1 >= sysid.MIN_SAMPLES:
        return
    need = f"at least {sysid.MIN_SAMPLES} samples"
    if given("--dt"):
        raise invalid(
            "--dt",
            dt,
            f"at most {duration / (sysid.MIN_SAMPLES - 1):.4g} s (the {duration:g} s reference "
            f"needs {need})",
        )
    raise invalid(
        "--duration",
        duration,
        f"at least {(sysid.MIN_SAMPLES - 1) * dt:.4g} s (at dt = {dt:g} s, {need})",
    )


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


def emit_json(obj) -> None:
    """Print one strict JSON object (non-finite numbers as null)."""
    click.echo(json.dumps(report.jsonable(obj), allow_nan=False))


def _say(text: str) -> None:
    """Print without wrapping: a result line stays one line (and greppable) in any terminal."""
    console.print(text, soft_wrap=True)


def _say_err(text: str) -> None:
    err_console.print(text, soft_wrap=True)


def _write_csv(path, header, rows) -> int:
    """Write a CSV file (one header row); return the number of data rows."""
    n = 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow(row)
            n += 1
    return n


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


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="auvtune")
def cli():
    """auvtune: model, tune and check the motion controllers of a small AUV."""


# ----------------------------------------------------------------- vehicle show
@cli.group()
def vehicle():
    """Start and inspect vehicle files (showing one checks it)."""


@vehicle.command("init")
@click.option(
    "--from",
    "source",
    type=click.Choice(list(PACKAGED)),
    default="bluerov-paper",
    show_default=True,
    help="The packaged vehicle to start from.",
)
@click.option("--out", "out", required=True, type=click.Path(), help="The vehicle file to write.")
@click.option("--force", is_flag=True, help="Overwrite an existing file.")
def vehicle_init(source, out, force):
    """Write an annotated vehicle file to edit: a packaged vehicle, sources and assumptions marked.

    Every value says where it comes from; ASSUMPTION marks the ones no source gives. Check
    the result with `auvtune vehicle show FILE`.
    """
    p = Path(out)
    if p.exists() and not force:
        raise invalid("--out", out, "a file that does not exist yet (or --force to overwrite it)")
    if p.is_dir():
        raise invalid("--out", out, "a file path, not a folder")
    if not p.parent.exists():
        raise invalid("--out", out, f"a path in an existing folder ({p.parent} does not exist)")
    text = packaged_text(PACKAGED[source])
    head = (
        f"# Written by 'auvtune vehicle init --from {source}' on {datetime.date.today()}.\n"
        "# Edit the values to your vehicle; keep or replace the sources named. Lines marked\n"
        "# ASSUMPTION are values no source gives. Check with: auvtune vehicle show THIS_FILE\n\n"
    )
    try:
        p.write_text(head + text, encoding="utf-8")
    except OSError as exc:
        raise invalid("--out", out, f"a file that can be written ({exc.strerror})") from None
    v = load_vehicle(p)
    console.print(f"wrote {p}: '{v.name}', {v.n_thrusters} thrusters (from '{source}')")


@vehicle.command("show")
@click.argument("file", required=False, type=click.Path())
@option("--json")
def vehicle_show(file, as_json):
    """Print a vehicle's parameters and derived quantities (default: the paper's BlueROV)."""
    v = load_vehicle(file)
    lin = {}
    for s in SUBSYSTEMS:
        A, b = linear_model(v, s)
        lin[s] = {"A": A, "b": b, "eigenvalues": np.linalg.eigvals(A)}
    vel_eig = np.linalg.eigvals(velocity_model(v))
    if as_json:
        emit_json(
            {
                "name": v.name,
                "source": v.source,
                "parameters": v.parameters(),
                "W": v.W,
                "effective": v.effective,
                "assumptions": v.assumptions,
                "linear_models": {
                    s: {
                        "A": d["A"],
                        "b": d["b"],
                        "eigenvalues": [[float(e.real), float(e.imag)] for e in d["eigenvalues"]],
                    }
                    for s, d in lin.items()
                },
                "velocity_eigenvalues": [[float(e.real), float(e.imag)] for e in vel_eig],
                "thruster_matrix": thruster_matrix(v),
                "thrusters": [
                    {"name": n, "position": None, "direction": None} for n in v.thruster_names
                ]
                if v.geometry is None
                else [
                    {"name": t.name, "position": list(t.position), "direction": list(t.direction)}
                    for t in v.geometry
                ],
                "allocation_matrix": allocation_matrix(v),
                "thruster_model": None
                if v.thrusters is None
                else {**v.thrusters.to_dict(), "force_limits": _force_limits(v)},
            }
        )
        return
    console.print(f"[bold]{v.name}[/bold]  ({v.source})")
    if v.description:
        console.print(v.description)
    t = Table(title="Parameters", show_lines=False)
    t.add_column("section")
    t.add_column("parameters")
    for sec, fields in v.sections().items():
        t.add_row(sec, "  ".join(f"{f}={getattr(v, f):g}" for f in fields))
    _show(t)
    if v.geometry is not None:
        t = Table(title=f"Thrusters ({v.n_thrusters}): position r and direction d, body frame")
        for c in ("thruster", "r (m)", "d"):
            t.add_column(c)
        for th in v.geometry:
            t.add_row(
                th.name,
                " ".join(f"{x:+.4g}" for x in th.position),
                " ".join(f"{x:+.4g}" for x in th.direction),
            )
        _show(t)
    for k, text in v.assumptions.items():
        console.print(f"[yellow]assumption[/yellow] {escape(k)}: {escape(str(text))}")
    console.print(
        "units (SI): masses and added masses kg (kg m^2 about an axis), lengths m, linear "
        "damping N s/m (N m s/rad), quadratic N s^2/m^2 (N m s^2/rad^2)"
    )
    t = Table(title="Effective masses and inertias (eqs. 2-4 denominators)")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_column("unit")
    for k, val in v.effective.items():
        t.add_row(k, f"{val:.6g}", "kg" if k.startswith("m ") else "kg m^2")
    t.add_row("W = m g", f"{v.W:.6g}", "N")
    _show(t)
    inputs = {"surge": "X (N)", "heading": "N (N m)", "diving": "Z (N)"}
    for s, d in lin.items():
        with np.printoptions(precision=4, suppress=True):
            console.print(
                f"[bold]{s}[/bold] linear model x_dot = A x + b u, x = "
                f"({', '.join(STATE_NAMES[s])}), u = {inputs[s]}"
            )
            console.print(
                f"A =\n{d['A']}\nb = {d['b']}\neigenvalues = {np.round(d['eigenvalues'], 5)}"
            )
    stable = bool(np.all(vel_eig.real < 0))
    console.print(
        f"velocity states (u, v, w, p, q, r) open-loop eigenvalues: "
        f"{np.round(vel_eig.real, 4)} -> {'stable' if stable else 'NOT stable'}"
    )
    with np.printoptions(precision=3, suppress=True):
        console.print(f"thruster matrix T (eq. 9), tau = T f:\n{thruster_matrix(v)}")
    if v.thrusters is None:
        console.print(
            escape(
                "thrusters: ideal (unlimited, instant; add a [thruster_model] table for real ones)"
            )
        )
        return
    m = v.thrusters
    same = len(set(m.f_min)) == 1 and len(set(m.f_max)) == 1

    def limits(x):
        return f"{x[0]:.4g}" if same else "[" + ", ".join(f"{y:.4g}" for y in x) + "]"

    console.print(
        escape(
            f"thrusters: {m.curve or 'custom'}, f_i from {limits(m.f_min)} to {limits(m.f_max)} N"
            f"{'' if m.limits else ' (limits off)'}, lag {m.lag:g} s, "
            f"dead band {m.dead_band:g} N, {m.allocation} allocation"
            + (f" {' > '.join(m.priority)}" if m.allocation == "priority" else "")
        )
    )
    for ax, (lo, hi) in _force_limits(v).items():
        console.print(f"  {ax} alone: {lo:.4g} .. {hi:.4g} {'N m' if ax == 'N' else 'N'}")


def _force_limits(v) -> dict:
    """What the thrusters can give on each demanded axis alone (ThrusterModel.force_limits)."""
    return v.thrusters.force_limits(allocation_matrix(v))


# -------------------------------------------------------------------- simulate
@cli.command(short_help="Simulate one controller and print its figures (and plots).")
@click.argument("subsystem", type=Checked(SUBSYSTEM))
@click.option(
    "--params",
    "params",
    required=True,
    type=declared("--params"),
    help="Design parameters: zeta_s,omega_ns (surge); h_h1,h_h2,h_h3 (heading); "
    "h_d1,h_d2,h_d3,h_d4 (diving). Use --params=-0,-39,-40 for negatives.",
)
@option("--signal", default="schedule", show_default=True)
@click.option("--smooth", is_flag=True, help="Pass the reference through the smoothing filter.")
@click.option(
    "--omega-o",
    default=2.0,
    show_default=True,
    type=declared("--omega-o"),
    help="Smoothing filter omega_o.",
)
@options("--eta", "--phi")
@click.option(
    "--dt",
    default=refmod.DEFAULT_DT,
    show_default=True,
    type=declared("--dt"),
    help="Controller sample interval (s).",
)
@click.option(
    "--substeps",
    default=1,
    show_default=True,
    type=declared("--substeps"),
    help="Plant integration steps per dt.",
)
@click.option("--method", default="rk4", show_default=True, type=declared("--method"))
@click.option(
    "--duration",
    default=None,
    type=declared("--duration"),
    help="Duration (s); default 30 for the schedule, 10 for test signals.",
)
@options(option("--desired", default="paper", show_default=True), "--vehicle", "--thrusters")
@click.option(
    "--current",
    default=None,
    metavar="V_N,V_E,V_D",
    type=declared("--current"),
    help="Constant ocean current in the NED frame (m/s), e.g. --current=-0.2,0,0.",
)
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=OutputPath(directory=True),
    help="Write trajectory.csv and response.png/.svg/.pdf here.",
)
@options("--controller", "--antiwindup", "--tracking-time", "--bound-switching", "--json")
def simulate(
    subsystem,
    params,
    signal,
    smooth,
    omega_o,
    eta,
    phi,
    dt,
    substeps,
    method,
    duration,
    desired,
    vehicle_file,
    thrusters,
    current,
    out_dir,
    controller,
    antiwindup,
    tracking_time,
    bound_switching,
    as_json,
):
    """Simulate one controller of SUBSYSTEM (surge, heading, diving) and print its figures."""
    check_sliding_mode(subsystem)
    check_smoothing(smooth)
    check_samples(signal, duration, dt)
    v = vehicle_option(vehicle_file, thrusters)
    # the controller a tuned study names (--controller, --antiwindup, ...), checked as a
    # study's configuration is
    ctl = None
    if (controller, antiwindup, tracking_time, bound_switching) != (None, None, None, False):
        over = controller_overrides(subsystem, controller, antiwindup, bound_switching)
        ctl = with_overrides(
            search.default_config(subsystem),
            {**over, "tracking_time": tracking_time, "vehicle": v},
        )
    lag = 0.0 if ctl is None else ctl.design_lag
    if lag == 0.0 and subsystem != "surge":  # one number too many: the lag-aware design's count
        names = param_names(subsystem, v)
        full = names == PARAM_NAMES[subsystem]  # a reduced vehicle has its own refusal
        if full and np.ndim(params) == 1 and len(params) == len(names) + 1:
            raise invalid(
                "params",
                tuple(params),
                f"{len(names)} numbers ({', '.join(names)}); {len(names) + 1} are the "
                "lag-aware design's: add --controller lag-aware (on a vehicle with a thrust lag)",
            )
    params = check_params(subsystem, params, v, lag)
    settings = Settings(dt=dt, substeps=substeps, method=method, desired=desired)
    ref = refmod.make(signal, subsystem, dt=dt, duration=duration, smooth=smooth, omega_o=omega_o)
    check_trajectory(subsystem, ref, v.thruster_names)
    env = Environment(current=None if current is None else list(current))
    design = design_candidates(
        v,
        subsystem,
        params,
        antiwindup="none" if ctl is None else ctl.antiwindup,
        tracking_time=None if ctl is None else ctl.tracking_time,
        lag=lag,
    )
    res = simulate_one(
        v,
        subsystem,
        params,
        ref,
        eta=eta,
        phi=phi,
        settings=settings,
        record=1,
        environment=env,
        design=design,
        bound_switching=bool(ctl is not None and ctl.bound_switching),
    )
    summary = res.summary(0)
    if subsystem != "surge":
        summary["design_reason"] = design.reason(0)
        summary["k"] = design.k[0].tolist()
        summary["h"] = design.h[0].tolist()
    title = f"{subsystem} {signal}{' (smoothed)' if smooth else ''}"
    out = {
        "subsystem": subsystem,
        "params": params[0].tolist(),
        "signal": signal,
        "smoothed": smooth,
        "eta": eta if subsystem != "surge" else None,
        "phi": phi if subsystem != "surge" else None,
        "dt": dt,
        "duration": float((ref.steps - 1) * dt),
        "vehicle": v.name,
        "thrusters": "ideal" if v.thrusters is None else v.thrusters.to_dict(),
        "current": current,
        "controller": "lag-aware"
        if lag > 0
        else ("antiwindup" if ctl and ctl.antiwindup != "none" else "paper"),
        "antiwindup": None if ctl is None else ctl.antiwindup,
        **summary,
    }
    if out_dir and res.status[0] != Status.DESIGN_FAILED:
        how = out["controller"] + (
            f" controller, {v.thrusters.curve or 'custom'} thrusters"
            if v.thrusters is not None
            else " controller, ideal thrusters"
        )
        out["files"] = _write_response(
            Path(out_dir),
            res.trajectory(0),
            subsystem,
            f"{title}, params {params[0].tolist()}, {how}",
        )
    if as_json:
        emit_json(out)
    if res.status[0] == Status.DESIGN_FAILED:
        # A set that cannot be designed is bad input for a single simulation.
        shown = search.format_values(params[0], negative=None, short=True)
        raise DesignError(f"--params = {shown}: design failed: {summary.get('design_reason')}")
    if as_json:
        return
    t = Table(title=f"{subsystem} on {signal}{' (smoothed)' if smooth else ''}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("status", Status(int(res.status[0])).text)
    t.add_row("sum of |e| over samples (sae)", f"{summary['sae']:.6g}")
    t.add_row("integral of |e| (iae = sae dt)", f"{summary['iae']:.6g}")
    t.add_row("responsiveness eq. (10) %", f"{summary['responsiveness']:.4g}")
    t.add_row(
        "  excluded near-zero samples", f"{summary['excluded_samples']} of {summary['samples']}"
    )
    t.add_row("normalised responsiveness %", f"{summary['normalised_responsiveness']:.4g}")
    t.add_row("peak |f_i| (N)", ", ".join(f"{x:.4g}" for x in summary["peak_thrust"]))
    t.add_row(
        "total variation of f_i (N)",
        ", ".join(f"{x:.4g}" for x in summary["thrust_total_variation"]),
    )
    if v.thrusters is not None:
        t.add_row(
            "time in saturation (s: the limits cut the demand)",
            f"{summary['time_in_saturation']:.4g}",
        )
    _show(t)
    for f in out.get("files", []):
        console.print(f"wrote {f}")


def _write_response(d: Path, tr: dict, subsystem: str, label: str) -> list[str]:
    """``trajectory.csv`` and ``response.png`` (and its other formats) of one simulated
    trajectory in ``d``: the files written."""
    d.mkdir(parents=True, exist_ok=True)
    cols = trajectory_columns(subsystem, tr["thrusters"]) + tuple(
        c for c in tr if c.endswith("_applied")
    )
    rows = ([f"{x:.10g}" for x in row] for row in zip(*(tr[c] for c in cols)))
    _write_csv(d / "trajectory.csv", cols, rows)
    tracked = {"surge": "u", "heading": "psi", "diving": "z_n"}[subsystem]
    png = Path(plot_response([(label, tr)], d / "response.png", tracked=tracked))
    return [str(d / "trajectory.csv")] + [
        str(png.with_suffix(f".{ext}")) for ext in active_output().formats
    ]


# ---- reproduce (report) ----
@cli.command(short_help="Reproduce the paper: Tables 1-3, Fig. 2, a report.")
@click.option(
    "--out",
    "out_dir",
    default="auvtune-report",
    show_default=True,
    type=OutputPath(directory=True),
    help="Directory for report.html, report.md, results.json, the databases (results.db, "
    "robust.db; explain.db with --explain) and figures.",
)
@option("--vehicle")
@click.option(
    "--quick",
    is_flag=True,
    help="Coarser grids for a fast look (figures indicative only, as 100 dpi PNG only: the "
    "full run writes each as a 200 dpi PNG, an SVG and a PDF).",
)
@options("--eta", option("--phi", help="SMC boundary layer phi (default 1)."))
@click.option(
    "--explain",
    is_flag=True,
    help="Also search the assumptions the paper leaves open (mass, eta, phi, test signals, "
    "desired states, eq. (10)'s exclusion, model, integrator) for the sets that best explain "
    "its Table 3, kept in explain.db and resumed there (its size and time in the pre-flight; "
    "data/explain.toml).",
)
def reproduce(out_dir, vehicle_file, quick, eta, phi, explain):
    """Reproduce the paper's Tables 1-3 and Fig. 2, and its controllers on T200 thrusters over
    32 scenarios, and write a report beside the paper's numbers."""
    v = load_vehicle(vehicle_file)
    if explain:
        check_search_db(Path(out_dir) / "explain.db")  # before the pre-flight's timing
        for line in report.explain_plan_lines(report.explain_plan(vehicle=v, calibrate=True)):
            _say_err(line)
    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task("starting", total=None)
        plain = _PlainLog()

        def progress(stage, frac):
            bar.update(task, description=stage)
            plain.stage(stage)

        try:
            res = report.reproduce(
                out_dir, v, quick=quick, progress=progress, eta=eta, phi=phi, explain=explain
            )
        except KeyboardInterrupt as exc:
            dbs = ["results.db", "robust.db"] + (["explain.db"] if explain else [])
            _stop_sweep(exc, *(Path(out_dir) / d for d in dbs))
        except StudyMismatchError as exc:
            # reproduce names its studies itself: what the user can change is the folder
            raise StudyMismatchError(
                str(exc).replace(
                    "(use another --study name or --db)",
                    f"(--out {str(out_dir)!r} holds a reproduction by another configuration or "
                    "version of auvtune: give another --out, or remove that folder)",
                )
            ) from None
    paper = res["paper"]
    if res.get("table1", {}).get("rows"):
        t = Table(title="Table 1: fit % on synthetic logs, ours / paper, and the true values")
        for c in (
            "motion",
            "sim (initial)",
            "nlgreyest",
            "pem",
            "true values in the 95 % intervals",
        ):
            t.add_column(c, justify="left" if c == "motion" else "right")
        for r in res["table1"]["rows"]:
            fits = [
                f"{r['fit_mean'][k]:.1f} / {r['paper_fit'][k]:.1f}"
                for k in ("sim", "nlgreyest", "pem")
            ]
            held = "; ".join(
                f"{'nlgreyest' if m == 'sim' else m} {sum(c.values())} of {len(c)}"
                for m, c in r["covered"].items()
            )
            t.add_row(r["motion"], *fits, held)
        _show(t)
    t = Table(
        title="Table 2: our optimum under the reading closest to the paper's row (the same "
        "optimum, else the nearest error) vs the paper's"
    )
    for c in ("controller", "reading", "ours", "min error", "paper", "paper error"):
        t.add_column(c)
    for sub in SUBSYSTEMS:
        r = res["table2"][sub]
        t.add_row(
            sub,
            r["reading"],
            report.fmt_params(r["params"]),
            report.fmt(r["error"], 4),
            report.fmt_params(paper["table2"][sub]["params"]),
            f"{paper['table2'][sub]['error']:.2f}",
        )
    _show(t)
    t = Table(title="Table 3: responsiveness R_t % on the combined vehicle, ours / paper")
    t.add_column("controller")
    for s in report.SIGNALS:
        t.add_column(s, justify="right")
    for sub in SUBSYSTEMS:
        for kind in ("raw", "smoothed"):
            t.add_row(
                f"{sub} ({kind})",
                *[
                    f"{report.fmt(res['table3'][sub][kind][s])} / "
                    f"{paper['table3'][sub][kind][s]:.2f}"
                    for s in report.SIGNALS
                ],
            )
    _show(t)
    for f in res["findings"]:
        mark = "[green]holds[/green]" if f["holds"] else "[red]does not hold[/red]"
        console.print(f"{f['claim']}: {mark} ({f['evidence']})")
    t = Table(title="Time per stage")
    t.add_column("stage")
    t.add_column("s", justify="right")
    for k, val in res["timing"].items():
        t.add_row(k, f"{val:.2f}")
    _show(t)
    console.print(f"report: {Path(out_dir) / 'report.html'}")


# ---- tune / results (search) ----
def _parse_grids(items, subsystem: str) -> tuple[dict, dict]:
    """Repeated ``NAME=START:STOP:STEP`` -> (design-parameter grids, extra searched parameters)."""
    # the lag-aware design's names too: the study refuses the extra one without it
    names = LAG_AWARE_NAMES.get(subsystem, PARAM_NAMES[subsystem])
    extras = search.SEARCHABLE["surge" if subsystem == "surge" else "smc"]
    params, extra = {}, {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        if not sep:
            raise invalid("--grid", item, "NAME=START:STOP:STEP")
        if name not in names and name not in extras:
            raise ValidationError(
                f"--grid {name}: unknown parameter of {subsystem}: expected one of "
                f"{', '.join(names + tuple(extras))}"
            )
        triple = read_list(f"--grid {name}", spec, OPTIONS["--grid"], sep=":")
        (params if name in names else extra)[name] = triple
    return params, extra


def _grid_overrides(subsystem: str, range_, grids) -> dict:
    """The search-config overrides of --range and --grid (None: the study's)."""
    params, extra = _parse_grids(grids, subsystem)
    return {"range": range_, "params": params or None, "search": extra or None}


def _paper_line(cfg, negative: bool) -> str | None:
    t2 = cfg.table2
    if not t2:
        return None
    return (
        f"paper (Table 2): {t2['error']:g} at "
        f"{search.format_params(cfg.names, t2['params'], negative)}"
    )


def _param_cells(study, tr) -> tuple[str, str]:
    """Column header (the parameter names, Table 2's form) and a trial's values (and searched
    extras)."""
    names, _, values = tr.label(study.negative).partition(" = ")
    if tr.extras and study.config.grid.search:
        values += "  " + ", ".join(
            f"{n}={search.format_value(v, None, short=True)}"
            for n, v in tr.extras.items()
            if n in study.config.grid.search
        )
    return names, values


def _ranking_table(study, k: int, level: int | None = None) -> Table:
    cfg = study.config
    error = "sum of |e| over samples" if cfg.error == "sum" else "integral of |e| (sum x dt)"
    title = (
        f"{study.name}: {cfg.subsystem}, error = {error}"
        f", {'smoothed' if cfg.reference.smooth else 'raw'} {cfg.reference.signal}"
    )
    if cfg.robust is not None:
        title += f"; {cfg.robust.label} over {cfg.robust.scenarios.size} scenarios"
    trials = list(study.top(k, level=level))
    head = _param_cells(study, trials[0])[0] if trials else "parameters"
    levels = len(study.levels) > 1 if hasattr(study, "levels") else True
    cols = ["rank", head, "error", "sae", "iae", "R_t %", "peak |f| N"] + (
        ["level"] if levels else []
    )
    rows = [
        [
            str(i),
            escape(_param_cells(study, tr)[1]),
            f"{tr.error:.6g}",
            f"{tr.sae:.6g}",
            f"{tr.iae:.6g}",
            "-" if tr.responsiveness is None else f"{tr.responsiveness:.2f}",
            "-" if tr.thrust_peak is None else f"{tr.thrust_peak:.4g}",
            str(tr.level),
        ][: len(cols)]
        for i, tr in enumerate(trials, 1)
    ]
    return _table(title, cols, rows, left=head)


def _table(title: str, cols, rows, left: str) -> Table:
    """A rich table whose values never get cut: each column at least as wide as its longest
    value (headers may wrap on a narrow terminal)."""
    t = Table(title=title)
    for j, c in enumerate(cols):
        t.add_column(
            escape(c),
            justify="left" if c == left else "right",
            min_width=max([len(r[j]) for r in rows] + [1]),
        )
    for r in rows:
        t.add_row(*r)
    return t


def _fast_edges(study, best, edges: list[str]) -> list[str]:
    """The edges of ``edges`` at the fast end of an ideal-thruster study's range: the most
    negative eigenvalue (heading, diving) or the largest omega_ns (surge)."""
    cfg = study.config
    if cfg.vehicle.thrusters is not None or cfg.robust is not None:
        return []
    out = []
    for name, v, ax in zip(cfg.names, best.params, cfg.axes(cfg.grid.accuracy)):
        text = next((e for e in edges if e.startswith(f"{name} = ")), None)
        if text is None or name == "zeta_s":
            continue
        far = max(ax.lo, ax.hi, key=abs)
        if abs(v - far) <= 1e-9 * max(1.0, abs(far)):
            out.append(text)
    return out


def _print_study(study, k: int, level: int | None = None) -> None:
    c = study.counts()
    _show(_ranking_table(study, k, level))
    _say(
        f"candidates {c['candidates']:,} of {c['expected']:,}"
        f"{'' if c['complete'] else ' (incomplete: run tune again to resume)'}; ok {c['ok']:,}, "
        f"design failed {c['failed']:,}, diverged {c['diverged']:,}"
        + (
            f", pruned {c['pruned']:,} (stopped once worse than the best "
            f"{study.config.prune}: their errors are lower bounds)"
            if c["pruned"]
            else ""
        )
        + f"; left out by the constraint {c['excluded']:,}; {study.seconds:.1f} s of compute"
    )
    b = study.best()
    if b is None:
        _say("[red]no candidate succeeded[/red]")
        # why: the commonest reasons among the first failures stored
        why = collections.Counter(
            t.reason for t in itertools.islice(study.trials(), 10_000) if t.reason
        )
        for reason, n in why.most_common(3):
            _say(f"  {n:,} x {escape(reason)}")
        return
    shown = study.top(k, level)
    errs = [t.error for t in shown if t.error is not None]
    if len(errs) > 1 and study.refinement() and max(errs) - min(errs) <= 5e-7 * abs(min(errs)):
        _say(
            f"the {len(errs)} best agree to 6 digits ({min(errs):.6g}): the refinement has "
            "converged: their parameters differ by less than the error can tell apart"
        )
    edges = study.edges(b)
    fast = _fast_edges(study, b, edges)
    slow = [e for e in edges if e not in fast]
    if fast:
        _say(
            f"optimum at the fast end of its range: {escape('; '.join(fast))}: on ideal "
            "thrusters the error has no effort term, so the fastest design tends to win and a "
            "wider range moves the optimum with its edge until the sample interval stops it; "
            + escape(
                "what bounds it on a vehicle is the thrust it has (a [thruster_model] in the "
                "vehicle file, or `auvtune robust`)"
            )
        )
    if slow:
        _say(
            f"[yellow]optimum on the edge of its range[/yellow]: {escape('; '.join(slow))}: "
            "the range may be too small to contain the optimum"
        )
    ref = study.refinement()
    if ref:
        for lv in ref["levels"]:
            if lv["best_params"] is None:
                best = "-"
            else:
                shown = search.format_params(study.config.names, lv["best_params"], study.negative)
                best = f"{shown}  {lv['best_error']:.6g}"
            _say(
                f"level {lv['level']} ({lv['kind']}, accuracy {lv['accuracy']:g}, {lv['count']:,} "
                f"candidates): {escape(best)}"
            )
        if "gap" in ref:
            same = (
                "found the exhaustive optimum"
                if ref["found_exhaustive_optimum"]
                else "missed the exhaustive optimum"
            )
            _say(
                f"refinement {same}: gap {ref['gap']:.3g} ({ref['refined_best_error']:.6g} vs "
                f"{ref['exhaustive_best_error']:.6g})"
            )
    line = _paper_line(study.config, study.negative)
    if line:
        _say(escape(f"ours: {b.error:.4g} at {b.label(study.negative)}   {line}"))


#: How the tables name each thrust effort measure.
EFFORT_LABELS = {"int_sq": "integral f^2 (N^2 s)", "tv": "total variation (N)"}


def _print_pareto(study, effort=None, level=None) -> None:
    """The Pareto front of error against thrust effort, ascending error."""
    front = study.pareto(effort, level)
    eff = study.effort(effort)
    label = EFFORT_LABELS[eff]
    head = _param_cells(study, front[0])[0] if front else "parameters"
    rows = [
        [
            escape(_param_cells(study, tr)[1]),
            f"{tr.error:.6g}",
            f"{getattr(tr, EFFORT_COLUMN[eff]):.6g}",
            "-" if tr.thrust_peak is None else f"{tr.thrust_peak:.4g}",
            "-" if tr.responsiveness is None else f"{tr.responsiveness:.2f}",
        ]
        for tr in front
    ]
    t = _table(
        f"{study.name}: Pareto front, error against thrust effort ({len(front)} candidates)",
        [head, "error", f"effort: {label}", "peak |f| N", "R_t %"],
        rows,
        left=head,
    )
    _show(t)


def _print_weighted(study, weights, effort=None, level=None) -> None:
    """The best candidate by error + lambda x effort for each lambda."""
    rows = study.weighted(weights, effort, level)
    label = EFFORT_LABELS[study.effort(effort)]
    shown = [r for r in rows if r["trial"] is not None]
    head = _param_cells(study, shown[0]["trial"])[0] if shown else "parameters"
    t = _table(
        f"{study.name}: best by error + lambda x effort ({label})",
        ["lambda", head, "error", "effort", "error + lambda x effort"],
        [
            [f"{r['weight']:g}", escape(_param_cells(study, r["trial"])[1])]
            + [f"{r['trial'].error:.6g}", f"{r['effort']:.6g}", f"{r['objective']:.6g}"]
            for r in shown
        ],
        left=head,
    )
    _show(t)


@dataclasses.dataclass(frozen=True)
class StudyOptions:
    """What both searches may change in the study file's configuration (else Table 2's row):
    ``--study-file``, ``--accuracy``, ``--range``, ``--grid``, ``--error``, ``--smooth/--raw``
    (None: the study's)."""

    study_file: str | None
    accuracy: float | None
    range_: tuple | None
    grids: tuple[str, ...]
    error: str | None
    smooth: bool | None

    def config(self, subsystem: str):
        """The study file's configuration (its subsystem must be SUBSYSTEM) or Table 2's row."""
        if not self.study_file:
            return search.default_config(subsystem)
        cfg = search.load_config(self.study_file)
        if cfg.subsystem != subsystem:
            raise ValidationError(
                f"--study-file {self.study_file}: subsystem = {cfg.subsystem!r}: "
                f"expected {subsystem!r}"
            )
        return cfg

    def overrides(self, subsystem: str, **own) -> dict:
        """The keywords of ``StudyConfig.replace``: these options', a command's ``own``, then
        the grids'. The library checks the keywords in this order and refuses the first bad
        one: ``own`` keeps the order of the command's values."""
        return dict(
            accuracy=self.accuracy,
            error=self.error,
            smooth=self.smooth,
            **own,
            **_grid_overrides(subsystem, self.range_, self.grids),
        )


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """Where a search is stored and how it runs: ``--db``, ``--study``, ``--executor``,
    ``--scheduler``, ``--max-candidates``, ``--chunk-size``."""

    db: str
    study_name: str | None
    executor: str
    scheduler: str | None
    max_candidates: int | None
    chunk_size: int | None

    def check(self) -> None:
        """Refuse ``--executor dask`` without the scheduler's address."""
        if self.executor == "dask" and not self.scheduler:
            raise invalid(
                "--scheduler",
                self.scheduler,
                "ADDRESS (e.g. tcp://host:8786) with --executor dask",
            )


def _run_search(cfg, run: RunOptions, *, label: str, quiet: bool, preflight=(), levels=False):
    """Pre-flight (printed on stderr unless ``quiet``), then ``search.run_study`` behind a
    progress bar (candidates/s, ETA); Ctrl-C or SIGTERM says how to resume. Returns (study,
    plan)."""
    db = run.db
    try:
        check_database_path(db, create=True)
        search.check_study_name(cfg, db, run.study_name)
        limit = search.DEFAULT_MAX_CANDIDATES if run.max_candidates is None else run.max_candidates
        plan = search.make_plan(cfg, limit, chunk_size=run.chunk_size)
    except KeyboardInterrupt as exc:
        _stop(exc, "interrupted in the pre-flight: nothing was run")
    if not quiet:
        for line in [*preflight, *plan.lines()]:
            _say_err(escape(f"pre-flight: {line}"))
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]:>8,.0f} candidates/s"),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
        disable=quiet,
    ) as bar:
        task = bar.add_task(label, total=plan.candidates, rate=0.0)
        plain = _PlainLog() if not quiet else None
        exact = all(lp.exact for lp in plan.levels)

        def progress(p):
            desc = label
            if levels and not exact:
                # a refinement's count is known level by level: the bar follows the level,
                # the description says where in the plan it is
                desc += f" step {p.level + 1}/{p.levels}"
                if p.accuracy is not None:
                    desc += f" (accuracy {p.accuracy:g}"
                    desc += f", pass {p.passes})" if p.passes > 1 else ")"
                done, total = (p.level_done, p.level_total) if p.level_total else (p.done, p.done)
                bar.update(task, completed=done, total=total, rate=p.rate, description=desc)
                if plain is not None:
                    left = (total - done) / p.rate if p.rate > 0 else math.inf
                    plain.sweep(desc, done, total, left, f"; {p.done:,} in all")
                return
            bar.update(task, completed=p.done, total=p.total, rate=p.rate, description=desc)
            if plain is not None:
                plain.sweep(desc, p.done, p.total, p.eta)

        try:
            with _quiet_dask(run.executor == "dask"):
                study = search.run_study(
                    cfg,
                    db,
                    run.study_name,
                    executor=run.executor,
                    scheduler=run.scheduler,
                    chunk_size=run.chunk_size,
                    progress=progress,
                    notice=lambda text: _say_err(escape(text)),
                    plan=plan,
                )
        except KeyboardInterrupt as exc:
            _stop_sweep(exc, db)
    return study, plan


@contextlib.contextmanager
def _quiet_dask(on: bool):
    """distributed's own log off while a sweep runs on it: a scheduler lost mid-run is one
    line from the executor, not that line after distributed's reconnection tracebacks."""
    if on:
        import distributed  # noqa: F401  (its loggers exist, with the levels it gives them)
    names = {n for n in logging.root.manager.loggerDict if n.split(".")[0] == "distributed"}
    logs = [logging.getLogger(n) for n in sorted(names | {"distributed"})] if on else []
    before = [log.level for log in logs]
    for log in logs:
        log.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for log, level in zip(logs, before):
            log.setLevel(level)


def _stop_sweep(exc: KeyboardInterrupt, *dbs) -> None:
    """Answer an interrupted sweep: where its finished chunks are, and how to resume."""
    where = (
        ", ".join(str(d) for d in dbs[:-1]) + f" and {dbs[-1]}" if len(dbs) > 1 else str(dbs[0])
    )
    _stop(exc, f"interrupted: every finished chunk is in {where}; run the same command to resume")


def _table2_defaults() -> str:
    """The per-subsystem defaults of tune (Table 2's rows, read from the packaged study
    files), for its help's epilog."""
    lines = ["\b", "Defaults (Table 2's rows):"]
    for sub in ("surge", "heading", "diving"):
        c = search.default_config(sub)
        g, rf = c.grid, c.refine
        lo, hi = g.range
        grid = f"accuracy {g.accuracy:g} over {lo:g}..{hi:g}"
        if rf is not None:
            grid += f" (refined from {rf.coarse:g})"
        ref = "smoothed" if c.reference.smooth else "raw"
        error = "bare sum" if c.error == "sum" else "integral"
        smc = "" if sub == "surge" else f", eta {c.eta:g}, phi {c.phi:g}"
        lines.append(f"  {sub}: {grid}; error: {error} on the {ref} schedule{smc}")
    lines.append(f"  all: dt {search.default_config('surge').settings.dt:g} s, RK4")
    return "\n".join(lines)


class _Table2Epilog(_Command):
    """A command whose help ends with :func:`_table2_defaults`, read when the help is shown
    (not on every start of the command line)."""

    def format_epilog(self, ctx, formatter):
        self.epilog = _table2_defaults()
        super().format_epilog(ctx, formatter)


@cli.command(
    cls=_Table2Epilog, short_help="Brute-force search of a controller's design parameters."
)
@click.argument("subsystem", type=Checked(SUBSYSTEM))
@options("--accuracy", "--range")
@click.option(
    "--enumerate",
    "mode",
    default=None,
    type=declared("--enumerate"),
    help="Sets of distinct values, ordered tuples, or sets with repeats.",
)
@click.option(
    "--constraint",
    default=None,
    type=declared("--constraint"),
    help="zero: only eigenvalue sets with exactly one zero (default for SMC); none: all, "
    "refusals recorded.",
)
@options("--grid", "--error", "--smooth", "--signal")
@click.option("--duration", default=None, type=Checked(NUMBER), help="Reference duration (s).")
@click.option("--omega-o", default=None, type=Checked(NUMBER), help="Smoothing filter omega_o.")
@option("search --eta")
@click.option("--phi", default=None, type=Checked(NUMBER), help="SMC boundary layer phi.")
@option("--desired")
@click.option("--dt", default=None, type=Checked(NUMBER), help="Controller sample interval (s).")
@option("--vehicle")
@option("--refine")
@option("--no-refine")
@click.option(
    "--keep", default=None, type=Checked(INTEGER), help="Refinement: best cells refined per level."
)
@click.option(
    "--moves",
    default=None,
    type=Checked(INTEGER),
    help="Refinement: re-centrings per step while the best moves (default 3).",
)
@click.option(
    "--verify",
    is_flag=True,
    help="Refinement: also run the complete fine grid and report the gap.",
)
@click.option(
    "--prune",
    default=None,
    type=Checked(INTEGER),
    metavar="K",
    help="Stop a candidate once its running error passes the K-th best finished one of its "
    "level (stored as pruned, its error a lower bound): the best K are those of a full run. "
    "Default: every candidate runs to the end.",
)
@options(
    "--controller",
    "--antiwindup",
    "--tracking-time",
    "--bound-switching",
    option("--thrusters", help=f"{THRUSTERS_HELP}, or the study file's vehicle's, else ideal)."),
    "--study-file",
    "--db",
    "--study",
    "--executor",
    "--scheduler",
    "--max-candidates",
    "--chunk-size",
    "--json",
)
@gathered(opts=StudyOptions, run=RunOptions)
def tune(
    subsystem,
    mode,
    constraint,
    signal,
    duration,
    omega_o,
    eta,
    phi,
    desired,
    dt,
    vehicle_file,
    refine,
    no_refine,
    keep,
    moves,
    verify,
    prune,
    controller,
    antiwindup,
    tracking_time,
    bound_switching,
    thrusters,
    opts,
    run,
    as_json,
):
    """Brute-force search of SUBSYSTEM's design parameters (the paper's steps 1-11), stored
    in --db.

    Defaults are Table 2's rows. Running the same command again resumes the study.
    """
    check_sliding_mode(subsystem)
    if refine is not None and no_refine:
        raise invalid("--refine", refine, "either --refine or --no-refine, not both")
    run.check()
    cfg = opts.config(subsystem)
    over = opts.overrides(
        subsystem,
        enumerate=mode,
        constraint=constraint,
        signal=signal,
        duration=duration,
        omega_o=omega_o,
        eta=eta,
        phi=phi,
        desired=desired,
        dt=dt,
        vehicle=vehicle_file
        if thrusters is None
        else vehicle_option(vehicle_file, thrusters, default=cfg.vehicle),
        prune=prune,
        **controller_overrides(subsystem, controller, antiwindup, bound_switching),
        tracking_time=tracking_time,
    )
    if no_refine:
        over["refine"] = None
    elif refine is not None:
        over["refine"] = refine
    cfg = with_overrides(cfg, over)
    if thrusters not in (None, "ideal"):  # Table 2's figures are the ideal vehicle's
        cfg = dataclasses.replace(cfg, table2=None)
    if keep is not None or moves is not None or verify:
        cfg = cfg.replace(keep=keep, moves=moves, verify=True if verify else None)
    check_smoothing(cfg.reference.smooth)
    check_samples(cfg.reference.signal, cfg.reference.duration, cfg.settings.dt)
    study, plan = _run_search(cfg, run, label=subsystem, quiet=as_json, levels=True)
    if as_json:
        emit_json({**study.summary(), "db": str(run.db), "preflight": plan.as_dict()})
        return
    _print_study(study, 10)
    _say(escape(f"this run: {study.describe_run()}; study {study.name!r} in {run.db}"))


#: Columns of ``results --csv`` after the parameters' (``pcols``).
CSV_EXTRAS = ("eta", "phi", "omega_o", "tracking_time")
CSV_FIGURES = ("sae", "iae", "responsiveness", "normalised_responsiveness", "excluded_samples")
CSV_THRUST = ("thrust_peak", "thrust_tv", "thrust_int_sq")


def _csv_rows(studies, level, same: bool, width: int):
    """Every trial of ``studies`` as a row of ``results --csv``."""

    def blank(v):
        return "" if v is None else v

    for s in studies:
        pad = [] if same else [""] * (width - len(s.config.names)) + [" ".join(s.config.names)]
        for tr in s.trials(level):
            yield [
                s.name,
                tr.level,
                tr.index,
                *tr.params,
                *pad,
                *[tr.extras.get(x, "") for x in CSV_EXTRAS],
                *[blank(getattr(tr, f)) for f in CSV_FIGURES],
                tr.status,
                tr.reason or "",
                *[blank(getattr(tr, f)) for f in CSV_THRUST],
            ]


def _export_csv(path, studies, level) -> int:
    """``results --csv``: one header (the parameters' own names, or p1, p2, .. and a names column
    when the studies differ), every trial; returns the rows written."""
    same = len({s.config.names for s in studies}) == 1
    width = max(len(s.config.names) for s in studies)
    pcols = (
        list(studies[0].config.names) if same else [f"p{j + 1}" for j in range(width)] + ["names"]
    )
    header = [
        "study",
        "level",
        "index",
        *pcols,
        *CSV_EXTRAS,
        *CSV_FIGURES,
        "status",
        "reason",
        *CSV_THRUST,
    ]
    return _write_csv(path, header, _csv_rows(studies, level, same, width))


def _check_level(studies, level: int | None) -> None:
    """Refuse a --level that a study does not have, naming the levels it has: ``studies``
    as ``(name, levels)`` pairs."""
    if level is None:
        return
    for name, levels in studies:
        have = [lv.level for lv in levels]
        if level not in have:
            listed = ", ".join(map(str, have)) if have else "none"
            raise invalid("--level", level, f"a level of study {name!r} (it has: {listed})")


def _results_of_searches(db, infos, k, level, csv_file, pareto, weights, as_json) -> None:
    """``results`` on a database of assumption searches: each one's best sets."""
    for opt, given in (("--pareto", pareto), ("--weights", weights)):
        if given:
            raise invalid(
                opt,
                given,
                f"a study of controllers ({db} holds a search of the paper's open "
                "assumptions, ranked by its distance to the paper only)",
            )
    with search.SQLiteStore(db, create=False) as st:
        _check_level([(info.name, st.levels(info.id)) for info in infos], level)
        n = 0
        if csv_file:
            names = list(ASSUMPTIONS)
            rows = (
                [
                    info.name,
                    r["level"],
                    r["idx"],
                    *(r["assumptions"][a] for a in names),
                    r["distance"],
                    r["status"],
                ]
                for info in infos
                for r in stored_sets(st, info.id, level)
            )
            header = ["study", "level", "index", *names, "distance", "status"]
            n = _write_csv(csv_file, header, rows)
        ranked = {info.name: ranked_sets(st, info.id, k, level) for info in infos}
        counts = {info.name: st.counts(info.id, table="assumption_sets") for info in infos}
    if as_json:
        emit_json(
            {
                "searches": [
                    {"name": name, "sets": counts[name], "top": top}
                    for name, top in ranked.items()
                ],
                **({"csv": csv_file, "rows": n} if csv_file else {}),
            }
        )
        return
    for name, top in ranked.items():
        c = counts[name]
        _show(
            _table(
                f"{name}: the paper's open assumptions, the sets nearest to the paper",
                ["rank", "assumptions", "distance (points)", "status", "level"],
                [
                    [
                        str(i),
                        escape(set_text(r["assumptions"])),
                        f"{r['distance']:.4g}",
                        r["status"],
                        str(r["level"]),
                    ]
                    for i, r in enumerate(top, 1)
                ],
                left="assumptions",
            )
        )
        _say(
            f"sets {c['total']:,}; partial {c['partial']:,} (a figure not computed counts "
            "as a penalty); the report's section says what each assumption closes"
        )
    if csv_file:
        _say(f"wrote {n:,} rows to {csv_file}")


@cli.command(short_help="Rank a study's candidates by error; CSV, Pareto front.")
@click.option(
    "--db",
    required=True,
    help="Results database written by `auvtune tune` or `robust` (and by `reproduce`: "
    "results.db, robust.db, explain.db).",
)
@options(option("--study", help="Study name (default: every study in the database)."), "--top")
@click.option(
    "--level", default=None, type=declared("--level"), help="Only this refinement level."
)
@click.option(
    "--csv",
    "csv_file",
    default=None,
    type=OutputPath(),
    help="Export every trial here.",
)
@click.option(
    "--pareto",
    is_flag=True,
    help="Also print the Pareto front of error against thrust effort.",
)
@click.option(
    "--effort",
    default=None,
    type=declared("--effort"),
    help="Effort of --pareto: integral of f^2 or total variation (default: the study's, else "
    "int_sq).",
)
@click.option(
    "--weight",
    "weights",
    multiple=True,
    type=Checked(Real(lo=0.0)),
    metavar="LAMBDA",
    help="Also the best candidate by error + LAMBDA x effort (--effort; repeat for a sweep; "
    "0 is the paper's objective). LAMBDA is in the error's unit per the effort's: per N^2 s "
    "for int_sq, per N for tv.",
)
@option("--json")
def results(db, study_name, k, level, csv_file, pareto, effort, weights, as_json):
    """Rank a study's candidates ascending by error (the paper's step 11) and export its trials; a
    search of the paper's open assumptions (`reproduce --explain`): its sets by distance."""
    sets = stored_searches(db, study_name)
    if sets:
        _results_of_searches(db, sets, k, level, csv_file, pareto, weights, as_json)
        others = [] if study_name else [s.name for s in search.list_studies(db)]
        if others:  # a file written through the API can hold both kinds
            _say_err(
                f"{db} also holds {len(others)} "
                f"{'study' if len(others) == 1 else 'studies'} of controllers "
                f"({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}): "
                "--study NAME ranks one"
            )
        return
    studies = [search.load_study(db, study_name)] if study_name else search.list_studies(db)
    if not studies:
        raise ValidationError(
            f"--db = {db!r}: no study: expected a database written by `auvtune tune`"
        )
    # one snapshot: a sweep writing meanwhile does not make the counts and the ranking of
    # two different moments
    with studies[0].store.snapshot():
        _print_results(studies, k, level, csv_file, pareto, effort, weights, as_json)


def _print_results(studies, k, level, csv_file, pareto, effort, weights, as_json) -> None:
    _check_level([(s.name, s.levels) for s in studies], level)
    n = _export_csv(csv_file, studies, level) if csv_file else 0
    if as_json:
        emit_json(
            {
                "studies": [
                    {
                        **s.summary(),
                        "top": [t.as_dict() for t in s.top(k, level)],
                        **(
                            {"pareto": [t.as_dict() for t in s.pareto(effort, level)]}
                            if pareto
                            else {}
                        ),
                        **(
                            {
                                "weighted": [
                                    {**w, "trial": w["trial"] and w["trial"].as_dict()}
                                    for w in s.weighted(weights, effort, level)
                                ]
                            }
                            if weights
                            else {}
                        ),
                    }
                    for s in studies
                ],
                **({"csv": csv_file, "rows": n} if csv_file else {}),
            }
        )
        return
    for s in studies:
        _print_study(s, k, level)
        if pareto:
            _print_pareto(s, effort, level)
        if weights:
            _print_weighted(s, weights, effort, level)
    if csv_file:
        _say(f"wrote {n:,} rows to {csv_file}")


# ---- identify / experiment (sysid) ----
def _sysid_pairs(items, option: str, parse) -> dict:
    """``NAME=VALUE`` options (repeatable, or comma-separated) into a dict."""
    out = {}
    for item in items:
        for part in str(item).split(","):
            if not part.strip():
                continue
            name, eq, value = part.partition("=")
            if not eq or not name.strip():
                raise invalid(option, part, "NAME=VALUE")
            out[name.strip()] = parse(value.strip(), f"{option} {name.strip()}")
    return out


def _sysid_number(text: str, field: str) -> float:
    """A number for the identification to check (it names the parameter when it refuses)."""
    return check(field, _read(text, NUMBER), NUMBER)


def _sysid_range(text: str, field: str) -> tuple[float, float]:
    """``LOWER:UPPER``; an empty side (or -inf, inf) leaves it open."""
    lo, colon, hi = text.partition(":")
    if not colon:
        raise invalid(field, text, "LOWER:UPPER (e.g. N_rdot=-5:5)")
    return (
        float("-inf") if lo.strip() in ("", "-inf") else _sysid_number(lo, field),
        float("inf") if hi.strip() in ("", "inf") else _sysid_number(hi, field),
    )


@cli.command("experiment", short_help="Write a synthetic identification log of a model.")
@options(
    "--model",
    option(
        "--vehicle",
        help="The true vehicle (default: the paper's BlueROV, Table 1's final estimates).",
    ),
)
@click.option("--excitation", default="prbs", show_default=True, type=declared("--excitation"))
@click.option(
    "--duration",
    default=None,
    type=Checked(NUMBER),
    help="Seconds (default: the model's, 120).",
)
@click.option(
    "--rate", default=50.0, show_default=True, type=Checked(NUMBER), help="Sampling rate (Hz)."
)
@click.option(
    "--noise",
    default="realistic",
    show_default=True,
    help="Sensor noise std: 'realistic' (0.01 m/s, 0.01 rad/s, 0.5 deg, 1 cm), one number in SI "
    "units for every output, or OUTPUT=STD,...",
)
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=Checked(INTEGER),
    help="Seeds excitation and noise.",
)
@click.option(
    "--inputs",
    "inputs_kind",
    default="forces",
    show_default=True,
    type=declared("--inputs"),
    help="Log generalised forces, thrusts f1..f5 or T200 PWM pwm1..pwm5 (whole microseconds).",
)
@click.option(
    "--amplitude", multiple=True, metavar="INPUT=VALUE", help="Input amplitude (N or N m)."
)
@click.option(
    "--out",
    "out_file",
    required=True,
    type=OutputPath(),
    help="The log CSV to write.",
)
@option("--json")
def experiment_cmd(
    model,
    vehicle_file,
    excitation,
    duration,
    rate,
    noise,
    seed,
    inputs_kind,
    amplitude,
    out_file,
    as_json,
):
    """Write a synthetic log of MODEL: excitation, simulation, sensor noise (test
    identifiability first)."""
    amplitude = _sysid_pairs(amplitude, "--amplitude", _sysid_number)
    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    exp = sysid.experiment(
        m,
        v,
        excitation=excitation,
        duration=duration,
        rate=rate,
        noise=noise,
        seed=seed,
        amplitude=amplitude,
        pwm=inputs_kind == "pwm",
    )
    tr = exp.truth
    comments = [
        f"auvtune experiment: model {m.name} ({m.title}), {excitation}, {exp.samples} samples "
        f"at {rate:g} Hz, seed {seed}",
        f"vehicle: {v.name} ({v.source}); inputs {', '.join(m.inputs)} amplitude "
        + ", ".join(f"{k} = {a:g}" for k, a in tr["amplitude"].items()),
        "sensor noise std: " + ", ".join(f"{k} = {s:g}" for k, s in tr["noise_std"].items()),
        "true parameters: " + ", ".join(f"{k} = {val:g}" for k, val in tr["parameters"].items()),
    ]
    if m.overrides:
        comments.append(
            "model assumptions: " + ", ".join(f"{k} = {val:g}" for k, val in m.overrides.items())
        )
    sysid.write_log(
        out_file, exp, inputs=inputs_kind, forces=m.inputs, vehicle=v, comments=comments
    )
    info = {
        "out": out_file,
        "model": m.name,
        "samples": exp.samples,
        "rate": rate,
        "excitation": excitation,
        "seed": seed,
        "inputs": inputs_kind,
        "noise_std": tr["noise_std"],
        "true_parameters": tr["parameters"],
        "amplitude": tr["amplitude"],
    }
    if as_json:
        emit_json(info)
        return
    click.echo(
        f"wrote {out_file}: {m.title}, {excitation}, {exp.samples} samples at {rate:g} Hz, "
        f"noise " + ", ".join(f"{k} {s:g}" for k, s in tr["noise_std"].items())
    )


def _log_options(f):
    """The options that say how logs are read (identify, validate)."""
    for deco in reversed(
        [
            click.option(
                "--map",
                "maps",
                multiple=True,
                metavar="[FILE:]COL=FIELD[*FACTOR]",
                help="Which log column is which field (time, time_ns, f1..fn, pwm1..pwmn, "
                "cmd_surge.. and gain through the vehicle's mixer, X..N, u..r, z_n); COL[i]: "
                "element i of an array-valued column.",
            ),
            click.option(
                "--where",
                "wheres",
                multiple=True,
                metavar="COL=TEXT|COL>NUMBER",
                help="Use only the rows that pass (repeat: all must): COL=TEXT, COL!=TEXT, "
                "COL>NUMBER (>=, <, <=), e.g. mode=hold:DY, depth_m>0.2. Rows left out split "
                "the log like a gap.",
            ),
            click.option(
                "--derive-window",
                default=sysid.logs.DERIVE_WINDOW,
                show_default=True,
                type=Checked(NUMBER),
                help="Window (s) of the Savitzky-Golay derivative of an output the log lacks "
                "(r from psi, w from z_n).",
            ),
            click.option(
                "--dt",
                default=None,
                type=Checked(NUMBER),
                help="Grid interval for joining topic files (s).",
            ),
            click.option(
                "--max-gap",
                default=None,
                type=Checked(NUMBER),
                help="Split the log at gaps longer than this (s).",
            ),
        ]
    ):
        f = deco(f)
    return f


_DELAY_HELP = "Input delay: the vehicle acts on each command this much later (whole samples)."


#: An input delay (s): at most a minute (longer is a unit mistake).
_DELAY = Real(lo=0.0, hi=60.0, unit="s", desc="a delay in [0, 60] s, or auto")
_VALIDATE_DELAY = Real(lo=0.0, hi=60.0, unit="s", desc="a delay in [0, 60] s")


def _recorded_delay(v, model: str) -> float:
    """The input delay a vehicle file's identification of ``model`` found (0 if none)."""
    prov = v.provenance
    d = prov.get("input_delay_s", 0.0) if prov.get("model") == model else 0.0
    return float(d) if isinstance(d, (int, float)) and 0.0 <= d <= 60.0 else 0.0


def _log_notes(exps) -> list[str]:
    """What reading the logs did to them (rows left out or repeated, segments dropped,
    rates derived), each note once."""
    return list(dict.fromkeys(n for e in exps for n in e.notes))


def _say_log_notes(exps, what: str = "") -> None:
    for n in _log_notes(exps):
        _say_err(f"note{what}: {escape(n)}")


def _load_logs(logs, m, v, maps, wheres, derive_window, dt, max_gap, delay=0.0):
    return sysid.load_experiments(
        list(logs),
        list(maps),
        outputs=m.outputs,
        dt=dt,
        max_gap=max_gap,
        vehicle=v,
        where=list(wheres),
        derive_window=derive_window,
        delay=delay,
    )


@cli.command("identify", short_help="Identify a model's parameters from logs (grey box).")
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@option("--model", help="Table 1 row to fit.")
@click.option(
    "--method",
    default="both",
    show_default=True,
    type=declared("identify --method"),
    help="sim: simulation error (nlgreyest-like); pem: k-step prediction error (pem-like).",
)
@click.option(
    "--free",
    "free",
    multiple=True,
    metavar="NAME",
    help="Parameter to estimate (repeat; default: the model's).",
)
@click.option(
    "--bound",
    "bounds",
    multiple=True,
    metavar="NAME=LO:HI",
    help="Bounds of a free parameter (replace its physical ones; -inf and inf allowed).",
)
@click.option(
    "--physical/--no-physical",
    default=True,
    show_default=True,
    help="Keep each axis physical where its start is: effective mass >= 1 % of the rigid "
    "body's, damping derivatives <= 0.",
)
@click.option(
    "--initial",
    "initial",
    multiple=True,
    metavar="NAME=VALUE",
    help="Starting value of a free parameter, or the value of a fixed one.",
)
@option("--vehicle", help="Values of the parameters not freed (default: the paper's BlueROV).")
@click.option(
    "--horizon",
    default=1,
    show_default=True,
    type=Checked(INTEGER),
    help="pem prediction horizon (samples).",
)
@click.option(
    "--out",
    "out_file",
    default=None,
    type=OutputPath(),
    help="Write the identified vehicle TOML (with provenance) here.",
)
@_log_options
@click.option(
    "--substeps",
    default="auto",
    show_default=True,
    metavar="N|auto",
    help="RK4 steps per sample of the simulated model. auto: 1, 2, 4, ... until halving "
    "the step no longer moves the fitted model's simulation (a coarse log's stiff fit "
    "would otherwise fit the integrator's error).",
)
@click.option(
    "--delay",
    default="0",
    show_default=True,
    metavar="SECONDS|auto",
    help=f"{_DELAY_HELP} auto searches 0 to 0.5 s and keeps the best fit (the vehicle file "
    "written records it).",
)
@click.option(
    "--start",
    default="vehicle",
    show_default=True,
    type=click.Choice(["vehicle", "equation-error"]),
    help="Where the simulation-error fit starts: the vehicle's values, or the equation-error "
    "estimate (least squares of the rate equations at the logged states: no simulation, so "
    "no runaway from a poor first guess).",
)
@click.option(
    "--across",
    is_flag=True,
    help="Also intervals from the spread across experiments: each log (or segment) left out "
    "in turn and the rest refitted (needs 3 or more).",
)
@click.option(
    "--name",
    "name",
    default=None,
    help="Name of the vehicle --out writes (default: the base vehicle's name + -identified).",
)
@click.option(
    "--holdout",
    "holdout",
    multiple=True,
    type=click.Path(),
    help="A log kept out of the fit (repeat): the identified model's fit on it is reported "
    "beside the fit on LOGS.",
)
@option("--json")
def identify_cmd(
    logs,
    model,
    method,
    free,
    bounds,
    physical,
    initial,
    vehicle_file,
    horizon,
    out_file,
    maps,
    wheres,
    derive_window,
    dt,
    max_gap,
    substeps,
    delay,
    start,
    across,
    name,
    holdout,
    as_json,
):
    """Estimate MODEL's parameters from LOGS (CSV files or directories of topic CSVs, one per
    experiment)."""
    bounds = _sysid_pairs(bounds, "--bound", _sysid_range)
    initial = _sysid_pairs(initial, "--initial", _sysid_number)
    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    free_list = [p.strip() for item in free for p in item.split(",") if p.strip()] or None
    overlap = {Path(x).resolve() for x in holdout} & {Path(x).resolve() for x in logs}
    if overlap:
        raise invalid(
            "--holdout",
            str(sorted(overlap)[0]),
            "a log not among the logs fitted (a held-out fit on fitted data says nothing)",
        )
    auto = delay == "auto"
    delay_s = 0.0 if auto else check("--delay", _sysid_number(delay, "--delay"), _DELAY)
    steps = check(
        "--substeps", _read(substeps, INTEGER), sysid.estimators.ESTIMATOR_FIELDS["substeps"]
    )
    # the logs are read once; each delay tried shifts their inputs
    read = _load_logs(logs, m, v, maps, wheres, derive_window, dt, max_gap)

    def fit(d, with_across):
        exps = [sysid.delay_inputs(e, d) for e in read]
        return exps, sysid.identify(
            exps,
            m,
            method=method,
            free=free_list,
            vehicle=v,
            horizon=horizon,
            bounds=bounds,
            initial=initial,
            start=start,
            across=with_across,
            physical=physical,
            substeps=steps,
        )

    searched = []
    if auto:
        step = read[0].dt
        for k in range(int(round(0.5 / step)) + 1):
            _, r = fit(k * step, False)
            score = float(np.mean(list(r["fit"][sysid.estimators.final_method(r)].values())))
            searched.append((k * step, score))
        delay_s = max(searched, key=lambda x: x[1])[0]
    exps, res = fit(delay_s, across)
    res["input_delay"] = delay_s
    if searched:
        res["delay_search"] = [{"delay": d, "fit": f} for d, f in searched]
    held = (
        _load_logs(holdout, m, v, maps, wheres, derive_window, dt, max_gap, delay_s)
        if holdout
        else []
    )
    written = None
    test = None
    if held:
        test = sysid.compare(held, m.name, sysid.identified_vehicle(res, logs=logs))
        res["test_fit"] = test["fit"]
        res["holdout"] = list(holdout)
    final = sysid.estimators.final_method(res)
    refused = sysid.estimators.not_determined(res, final)
    if out_file and not refused:
        sysid.identified_vehicle(res, logs=logs, name=name).save(out_file)
        written = out_file
    if as_json:
        emit_json(
            {
                **{k: val for k, val in res.items() if k != "estimators"},
                "logs": list(logs),
                "table1_row": sysid.table1_row(res),
                "vehicle_file": written,
                "log_notes": _log_notes(exps),
                **({"holdout_notes": _log_notes(held)} if held else {}),
            }
        )
        if out_file and refused:
            raise _not_determined(out_file, refused)
        return
    _say_log_notes(exps)
    if held:
        _say_log_notes(held, " (held out)")
    _print_identification(res, m, len(exps))
    for meth, a in res.get("across", {}).items():
        _say(
            f"{meth}: 95 % intervals across the {a['experiments']} experiments (each left out "
            "in turn): "
            + ", ".join(f"{p} [{lo:.4g}, {hi:.4g}]" for p, (lo, hi) in a["conf_int"].items())
        )
    if searched:
        _say(
            "input delay searched (mean fit %): "
            + ", ".join(f"{d:g} s {f:.1f}" for d, f in searched)
            + f"; kept {delay_s:g} s (validate with --delay {delay_s:g})"
        )
    began = res.get("start", {}).get("sim")
    if began and start == "equation-error":
        _say(
            "started from the equation-error estimate: "
            + ", ".join(f"{p} = {x:.5g}" for p, x in began["values"].items())
            if began["start"] == "equation-error"
            else escape(began.get("note", ""))
        )
    for note in res.get("bounds", []):
        _say(escape(note))
    kept = [p for p in (*m.parameters, "m") if p not in res["free"]]
    given = {p: initial[p] for p in kept if p in (initial or {})}
    _say(
        f"not estimated, taken from {escape(v.source)}: "
        + ", ".join(f"{p} = {getattr(v, p):g}" for p in kept if p not in given)
        + " (and every parameter of the other axes)"
        + (
            "; set by --initial: " + ", ".join(f"{p} = {x:g}" for p, x in given.items())
            if given
            else ""
        )
    )
    if test is not None:
        train = res["fit"][sysid.estimators.final_method(res)] if "fit" in res else {}
        _say(
            "fit % on the held-out logs (not used for fitting): "
            + ", ".join(f"{o} {test['fit'][o]:.1f}" for o in test["outputs"])
            + (
                "; on the fitted logs: " + ", ".join(f"{o} {train[o]:.1f}" for o in train)
                if train
                else ""
            )
        )
    if written:
        console.print(f"wrote {written}")
    elif out_file and refused:
        raise _not_determined(out_file, refused)


def _not_determined(out_file, reason: str) -> ValidationError:
    """The refusal to write a vehicle file holding estimates the logs do not determine."""
    return invalid("--out", out_file, f"estimates the logs determine (not written: {reason})")


@cli.command("validate", short_help="Check a vehicle file on logs it was not fitted on.")
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@option("--model", help="Table 1 row whose outputs are compared.")
@option("--vehicle", help="The vehicle file to check (its parameters are simulated, none fitted).")
@_log_options
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=OutputPath(directory=True),
    help="Write compare.png/.svg/.pdf (measured against simulated, residuals) and "
    "residuals.png/.svg/.pdf (their autocorrelation, their correlation with the inputs) here.",
)
@click.option(
    "--delay",
    default=None,
    metavar="SECONDS",
    help=f"{_DELAY_HELP} Default: the delay the vehicle file's identification of this model "
    "found (identify records it), else 0.",
)
@option("--json")
def validate_cmd(
    logs, model, vehicle_file, maps, wheres, derive_window, dt, max_gap, delay, out_dir, as_json
):
    """Check a vehicle file on LOGS it was not identified on (MATLAB's compare): fit % per
    file and overall, residual whiteness, and the figures."""
    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    if delay is None:
        d = _recorded_delay(v, m.name)
        if d:
            _say_err(f"input delay {d:g} s (found by the vehicle file's identification)")
    else:
        d = check("--delay", _sysid_number(delay, "--delay"), _VALIDATE_DELAY)
    exps = _load_logs(logs, m, v, maps, wheres, derive_window, dt, max_gap, d)
    res = sysid.compare(exps, m.name, v)
    files = _per_file(res)
    resid = sysid.analysis.residual_test(res)
    written = []
    if out_dir:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        written += plot_compare(res, d / "compare.png")
        written += plot_residual_correlation(res, resid, d / "residuals.png")
    if as_json:
        emit_json(
            {
                "model": m.name,
                "vehicle": v.name,
                "outputs": res["outputs"],
                "fit": res["fit"],
                "files": files,
                "experiments": [
                    {k: e[k] for k in ("source", "samples", "fit")} for e in res["experiments"]
                ],
                # per output: its autocorrelation's worst lag, and per input the
                # cross-correlation's (MATLAB's resid)
                "whiteness": {
                    o: {k: r[k] for k in ("worst", "lag", "band", "white")}
                    for o, r in resid.items()
                },
                "cross_correlation": {
                    o: {
                        u: {k: c[k] for k in c if k != "cross_correlation"}
                        for u, c in r["inputs"].items()
                    }
                    for o, r in resid.items()
                },
                "figures": [str(p) for p in written],
                "log_notes": _log_notes(exps),
            }
        )
        return
    _say_log_notes(exps)
    t = Table(title=f"Fit % (NRMSE) of {escape(v.name)}, model {m.name}, on {len(logs)} log(s)")
    t.add_column("log")
    t.add_column("experiments", justify="right")
    t.add_column("samples", justify="right")
    for o in res["outputs"]:
        t.add_column(f"{o} fit %", justify="right")
    for name, f in files.items():
        t.add_row(
            escape(name),
            str(f["experiments"]),
            f"{f['samples']:,}",
            *(f"{f['fit'][o]:.1f}" for o in res["outputs"]),
        )
    t.add_row(
        "all",
        str(len(res["experiments"])),
        f"{sum(e['samples'] for e in res['experiments']):,}",
        *(f"{res['fit'][o]:.1f}" for o in res["outputs"]),
    )
    _show(t)
    for o, w in resid.items():
        if not w["white"]:
            worst, band = _apart(w["worst"], w["band"])
            _say(
                f"[yellow]warning[/yellow]: the {o} residual is not white (autocorrelation "
                f"{worst} at lag {w['lag']}, outside +-{band}): the model "
                "leaves dynamics or coloured noise unexplained, and white-noise intervals "
                "are too narrow"
            )
        for u, c in w["inputs"].items():
            worst, band = _apart(c["worst"], c["band"])
            past = f"{worst} at lag {c['lag']}, outside +-{band}"
            if c["closed_loop"]:
                _say(
                    f"note: the {o} residual leads {u} ({c['feedback_worst']:.2f} at lag "
                    f"{c['feedback_lag']}): feedback, a closed-loop log"
                    + (
                        f"; its correlation with past {u} ({past}) may be the loop's, not "
                        "the model's (the test cannot tell them apart in a closed loop)"
                        if not c["independent"]
                        else ""
                    )
                )
            elif not c["independent"]:
                _say(
                    f"[yellow]warning[/yellow]: the {o} residual correlates with past {u} "
                    f"({past}): part of {u}'s effect is not in the model (missing dynamics, "
                    "a delay or a wrong gain)"
                )
    for p in written:
        console.print(f"wrote {p}")


def _per_file(res: dict) -> dict:
    """Fit % per log file: the experiments (segments) of a file pooled (an experiment's
    source is its file's name, or its path where two logs share a name)."""
    groups: dict = {}
    for e in res["experiments"]:
        groups.setdefault(e["source"].split(" [segment")[0], []).append(e)
    out = {}
    for name, es in groups.items():
        y = np.vstack([e["measured"] for e in es])
        yh = np.vstack([e["simulated"] for e in es])
        out[name] = {
            "experiments": len(es),
            "samples": int(sum(e["samples"] for e in es)),
            "fit": sysid.analysis.fit_by_output(res["outputs"], y, yh),
        }
    return out


def _print_identification(res: dict, m, n_experiments: int) -> None:
    """Table 1's row, the estimates with their intervals and the fit of one identification."""
    row = sysid.table1_row(res)
    t = Table(title=f"Table 1 row: {escape(m.title)} ({n_experiments} experiment(s))")
    for c in (
        "Motion",
        "Initial guessed values",
        "sim",
        "nlgreyest",
        "pem",
        "Final estimated values",
    ):
        t.add_column(c, justify="right" if c in ("sim", "nlgreyest", "pem") else "left")

    def pct(x):
        return "-" if x != x else f"{x:.1f}"

    t.add_row(
        escape(row["motion"]),
        escape(row["initial"]),
        pct(row["sim"]),
        pct(row["nlgreyest"]),
        pct(row["pem"]),
        escape(row["final"] + f"  ({row['final_method']})"),
    )
    _show(t)
    d = Table(title="Estimates (95 % intervals from the Jacobian)")
    d.add_column("parameter")
    d.add_column("initial", justify="right")
    coloured = res.get("coloured_conf_int", {})
    for meth in res["methods"]:
        d.add_column(f"{meth} estimate +- std error [95 %] (white noise)", justify="right")
        if meth in coloured:
            d.add_column(f"{meth} [95 %] coloured residuals", justify="right")
    for p in res["free"]:
        cells = [p, f"{res['initial'][p]:.5g}"]
        for meth in res["methods"]:
            est, se = res["estimates"][meth][p], res["std_errors"][meth][p]
            lo, hi = res["conf_int"][meth][p]
            ok = se == se and se != float("inf")
            cells.append(
                f"{est:.5g} +- {se:.2g} [{lo:.4g}, {hi:.4g}]"
                if ok
                else f"{est:.5g} (not identifiable)"
            )
            if meth in coloured:
                clo, chi = coloured[meth][p]
                cse = res["coloured_std_errors"][meth][p]
                cells.append(f"+- {cse:.2g} [{clo:.4g}, {chi:.4g}]" if ok else "-")
        d.add_row(*map(escape, cells))
    first = res["methods"][0]
    for name in res["combinations"][first]:
        cells = [name, ""]
        for meth in res["methods"]:
            c = res["combinations"][meth].get(name, {})
            ok = c.get("identifiable")
            cells.append(
                f"{c['estimate']:.5g} +- {c['std_error']:.2g}" if ok else "not identifiable"
            )
            if meth in coloured:  # a combination has no coloured-residual interval
                cells.append("-")
        d.add_row(*map(escape, cells))
    _show(d)
    f = Table(title="NRMSE fit % per output (MATLAB compare: 100 (1 - |y - yhat| / |y - mean y|))")
    f.add_column("output")
    cols = ["initial"] + res["methods"]
    for c in cols:
        f.add_column(
            {"initial": "initial (sim)", "sim": "nlgreyest-like", "pem": "pem-like"}[c],
            justify="right",
        )
    for o in res["outputs"]:
        f.add_row(o, *[pct(res["fit"][c][o]) for c in cols])
    console.print(f)
    for meth in res["methods"]:
        for w in res["warnings"][meth]:
            console.print(f"[yellow]warning[/yellow] ({meth}): {escape(w)}")
    console.print(
        "noise std estimated: "
        + "; ".join(
            f"{meth}: " + ", ".join(f"{k} {s:.3g}" for k, s in res["noise_std"][meth].items())
            for meth in res["methods"]
        )
    )
    steps = res.get("substeps", {})
    if any(n > 1 for n in steps.values()):
        console.print(
            f"integration: RK4, per sample of {res['dt']:.3g} s "
            + ", ".join(f"{meth} {n} step{'s' if n > 1 else ''}" for meth, n in steps.items())
            + " (the fewest at which the fitted simulation no longer depends on the step)"
        )


# ---- realistic vehicle / robust ----
def _thrusters_line(v) -> str:
    m = v.thrusters
    if m is None:
        return "ideal"
    return f"{m.curve or 'custom'}, lag {m.lag:g} s, {m.allocation} allocation"


@cli.command("robust", short_help="Robust search: every candidate over a scenario set.")
@click.argument("subsystem", type=Checked(SUBSYSTEM))
@click.option(
    "--scenarios",
    default="realistic",
    show_default=True,
    help="Scenario set: 'realistic' (the packaged 32) or a TOML file (docs/realistic.md).",
)
@click.option(
    "--statistic",
    default="mean",
    show_default=True,
    type=declared("--statistic"),
    help="Rank by the mean, the worst case or a percentile of the error over the scenarios.",
)
@click.option(
    "--percentile",
    default=90.0,
    show_default=True,
    type=Checked(NUMBER),
    help="With --statistic percentile.",
)
@click.option(
    "--effort",
    default="int_sq",
    show_default=True,
    type=declared("--effort"),
    help="Second objective of the Pareto front: integral of f^2 or total variation.",
)
@options(
    option("--thrusters", help=f"{THRUSTERS_HELP}, else t200)."),
    "--vehicle",
    "--accuracy",
    "--range",
    option(
        "--grid",
        help="Per-parameter grid or an extra searched parameter (eta, phi, omega_o). Repeatable.",
    ),
    option("--error", help="Error measure."),
    option("--smooth", help="Track the smoothed or the raw reference."),
    "search --eta",
    "--refine",
    "--no-refine",
    "--controller",
    "--antiwindup",
    "--tracking-time",
    "--bound-switching",
    option(
        "--study-file",
        help="TOML study file (its [robust] table, if any, wins over --scenarios, --statistic "
        "and --effort).",
    ),
    "--db",
    "--study",
    option("--max-candidates", help="Refuse grids larger than this."),
    option("--chunk-size", help="Candidates per chunk (each runs every scenario)."),
    "--executor",
    "--scheduler",
    "--top",
    "--json",
)
@gathered(opts=StudyOptions, run=RunOptions)
def robust_cmd(
    subsystem,
    scenarios,
    statistic,
    percentile,
    effort,
    thrusters,
    vehicle_file,
    eta,
    refine,
    no_refine,
    controller,
    antiwindup,
    tracking_time,
    bound_switching,
    opts,
    run,
    k,
    as_json,
):
    """Robust brute-force search: SUBSYSTEM's grid, every candidate over a scenario set.

    Each candidate runs in every scenario (vehicle samples x currents and thrust
    loss, with sensor noise) on real thrusters, and is ranked by --statistic of
    its error; the ranking and the Pareto front of error against thrust effort
    are printed. Defaults: Table 2's grid, the packaged 32 scenarios, T200 thrusters.
    """
    check_sliding_mode(subsystem)
    if refine is not None and no_refine:
        raise invalid("--refine", refine, "either --refine or --no-refine, not both")
    run.check()
    cfg = opts.config(subsystem)
    refined = {"refine": None} if no_refine else ({} if refine is None else {"refine": refine})
    rs = cfg.robust or RobustSpec(
        load_scenarios(scenarios), statistic=statistic, percentile=percentile, effort=effort
    )
    cfg = with_overrides(
        cfg,
        opts.overrides(
            subsystem,
            eta=eta,
            vehicle=vehicle_option(vehicle_file, thrusters, default=cfg.vehicle, fallback="t200"),
            **controller_overrides(subsystem, controller, antiwindup, bound_switching),
            tracking_time=tracking_time,
            robust=rs,
        )
        | refined,
    )
    # Table 2's figures are the ideal vehicle's, not this study's
    cfg = dataclasses.replace(cfg, table2=None)
    scen = (
        f"{rs.scenarios.size} scenarios per candidate ({rs.scenarios.name}), ranked by the "
        f"{rs.label} of the error; thrusters: {_thrusters_line(cfg.vehicle)}"
    )
    study, _ = _run_search(cfg, run, label=f"{subsystem} robust", quiet=as_json, preflight=[scen])
    if as_json:
        emit_json(
            {
                **study.summary(),
                "db": str(run.db),
                "statistic": rs.statistic,
                "scenarios": rs.scenarios.size,
                "pareto": [t.as_dict() for t in study.pareto()],
            }
        )
        return
    _print_study(study, k)
    _print_pareto(study)
    _say(
        f"study {study.name!r} in {run.db}: `auvtune results --db {run.db} --study {study.name} "
        "--pareto` shows it again"
    )


@cli.group("scenarios")
def scenarios_grp():
    """Scenario sets of the robust search."""


@scenarios_grp.command("show")
@click.argument("file", required=False, default="realistic")
@option("--json")
def scenarios_show(file, as_json):
    """Print a scenario set (default: the packaged 'realistic' one) scenario by scenario."""
    s = load_scenarios(file)
    rows = s.table(default_vehicle())
    if as_json:
        emit_json({"scenarios": s.to_dict(), "table": rows})
        return
    t = Table(
        title=f"{s.name}: {s.size} scenarios ({s.uncertainty.samples} vehicle samples x "
        f"{len(s.disturbances)} disturbance cases){', sensor noise' if s.noise.on else ''}"
    )
    for c in ("scenario", "vehicle sample", "disturbance", "what"):
        t.add_column(c)
    for r in rows:
        t.add_row(
            str(r["scenario"]),
            str(r["vehicle_sample"]),
            escape(r["disturbance"]),
            escape(r["disturbance_detail"]),
        )
    _show(t)
    if s.description:
        _say(escape(s.description))


def main(argv=None, *, program: bool = False) -> None:
    """Entry point: run the CLI, turning auvtune errors into one line and exit code 2, and
    an interrupt (Ctrl-C, or SIGTERM, handled alike) into one line and exit code 130 or 143.

    ``program``: the process exits when this returns (the ``auvtune`` command), so the
    signal handlers stay; otherwise the caller's are put back."""
    # a signal handler can be installed from the main thread only
    here = threading.current_thread() is threading.main_thread()
    previous = {}
    _last_signal.clear()
    if here:
        previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, _terminate)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, _interrupt)
    try:
        cli.main(args=argv, prog_name="auvtune", standalone_mode=False)
    except click.exceptions.Abort as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt):  # while click read the options
            _stop(exc.__cause__)
        err_console.print("aborted")
        sys.exit(130)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(2 if exc.exit_code == 2 else exc.exit_code)
    except AuvtuneError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt as exc:
        _stop(exc)
    finally:
        if not program:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
        elif _last_signal and here:
            # the program exits next, on the first signal's code: Python's finalisation
            # puts a handled signal back to its default, which would end the process by the
            # signal that follows (-15, not 143); an ignored one stays ignored
            for signum in previous:
                signal.signal(signum, signal.SIG_IGN)


if __name__ == "__main__":
    main(program=True)
