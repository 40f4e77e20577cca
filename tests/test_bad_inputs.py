"""The bad-input catalogue: one case per class of failure a hostile user found, per file type.

The classes are those of the reliability review: files that are not UTF-8 (and a
byte-order mark, which is accepted), files that do not parse, values of the
wrong type, out of range or inconsistent with the others, values that used to
end in a traceback, output paths that would throw finished work away, and
resources a command would exhaust. The file types are every file auvtune reads:
vehicle, study, scenario, thruster TOML, thrust-curve CSV, disturbance CSV (a
scenario's ``t_loss`` table), log CSV, waypoint TOML, reference CSV, model
file and the reproduction's settings.

A refusal is checked the same way everywhere (:func:`refused`): the CLI entry
point run in-process exits with 2, stderr is exactly one line ``error: ...``
naming the field or option, the value and what was expected, there is no
traceback, and no file in the working directory (or the ones the command names)
was created, changed or removed. The readers the CLI never reaches (waypoints,
reference CSV, model files), and the settings, whose command (``reproduce --settings``)
would run the whole reproduction once read, are called as the library's API and must
raise an :class:`~auvtune.errors.AuvtuneError` of one line (the CLI's refusal of a bad
settings file is in tests/test_report.py).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import os
import shutil
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import one_line_error, run
from input_files import valid_files

from auvtune import reference, search, sysid
from auvtune.errors import AuvtuneError
from auvtune.report import load_experiment
from auvtune.scenarios import load_scenarios
from auvtune.sysid.models import load_models

SIM = ["simulate", "heading", "--params=0,-39,-40"]
LATIN1 = b"# caf\xe9\n"  # a Latin-1 e acute (UTF-8 would be two bytes), at byte 5 of line 1
BOM = b"\xef\xbb\xbf"


# ================================================================== the valid files
@pytest.fixture(scope="module")
def base(tmp_path_factory) -> dict[str, bytes]:
    """File name -> bytes of a valid file of each type (the log: 10 s of synthetic surge, as
    `auvtune experiment` writes it)."""
    log = tmp_path_factory.mktemp("log") / "log.csv"
    exp = sysid.experiment("surge", duration=10.0, seed=0)
    sysid.write_log(log, exp, forces=("X",), comments=["synthetic surge log"])
    return valid_files(log.read_bytes())


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    """A results database with one small study (surge, accuracy 20: nine candidates)."""
    path = tmp_path_factory.mktemp("db") / "s.db"
    study = search.run_study(search.default_config("surge", accuracy=20), path, progress=None)
    study.store.close()  # its write-ahead log is folded into the file now, not at a later gc
    return path


@pytest.fixture
def work(base, tmp_path, monkeypatch) -> Path:
    """An empty working directory holding one valid file of each type."""
    for name, data in base.items():
        (tmp_path / name).write_bytes(data)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def snapshot(*roots) -> dict:
    """Every file and directory under ``roots``: path -> bytes (None for a directory)."""
    out = {}
    for root in map(Path, roots):
        if root.is_file():
            out[root] = root.read_bytes()
            continue
        for p in root.rglob("*"):
            out[p] = None if p.is_dir() else p.read_bytes()
    return out


def refused(argv, capsys, root, *words, watch=()) -> str:
    """Run the CLI: exit 2, one line ``error: ...`` holding ``words`` and an expectation, no
    traceback, nothing under ``root`` (or the paths in ``watch``) changed. Returns the line."""
    before = snapshot(root, *watch)
    code, _, err = run(argv, capsys)
    line = one_line_error(code, err, *words, preflight=False)
    assert ": expected " in line, line
    assert snapshot(root, *watch) == before, "a refused command changed files on disk"
    return line


def library_refuses(call, root, *words) -> str:
    """A library reader's refusal: an AuvtuneError of one line holding ``words``; no file
    changed."""
    before = snapshot(root)
    with pytest.raises(AuvtuneError) as info:
        call()
    line = str(info.value)
    assert "\n" not in line and ": expected " in line, line
    for w in words:
        assert w in line, (w, line)
    assert snapshot(root) == before
    return line


# ================================================================== every file type
#: File type -> (the file, how auvtune reads it: CLI arguments, or a library call).
READERS = {
    "vehicle": ("vehicle.toml", ["vehicle", "show", "vehicle.toml", "--json"]),
    "study": (
        "study.toml",
        ["tune", "heading", "--study-file", "study.toml", "--accuracy", "20", "--json"],
    ),
    "scenario": ("scenarios.toml", ["scenarios", "show", "scenarios.toml", "--json"]),
    "thruster": ("thrusters.toml", SIM + ["--thrusters", "thrusters.toml", "--json"]),
    "curve": ("curve.csv", SIM + ["--thrusters", "curved.toml", "--json"]),
    "disturbance": ("tloss.csv", ["scenarios", "show", "tloss.toml", "--json"]),
    "log": ("log.csv", ["identify", "log.csv", "--model", "surge", "--method", "pem", "--json"]),
    "waypoint": ("waypoints.toml", lambda: reference.waypoints("waypoints.toml")),
    "reference": ("reference.csv", lambda: reference.from_csv("reference.csv")),
    "model": ("models.toml", lambda: load_models("models.toml")),
    "settings": ("settings.toml", lambda: load_experiment("settings.toml")),
}


def _read(kind, capsys, db_path):
    """Run the reader of ``kind`` in the working directory; return what it read (the
    command's JSON, or the library's object)."""
    _, how = READERS[kind]
    if callable(how):
        return how()
    argv = how + (["--db", db_path] if how[0] == "tune" else [])
    code, out, err = run(argv, capsys)
    assert code == 0, err
    return json.loads(out)


def _refuse(kind, capsys, root, *words):
    _, how = READERS[kind]
    if callable(how):
        return library_refuses(how, root, *words)
    argv = how + (["--db", "x.db"] if how[0] == "tune" else [])
    return refused(argv, capsys, root, *words)


def assert_same(a, b, where="") -> None:
    """``a`` and ``b`` hold the same values (dataclasses, dicts and arrays compared field by
    field)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


