"""One contract test suite, run against every store backend.

A new backend joins by adding itself to the ``store`` fixture's params.
"""

from __future__ import annotations

import gc
import inspect
import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from search_helpers import interrupt_at, interrupt_at_instruction

from auvtune import search
from auvtune import store as store_module
from auvtune.errors import StudyMismatchError, ValidationError
from auvtune.store import (
    DEFAULT_LEASE,
    KEY_COLUMNS,
    RUN_STATES,
    TRIAL_COLUMNS,
    Chunk,
    LevelInfo,
    MemoryStore,
    SQLiteStore,
    StoreError,
    new_owner,
    owner_alive,
)


@pytest.fixture(params=["sqlite", "memory"])
def store(request, tmp_path):
    s = SQLiteStore(tmp_path / "contract.db") if request.param == "sqlite" else MemoryStore()
    yield s
    s.close()


def _cols(idx, sae=None, status=None):
    n = len(idx)
    sae = np.asarray(sae if sae is not None else np.arange(n, 0, -1), float)
    status = np.zeros(n, np.int8) if status is None else np.asarray(status, np.int8)
    cols = {c: np.full(n, 0.5) for c in TRIAL_COLUMNS}
    cols.update(
        p1=np.asarray(idx, float),
        p2=-np.asarray(idx, float),
        p3=np.full(n, np.nan),
        p4=np.full(n, np.nan),
        sae=np.where(status == 0, sae, np.inf),
        iae=np.where(status == 0, sae * 0.01, np.inf),
        status=status,
        reason=[None if s == 0 else f"reason {i}" for i, s in enumerate(status)],
        excluded_samples=np.full(n, 3.0),
    )
    return cols


def _dead_owner():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return f"{socket.gethostname()}:{p.pid}:dead"


def test_study_is_created_once_and_another_config_under_its_name_is_refused(store):
    a = store.open_study("s", {"grid": {"accuracy": 1}}, "id-a", "0.1.0")
    again = store.open_study("s", {"grid": {"accuracy": 1}}, "id-a", "0.1.0")
    assert again.id == a.id and again.config == {"grid": {"accuracy": 1}}
    with pytest.raises(
        StudyMismatchError, match=r"grid.accuracy = 2 requested but 1 stored"
    ) as exc:
        store.open_study("s", {"grid": {"accuracy": 2}}, "id-b", "0.1.0")
    assert "\n" not in str(exc.value)
    other = store.open_study("t", {"x": 1}, "id-b", "0.1.0")
    assert other.id != a.id
    assert [s.name for s in store.studies()] == ["s", "t"]
    assert store.get_study("missing") is None


def test_levels_are_idempotent_and_keep_their_chunk_size(store):
    sid = store.open_study("s", {}, "i", "v").id
    lv = store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 10, 3, 4, {}))
    assert lv.n_chunks == 3
    again = store.ensure_level(
        sid, LevelInfo(0, "grid", 1.0, 10, 3, 7, {})
    )  # resume with another chunk size
    assert again.chunk_size == 4
    with pytest.raises(StoreError, match="level 0"):
        store.ensure_level(sid, LevelInfo(0, "grid", 0.5, 12, 3, 4, {}))
    assert store.chunk_counts(sid, 0) == {"todo": 3, "claimed": 0, "done": 0}


