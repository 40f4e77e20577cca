"""Bad option values: each refused as one line before any work, naming the option.

Every case runs the entry point in-process (``cli_helpers.run``, as the other CLI
tests) and checks exit code 2, exactly one line on stderr, ``error: OPTION =
VALUE: expected ...``, no traceback, and that nothing was written: no output
file, no database, no directory.
"""

from __future__ import annotations

import pytest
from cli_helpers import one_line_error, run

from auvtune import search

SIM = ["simulate", "heading", "--params=0,-39,-40"]


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    """A database with one study (surge, accuracy 20: nine candidates, one level)."""
    path = tmp_path_factory.mktemp("db") / "s.db"
    search.run_study(search.default_config("surge", accuracy=20), path, progress=None)
    return path


def files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*"))


def refused(argv, capsys, tmp_path, monkeypatch, *words):
    """Run ``argv`` in an empty working directory; return the one error line."""
    monkeypatch.chdir(tmp_path)
    before = files(tmp_path)
    code, _, err = run(argv, capsys)
    line = one_line_error(code, err, *words, preflight=False)
    assert files(tmp_path) == before, "a refused command wrote to disk"
    return line


# ------------------------------------------------------------- the hostile user's list
def test_nan_duration_is_refused_not_run_for_30_s(capsys, tmp_path, monkeypatch):
    refused(
        SIM + ["--duration", "nan"],
        capsys,
        tmp_path,
        monkeypatch,
        "error: --duration = nan: expected a finite number > 0 (s)",
    )


def test_a_level_the_study_does_not_have_names_the_levels_it_has(
    db, capsys, tmp_path, monkeypatch
):
    line = refused(
        ["results", "--db", db, "--level", "99"], capsys, tmp_path, monkeypatch, "--level = 99"
    )
    assert "expected a level of study 'surge-" in line and "(it has: 0)" in line


def test_a_huge_top_is_refused_without_a_traceback(db, capsys, tmp_path, monkeypatch):
    refused(
        ["results", "--db", db, "--top", "1e23"],
        capsys,
        tmp_path,
        monkeypatch,
        "--top = 1e+23: expected an integer in [1, 1000000]",
    )


@pytest.mark.parametrize(
    "option, value, shown",
    [("--eta", "5", "5.0"), ("--phi", "0.5", "0.5"), ("--desired", "feasible", "'feasible'")],
)
def test_sliding_mode_options_for_surge_are_refused_not_ignored(
    option, value, shown, capsys, tmp_path, monkeypatch
):
    refused(
        ["simulate", "surge", "--params=2,40", option, value],
        capsys,
        tmp_path,
        monkeypatch,
        f"{option} = {shown}: expected nothing for surge",
        "apply to heading and diving only",
    )


@pytest.mark.parametrize("command", ["tune", "robust"])
def test_eta_for_a_surge_search_is_refused(command, capsys, tmp_path, monkeypatch):
    refused(
        [command, "surge", "--eta", "5", "--db", tmp_path / "x.db"],
        capsys,
        tmp_path,
        monkeypatch,
        "--eta = 5.0: expected nothing for surge",
    )


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "surge", "--params=2,40", "--dt", "50"],
        ["tune", "heading", "--accuracy", "10", "--dt", "50", "--db", "x.db"],
    ],
    ids=["simulate", "tune"],
)
def test_a_dt_that_leaves_two_samples_is_refused(argv, capsys, tmp_path, monkeypatch):
    refused(
        argv,
        capsys,
        tmp_path,
        monkeypatch,
        "--dt = 50.0: expected at most 1.579 s",
        "the 30 s reference needs at least 20 samples",
    )


def test_a_duration_that_leaves_too_few_samples_names_duration(capsys, tmp_path, monkeypatch):
    refused(
        SIM + ["--duration", "0.1"],
        capsys,
        tmp_path,
        monkeypatch,
        "--duration = 0.1: expected at least 0.19 s (at dt = 0.01 s, at least 20 samples)",
    )


