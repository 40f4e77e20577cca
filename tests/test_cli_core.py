"""The core CLI: `auvtune simulate` and `auvtune vehicle show`.

Most cases call ``auvtune.cli.main`` in-process (the console-script entry point,
with its ``sys.exit`` captured); a few run the installed ``auvtune`` command in a
subprocess to check the real exit code and that no traceback reaches stderr.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
import reference_model as rm
from cli_helpers import one_line_error as assert_one_line_error
from cli_helpers import run, run_json

import auvtune
from auvtune.cli import main
from auvtune.control import design_smc_one
from auvtune.vehicle import default_vehicle


def vehicle_file(tmp_path, name="v.toml", **changes):
    """The default vehicle's TOML with some fields replaced by raw TOML text."""
    text = default_vehicle().to_toml()
    out = []
    section = None
    for ln in text.splitlines():
        if ln.startswith("["):
            section = ln.strip("[]")
        key = ln.split("=")[0].strip()
        if section != "assumptions" and key in changes:
            ln = f"{key} = {changes[key]}"
        out.append(ln)
    p = tmp_path / name
    p.write_text("\n".join(out) + "\n")
    return str(p)


SIM = ["simulate", "heading", "--params=0,-39,-40"]


# ------------------------------------------------------------------ bad input
def test_malformed_toml(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[rigid_body\nm = 10\n")
    code, out, err = run(SIM + ["--vehicle", str(p)], capsys)
    assert_one_line_error(code, err, "bad.toml", "malformed TOML", "expected valid TOML")


def test_unknown_key(tmp_path, capsys):
    p = tmp_path / "v.toml"
    p.write_text(default_vehicle().to_toml().replace("[yaw]", "[yaw]\nN_vv = 2.0"))
    code, out, err = run(["vehicle", "show", str(p)], capsys)
    assert_one_line_error(code, err, "yaw.N_vv = 2.0", "expected one of the known keys N_r")


def test_nan_value(tmp_path, capsys):
    code, _, err = run(SIM + ["--vehicle", vehicle_file(tmp_path, X_u="nan")], capsys)
    assert_one_line_error(code, err, "surge.X_u", "nan", "expected a finite number")


@pytest.mark.parametrize("mass", ["-10.0", "0.0"])
def test_non_positive_mass(tmp_path, capsys, mass):
    code, _, err = run(SIM + ["--vehicle", vehicle_file(tmp_path, m=mass)], capsys)
    assert_one_line_error(code, err, f"rigid_body.m = {mass}", "expected a finite number > 0")


def test_zero_effective_inertia(tmp_path, capsys):
    # I_z = N_rdot = 0.5: the yaw denominator of eq. (3) vanishes
    code, _, err = run(["vehicle", "show", vehicle_file(tmp_path, I_z="0.5")], capsys)
    assert_one_line_error(code, err, "I_z - N_rdot", "0.0", "non-zero effective")


@pytest.mark.parametrize(
    "sub,params,n",
    [
        ("heading", "0,-1", "expected 3"),
        ("diving", "0,-1,-2", "expected 4"),
        ("surge", "1,2,3", "expected 2"),
    ],
)
def test_wrong_number_of_params(capsys, sub, params, n):
    code, _, err = run(["simulate", sub, f"--params={params}"], capsys)
    assert_one_line_error(code, err, "params", n)


def test_non_numeric_and_nan_params(capsys):
    code, _, err = run(["simulate", "surge", "--params=a,b"], capsys)
    assert_one_line_error(code, err, "--params", "'a,b'", "expected comma-separated numbers")
    code, _, err = run(["simulate", "surge", "--params=nan,2"], capsys)
    assert_one_line_error(code, err, "params", "expected finite numbers")


def test_unknown_signal(capsys):
    code, _, err = run(SIM + ["--signal", "chirp"], capsys)
    assert_one_line_error(
        code, err, "--signal = 'chirp'", "expected one of 'schedule', 'step', 'ramp'"
    )


def test_bad_numbers_in_options(capsys):
    code, _, err = run(SIM + ["--dt", "0"], capsys)
    assert_one_line_error(code, err, "--dt = 0.0: expected a finite number > 0 (s)")
    code, _, err = run(SIM + ["--phi", "-1"], capsys)
    assert_one_line_error(code, err, "--phi = -1.0: expected a finite number > 0")
    code, _, err = run(SIM + ["--duration", "-3"], capsys)
    assert_one_line_error(code, err, "--duration = -3.0: expected a finite number > 0 (s)")


def test_missing_vehicle_file(tmp_path, capsys):
    code, _, err = run(SIM + ["--vehicle", str(tmp_path / "nope.toml")], capsys)
    assert_one_line_error(code, err, "nope.toml", "not found")


def test_usage_errors_exit_2(capsys):
    code, _, err = run(["simulate", "roll", "--params=1,2"], capsys)
    assert code == 2 and "Traceback" not in err and "roll" in err


# ------------------------------------------------------------------ simulate
JSON_KEYS = (
    "iae",
    "sae",
    "responsiveness",
    "excluded_samples",
    "peak_thrust",
    "thrust_total_variation",
    "status",
)


def test_simulate_json_heading_matches_reference(capsys, accuracy):
    code, out, err = run(SIM + ["--json"], capsys)
    assert code == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    data = json.loads(lines[0])
    for k in JSON_KEYS:
        assert k in data, k
    assert data["status"] == "ok"
    assert data["iae"] == pytest.approx(0.01 * data["sae"], rel=1e-12)
    assert len(data["peak_thrust"]) == 5 and len(data["thrust_total_variation"]) == 5
    # the figures against the independent reference simulator
    v = default_vehicle()
    d = design_smc_one(v, "heading", (0, -39, -40))
    ref = rm.simulate(v, "heading", rm.table2_schedule("heading"), 0.01, k=d.k[0], h=d.h[0])
    sae = rm.sum_abs_error(ref["desired"], ref["actual"])
    accuracy(
        "CLI heading (0,-39,-40) iae vs reference (relative)",
        abs(data["iae"] - 0.01 * sae) / (0.01 * sae),
        1e-6,
    )
    R, excl = rm.responsiveness(ref["desired"], ref["actual"], 0.01)
    assert data["excluded_samples"] == excl
    assert data["responsiveness"] == pytest.approx(R, abs=1e-4)
    peak = rm.thrust_stats(ref["f"])["peak"]
    np.testing.assert_allclose(data["peak_thrust"], peak, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    "sub,params,signal",
    [
        ("surge", "2,40", "step"),
        ("diving", "0,-1,-2,-3", "sinusoid"),
        ("heading", "-0,-4,-6", "ramp"),
    ],
)
def test_simulate_json_other_subsystems(capsys, sub, params, signal):
    data = run_json(
        ["simulate", sub, f"--params={params}", "--signal", signal, "--smooth", "--json"], capsys
    )
    assert data["status"] == "ok" and data["smoothed"] is True
    assert data["duration"] == pytest.approx(10.0)
    assert all(k in data for k in JSON_KEYS)
    assert np.isfinite(data["sae"]) and data["responsiveness"] <= 100.0


def test_simulate_design_failure_is_reported(capsys):
    code, out, err = run(["simulate", "heading", "--params=-1,-2,-3", "--json"], capsys)
    assert "Traceback" not in err
    assert code == 2 and "no zero eigenvalue" in err and len(err.strip().splitlines()) == 1
    data = json.loads(out)
    assert data["status"] == "design-failed"
    assert "no zero eigenvalue" in data["design_reason"]
    assert data["sae"] is None  # non-finite figures are null in strict JSON


def test_simulate_out_writes_csv_and_png(tmp_path, capsys):
    d = tmp_path / "run"
    data = run_json(SIM + ["--out", str(d), "--json"], capsys)
    with (d / "trajectory.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], np.array(rows[1:], float)
    for col in ("t", "desired", "actual", "f1", "f2", "f3", "f4", "f5", "v", "r", "psi"):
        assert col in header, col
    c = {name: body[:, header.index(name)] for name in header}
    assert body.shape[0] == 3001
    np.testing.assert_allclose(c["t"], np.arange(3001) * 0.01, atol=1e-9)
    np.testing.assert_allclose(c["desired"], rm.table2_schedule("heading"), atol=1e-9)
    np.testing.assert_array_equal(c["actual"], c["psi"])
    # yaw moment N = -0.11 f3 + 0.11 f4, and the vertical thrusters idle
    N = -0.11 * c["f3"] + 0.11 * c["f4"]
    np.testing.assert_allclose(N, c["N"], rtol=1e-8, atol=1e-8)
    assert np.all(c["f1"] == 0) and np.all(c["f5"] == 0)
    # figures recomputed from the file agree with the JSON
    assert np.abs(c["desired"] - c["actual"]).sum() == pytest.approx(data["sae"], rel=1e-7)
    png = (d / "response.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(str(d / "response.png"))
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.01  # not a blank canvas
    # every file written, each listed: the CSV and the figure in its three formats
    written = [
        str(d / n) for n in ("trajectory.csv", "response.png", "response.svg", "response.pdf")
    ]
    assert sorted(data["files"]) == sorted(written) and all(
        Path(f).stat().st_size for f in written
    )


def test_simulate_table_output(capsys):
    code, out, err = run(["simulate", "surge", "--params=2,40"], capsys)
    assert code == 0, err
    for w in ("sae", "iae", "responsiveness", "excluded", "ok"):
        assert w in out, w


# ------------------------------------------------------------------ vehicle show
def test_vehicle_show_prints_effective_masses_and_eigenvalues(capsys):
    code, out, err = run(["vehicle", "show"], capsys)
    assert code == 0, err
    for w in (
        "m - X_udot",
        "m - Y_vdot",
        "m - Z_wdot",
        "I_y - M_qdot",
        "I_z - N_rdot",
        "-0.485",
        "-0.349",
        "eigenvalues",
        "stable",
    ):
        assert w in out, w
    assert "NOT stable" not in out
    # surge eigenvalue X_u / (m - X_udot) = -0.625
    assert "-0.625" in out
    assert "assumption" in out


def test_vehicle_show_json(capsys):
    data = run_json(["vehicle", "show", "--json"], capsys)
    assert data["effective"]["I_z - N_rdot"] == pytest.approx(-0.485)
    assert data["effective"]["m - X_udot"] == pytest.approx(8.0)
    A = np.array(data["linear_models"]["heading"]["A"])
    np.testing.assert_allclose(A, [[-2.5, -0.25, 0], [-20.62, -2.68, 0], [0, 1, 0]], atol=0.005)
    eig = np.array(data["velocity_eigenvalues"])
    assert eig.shape == (6, 2) and np.all(eig[:, 0] < 0)
    heading_eig = sorted(e[0] for e in data["linear_models"]["heading"]["eigenvalues"])
    # by hand: A2 = [[-2.5, -0.25], [-20.62, -2.68]] -> s^2 + 5.18 s + (6.7 - 5.155)
    tr, det = -2.5 + 1.3 / -0.485, -2.5 * 1.3 / -0.485 - (-0.25 * 10 / -0.485)
    disc = math.sqrt(tr * tr - 4 * det)
    np.testing.assert_allclose(
        heading_eig, sorted([(tr - disc) / 2, (tr + disc) / 2, 0.0]), atol=1e-9
    )


# ------------------------------------------------------------------ real entry point
def _auvtune(*args, tmp_path):
    """The installed console script (falls back to its entry point under this interpreter)."""
    exe = shutil.which("auvtune")
    cmd = [exe] if exe else [sys.executable, "-c", "from auvtune.cli import main; main()"]
    return subprocess.run(
        cmd + list(args),
        capture_output=True,
        text=True,
        env=dict(os.environ),
        cwd=tmp_path,
        timeout=300,
    )


@pytest.mark.slow
def test_entry_point_subprocess_errors_and_success(tmp_path):
    bad = vehicle_file(tmp_path, m="-1.0")
    p = _auvtune("simulate", "diving", "--params=0,-1,-2,-3", "--vehicle", bad, tmp_path=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert (
        p.stderr.strip().count("\n") == 0
        and p.stderr.startswith("error: ")
        and "rigid_body.m" in p.stderr
    )
    p = _auvtune("simulate", "surge", "--params=2", tmp_path=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stderr.startswith("error: ")
    p = _auvtune("simulate", "surge", "--params=2,40", "--json", tmp_path=tmp_path)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["status"] == "ok"


def test_the_command_line_package_runs_as_a_module(tmp_path):
    """``python -m auvtune.cli`` (the package's ``__main__``): the edit loop's one process
    start of the command; the slow tests start ``auvtune`` and ``python -m auvtune``."""
    p = subprocess.run(
        [sys.executable, "-m", "auvtune.cli", "--version"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert p.returncode == 0 and p.stdout.strip() == f"auvtune, version {auvtune.__version__}"
    assert p.stderr == ""


@pytest.mark.slow
def test_python_dash_m_runs_the_same_command(tmp_path):
    """``python -m auvtune`` is the ``auvtune`` command: its output and its exit codes."""
    cmd = [sys.executable, "-m", "auvtune"]
    ok = subprocess.run(
        cmd + ["simulate", "surge", "--params=2,40", "--json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert ok.returncode == 0 and json.loads(ok.stdout)["status"] == "ok", ok.stderr
    bad = subprocess.run(
        cmd + ["simulate", "surge", "--params=2"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert (
        bad.returncode == 2 and bad.stderr.startswith("error: ") and "Traceback" not in bad.stderr
    )


def test_negative_eta_is_refused(capsys):
    code, out, err = run(["simulate", "heading", "--params=0,-1,-2", "--eta", "-1"], capsys)
    assert code == 2 and "eta = -1.0" in err and "Traceback" not in err


def test_top_level_help_lists_every_command_with_a_whole_sentence(capsys):
    """click cuts a docstring's first sentence at its first full stop ("Fig." of "Fig. 2")
    and marks a cut with "...": each command has a short help of its own."""
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    rows = [ln.strip() for ln in out.split("Commands:")[1].splitlines() if ln.strip()]
    assert len(rows) >= 10
    for row in rows:
        assert not row.endswith(("...", "Fig.")), row


def test_shell_completion_answers(monkeypatch, capsys):
    monkeypatch.setenv("_AUVTUNE_COMPLETE", "bash_complete")
    monkeypatch.setenv("COMP_WORDS", "auvtune tu")
    monkeypatch.setenv("COMP_CWORD", "1")
    with pytest.raises(SystemExit):
        main([])
    assert "tune" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [[], ["vehicle"], ["scenarios"]])
def test_a_group_typed_alone_shows_its_help(argv, capsys):
    """Not one line of error: a group without a command answers with its help (click's
    answer, a UsageError since click 8.2, which the one-line refusals must not squash)."""
    code, out, err = run(argv, capsys)
    text = out + err
    assert code == 2 and "error:" not in text and "Commands:" in text
    assert text.lstrip().startswith(f"Usage: auvtune {' '.join(argv)}".rstrip() + " [OPTIONS]")


def test_an_oserror_that_is_not_about_a_path_is_raised_not_called_bad_input(
    tmp_path, capsys, monkeypatch
):
    """A path the system refuses is the user's to change (one line, exit 2); a full disk is
    not a bad input, and a bug's error must not be dressed as one."""
    import errno

    import auvtune.cli.simulate as sim

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "x.csv"))

    monkeypatch.setattr(sim, "_write_response", full)
    argv = ["simulate", "heading", "--params=-0,-39,-40", "--out", str(tmp_path / "run")]
    with pytest.raises(OSError, match="No space left"):
        main(argv)
    capsys.readouterr()
    code, _, err = run(["simulate", "heading", "--params=-0,-39,-40", "--out", "r" * 300], capsys)
    assert_one_line_error(code, err, "path = 'rrr", "(file name too long)", preflight=False)