def _ids(cases):
    return [c[0] for c in cases]


def _args(cases):
    """The cases without their ids."""
    return [c[1:] for c in cases]


@pytest.mark.parametrize("kind", READERS)
def test_a_latin1_byte_names_the_file_line_and_byte(kind, work, capsys):
    name, _ = READERS[kind]
    (work / name).write_bytes(LATIN1 + (work / name).read_bytes())
    _refuse(kind, capsys, work, f"{name}:1: byte 5 = b'\\xe9': expected UTF-8 text")


@pytest.mark.parametrize("kind", READERS)
def test_a_utf16_file_is_refused_at_its_first_byte(kind, work, capsys):
    name, _ = READERS[kind]
    (work / name).write_bytes((work / name).read_text(encoding="utf-8").encode("utf-16"))
    _refuse(kind, capsys, work, f"{name}:1: byte 0 = b'\\xff': expected UTF-8 text")


def test_a_latin1_degree_sign_in_a_log_header_names_its_line(work, capsys):
    text = (work / "log.csv").read_bytes()
    header = text.index(b"time,")
    line = text.count(b"\n", 0, header) + 1
    (work / "log.csv").write_bytes(text.replace(b"time,X,u", b"time,X,u \xb0C", 1))
    refused(
        READERS["log"][1],
        capsys,
        work,
        f"log.csv:{line}: byte {text.index(b'time,X,u') + 9} = b'\\xb0'",
    )


@pytest.mark.parametrize("kind", READERS)
def test_a_utf8_byte_order_mark_is_accepted_and_changes_nothing(kind, work, capsys):
    name, _ = READERS[kind]
    plain = _read(kind, capsys, "plain.db")
    (work / name).write_bytes(BOM + (work / name).read_bytes())
    marked = _read(kind, capsys, "bom.db")
    if kind == "study":  # same configuration (its hash names the study), same optimum
        assert (marked["study"], marked["best"]) == (plain["study"], plain["best"])
    elif kind == "log":
        assert marked["estimates"] == plain["estimates"]
    else:
        assert_same(marked, plain)
    if kind == "disturbance":  # the table is read again when the scenario runs
        tl = load_scenarios("tloss.toml").disturbances[0].t_loss[0]
        (work / name).write_bytes((work / name).read_bytes()[len(BOM) :])
        plain_tl = load_scenarios("tloss.toml").disturbances[0].t_loss[0]
        np.testing.assert_array_equal(tl.series(3001, 0.01), plain_tl.series(3001, 0.01))


