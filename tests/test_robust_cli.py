"""`auvtune robust`, `auvtune results --pareto`, `auvtune scenarios show` and the report's robust section
(issue 6, points 4-6)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import auvtune as at
from auvtune import report, search
from auvtune.cli import main


def run(argv, capsys):
    code = 0
    try:
        main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def one_line_error(code, err, *words):
    assert code == 2 and "Traceback" not in err, (code, err)
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("pre-flight")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.mark.parametrize("args, words", [
    (["--scenarios", "nowhere.toml"], ["scenario file 'nowhere.toml': not found"]),
    (["--thrusters", "nowhere.toml"], ["--thrusters = 'nowhere.toml': not found"]),
    (["--percentile", "120", "--statistic", "percentile"], ["robust.percentile = 120.0: expected 0..100"]),
    (["--top", "0"], ["--top = 0"]),
])
def test_bad_input_is_one_line_and_exit_code_2(args, words, capsys, tmp_path):
    code, _, err = run(["robust", "heading", "--accuracy", "10", *args, "--db", tmp_path / "r.db"], capsys)
    one_line_error(code, err, *words)


def test_bad_scenario_file_names_its_field(capsys, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[uncertainty]\nsamples = 0\n")
    code, _, err = run(["robust", "heading", "--scenarios", f, "--db", tmp_path / "r.db"], capsys)
    one_line_error(code, err, "s.toml", "uncertainty.samples = 0: expected an integer >= 1")


def test_robust_run_then_results_pareto_prints_the_front(capsys, tmp_path):
    db = tmp_path / "r.db"
    code, out, err = run(["robust", "heading", "--accuracy", "10", "--db", db, "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["scenarios"] == 32 and res["statistic"] == "mean" and res["ok"] == 6
    front = res["pareto"]
    st = search.load_study(db, res["study"])
    trials = [t for t in st.trials() if t.status == "ok"]
    e = np.array([t.error for t in trials])
    f = np.array([t.thrust_int_sq for t in trials])
    dominated = [(e <= t.error) & (f <= t.thrust_int_sq) & ((e < t.error) | (f < t.thrust_int_sq)) for t in trials]
    want = sorted(t.params for t, d in zip(trials, dominated) if not d.any())
    assert sorted(tuple(t["params"]) for t in front) == want
    code, out, err = run(["results", "--db", db, "--pareto"], capsys)
    assert code == 0, err
    assert "Pareto front" in out and "[h_h1, h_h2, h_h3] = [-0, -10, -20]" in out.replace("\n", " ")
    code, out, _ = run(["results", "--db", db, "--pareto", "--effort", "tv", "--json"], capsys)
    assert code == 0 and "pareto" in json.loads(out)["studies"][0]


def test_scenarios_show(capsys):
    code, out, _ = run(["scenarios", "show", "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    assert len(d["table"]) == 32 and d["table"][5]["disturbance"] == "head current"


def test_report_robust_section_quick(tmp_path):
    """The report's sweep over 32 scenarios (quick grid): its figures agree with the stored study and
    the robust optimum is at least as good as every other candidate of the grid, the paper's included."""
    v = at.default_vehicle()
    rob = report.robust_study(v, tmp_path / "robust.db", tmp_path, quick=True)
    assert set(rob["subsystems"]) == {"surge", "heading"} and len(rob["scenario_names"]) == 32
    for sub, info in rob["subsystems"].items():
        rows = info["rows"]
        st = search.load_study(tmp_path / "robust.db", info["study"])
        best = st.best()
        # the study stores the mean over the scenarios; the report's own re-run of the optimum agrees
        assert rows["robust_mean"]["error_mean"] == pytest.approx(best.error, rel=1e-12)
        assert all(t.error >= best.error for t in st.trials() if t.status == "ok")
        assert rows["robust_mean"]["error_mean"] <= rows["paper"]["error_mean"]
        assert rows["robust_worst"]["error_worst"] <= rows["robust_mean"]["error_worst"] + 1e-12
        assert len(rows["paper"]["per_scenario"]["error"]) == 32
        for name in info["figures"].values():
            png = (tmp_path / name).read_bytes()
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    sec = report.robust_section(rob, tmp_path)
    md = report.render_markdown("t", [sec])
    assert "Beyond the paper" in md and "Pareto front" in md and len(sec.images) == 6
    assert any(p.startswith("**Surge.**") for p in rob["explanations"])
    Path(tmp_path / "x.html").write_text(report.render_html("t", [sec]))