# ------------------------------------------------------------- output paths, before any work
@pytest.mark.parametrize(
    "argv, option",
    [
        (["identify", "log.csv", "--model", "surge", "--out", "/missing/dir/x.toml"], "--out"),
        (["experiment", "--model", "surge", "--out", "/missing/dir/log.csv"], "--out"),
        (["results", "--db", "DB", "--csv", "/missing/dir/all.csv"], "--csv"),
    ],
    ids=["identify", "experiment", "results"],
)
def test_an_output_file_in_a_missing_directory(argv, option, db, capsys, tmp_path, monkeypatch):
    argv = [db if a == "DB" else a for a in argv]
    refused(
        argv,
        capsys,
        tmp_path,
        monkeypatch,
        f"{option} = '/missing/dir/",
        "expected a file path in an existing directory ('/missing/dir' does not exist)",
    )


def test_an_output_directory_under_a_file(capsys, tmp_path, monkeypatch):
    (tmp_path / "notes.txt").write_text("a file\n")
    refused(
        SIM + ["--out", "notes.txt/run"],
        capsys,
        tmp_path,
        monkeypatch,
        "--out = 'notes.txt/run': expected a directory ('notes.txt' is a file)",
    )


def test_an_output_file_that_is_a_directory(capsys, tmp_path, monkeypatch):
    (tmp_path / "logs").mkdir()
    refused(
        ["experiment", "--model", "surge", "--out", "logs"],
        capsys,
        tmp_path,
        monkeypatch,
        "--out = 'logs': expected a file path ('logs' is a directory)",
    )


# ------------------------------------------------------------- options the CLI declares
@pytest.mark.parametrize(
    "argv, words",
    [
        (SIM + ["--dt", "0"], "--dt = 0.0: expected a finite number > 0 (s)"),
        (SIM + ["--dt", "inf"], "--dt = inf: expected a finite number > 0 (s)"),
        (SIM + ["--substeps", "0"], "--substeps = 0: expected an integer in [1, 10000]"),
        (SIM + ["--substeps", "2.5"], "--substeps = 2.5: expected an integer in [1, 10000]"),
        (
            SIM + ["--smooth", "--omega-o", "-1"],
            "--omega-o = -1.0: expected a finite number > 0 (rad/s)",
        ),
        (SIM + ["--omega-o", "3"], "--omega-o = 3.0: expected --smooth with it"),
        (SIM + ["--eta", "-1"], "--eta = -1.0: expected a finite number >= 0"),
        (SIM + ["--phi", "nan"], "--phi = nan: expected a finite number > 0"),
        (SIM + ["--eta", "x"], "--eta = 'x': expected a finite number >= 0"),
        (SIM + ["--method", "rk45"], "--method = 'rk45': expected one of 'rk4', 'euler'"),
        (SIM + ["--signal", "chirp"], "--signal = 'chirp': expected one of 'schedule'"),
        (SIM + ["--desired", "best"], "--desired = 'best': expected one of 'paper', 'feasible'"),
        (
            SIM + ["--current=nan,0,0"],
            "--current = 'nan,0,0': expected three finite numbers V_N,V_E,V_D (m/s)",
        ),
        (
            ["simulate", "roll", "--params=1,2"],
            "SUBSYSTEM = 'roll': expected one of 'surge', 'heading', 'diving'",
        ),
        (["simulate", "heading", "--params=a,b"], "--params = 'a,b': expected comma-separated"),
        (
            ["reproduce", "--phi", "0", "--out", "report"],
            "--phi = 0.0: expected a finite number > 0",
        ),
        (
            ["tune", "heading", "--chunk-size", "0", "--db", "x.db"],
            "--chunk-size = 0: expected an integer >= 1",
        ),
        (
            ["tune", "heading", "--enumerate", "all", "--db", "x.db"],
            "--enumerate = 'all': expected one of 'combinations', 'product', 'multiset'",
        ),
        (
            ["tune", "heading", "--range", "0:x", "--db", "x.db"],
            "--range = '0:x': expected LO:HI, e.g. 0:-40",
        ),
        (
            ["tune", "heading", "--grid", "eta=0:1:x", "--db", "x.db"],
            "--grid eta = '0:1:x': expected START:STOP:STEP",
        ),
        (
            ["tune", "heading", "--accuracy", "ten", "--db", "x.db"],
            "--accuracy = 'ten': expected a number",
        ),
        (
            ["tune", "heading", "--keep", "1.5", "--db", "x.db"],
            "--keep = 1.5: expected an integer",
        ),
        (
            ["robust", "heading", "--top", "0", "--db", "x.db"],
            "--top = 0: expected an integer in [1, 1000000]",
        ),
        (
            ["robust", "heading", "--statistic", "median", "--db", "x.db"],
            "--statistic = 'median': expected one of 'mean', 'worst', 'percentile'",
        ),
        (
            ["experiment", "--model", "sway", "--out", "x.csv"],
            "--model = 'sway': expected one of 'surge', 'heave'",
        ),
        (
            ["experiment", "--model", "surge", "--seed", "x", "--out", "x.csv"],
            "--seed = 'x': expected an integer",
        ),
        (
            ["experiment", "--model", "surge", "--amplitude", "X=big", "--out", "x.csv"],
            "--amplitude X = 'big': expected a number",
        ),
        (
            ["identify", "log.csv", "--model", "surge", "--method", "ls"],
            "--method = 'ls': expected one of 'sim', 'pem', 'both'",
        ),
        (
            ["identify", "log.csv", "--model", "surge", "--bound", "X_u=-5"],
            "--bound X_u = '-5': expected LOWER:UPPER",
        ),
    ],
)
def test_declared_options(argv, words, capsys, tmp_path, monkeypatch):
    refused(argv, capsys, tmp_path, monkeypatch, words)


