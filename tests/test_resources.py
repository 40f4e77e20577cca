"""Resource limits: every unbounded input refused in one line, before allocating.

Each command case runs in a subprocess under a 6 GiB address-space limit (exit code 2,
one line on stderr, a few seconds; an allocation before the refusal would end in a
MemoryError traceback instead); the library cases check the refusal and that the limits
follow ``AUVTUNE_MAX_SAMPLES`` / ``AUVTUNE_MAX_MEMORY``.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from auvtune import reference as refmod
from auvtune import resources, search
from auvtune.cli import main
from auvtune.errors import ValidationError
from auvtune.resources import ArraySpec, ResourceError, preflight
from auvtune.scenarios import load_scenarios
from auvtune.sysid.logs import load_experiment
from auvtune.vehicle import default_vehicle

#: Address space a refused command runs in: the interpreter, numpy, numba and scipy fit with
#: room to spare, the arrays the unbounded commands asked for (7.5 to 224 GiB) do not, so an
#: allocation before the refusal would end in a MemoryError traceback, not in the one line.
#: (The child's peak RSS is no measure here: a child forked from a large test process starts
#: with the parent's resident pages counted.)
ADDRESS_SPACE = 6 * 2**30


def _limit_address_space() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


SECONDS = 20.0  # generous for a loaded machine: a refusal itself takes about 2 s of imports


def run_cli(*args: str, env: dict | None = None) -> tuple[subprocess.CompletedProcess, float]:
    """Run ``auvtune ARGS`` in a child (:data:`ADDRESS_SPACE`); returns it and its wall time."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        child = subprocess.Popen(
            [sys.executable, "-m", "auvtune.cli", *args],
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            env={**os.environ, **(env or {})},
            preexec_fn=_limit_address_space,
        )
        _, status, _ = os.wait4(child.pid, 0)
        seconds = time.perf_counter() - t0
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        proc = subprocess.CompletedProcess(child.args, child.returncode, out.read(), err.read())
    return proc, seconds