# ------------------------------------------------------------------ files that do not parse
NOT_PARSED = [
    ("vehicle", b"[rigid_body\nm = 10\n", "vehicle.toml: TOML = ", "expected valid TOML"),
    ("study", b"subsystem = heading\n", "study.toml: TOML = ", "expected valid TOML"),
    ("scenario", b"[[disturbances]\n", "scenarios.toml: TOML = ", "expected valid TOML"),
    ("thruster", b"[thruster_model]\nlag = = 1\n", "thrusters.toml: TOML = ", "valid TOML"),
    ("curve", b"pwm_us,thrust_kgf\n1100,-4.1\n1500,zero\n", "line 3 = '1500,zero'", "numbers"),
    ("disturbance", b"t,u\n0,0,0\n1,1\n", "t_loss[0].file = ", "expected a readable CSV"),
    (
        "log",
        b"time,X,u\n" + b"".join(b"%d,1,%s\n" % (k, b"x" if k == 7 else b"0") for k in range(30)),
        "log.csv:9: u[row 8] = 'x'",
        "expected a finite number",
    ),
    ("waypoint", b"times = [6, 12\n", "waypoints.toml: TOML = ", "expected valid TOML"),
    ("model", b"[surge\n", "models.toml: TOML = ", "expected valid TOML"),
    ("settings", b"[causes]\nm = [3, 5\n", "settings.toml: TOML = ", "expected valid TOML"),
    # valid TOML that tomllib cannot hold: it raised ValueError and RecursionError
    (
        "vehicle",
        b"[rigid_body]\nm = " + b"1" * 5000 + b"\n",
        "vehicle.toml: TOML = 'Exceeds the limit (4300 digits) for integer string conversion",
        "expected values Python can read",
    ),
    (
        "study",
        b"x = " + b"[" * 3000 + b"]" * 3000 + b"\n",
        "study.toml: TOML = 'arrays or tables nested too deeply'",
        "expected valid TOML",
    ),
]


@pytest.mark.parametrize("kind, data, field, expected", NOT_PARSED, ids=[c[0] for c in NOT_PARSED])
def test_a_file_that_does_not_parse_is_one_line(kind, data, field, expected, work, capsys):
    name, _ = READERS[kind]
    (work / name).write_bytes(data)
    _refuse(kind, capsys, work, field, expected)


@pytest.mark.parametrize("kind", READERS)
def test_a_file_larger_than_its_text_may_be_is_refused_before_it_is_read(
    kind, work, capsys, monkeypatch
):
    """A file is read whole and parsed in memory (a device such as /dev/zero never ends):
    one larger than an eighth of the memory limit is refused, naming the limit."""
    name, _ = READERS[kind]
    largest = max(p.stat().st_size for p in work.iterdir() if p.is_file())
    with open(work / name, "ab") as fh:  # refused before it is decoded: any bytes will do
        fh.write(b"\n" * (largest + 100 - (work / name).stat().st_size))
    monkeypatch.setenv("AUVTUNE_MAX_MEMORY", str(8 * (largest + 50)))
    _refuse(kind, capsys, work, f"= '{name}': expected ", "AUVTUNE_MAX_MEMORY")


@pytest.mark.parametrize(
    "argv, words",
    [
        (["vehicle", "init", "--from", "foo", "--out", "x.toml"], "'--from': 'foo' is not one of"),
        (["identify", "log.csv", "--start", "foo"], "'--start': 'foo' is not one of"),
        (["tune", "heading", "--nosuch"], "No such option '--nosuch'"),
        (["simulate", "heading"], "Missing option '--params'"),
    ],
)
def test_a_usage_error_is_one_line_that_points_at_the_help(argv, words, work, capsys):
    """Click's own refusals (a value not among the choices, an unknown or missing option)
    were its usage, a hint and the error on four lines."""
    code, _, err = run(argv, capsys)
    line = one_line_error(code, err, words, preflight=False)
    assert line.endswith(
        f"(see 'auvtune {' '.join(argv[: 2 if argv[0] == 'vehicle' else 1])} --help')"
    )


def test_a_log_typed_after_a_held_out_one_is_refused_not_fitted(work, capsys):
    """``--holdout a b`` holds out a and fits b: the option takes one value, so the log meant
    to be held out went into the fit, without a word."""
    shutil.copy(work / "log.csv", work / "held.csv")
    shutil.copy(work / "log.csv", work / "more.csv")
    argv = ["identify", "log.csv", "--model", "surge", "--holdout", "held.csv", "more.csv"]
    refused(argv, capsys, work, "--holdout = 'held.csv': expected one log per --holdout")
    argv = ["identify", "log.csv", "--model", "surge", "--holdout=held.csv", "more.csv"]
    refused(argv, capsys, work, "'more.csv' after it would be fitted")
    (work / "more.csv").unlink()  # the order the help gives still works: logs, then options
    code, _, err = run(
        [
            "identify",
            "log.csv",
            "--model",
            "surge",
            "--method",
            "pem",
            "--holdout",
            "held.csv",
            "--json",
        ],
        capsys,
    )
    assert code == 0, err


