"""Fuzz tests: no input makes auvtune fail other than with its own errors.

A *target* is one way a user's input reaches auvtune: a file reader (vehicle,
study, scenario, thruster, curve, log, waypoint and the other file types) fed
random bytes, random text or a valid file with random mutations, or a command
(simulate, tune, results, experiment, identify) given random option values.
Each run of a target ends one of three ways (:func:`outcome`):

* accepted -- the reader returned, the command exited with 0;
* refused -- an :class:`~auvtune.errors.AuvtuneError` (exit code 2 from the CLI,
  one ``error:`` line, the last, and no traceback), or one of click's usage errors
  (exit code 2);
* crashed -- anything else: another exception, another exit code, a traceback.

The suite runs a small budget per target (the whole file in about 20 s);
``scripts/fuzz.py`` runs the same targets for a given time each, counts the
outcomes and saves the crashing inputs. Values that only cost time or memory
(a 1e7 s duration, a 1e-9 s step) are left out of the strategies: bounding
those is the resource pre-flight's business, and a fuzzer would only hang on
them. Crashes already known and owned by modules being reworked can be listed
in :data:`KNOWN` (so that a new crash fails, and the known ones are counted
apart).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import re
import shutil
import signal
import tempfile
import traceback
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from input_files import valid_files

from auvtune import control, engine, metrics, reference, search, simulation, sysid
from auvtune.allocation import allocation_matrix
from auvtune.cli import main
from auvtune.engine import Settings
from auvtune.errors import AuvtuneError
from auvtune.report import load_experiment
from auvtune.scenarios import load_scenarios
from auvtune.search.config import OVERRIDES
from auvtune.sysid.models import load_models
from auvtune.thrusters import load_curve, load_model
from auvtune.vehicle import default_vehicle


# ================================================================== outcomes
class Timeout(Exception):
    """A run took longer than its limit (raised from a SIGALRM handler)."""


@dataclasses.dataclass
class Outcome:
    """How one run ended: ``kind`` is ``accepted``, ``refused`` or ``crashed``; a crash has
    its ``detail`` (the traceback or the output) and ``known`` (why, if in :data:`KNOWN`)."""

    kind: str
    detail: str = ""
    known: str | None = None


#: Crashes found and not fixed yet, owned by modules being reworked elsewhere: (exception
#: types, the innermost auvtune file of the traceback, what happens). Empty: the crashes this
#: fuzzer found (reference.waypoints and from_csv, --substeps past int64) are fixed.
KNOWN: list[tuple[tuple[str, ...], str, str]] = []


def _known(exc: BaseException) -> str | None:
    """Why a crash is known (:data:`KNOWN`), or None."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [Path(f.filename).name for f in frames if "/auvtune/" in f.filename]
    innermost = ours[-1] if ours else None
    for names, where, why in KNOWN:
        if type(exc).__name__ in names and innermost == where:
            return why
    return None


def outcome(run: Callable[[], object], timeout: float | None = None) -> Outcome:
    """Run ``run`` (a reader, or a CLI call returning a :class:`CliResult`) and classify how
    it ended; ``timeout`` seconds at most (SIGALRM: call it from the main thread)."""
    if timeout:
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with warnings.catch_warnings():
            # numpy's overflow and invalid-value warnings mean figures went inf or NaN
            # without a word: a crash as much as an exception is
            warnings.simplefilter("error", RuntimeWarning)
            code = run()
    except AuvtuneError:
        return Outcome("refused")
    except Timeout:
        return Outcome("crashed", f"timeout: more than {timeout:g} s")
    except Exception as exc:  # anything else is what the fuzzer looks for
        return Outcome("crashed", traceback.format_exc(), _known(exc))
    finally:
        if timeout:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
    if isinstance(code, CliResult):
        return code.outcome()
    return Outcome("accepted")


def _alarm(signum, frame):
    raise Timeout


