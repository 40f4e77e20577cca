"""The engine's threads: a kernel's blocks are dealt to threads (kernels.run_blocks), and the
figures must not depend on how many there are, nor on which thread ran which block.

The batches are large enough to be dealt (engine.SERIAL_BELOW) and hold candidates that
diverge part-way, so statuses change while other threads still run: the blocks are found
once, before any thread starts (finding them per thread would deal some candidates twice
and others never).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import sys
import time

import numpy as np
import pytest
from search_helpers import interrupt_at_instruction

import auvtune as at
from auvtune import engine
from auvtune import kernels as kn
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
    """A forked child inherits the parent's records of kernel threads but not the threads:
    the engine forgets them in the child, which starts its own (its exit would otherwise
    wait on threads that do not exist)."""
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
        size = [kn.BLOCK, kn.SIMD, 3 * kn.SIMD][trial % 3]  # small batches: smaller blocks
        todo, starts = kn._blocks(status, ref, dist, size)
        want_todo, want_starts = _blocks_by_the_rule(status, ref, dist, size)
        assert todo.tolist() == want_todo and starts.tolist() == want_starts, trial
        assert np.all(np.diff(starts) <= size) and np.all(np.diff(starts) > 0)


def test_a_small_batch_is_dealt_to_every_thread(monkeypatch):
    """A batch too small for a full block per thread is cut into smaller blocks (a multiple
    of the SIMD width), so that no thread idles while another runs the whole batch."""
    from auvtune import kernels as kn

    seen = []
    real = kn._blocks

    def spy(*a):
        todo, starts = real(*a)
        seen.append(np.diff(starts))
        return todo, starts

    monkeypatch.setattr(kn, "_blocks", spy)
    monkeypatch.setattr(engine, "SERIAL_BELOW", 0)
    monkeypatch.setattr(engine.numba, "get_num_threads", lambda: 2)
    v = at.default_vehicle()
    d = at.design_smc(v, "heading", np.c_[np.zeros(20), -np.ones(20), -2 * np.ones(20)])
    assert kn.SIMD == 8
    at.simulate_smc(v, d, R.schedule("heading"))
    assert seen[-1].tolist() == [16, 4], seen[-1]  # ceil(20 / 2) up to a multiple of 8


def _one_at_a_time(call, n):
    """Each candidate of a batch run alone (a batch of one) with the same inputs."""
    return [call(np.array([i])) for i in range(n)]


def _take(design, sel):
    """Candidates ``sel`` of a batch design, its arrays sliced (not designed again: a
    design computed for a batch may differ from one computed alone in its last bits)."""
    n = len(design)
    return dataclasses.replace(
        design,
        **{
            f.name: getattr(design, f.name)[sel]
            for f in dataclasses.fields(design)
            if isinstance(getattr(design, f.name), np.ndarray)
            and getattr(design, f.name).shape[:1] == (n,)
        },
    )


def test_an_open_loop_candidate_runs_as_in_a_batch_of_one(monkeypatch):
    """Identification's open loop: candidates with their own start sample, number of
    intervals, initial state and experiment share blocks; the lanes that have run their
    intervals stop while the others go on (and are compacted away). Each candidate's final
    state, records and status are those of the same candidate run alone, bit for bit
    (the batch in three blocks on two threads)."""
    monkeypatch.setattr(engine, "SERIAL_BELOW", 0)
    monkeypatch.setattr(engine.numba, "get_num_threads", lambda: 2)
    v = at.default_vehicle()
    rng = np.random.default_rng(11)
    n, K1 = 150, 401
    tau = rng.normal(0, 15, (3, K1, 6))
    tau[2] *= 40  # an experiment that drives some candidates out of the bound
    x0 = rng.normal(0, 0.2, (n, 12))
    x0[:, 4] *= 0.2
    k0 = rng.integers(0, 200, n)
    steps = np.where(rng.random(n) < 0.7, rng.integers(0, 12, n), rng.integers(100, 200, n))
    ref_idx = rng.integers(0, 3, n)
    s = at.Settings(dt=0.02, bound=50.0)

    def call(sel):
        return at.simulate_open_loop(
            v,
            tau,
            0.02,
            x0=x0[sel],
            k0=k0[sel],
            steps=steps[sel],
            ref_idx=ref_idx[sel],
            settings=s,
            record=len(sel),
        )

    xend, rec, status = call(np.arange(n))
    assert 0 < np.sum(status == int(Status.DIVERGED)) < n // 2
    for i, (xe1, rec1, st1) in enumerate(_one_at_a_time(call, n)):
        np.testing.assert_array_equal(xe1[0], xend[i], err_msg=f"candidate {i}")
        np.testing.assert_array_equal(rec1[0], rec[i], err_msg=f"candidate {i}")
        assert st1[0] == status[i], i


@pytest.mark.parametrize("real", [False, True], ids=["ideal", "realistic"])
def test_a_combined_vehicle_candidate_runs_as_in_a_batch_of_one(real, monkeypatch):
    """The combined vehicle: a batch of two blocks, dealt to two threads, holding candidates
    that diverge part-way (ideal thrusters) or saturate (T200 thrusters, with sensor noise,
    a current and T_loss in two environments, where any difference in the arithmetic would
    grow), gives each candidate the figures and trajectory it has alone."""
    from auvtune.thrusters import default_model

    monkeypatch.setattr(engine, "SERIAL_BELOW", 0)
    monkeypatch.setattr(engine.numba, "get_num_threads", lambda: 2)
    v = at.default_vehicle()
    rng = np.random.default_rng(12)
    n = 70
    hh = np.c_[np.zeros(n), -np.sort(rng.uniform(0.5, 40, (n, 2)), axis=1)[:, ::-1]]
    dd = np.c_[np.zeros(n), -np.sort(rng.uniform(0.5, 10, (n, 3)), axis=1)[:, ::-1]]
    kp, ki = rng.uniform(0, 40, n), rng.uniform(0, 40, n)
    kp[::5] = -30.0  # a surge loop that runs away
    refs = [R.schedule(s) for s in ("surge", "heading", "diving")]
    K1 = refs[0].steps
    settings = at.Settings(bound=1e3)
    pi = at.design_pi(v, kp, ki)
    hd, dv = at.design_smc(v, "heading", hh), at.design_smc(v, "diving", dd)
    env, dist = {}, np.zeros(n, np.int64)
    if real:
        dist = rng.integers(0, 2, n)
        env = dict(
            thrusters=default_model(),
            noise=rng.normal(0, 0.002, (2, K1, 12)),
            current=np.array([[0.2, -0.1, 0.0], [0.0, 0.3, 0.05]])[:, None, :].repeat(K1, 1),
            tloss=rng.normal(0, 0.01, (2, K1, 6)),
        )

    def call(sel):
        design = engine.CombinedDesign(_take(pi, sel), _take(hd, sel), _take(dv, sel))
        e = at.Environment(dist_idx=dist[sel], **env) if real else at.NOMINAL
        return at.simulate_vehicle(
            v, design, *refs, settings=settings, record=len(sel), environment=e
        )

    batch = call(np.arange(n))
    gone = batch.status == int(Status.DIVERGED)
    if real:  # the limits hold the runaway loops, which saturate instead
        assert np.sum(np.any(batch.acc[:, :, 4] > 0, axis=1)) >= n // 5
    else:
        assert 0 < gone.sum() < n and np.all(batch.steps_run[gone] < K1)
    whole = _figures(batch)
    for i, alone in enumerate(_one_at_a_time(call, n)):
        for name, a in _figures(alone).items():
            np.testing.assert_array_equal(a[0], whole[name][i], err_msg=f"{name} {i}")
        np.testing.assert_array_equal(alone.records[0], batch.records[i], err_msg=f"rec {i}")


@pytest.mark.parametrize("sub", ["surge", "heading", "diving"])
def test_a_subsystem_candidate_runs_as_in_a_batch_of_one(sub):
    """A sweep's candidate, some of whose neighbours diverge (the block is narrowed to the
    running lanes), has the figures it has alone: the report's re-simulation of an
    optimum gives the sweep's numbers."""
    v = at.default_vehicle()
    rng = np.random.default_rng(13)
    n = 40
    settings = at.Settings(bound=100.0)
    if sub == "surge":
        kp, ki = rng.uniform(0, 40, n), rng.uniform(0, 40, n)
        kp[::3] = -20.0  # runaway loops
        design = at.design_pi(v, kp, ki)

        def call(sel):
            return at.simulate_surge(v, _take(design, sel), R.schedule(sub), settings=settings)

    else:
        k = {"heading": 2, "diving": 3}[sub]
        eig = -np.sort(rng.uniform(0.05, 10, (n, k)), axis=1)[:, ::-1]
        eig[::3, 0] = 1.5  # an unstable closed loop
        design = at.design_smc(v, sub, np.c_[np.zeros(n), eig])

        def call(sel):
            return at.simulate_smc(v, _take(design, sel), R.schedule(sub), settings=settings)

    batch = _figures(call(np.arange(n)))
    assert 0 < np.sum(batch["status"] == int(Status.DIVERGED)) < n
    for i, alone in enumerate(_one_at_a_time(call, n)):
        for name, a in _figures(alone).items():
            np.testing.assert_array_equal(a[0], batch[name][i], err_msg=f"{sub} {name} {i}")


