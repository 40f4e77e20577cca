"""The engine's threads: a kernel's blocks are dealt to threads (kernels.run_blocks), and the
figures must not depend on how many there are, nor on which thread ran which block.

The batches are large enough to be dealt (engine.SERIAL_BELOW) and hold candidates that
diverge part-way, so statuses change while other threads still run: the blocks are found
once, before any thread starts (finding them per thread would deal some candidates twice
and others never).
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

import auvtune as at
from auvtune import engine
from auvtune import reference as R
from auvtune.control import Status


def _surge_batch(v):
    kp, ki = np.meshgrid(np.arange(0.0, 41.0, 2.0), np.arange(0.0, 41.0, 2.0))
    d = at.design_pi(v, kp.ravel(), ki.ravel())
    return lambda: at.simulate_surge(v, d, R.schedule("surge"))


def _smc_batch(v, sub, n):
    rng = np.random.default_rng(3)
    lo = {"heading": 40.0, "diving": 10.0}[sub]
    k = {"heading": 2, "diving": 3}[sub]
    eig = -np.sort(rng.uniform(0.05, lo, (n, k)), axis=1)[:, ::-1]
    d = at.design_smc(v, sub, np.c_[np.zeros(n), eig])
    return lambda: at.simulate_smc(v, d, R.schedule(sub))


def _combined_batch(v, n=300):
    rng = np.random.default_rng(4)
    hh = np.c_[np.zeros(n), -np.sort(rng.uniform(0.5, 40, (n, 2)), axis=1)[:, ::-1]]
    dd = np.c_[np.zeros(n), -np.sort(rng.uniform(0.5, 10, (n, 3)), axis=1)[:, ::-1]]
    design = engine.CombinedDesign(
        at.design_pi(v, rng.uniform(0, 40, n), rng.uniform(0, 40, n)),
        at.design_smc(v, "heading", hh),
        at.design_smc(v, "diving", dd),
    )
    refs = [R.schedule(s) for s in ("surge", "heading", "diving")]
    return lambda: at.simulate_vehicle(v, design, *refs)


def _figures(res):
    """Every figure a batch returns: status, samples run, tracking sums, thrust statistics."""
    return {
        "status": res.status.copy(),
        "steps_run": res.steps_run.copy(),
        "acc": res.acc.copy(),
        "thrust_peak": res.thrust_peak.copy(),
        "thrust_tv": res.thrust_tv.copy(),
        "thrust_sq": res.thrust_sq.copy(),
    }


CASES = {
    "surge": lambda v: _surge_batch(v),
    "heading": lambda v: _smc_batch(v, "heading", 2000),
    "diving": lambda v: _smc_batch(v, "diving", 1000),
    "combined": lambda v: _combined_batch(v),
}


@pytest.mark.parametrize("case", list(CASES))
def test_figures_do_not_depend_on_the_threads(case, monkeypatch):
    v = at.default_vehicle()
    call = CASES[case](v)
    runs = {}
    for threads in (1, 2, 3, 5):
        monkeypatch.setattr(engine.numba, "get_num_threads", lambda t=threads: t)
        runs[threads] = _figures(call())
    one = runs[1]
    if case == "surge":  # the grid holds pairs whose discrete loop diverges part-way
        gone = one["status"] == int(Status.DIVERGED)
        assert 0 < gone.sum() < len(gone) and np.all(one["steps_run"][gone] < 3001)
    for threads, figs in runs.items():
        for name, a in figs.items():
            msg = f"{case} {name}, {threads} threads"
            np.testing.assert_array_equal(a, one[name], err_msg=msg)


def _child(q):
    v = at.default_vehicle()
    q.put(np.asarray(_smc_batch(v, "heading", 2000)().iae, float).tolist())


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="no fork here")
def test_a_forked_child_runs_the_kernels_after_its_parent_did(monkeypatch):
    """A forked child inherits the parent's thread pool objects but not their threads: the
    engine forgets its pools in the child, which then starts its own (else it would wait
    forever on threads that do not exist)."""
    monkeypatch.setattr(engine.numba, "get_num_threads", lambda: 2)
    v = at.default_vehicle()
    here = np.asarray(_smc_batch(v, "heading", 2000)().iae, float)
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    try:
        there = np.asarray(q.get(timeout=120), float)
    finally:
        p.join(timeout=30)
        if p.is_alive():
            p.kill()
    np.testing.assert_array_equal(there, here)


def _blocks_by_the_rule(status, ref_idx, dist_idx, block):
    """The blocking rule candidate by candidate: a block grows while its candidates share a
    reference and environment row, up to ``block``; one that would stay under half a block
    takes the next ``block`` candidates whatever their rows."""
    todo = [i for i, s in enumerate(status) if s == int(Status.OK)]
    starts, p, n = [], 0, len(todo)
    while p < n:
        starts.append(p)
        q = p + 1
        while (
            q < n
            and q - p < block
            and (ref_idx[todo[q]], dist_idx[todo[q]])
            == (
                ref_idx[todo[q - 1]],
                dist_idx[todo[q - 1]],
            )
        ):
            q += 1
        if q - p < block // 2:
            q = min(p + block, n)
        p = q
    starts.append(n)
    return todo, starts


def test_blocks_follow_the_rule_on_every_layout():
    from auvtune import kernels as kn

    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(0, 1500))
        status = rng.choice([0, 0, 0, 1, 2], n).astype(np.int8)
        run = [200, 1, 90, 7][trial % 4]
        ref = np.repeat(rng.integers(0, 4, n // run + 1), run)[:n]
        dist = np.repeat(rng.integers(0, 3, n // 70 + 1), 70)[:n]
        todo, starts = kn._blocks(status, ref, dist)
        want_todo, want_starts = _blocks_by_the_rule(status, ref, dist, kn.BLOCK)
        assert todo.tolist() == want_todo and starts.tolist() == want_starts, trial
        assert np.all(np.diff(starts) <= kn.BLOCK) and np.all(np.diff(starts) > 0)