def test_claims_partition_the_level_and_writes_need_the_claim(store):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 10, 0, 4, {}))
    a, b = new_owner(), new_owner()
    ca = store.claim(sid, 0, a, 2)
    t0 = time.time()
    cb = store.claim(sid, 0, b, 2, lease=50.0)
    held = store.holders(sid, 0)
    assert sorted(held) == sorted([a, b]) and held[a][0] == 2 and held[b][0] == 1
    assert t0 + 49.0 < held[b][1] < time.time() + 51.0
    assert [(c.lo, c.hi) for c in ca] == [(0, 4), (4, 8)]
    assert [(c.lo, c.hi) for c in cb] == [(8, 10)]  # live owners' claims are not taken
    assert store.claim(sid, 0, b, 1) == []
    # b cannot write a's chunk
    assert store.write_chunk(sid, ca[0], b, np.arange(0, 4), _cols(range(0, 4))) is False
    assert store.write_chunk(sid, ca[0], a, np.arange(0, 4), _cols(range(0, 4))) is True
    # a written chunk cannot be written again (never recorded twice)
    assert store.write_chunk(sid, ca[0], a, np.arange(0, 4), _cols(range(0, 4))) is False
    with pytest.raises(StoreError):
        store.write_chunk(sid, ca[1], a, np.arange(0, 3), _cols(range(0, 3)))  # wrong indices
    assert store.chunk_counts(sid, 0) == {"todo": 0, "claimed": 2, "done": 1}
    assert store.release(sid, a) == 1
    assert store.chunk_counts(sid, 0) == {"todo": 1, "claimed": 1, "done": 1}
    assert list(store.holders(sid, 0)) == [b]
    assert store.counts(sid)["total"] == 4


def test_claims_of_a_dead_process_or_an_expired_lease_are_taken_over(store):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 6, 0, 2, {}))
    dead = _dead_owner()
    assert not owner_alive(dead) and owner_alive(new_owner())
    store.claim(sid, 0, dead, 1)
    me = new_owner()
    other = "some-other-host:1:x"  # cannot be checked: alive until its lease expires
    store.claim(sid, 0, other, 1, lease=-1.0)
    store.claim(sid, 0, "some-other-host:2:y", 1, lease=3600.0)
    got = store.claim(sid, 0, me, 5)
    assert sorted(c.chunk for c in got) == [
        0,
        1,
    ]  # the dead one's and the expired one, not the live lease
    # the previous holder lost the claim: its late write is refused
    assert store.write_chunk(sid, Chunk(0, 0, 0, 2), dead, np.arange(2), _cols(range(2))) is False
    assert store.write_chunk(sid, Chunk(0, 0, 0, 2), me, np.arange(2), _cols(range(2))) is True


def test_top_is_sorted_ascending_over_ok_trials_only(store):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 7, 0, 7, {}))
    me = new_owner()
    (ch,) = store.claim(sid, 0, me, 1)
    sae = np.array([5.0, 1.0, 3.0, 0.5, 2.0, 1.0, 0.2])
    status = np.array([0, 0, 0, 1, 0, 2, 3])
    store.write_chunk(sid, ch, me, np.arange(7), _cols(range(7), sae, status))
    top = store.top(sid, 10, by="sae")
    # failed (0.5), diverged (1.0) and pruned (0.2, a lower bound) never rank
    assert [r["idx"] for r in top] == [1, 4, 2, 0]
    assert [r["sae"] for r in top] == sorted(r["sae"] for r in top)
    assert [r["idx"] for r in store.top(sid, 2, by="iae")] == [1, 4]
    assert store.counts(sid) == {
        "ok": 4,
        "design-failed": 1,
        "diverged": 1,
        "pruned": 1,
        "total": 7,
    }
    rows = list(store.trials(sid))
    assert [r["idx"] for r in rows] == list(range(7))
    assert rows[6]["status"] == "pruned"
    failed = rows[3]
    assert failed["status"] == "design-failed" and failed["reason"] == "reason 3"
    assert failed["sae"] is None and rows[0]["reason"] is None  # not a number, not an error of 0
    assert rows[0]["p3"] is None and math.isclose(rows[2]["p2"], -2.0)
    assert rows[0]["excluded_samples"] == 3


def _sets(idx, distance, status=None):
    n = len(idx)
    return {
        "assumptions": [f'{{"m": {i}}}' for i in idx],
        "distance": np.asarray(distance, float),
        "status": ["ok"] * n if status is None else list(status),
    }