@dataclasses.dataclass
class CliResult:
    """What a CLI run gave: its exit code, stdout and stderr."""

    code: int
    out: str
    err: str

    def outcome(self) -> Outcome:
        """Exit 0: accepted; exit 2: refused (one of auvtune's lines or a click usage error);
        a traceback or another exit code: crashed."""
        if "Traceback" in self.err:
            return Outcome("crashed", self.err)
        if self.code == 0:
            return Outcome("accepted")
        if self.code == 2:
            lines = [ln for ln in self.err.splitlines() if ln.strip()]
            if lines and lines[0].startswith("Usage:"):  # click's: usage, hint, the error
                return Outcome("refused")
            errors = [ln for ln in lines if ln.startswith("error: ")]
            if len(errors) == 1 and lines[-1] == errors[0]:
                return Outcome("refused")
            return Outcome("crashed", f"exit code 2 without one error line at the end\n{self.err}")
        return Outcome("crashed", f"exit code {self.code}\n{self.err}")


def cli(argv) -> CliResult:
    """The CLI entry point in-process, its output captured; an exception escapes."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return CliResult(code, out.getvalue(), err.getvalue())


# ================================================================== the valid files
def _synthetic_log() -> bytes:
    """A 4 s surge log at 50 Hz: u of m_u u' = X + X_u u (Euler), X a +-5 N square wave."""
    rng = np.random.default_rng(0)
    t = np.arange(201) * 0.02
    x = np.where((t // 0.5) % 2 == 0, 5.0, -5.0)
    u = np.zeros_like(t)
    for k in range(1, t.size):
        u[k] = u[k - 1] + 0.02 * (x[k - 1] - 5.0 * u[k - 1]) / 8.0
    u += 0.01 * rng.standard_normal(t.size)
    rows = "".join(f"{a:.2f},{b:g},{c:.6g}\n" for a, b, c in zip(t, x, u))
    return ("# synthetic surge log\ntime,X,u\n" + rows).encode()


def _seeds() -> dict[str, bytes]:
    """File name -> a valid file of each type (the companions every run can find)."""
    files = valid_files(_synthetic_log())
    files["waypoints.toml"] += b'name = "w"\n'
    return files


SEEDS = _seeds()


class Scratch:
    """Directories for runs: each a fresh copy of the seed files and a small results
    database (``s.db``, built once)."""

    def __init__(self):
        self.root = Path(tempfile.mkdtemp(prefix="auvtune-fuzz-"))
        self.template = self.root / "template"
        self.template.mkdir()
        for name, data in SEEDS.items():
            (self.template / name).write_bytes(data)
        cfg = search.default_config("surge", accuracy=20)
        study = search.run_study(cfg, self.template / "s.db", progress=None)
        study.store.close()
        self.n = 0

    @contextlib.contextmanager
    def run_dir(self):
        self.n += 1
        d = self.root / f"run{self.n}"
        shutil.copytree(self.template, d)
        try:
            yield d
        finally:
            shutil.rmtree(d, ignore_errors=True)

    def close(self):
        shutil.rmtree(self.root, ignore_errors=True)


# ================================================================== file strategies
#: What a number, a string or a name of a file may be replaced with.
INTERESTING = [
    b"nan",
    b"inf",
    b"-inf",
    b"-1",
    b"0",
    b"-0",
    b"0.5",
    b"2",
    b"1e308",
    b"-1e308",
    b"1e-320",
    b"1e23",
    b"1e200",
    b"9223372036854775808",
    b"true",
    b'"x"',
    b'""',
    b"[]",
    b"{}",
    b"[1, 2]",
    b"x",
    b"",
    b",",
    b'"\\u00e9"',
    b"\xe9",
]
_TOKEN = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|\"[^\"\n]*\"|[A-Za-z_][A-Za-z0-9_]*")


@st.composite
def mutated(draw, seed: bytes) -> bytes:
    """``seed`` with one to four random edits: a token (number, string, name) replaced, bytes
    set, inserted or deleted, a line repeated or dropped, cut short, or re-encoded."""
    data = bytes(seed)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(
            st.sampled_from(
                ["token", "token", "token", "byte", "insert", "delete", "line", "cut", "encoding"]
            )
        )
        n = len(data)
        if kind == "token":
            tokens = list(_TOKEN.finditer(data))
            if not tokens:
                continue
            m = tokens[draw(st.integers(0, len(tokens) - 1))]
            new = draw(st.one_of(st.sampled_from(INTERESTING), st.binary(max_size=6)))
            data = data[: m.start()] + new + data[m.end() :]
        elif kind == "byte" and n:
            i = draw(st.integers(0, n - 1))
            data = data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1 :]
        elif kind == "insert":
            i = draw(st.integers(0, n))
            data = data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
        elif kind == "delete" and n:
            i = draw(st.integers(0, n - 1))
            data = data[:i] + data[i + draw(st.integers(1, 16)) :]
        elif kind == "line":
            lines = data.split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            if draw(st.booleans()):
                lines.insert(i, lines[i])
            else:
                del lines[i]
            data = b"\n".join(lines)
        elif kind == "cut":
            data = data[: draw(st.integers(0, n))]
        elif kind == "encoding":
            how = draw(st.sampled_from(["bom", "utf16", "latin1", "crlf", "cr", "nul"]))
            if how == "bom":
                data = b"\xef\xbb\xbf" + data
            elif how == "utf16":
                data = data.decode("utf-8", "replace").encode("utf-16")
            elif how == "latin1":
                data = data.decode("utf-8", "replace").encode("latin-1", "replace")
            elif how == "crlf":
                data = data.replace(b"\n", b"\r\n")
            elif how == "cr":
                data = data.replace(b"\n", b"\r")
            else:
                i = draw(st.integers(0, n))
                data = data[:i] + b"\x00" + data[i:]
    return data