def test_the_kernels_leave_the_garbage_collector_as_they_found_it(monkeypatch):
    """A kernel runs with Python's garbage collector paused (its first call compiles, and
    the collector slowed that by 15 %); afterwards the collector is on again if it was on,
    also when the kernel fails, and stays off if the caller had turned it off."""
    import gc

    from auvtune import kernels as kn

    real = kn.smc_kernel

    class Spy:
        py_func = real.py_func
        seen: list = []
        fail = False

        def __call__(self, *a):
            self.seen.append(gc.isenabled())
            if self.fail:
                raise RuntimeError("the kernel failed")
            return real(*a)

    spy = Spy()
    monkeypatch.setattr(kn, "smc_kernel", spy)
    call = _smc_batch(at.default_vehicle(), "heading", 20)
    was = gc.isenabled()
    try:
        gc.enable()
        call()
        assert spy.seen == [False] and gc.isenabled()
        gc.disable()
        call()
        assert not gc.isenabled()
        gc.enable()
        spy.fail = True
        with pytest.raises(RuntimeError, match="the kernel failed"):
            call()
        assert gc.isenabled() and spy.seen == [False, False, False]
    finally:
        (gc.enable if was else gc.disable)()


@pytest.mark.slow
def test_a_stopped_candidate_reads_no_sample_past_its_experiment(tmp_path):
    """A candidate that has run its intervals stays in its block, masked, while a longer one
    goes on: it must not read the inputs past its own last sample, which for a window that
    ends at the experiment's end lies past the arrays. Run with numba's bounds checks on
    (compiled apart, in its own cache): an out-of-bounds read raises there."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np, auvtune as at\n"
        "v = at.default_vehicle()\n"
        "K1 = 51\n"
        "tau = np.random.default_rng(0).normal(0, 0.5, (2, K1, 6))\n"
        "k0 = np.array([K1 - 1, 0, K1 - 4, 7])\n"
        "steps = np.array([0, K1 - 1, 3, 30])\n"
        "x0 = np.full((4, 12), 0.01)\n"
        "xend, rec, st = at.simulate_open_loop(v, tau, 0.02, x0=x0, k0=k0, steps=steps,\n"
        "                                      ref_idx=np.array([0, 1, 0, 1]), record=4)\n"
        "assert np.array_equal(xend[0], x0[0]) and np.all(st == 0)\n"
        "print('ok')\n"
    )
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def _interrupted_call(call, k):
    """``call()`` with an interrupt at its k-th instruction inside ``kernels.run_blocks``;
    the instructions counted, and whether the interrupt came."""
    counter, inside = [0], [False]
    trace = interrupt_at_instruction(k, counter)
    run_blocks = kn.run_blocks

    def traced(*args):
        sys.settrace(trace)
        inside[0] = True
        try:
            return run_blocks(*args)
        finally:
            sys.settrace(None)
            inside[0] = False

    engine.kn.run_blocks = traced
    try:
        call()
    except KeyboardInterrupt:
        return counter[0], True
    finally:
        engine.kn.run_blocks = run_blocks
    return counter[0], False


def _kernel_threads_end(timeout=20.0) -> bool:
    """Whether every kernel thread an interrupted call left running ends in time."""
    t0 = time.monotonic()
    while any(w.began and not w.ended for w in list(kn._WORKERS)):
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.005)
    return True


def test_an_interrupt_anywhere_in_a_threaded_call_leaves_no_thread_blocked(monkeypatch):
    """Ctrl-C raises KeyboardInterrupt at whatever instruction the calling thread runs. At
    each instruction of a threaded kernel call in turn, the interrupt comes out of the call,
    and every kernel thread the call started runs to its end: none waits on a lock the
    calling thread took and never gave back (with a thread pool, the interpreter's exit then
    waited for ever on that thread). The next call's figures are unchanged."""
    monkeypatch.setattr(engine.numba, "get_num_threads", lambda: 2)
    v = at.default_vehicle()
    call = _smc_batch(v, "heading", 200)
    before = _figures(call())
    total, hit = _interrupted_call(call, 0)
    assert not hit and total > 20, total
    k = 0
    while True:  # a call's count of instructions varies a little with the threads' timing
        k += 1
        assert k < 3 * total, f"a call's instructions grow with the interrupts: {k}, {total}"
        n, hit = _interrupted_call(call, k)
        if not hit:
            break
        assert _kernel_threads_end(), f"a kernel thread blocked after an interrupt at {k}"
    assert k > 0.9 * total, (k, total)
    kn._wait_for_kernels()
    assert not kn._WORKERS
    after = _figures(call())
    for name, a in after.items():
        np.testing.assert_array_equal(a, before[name], err_msg=name)