def test_assumption_sets_are_a_table_of_their_own_ranked_by_distance(store):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 5, 0, 3, {}))
    me = new_owner()
    a, b = store.claim(sid, 0, me, 2)
    d = np.array([4.0, 1.0, 3.0, 0.5, 2.0])
    st = ["ok", "ok", "partial", "ok", "partial"]
    assert store.write_chunk(
        sid, a, me, np.arange(3), _sets(range(3), d[:3], st[:3]), table="assumption_sets"
    )
    # the claim is the same for either table: a chunk done is done
    assert not store.write_chunk(
        sid, a, me, np.arange(3), _sets(range(3), d[:3]), table="assumption_sets"
    )
    assert store.write_chunk(
        sid, b, me, np.arange(3, 5), _sets(range(3, 5), d[3:], st[3:]), table="assumption_sets"
    )
    # a partial set ranks by its distance (its penalties count in it)
    top = store.top(sid, 3, by="distance", table="assumption_sets")
    assert [r["idx"] for r in top] == [3, 1, 4]
    assert top[0] == {
        "level": 0,
        "idx": 3,
        "assumptions": '{"m": 3}',
        "distance": 0.5,
        "status": "ok",
    }
    assert store.counts(sid, table="assumption_sets") == {"ok": 3, "partial": 2, "total": 5}
    assert store.counts(sid) == {
        "ok": 0,
        "design-failed": 0,
        "diverged": 0,
        "pruned": 0,
        "total": 0,
    }
    assert list(store.trials(sid)) == []
    rows = list(store.trials(sid, table="assumption_sets"))
    assert [r["distance"] for r in rows] == d.tolist()
    with pytest.raises(ValidationError, match=r"^by = 'sae': expected 'distance'$"):
        store.top(sid, 3, by="sae", table="assumption_sets")
    with pytest.raises(
        ValidationError, match=r"^table = 'sets': expected one of 'trials', 'assumption_sets'$"
    ):
        store.counts(sid, table="sets")


def test_levels_are_separate_index_spaces(store):
    sid = store.open_study("s", {}, "i", "v").id
    me = new_owner()
    for level in (0, 1):
        store.ensure_level(
            sid,
            LevelInfo(
                level,
                "grid" if level == 0 else "refine",
                1.0 / (level + 1),
                3,
                0,
                3,
                {"centers": [[level]]},
            ),
        )
        (ch,) = store.claim(sid, level, me, 1)
        assert store.write_chunk(sid, ch, me, np.arange(3), _cols(range(3), [3.0 - level, 2, 1]))
    assert [lv.kind for lv in store.levels(sid)] == ["grid", "refine"]
    assert store.levels(sid)[1].info == {"centers": [[1]]}
    assert store.counts(sid, level=1)["total"] == 3 and store.counts(sid)["total"] == 6
    assert [r["level"] for r in store.top(sid, 6)] == [0, 1, 0, 1, 1, 0]


def test_runs_are_recorded(store):
    sid = store.open_study("s", {}, "i", "v").id
    r = store.begin_run(sid, "o", "local")
    assert store.runs(sid)[0]["state"] == "running"
    store.end_run(r, 10, 1.5, "complete")
    (run,) = store.runs(sid)
    assert run["evaluated"] == 10 and run["seconds"] == 1.5 and run["state"] == "complete"
    assert run["finished"] >= run["started"] and run["executor"] == "local"
    for state in ("running", "stopped"):  # a run ends in one of the other states
        with pytest.raises(ValidationError, match=r"state = '\w+': expected one of 'complete'"):
            store.end_run(r, 10, 1.5, state)
    assert store.runs(sid)[0]["state"] == "complete"


def _write(store, sid, owner, level=0):
    """Claim and write one chunk as ``owner``; its (lo, hi)."""
    (ch,) = store.claim(sid, level, owner, 1)
    idx = np.arange(ch.lo, ch.hi)
    assert store.write_chunk(sid, ch, owner, idx, _cols(idx))
    return ch.lo, ch.hi


def test_a_committed_chunk_records_its_runs_time(store):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 6, 0, 2, {}))
    me, other = new_owner(), new_owner()
    r = store.begin_run(sid, me, "local")
    store.begin_run(sid, other, "local")
    time.sleep(0.02)
    _write(store, sid, me)
    mine, theirs = store.runs(sid)
    # the time up to the commit, in the same transaction as the chunk: a crash keeps it
    assert mine["state"] == "running" and 0.02 <= mine["seconds"] < 60
    assert theirs["seconds"] is None  # another owner's run is not touched
    store.end_run(r, 2, 0.5, "interrupted")
    assert store.runs(sid)[0]["seconds"] == 0.5  # the run's own figure at its end wins