def test_level_below_zero(db, capsys, tmp_path, monkeypatch):
    refused(
        ["results", "--db", db, "--level", "-1"],
        capsys,
        tmp_path,
        monkeypatch,
        "--level = -1: expected an integer >= 0",
    )


# ------------------------------------------------------------- options the library checks
@pytest.mark.parametrize(
    "argv, start",
    [
        (["tune", "heading", "--duration", "nan"], "--duration = nan: expected"),
        (["tune", "heading", "--accuracy", "nan"], "--accuracy = nan: expected"),
        (["tune", "heading", "--eta", "-1"], "--eta = -1.0: expected"),
        (["tune", "heading", "--phi", "0"], "--phi = 0.0: expected"),
        (["tune", "heading", "--dt", "0"], "--dt = 0.0: expected"),
        (["tune", "heading", "--smooth", "--omega-o", "0"], "--omega-o = 0.0: expected"),
        (["tune", "heading", "--max-candidates", "0"], "--max-candidates = 0: expected"),
        (
            ["robust", "heading", "--statistic", "percentile", "--percentile", "120"],
            "--percentile = 120.0: expected",
        ),
        (["simulate", "heading", "--params=0,-1"], "--params = "),
    ],
)
def test_library_refusals_name_the_option(argv, start, capsys, tmp_path, monkeypatch):
    db = [] if argv[0] == "simulate" else ["--db", "x.db"]
    line = refused(argv + db, capsys, tmp_path, monkeypatch)
    assert line.startswith(f"error: {start}"), line


@pytest.mark.parametrize(
    "option, value",
    [("--duration", "nan"), ("--rate", "0"), ("--seed", "-1")],
)
def test_experiment_settings_name_the_option(option, value, capsys, tmp_path, monkeypatch):
    line = refused(
        ["experiment", "--model", "surge", option, value, "--out", "x.csv"],
        capsys,
        tmp_path,
        monkeypatch,
    )
    assert line.startswith(f"error: {option} = ") and "expected" in line, line


def test_a_table_wider_than_the_terminal_is_printed_whole_one_block_per_row(tmp_path, capsys):
    """At 60 columns the ranking keeps every column and every digit (a block per row)."""
    import os

    from cli_helpers import run

    db = tmp_path / "t.db"
    code, _, err = run(["tune", "heading", "--accuracy", "2", "--db", db], capsys)
    assert code == 0, err
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "60"
    try:
        from auvtune import cli

        cli.console.width = 60
        code, out, err = run(["results", "--db", db, "--top", "2"], capsys)
    finally:
        cli.console.width = int(old) if old else 80
        if old is None:
            os.environ.pop("COLUMNS")
        else:
            os.environ["COLUMNS"] = old
    assert code == 0, err
    for field in ("rank: 1", "error: ", "sae: ", "iae: ", "R_t %: ", "peak |f| N: "):
        assert field in out, field
    assert "[h_h1, h_h2, h_h3]: [-0, " in out  # names fixed by position, no stray "="


