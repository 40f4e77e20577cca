"""Running studies end to end."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import reference_model as rm
from search_helpers import assert_same_trials, interrupt_at

from auvtune import search
from auvtune.control import design_pi, design_smc
from auvtune.errors import StudyMismatchError
from auvtune.search import MemoryStore, SQLiteStore


def _rows(study):
    return [(t.level, t.index, t.params, t.status, t.sae) for t in study.trials()]


# ----------------------------------------------------------------- combinations vs product
def test_combinations_ranking_equals_the_same_sets_pulled_out_of_a_product_run():
    """The sets of a `combinations` run, pulled out of an independent `product` run
    (tuples in grid order), rank identically with the same errors."""
    kw = dict(accuracy=2, range=(0, -20))
    comb = search.run_study(search.default_config("heading", **kw), MemoryStore())
    prod = search.run_study(
        search.default_config("heading", enumerate="product", **kw), MemoryStore()
    )
    assert comb.counts()["candidates"] == math.comb(10, 2) == 45
    assert prod.counts()["candidates"] == 3 * 10 * 10  # the zero in any of three places
    ranked_c = [(t.params, t.error) for t in comb.top(1000)]
    pulled = [
        (t.params, t.error) for t in prod.top(1000) if t.params[0] > t.params[1] > t.params[2]
    ]  # grid order 0, -2, ..., -20
    assert len(ranked_c) == len(pulled) == 45
    assert [p for p, _ in ranked_c] == [p for p, _ in pulled]
    np.testing.assert_allclose(
        [e for _, e in ranked_c], [e for _, e in pulled], rtol=1e-12, atol=0
    )


# -------------------------------------------------------------------- refinement (point 5)
def _complete_best(sub, **kw):
    """An independent complete run of the fine grid (a separate study)."""
    return search.run_study(search.default_config(sub, **kw), MemoryStore()).best()


@pytest.mark.parametrize(
    "sub,rng,fine,coarse", [("heading", (0, -10), 0.25, 1.0), ("diving", (0, -10), 0.5, 2.0)]
)
def test_refinement_meets_point_5_on_a_case_small_enough_to_enumerate(sub, rng, fine, coarse):
    """Default refinement settings: at least as good as the complete coarse grid, and
    the complete fine grid's optimum found (checked by the tool's own verification
    level and by an independent complete run)."""
    cfg = search.default_config(sub, accuracy=fine, range=rng, refine=coarse, verify=True)
    study = search.run_study(cfg, MemoryStore())
    ref = study.refinement()
    kinds = [lv.kind for lv in study.levels]
    assert (
        kinds[0] == "grid"
        and kinds[-1] == "exhaustive"
        and set(kinds[1:-1]) <= {"refine", "recentre"}
    )
    coarse_best = _complete_best(sub, accuracy=coarse, range=rng, refine=None)
    assert ref["coarse_best_error"] == pytest.approx(coarse_best.error, rel=1e-12)
    assert ref["refined_best_error"] <= coarse_best.error
    full = _complete_best(sub, accuracy=fine, range=rng, refine=None)
    assert ref["exhaustive_best_error"] == pytest.approx(full.error, rel=1e-12)
    assert ref["found_exhaustive_optimum"] and ref["gap"] == 0
    assert ref["refined_best_params"] == list(full.params)
    searched = sum(lv.count for lv in study.levels if lv.kind != "exhaustive")
    assert searched < study.levels[-1].count  # fewer candidates than the complete fine grid


def test_refinement_that_misses_says_how_far_and_recentring_recovers():
    """Windows of a quarter step around one cell (settings chosen to be too narrow):
    without re-centring the heading optimum is missed and the reported gap is the
    true one; with re-centring the same settings find it."""
    kw = dict(accuracy=0.5, range=(0, -40))
    full = _complete_best("heading", **kw)
    narrow = search.RefineSpec(coarse=2.0, keep=1, halfwidth=0.25, moves=0, verify=True)
    miss = search.run_study(
        search.default_config("heading", refine=narrow, **kw), MemoryStore()
    ).refinement()
    assert not miss["found_exhaustive_optimum"]
    assert miss["gap"] > 0
    assert miss["gap"] == pytest.approx(miss["refined_best_error"] - full.error, rel=1e-9)
    assert (
        miss["refined_best_error"] <= miss["coarse_best_error"]
    )  # still no worse than the coarse grid
    moving = dataclasses.replace(narrow, moves=3)
    study = search.run_study(search.default_config("heading", refine=moving, **kw), MemoryStore())
    hit = study.refinement()
    assert "recentre" in [lv.kind for lv in study.levels]
    assert hit["found_exhaustive_optimum"] and hit["gap"] == 0
    assert hit["refined_best_params"] == list(full.params)


@pytest.mark.slow
def test_diving_default_refinement_path_completes_down_to_table2_accuracy():
    """Table 2's diving grid by the default refinement path (a 3 s schedule keeps the
    test short; the grid, constraint and levels are the default's)."""
    cfg = search.default_config("diving", duration=3.0)
    plan = search.make_plan(cfg, calibrate=False)
    study = search.run_study(cfg, MemoryStore(), plan=plan)
    levels = study.levels
    steps = sorted({lv.accuracy for lv in levels}, reverse=True)
    assert steps == [1.0, 0.1, 0.01, 0.001, 0.0001, 0.00001]
    assert [lv.kind for lv in levels if lv.kind != "recentre"] == ["grid"] + ["refine"] * 5
    bound = {p.accuracy: p.window for p in plan.levels if p.kind == "refine"}
    assert all(lv.count <= bound[lv.accuracy] for lv in levels if lv.kind != "grid")
    # the best so far never gets worse from one step to the next
    bests = [min(study.best(lv.level).error for lv in levels if lv.accuracy >= a) for a in steps]
    assert all(b1 <= b0 for b0, b1 in zip(bests, bests[1:]))
    best = study.best()
    assert best.error == pytest.approx(bests[-1])
    assert best.error <= bests[0]
    p = np.array(best.params)
    assert np.all(np.abs(p * 1e5 - np.round(p * 1e5)) < 1e-6)  # on the 0.00001 grid
    assert (p == 0).sum() == 1
    c = study.counts()
    assert c["complete"] and c["candidates"] == sum(lv.count for lv in levels)