def file_inputs(seed: bytes) -> st.SearchStrategy[bytes]:
    """Random bytes, random text, or (most often) the valid ``seed`` mutated."""
    return st.one_of(
        mutated(seed),
        st.binary(max_size=300),
        st.text(max_size=200).map(lambda s: s.encode("utf-8", "surrogatepass")),
    )


# ================================================================== targets
@dataclasses.dataclass(frozen=True)
class Target:
    """One way input reaches auvtune: ``inputs`` draws an input; ``run(input, dir)`` feeds it
    to auvtune in the scratch directory ``dir`` (returning a :class:`CliResult` for a command);
    ``file`` is the name a file input is written under (None: an argument list)."""

    name: str
    inputs: st.SearchStrategy
    run: Callable[[object, Path], object]
    file: str | None = None

    def __call__(self, value, scratch: Scratch, timeout: float | None = None) -> Outcome:
        with scratch.run_dir() as d:
            if self.file is not None:
                (d / self.file).write_bytes(value)
            return outcome(lambda: self.run(value, d), timeout)


def _vehicle(value, d):
    return cli(["vehicle", "show", d / "vehicle.toml", "--json"])


def _study(value, d):
    cfg = search.load_config(d / "study.toml")
    json.dumps(cfg.to_dict(), allow_nan=False)  # what a study's identity is hashed from
    search.make_plan(cfg, 10_000, calibrate=False)  # the grid's arithmetic, nothing run


def _scenario(value, d):
    return cli(["scenarios", "show", d / "scenarios.toml", "--json"])


def _thrusters(name):
    def run(value, d):
        v = default_vehicle().with_thrusters(load_model(d / name))
        v.thrusters.force_limits(allocation_matrix(v))

    return run


def _curve(value, d):
    _thrusters("curved.toml")(value, d)
    curve = load_curve(d / "curve.csv")
    curve.thrust(np.linspace(*curve.pwm_range, 7))
    curve.pwm(np.linspace(curve.max_reverse - 1, curve.max_forward + 1, 7))


def _disturbance(value, d):
    s = load_scenarios(d / "tloss.toml")
    for case in s.disturbances:
        for tl in case.t_loss:
            tl.series(301, 0.01)


def _log(value, d):
    return cli(["identify", d / "log.csv", "--model", "surge", "--method", "pem", "--json"])


def _waypoint(value, d):
    reference.waypoints(d / "waypoints.toml")


