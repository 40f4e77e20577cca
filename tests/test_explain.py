"""The search of the paper's open assumptions (``reproduce --explain``).

The exam: Table 3 cells and Table 2 errors that auvtune itself computed under a known
assumption set are given as the "paper"; the search over a grid that holds that set among
others must rank it first, at distance 0, and every other set further away.
"""

from __future__ import annotations

import itertools
import json

import pytest
from search_helpers import EXPLAIN_PARAMS, SMALL_ASSUMPTIONS, assumption_grid

from auvtune.errors import ValidationError
from auvtune.report.explain import NAMES, explain, explain_plan, forget_figures, load_grid
from auvtune.report.paper import paper_values
from auvtune.vehicle import default_vehicle

PARAMS = EXPLAIN_PARAMS
KNOWN = {
    "m": 7.5,
    "eta": 2.0,
    "phi": 1.0,
    "duration": 5.0,
    "amplitude": 1.0,
    "desired": "feasible",
    "epsilon": 0.0,
    "model": "subsystem",
    "method": "euler",
}


_grid = assumption_grid


def _made_under(assumptions: dict) -> dict:
    """Table 3 cells and Table 2 errors that auvtune computed under one assumption set."""
    one = explain(default_vehicle(), PARAMS, grid=_grid({k: [x] for k, x in assumptions.items()}))
    made = one["top"][0]
    return {
        "table3": made["cells"],
        "table2": {s: {"error": made["table2"][s]["error"]} for s in made["table2"]},
    }


@pytest.mark.slow
def test_the_search_recovers_a_known_assumption_set():
    v = default_vehicle()
    target = _made_under(KNOWN)
    grid = {
        "m": [7.5, 10.0],
        "eta": [1.0, 2.0],
        "phi": [0.2, 1.0],
        "duration": [5.0, 10.0],
        "amplitude": [1.0],
        "desired": ["paper", "feasible"],
        "epsilon": ["none", 0.0, 0.01],
        "model": ["subsystem"],
        "method": ["rk4", "euler"],
    }
    forget_figures()  # count every simulation the search needs
    res = explain(v, PARAMS, target=target, grid=_grid(grid))
    # m, eta and phi per loop, duration, amplitude, desired, epsilon, model, method
    assert res["size"] == 2 * (2 * 2) * (2 * 2) * 2 * 1 * 2 * 3 * 1 * 2
    plan = explain_plan(_grid(grid))
    assert (plan["size"], plan["simulations"]) == (res["size"], res["simulations"])
    best = res["top"][0]
    want = {n: KNOWN[n.split("_")[0] if n.startswith(("eta_", "phi_")) else n] for n in NAMES}
    assert best["assumptions"] == {n: want[n] for n in NAMES}
    assert best["distance"] == pytest.approx(0.0, abs=1e-9)
    assert res["top"][1]["distance"] > 1e-3
    assert res["levels"] == [
        {
            "level": 0,
            "kind": "grid",
            "sets": res["size"],
            "simulations": plan["simulations"],
            "axes": {
                n: grid[n.split("_")[0] if n.startswith(("eta_", "phi_")) else n] for n in NAMES
            },
        }
    ]
    # what each assumption does: the known values are the ones that close the gap
    assert res["closes"]["desired"]["with_it_at_default"] > 0  # 'paper' is the grid's default
    assert res["unexplained"] == []


def test_the_paper_is_explained_better_than_by_the_reproductions_own_set():
    """A small grid on the paper's own figures: the best set is closer to the paper than the
    defaults, and the report's keys are there."""
    values = {
        "m": [7.5, 10.0],
        "eta": [1.0],
        "phi": [1.0],
        "duration": [10.0],
        "amplitude": [1.0],
        "desired": ["paper", "feasible"],
        "epsilon": [0.01, 0.05],
        "model": ["subsystem"],
        "method": ["rk4"],
    }
    res = explain(default_vehicle(), PARAMS, grid=_grid(values))
    assert res["top"][0]["distance"] < res["default"]["distance"]
    assert set(res["claims"]) == {"smoothing raises every cell", "every smoothed value above 85 %"}
    for cell in res["unexplained"]:
        sub, kind, sig = cell["cell"].split("/")
        assert cell["paper"] == paper_values()["table3"][sub][kind][sig]


@pytest.mark.parametrize(
    "change, field",
    [
        ({"m": []}, "assumptions.m"),
        ({"desired": ["paper", "wished"]}, "assumptions.desired"),
        ({"epsilon": [0.9]}, "assumptions.epsilon"),
    ],
)
def test_a_bad_assumption_grid_is_one_line(change, field):
    values = {k: [x] for k, x in KNOWN.items()}
    values.update(change)
    data = {"assumptions": values, "defaults": dict(KNOWN)}
    with pytest.raises(ValidationError) as ei:
        load_grid(data)
    assert str(ei.value).startswith(f"{field} = ") and "\n" not in str(ei.value)