def test_progress_is_plain_lines_with_times_when_stderr_is_not_a_terminal(tmp_path, capsys):
    import re

    from cli_helpers import run

    code, _, err = run(["tune", "heading", "--accuracy", "1", "--db", tmp_path / "t.db"], capsys)
    assert code == 0, err
    assert re.search(r"^\[\s*\d+\.\d s\] heading.*100 % \(780 of 780\)$", err, re.M), err


def test_refinement_progress_names_its_step_and_pass_and_never_goes_past_the_plan(
    tmp_path, capsys
):
    """Diving by refinement: a line per tenth of each level, whose count is exact; the step
    never exceeds the plan's (re-centrings are passes of a step), the running total grows."""
    import re

    from cli_helpers import run

    # a 3 s schedule: the same six levels as Table 2's 30 s (two more re-centring passes)
    argv = ["tune", "diving", "--duration", "3", "--db", tmp_path / "d.db"]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    assert "the 10 best agree to 6 digits" in out + err  # converged, and said so
    pat = re.compile(
        r"^\[\s*\d+\.\d s\] diving step (\d)/(\d) \(accuracy [^,)]+(?:, pass (\d))?\): "
        r"(\d+) % \(([\d,]+) of ([\d,]+)(?:; [\d.,]+ s left)?; ([\d,]+) in all\)$",
        re.M,
    )
    rows = pat.findall(err)
    assert len(rows) >= 6, err
    steps = [(int(a), int(b)) for a, b, *_ in rows]
    assert all(1 <= k <= n == 6 for k, n in steps) and steps == sorted(steps)
    assert {k for k, _ in steps} == set(range(1, 7))
    alls = [int(r[6].replace(",", "")) for r in rows]
    assert alls == sorted(alls)
    for *_, pct, done, total, _ in rows:
        d, t = int(done.replace(",", "")), int(total.replace(",", ""))
        assert d <= t and int(pct) == min(100, 10 * int(10 * d / t))


def test_narrow_piped_output_keeps_every_figure(tmp_path, capsys, monkeypatch):
    """60 columns and stdout/stderr not terminals (captured): the stages are plain lines with
    their times, each on one line, and every table keeps every column and every digit
    (`reproduce`'s output: tests/test_report.py)."""
    import re

    from cli_helpers import run

    from auvtune import cli

    monkeypatch.setenv("COLUMNS", "60")
    monkeypatch.setattr(cli.console, "width", 60)
    monkeypatch.setattr(cli.err_console, "width", 60)
    argv = ["tune", "heading", "--accuracy", "2", "--db", tmp_path / "t.db"]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    assert [ln for ln in err.splitlines() if re.match(r"^\[\s*\d+\.\d s\] ", ln)]
    for field in ("rank: 1", "rank: 3", "error: ", "R_t %: ", "peak |f| N: "):
        assert field in out, field
    assert "[h_h1, h_h2, h_h3]: [-0, -38, -40]" in out


@pytest.mark.parametrize("width", [60, 62, 70])
def test_the_pareto_front_at_a_narrow_width_keeps_every_column(
    width, tmp_path, capsys, monkeypatch
):
    """rich's minimum width of the Pareto table is short of what its layout needs between 60
    and 64 columns (it cut the last column there): the table is checked as printed, and
    printed a block per row when any header word or cell would be lost."""
    from cli_helpers import run

    from auvtune import cli

    db = tmp_path / "r.db"
    argv = ["robust", "heading", "--controller", "lag-aware", "--accuracy", "10", "--db", db]
    code, _, err = run(argv, capsys)
    assert code == 0, err
    monkeypatch.setenv("COLUMNS", str(width))
    monkeypatch.setattr(cli.console, "width", width)
    code, out, err = run(["results", "--db", db, "--pareto"], capsys)
    assert code == 0, err
    front = out[out.index("Pareto front") :]  # the ranking before it has the same headers
    assert all(len(ln) <= width for ln in front.splitlines())
    for word in ("effort:", "integral", "(N^2", "peak", "|f|", "R_t", "%", "error"):
        assert word in front, word
    st = __import__("auvtune").search.load_study(db)
    for t in st.pareto():
        assert f"{t.responsiveness:.2f}" in front and f"{t.error:.6g}" in front