def _reference(value, d):
    reference.from_csv(d / "reference.csv")


def _model(value, d):
    load_models(d / "models.toml")


def _settings(value, d):
    load_experiment(d / "settings.toml")


FILE_TARGETS = {
    name: Target(name, file_inputs(SEEDS[file]), run, file)
    for name, file, run in [
        ("vehicle", "vehicle.toml", _vehicle),
        ("study", "study.toml", _study),
        ("scenario", "scenarios.toml", _scenario),
        ("thruster", "thrusters.toml", _thrusters("thrusters.toml")),
        ("curve", "curve.csv", _curve),
        ("disturbance", "tloss.csv", _disturbance),
        ("log", "log.csv", _log),
        ("waypoint", "waypoints.toml", _waypoint),
        ("reference", "reference.csv", _reference),
        ("model", "models.toml", _model),
        ("settings", "settings.toml", _settings),
    ]
}


# ------------------------------------------------------------------ command strategies
#: Values no option should crash on (refused or, for some options, accepted).
HOSTILE = [
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "-0",
    "0.5",
    "1.5",
    "1e308",
    "-1e308",
    "1e23",
    "1e-320",
    "9223372036854775808",
    "x",
    "",
    "1,2",
]
_HUGE = ("1e308", "-1e308", "1e23", "9223372036854775808")
#: For --max-candidates: the bound that keeps every drawn grid small.
HOSTILE_SMALL = [v for v in HOSTILE if v not in _HUGE]


def values(*moderate, hostile=HOSTILE, floats=False) -> st.SearchStrategy[str]:
    """An option's value: one of ``moderate`` (three times in four, so that a run often gets
    past the checks of its other options), a hostile one, or (``floats``) any float."""
    common = weighted([str(m) for m in moderate], hostile)
    return st.one_of(common, st.floats().map(repr)) if floats else common


def weighted(common, rare, odds: int = 3) -> st.SearchStrategy:
    """One of ``common`` about ``odds`` times as often as one of ``rare``."""
    if not common:
        return st.sampled_from(rare)
    repeat = max(1, round(odds * len(rare) / len(common)))
    return st.sampled_from([*common * repeat, *rare])


def number_list(n_max: int, sep: str = ",", valid=()) -> st.SearchStrategy[str]:
    """A list of numbers (``valid`` ones most often)."""
    item = st.one_of(st.sampled_from(["0", "-0", "-1", "-39", "-40", "2", "40"]), values())
    random = st.lists(item, max_size=n_max).map(sep.join)
    return st.one_of(st.sampled_from(valid), random) if valid else random


SIMULATE_PARAMS = number_list(5).map(lambda text: f"--params={text}")
PATHS = ["@/out", "@/vehicle.toml/x", "@/missing/dir/x", "@", "@/vehicle.toml", ""]


def paths(name: str) -> st.SearchStrategy[str]:
    """An output path in the scratch directory ``@``, or a bad one."""
    return weighted([f"@/{name}"], PATHS)


@st.composite
def command(draw, head, options, always=()) -> list[str]:
    """``head`` (strategies of an argument or a list of them), then ``always`` and a random
    subset of ``options`` (name -> value strategy, None for a flag), in random order."""
    argv = []
    for h in head:
        drawn = draw(h)
        argv += drawn if isinstance(drawn, list) else [drawn]
    names = draw(st.lists(st.sampled_from(sorted(options)), unique=True, max_size=4))
    for name in [*always, *names]:
        strategy = options[name]
        if strategy is None:
            argv.append(name)
        else:
            value = draw(strategy)
            # --opt=value keeps a negative number from reading as an option
            argv.append(f"{name}={value}")
    return argv