def test_a_default_outside_its_values_is_refused():
    values = {k: [x] for k, x in KNOWN.items()}
    data = {"assumptions": values, "defaults": {**KNOWN, "m": 3.0}}
    with pytest.raises(ValidationError, match=r"defaults.m = 3.0: expected one of"):
        load_grid(data)


def test_the_packaged_grid_is_valid_and_holds_the_reproductions_set():
    values, defaults, levels = load_grid()
    assert levels >= 1  # the packaged search refines its best set
    assert defaults["m"] == 10.0 and defaults["epsilon"] == 0.01
    size = 1
    for k, v in values.items():
        size *= len(v) ** (2 if k in ("eta", "phi") else 1)  # one per sliding-mode loop
    per_loop = len(values["eta"]) * len(values["phi"])
    assert size == len(list(itertools.product(*values.values()))) * per_loop
    assert "none" in values["epsilon"]  # eq. (10) as printed is among the readings


@pytest.mark.slow  # a reproduction run
def test_reproduce_with_explain_writes_its_section_figure_and_results(tmp_path):
    """The API's reproduce with a small grid of its own: results.json holds the search, the
    report its section (with the figure, as PNG: the run is a quick one)."""
    import json

    from auvtune.report import reproduce

    values = {k: [x] for k, x in KNOWN.items()}
    values["desired"] = ["paper", "feasible"]
    grid = _grid(values)
    reproduce(tmp_path, quick=True, robust=False, explain=grid)
    res = json.loads((tmp_path / "results.json").read_text())
    ex = res["explain"]
    assert ex["size"] == 2 and len(ex["top"]) == 2
    assert ex["top"][0]["distance"] <= ex["top"][1]["distance"]
    md = (tmp_path / "report.md").read_text()
    assert "## Explaining Table 3: the paper's open assumptions searched" in md
    assert "figures/explain_cells.png" in md
    # a quick run writes the PNG only; the full run adds the SVG and the PDF
    assert (tmp_path / "figures" / "explain_cells.png").stat().st_size > 5_000
    assert not any((tmp_path / "figures" / f"explain_cells.{e}").exists() for e in ("svg", "pdf"))
    # every scored set in a real SQLite file, best first
    import sqlite3

    with sqlite3.connect(tmp_path / ex["db"]) as con:
        rows = con.execute(
            "SELECT distance, json_extract(assumptions, '$.desired'), "
            "json_extract(assumptions, '$.m') FROM assumption_sets ORDER BY distance, idx"
        ).fetchall()
    assert len(rows) == 2
    assert rows[0][0] == pytest.approx(ex["top"][0]["distance"])
    assert rows[0][1] == ex["top"][0]["assumptions"]["desired"] and rows[0][2] == 7.5
    # a second run of the same reproduction finds the search done
    reproduce(tmp_path, quick=True, robust=False, explain=grid)
    again = json.loads((tmp_path / "results.json").read_text())["explain"]
    assert again["evaluated"] == 0 and again["top"] == ex["top"]


def test_the_search_runs_on_a_decoupled_vehicle_and_leaves_out_the_rows_it_cannot_take():
    """On the BlueROV2 the heading design places two eigenvalues: Table 2's heading optimum
    (three) is not scored, the surge row is, and the count of terms says so."""
    from auvtune.vehicle import packaged_vehicle

    v = packaged_vehicle("bluerov2")
    params = {"surge": [2.0, 40.0], "heading": [0.0, -4.0], "diving": [0.0, -2.0]}
    values = {k: [x] for k, x in KNOWN.items()}
    forget_figures()
    res = explain(v, params, grid=_grid(values))
    assert res["table2_rows"] == ["surge"] and res["terms"] == 25
    assert explain_plan(_grid(values), v)["simulations"] == res["simulations"]
    assert set(res["top"][0]["table2"]) == {"surge"}


SMALL = SMALL_ASSUMPTIONS