def test_runs_whose_process_is_gone_are_marked_lost_with_their_time(store, monkeypatch):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 10, 0, 2, {}))
    dead, alive, remote = _dead_owner(), new_owner(), "some-other-host:1:x"
    for owner in (dead, alive, remote):
        store.begin_run(sid, owner, "local")
    time.sleep(0.01)
    _write(store, sid, dead)
    _write(store, sid, dead)
    _write(store, sid, alive)
    before = store.runs(sid)
    assert [r["state"] for r in before] == ["running"] * 3
    # a refused configuration changes nothing
    with pytest.raises(StudyMismatchError):
        store.open_study("s", {"x": 1}, "other-identity", "v")
    assert store.runs(sid) == before
    store.open_study("s", {}, "i", "v")  # what a resuming process does first
    lost, running, far = store.runs(sid)
    assert lost["state"] == "lost" and lost["evaluated"] == 4  # its two committed chunks
    assert lost["seconds"] == before[0]["seconds"] > 0  # the time up to its last commit
    assert lost["finished"] == pytest.approx(lost["started"] + lost["seconds"])
    assert running["state"] == far["state"] == "running"  # alive, or on another host
    # another host's run silent for longer than a lease is gone too
    later = time.time() + DEFAULT_LEASE + 1
    monkeypatch.setattr(store_module.time, "time", lambda: later)
    store.open_study("s", {}, "i", "v")
    monkeypatch.undo()
    assert [r["state"] for r in store.runs(sid)] == ["lost", "lost", "lost"]
    assert store.runs(sid)[2]["evaluated"] == 0 and store.runs(sid)[2]["seconds"] is None
    # a run taken for lost that commits again was alive after all
    _write(store, sid, alive)
    assert [r["state"] for r in store.runs(sid)] == ["lost", "running", "lost"]
    assert set(RUN_STATES) >= {r["state"] for r in store.runs(sid)}


def test_an_interrupted_run_is_recorded_with_its_time_and_counts_in_the_totals(store):
    cfg = search.default_config("heading", accuracy=2)  # 190 candidates
    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, store, "h", chunk_size=20, progress=interrupt_at(3))
    (run,) = store.runs(store.get_study("h").id)
    assert run["state"] == "interrupted" and run["evaluated"] == 60 and run["seconds"] > 0
    # a run killed without a word (kill -9): its chunks are written, then its process is gone
    sid = store.get_study("h").id
    dead = _dead_owner()
    store.begin_run(sid, dead, "local")
    _write(store, sid, dead)
    study = search.run_study(cfg, store, "h", chunk_size=20)
    first, killed, last = store.runs(sid)
    assert killed["state"] == "lost" and killed["evaluated"] == 20
    assert last["state"] == "complete" and last["evaluated"] == 190 - 80
    total = first["seconds"] + killed["seconds"] + last["seconds"]
    assert study.seconds == pytest.approx(total) and study.summary()["seconds"] == study.seconds
    assert study.summary()["run"]["seconds"] == last["seconds"]  # this run's own
    assert study.counts()["complete"] and study.counts()["candidates"] == 190


def test_a_signal_right_after_a_chunks_commit_still_counts_that_chunk(store, monkeypatch):
    """The run's count is the store's: an interrupt between a chunk's commit and anything
    the sweep does next leaves the chunk in the run's ``evaluated``, as in its rows."""
    cfg = search.default_config("heading", accuracy=2)  # 190 candidates
    original, calls = store.write_chunk, []

    def write_then_interrupt(*args, **kwargs):
        ok = original(*args, **kwargs)
        calls.append(ok)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return ok

    monkeypatch.setattr(store, "write_chunk", write_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, store, "h", chunk_size=20, progress=None)
    sid = store.get_study("h").id
    (run,) = store.runs(sid)
    assert calls == [True] * 3 and store.counts(sid)["total"] == 60
    assert run["state"] == "interrupted" and run["evaluated"] == 60
    assert store.written(sid, "nobody") == 0