def test_a_recorded_input_delay_out_of_range_is_refused_not_dropped(work, capsys):
    """validate applies the delay a vehicle file's identification recorded; a hand-edited
    value it could not use was dropped without a word (the fit ran without a delay)."""
    code, _, err = run(
        ["identify", "log.csv", "--model", "surge", "--method", "pem", "--delay", "0.1"]
        + ["--out", "id.toml"],
        capsys,
    )
    assert code == 0, err
    text = (work / "id.toml").read_text()
    assert "input_delay_s = 0.1" in text
    (work / "id.toml").write_text(text.replace("input_delay_s = 0.1", "input_delay_s = nan"))
    argv = ["validate", "log.csv", "--model", "surge", "--vehicle", "id.toml"]
    refused(argv, capsys, work, "id.toml: provenance.input_delay_s = nan: expected a delay")


def test_a_heading_in_degrees_read_as_radians_is_refused_at_its_wrap(work, capsys):
    """A yaw in degrees mapped without its factor gave rates 57 times too large, and the
    fit an effective inertia thousands of times the vehicle's, written with exit 0. Degrees
    that wrap at +-180 step by about 360, which radians never do."""
    exp = sysid.experiment("yaw", duration=20.0, seed=0)  # psi spans 0.8 rad
    sysid.write_log(work / "yaw.csv", exp)
    lines = (work / "yaw.csv").read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    deg = [(float(r[-1]) * 180 / np.pi + 350.0) % 360.0 - 180.0 for r in rows]  # 170 deg on
    wrap = next(i for i in range(1, len(deg)) if abs(deg[i] - deg[i - 1]) > 300)
    body = [",".join([*r[:-2], f"{d:.6f}"]) for r, d in zip(rows, deg)]  # r derived from it
    (work / "yaw.csv").write_text("\n".join(["time,X,Y,Z,K,M,N,psi", *body]) + "\n")
    argv = ["identify", "yaw.csv", "--model", "yaw", "--method", "pem"]
    line = refused(argv, capsys, work, f"yaw.csv:{wrap + 2}: psi[row {wrap + 1}] = ")
    assert "expected psi in radians" in line and "--map psi=psi*0.017453292519943295" in line
    compass = [  # 0..360, 350 deg at the start
        ",".join([*r[:-2], f"{(float(r[-1]) * 180 / np.pi - 10.0) % 360.0:.6f}"]) for r in rows
    ]
    (work / "yaw.csv").write_text("\n".join(["time,X,Y,Z,K,M,N,psi", *compass]) + "\n")
    refused(argv, capsys, work, "expected psi in radians (it steps from ")
    # radians of many turns, unwrapped as the logger wrote them: read
    turns = [",".join([*r[:-2], f"{float(r[-1]) + 0.05 * k:.6f}"]) for k, r in enumerate(rows)]
    (work / "yaw.csv").write_text("\n".join(["time,X,Y,Z,K,M,N,psi", *turns]) + "\n")
    code, _, err = run(argv, capsys)
    assert code == 0, err
    (work / "yaw.csv").write_text(  # the factor given: read
        "\n".join(["time,X,Y,Z,K,M,N,yaw_deg", *body]) + "\n"
    )
    code, _, err = run(argv + ["--map", "yaw_deg=psi*0.017453292519943295"], capsys)
    assert code == 0, err


def test_a_study_files_reference_is_judged_after_the_options_typed_over_it(work, capsys):
    """The floor of 20 samples holds for the reference the command runs: a study file's
    coarse dt that --dt replaces is no reason to refuse, and a --signal that shortens the
    file's reference below the floor is refused, naming the file's dt."""
    text = (work / "study.toml").read_text()
    (work / "study.toml").write_text(text.replace("dt = 0.01", "dt = 10.0", 1))
    base = ["tune", "heading", "--study-file", "study.toml", "--accuracy", "20", "--json"]
    code, _, err = run([*base, "--dt", "0.5", "--db", "a.db"], capsys)
    assert code == 0, err
    (work / "study.toml").write_text(text.replace("dt = 0.01", "dt = 1.0", 1))  # 31 samples
    code, _, err = run([*base, "--db", "b.db"], capsys)
    assert code == 0, err
    gc.collect()  # the runs' stores close, folding their write-ahead logs into the files now
    argv = [*base, "--signal", "step", "--db", "c.db"]  # 10 s: 11 samples
    refused(argv, capsys, work, "study.toml: engine.dt = 1.0: expected at most 0.5263 s")


