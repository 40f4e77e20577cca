"""`auvtune tune` and `auvtune results` (and their bad-input list)."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest
from cli_helpers import one_line_error, run, run_json


@pytest.mark.parametrize(
    "args,words",
    [
        (["--range", "5:5"], ["--range", "5:5", "empty range"]),
        (["--range", "0:-40:2"], ["--range", "expected LO:HI"]),
        (["--accuracy", "0"], ["--accuracy", "0", "positive"]),
        (["--accuracy", "-1"], ["--accuracy", "-1", "positive"]),
        (
            ["--accuracy", "0.3"],
            ["accuracy = 0.3", "does not divide", "0..-40", "nothing was run", "0.25 or 0.4"],
        ),
        (["--grid", "h_h9=0:-1:1"], ["--grid h_h9", "unknown parameter", "h_h1, h_h2, h_h3"]),
        (["--grid", "eta=1:2"], ["--grid eta", "START:STOP:STEP"]),
        (["--executor", "dask"], ["--scheduler", "ADDRESS"]),
        (["--range", "-1:-40"], ["does not contain 0"]),
        (["--range", "0:40"], ["--range = '0:40'", "reaching below 0", "unstable"]),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, words, capsys, tmp_path):
    code, _, err = run(["tune", "heading", *args, "--db", tmp_path / "x.db"], capsys)
    one_line_error(code, err, *words)


def test_unknown_parameter_for_surge(capsys, tmp_path):
    code, _, err = run(
        ["tune", "surge", "--grid", "h_h1=0:1:1", "--db", tmp_path / "x.db"], capsys
    )
    one_line_error(code, err, "unknown parameter of surge", "zeta_s, omega_ns")


def test_literal_diving_grid_is_refused_with_its_figures(capsys, tmp_path):
    db = tmp_path / "d.db"
    code, _, err = run(["tune", "diving", "--no-refine", "--db", db], capsys)
    line = one_line_error(
        code, err, "1.67e+17", "years", "database", "nothing was run", "--refine 1"
    )
    assert "max-candidates" in line
    assert not db.exists()  # refused before anything was created


def test_database_holding_another_configuration_under_the_name(capsys, tmp_path):
    db = tmp_path / "m.db"
    code, out, _ = run(
        ["tune", "heading", "--accuracy", "10", "--study", "s", "--db", db, "--json"], capsys
    )
    assert code == 0
    code, _, err = run(["tune", "heading", "--accuracy", "5", "--study", "s", "--db", db], capsys)
    one_line_error(code, err, "study 's'", "grid.accuracy = 5.0 requested but 10.0 stored")


def test_tune_json_and_results_ranking_in_table2_form(capsys, tmp_path):
    db = tmp_path / "s.db"
    s = run_json(["tune", "surge", "--accuracy", "10", "--db", db, "--json"], capsys)
    for key in ("best", "candidates", "excluded", "failed", "seconds"):
        assert key in s
    assert set(s["best"]) >= {"params", "error"}
    assert s["candidates"] == 25 and s["excluded"] == 0
    assert set(s["best"]["params"]) == {"zeta_s", "omega_ns"}
    assert s["best"]["error"] == s["best"]["sae"]  # surge's default error is the bare sum
    csv_path = tmp_path / "all.csv"
    code, out, err = run(["results", "--db", db, "--top", "3", "--csv", csv_path], capsys)
    assert code == 0, err
    p = s["best"]["params"]
    assert f"[zeta_s, omega_ns] = [{p['zeta_s']:g}, {p['omega_ns']:g}]" in out
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 25  # every row exported
    assert {r["status"] for r in rows} <= {"ok", "design-failed", "diverged"}
    assert rows[0]["zeta_s"] == "0.0" and rows[0]["omega_ns"] == "0.0"


def test_table2_heading_row_end_to_end_with_the_paper_beside_it(capsys, tmp_path):
    db = tmp_path / "h.db"
    code, out, err = run(["tune", "heading", "--db", db], capsys)
    assert code == 0, err
    assert "pre-flight" in err and "780 of 10,660" in err and "9,880 left out" in err
    assert "[h_h1, h_h2, h_h3] = [-0, -39, -40]" in out
    assert "paper (Table 2): 2.98 at [h_h1, h_h2, h_h3] = [-0, -39, -40]" in out
    assert "optimum at the fast end of its range: h_h3 = -40" in out
    # results shows the same, and a second tune resumes instead of recomputing
    code, out2, _ = run(["results", "--db", db, "--top", "1"], capsys)
    assert (
        code == 0 and "[h_h1, h_h2, h_h3] = [-0, -39, -40]" in out2 and "paper (Table 2)" in out2
    )
    j = run_json(["tune", "heading", "--db", db, "--json"], capsys)
    assert j["run"]["evaluated"] == 0 and j["candidates"] == 780


def test_results_errors(capsys, tmp_path):
    code, _, err = run(["results", "--db", tmp_path / "none.db"], capsys)
    one_line_error(code, err, "not found")
    db = tmp_path / "x.db"
    run(["tune", "surge", "--accuracy", "20", "--db", db, "--json"], capsys)
    code, _, err = run(["results", "--db", db, "--study", "nope"], capsys)
    one_line_error(code, err, "--study = 'nope'", "expected one of surge-")


@pytest.mark.slow
def test_installed_command_exit_code_and_no_traceback(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "auvtune.cli",
            "tune",
            "heading",
            "--accuracy",
            "0.3",
            "--db",
            str(tmp_path / "x.db"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith("error: ") and "does not divide" in r.stderr


def test_parameter_names_do_not_depend_on_the_direction_of_the_range(tmp_path, capsys):
    """An eigenvalue set is a set: its values are listed largest first whichever way the range
    runs, so h_h3 is the same eigenvalue (and the same edge) for 0:-40 and -40:0."""
    out = {}
    for rng in ("0:-40", "-40:0"):
        out[rng] = run_json(
            ["tune", "heading", "--accuracy", "2", "--range", rng, "--json"]
            + ["--db", tmp_path / f"{rng}.db"],
            capsys,
        )
    a, b = out["0:-40"]["best"], out["-40:0"]["best"]
    assert a["params"] == b["params"] == {"h_h1": 0.0, "h_h2": -38.0, "h_h3": -40.0}
    assert a["error"] == b["error"]
    assert [e.split(" ")[0] for e in a["edge"]] == [e.split(" ")[0] for e in b["edge"]] == ["h_h3"]


def test_an_ideal_thruster_optimum_at_the_fast_end_is_explained_not_blamed_on_the_range(
    tmp_path, capsys
):
    code, text, err = run(
        ["tune", "heading", "--accuracy", "2", "--db", tmp_path / "a.db"], capsys
    )
    said = text + err
    assert code == 0 and "optimum at the fast end of its range: h_h3 = -40" in said
    assert "the range may be too small" not in said and "thrust it has (a [thruster_model]" in said
    # with thrusters in the vehicle file the thrust limits bound it: the plain edge warning
    v = tmp_path / "v.toml"
    assert run(["vehicle", "init", "--out", v], capsys)[0] == 0
    v.write_text(v.read_text() + '\n[thruster_model]\ncurve = "t200_16v"\n')
    code, text, err = run(
        ["tune", "heading", "--accuracy", "2", "--vehicle", v, "--db", tmp_path / "b.db"], capsys
    )
    assert code == 0 and "the range may be too small" in text + err
    assert "fast end" not in text + err


def test_a_refinement_too_large_is_counted_as_one(capsys, tmp_path):
    """A refined study's refusal gives the refinement's bound over its levels, not the
    fine grid's count beside the coarse level's ("5.56e+05 sets ... (330 without the
    constraint)" read as if the constraint added sets)."""
    code, _, err = run(
        ["tune", "diving", "--max-candidates", "10", "--db", tmp_path / "d.db"], capsys
    )
    line = one_line_error(
        code, err, "diving refinement: at most ", " candidates over its 6 levels"
    )
    assert "without the constraint" not in line