def _trial_rows(store, sid):
    return sorted((r["level"], r["idx"], r["sae"], r["status"]) for r in store.trials(sid))


@pytest.mark.parametrize("where", ["commit", "begin"])
def test_an_interrupt_inside_a_chunks_transaction_leaves_the_clean_up_a_working_store(
    tmp_path, where
):
    """Ctrl-C raises between any two instructions, in the store's own too: at the start of
    a chunk's commit (the transaction open, COMMIT not run) or just after its BEGIN. The
    transaction is undone, the clean-up gives back the claims and records the run (before,
    at the commit, it failed on 'cannot start a transaction within a transaction' with the
    claim left), and a resume stores what an uninterrupted run does."""
    cfg = search.default_config("heading", accuracy=2)  # 190 candidates
    ref = SQLiteStore(tmp_path / "ref.db")
    search.run_study(cfg, ref, "h", chunk_size=20)
    st = SQLiteStore(tmp_path / "t.db")
    write, tx, hits = st.write_chunk, SQLiteStore._Tx, []

    if where == "commit":  # before COMMIT runs
        code, text = tx.__exit__.__code__, 'execute("COMMIT")'
    else:  # BEGIN has run
        code, text = tx.__enter__.__code__, "return self.s.con"
    lines, first = inspect.getsourcelines(code)
    stop = first + next(i for i, line in enumerate(lines) if text in line)

    def trace(frame, event, arg):
        return at_stop if event == "call" and frame.f_code is code else None

    def at_stop(frame, event, arg):
        if event == "line" and frame.f_lineno == stop:
            sys.settrace(None)
            raise KeyboardInterrupt
        return at_stop

    def third_write(*args, **kwargs):  # the third chunk's write, interrupted inside
        hits.append("write")
        if len(hits) == 3:
            sys.settrace(trace)
        try:
            return write(*args, **kwargs)
        finally:
            sys.settrace(None)

    st.write_chunk = third_write
    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, st, "h", chunk_size=20)
    sid = st.get_study("h").id
    (run,) = st.runs(sid)
    assert not st.con.in_transaction
    assert run["state"] == "interrupted" and run["evaluated"] == 40  # two chunks committed
    assert st.chunk_counts(sid, 0) == {"todo": 8, "claimed": 0, "done": 2}
    st.write_chunk = write
    search.run_study(cfg, st, "h", chunk_size=20)
    assert _trial_rows(st, sid) == _trial_rows(ref, ref.get_study("h").id)
    st.close()
    ref.close()


def _interrupted_write(store, sid, chunk, owner, cols, k):
    """``store.write_chunk`` with a KeyboardInterrupt raised at the k-th instruction of
    Python code it runs, its callees' included, as a signal handler raises it; whether it
    came."""
    trace = interrupt_at_instruction(k, [0])
    gc.disable()  # the collector's callbacks (hypothesis registers one) would take the interrupt
    sys.settrace(trace)
    try:
        store.write_chunk(sid, chunk, owner, np.arange(chunk.lo, chunk.hi), cols)
    except KeyboardInterrupt:
        return True
    finally:
        sys.settrace(None)
        gc.enable()
    return False