def test_a_results_json_nested_too_deeply(work, capsys):
    """It ended in a RecursionError's traceback."""
    (work / "rep").mkdir()
    (work / "rep" / "results.json").write_text("[" * 100_000 + "]" * 100_000)
    refused(["report", "rep"], capsys, work, "folder = 'rep': expected a readable results.json")


def test_a_reference_csv_with_a_short_row(work):
    """It raised TypeError (float() of None)."""
    (work / "reference.csv").write_bytes(b"t,value\n0,0\n1\n2,1\n")
    library_refuses(
        READERS["reference"][1], work, "reference.csv:3: row = ['1']: expected 2 cells"
    )


def test_a_reference_csv_value_whose_derivatives_overflow(work):
    """A value of 1e300 is finite, but its finite-difference rate is not: the fuzzer found
    numpy's overflow warning and an infinite derivative."""
    (work / "reference.csv").write_bytes(b"t,value\n0,0\n1,1e300\n")
    library_refuses(
        READERS["reference"][1],
        work,
        "reference.csv:3: value = 1e+300: expected a finite number of magnitude <= 1e+09",
    )


def test_an_inline_vehicle_that_is_not_toml(work, capsys):
    study = (work / "study.toml").read_text()
    (work / "study.toml").write_text('vehicle = { toml = "[rigid_body" }\n' + study)
    refused(
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        capsys,
        work,
        "study.toml: vehicle.toml = '[rigid_body': expected the text of a vehicle file",
    )


# ================================================================== values
def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


