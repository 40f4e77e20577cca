"""`auvtune reproduce --quick`: the report's structure, its HTML, and determinism.

The numbers themselves are checked where they are computed (engine, tuner,
identification tests); here we check that the report carries them faithfully:
results.json has the documented keys, report.html parses and holds the three
tables and embedded PNG figures, every cell of the subsystems' Table 3 and the step
cells of the combined vehicle's equal an independent re-simulation (solve_ivp), and a
second run gives the same numbers.
"""

from __future__ import annotations

import base64
import json
import math
import re
import sqlite3
from html.parser import HTMLParser

import numpy as np
import pytest
import reference_model as rm  # tests/reference_model.py: independent solve_ivp simulator
from markdown_it import MarkdownIt
from PIL import Image
from test_user_text import FORBIDDEN

import auvtune as at
from auvtune import default_vehicle
from auvtune import reference as refmod
from auvtune.cli import main
from auvtune.control import Status, design_smc
from auvtune.report import QUICK_OUTPUT, paper_values, table3
from auvtune.report.paper import _about

pytestmark = pytest.mark.slow  # the whole module: a reproduction run or subprocesses

SIGNALS = ("step", "ramp", "parabolic", "sinusoid")


class _Collector(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.captions, self.images, self._in_caption, self.stack = [], [], [], False, []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag not in ("img", "meta", "br"):
            self.stack.append(tag)
        if tag == "caption":
            self._in_caption = True
            self.captions.append("")
        if tag == "img":
            self.images.append(dict(attrs))

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, (
            f"unbalanced </{tag}> (open: {self.stack[-3:]})"
        )
        self.stack.pop()
        if tag == "caption":
            self._in_caption = False

    def handle_data(self, data):
        if self._in_caption:
            self.captions[-1] += data


def _run(args, capsys):
    with pytest.raises(SystemExit) as ei:
        main(args)
    out = capsys.readouterr()
    return ei.value.code, out.out, out.err


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One `reproduce --quick` for the module: its folder, stdout and stderr. It runs as a
    user's pipe into a 60-column log would (streams not terminals, COLUMNS=60), which
    one of the tests checks; the files it writes do not depend on the width."""
    import contextlib
    import io

    from auvtune import cli

    out = tmp_path_factory.mktemp("report")
    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("COLUMNS", "60")
        mp.setattr(cli.console, "width", 60)
        mp.setattr(cli.err_console, "width", 60)
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                main(["reproduce", "--quick", "--out", str(out)])
            except SystemExit as exc:  # click exits 0 through SystemExit only on errors here
                assert exc.code in (0, None), stderr.getvalue()
    return out, stdout.getvalue(), stderr.getvalue()


@pytest.fixture(scope="module")
def quick_report(quick_run):
    return quick_run[0]


def test_narrow_piped_output_keeps_every_figure(quick_run):
    """60 columns and stdout/stderr not terminals: the stages are plain lines with their
    times, each on one line (a stage longer than the width too), and every table keeps every
    column and every digit."""
    out_dir, out, err = quick_run
    stamped = [ln for ln in err.splitlines() if re.match(r"^\[\s*\d+\.\d s\] ", ln)]
    assert stamped and any(len(ln) > 60 for ln in stamped)
    res = json.loads((out_dir / "results.json").read_text())
    for sub in ("surge", "heading", "diving"):  # every Table 3 cell printed, all digits
        for kind in ("raw", "smoothed"):
            for sig, r in res["table3"][sub][kind].items():
                if r is not None:
                    assert f"{r:.2f}" in out, (sub, kind, sig)
    for row in res["table1"]["rows"]:  # and Table 1's fits, ours beside the paper's
        for k in ("sim", "nlgreyest", "pem"):
            assert f"{row['fit_mean'][k]:.1f} / {row['paper_fit'][k]:.1f}" in out, (row, k)


def test_results_json_structure(quick_report):
    res = json.loads((quick_report / "results.json").read_text())
    for sub, n in (("surge", 2), ("heading", 3), ("diving", 4)):
        row = res["table2"][sub]
        assert len(row["params"]) == n and np.isfinite(row["error"])
        assert len(row["readings"]) == 4
        for kind in ("raw", "smoothed"):
            for s in SIGNALS:
                v = res["table3"][sub][kind][s]
                assert v is None or (isinstance(v, float) and v <= 100.0)
    # the paper's values ride along, typed in once
    paper = paper_values()
    assert (
        res["paper"]["table2"]["heading"]["error"] == paper["table2"]["heading"]["error"] == 2.98
    )
    assert res["paper"]["table3"]["diving"]["smoothed"]["sinusoid"] == 85.67
    assert res["paper_raw_mean"] == pytest.approx(79.80, abs=0.005)
    assert res["config"]["quick"] is True
    # the diving row came by the refinement path, with its levels
    dive = res["table2"]["diving"]["readings"][res["table2"]["diving"]["reading"]]
    assert len(dive["levels"]) >= 2 and dive["levels"][0]["accuracy"] == 1.0
    # the literal grid the refinement stands in for: one zero and three of the other 10^6
    # values at accuracy 1e-5 over 0..-10, counted
    assert res["table2"]["diving"]["literal_sets"] == math.comb(10**6, 3)
    md = (quick_report / "report.md").read_text(encoding="utf-8")
    assert "accuracy 1e-05 has about 1.7e17 sets" in md
    assert [_about(n) for n in (999_999, 2_500_000, math.comb(10**6, 3))] == [
        "999,999",
        "2.5e6",
        "1.7e17",
    ]
    assert res["timing"]["total"] > 0
    # the heading optimum with the exact discretisation: RK4's error is integration error only
    ex = res["table2"]["heading"]["exact"]
    assert ex["exact"] != ex["rk4"] and 0 < ex["relative"] < 1e-6
    assert ex["relative"] == pytest.approx(abs(ex["exact"] - ex["rk4"]) / ex["exact"])


def test_table1_section_shows_both_estimators_and_their_coverage(quick_report):
    """Both estimators' estimates, and per estimator how many true values its intervals
    hold, counted from the intervals and the truth in results.json."""
    res = json.loads((quick_report / "results.json").read_text())
    md = (quick_report / "report.md").read_text()
    assert "a check of the estimators" in md and "at the values that made the data" in md
    for r in res["table1"]["rows"]:
        line = next(x for x in md.splitlines() if x.startswith(f"| {r['motion']} |"))
        counts = []
        for meth, label in (("sim", "nlgreyest"), ("pem", "pem")):
            inside = [lo <= r["true"][k] <= hi for k, (lo, hi) in r["conf_int"][meth].items()]
            counts.append(f"{label} {sum(inside)} of {len(inside)}")
            k, est = next(iter(r["estimates"][meth].items()))
            assert f"{k} = {est:.4g} +-" in line
        assert "; ".join(counts) in line


def test_a_near_double_eigenvalue_optimum_is_run_as_a_double_one(quick_report):
    """The diving optimum's closest pair (one grid step apart in a quick run) is simulated
    as one double eigenvalue, and the report quotes that error beside the optimum's."""
    res = json.loads((quick_report / "results.json").read_text())
    row = res["table2"]["diving"]
    rep = row["repeated"]
    assert len(set(rep["params"])) == len(rep["params"]) - 1  # one value twice
    assert sorted(rep["params"]).count(sum(rep["pair"]) / 2) == 2
    assert rep["steps"] <= 3 and np.isfinite(rep["error"])
    md = (quick_report / "report.md").read_text()
    assert f"the error is {rep['error']:.10g} against {row['error']:.10g}" in md
    assert "The refinement is a local search" in md


def test_the_sensitivity_runs_vary_eq10s_threshold(quick_report):
    """At the default epsilon the sensitivity run is Table 3 itself; the sinusoid cells move
    with epsilon, and the report says by how much."""
    res = json.loads((quick_report / "results.json").read_text())
    eps = res["sensitivity"]["epsilon"]
    assert sorted(map(float, eps)) == [0.001, 0.01, 0.05]
    for sub in ("surge", "heading", "diving"):
        for kind in ("raw", "smoothed"):
            assert eps["0.01"]["sinusoid"][sub][kind] == pytest.approx(
                res["table3"][sub][kind]["sinusoid"], rel=1e-12
            )
    heading = [eps[e]["sinusoid"]["heading"]["raw"] for e in ("0.001", "0.05")]
    assert abs(heading[1] - heading[0]) > 1.0  # points of R: the cell is the threshold's
    text = (quick_report / "report.md").read_text()
    assert "**Eq. (10)'s threshold.**" in text and "eq. (10) epsilon = 0.05" in text
    assert f"heading raw from {heading[0]:.2f} to {heading[1]:.2f}" in text


def test_report_html_parses_with_tables_and_embedded_figures(quick_report):
    text = (quick_report / "report.html").read_text()
    p = _Collector()
    p.feed(text)
    p.close()
    assert not p.stack, f"unclosed tags {p.stack}"
    caps = " | ".join(p.captions)
    assert "Table 2 reproduced" in caps and "Table 3 reproduced" in caps and "Table 1" in text
    assert p.tags.count("table") >= 3
    assert p.images, "no figure in the report"
    for img in p.images:
        src = img["src"]
        assert src.startswith("data:image/png;base64,"), (
            "figures must be embedded (offline report)"
        )
        png = base64.b64decode(src.split(",", 1)[1])
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "http://" not in text and "https://" not in text  # opens offline
    md = (quick_report / "report.md").read_text()
    assert "## Table 2" in md and "## Table 3" in md and "## Table 1" in md
    for name in ("report.md", "report.html", "results.json"):  # nothing internal reaches users
        m = FORBIDDEN.search((quick_report / name).read_text(encoding="utf-8"))
        assert m is None, f"{name}: {m.group(0)!r}"


def test_report_markdown_parses_with_whole_tables_and_working_images(quick_report):
    """report.md read by a CommonMark parser (with GFM tables): every row of a table has as
    many cells in its source line as the header (the parser silently drops extra cells, so a
    stray | in |f| would lose data), and every image resolves to a PNG."""
    md = (quick_report / "report.md").read_text(encoding="utf-8")
    lines = md.splitlines()
    tokens = MarkdownIt("commonmark").enable("table").parse(md)

    def cells(line: str) -> int:  # the parser's cell rule: | not escaped by a backslash
        return len(re.split(r"(?<!\\)\|", line.strip().strip("|")))

    width, rows, images = None, 0, []
    for t in tokens:
        if t.type == "thead_open":
            width = cells(lines[t.map[0]])
        elif t.type == "tr_open" and t.map:
            assert cells(lines[t.map[0]]) == width, lines[t.map[0]]
            rows += 1
        elif t.type == "inline":
            images += [c.attrs["src"] for c in t.children or [] if c.type == "image"]
    assert width and rows > 20 and len(images) >= 3
    for src in images:
        png = (quick_report / src).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n", src


def test_database_holds_every_candidate(quick_report):
    res = json.loads((quick_report / "results.json").read_text())
    con = sqlite3.connect(quick_report / "results.db")
    try:
        tables = {r[0] for r in con.execute("select name from sqlite_master where type='table'")}
        trial_table = next(t for t in tables if "trial" in t)
        n = con.execute(f"select count(*) from {trial_table}").fetchone()[0]
    finally:
        con.close()
    expected = sum(
        r["candidates"]
        for sub in ("surge", "heading", "diving")
        for r in res["table2"][sub]["readings"].values()
    )
    assert n == expected > 0


def test_table3_cells_match_an_independent_resimulation(quick_report):
    """Every cell of the subsystems' Table 3 is the responsiveness of the stated parameters on
    its signal, raw or smoothed (each re-simulated by the reference model, solve_ivp); and a
    cell of the combined vehicle's Table 3 per subsystem, run alone, is its subsystem's."""
    res = json.loads((quick_report / "results.json").read_text())
    params, cfg = res["table3_params"], res["config"]
    v = default_vehicle()
    pi = at.design_pi(v, *params["surge"])
    gains = {"surge": {"kp": pi.proportional_gain[0], "ki": pi.integral_gain[0]}}
    for sub in ("heading", "diving"):
        d = design_smc(v, sub, [params[sub]])
        gains[sub] = {"k": d.k[0], "h": d.h[0]}
    checked = 0
    for sub in ("surge", "heading", "diving"):
        for kind in ("raw", "smoothed"):
            for s in SIGNALS:
                ref = refmod.test_signal(s, duration=cfg["test_duration"])
                raw = kind == "raw"
                out = rm.simulate(
                    v,
                    sub,
                    ref.value,
                    0.01,
                    **gains[sub],
                    eta=cfg["eta"],
                    phi=cfg["phi"],
                    smooth=not raw,
                    r_d1=ref.d1 if raw else None,
                    r_d2=ref.d2 if raw else None,
                )
                r, _ = rm.responsiveness(out["desired"], out["actual"], cfg["epsilon"])
                cell = res["table3_subsystem"][sub][kind][s]
                where = f"{sub} {kind} {s}"
                if cell is None:
                    assert not np.isfinite(r), where
                else:
                    assert cell == pytest.approx(r, abs=1e-4), where
                    checked += 1
    assert checked >= 20
    # the combined vehicle, one channel commanded at a time (steps: the reference model's
    # combined vehicle takes raw references without derivatives)
    steps = {}
    for sub in ("surge", "heading", "diving"):
        steps[sub] = refmod.make("step", sub, duration=cfg["test_duration"]).value
    zero = np.zeros_like(steps["surge"])
    for sub, col in (("surge", 6), ("heading", 5), ("diving", 2)):
        refs = {o: steps[o] if o == sub else zero for o in steps}
        out = rm.simulate_vehicle(
            v,
            refs["surge"],
            refs["heading"],
            refs["diving"],
            0.01,
            kp=gains["surge"]["kp"],
            ki=gains["surge"]["ki"],
            kh=gains["heading"]["k"],
            hh=gains["heading"]["h"],
            kd=gains["diving"]["k"],
            hd=gains["diving"]["h"],
            eta_h=cfg["eta"],
            phi_h=cfg["phi"],
            eta_d=cfg["eta"],
            phi_d=cfg["phi"],
        )
        r, _ = rm.responsiveness(steps[sub], out["x"][:, col], cfg["epsilon"])
        assert res["table3"][sub]["raw"]["step"] == pytest.approx(r, abs=1e-4), sub


def test_same_command_twice_gives_same_numbers(quick_report, tmp_path):
    res = json.loads((quick_report / "results.json").read_text())
    again = table3(default_vehicle(), res["table3_params"], model="combined")
    for sub in ("surge", "heading", "diving"):
        for kind in ("raw", "smoothed"):
            for s in SIGNALS:
                a, b = res["table3"][sub][kind][s], again[sub][kind][s]["R"]
                assert (a is None and not np.isfinite(b)) or a == b  # bitwise: deterministic


BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


def test_report_html_renders_in_a_headless_browser(quick_report, tmp_path):
    """Where a Chromium is installed, report.html renders offline to a screenshot that is not
    blank; elsewhere (no browser, as on CI) the test says so and skips."""
    import shutil
    import subprocess

    exe = next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)
    if exe is None:
        pytest.skip("no headless Chromium on this machine")
    shot = tmp_path / "report.png"
    subprocess.run(
        [
            exe,
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            f"--screenshot={shot}",
            "--window-size=1280,4000",
            (quick_report / "report.html").resolve().as_uri(),
        ],
        check=True,
        timeout=120,
        capture_output=True,
    )
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[0] >= 1000 and float(np.std(img[..., :3])) > 0.01