def test_refinement_finds_a_set_between_the_grids_values():
    """The known set's mass and gains lie between the grid's values (8.75 between 7.5 and 10,
    1.5 between 1 and 2): no set of the grid is it, the first refinement level holds it and
    ranks it first, at distance 0; the readings stay at the grid's best."""
    known = {**KNOWN, "m": 8.75, "eta": 1.5}
    target = _made_under(known)
    res = explain(default_vehicle(), PARAMS, target=target, grid=_grid(SMALL, levels=2))
    assert res["grid_best"] > 1e-3  # not on the grid
    best = res["top"][0]
    assert best["distance"] == pytest.approx(0.0, abs=1e-9)
    assert (best["assumptions"]["m"], best["assumptions"]["eta_heading"]) == (8.75, 1.5)
    assert (
        best["assumptions"]["eta_diving"] == 1.5 and best["assumptions"]["desired"] == "feasible"
    )
    lv = res["levels"]
    assert [x["kind"] for x in lv] == ["grid", "refine", "refine"]
    assert lv[1]["axes"]["m"] == [7.5, 8.75] or lv[1]["axes"]["m"] == [8.75, 10.0]
    assert lv[1]["axes"]["desired"] == ["feasible"]  # a reading is not bisected
    assert res["refined"] == lv[1]["sets"] + lv[2]["sets"]
    assert res["improved_by_refinement"]
    # what each assumption does is read on the grid, whose best is not the refined one: the
    # best with m at its default (7.5) is a search of the grid with m = 7.5 alone, and the
    # points m is needed for are counted from the grid's best, not from the refined 0
    c = res["closes"]["m"]
    alone = explain(default_vehicle(), PARAMS, target=target, grid=_grid({**SMALL, "m": [7.5]}))
    assert c["with_it_at_default"] == pytest.approx(alone["grid_best"], rel=1e-12)
    assert c["needed_points"] == pytest.approx(alone["grid_best"] - res["grid_best"], rel=1e-9)


def test_an_interrupted_search_keeps_its_sets_and_resumes_where_it_stopped(tmp_path):
    import sqlite3

    grid = _grid(SMALL, levels=1)
    db = tmp_path / "explain.db"
    seen = []

    def stop_at_the_third_report(stage, frac):
        seen.append(frac)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        explain(
            default_vehicle(),
            PARAMS,
            grid=grid,
            db=db,
            chunk_size=2,
            progress=stop_at_the_third_report,
        )
    with sqlite3.connect(db) as con:
        kept = con.execute("SELECT COUNT(*) FROM assumption_sets").fetchone()[0]
        state = con.execute("SELECT state, evaluated FROM runs").fetchall()
    assert 0 < kept < 16 and state == [("interrupted", kept)]
    again = explain(default_vehicle(), PARAMS, grid=grid, db=db, chunk_size=2)
    assert again["resumed_from"] == kept
    assert again["evaluated"] == again["size"] + again["refined"] - kept
    whole = explain(default_vehicle(), PARAMS, grid=grid, db=tmp_path / "whole.db", chunk_size=2)
    for key in ("top", "default", "closes", "levels", "unexplained", "claims"):
        assert again[key] == whole[key], key
    # run once more: nothing left to do, the same answer from the stored sets
    third = explain(default_vehicle(), PARAMS, grid=grid, db=db, chunk_size=2)
    assert third["evaluated"] == 0 and third["top"] == whole["top"]


def test_a_search_whose_rows_were_deleted_outside_auvtune_evaluates_them_again(tmp_path):
    """Rows deleted by another tool from a finished search: their chunks are scored again on
    the next run, which counts only the rows it kept as resumed, never reports more than
    100 %, and gives the answer of a search run whole."""
    import sqlite3

    grid = _grid(SMALL, levels=1)
    db = tmp_path / "explain.db"
    whole = explain(default_vehicle(), PARAMS, grid=grid, db=db, chunk_size=2)
    with sqlite3.connect(db) as con:
        total = con.execute("SELECT COUNT(*) FROM assumption_sets").fetchone()[0]
        con.execute("DELETE FROM assumption_sets WHERE level = 0 AND idx IN (0, 5)")
    seen = []
    again = explain(
        default_vehicle(),
        PARAMS,
        grid=grid,
        db=db,
        chunk_size=2,
        progress=lambda stage, frac: seen.append(frac),
    )
    # sets 0 and 5 sit in chunks [0, 2) and [4, 6): those four rows are scored again
    assert again["evaluated"] == 4 and again["resumed_from"] == total - 4
    assert seen and max(seen) <= 1.0
    for key in ("top", "default", "closes", "levels", "unexplained", "claims"):
        assert again[key] == whole[key], key


