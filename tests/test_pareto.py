"""Pareto front of error against thrust effort, checked by brute enumeration."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune import __version__, search
from auvtune.errors import ValidationError
from auvtune.scenarios import pareto_front
from auvtune.store import TRIAL_COLUMNS, LevelInfo, MemoryStore, new_owner


def brute_front(e, f):
    """Definition, O(n^2): i is on the front unless some j is <= in both and < in one."""
    out = []
    for i in range(len(e)):
        if not (np.isfinite(e[i]) and np.isfinite(f[i])):
            continue
        dominated = any(
            np.isfinite(e[j])
            and np.isfinite(f[j])
            and e[j] <= e[i]
            and f[j] <= f[i]
            and (e[j] < e[i] or f[j] < f[i])
            for j in range(len(e))
        )
        if not dominated:
            out.append(i)
    return sorted(out)


def test_small_hand_example():
    e = np.array([1.0, 2.0, 3.0, 2.0, 1.0, 4.0, np.inf])
    f = np.array([5.0, 3.0, 1.0, 3.0, 6.0, 0.5, 0.0])
    # 0 (1, 5) beats 4 (1, 6); 1 and 3 are equal (both kept); 6 is not finite
    assert sorted(pareto_front(e, f).tolist()) == [0, 1, 2, 3, 5]
    assert pareto_front(e, f).tolist() == [0, 1, 3, 2, 5]  # ascending error


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6)), min_size=0, max_size=40))
def test_front_matches_brute_force_with_many_ties(points):
    e = np.array([p[0] for p in points], float)
    f = np.array([p[1] for p in points], float)
    assert sorted(pareto_front(e, f).tolist()) == brute_front(e, f)


def test_study_front_on_a_small_grid_matches_enumeration():
    """A real (small) heading sweep: the stored front is the brute enumeration of its trials."""
    cfg = search.default_config("heading", accuracy=5, range=(0, -40))
    study = search.run_study(cfg, search.MemoryStore(), progress=None, calibrate=False)
    trials = [t for t in study.trials() if t.status == "ok"]
    assert len(trials) == 28  # C(8, 2) sets with the zero, all valid designs
    for effort, attr in (("int_sq", "thrust_int_sq"), ("tv", "thrust_tv")):
        e = np.array([t.error for t in trials])
        f = np.array([getattr(t, attr) for t in trials])
        expect = {trials[i].params for i in brute_front(e, f)}
        front = study.pareto(effort)
        assert {t.params for t in front} == expect
        assert [t.error for t in front] == sorted(t.error for t in front)
        # the front's ends: the least error, and the least effort
        assert front[0].error == min(e)
        assert getattr(front[-1], attr) == min(f)
    # every candidate off the front is dominated by one on it
    front = study.pareto("int_sq")
    for t in trials:
        if t.params in {x.params for x in front}:
            continue
        assert any(x.error <= t.error and x.thrust_int_sq <= t.thrust_int_sq for x in front)


def test_study_front_streams_pages():
    """More trials than one page of Study.pareto: the merged front equals the brute-force one."""
    cfg = search.default_config("surge")
    store = MemoryStore()
    info = store.open_study("synthetic", cfg.to_dict(), cfg.identity(), __version__)
    n = 12000
    store.ensure_level(info.id, LevelInfo(0, "grid", 1.0, n, 0, 3000, {}))
    rng = np.random.default_rng(3)
    e = rng.integers(0, 60, n).astype(float)
    f = rng.integers(0, 60, n).astype(float)
    owner = new_owner()
    while True:
        ch = store.claim(info.id, 0, owner)
        if not ch:
            break
        sl = slice(ch[0].lo, ch[0].hi)
        m = ch[0].hi - ch[0].lo
        cols = {c: np.full(m, np.nan) for c in TRIAL_COLUMNS}
        cols.update(
            p1=np.arange(ch[0].lo, ch[0].hi, dtype=float),
            p2=np.zeros(m),
            sae=e[sl],
            thrust_int_sq=f[sl],
            status=np.zeros(m, np.int8),
            reason=[None] * m,
        )
        assert store.write_chunk(info.id, ch[0], owner, np.arange(ch[0].lo, ch[0].hi), cols)
    study = search.Study(store, info)
    got = sorted(int(t.params[0]) for t in study.pareto("int_sq"))
    assert got == brute_front_fast(e, f)
    assert len(got) >= 2


def brute_front_fast(e, f):
    # vectorised definition (still O(n^2) comparisons, independent of the sweep)
    le = (e[None, :] <= e[:, None]) & (f[None, :] <= f[:, None])
    lt = (e[None, :] < e[:, None]) | (f[None, :] < f[:, None])
    return np.flatnonzero(~np.any(le & lt, axis=1)).tolist()


def test_bad_shapes_are_refused():
    with pytest.raises(ValidationError, match="expected two equal 1-D arrays"):
        pareto_front([1, 2], [1])


@pytest.mark.slow
def test_brute_front_agrees_with_itertools_on_exhaustive_tiny_sets():
    # every assignment of 4 points on a 3x3 grid
    for pts in itertools.product(range(3), repeat=8):
        e = np.array(pts[:4], float)
        f = np.array(pts[4:], float)
        assert sorted(pareto_front(e, f).tolist()) == brute_front(e, f)


@pytest.mark.parametrize("effort, attr", [("int_sq", "thrust_int_sq"), ("tv", "thrust_tv")])
def test_weighted_best_is_the_argmin_over_every_trial(effort, attr):
    """error + lambda x effort: the candidate the front gives for each lambda minimises the
    objective over every stored trial (enumerated here), and lambda = 0 is the study's best."""
    cfg = search.default_config("heading", accuracy=5, range=(0, -40))
    study = search.run_study(cfg, search.MemoryStore(), progress=None, calibrate=False)
    trials = [t for t in study.trials() if t.status == "ok"]
    e = np.array([t.error for t in trials])
    f = np.array([getattr(t, attr) for t in trials])
    scale = e.min() / f[np.argmin(e)]
    weights = [0.0] + [scale * x for x in (0.01, 0.1, 1.0, 10.0, 100.0)]
    got = study.weighted(weights, effort)
    assert got[0]["trial"].params == study.best().params
    chosen = set()
    for w, row in zip(weights, got):
        obj = e + w * f
        assert row["objective"] == pytest.approx(obj.min(), rel=1e-12)
        assert row["trial"].params in {trials[i].params for i in np.flatnonzero(obj == obj.min())}
        chosen.add(row["trial"].params)
    assert len(chosen) > 1  # the effort term changes the choice on this grid
    with pytest.raises(ValidationError):
        study.weighted([-1.0])


def test_weighted_refuses_a_non_number_in_one_line():
    cfg = search.default_config("heading", accuracy=20, range=(0, -40))
    study = search.run_study(cfg, search.MemoryStore(), progress=None, calibrate=False)
    with pytest.raises(ValidationError) as ei:
        study.weighted(["lots"])
    assert str(ei.value).startswith("weights = ") and "\n" not in str(ei.value)