def test_the_heading_error_at_the_papers_optimum_is_traced_to_eta_and_m(quick_report):
    """Our heading error at (-0, -39, -40) is 2.05, the paper's 2.98: the report finds the eta
    and the m (neither in the paper) at which ours equals it, and they do (re-simulated)."""
    res = json.loads((quick_report / "results.json").read_text())
    c = res["table2_causes"]["heading"]
    assert c["reading"] == "integral, raw" and c["paper"] == 2.98
    assert 0.5 < c["eta"] < 1.0 and 5.0 < c["m"] < 10.0
    v = default_vehicle()
    ref = refmod.make("schedule", "heading")
    p = res["paper"]["table2"]["heading"]["params"]
    at_eta = at.simulation.simulate(v, "heading", p, ref, eta=c["eta"]).iae[0]
    at_m = at.simulation.simulate(v.replace(m=c["m"]), "heading", p, ref).iae[0]
    assert at_eta == pytest.approx(2.98, rel=1e-3) and at_m == pytest.approx(2.98, rel=1e-3)
    md = (quick_report / "report.md").read_text()
    assert "**Heading error at the paper's optimum.**" in md and f"{c['eta']:.3g}" in md
    # the error is not monotonic in m: every crossing is found and named, and each is one
    assert len(c["m_all"]) == 2 and c["m_all"][0] == c["m"] < 10.0 < c["m_all"][1]
    for m in c["m_all"]:
        assert at.simulation.simulate(v.replace(m=m), "heading", p, ref).iae[0] == pytest.approx(
            2.98, rel=1e-3
        )
    assert f"m = {c['m_all'][0]:.3g} or {c['m_all'][1]:.3g} kg" in md