@pytest.mark.parametrize("backend", ["sqlite", "memory"])
def test_an_interrupt_anywhere_in_a_chunks_write_leaves_the_chunk_to_write_again(
    backend, tmp_path
):
    """Ctrl-C raises between any two instructions of the store's own code too. At each
    instruction of a chunk's write in turn, the interrupt leaves the chunk either written
    or free to write again once its claim is given back, and then the same rows as an
    uninterrupted write (the in-memory store once kept the rows written before the
    interrupt and refused the second write as a duplicate index)."""
    cols = _cols(range(3), status=[0, 3, 0])
    expected = None
    for k in range(1, 100_000):  # a store each: the store's loops grow with its contents
        store = SQLiteStore(tmp_path / f"{k}.db") if backend == "sqlite" else MemoryStore()
        sid = store.open_study("s", {}, "i", "v").id
        store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 3, 0, 3, {}))
        me = new_owner()
        (ch,) = store.claim(sid, 0, me, 1)
        hit = _interrupted_write(store, sid, ch, me, cols, k)
        store.release(sid, me)
        if store.chunk_counts(sid, 0)["done"] == 0:
            assert hit
            (again,) = store.claim(sid, 0, me, 1)
            assert store.write_chunk(sid, again, me, np.arange(3), cols), k
        rows = [(r["idx"], r["sae"], r["status"], r["reason"]) for r in store.trials(sid)]
        expected = expected or rows
        assert rows == expected and len(rows) == 3, k
        assert store.chunk_counts(sid, 0) == {"todo": 0, "claimed": 0, "done": 1}, k
        store.close()
        if not hit:  # the write ran to its end: every instruction was tried
            break
    assert k > 20


def test_sqlite_file_is_wal_and_survives_reopening(tmp_path):
    p = tmp_path / "w.db"
    s = SQLiteStore(p)
    assert s.con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    sid = s.open_study("s", {"a": 1}, "i", "v").id
    s.ensure_level(sid, LevelInfo(0, "grid", 1.0, 2, 0, 2, {}))
    me = new_owner()
    (ch,) = s.claim(sid, 0, me, 1)
    s.write_chunk(sid, ch, me, np.arange(2), _cols(range(2)))
    s.close()
    s2 = SQLiteStore(p, create=False)
    assert s2.counts(sid)["total"] == 2 and s2.get_study("s").config == {"a": 1}
    s2.close()


def test_failed_runs_are_recorded_as_failed(store, monkeypatch):
    cfg = search.default_config("heading", accuracy=10)

    def broken(*args):
        raise RuntimeError("the evaluation broke")

    monkeypatch.setattr(search.study, "evaluate_task", broken)
    with pytest.raises(RuntimeError):
        search.run_study(cfg, store, "h")
    (run,) = store.runs(store.get_study("h").id)
    assert run["state"] == "failed" and run["evaluated"] == 0 and run["seconds"] >= 0


def test_keys_are_the_candidates_of_a_level(store):
    """keys(study, level): the parameter and extra columns of every trial of that level, as
    trials() gives them (a refinement skips these as already evaluated)."""
    sid = store.open_study("s", {}, "i", "v").id
    me = new_owner()
    for level in (0, 1):
        store.ensure_level(sid, LevelInfo(level, "grid", 1.0, 3, 0, 3, {}))
        (ch,) = store.claim(sid, level, me, 1)
        store.write_chunk(sid, ch, me, np.arange(3), _cols([10 * level + i for i in range(3)]))
    for level in (0, 1):
        want = sorted(tuple(r[c] for c in KEY_COLUMNS) for r in store.trials(sid, level))
        got = store.keys(sid, level)
        assert sorted(got) == want and len(got) == 3
        assert {k[0] for k in got} == {10.0 * level + i for i in range(3)}


def test_reads_in_a_snapshot_are_the_reads_outside_it(store):
    sid = store.open_study("s", {}, "i", "v").id
    store.ensure_level(sid, LevelInfo(0, "grid", 1.0, 8, 0, 4, {}))
    (c,) = store.claim(sid, 0, "me:1:a", 1)
    assert store.write_chunk(sid, c, "me:1:a", np.arange(0, 4), _cols(range(4)))
    outside = (store.counts(sid), store.top(sid, 3), list(store.trials(sid)))
    with store.snapshot() as s:
        assert s is store
        with store.snapshot():  # nested: the outer one holds
            inside = (store.counts(sid), store.top(sid, 3), list(store.trials(sid)))
    assert inside == outside and outside[0]["total"] == 4
    # and the store writes again after it
    (c,) = store.claim(sid, 0, "me:1:a", 1)
    assert store.write_chunk(sid, c, "me:1:a", np.arange(4, 8), _cols(range(4, 8)))
    assert store.counts(sid)["total"] == 8