#: (id, file, old text, new text, CLI arguments, words of the refusal)
FILE_VALUES = [
    (
        "vehicle m = 1e308 (vehicle show raised LinAlgError)",
        "vehicle.toml",
        "m = 10.0",
        "m = 1e308",
        ["vehicle", "show", "vehicle.toml"],
        ["vehicle.toml: rigid_body.m = 1e+308: expected a finite number of magnitude <= 1e+09"],
    ),
    (
        "a 1e308 lever arm (gave zero thrust figures)",
        "vehicle.toml",
        "l_y3 = 0.11",
        "l_y3 = 1e308",
        SIM + ["--vehicle", "vehicle.toml", "--thrusters", "t200"],
        ["vehicle.toml: thrusters.l_y3 = 1e+308: expected a finite number of magnitude"],
    ),
    (
        "a vehicle coefficient that is a string",
        "vehicle.toml",
        "X_u = -5.0",
        'X_u = "-5"',
        ["vehicle", "show", "vehicle.toml"],
        ["vehicle.toml: surge.X_u = '-5': expected a finite number"],
    ),
    (
        'smooth = "no" (ran smoothed)',
        "study.toml",
        "smooth = false",
        'smooth = "no"',
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: reference.smooth = 'no': expected true or false"],
    ),
    (
        'engine.bound = "x" (reached numba)',
        "study.toml",
        'desired = "paper"',
        'desired = "paper"\nbound = "x"',
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: engine.bound = 'x': expected a positive finite number"],
    ),
    (
        "X_u = +5: an unstable surge blamed on the amplitudes",
        "vehicle.toml",
        "X_u = -5.0",
        "X_u = 5.0",
        ["experiment", "--model", "surge", "--vehicle", "vehicle.toml", "--out", "e.csv"],
        ["vehicle = 'vehicle.toml': expected a vehicle whose surge model is stable"],
    ),
    (
        "grid.search.eta from -2 (named the parameter, at -1.5, no file)",
        "study.toml",
        "[reference]",
        "[grid.search]\neta = [-2.0, 0.5, 0.5]\n\n[reference]",
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: grid.search.eta = [-2.0, 0.5, 0.5]: expected START and STOP that eta"],
    ),
    (
        "grid.search.phi from 0",
        "study.toml",
        "[reference]",
        "[grid.search]\nphi = [0.0, 2.0, 0.5]\n\n[reference]",
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: grid.search.phi = [0.0, 2.0, 0.5]: expected START and STOP", "positive"],
    ),
    (
        "engine.dt = 10: 4 samples (an optimum of noise, exit 0)",
        "study.toml",
        "dt = 0.01",
        "dt = 10.0",
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: engine.dt = 10.0: expected at most 1.579 s (the 30 s reference needs"],
    ),
    (
        "reference.duration = 0.05: 6 samples (exit 0)",
        "study.toml",
        "smooth = false",
        "smooth = false\nduration = 0.05",
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: reference.duration = 0.05: expected at least 0.19 s (at dt = 0.01 s"],
    ),
    (
        "engine.bound = nan (every candidate diverged, exit 0)",
        "study.toml",
        'desired = "paper"',
        'desired = "paper"\nbound = nan',
        ["tune", "heading", "--study-file", "study.toml", "--db", "x.db"],
        ["study.toml: engine.bound = nan: expected a positive finite number"],
    ),
    (
        "[table2] without error (KeyError after the sweep)",
        "study.toml",
        "error = 2.98\n",
        "",
        ["tune", "heading", "--study-file", "study.toml", "--accuracy", "20", "--db", "x.db"],
        ["study.toml: table2.error = <missing>: expected a finite number"],
    ),
    (
        "a scenario count that is a string",
        "scenarios.toml",
        "samples = 8",
        'samples = "8"',
        ["scenarios", "show", "scenarios.toml"],
        ["scenarios.toml: uncertainty.samples = '8': expected an integer >= 1"],
    ),
    (
        "uncertainty.samples = 1e308 (hung)",
        "scenarios.toml",
        "samples = 8",
        "samples = 1e308",
        ["scenarios", "show", "scenarios.toml"],
        ["scenarios.toml: uncertainty.samples = 1e+308: expected an integer >= 1, at most 10,000"],
    ),
    (
        "a thruster lag that is a string",
        "thrusters.toml",
        "lag = 0.1",
        'lag = "fast"',
        SIM + ["--thrusters", "thrusters.toml"],
        ["thrusters.toml: thruster_model.lag = 'fast': expected a finite number >= 0 (s)"],
    ),
    (
        "a 1e308 thrust in a curve (overflowed to inf N)",
        "curve.csv",
        "1900,",
        "1900,1e308,",
        SIM + ["--thrusters", "curved.toml"],
        ["curve.csv: thrust_kgf = ", "expected a list of numbers in [-1e+09, 1e+09]"],
    ),
    (
        "a disturbance table with one row",
        "tloss.csv",
        "10,-0.1\n30,-0.1\n",
        "",
        ["scenarios", "show", "tloss.toml"],
        ["tloss.toml: disturbances[0].t_loss[0].file = ", "two or more rows of numbers"],
    ),
    (
        "an empty disturbance table (IndexError in genfromtxt)",
        "tloss.csv",
        "t,u\n0,0\n10,-0.1\n30,-0.1\n",
        "",
        ["scenarios", "show", "tloss.toml"],
        ["tloss.toml: disturbances[0].t_loss[0].file = ", "(the file has none)"],
    ),
    (
        "a disturbance header ending in '#' and no rows (genfromtxt only warned)",
        "tloss.csv",
        "t,u\n0,0\n10,-0.1\n30,-0.1\n",
        "t,u#\n",
        ["scenarios", "show", "tloss.toml"],
        ["tloss.toml: disturbances[0].t_loss[0].file = ", "(the file has none)"],
    ),
]


@pytest.mark.parametrize(
    "file, old, new, argv, words", [c[1:] for c in FILE_VALUES], ids=[c[0] for c in FILE_VALUES]
)
def test_a_bad_value_in_a_file(file, old, new, argv, words, work, capsys):
    _edit(work / file, old, new)
    refused(argv, capsys, work, *words)


def test_a_log_value_of_1e200(work, capsys):
    """It reached scipy's least squares (an x_scale error); now the reader refuses it."""
    lines = (work / "log.csv").read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("time,")) + 1
    cells = lines[first].split(",")
    cells[1] = "1e200"
    lines[first] = ",".join(cells)
    (work / "log.csv").write_text("\n".join(lines) + "\n")
    refused(
        ["identify", "log.csv", "--model", "surge"],
        capsys,
        work,
        f"log.csv:{first + 1}: X[row 1] = 1e+200: expected a finite number of magnitude <= 1e+09",
    )


def test_a_model_file_with_a_bad_value(work):
    _edit(work / "models.toml", 'inputs = ["X"]', 'inputs = "X"')
    library_refuses(
        READERS["model"][1], work, "models.toml: surge.inputs = 'X': expected a non-empty list"
    )


@pytest.mark.parametrize(
    "old, new, expected",
    [
        (
            "values = [1.5, 1.0, 0]",
            "values = ['a', 1.0, 0]",
            "a list of numbers in [-1e+09, 1e+09]",
        ),
        ("duration = 30", "duration = 'x'", "a finite number > 0 (s)"),
    ],
    ids=["a value", "the duration"],
)
def test_a_waypoint_that_is_a_string(old, new, expected, work):
    """It raised ValueError (float() of the string)."""
    _edit(work / "waypoints.toml", old, new)
    library_refuses(READERS["waypoint"][1], work, f"waypoints.toml: {new}: expected {expected}")


# ------------------------------------------------------------------ options
OPTION_VALUES = [
    (
        "results --top 1e23",
        ["results", "--db", "DB", "--top", "1e23"],
        ["--top = 1e+23: expected an integer in [1, 1000000]"],
    ),
    (
        "results --level 99 (printed an empty table)",
        ["results", "--db", "DB", "--level", "99"],
        ["--level = 99: expected a level of study", "(it has: 0)"],
    ),
    (
        "experiment --seed -1",
        ["experiment", "--model", "surge", "--seed", "-1", "--out", "log2.csv"],
        ["--seed = -1: expected an integer >= 0"],
    ),
    (
        "--accuracy 1e-14 (ZeroDivisionError)",
        ["tune", "heading", "--accuracy", "1e-14", "--db", "x.db"],
        ["--accuracy = 1e-14: expected a positive step >= 1e-12"],
    ),
    (
        "--accuracy 1e-20 (int64 overflow)",
        ["tune", "heading", "--accuracy", "1e-20", "--db", "x.db"],
        ["--accuracy = 1e-20: expected a positive step >= 1e-12"],
    ),
    (
        "simulate --duration nan (ran 30 s)",
        SIM + ["--duration", "nan"],
        ["--duration = nan: expected a finite number > 0 (s)"],
    ),
    (
        "tune --duration nan",
        ["tune", "heading", "--duration", "nan", "--db", "x.db"],
        ["--duration = nan: expected"],
    ),
    (
        "--dt 50 with a 30 s reference (two samples, said ok)",
        ["simulate", "surge", "--params=2,40", "--dt", "50"],
        ["--dt = 50.0: expected at most 1.579 s", "needs at least 20 samples"],
    ),
    (
        "--max-candidates 0 (became 5,000,000)",
        ["tune", "heading", "--max-candidates", "0", "--db", "x.db"],
        ["--max-candidates = 0: expected a positive integer"],
    ),
    (
        "--refine finer than --accuracy (was dropped)",
        ["tune", "heading", "--accuracy", "10", "--refine", "5", "--db", "x.db"],
        ["--refine = 5.0: expected a step >= the accuracy 10"],
    ),
    (
        "--keep 1e308 (OverflowError in the pre-flight)",
        [
            "tune",
            "heading",
            "--accuracy",
            "10",
            "--refine",
            "20",
            "--keep",
            "1e308",
            "--db",
            "x.db",
        ],
        ["--keep = 1000000000", "expected an integer >= 1, at most 1,000,000"],
    ),
    (
        "--moves 1e308 (OverflowError in the pre-flight)",
        [
            "tune",
            "heading",
            "--accuracy",
            "10",
            "--refine",
            "20",
            "--moves",
            "1e308",
            "--db",
            "x.db",
        ],
        ["--moves = 1000000000", "expected an integer >= 0, at most 1,000"],
    ),
    (
        "identify --dt 1e-320 (OverflowError: the sample count is inf)",
        ["identify", "log.csv", "--model", "surge", "--dt", "1e-320"],
        ["--dt = 1e-320: expected"],
    ),
    (
        "simulate --substeps 1e23 (numba's TypingError: 'Int value is too large')",
        SIM + ["--substeps", "1e23"],
        ["--substeps = 1e+23: expected an integer in [1, "],
    ),
    (
        "--max-gap -5",
        ["identify", "log.csv", "--model", "surge", "--max-gap", "-5"],
        ["--max-gap = -5.0: expected", "> 0 (s)"],
    ),
    (
        "simulate surge --eta 5 (was ignored)",
        ["simulate", "surge", "--params=2,40", "--eta", "5"],
        ["--eta = 5.0: expected nothing for surge"],
    ),
    (
        "identify --dt 1e-9 (MemoryError)",
        ["identify", "log.csv", "--model", "surge", "--dt", "1e-9"],
        ["--dt = 1e-09: expected at most 10,000,000 samples per signal"],
    ),
    (
        "experiment --duration 1e9 (MemoryError)",
        ["experiment", "--model", "surge", "--duration", "1e9", "--out", "log2.csv"],
        ["--duration = 1000000000.0: expected at most 10,000,000 samples per signal"],
    ),
]


@pytest.mark.parametrize("argv, words", _args(OPTION_VALUES), ids=_ids(OPTION_VALUES))
def test_a_bad_option_value(argv, words, work, db, capsys):
    argv = [str(db) if a == "DB" else a for a in argv]
    refused(argv, capsys, work, *words, watch=[db])


def test_refine_coarser_than_accuracy_is_kept(work, capsys):
    code, out, err = run(
        ["tune", "heading", "--accuracy", "10", "--refine", "20", "--db", "r.db", "--json"], capsys
    )
    assert code == 0, err
    levels = json.loads(out)["refinement"]["levels"]
    assert [(lv["kind"], lv["accuracy"]) for lv in levels] == [("grid", 20.0), ("refine", 10.0)]


# ------------------------------------------------------------------ output paths
OUTPUTS = [
    (
        "identify --out in a missing directory (failed after the fit)",
        ["identify", "log.csv", "--model", "surge", "--out", "missing/dir/x.toml"],
        "--out = 'missing/dir/x.toml': expected a file path in an existing directory "
        "('missing/dir' does not exist)",
    ),
    (
        "experiment --out under a file",
        ["experiment", "--model", "surge", "--out", "vehicle.toml/log.csv"],
        "--out = 'vehicle.toml/log.csv': expected a file path in an existing directory "
        "('vehicle.toml' is a file)",
    ),
    (
        "results --csv under a file",
        ["results", "--db", "DB", "--csv", "vehicle.toml/all.csv"],
        "--csv = 'vehicle.toml/all.csv': expected a file path in an existing directory",
    ),
    (
        "results --csv in a missing directory",
        ["results", "--db", "DB", "--csv", "missing/all.csv"],
        "('missing' does not exist)",
    ),
    (
        "simulate --out of a name the system refuses (traceback once)",
        SIM + ["--out", "r" * 300],
        "path = 'rrr",
    ),
    (
        "simulate --out under a file",
        SIM + ["--out", "vehicle.toml/run"],
        "--out = 'vehicle.toml/run': expected a directory ('vehicle.toml' is a file)",
    ),
    (
        "tune --db in a missing directory (refused after the pre-flight)",
        ["tune", "heading", "--accuracy", "20", "--db", "missing/x.db"],
        "--db = 'missing/x.db': expected a file in an existing directory",
    ),
]


@pytest.mark.parametrize("argv, words", _args(OUTPUTS), ids=_ids(OUTPUTS))
def test_an_output_path_is_checked_before_the_work(argv, words, work, db, capsys):
    argv = [str(db) if a == "DB" else a for a in argv]
    refused(argv, capsys, work, words, watch=[db])


# ------------------------------------------------------------------ databases
def test_a_foreign_sqlite_file_with_a_studies_table(work, capsys):
    con = sqlite3.connect(work / "other.db")
    con.execute("CREATE TABLE studies (id INTEGER, note TEXT)")
    con.execute("INSERT INTO studies VALUES (1, 'not auvtune')")
    con.commit()
    con.close()
    for argv in (
        ["results", "--db", "other.db"],
        ["tune", "surge", "--accuracy", "20", "--db", "other.db"],
    ):
        refused(argv, capsys, work, "--db = 'other.db': expected an auvtune results database")


@contextlib.contextmanager
def read_only(path: Path):
    """``path`` made read-only for the block (root ignores file modes: the immutable flag)."""
    if os.geteuid() != 0:
        path.chmod(0o444)
        try:
            yield
        finally:
            path.chmod(0o644)
        return
    if shutil.which("chattr") is None:
        pytest.skip("running as root without chattr: cannot make a file read-only")
    if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not supported here")
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


def test_a_read_only_database(work, db, capsys):
    shutil.copy(db, work / "ro.db")
    with read_only(work / "ro.db"):
        refused(
            ["tune", "surge", "--accuracy", "10", "--db", "ro.db"],
            capsys,
            work,
            "--db = 'ro.db': expected a database file auvtune can write",
        )