def test_a_search_in_a_database_is_listed_by_results_and_not_taken_for_a_study(tmp_path, capsys):
    from cli_helpers import run

    from auvtune import search
    from auvtune.report.explain import ranked_sets, stored_searches

    db = tmp_path / "explain.db"
    res = explain(default_vehicle(), PARAMS, grid=_grid(SMALL), db=db)
    (info,) = stored_searches(db)
    top = ranked_sets(db, info.id, 3)
    assert [r["distance"] for r in top] == [t["distance"] for t in res["top"][:3]]
    assert search.list_studies(db) == []
    with pytest.raises(
        ValidationError, match=r"^--study = 'explain': expected a study of controllers"
    ):
        search.load_study(db, "explain")
    code, out, err = run(["results", "--db", db, "--top", "2"], capsys)
    assert code == 0, err
    assert "the sets nearest to the paper" in out and "x_d feasible" in out
    code, out, err = run(["results", "--db", db, "--pareto"], capsys)
    assert code == 2 and err.count("\n") == 1 and "a study of controllers" in err
    code, out, err = run(["results", "--db", db, "--csv", tmp_path / "sets.csv"], capsys)
    assert code == 0, err
    lines = (tmp_path / "sets.csv").read_text().splitlines()
    assert lines[0].startswith("study,level,index,m,eta_heading") and len(lines) == 1 + 16
    assert "also holds" not in err
    # a study of controllers in the same file (the API allows it): named, and reached by name
    cfg = search.default_config("heading", accuracy=10.0, range=(0, -40), refine=None)
    search.run_study(cfg, db, name="h", calibrate=False).close()
    code, out, err = run(["results", "--db", db, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["searches"] and "also holds 1 study of controllers (h)" in err
    code, out, err = run(["results", "--db", db, "--study", "h", "--json"], capsys)
    assert code == 0 and json.loads(out)["studies"][0]["study"] == "h"


def test_a_grid_over_the_limit_is_refused_before_anything_runs(tmp_path):
    from auvtune.errors import GridTooLargeError

    with pytest.raises(GridTooLargeError) as ei:
        explain(default_vehicle(), PARAMS, grid=_grid(SMALL), db=tmp_path / "x.db", max_sets=10)
    msg = str(ei.value)
    assert msg.startswith("assumptions: 16 sets") and "expected at most 10" in msg
    assert "\n" not in msg and not (tmp_path / "x.db").exists()


def test_the_pre_flight_states_size_time_and_database(tmp_path):
    from auvtune.store import SQLiteStore

    plan = explain_plan(_grid(SMALL, levels=1), default_vehicle(), calibrate=True)
    assert plan["size"] == 16 and plan["refine_levels"] == 1
    # at most the best value and two midpoints on m and each eta (the axes of two values)
    assert plan["refine_sets"] == 3**3
    assert plan["seconds"] > 0
    # many sets from few simulations: epsilon is applied to the recorded runs
    many = _grid({**SMALL, "epsilon": [round(0.001 * k, 3) for k in range(60)]})
    plan = explain_plan(many, default_vehicle())
    assert (
        plan["size"] == 16 * 60
        and plan["simulations"] == explain_plan(_grid(SMALL))["simulations"]
    )
    SQLiteStore(tmp_path / "empty.db").close()
    db = tmp_path / "explain.db"
    explain(default_vehicle(), PARAMS, grid=many, db=db)
    grown = db.stat().st_size - (tmp_path / "empty.db").stat().st_size
    assert 0.5 < grown / plan["database_bytes"] < 2.0


@pytest.mark.parametrize(
    "kw, field",
    [({"chunk_size": 0}, "--chunk-size"), ({"name": " "}, "--study"), ({"top": -1}, "top")],
)
def test_bad_options_of_a_search_are_one_line(tmp_path, kw, field):
    with pytest.raises(ValidationError) as ei:
        explain(default_vehicle(), PARAMS, grid=_grid(SMALL), db=tmp_path / "x.db", **kw)
    assert str(ei.value).startswith(f"{field} = ") and "\n" not in str(ei.value)
    assert not (tmp_path / "x.db").exists()


def test_an_explain_db_of_an_earlier_layout_is_refused_untouched(tmp_path):
    """An earlier auvtune kept its sets in a table of its own (rank, distance, one column per
    assumption): one line says what to do, and the file is left as it was."""
    import sqlite3

    db = tmp_path / "explain.db"
    with sqlite3.connect(db) as con:
        con.execute(
            "CREATE TABLE assumption_sets (rank INTEGER PRIMARY KEY, distance REAL, m REAL)"
        )
        con.execute("INSERT INTO assumption_sets VALUES (1, 9.47, 7.5)")
    con.close()
    before = db.read_bytes()
    with pytest.raises(ValidationError) as ei:
        explain(default_vehicle(), PARAMS, grid=_grid(SMALL), db=db)
    msg = str(ei.value)
    assert (
        msg.startswith(f"explain.db = {str(db)!r}: expected a search database")
        and "remove it" in msg
    )
    assert "\n" not in msg and db.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["explain.db"]


def test_reproduce_refuses_such_a_file_before_anything_runs(tmp_path, capsys):
    import sqlite3

    from cli_helpers import run

    with sqlite3.connect(tmp_path / "explain.db") as con:
        con.execute("CREATE TABLE assumption_sets (rank INTEGER PRIMARY KEY, distance REAL)")
    con.close()
    code, out, err = run(["reproduce", "--quick", "--explain", "--out", tmp_path], capsys)
    assert code == 2 and err.startswith("error: explain.db = ") and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["explain.db"]  # nothing run