SUBSYSTEMS = weighted(["surge", "heading", "diving"], ["roll", ""])
#: Table 2's optimum of each subsystem (most often) or random parameters.
DESIGNS = st.one_of(
    st.sampled_from(
        [
            ["surge", "--params=2,40"],
            ["heading", "--params=-0,-39,-40"],
            ["diving", "--params=0,-1,-2,-3"],
        ]
    ),
    st.tuples(SUBSYSTEMS, SIMULATE_PARAMS).map(list),
)
VEHICLES = weighted(["@/vehicle.toml"], ["@/missing.toml", "@/log.csv", "@"])
SIMULATE = {
    "--signal": st.sampled_from(["schedule", "step", "ramp", "parabolic", "sinusoid", "chirp"]),
    "--smooth": None,
    "--omega-o": values(0.5, 2, 10, floats=True),
    "--eta": values(0.5, 1, 5, floats=True),
    "--phi": values(0.1, 1, floats=True),
    "--dt": values(0.01, 0.02, 0.1, 1),
    "--substeps": values(1, 2, 4),
    "--method": st.sampled_from(["rk4", "euler", "exact", "rk45"]),
    "--duration": values(1, 5, 10, 30),
    "--desired": st.sampled_from(["paper", "feasible", "best"]),
    "--vehicle": VEHICLES,
    "--thrusters": st.sampled_from(["ideal", "t200", "@/thrusters.toml", "@/missing.toml", "x"]),
    "--current": number_list(4, valid=["0,0,0", "-0.2,0.1,0"]),
    "--out": paths("run"),
    "--json": None,
}
TUNE = {
    "--accuracy": values(5, 10, 20, 40),
    "--range": number_list(3, sep=":", valid=["0:-40", "0:40", "0:-10"]),
    "--enumerate": st.sampled_from(["combinations", "product", "multiset", "all"]),
    "--constraint": st.sampled_from(["zero", "none", "x"]),
    "--error": st.sampled_from(["sum", "integral", "x"]),
    "--smooth": None,
    "--raw": None,
    "--signal": SIMULATE["--signal"],
    "--duration": values(1, 5, 30),
    "--omega-o": SIMULATE["--omega-o"],
    "--eta": SIMULATE["--eta"],
    "--phi": SIMULATE["--phi"],
    "--desired": SIMULATE["--desired"],
    "--dt": values(0.01, 0.05, 0.1),
    "--vehicle": VEHICLES,
    "--refine": values(20, 40, 5),
    "--no-refine": None,
    "--keep": values(1, 3),
    "--moves": values(0, 1, 3),
    "--prune": values(1, 3, 10),
    "--study-file": st.sampled_from(["@/study.toml", "@/missing.toml", "@/vehicle.toml"]),
    "--study": st.sampled_from(["a", "surge-0", "", "x" * 300, "\u00e9t\u00e9"]),
    "--executor": st.sampled_from(["local", "dask", "x"]),
    "--chunk-size": values(1, 7, 1000),
    "--grid": st.sampled_from(["eta=0.5:1:0.5", "h_h1=0:-10:10", "x=1:2:1", "eta=1"]),
    "--db": weighted(["@/t.db"], ["@/s.db", "@/vehicle.toml", "@/missing/t.db", "@"]),
    "--json": None,
}
RESULTS = {
    "--study": st.sampled_from(["surge-x", "", "a"]),
    "--top": values(1, 10, 1000000),
    "--level": values(0, 1, 99),
    "--csv": paths("all.csv"),
    "--pareto": None,
    "--effort": st.sampled_from(["int_sq", "tv", "x"]),
    "--json": None,
}
MODELS = weighted(["surge"], ["heave", "roll", "pitch", "yaw", "heading", "diving", "sway"])
EXPERIMENT = {
    "--vehicle": VEHICLES,
    "--excitation": weighted(["prbs", "steps", "multisine"], ["chirp", "x"]),
    "--duration": values(1, 2, 5),
    "--rate": values(10, 50, 100),
    "--noise": st.one_of(values(0, 0.01, 1), st.sampled_from(["realistic", "u=0.1", "u=x"])),
    "--seed": values(0, 1, 2**32),
    "--inputs": st.sampled_from(["forces", "thrusts", "pwm", "x"]),
    "--amplitude": st.sampled_from(["X=5", "X=0", "X=nan", "X=1e308", "Z=5", "X", "=5"]),
    "--json": None,
}
IDENTIFY = {
    "--method": st.sampled_from(["sim", "pem", "both", "ls"]),
    "--map": st.sampled_from(["time=time", "X=X*2", "u=u*nan", "x=y", "X=u", "log.csv:X=X"]),
    "--free": st.sampled_from(["X_u", "X_u,X_udot", "X_u,X_udot,X_uu", "m", "x", ""]),
    "--bound": st.sampled_from(["X_u=-10:0", "X_u=0:-10", "X_u=nan:1", "X_u=:", "X_u"]),
    "--initial": st.sampled_from(["X_u=-5", "X_u=0", "X_u=1e308", "X_udot=nan", "X_u=x"]),
    "--vehicle": VEHICLES,
    "--horizon": values(1, 2, 5),
    "--dt": values(0.02, 0.05, 0.1),
    "--max-gap": values(0.1, 1, 10, floats=True),
    "--out": paths("id.toml"),
    "--json": None,
}
MAX_CANDIDATES = values(10, 100, 300, hostile=HOSTILE_SMALL)