def test_the_robust_section_sweeps_the_effort_weight(quick_report):
    """lambda = 0 gives the robust optimum (mean); growing lambda never raises the effort of
    the choice, nor lowers its error (the front's trade)."""
    res = json.loads((quick_report / "results.json").read_text())
    for sub, info in res["robust"]["subsystems"].items():
        wt = info["weighted"]
        rows = wt["rows"]
        assert wt["lambda0"] > 0 and [r["relative"] for r in rows] == [0, 0.1, 0.3, 1, 3, 10]
        assert rows[0]["params"] == info["rows"]["robust_mean"]["params"], sub
        eff = [r["effort"] for r in rows]
        err = [r["error"] for r in rows]
        assert eff == sorted(eff, reverse=True) and err == sorted(err), (sub, eff, err)
    md = (quick_report / "report.md").read_text()
    assert "the best candidate by error + lambda x effort" in md


def test_the_robust_section_compares_the_antiwindup_pi(quick_report):
    """Each anti-windup kind at the paper's optimum and at its own robust optimum, measured
    over the scenarios: every kind takes the paper's winding-up [2, 40] down, and the text
    names the winner with its factor."""
    res = json.loads((quick_report / "results.json").read_text())
    rows = res["robust"]["subsystems"]["surge"]["rows"]
    for kind in ("back-calculation", "back-calculation-delivered", "conditional"):
        assert rows[f"paper_{kind}"]["error_mean"] < rows["paper"]["error_mean"] / 3
        assert rows[f"robust_{kind}"]["error_mean"] <= rows["robust_mean"]["error_mean"] * 1.0001
    # back-calculation's tracking time is searched with the gains and printed with them
    for kind in ("back-calculation", "back-calculation-delivered"):
        tt = rows[f"robust_{kind}"]["tracking_time"]
        assert any(abs(tt - (0.01 + 0.05 * j)) < 1e-12 for j in range(4)), tt
    assert "tracking_time" not in rows["robust_conditional"]
    md = (quick_report / "report.md").read_text()
    tt = rows["robust_back-calculation-delivered"]["tracking_time"]
    assert f"T_t = {tt:g} s" in md
    assert "**Surge: anti-windup against eq. (5)'s PI**" in md
    assert "Best robust surge controller:" in md


