"""`auvtune robust`, `auvtune results --pareto`, `auvtune scenarios show` and the report's robust
section."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import one_line_error, run, run_json

import auvtune as at
from auvtune import report, search
from auvtune.allocation import allocation_matrix
from auvtune.thrusters import default_model


@pytest.mark.parametrize(
    "args, words",
    [
        (["--scenarios", "nowhere.toml"], ["scenario file = 'nowhere.toml'", "(not found)"]),
        (["--thrusters", "nowhere.toml"], ["--thrusters = 'nowhere.toml'", "(not found)"]),
        (
            ["--percentile", "120", "--statistic", "percentile"],
            ["--percentile = 120.0: expected a number in [0, 100]"],
        ),
        (["--top", "0"], ["--top = 0"]),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, words, capsys, tmp_path):
    code, _, err = run(
        ["robust", "heading", "--accuracy", "10", *args, "--db", tmp_path / "r.db"], capsys
    )
    one_line_error(code, err, *words)


def test_bad_scenario_file_names_its_field(capsys, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[uncertainty]\nsamples = 0\n")
    code, _, err = run(["robust", "heading", "--scenarios", f, "--db", tmp_path / "r.db"], capsys)
    one_line_error(code, err, "s.toml", "uncertainty.samples = 0: expected an integer >= 1")


def test_robust_run_then_results_pareto_prints_the_front(capsys, tmp_path):
    db = tmp_path / "r.db"
    res = run_json(["robust", "heading", "--accuracy", "10", "--db", db, "--json"], capsys)
    assert res["scenarios"] == 32 and res["statistic"] == "mean" and res["ok"] == 6
    front = res["pareto"]
    st = search.load_study(db, res["study"])
    trials = [t for t in st.trials() if t.status == "ok"]
    e = np.array([t.error for t in trials])
    f = np.array([t.thrust_int_sq for t in trials])
    dominated = [
        (e <= t.error) & (f <= t.thrust_int_sq) & ((e < t.error) | (f < t.thrust_int_sq))
        for t in trials
    ]
    want = sorted(t.params for t, d in zip(trials, dominated) if not d.any())
    assert sorted(tuple(t["params"]) for t in front) == want
    code, out, err = run(["results", "--db", db, "--pareto"], capsys)
    assert code == 0, err
    pareto = out[out.index("Pareto front") :]
    assert "[h_h1, h_h2, h_h3]" in pareto  # Table 2's names head the column, one row per member
    rows = [ln.split("│")[1].strip() for ln in pareto.splitlines() if ln.startswith("│ [")]
    assert sorted(rows) == sorted(
        st.pareto()[i].label(st.negative).partition(" = ")[2] for i in range(len(want))
    )
    assert len(rows) == len(want) and "[-0, -10, -20]" in rows
    out = run_json(["results", "--db", db, "--pareto", "--effort", "tv", "--json"], capsys)
    assert "pareto" in out["studies"][0]


def test_scenarios_show(capsys):
    d = run_json(["scenarios", "show", "--json"], capsys)
    assert len(d["table"]) == 32 and d["table"][5]["disturbance"] == "head current"


@pytest.mark.slow
def test_report_robust_section_quick(tmp_path):
    """The report's sweep over 32 scenarios (quick grid): its figures agree with the stored study
    and the robust optimum is at least as good as every other candidate of the grid, the paper's
    included."""
    v = at.default_vehicle()
    rob = report.robust_study(v, tmp_path / "robust.db", tmp_path, quick=True)
    assert set(rob["subsystems"]) == {"surge", "heading"} and len(rob["scenario_names"]) == 32
    for info in rob["subsystems"].values():
        rows = info["rows"]
        st = search.load_study(tmp_path / "robust.db", info["study"])
        best = st.best()
        # the study stores the mean over the scenarios; the report's own re-run of the optimum
        # agrees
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


def test_simulate_with_t200_thrusters_and_a_current(capsys, tmp_path):
    """`auvtune simulate --thrusters t200 --current ...`: the figures are the engine's with that
    model and current, the applied thrusts in the CSV stay within the T200 limits, and bad values
    are one line."""
    got = run_json(
        [
            "simulate",
            "heading",
            "--params=-0,-39,-40",
            "--thrusters",
            "t200",
            "--current=-0.2,0.1,0",
            "--out",
            tmp_path,
            "--json",
        ],
        capsys,
    )
    m = default_model()
    v = at.default_vehicle().with_thrusters(m)
    res = at.simulate_smc(
        v,
        at.design_smc(v, "heading", [[0, -39, -40]]),
        at.reference.schedule("heading"),
        environment=at.Environment(current=[-0.2, 0.1, 0.0]),
    )
    assert got["iae"] == pytest.approx(float(res.iae[0]), rel=1e-12)
    assert (
        got["time_in_saturation"] == pytest.approx(float(res.time_in_saturation[0]), rel=1e-12)
        and got["time_in_saturation"] > 1.0
    )  # the paper's heading gains saturate a T200
    ideal = at.simulate_smc(
        at.default_vehicle(),
        at.design_smc(v, "heading", [[0, -39, -40]]),
        at.reference.schedule("heading"),
    )
    assert abs(got["iae"] - float(ideal.iae[0])) > 0.1  # the options did change the simulation
    rows = np.genfromtxt(tmp_path / "trajectory.csv", delimiter=",", names=True)
    f = np.column_stack([rows[f"f{j}"] for j in range(1, 6)])
    assert np.all(f <= np.array(m.f_max)) and np.all(f >= np.array(m.f_min))
    assert "N_applied" in rows.dtype.names
    code, _, err = run(["simulate", "heading", "--params=-0,-39,-40", "--current=0.1,0"], capsys)
    one_line_error(code, err, "--current = '0.1,0'", "expected three finite numbers")


def test_vehicle_show_prints_the_thruster_model_and_what_each_axis_can_get(capsys, tmp_path):
    f = tmp_path / "v.toml"
    f.write_text(
        resources.files("auvtune.data").joinpath("bluerov_paper.toml").read_text()
        + '\n[thruster_model]\ncurve = "t200_16v"\nlag = 0.1\n'
    )
    tm = run_json(["vehicle", "show", f, "--json"], capsys)["thruster_model"]
    v = at.default_vehicle()
    want = default_model().force_interval(allocation_matrix(v)[:, 5])
    assert tm["lag"] == 0.1 and tm["force_limits"]["N"] == pytest.approx(list(want), rel=1e-15)
    # two T200 at 0.11 m, reverse-limited: 2 x 39.91 N x 0.11 m
    assert -8.8 < want[0] < -8.75 and 8.75 < want[1] < 8.8
    assert run_json(["vehicle", "show", "--json"], capsys)["thruster_model"] is None


def test_a_directory_for_a_file_is_one_line_too(capsys, tmp_path):
    for opt, words in (("--thrusters", "--thrusters = '"), ("--scenarios", "scenario file = '")):
        code, _, err = run(["robust", "heading", opt, tmp_path, "--db", tmp_path / "r.db"], capsys)
        one_line_error(code, err, words, "cannot be read")


def test_robust_surge_with_antiwindup_rescues_the_papers_pi(tmp_path, capsys):
    """On T200 thrusters over the 32 scenarios the paper's [2, 40] winds up (its integral
    keeps growing while the thrusters are at their limits); back-calculation brings its mean
    error down several times. A separate study: the anti-windup is part of its identity."""
    from cli_helpers import run_json

    grid = ["--grid", "zeta_s=2:2:1", "--grid", "omega_ns=10:40:30"]
    errs = {}
    for kind in ("none", "back-calculation"):
        out = run_json(
            ["robust", "surge", *grid, "--antiwindup", kind, "--db", tmp_path / "r.db", "--json"],
            capsys,
        )
        assert out["candidates"] == 2
        from auvtune import search

        st = search.load_study(tmp_path / "r.db", out["study"])
        assert st.config.antiwindup == kind
        errs[kind] = {t.params: t.error for t in st.trials()}
    assert errs["back-calculation"][(2.0, 40.0)] < errs["none"][(2.0, 40.0)] / 3


def test_antiwindup_in_a_study_file_and_its_refusals(tmp_path, capsys):
    from cli_helpers import one_line_error, run

    from auvtune import search

    p = tmp_path / "s.toml"
    p.write_text(
        'subsystem = "surge"\n[grid]\naccuracy = 20.0\nrange = [0.0, 40.0]\n'
        '[controller]\nantiwindup = "conditional"\n'
    )
    cfg = search.load_config(p)
    assert cfg.antiwindup == "conditional" and cfg.tracking_time is None
    assert search.StudyConfig.from_dict(cfg.to_dict()).identity() == cfg.identity()
    assert cfg.identity() != cfg.replace(antiwindup="none").identity()
    p.write_text(p.read_text().replace('"conditional"', '"conditional"\ntracking_time = 0.5'))
    code, _, err = run(["tune", "surge", "--study-file", p, "--db", tmp_path / "a.db"], capsys)
    one_line_error(code, err, "controller.tracking_time = 0.5", "back-calculation")
    code, _, err = run(
        ["tune", "heading", "--antiwindup", "back-calculation", "--db", tmp_path / "b.db"],
        capsys,
    )
    one_line_error(code, err, "--antiwindup = 'back-calculation'", "sliding-mode loop")
    code, _, err = run(
        ["tune", "surge", "--antiwindup", "windup", "--db", tmp_path / "c.db"], capsys
    )
    assert code == 2 and "windup" in err and "Traceback" not in err


def test_the_tracking_time_is_a_searched_parameter_of_back_calculation(tmp_path, capsys):
    """``--grid tracking_time=...``: every (zeta_s, omega_ns, T_t) of the grid stored with its
    T_t, each equal to a separate design with that tracking time; refused without a
    back-calculation, with T_t <= 0 or beside a fixed tracking time."""
    from cli_helpers import one_line_error, run, run_json

    import auvtune as at
    from auvtune import reference as R
    from auvtune import search

    db = tmp_path / "t.db"
    grid = ["--accuracy", "20", "--grid", "tracking_time=0.05:0.45:0.2", "--thrusters", "t200"]
    out = run_json(
        ["tune", "surge", "--antiwindup", "back-calculation", *grid, "--json", "--db", db], capsys
    )
    st = search.load_study(db, out["study"])
    trials = list(st.trials())
    assert sorted({t.extras["tracking_time"] for t in trials}) == pytest.approx([0.05, 0.25, 0.45])
    assert len(trials) == st.config.space().count and len(trials) % 3 == 0
    vt = st.config.vehicle
    # the study's reference, built on its own: the smoothed schedule (surge's Table 2 reading)
    assert st.config.reference.smooth and st.config.reference.omega_o == 2.0
    ref = R.make("schedule", "surge", smooth=True, omega_o=2.0)
    for t in trials[:6]:
        d = at.design_pi(
            vt, *t.params, antiwindup="back-calculation", tracking_time=t.extras["tracking_time"]
        )
        r = at.simulate_surge(vt, d, ref)
        assert (t.status == "ok") == (r.status[0] == 0)
        if t.status == "ok":
            assert t.sae == r.sae[0]
    by_params: dict = {}
    for t in trials:
        by_params.setdefault(t.params, set()).add(t.sae)
    assert any(len(v) == 3 for v in by_params.values())  # the tracking time matters
    aw = ["--antiwindup", "back-calculation"]
    refused = [
        (grid, ("--grid tracking_time", "back-calculation anti-windup")),
        (
            [*aw, "--accuracy", "20", "--grid", "tracking_time=0:0.4:0.2"],
            ("--grid tracking_time", "tracking times > 0"),
        ),
        (
            [*aw, *grid, "--tracking-time", "0.3"],
            ("--tracking-time = 0.3", "grid.search.tracking_time"),
        ),
    ]
    for argv, words in refused:
        code, _, err = run(["tune", "surge", *argv, "--db", db], capsys)
        one_line_error(code, err, *words)