def _command(prefix):
    def run(argv, d):
        return cli([str(a).replace("@", str(d)) for a in [*prefix, *argv]])

    return run


COMMAND_TARGETS = {
    "simulate": Target("simulate", command([DESIGNS], SIMULATE), _command(["simulate"])),
    "tune": Target(
        "tune",
        command(
            [SUBSYSTEMS],
            {**TUNE, "--max-candidates": MAX_CANDIDATES},
            always=["--max-candidates", "--accuracy", "--db"],
        ),
        _command(["tune"]),
    ),
    "results": Target("results", command([], RESULTS), _command(["results", "--db", "@/s.db"])),
    "experiment": Target(
        "experiment",
        command([], {**EXPERIMENT, "--model": MODELS, "--out": paths("log2.csv")}, ["--model"]),
        _command(["experiment", "--out", "@/log2.csv"]),
    ),
    "identify": Target(
        "identify",
        command(
            [weighted(["@/log.csv"], ["@/missing.csv", "@", "@/vehicle.toml"])],
            {**IDENTIFY, "--model": MODELS},
            ["--model"],
        ),
        _command(["identify"]),
    ),
}


# ------------------------------------------------------------------ library strategies
#: Python values no public function should crash on (refused with a ValidationError, or
#: accepted where they are valid).
HOSTILE_PY = [
    math.nan,
    math.inf,
    -math.inf,
    -1,
    0,
    -0.0,
    0.5,
    1e308,
    -1e308,
    1e-320,
    2**70,
    True,
    None,
    "x",
    "",
    "1",
    [],
    [1, 2],
    {},
    {"a": 1},
    np.array([math.nan]),
    np.float32(2.0),
    np.int64(3),
    np.zeros((2, 2)),
    b"1",
    object(),
]


def py_values(*moderate) -> st.SearchStrategy:
    """A library argument: one of ``moderate`` (most often, so that a call often gets past
    the checks of its other arguments) or a hostile value."""
    return weighted(list(moderate), HOSTILE_PY, odds=8)


def _api(call):
    """A target calling the library: ``value`` is a dict of keyword arguments."""

    def run(value, d):
        call(**value)

    return run


def _design(subsystem, params):
    from_params = {"surge": 2, "heading": 3, "diving": 4}
    if isinstance(subsystem, str) and subsystem in from_params and isinstance(params, list):
        return simulation.design_candidates(default_vehicle(), subsystem, params)
    if isinstance(subsystem, str) and subsystem == "surge":
        return control.design_pi(default_vehicle(), zeta=params, omega=params)
    return control.design_smc(default_vehicle(), subsystem, params)


def _reference(kind, duration, dt, amplitude, omega, omega_o):
    ref = reference.test_signal(kind, duration=duration, dt=dt, amplitude=amplitude, omega=omega)
    reference.smoothed(ref, omega_o=omega_o)