def assert_refused(proc, seconds: float, *words: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert seconds < SECONDS, seconds
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def yaw_log(tmp_path_factory) -> Path:
    """A short synthetic yaw log (10 s at 50 Hz)."""
    path = tmp_path_factory.mktemp("log") / "yaw.csv"
    try:
        main(["experiment", "--model", "yaw", "--duration", "10", "--out", str(path)])
    except SystemExit as exc:
        assert exc.code in (0, None)
    return path


def _rows(path: Path) -> tuple[list[str], list[str]]:
    lines = path.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    return lines[: head + 1], lines[head + 1 :]


# ---------------------------------------------------------------- commands
PARAMS = "--params=-0,-39,-40"


@pytest.mark.parametrize(
    "args, words",
    [
        (("tune", "heading", "--duration", "1e7"), ("candidates x 1,000,000,001 samples",)),
        (("simulate", "heading", PARAMS, "--dt", "1e-9"), ("30,000,000,001 samples",)),
        (("simulate", "heading", PARAMS, "--duration", "1e7"), ("a duration of at most",)),
        (("simulate", "heading", PARAMS, "--dt", "1e-320"), ("a dt of at least",)),
        (("experiment", "--model", "yaw", "--duration", "1e9"), ("--duration",)),
    ],
    ids=["tune-duration", "simulate-dt", "simulate-duration", "simulate-tiny-dt", "experiment"],
)
@pytest.mark.slow
def test_an_unbounded_command_is_refused(args, words, tmp_path):
    extra = ["--db", str(tmp_path / "s.db")] if args[0] == "tune" else []
    if args[0] == "experiment":
        extra = ["--out", str(tmp_path / "e.csv")]
    proc, secs = run_cli(*args, *extra)
    line = assert_refused(proc, secs, *words)
    assert "expected" in line
    assert not (tmp_path / "e.csv").exists()


@pytest.mark.slow
def test_identify_with_a_tiny_dt_is_refused(yaw_log):
    proc, secs = run_cli("identify", "--model", "yaw", str(yaw_log), "--dt", "1e-9")
    assert_refused(proc, secs, "--dt = 1e-09", "AUVTUNE_MAX_SAMPLES", "a dt of at least")


@pytest.mark.slow
def test_a_scenario_file_with_too_many_samples_is_refused(tmp_path):
    text = (Path(resources.__file__).parent / "data/scenarios/realistic.toml").read_text()
    path = tmp_path / "big.toml"
    path.write_text(text.replace("samples = 8", "samples = 100000000"))
    for args in (
        ("scenarios", "show", str(path)),
        ("robust", "heading", "--scenarios", str(path)),
    ):
        extra = ["--db", str(tmp_path / "r.db")] if args[0] == "robust" else []
        proc, secs = run_cli(*args, *extra)
        assert_refused(proc, secs, "uncertainty.samples = 100000000")


@pytest.mark.slow
def test_the_memory_limit_follows_the_environment():
    proc, secs = run_cli("simulate", "heading", PARAMS, env={resources.ENV_MAX_MEMORY: "500KiB"})
    assert_refused(proc, secs, "AUVTUNE_MAX_MEMORY", "recorded trajectory", "Feasible")
    proc, secs = run_cli("simulate", "heading", PARAMS, env={resources.ENV_MAX_MEMORY: "x"})
    assert_refused(proc, secs, "AUVTUNE_MAX_MEMORY = 'x'")


# ---------------------------------------------------------------- logs
def test_a_far_timestamp_is_a_gap_found_before_the_grid(yaw_log, tmp_path):
    """A last stamp of 1e10 s spans 5e11 grid points: the gap is found first, nothing big
    is allocated, and the log before it is identified."""
    head, rows = _rows(yaw_log)
    cells = rows[-1].split(",")
    rows[-1] = ",".join(["1e10", *cells[1:]])
    path = tmp_path / "far.csv"
    path.write_text("\n".join(head + rows) + "\n")
    tracemalloc.start()  # numpy's buffers are traced: this is what the load allocates
    try:
        exps = load_experiment(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 50 * path.stat().st_size + 2**20, peak  # the grid would be 4 TB
    assert len(exps) == 1 and exps[0].samples == len(rows) - 1
    assert any("dropped 1 samples" in n for n in exps[0].notes)


def test_the_grid_outside_the_gaps_is_the_one_of_the_whole_log(yaw_log, tmp_path):
    """Gaps found first give the segments that the full grid gave (same samples, bit for bit)."""
    head, rows = _rows(yaw_log)
    path = tmp_path / "gappy.csv"
    path.write_text("\n".join(head + rows[:150] + rows[200:400] + rows[460:]) + "\n")
    exps = load_experiment(path)
    assert [e.samples for e in exps] == [150, 200, len(rows) - 460]
    t0 = float(rows[0].split(",")[0])
    for e, first in zip(exps, (0, 200, 460)):
        want = [float(r.split(",")[0]) - t0 for r in rows[first : first + e.samples]]
        assert np.allclose(e.t + want[0], want, rtol=0, atol=1e-9)


def test_a_log_grid_over_the_limit(yaw_log, monkeypatch):
    monkeypatch.setenv(resources.ENV_MAX_SAMPLES, "100")
    with pytest.raises(ResourceError, match=r"samples per signal \(AUVTUNE_MAX_SAMPLES\)"):
        load_experiment(yaw_log)
    monkeypatch.setenv(resources.ENV_MAX_SAMPLES, "1000")
    assert load_experiment(yaw_log)[0].samples == 501


# ---------------------------------------------------------------- library
def test_preflight_figures_and_alternative(monkeypatch):
    monkeypatch.delenv(resources.ENV_MAX_SAMPLES, raising=False)
    monkeypatch.delenv(resources.ENV_MAX_MEMORY, raising=False)
    arrays = [("a", (1000, 1000)), ArraySpec("b", (10,), np.int8)]
    assert preflight("x", 1, arrays) == 8_000_010
    with pytest.raises(ResourceError) as info:
        preflight(
            "--dt",
            1e-9,
            [("t", (30_000_000_001,))],
            samples=30_000_000_001,
            alternative=resources.grid_alternative(30.0, 1e-9),
        )
    text = str(info.value)
    assert "\n" not in text
    assert "224 GiB" in text and "30,000,000,001" in text
    assert "a dt of at least 3.001e-06 s, or a duration of at most 0.009999 s" in text
    assert info.value.field == "--dt" and isinstance(info.value, ValidationError)


@pytest.mark.parametrize(
    "value, want",
    [("8GiB", 8 * 2**30), ("512MiB", 2**29), ("2e9", 2_000_000_000), ("3G", 3_000_000_000)],
)
def test_memory_limit_units(monkeypatch, value, want):
    monkeypatch.setenv(resources.ENV_MAX_MEMORY, value)
    assert resources.max_memory() == want


@pytest.mark.parametrize("name", [resources.ENV_MAX_SAMPLES, resources.ENV_MAX_MEMORY])
@pytest.mark.parametrize("value", ["0", "-5", "nan", "inf", "lots", "1.5"])
def test_a_malformed_limit_is_refused(monkeypatch, name, value):
    if name == resources.ENV_MAX_MEMORY and value == "1.5":
        value = "0.5"  # 1.5 bytes rounds to a valid 1
    monkeypatch.setenv(name, value)
    with pytest.raises(ValidationError, match=name):
        preflight("x", 1, [("a", (1,))], samples=1)


def test_the_reference_grid_follows_the_sample_limit(monkeypatch):
    monkeypatch.setenv(resources.ENV_MAX_SAMPLES, "3001")
    assert refmod.schedule("heading").steps == 3001
    monkeypatch.setenv(resources.ENV_MAX_SAMPLES, "3000")
    with pytest.raises(ResourceError, match="a dt of at least 0.01001 s"):
        refmod.schedule("heading")


def test_the_search_preflight_counts_candidates_samples_and_scenarios(monkeypatch):
    cfg = search.default_config("heading", duration=1e5)
    monkeypatch.setenv(resources.ENV_MAX_SAMPLES, "1000000")
    with pytest.raises(ResourceError, match=r"candidates x 10,000,001 samples x 1 scenario"):
        search.make_plan(cfg, calibrate=False)


def test_scenario_series_over_the_memory_limit(monkeypatch):
    monkeypatch.setenv(resources.ENV_MAX_MEMORY, "100MiB")
    s = load_scenarios("realistic")
    with pytest.raises(ResourceError, match="vehicle samples x 4 disturbance cases"):
        s.build(default_vehicle(), 300_001, 0.01)
    assert s.build(default_vehicle(), 3001, 0.01).S == 32