# ------------------------------------------------------------- independent re-simulation
@pytest.mark.parametrize(
    "sub,kw",
    [
        ("heading", dict(accuracy=5, duration=10.0)),  # raw schedule, integral
        ("surge", dict(accuracy=5, range=(0, 40), duration=10.0)),  # smoothed schedule, bare sum
    ],
)
def test_best_candidate_resimulated_by_the_solve_ivp_reference_gives_the_stored_error(
    sub, kw, vehicle, accuracy
):
    study = search.run_study(search.default_config(sub, **kw), MemoryStore())
    best = study.best()
    cfg = study.config
    r = rm.table2_schedule(sub, dt=cfg.settings.dt, duration=10.0)
    if sub == "surge":
        d = design_pi(vehicle, best.params[0], best.params[1])
        out = rm.simulate(
            vehicle,
            sub,
            r,
            cfg.settings.dt,
            kp=float(d.proportional_gain[0]),
            ki=float(d.integral_gain[0]),
            smooth=True,
            omega_o=cfg.reference.omega_o,
        )
    else:
        d = design_smc(vehicle, sub, [best.params])
        out = rm.simulate(
            vehicle, sub, r, cfg.settings.dt, k=d.k[0], h=d.h[0], eta=cfg.eta, phi=cfg.phi
        )
    sae = rm.sum_abs_error(out["desired"], out["actual"])
    accuracy(
        f"search {sub}: best candidate's stored sae vs solve_ivp reference",
        abs(best.sae - sae) / sae,
        2e-4,
    )
    accuracy(
        f"search {sub}: stored iae = sae dt",
        abs(best.iae - sae * cfg.settings.dt) / (sae * cfg.settings.dt),
        2e-4,
    )


# ---------------------------------------------------------------- store / resume behaviour
def test_sqlite_and_memory_backends_give_the_same_study(tmp_path):
    cfg = search.default_config("heading", accuracy=4)
    a = search.run_study(cfg, SQLiteStore(tmp_path / "a.db"), chunk_size=7)
    b = search.run_study(cfg, MemoryStore(), chunk_size=50)
    assert_same_trials(a, b)


def test_interrupted_run_resumes_without_losing_or_repeating_a_candidate(tmp_path):
    cfg = search.default_config("heading", accuracy=2)
    db = tmp_path / "r.db"
    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, db, chunk_size=20, progress=interrupt_at(3))
    part = search.load_study(db)
    assert part.counts()["candidates"] == 60 and not part.counts()["complete"]
    again = search.run_study(cfg, db, chunk_size=999)  # a stored level keeps its chunks
    assert again.stats["resumed_from"] == 60 and again.stats["evaluated"] == 190 - 60
    full = search.run_study(cfg, MemoryStore(), chunk_size=20)
    assert _rows(again) == _rows(full)
    assert again.counts()["complete"]
    idx = [t.index for t in again.trials()]
    assert len(idx) == len(set(idx)) == 190


def test_same_name_with_another_configuration_is_refused(tmp_path):
    db = tmp_path / "m.db"
    search.run_study(search.default_config("heading", accuracy=10), db, name="h")
    with pytest.raises(StudyMismatchError, match=r"grid.accuracy = 8.0 requested but 10.0 stored"):
        search.run_study(search.default_config("heading", accuracy=8), db, name="h")
    with pytest.raises(StudyMismatchError):
        search.check_study_name(search.default_config("heading", accuracy=8), db, "h")