def _simulate(subsystem, params, duration, dt, eta, phi, substeps, method, prune):
    ref = reference.make("step", subsystem, dt=dt, duration=duration)
    settings = Settings(dt=dt, substeps=substeps, method=method)
    simulation.simulate(
        default_vehicle(), subsystem, params, ref, eta=eta, phi=phi, settings=settings, prune=prune
    )


def _metrics(desired, actual, epsilon, dt):
    metrics.responsiveness(desired, actual, epsilon=epsilon)
    metrics.iae(desired, actual, dt)


_VEHICLE_FIELDS = [f.name for f in dataclasses.fields(default_vehicle())]


def _vehicle_field(field, value):
    v = dataclasses.replace(default_vehicle(), **{field: value})
    v.validate()
    control.design_smc(v, "heading", [-1.0, -2.0, -3.0])


def _config(subsystem, key, value):
    search.default_config(subsystem, **{key: value})


def _synthetic(model, duration, rate, noise, seed, amplitude):
    sysid.experiment(
        model, duration=duration, rate=rate, noise=noise, seed=seed, amplitude=amplitude
    )


def _open_loop(tau, dt, x0, k0, steps, ref_idx, record):
    engine.simulate_open_loop(
        default_vehicle(), tau, dt, x0=x0, k0=k0, steps=steps, ref_idx=ref_idx, record=record
    )


def _closed_loop(subsystem, design, n_refs, ref_idx, eta, phi, record):
    vehicle = default_vehicle()
    if isinstance(n_refs, int) and 0 <= n_refs <= 3:
        references = [reference.make("step", "heading", duration=1.0)] * n_refs
    else:
        references = n_refs
    if subsystem == "surge":
        engine.simulate_surge(vehicle, design, references, ref_idx, record=record)
    else:
        engine.simulate_smc(vehicle, design, references, ref_idx, eta=eta, phi=phi, record=record)


