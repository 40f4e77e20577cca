"""kill -9, SIGTERM and Ctrl-C in the middle of a sweep, and two processes on one database."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from cli_helpers import run
from search_helpers import interrupt_at

from auvtune import search
from auvtune.store import new_owner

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


def _cmd(db, module="auvtune.cli"):
    return [sys.executable, "-m", module, *ARGS, "--db", str(db)]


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


def _runs(db):
    con = sqlite3.connect(db)
    try:
        cols = ("evaluated", "seconds", "state")
        rows = con.execute(f"SELECT {', '.join(cols)} FROM runs ORDER BY id").fetchall()
        return [dict(zip(cols, r)) for r in rows]
    finally:
        con.close()


@pytest.fixture(autouse=True)
def _ctrl_c_reaches_the_children():
    """Ctrl-C as a terminal delivers it, whatever started the tests.

    A background job of a non-interactive shell starts with SIGINT ignored, and a child
    inherits that through exec, so the command under test would never see the signal. A
    handled signal (not an ignored one) is reset to its default in a child: the child's
    Python then installs its own KeyboardInterrupt handler, as in a terminal.
    """
    before = signal.getsignal(signal.SIGINT)
    if before == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if before == signal.SIG_IGN:
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop_mid_sweep(db, sig, cmd=None, times=1):
    """Start the sweep (``cmd``, default the tune command), send ``sig`` (``times`` times,
    a millisecond apart) once 3 chunks are committed; (process, stderr, chunks)."""
    cmd = _cmd(db) if cmd is None else cmd
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while _done_chunks(db) < 3:
            assert p.poll() is None, f"finished before it could be stopped: {p.stderr.read()!r}"
            assert time.time() - t0 < 120, "no chunk committed within 120 s"
            time.sleep(0.01)
        for _ in range(times):
            try:
                os.kill(p.pid, sig)
            except ProcessLookupError:  # it has ended (and been reaped)
                break
            time.sleep(0.001)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return p, err, _done_chunks(db)


def _resume_equals_reference(db, reference_db, resumed_from):
    """The same command again: it completes with exactly the uninterrupted run's rows."""
    r = subprocess.run(_cmd(db), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["candidates"] == N and out["complete"]
    assert out["run"]["resumed_from"] == resumed_from
    final = _trials(db)
    assert len({(lv, i) for lv, i, *_ in final}) == len(final) == N  # each row once
    assert final == _trials(reference_db)  # the same rows as an uninterrupted run
    return out


@pytest.fixture(scope="module")
def reference_db(tmp_path_factory):
    """An uninterrupted run of the same study, in-process."""
    db = tmp_path_factory.mktemp("ref") / "ref.db"
    cfg = search.default_config("heading", accuracy=0.25)
    search.run_study(cfg, db, name="h", chunk_size=CHUNK)
    return db


def test_sigkill_mid_sweep_then_resume_equals_an_uninterrupted_run(tmp_path, reference_db):
    db = tmp_path / "killed.db"
    p, _, done = _stop_mid_sweep(db, signal.SIGKILL)
    assert p.returncode == -signal.SIGKILL
    assert 3 <= done < CHUNKS, done  # killed in the middle
    rows = _trials(db)
    assert len(rows) == CHUNK * done  # every committed chunk whole, nothing half-written
    (killed,) = _runs(db)
    assert killed["state"] == "running" and killed["seconds"] > 0  # its time up to its last chunk
    # resume: the same command continues where it stopped
    out = _resume_equals_reference(db, reference_db, CHUNK * done)
    lost, resumed = _runs(db)
    # the resuming process found the killed one gone: lost, with what its chunks account for
    assert lost == {"evaluated": CHUNK * done, "seconds": killed["seconds"], "state": "lost"}
    assert resumed["state"] == "complete" and resumed["evaluated"] == N - CHUNK * done
    assert out["seconds"] == pytest.approx(lost["seconds"] + resumed["seconds"])


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sigint_or_sigterm_mid_sweep_keeps_the_chunks_and_the_runs_time(
    sig, code, tmp_path, reference_db
):
    db = tmp_path / "stopped.db"
    p, err, done = _stop_mid_sweep(db, sig)
    assert p.returncode == code, err
    assert "Traceback" not in err
    assert err.splitlines() == [
        f"interrupted: every finished chunk is in {db}; run the same command to resume"
    ]
    assert 3 <= done < CHUNKS, done
    assert len(_trials(db)) == CHUNK * done
    (stopped,) = _runs(db)
    # recorded by the process itself: interrupted, with every candidate it stored and its time
    assert stopped["state"] == "interrupted" and stopped["evaluated"] == CHUNK * done
    assert stopped["seconds"] > 0
    out = _resume_equals_reference(db, reference_db, CHUNK * done)
    first, resumed = _runs(db)
    assert first == stopped and resumed["state"] == "complete"
    assert out["seconds"] == pytest.approx(stopped["seconds"] + resumed["seconds"])


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_second_signal_does_not_break_the_first_ones_clean_up(sig, code, tmp_path):
    """Ctrl-C pressed again while the first one's clean-up runs (claims given back, the run
    recorded) is ignored, not a traceback out of that clean-up."""
    db = tmp_path / "twice.db"
    # a signal a millisecond for a quarter of a second: through the clean-up, and through
    # the interpreter's finalisation after it (where a handled signal is reset to default)
    p, err, done = _stop_mid_sweep(db, sig, times=200)
    assert p.returncode == code, err
    assert err.splitlines() == [
        f"interrupted: every finished chunk is in {db}; run the same command to resume"
    ]
    (stopped,) = _runs(db)
    assert stopped["state"] == "interrupted" and stopped["evaluated"] == CHUNK * done
    con = sqlite3.connect(db)
    try:
        assert con.execute("SELECT COUNT(*) FROM chunks WHERE state = 'claimed'").fetchone() == (
            0,
        )
    finally:
        con.close()


def test_a_second_signal_is_ignored_while_the_first_ones_interrupt_is_handled():
    """While the interrupt of the first signal is being handled (its clean-up runs in an
    except or finally block, or the SystemExit of its one line is on its way out), a
    signal within SIGNAL_GRACE is ignored; after the grace, one raises again."""
    from auvtune.cli import signals

    signals.last_signal.clear()
    try:
        with pytest.raises(KeyboardInterrupt) as first:
            try:
                signals.interrupt(signal.SIGINT, None)
            finally:  # the clean-up
                assert signals.terminate(signal.SIGTERM, None) is None
                assert signals.interrupt(signal.SIGINT, None) is None
        assert first.value is signals.last_signal[-1][1]
        signals.last_signal.clear()
        with pytest.raises(SystemExit):
            try:
                signals.interrupt(signal.SIGINT, None)
            except KeyboardInterrupt:
                try:
                    raise SystemExit(130)  # as stop() leaves
                finally:
                    assert signals.interrupt(signal.SIGINT, None) is None
        signals.last_signal.clear()
        with pytest.raises(signals.Terminated):
            try:
                signals.interrupt(signal.SIGINT, None)
            finally:
                when, raised = signals.last_signal[-1]
                signals.last_signal[-1] = (when - signals.SIGNAL_GRACE, raised)  # grace over
                signals.terminate(signal.SIGTERM, None)
    finally:
        signals.last_signal.clear()


def test_a_signal_after_a_swallowed_interrupt_raises_at_once():
    """A first interrupt that a library swallowed (an except clause that catches everything,
    a callback whose errors are ignored) is not being handled: the next signal raises at
    once, within the grace, so the command does not run on deaf to the Ctrl-Cs that follow
    (one lost interrupt in 150 runs of the sweep under 200 signals, before)."""
    from auvtune.cli import signals

    signals.last_signal.clear()
    try:
        try:
            signals.interrupt(signal.SIGINT, None)
        except BaseException:
            pass  # swallowed
        with pytest.raises(signals.Terminated) as second:
            signals.terminate(signal.SIGTERM, None)
        assert second.value is signals.last_signal[-1][1]
    finally:
        signals.last_signal.clear()


def test_main_in_process_puts_back_the_callers_handlers_after_a_signal(capsys, monkeypatch):
    def host(signum, frame):  # the caller's own Ctrl-C handling
        pass

    def interrupted(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # not reached

    monkeypatch.setattr(search, "make_plan", interrupted)
    old_int = signal.signal(signal.SIGINT, host)
    old_term = signal.getsignal(signal.SIGTERM)
    try:
        code, _, err = run(["tune", "surge", "--accuracy", "20", "--db", ":memory:"], capsys)
        assert code == 143, err
        assert signal.getsignal(signal.SIGINT) is host
        assert signal.getsignal(signal.SIGTERM) is old_term
    finally:
        signal.signal(signal.SIGINT, old_int)


def _importing(pid) -> bool:
    """Whether process ``pid`` has loaded numpy: past the interpreter's own start-up (a
    ``.pth`` file of site-packages may import things there too), inside auvtune's import."""
    try:
        with open(f"/proc/{pid}/maps") as fh:
            return "_multiarray_umath" in fh.read()
    except OSError:
        return False


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs /proc")
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_while_the_command_imports_is_one_line(sig, code, tmp_path):
    """The console script's entry point holds the signal back until the import is done."""
    db = tmp_path / "early.db"
    p = subprocess.Popen(
        _cmd(db, module="_auvtune_entry"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.time()
    while not _importing(p.pid):
        assert p.poll() is None and time.time() - t0 < 60, "numpy not loaded within 60 s"
        time.sleep(0.002)
    p.send_signal(sig)
    out, err = p.communicate(timeout=120)
    assert p.returncode == code, err
    assert "Traceback" not in err and out == ""
    (line,) = err.splitlines()
    assert line.startswith("interrupted"), line  # while starting, or (late) in the pre-flight
    assert not db.exists()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_in_the_pre_flight_is_one_line(sig, code, capsys, tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        os.kill(os.getpid(), sig)  # delivered to the handler main() installed
        time.sleep(5)  # not reached: the signal's exception arrives first

    monkeypatch.setattr(search, "make_plan", interrupted)
    before = signal.getsignal(signal.SIGTERM)
    code_, _, err = run(["tune", "surge", "--accuracy", "20", "--db", tmp_path / "x.db"], capsys)
    assert code_ == code
    assert err.splitlines() == ["interrupted in the pre-flight: nothing was run"]
    assert signal.getsignal(signal.SIGTERM) is before  # main() put the old handler back
    assert not (tmp_path / "x.db").exists()


def test_a_resumed_run_with_nothing_to_do_prints_no_rate(capsys, tmp_path):
    db = tmp_path / "r.db"
    argv = ["tune", "surge", "--accuracy", "20", "--db", db]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    assert "this run: 9 candidates in" in out
    code, out, err = run(argv, capsys)
    assert code == 0, err
    (line,) = [ln for ln in out.splitlines() if ln.startswith("this run:")]
    assert line.startswith("this run: nothing to do (every candidate was already stored)")
    assert "/s" not in line


def test_a_stage_without_measurable_time_has_no_rate():
    study = search.run_study(search.default_config("surge", accuracy=20), search.MemoryStore())
    study.stats.update(storage_s=0.0)
    line = study.describe_run()
    assert line.startswith("9 candidates in ") and line.endswith(", storage -)")
    assert search.study.format_rate(9, 0.0) == search.study.format_rate(0, 1.0) == "-"


def test_a_run_waiting_for_another_runs_claims_says_whose_and_until_when():
    cfg = search.default_config("surge", accuracy=20)
    store = search.MemoryStore()
    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, store, chunk_size=3, progress=interrupt_at(1), calibrate=False)
    sid = store.get_study(cfg.default_name()).id
    other = new_owner()  # a live process (this one) whose claims run out in a moment
    assert len(store.claim(sid, 0, other, 5, lease=0.6)) == 2
    notes = []
    study = search.run_study(cfg, store, chunk_size=3, notice=notes.append, calibrate=False)
    assert study.counts()["candidates"] == 9 and study.counts()["complete"]
    assert study.stats["evaluated"] == 6
    (note,) = notes
    assert note.startswith(f"waiting for the chunks another run holds: 2 chunks by {other} until ")
    assert "UTC" in note and "taken over when they run out" in note


def test_an_interrupt_after_the_last_chunk_leaves_the_run_recorded_complete():
    """The run is recorded before the progress bar's last call: a signal there stops the
    command, but the study is complete and its run says so."""
    cfg = search.default_config("surge", accuracy=20)
    store = search.MemoryStore()

    def stop_at_the_end(p):
        if p.level_total == 0:  # the last call: the bar ends full
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, store, progress=stop_at_the_end, calibrate=False)
    study = search.Study(store, store.studies()[0])
    assert study.counts()["complete"]
    assert [r["state"] for r in store.runs(study.info.id)] == ["complete"]


def test_two_processes_on_one_database_cooperate(tmp_path, reference_db):
    db = tmp_path / "shared.db"
    procs = [
        subprocess.Popen(_cmd(db), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
    runs = [json.loads(o)["run"]["evaluated"] for o, _ in outs]
    print("evaluated per process:", runs)
    assert all(json.loads(o)["complete"] for o, _ in outs)
    assert sum(runs) == N  # the work was split, nothing done twice
    final = _trials(db)
    assert len(final) == N
    assert final == _trials(reference_db)


_EXPLAIN = """
import sys
sys.path.insert(0, {tests!r})
from search_helpers import EXPLAIN_PARAMS, SMALL_ASSUMPTIONS, assumption_grid
from auvtune.report.explain import explain
from auvtune.vehicle import default_vehicle
grid = assumption_grid(
    {{**SMALL_ASSUMPTIONS, "duration": [5.0, 10.0, 20.0], "amplitude": [0.5, 1.0, 2.0]}}, levels=1
)
explain(default_vehicle(), EXPLAIN_PARAMS, grid=grid, db={db!r}, chunk_size=4)
"""


def test_an_assumption_search_killed_with_sigkill_resumes_where_it_stopped(tmp_path):
    """The search of the paper's open assumptions, killed mid-grid: every chunk it committed
    is kept, the run is found lost, and a second run scores only the rest, to the same
    answer as a search run whole."""
    from search_helpers import EXPLAIN_PARAMS, SMALL_ASSUMPTIONS, assumption_grid

    from auvtune.report.explain import explain
    from auvtune.vehicle import default_vehicle

    db = tmp_path / "explain.db"
    code = _EXPLAIN.format(tests=os.path.dirname(__file__), db=str(db))
    _stop_mid_sweep(db, signal.SIGKILL, [sys.executable, "-c", code])
    con = sqlite3.connect(db)
    kept = con.execute("SELECT COUNT(*) FROM assumption_sets").fetchone()[0]
    con.close()
    assert 3 * 4 <= kept < 144  # whole chunks only, the grid not done
    grid = assumption_grid(
        {**SMALL_ASSUMPTIONS, "duration": [5.0, 10.0, 20.0], "amplitude": [0.5, 1.0, 2.0]},
        levels=1,
    )
    again = explain(default_vehicle(), EXPLAIN_PARAMS, grid=grid, db=db, chunk_size=4)
    assert again["resumed_from"] == kept
    assert again["evaluated"] == 144 + again["refined"] - kept
    assert [r["state"] for r in _runs(db)] == ["lost", "complete"]
    whole = explain(default_vehicle(), EXPLAIN_PARAMS, grid=grid, db=tmp_path / "w.db")
    for key in ("top", "default", "closes", "levels", "unexplained", "claims"):
        assert again[key] == whole[key], key