def test_constraint_none_records_refusals_with_their_reason():
    cfg = search.default_config("heading", accuracy=10, constraint="none")
    study = search.run_study(cfg, MemoryStore())
    c = study.counts()
    assert c["candidates"] == math.comb(5, 3) == 10 and c["excluded"] == 0
    failed = [t for t in study.trials() if t.status == "design-failed"]
    assert len(failed) == 10 - math.comb(4, 2)  # every set without the zero
    assert all("no zero eigenvalue" in t.reason for t in failed)
    assert all(t.sae is None for t in failed)
    assert c["failed"] == len(failed)


def test_searched_extras_are_recorded_per_candidate():
    cfg = search.default_config("heading", accuracy=20, search={"eta": (0.5, 2.0, 1.5)})
    study = search.run_study(cfg, MemoryStore())
    rows = list(study.trials())
    assert len(rows) == 1 * 2  # {0, -20, -40} x eta in {0.5, 2}
    assert sorted(t.extras["eta"] for t in rows) == [0.5, 2.0]
    assert rows[0].error != rows[1].error


def test_parameter_formats_of_the_cli_and_the_report():
    """Table 2's form (every decimal, -0 on a negative range) and the report's short form
    (six significant digits, -0 where the value is -0.0)."""
    diving = [-10.0, -0.0, -0.00001, -1.0]
    assert search.format_params(("a", "b"), [0.0, -0.00001], True) == "[a, b] = [-0, -0.00001]"
    assert search.format_params(("a", "b"), [0.0, 12.3456789], False) == "[a, b] = [0, 12.3456789]"
    assert search.format_values(diving, negative=None, short=True) == "[-10, -0, -1e-05, -1]"
    assert search.format_values([0.0, 12.3456789], None, True) == "[0, 12.3457]"
    assert search.format_value(None) == search.format_value(float("nan")) == "nan"


def test_table2_heading_default_reproduces_the_known_optimum(tmp_path):
    """Heading, Table 2's grid on the raw schedule (C(40, 2) = 780 sets): the paper's
    parameters [-0, -39, -40], at iae 2.050 (paper: 2.98), flagged on the edge."""
    study = search.run_study(search.default_config("heading"), tmp_path / "t2.db")
    best = study.best()
    assert best.label(study.negative) == "[h_h1, h_h2, h_h3] = [-0, -39, -40]"
    assert best.iae == pytest.approx(2.050, abs=5e-4)
    assert study.edges(best) == ["h_h3 = -40 (range 0..-40)"]
    s = study.summary()
    assert s["candidates"] == 780 and s["excluded"] == 9880 and s["table2"]["error"] == 2.98


def test_recentring_with_a_searched_extra_never_evaluates_a_candidate_twice():
    """A refinement whose grid also searches eta: the re-centred levels skip what the levels
    of their accuracy already evaluated, judged on the parameters and eta together."""
    cfg = search.default_config(
        "heading",
        accuracy=0.5,
        range=(0, -40),
        search={"eta": (0.5, 1.5, 0.5)},
        refine=search.RefineSpec(coarse=2.0, keep=1, halfwidth=0.25, moves=3),
    )
    study = search.run_study(cfg, MemoryStore())
    assert "recentre" in [lv.kind for lv in study.levels]
    seen: dict = {}
    for t in study.trials():
        acc = study.levels[t.level].accuracy
        key = (acc, t.params, t.extras["eta"])
        assert key not in seen, (key, seen.get(key), t.level)
        seen[key] = t.level


def test_a_study_that_differs_only_in_its_ranking_takes_the_same_runs_figures():
    """Table 2 reads the error as a sum and as an integral: the same candidates simulated
    the same way. The second study takes the first's trial columns (no time designing or
    simulating) and stores exactly what simulating them would give; a study whose runs
    differ (another eta) simulates its own."""
    from auvtune.search import evaluate

    kw = dict(accuracy=2, range=(0, -20), refine=None)
    evaluate.forget_same_runs()
    first = search.run_study(search.default_config("heading", error="sum", **kw), MemoryStore())
    second = search.run_study(
        search.default_config("heading", error="integral", **kw), MemoryStore()
    )
    assert first.stats["simulate_s"] > 0 and second.stats["simulate_s"] == 0.0
    evaluate.forget_same_runs()  # the same study simulated afresh
    fresh = search.run_study(
        search.default_config("heading", error="integral", **kw), MemoryStore()
    )
    assert fresh.stats["simulate_s"] > 0
    rows = [t.as_dict() for t in second.trials()]
    assert rows == [t.as_dict() for t in fresh.trials()] and len(rows) == 45
    assert [t.sae for t in first.trials()] == [t.sae for t in second.trials()]
    other = search.run_study(
        search.default_config("heading", error="integral", eta=0.5, **kw), MemoryStore()
    )
    assert other.stats["simulate_s"] > 0
    assert [t.sae for t in other.trials()] != [t.sae for t in second.trials()]