#: Arrays of every kind: right and wrong shapes, dtypes, values.
ARRAYS = st.sampled_from(
    [
        np.zeros((1, 11, 6)),
        np.ones((2, 11, 6)),
        np.zeros((11, 6)),
        np.zeros((1, 11, 5)),
        np.zeros((0, 11, 6)),
        np.full((1, 11, 6), math.nan),
        np.full((1, 11, 6), 1e308),
        np.zeros((1, 1, 6)),
        np.zeros(12),
        np.zeros((1, 12)),
        np.zeros((3, 12)),
        np.array([0]),
        np.array([5]),
        np.array([-1]),
        np.array([0, 0]),
        np.array([10]),
        np.array([2**62]),
        np.array([0.5]),
        np.array([True]),
        np.array(["x"]),
        [[0.0] * 6] * 11,
    ]
)
HOSTILE_ARRAYS = st.one_of(ARRAYS, py_values())
#: Candidate designs of both kinds, valid and not.
DESIGN_OBJECTS = st.sampled_from(
    [
        control.design_pi(default_vehicle(), zeta=[2.0], omega=[40.0]),
        control.design_smc(default_vehicle(), "heading", [[-0.0, -39.0, -40.0]]),
        control.design_smc(default_vehicle(), "diving", [[-0.0, -1.0, -2.0, -3.0]]),
        None,
        "x",
        [2.0, 40.0],
    ]
)
PARAMS = st.one_of(
    st.sampled_from([[2.0, 40.0], [-0.0, -39.0, -40.0], [0.0, -1.0, -2.0, -3.0]]),
    st.lists(py_values(-1.0, -40.0, 2.0), max_size=5),
    py_values(),
)
SUBSYSTEM_ARG = py_values("surge", "heading", "diving")
API_TARGETS = {
    name: Target(name, st.fixed_dictionaries(args), _api(call))
    for name, call, args in [
        ("api-design", _design, {"subsystem": SUBSYSTEM_ARG, "params": PARAMS}),
        (
            "api-reference",
            _reference,
            {
                "kind": py_values("step", "ramp", "parabolic", "sinusoid"),
                "duration": py_values(1.0, 5.0),
                "dt": py_values(0.01, 0.1),
                "amplitude": py_values(1.0, -2.0),
                "omega": py_values(1.0, 0.1),
                "omega_o": py_values(2.0, 10.0),
            },
        ),
        (
            "api-simulate",
            _simulate,
            {
                "subsystem": SUBSYSTEM_ARG,
                "params": PARAMS,
                "duration": py_values(1.0, 2.0),
                "dt": py_values(0.01, 0.05),
                "eta": py_values(1.0, 0.5),
                "phi": py_values(1.0, 0.1),
                "substeps": py_values(1, 2),
                "method": py_values("rk4", "euler", "exact"),
                "prune": st.one_of(st.none(), py_values(0.0, 1.0, 1e3)),
            },
        ),
        (
            "api-metrics",
            _metrics,
            {
                "desired": st.one_of(st.lists(st.floats(), max_size=6), py_values()),
                "actual": st.one_of(st.lists(st.floats(), max_size=6), py_values()),
                "epsilon": py_values(0.01, 0.1),
                "dt": py_values(0.01),
            },
        ),
        (
            "api-open-loop",
            _open_loop,
            {
                "tau": HOSTILE_ARRAYS,
                "dt": py_values(0.01, 0.1),
                "x0": st.one_of(st.just(None), HOSTILE_ARRAYS),
                "k0": st.one_of(st.just(None), HOSTILE_ARRAYS),
                "steps": st.one_of(st.just(None), HOSTILE_ARRAYS),
                "ref_idx": st.one_of(st.just(None), HOSTILE_ARRAYS),
                "record": py_values(0, 1, 2),
            },
        ),
        (
            "api-closed-loop",
            _closed_loop,
            {
                "subsystem": st.sampled_from(["surge", "heading"]),
                "design": DESIGN_OBJECTS,
                "n_refs": py_values(1, 2, 0),
                "ref_idx": st.one_of(st.just(None), HOSTILE_ARRAYS),
                "eta": py_values(1.0, 0.5),
                "phi": py_values(1.0, 0.1),
                "record": py_values(0, 1, 2),
            },
        ),
        (
            "api-vehicle",
            _vehicle_field,
            {"field": st.sampled_from(_VEHICLE_FIELDS), "value": py_values(1.0, -1.0, 10.0)},
        ),
        (
            "api-config",
            _config,
            {
                "subsystem": SUBSYSTEM_ARG,
                "key": st.sampled_from(sorted(set(OVERRIDES) - {"subsystem"})),
                "value": py_values(1.0, 5.0, "sum", "zero", "product", "step"),
            },
        ),
        (
            "api-experiment",
            _synthetic,
            {
                "model": py_values("surge", "yaw", "heave"),
                "duration": py_values(1.0, 2.0),
                "rate": py_values(50.0, 10.0),
                "noise": py_values("realistic", 0.01, {"u": 0.1}),
                "seed": py_values(0, 1),
                "amplitude": py_values(None, {"X": 5.0}, {"X": math.nan}),
            },
        ),
    ]
}
TARGETS = {**FILE_TARGETS, **COMMAND_TARGETS, **API_TARGETS}


# ================================================================== the suite
#: Examples per target in the suite (the whole file in about 20 s).
EXAMPLES = {"tune": 40, "identify": 40, "log": 40}
DEFAULT_EXAMPLES = 60


@pytest.fixture(scope="module")
def scratch():
    s = Scratch()
    yield s
    s.close()


#: Targets each of whose examples is a whole command: in the full suite, not the edit loop.
SLOW_TARGETS = {"simulate", "experiment", "identify", "results"}


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_TARGETS else n for n in TARGETS],
)
def test_no_input_crashes(name, scratch):
    """Every input of the target is accepted or refused (a crash in :data:`KNOWN` aside)."""
    target = TARGETS[name]

    @settings(
        max_examples=EXAMPLES.get(name, DEFAULT_EXAMPLES),
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(value=target.inputs)
    def check(value):
        result = target(value, scratch, timeout=60.0)
        if result.kind == "crashed" and result.known is None:
            raise AssertionError(f"{name} crashed on {value!r}:\n{result.detail}")

    check()
