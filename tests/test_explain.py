"""The search of the paper's open assumptions (``reproduce --explain``).

The exam: Table 3 cells and Table 2 errors that auvtune itself computed under a known
assumption set are given as the "paper"; the search over a grid that holds that set among
others must rank it first, at distance 0, and every other set further away.
"""

from __future__ import annotations

import itertools

import pytest

from auvtune.errors import ValidationError
from auvtune.report.explain import NAMES, explain, explain_plan, load_grid
from auvtune.report.paper import paper_values
from auvtune.vehicle import default_vehicle

PARAMS = {"surge": [2.0, 40.0], "heading": [0.0, -39.0, -40.0], "diving": [0.0, -1.5, -1.6, -10.0]}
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


def _grid(values: dict) -> dict:
    return {"assumptions": values, "defaults": {k: v[0] for k, v in values.items()}}


def test_the_search_recovers_a_known_assumption_set():
    v = default_vehicle()
    one = explain(v, PARAMS, grid=_grid({k: [x] for k, x in KNOWN.items()}))
    made = one["top"][0]
    target = {
        "table3": made["cells"],
        "table2": {s: {"error": made["table2"][s]["error"]} for s in made["table2"]},
    }
    grid = {
        "m": [7.5, 10.0],
        "eta": [1.0, 2.0],
        "phi": [1.0],
        "duration": [5.0, 10.0],
        "amplitude": [1.0],
        "desired": ["paper", "feasible"],
        "epsilon": [0.0, 0.01],
        "model": ["subsystem"],
        "method": ["rk4", "euler"],
    }
    res = explain(v, PARAMS, target=target, grid=_grid(grid))
    assert res["size"] == 2 * 2 * 2 * 1 * 2 * 1 * 2 * 2 * 1 * 2
    assert explain_plan(_grid(grid)) == {"size": res["size"], "simulations": res["simulations"]}
    best = res["top"][0]
    want = {**KNOWN, "eta_heading": 2.0, "eta_diving": 2.0}
    want.pop("eta")
    assert best["assumptions"] == {n: want[n] for n in NAMES}
    assert best["distance"] == pytest.approx(0.0, abs=1e-9)
    assert res["top"][1]["distance"] > 1e-3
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
    values, defaults = load_grid()
    assert defaults["m"] == 10.0 and defaults["epsilon"] == 0.01
    size = 1
    for k, v in values.items():
        size *= len(v) ** (2 if k == "eta" else 1)
    assert size == len(list(itertools.product(*values.values()))) * len(values["eta"])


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
            "SELECT rank, distance, desired, m FROM assumption_sets ORDER BY rank"
        ).fetchall()
    assert [r[0] for r in rows] == [1, 2]
    assert rows[0][1] == pytest.approx(ex["top"][0]["distance"])
    assert rows[0][2] == ex["top"][0]["assumptions"]["desired"] and rows[0][3] == 7.5


def test_the_search_runs_on_a_decoupled_vehicle_and_leaves_out_the_rows_it_cannot_take():
    """On the BlueROV2 the heading design places two eigenvalues: Table 2's heading optimum
    (three) is not scored, the surge row is, and the count of terms says so."""
    from auvtune.vehicle import packaged_vehicle

    v = packaged_vehicle("bluerov2")
    params = {"surge": [2.0, 40.0], "heading": [0.0, -4.0], "diving": [0.0, -2.0]}
    values = {k: [x] for k, x in KNOWN.items()}
    res = explain(v, params, grid=_grid(values))
    assert res["table2_rows"] == ["surge"] and res["terms"] == 25
    assert explain_plan(_grid(values), v)["simulations"] == res["simulations"]
    assert set(res["top"][0]["table2"]) == {"surge"}
