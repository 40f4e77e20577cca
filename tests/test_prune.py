"""Exact pruning (``objective.prune``, ``tune --prune K``).

A candidate stops once its running error, a sum over samples that only grows,
passes the K-th best finished error of its level. The best K must then be
those of the full run, candidate for candidate and to the last bit; the pruned
candidates are stored with lower bounds of their error and the sample at which
they stopped.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import auvtune as at
from auvtune import search
from auvtune.control import Status
from auvtune.errors import ValidationError
from auvtune.scenarios import RobustSpec, ScenarioSet, Uncertainty, load_scenarios
from auvtune.thrusters import default_model

V = at.default_vehicle()
K = 5


def _run(cfg, prune, chunk_size):
    return search.run_study(
        cfg.replace(prune=prune), search.MemoryStore(), chunk_size=chunk_size, calibrate=False
    )


def _top(study, k):
    return [(t.level, t.index, t.params, t.extras, t.error) for t in study.top(k)]


def check_exact(cfg, k=K, chunk_size=16, expect_pruned=True):
    """Full run and pruned run of ``cfg``: the same best ``k``, pruned candidates present
    (``expect_pruned``), their stored error a lower bound of the full run's and above the
    final k-th best."""
    full = _run(cfg, None, chunk_size)
    pruned = _run(cfg, k, chunk_size)
    assert _top(pruned, k) == _top(full, k)
    by_key = {(t.level, t.index): t for t in full.trials()}
    cut = [t for t in pruned.trials() if t.status == "pruned"]
    assert cut or not expect_pruned, "nothing was pruned: the test shows nothing"
    kth = _top(full, k)[-1][-1]
    for t in cut:
        f = by_key[(t.level, t.index)]
        # pruned before it could diverge, or a lower bound of its full figure
        assert f.status == "diverged" or (f.status == "ok" and t.error <= f.error)
        assert t.error > kth  # it was provably out of the best k
        assert t.reason.startswith("pruned at t = ") and "lower bounds" in t.reason
        assert t.responsiveness is None  # figures that need the whole run are not kept
    assert pruned.counts()["pruned"] == len(cut)
    assert pruned.counts()["candidates"] == full.counts()["candidates"]
    return full, pruned


@pytest.mark.parametrize(
    "sub,over",
    [
        ("surge", dict(accuracy=4.0, range=(0, 40))),
        ("heading", dict(accuracy=2.0, range=(0, -40))),
        ("heading", dict(accuracy=2.0, range=(0, -40), error="integral", smooth=True)),
        ("diving", dict(accuracy=1.0, range=(0, -10), refine=None)),
    ],
)
def test_pruned_grid_keeps_the_full_runs_best(sub, over):
    check_exact(search.default_config(sub, **over))


def test_a_pruned_rows_reason_gives_the_sample_its_bound_was_summed_to():
    """The stored lower bound of a pruned candidate is its running sum |e| over the samples
    its reason names (checked against the full run's trajectory), and that sample is where
    the sum first passed the bound."""
    cfg = search.default_config("heading", accuracy=2.0, range=(0, -40), refine=None)
    pruned = _run(cfg, K, 16)
    ref = at.reference.schedule("heading")
    per = ref.dt if cfg.error == "integral" else 1.0  # the bound is in the study's error
    rows = [t for t in pruned.trials() if t.status == "pruned"]
    assert len(rows) >= 5
    seen = set()
    for t in rows[:: max(1, len(rows) // 6)]:
        m = re.match(r"pruned at t = (\S+) s \(sample (\d+) of (\d+)\)", t.reason)
        assert m, t.reason
        at_t, sample, samples = float(m[1]), int(m[2]), int(m[3])
        assert samples == len(ref.value) and at_t == pytest.approx((sample - 1) * ref.dt, abs=5e-3)
        tr = at.simulate_smc(V, at.design_smc(V, "heading", [t.params]), ref, record=1)
        running = np.cumsum(np.abs(ref.value - tr.trajectory(0)["psi"]))
        assert t.sae == pytest.approx(running[sample - 1], rel=1e-12)
        bound = float(t.reason.split("the bound ")[1].split(";")[0]) / per  # 6 digits
        assert running[sample - 2] <= bound * (1 + 1e-5) and bound < running[sample - 1] * (
            1 + 1e-5
        )
        seen.add(sample)
    assert len(seen) > 1  # candidates stopping at different samples, each with its own text


def test_pruned_refinement_keeps_the_levels_and_the_best():
    """With refinement each level is re-centred on its best ``keep``: pruning (K >= keep)
    leaves every level's candidates, and so the whole schedule, as in the full run."""
    cfg = search.default_config(
        "diving", accuracy=0.25, range=(0, -10), refine=1.0, keep=3, moves=1
    )
    full, pruned = check_exact(cfg, k=3, chunk_size=32)
    assert [(lv.level, lv.kind, lv.count) for lv in pruned.levels] == [
        (lv.level, lv.kind, lv.count) for lv in full.levels
    ]
    assert len(full.levels) >= 2


def _small_set():
    s = load_scenarios()
    return ScenarioSet(
        "small", "", Uncertainty(samples=2, percent=20.0, seed=6), s.disturbances, s.noise
    )


@pytest.mark.parametrize("statistic", ["mean", "worst"])
def test_pruned_robust_study_keeps_the_best(statistic):
    """Worst case: a candidate is out once one scenario's running error passes the bound.
    Mean: once one passes S times it (the others are >= 0): exact, and so weak that on this
    grid nothing is pruned; the best k are checked all the same."""
    cfg = search.default_config(
        "heading",
        accuracy=4.0,
        range=(0, -40),
        vehicle=V.with_thrusters(default_model()),
        robust=RobustSpec(_small_set(), statistic=statistic),
    )
    worst = statistic == "worst"
    full, pruned = check_exact(cfg, k=3, chunk_size=8, expect_pruned=worst)
    if worst:
        assert all(
            "scenarios passed it (first:" in t.reason
            for t in pruned.trials()
            if t.status == "pruned"
        )


def test_prune_is_refused_where_it_would_not_be_exact():
    rob = RobustSpec(_small_set(), statistic="percentile")
    with pytest.raises(ValidationError, match=r"--prune = 3: .*percentile"):
        search.default_config("heading", accuracy=8.0, robust=rob, prune=3)
    with pytest.raises(ValidationError, match=r"--prune = 2: expected >= refine.keep"):
        search.default_config("diving", refine=1.0, keep=3, prune=2)
    with pytest.raises(ValidationError, match=r"--prune = 0"):
        search.default_config("heading", prune=0)
    with pytest.raises(ValidationError, match=r"--prune = 1e\+23"):  # found by the fuzzer
        search.default_config("heading", prune=1e23)
    # off by default, and absent from the identity then: stored studies keep theirs
    cfg = search.default_config("heading")
    assert cfg.prune is None and "prune" not in cfg.to_dict()["objective"]
    assert cfg.replace(prune=10).identity() != cfg.identity()


def test_engine_prune_stops_a_candidate_with_its_running_sum():
    """simulate_smc(prune=b): a candidate whose running sum |e| passes b stops, PRUNED, with
    that partial sum and the samples it ran; the others are bit for bit the unpruned run."""
    d = at.design_smc(V, "heading", [[0, -39, -40], [0, -1, -2], [0, -3, -30]])
    ref = at.reference.schedule("heading")
    full = at.simulate_smc(V, d, ref)
    b = float(np.median(full.sae))
    cut = at.simulate_smc(V, d, ref, prune=b)
    for i in range(3):
        if full.sae[i] > b * (1 + 1e-9):
            assert cut.status[i] == Status.PRUNED
            assert cut.steps_run[i] < full.steps_run[i]
            part = cut.acc[i, 0, 0]
            assert b < part <= full.sae[i]
            assert np.isinf(cut.sae[i])  # never read as a complete figure
        else:
            assert cut.status[i] == Status.OK and cut.sae[i] == full.sae[i]
    with pytest.raises(ValidationError, match="prune"):
        at.simulate_smc(V, d, ref, prune=-1.0)