def test_the_controllers_section_measures_each_new_controller(quick_report):
    """Per subsystem the paper's controller at its robust optimum against each new one at its
    own, over the 32 scenarios: the winner named by its measured ratio, the lag-aware design's
    extra eigenvalue, the response figures, and the numbers the text states."""
    res = json.loads((quick_report / "results.json").read_text())
    c = res["robust"]["controllers"]
    assert set(c["subsystems"]) == {"surge", "heading", "diving"}
    for sub, info in c["subsystems"].items():
        rows = info["rows"]
        assert "robust" in rows
        for r in rows.values():
            assert r["error_mean"] <= r["error_worst"] and r["tv_mean"] > 0
        w = c["winners"][sub]
        best = rows[w["best"]]
        assert w["ratio"] == pytest.approx(rows["robust"]["error_mean"] / best["error_mean"])
        others = [
            r
            for k, r in rows.items()
            if k.startswith(("aw_", "lag")) and k not in ("lag_paper", "lag_nominal")
        ]
        assert best["error_mean"] == min(r["error_mean"] for r in others)
        png = quick_report / "figures" / info["figure"]
        assert png.stat().st_size > 20_000
        # a quick run's figures: 100 dpi PNG only (the full run: 200 dpi, an SVG and a PDF)
        assert not png.with_suffix(".svg").exists() and not png.with_suffix(".pdf").exists()
        with Image.open(png) as im:
            assert round(im.info["dpi"][0]) == QUICK_OUTPUT.dpi == 100
    for sub, n in (("heading", 4), ("diving", 5)):
        rows = c["subsystems"][sub]["rows"]
        assert len(rows["lag"]["params"]) == len(rows["lag_bounded"]["params"]) == n
        first = "lag_paper" if "lag_paper" in rows else "lag_nominal"
        assert rows[first]["params"][-1] == -1 / c["lag"]
    # the paper's diving optimum is refused by the design: this run's stands in
    assert (
        c["subsystems"]["diving"].get("paper_refused")
        and "nominal" in c["subsystems"]["diving"]["rows"]
    )
    md = (quick_report / "report.md").read_text()
    assert "## Beyond the paper: controllers that know the thrusters" in md
    for sub in ("surge", "heading", "diving"):
        assert f"## Controllers on T200 thrusters: {sub}" in md
        assert f"figures/controllers_{sub}_response.png" in md
        w = c["winners"][sub]
        assert (" wins: mean error" if w["wins"] else "No new controller wins") in md
        if w["wins"]:  # the ratio comes with both loops' responsiveness
            rows = c["subsystems"][sub]["rows"]
            a, b = rows[w["best"]]["responsiveness_mean"], rows["robust"]["responsiveness_mean"]
            assert -1e4 < b <= 100 and -1e4 < a <= 100
            assert f"mean responsiveness (eq. (10)) of {a:.1f} % against {b:.1f} %" in md
    assert "*saturation s* is the time during which the T200 limits cut" in md


