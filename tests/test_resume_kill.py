"""kill -9 in the middle of a sweep, and two processes on one database."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from auvtune import search

pytestmark = pytest.mark.slow  # the whole module: a reproduction run or subprocesses

# heading at accuracy 0.25 over 0..-40: C(160, 2) = 12,720 sets in 20 chunks, a couple
# of seconds of work: long enough to be killed in the middle.
ARGS = ["tune", "heading", "--accuracy", "0.25", "--chunk-size", "636", "--study", "h", "--json"]
N, CHUNK, CHUNKS = 12_720, 636, 20
COLUMNS = (
    "level, idx, p1, p2, p3, p4, eta, phi, omega_o, sae, iae, responsiveness, "
    "normalised_responsiveness, excluded_samples, status, reason, thrust_peak, thrust_tv, "
    "thrust_int_sq"
)


def _cmd(db):
    return [sys.executable, "-m", "auvtune.cli", *ARGS, "--db", str(db)]


def _done_chunks(db) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM chunks WHERE state = 'done'").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _trials(db):
    con = sqlite3.connect(db)
    try:
        return con.execute(f"SELECT {COLUMNS} FROM trials ORDER BY level, idx").fetchall()
    finally:
        con.close()


@pytest.fixture(scope="module")
def reference_db(tmp_path_factory):
    """An uninterrupted run of the same study, in-process."""
    db = tmp_path_factory.mktemp("ref") / "ref.db"
    cfg = search.default_config("heading", accuracy=0.25)
    search.run_study(cfg, db, name="h", chunk_size=CHUNK)
    return db


def test_sigkill_mid_sweep_then_resume_equals_an_uninterrupted_run(tmp_path, reference_db):
    db = tmp_path / "killed.db"
    p = subprocess.Popen(_cmd(db), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        t0 = time.time()
        while _done_chunks(db) < 3:
            assert p.poll() is None, f"finished before it could be killed: {p.stderr.read()!r}"
            assert time.time() - t0 < 120, "no chunk committed within 120 s"
            time.sleep(0.01)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == -signal.SIGKILL
    done = _done_chunks(db)
    assert 3 <= done < CHUNKS, done  # killed in the middle
    rows = _trials(db)
    assert len(rows) == CHUNK * done  # every committed chunk whole, nothing half-written
    # resume: the same command continues where it stopped
    r = subprocess.run(_cmd(db), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    import json

    out = json.loads(r.stdout)
    assert out["candidates"] == N and out["complete"]
    assert out["run"]["resumed_from"] == CHUNK * done
    final = _trials(db)
    assert len({(lv, i) for lv, i, *_ in final}) == len(final) == N  # each row once
    assert final == _trials(reference_db)  # the same rows as an uninterrupted run


def test_two_processes_on_one_database_cooperate(tmp_path, reference_db):
    db = tmp_path / "shared.db"
    procs = [
        subprocess.Popen(_cmd(db), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
    import json

    runs = [json.loads(o)["run"]["evaluated"] for o, _ in outs]
    print("evaluated per process:", runs)
    assert all(json.loads(o)["complete"] for o, _ in outs)
    assert sum(runs) == N  # the work was split, nothing done twice
    final = _trials(db)
    assert len(final) == N
    assert final == _trials(reference_db)