def test_reproduce_into_a_folder_of_another_configuration_says_which_folder(tmp_path, capsys):
    """A study of the same name and another configuration in --out's database: one line
    naming the study, the difference and --out, exit code 2; nothing is overwritten."""
    from cli_helpers import one_line_error, run

    from auvtune import search

    out = tmp_path / "rep"
    out.mkdir()
    name = "table2-surge-sum-raw-quick"
    search.run_study(search.default_config("surge", accuracy=20), out / "results.db", name=name)
    code, _, err = run(["reproduce", "--quick", "--out", out], capsys)
    # the progress log's stage lines come first when stderr is not a terminal
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[")]
    one_line_error(
        code, "\n".join(lines), f"study {name!r}", "grid.accuracy", f"--out {str(out)!r}"
    )
    assert search.load_study(out / "results.db", name).config.grid.accuracy == 20


@pytest.mark.slow
def test_the_realistic_kernels_are_compiled_beside_a_first_run_only(monkeypatch):
    """reproduce starts a second process compiling the combined vehicle's kernel and the
    kernels on real thrusters only when numba's cache lacks them; what that process runs
    is the runs' own path, so that afterwards the cache holds them."""
    import importlib

    from auvtune import kernels

    rp = importlib.import_module("auvtune.report.reproduce")  # the module, not the function

    rp.compile_vehicle()
    assert kernels.vehicle_cached()
    assert rp._compiling_beside(False) is None
    rp.compile_realistic()
    assert kernels.realistic_cached()
    assert rp._compiling_beside(True) is None
    for name in ("realistic_cached", "vehicle_cached"):
        with monkeypatch.context() as m:
            m.setattr(kernels, name, lambda: False)
            proc = rp._compiling_beside(name == "realistic_cached")
            try:
                proc.join(120)
                assert proc.exitcode == 0
            finally:
                if proc.is_alive():
                    proc.terminate()


def test_the_counts_name_the_readings_whose_divergences_differ():
    """Table 2's counts paragraph gives the reading its figure is of, and the others' counts
    where they differ (the smoothed schedule lets one more surge candidate through)."""
    from auvtune.report.paper import _table2_counts

    def reading(d):
        return {"candidates": 1681, "diverged": d, "excluded": 0}

    t2 = {
        "surge": {
            "reading": "bare sum, smoothed",
            "readings": {
                "bare sum, raw": reading(1284),
                "integral, raw": reading(1284),
                "bare sum, smoothed": reading(1283),
                "integral, smoothed": reading(1283),
            },
        },
        **{
            sub: {"reading": "bare sum, raw", "readings": {"bare sum, raw": reading(7)}}
            for sub in ("heading", "diving")
        },
    }
    text = _table2_counts(t2, 0.02)
    assert (
        "Surge: 1,283 of the 1,681 candidates (76 %) diverge under the 'bare sum, smoothed' "
        "reading (1,284 under 'bare sum, raw' and 'integral, raw'):" in text
    )
    assert "the forward-Euler integral at dt = 0.02 s the loop of the large gains" in text
    assert "Heading: 7 of the 1,681 candidates (0 %) diverge: their closed loops" in text


def test_the_readings_paragraph_says_whether_one_reading_serves_every_row():
    from auvtune.report.paper import _readings_text

    paper = {
        "surge": {"params": [2, 40]},
        "heading": {"params": [0, -39, -40]},
        "diving": {"params": [-10, 0, -1e-5, -1]},
    }

    def row(reading, params, edge):
        return {"reading": reading, "params": params, "readings": {reading: {"edge": edge}}}

    t2 = {
        "surge": row("bare sum, smoothed", [2, 40], ["omega_ns"]),
        "heading": row("integral, raw", [0, -39, -40], []),
        "diving": row("integral, raw", [0, -1.5, -1.6, -10], []),
    }
    text = _readings_text(t2, paper)
    assert "No single reading is closest for every row: surge under 'bare sum, smoothed'" in text
    assert "found for surge (on the edge of its range), heading:" in text
    assert "grid's fastest corner wins" in text
    for sub in t2:
        t2[sub]["reading"] = "integral, raw"
        t2[sub]["readings"] = {"integral, raw": {"edge": []}}
    t2["surge"]["params"] = t2["heading"]["params"] = [1, 1]
    text = _readings_text(t2, paper)
    assert "One reading, 'integral, raw', is closest for every row." in text
    assert "No row has the paper's optimum" in text and "edge" not in text


def test_the_paper_diving_optimum_is_also_run_with_the_refused_check_set_aside(quick_report):
    """The design refuses the paper's diving optimum (its surface hardly weighs depth); run
    anyway with that check set aside, its raw integral error is the independent solve_ivp
    simulator's, and the report says it is far from the paper's."""
    res = json.loads((quick_report / "results.json").read_text())
    po = res["paper_optima"]["diving"]
    assert "h does not see the tracked state" in po["design"] and po["integral, raw"] is None
    v = default_vehicle()
    assert design_smc(v, "diving", [po["params"]]).status[0] != Status.OK
    d = design_smc(v, "diving", [po["params"]], track_tol=0.0)
    assert d.status[0] == Status.OK and abs(d.h[0][3]) < 1e-6  # the depth entry
    ref = rm.simulate(v, "diving", rm.table2_schedule("diving"), 0.01, k=d.k[0], h=d.h[0])
    iae = 0.01 * rm.sum_abs_error(ref["desired"], ref["actual"])
    got = po["check_set_aside"]["integral, raw"]
    assert got == pytest.approx(iae, rel=1e-6)
    md = (quick_report / "report.md").read_text()
    assert f"integral error of {got:.4f} on the raw schedule against the paper's 5.46" in md
    with pytest.raises(ValueError, match="track_tol"):
        design_smc(v, "diving", [po["params"]], track_tol=-1.0)


def test_auvtune_report_writes_the_report_again_from_the_folder_alone(
    quick_report, tmp_path, capsys
):
    """``auvtune report FOLDER`` writes report.md and report.html again, to the byte, from
    results.json and the figures (a copy of the folder without its databases); a folder it
    cannot render is refused in one line that says what is missing."""
    import shutil

    from cli_helpers import one_line_error, run

    d = tmp_path / "copy"
    shutil.copytree(quick_report, d, ignore=shutil.ignore_patterns("*.db*"))
    (d / "report.md").unlink()
    (d / "report.html").unlink()
    code, out, err = run(["report", d], capsys)
    assert code == 0, err
    assert out.splitlines() == [f"wrote {d / 'report.md'}", f"wrote {d / 'report.html'}"]
    for name in ("report.md", "report.html"):
        assert (d / name).read_bytes() == (quick_report / name).read_bytes(), name

    # results written before the controllers recorded their scenario count render the same
    res = json.loads((d / "results.json").read_text())
    del res["robust"]["controllers"]["scenarios"]
    (d / "results.json").write_text(json.dumps(res))
    assert run(["report", d], capsys)[0] == 0
    assert (d / "report.md").read_bytes() == (quick_report / "report.md").read_bytes()

    code, _, err = run(["report", tmp_path / "empty"], capsys)
    one_line_error(code, err, "folder = ", "empty", "holds no results.json", preflight=False)
    del res["timing"]
    (d / "results.json").write_text(json.dumps(res))
    code, _, err = run(["report", d], capsys)
    one_line_error(code, err, "lacks 'timing'", "run auvtune reproduce again", preflight=False)
    res = json.loads((quick_report / "results.json").read_text())
    res["table2"]["surge"]["readings"]["bare sum, raw"]["candidates"] = "many"
    (d / "results.json").write_text(json.dumps(res))
    code, _, err = run(["report", d], capsys)
    one_line_error(code, err, "holds a value it cannot", preflight=False)
    for text in ('{"config": ', '{"config": 5, "table3_detail": {}}'):
        (d / "results.json").write_text(text)
        code, _, err = run(["report", d], capsys)
        one_line_error(code, err, "results.json", preflight=False)
    shutil.copy(quick_report / "results.json", d / "results.json")
    (d / "report.md").unlink()
    (d / "report.md").mkdir()  # nothing can be written there
    before = (d / "report.html").read_bytes()
    code, _, err = run(["report", d], capsys)
    one_line_error(code, err, "can be written in", preflight=False)
    assert (d / "report.html").read_bytes() == before
    (d / "report.md").rmdir()
    (d / "figures" / "fig2_heading.png").unlink()
    code, _, err = run(["report", d], capsys)
    line = one_line_error(code, err, "fig2_heading.png is missing;", preflight=False)
    assert "more" not in line


def test_the_diving_explanation_cites_the_vehicles_own_coupling(quick_report):
    """The paper's diving optimum is refused; whether the explanation also calls the diving
    pair nearly uncontrollable from Z depends on the vehicle's M_w, not on Table 1's."""
    from auvtune.report.paper import _diving_optimum, averages

    res = json.loads((quick_report / "results.json").read_text())
    po, p3 = res["paper_optima"]["diving"], res["table3_params"]["diving"]
    av = averages(res["table3_detail"]["combined"])

    def diving(m_w, po=po):
        return _diving_optimum(po, p3, av, "(68.32 / 87.72 %)", (), m_w)

    assert diving(1e-4) in res["explanations"]  # the run's own, on the paper's vehicle
    assert "nearly uncontrollable from Z alone (M_w = 0.0001)" in diving(1e-4)
    assert "is refused by the design checks here (degenerate h" in diving(1e-4)
    strong = diving(0.5)
    assert "uncontrollable" not in strong and "M_w" not in strong
    assert (
        "Our diving responsiveness is mean raw" in strong and ", against the paper's (" in strong
    )
    assert "passes the design checks" in diving(0.5, dict(po, design="ok"))
    assert "near-zero eigenvalue" in diving(1e-4)
    other = diving(1e-4, dict(po, design="the design places 2 eigenvalues, not 4"))
    assert "near-zero eigenvalue" not in other and "(the design places 2" in other
    # the desired-state paragraph reads the depth's weight off Table 3's diving design
    md = (quick_report / "report.md").read_text(encoding="utf-8")
    m = re.search(r"weighs depth with \|h_z\| = ([0-9.e+-]+) against ([0-9.e+-]+) for the", md)
    assert m and float(m[1]) < 0.01 * float(m[2])
    h = design_smc(default_vehicle(), "diving", [p3]).h[0]
    assert float(m[1]) == pytest.approx(abs(h[3]), rel=0.05)


def test_auvtune_report_renders_under_the_settings_the_run_recorded(
    quick_report, tmp_path, capsys
):
    """results.json records the run's own settings (config.settings) and the fields in which
    they differed from auvtune's own when it ran; ``auvtune report`` renders under them and
    the set-up names those fields. The tracking time called the sample interval is the one
    equal to the run's dt, whatever range the settings searched. Invalid recorded settings
    are refused in one line; a folder from before they were recorded renders under the
    packaged ones and says so."""
    import shutil

    from cli_helpers import one_line_error, run

    from auvtune.report import experiment

    res = json.loads((quick_report / "results.json").read_text())
    assert res["config"]["settings"] == experiment().to_data()
    assert res["config"]["settings_changed"] == []
    md = (quick_report / "report.md").read_text()
    assert "`config.settings`: auvtune's own, unchanged." in md
    dt = res["config"]["dt"]
    assert experiment().tracking_times[0] == dt
    assert f"T_t = {dt:g} s is the sample interval" in md

    d = tmp_path / "copy"
    shutil.copytree(quick_report, d, ignore=shutil.ignore_patterns("*.db*"))
    # as a run whose settings searched the tracking times from 0.005 s would record them
    res["config"]["settings"]["robust"]["tracking_times"][0] = 0.005
    res["config"]["settings_changed"] = ["robust.tracking_times"]
    (d / "results.json").write_text(json.dumps(res))
    code, _, err = run(["report", d], capsys)
    assert code == 0, err
    md = (d / "report.md").read_text()
    assert "changed from auvtune's own in robust.tracking_times." in md
    assert f"T_t = {dt:g} s is the sample interval" in md

    for bad, words in (([5.0, 3.0], "causes.m"), ("settings.toml", "config.settings")):
        res["config"]["settings"] = json.loads((quick_report / "results.json").read_text())[
            "config"
        ]["settings"]
        if isinstance(bad, list):
            res["config"]["settings"]["causes"]["m"] = bad
        else:  # a path is not read from a results.json
            res["config"]["settings"] = bad
        (d / "results.json").write_text(json.dumps(res))
        code, _, err = run(["report", d], capsys)
        one_line_error(code, err, "config.settings are valid", words, preflight=False)

    del res["config"]["settings"], res["config"]["settings_changed"]
    (d / "results.json").write_text(json.dumps(res))
    code, _, err = run(["report", d], capsys)
    assert code == 0, err
    md = (d / "report.md").read_text()
    assert "grids on real thrusters) was not recorded: this report is rendered under" in md


def test_reproduce_refuses_a_bad_settings_file_in_one_line_before_any_work(tmp_path, capsys):
    from cli_helpers import one_line_error, run

    from auvtune.files import packaged_text

    out = tmp_path / "out"
    code, _, err = run(["reproduce", "--settings", tmp_path / "none.toml", "--out", out], capsys)
    one_line_error(code, err, "settings file = ", "none.toml", "not found", preflight=False)
    bad = tmp_path / "bad.toml"
    text = packaged_text("reproduce.toml")
    assert "[causes]" in text
    bad.write_text(text.replace("[causes]", "[causes]\nstep = 3", 1))
    code, _, err = run(["reproduce", "--settings", bad, "--out", out], capsys)
    one_line_error(code, err, f"{bad}: causes.step = 3", preflight=False)
    huge = tmp_path / "huge.toml"
    assert "[quick.heading]\naccuracy = 2.0" in text
    huge.write_text(
        text.replace("[quick.heading]\naccuracy = 2.0", "[quick.heading]\naccuracy = 1e-4")
    )
    code, _, err = run(["reproduce", "--quick", "--settings", huge, "--out", out], capsys)
    one_line_error(
        code, err, f"{huge}: quick.heading.accuracy = 0.0001: expected a grid", preflight=False
    )
    # values of the later stages, which failed after Table 2 had run and written into --out,
    # naming neither the file nor the field (or the packaged vehicle's)
    late = tmp_path / "late.toml"
    for old, new, words in [
        ("identification_duration = 30.0", "identification_duration = 0.01", "at least 0.38 s"),
        ("identification_duration = 30.0", "identification_duration = 1e12", "at most 10,000,000"),
        ("[sensitivity]\nm = [5.0,", "[sensitivity]\nm = [1e300,", "rigid_body.m = 1e+300"),
        ("[sensitivity]\nm = [5.0,", "[sensitivity]\nm = [2.0,", "effective m - X_udot = 0.0"),
    ]:
        assert old in text
        late.write_text(text.replace(old, new, 1))
        code, _, err = run(["reproduce", "--quick", "--settings", late, "--out", out], capsys)
        field = "sensitivity.m" if "sensitivity" in old else "quick.identification_duration"
        one_line_error(code, err, f"{late}: {field} = ", words, preflight=False)
    assert not out.exists()


def test_write_settings_gives_a_file_that_settings_reads_back_as_auvtunes_own(tmp_path, capsys):
    """--write-settings writes the packaged settings, comments included, to a new file and
    runs nothing; --settings reads it back as auvtune's own settings. An existing file is
    refused in one line and left as it was."""
    from cli_helpers import one_line_error, run

    from auvtune import report
    from auvtune.files import packaged_text
    from auvtune.report.experiment import changed_fields

    f = tmp_path / "mine.toml"
    out = tmp_path / "out"
    code, text, err = run(["reproduce", "--write-settings", f, "--out", out], capsys)
    assert code == 0, err
    assert f"wrote {f}: run auvtune reproduce --settings {f}" in text
    assert not out.exists()
    written = f.read_text(encoding="utf-8")
    assert written.startswith("# Written by 'auvtune reproduce --write-settings'")
    assert written.endswith(packaged_text("reproduce.toml"))
    mine = report.load_experiment(f)
    assert mine.to_data() == report.experiment().to_data()
    assert changed_fields(mine) == []
    f.write_text("# mine\n", encoding="utf-8")
    code, _, err = run(["reproduce", "--write-settings", f], capsys)
    one_line_error(code, err, f"--write-settings = '{f}'", "a file that does not exist yet")
    assert f.read_text(encoding="utf-8") == "# mine\n"


def test_the_refinement_note_gives_every_readings_levels(quick_report):
    """Table 2's note on a refined row describes the reading it shows and gives the other
    readings' levels and candidates, which differ where the reference is smoothed."""
    res = json.loads((quick_report / "results.json").read_text())
    row = res["table2"]["diving"]
    shown = row["readings"][row["reading"]]
    assert f"reached by refinement in {len(shown['levels'])} levels" in row["note"]
    groups: dict = {}
    for name, r in row["readings"].items():
        if name != row["reading"]:
            size = (len(r["levels"]), sum(x["count"] for x in r["levels"]))
            groups.setdefault(size, []).append(name)
    own = (len(shown["levels"]), shown["candidates"])
    assert len(groups) == 2 and own in groups  # the raw readings alike, the smoothed not
    parts = [
        " and ".join(names)
        + ": "
        + ("the same" if size == own else f"{size[0]} levels, {size[1]:,} candidates")
        for size, names in groups.items()
    ]
    assert f" The other readings: {'; '.join(parts)}." in row["note"]
    assert row["note"] in (quick_report / "report.md").read_text()
