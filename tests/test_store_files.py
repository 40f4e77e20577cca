"""Database files that are not ours, or not usable: refused as one line, left untouched.

Each case runs a writer (``tune``) and a reader (``results``) on the file and checks
the exit code, the single line naming ``--db``, the path and what was expected, and
that neither the file's bytes nor its directory changed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import subprocess

import pytest
from cli_helpers import one_line_error, run
from search_helpers import assert_same_trials, interrupt_at

from auvtune import search
from auvtune.errors import ValidationError
from auvtune.store import SCHEMA_VERSION, SQLiteStore, StoreError

TUNE = ["tune", "surge", "--accuracy", "20", "--json"]


def _state(path):
    """The file's bytes (hashed) and its directory's listing: what must not change."""
    digest = None if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return digest, sorted(p.name for p in path.parent.iterdir())


def _ours(path):
    """A real results database: one surge study, its connection closed (left to the garbage
    collector, it would close, and fold its write-ahead log into the file, whenever a
    collection ran: perhaps during the command under test)."""
    search.run_study(search.default_config("surge", accuracy=20), path, name="s").store.close()
    return path


def _text(path):
    path.write_text("study,error\nsurge,0.45\n")
    return path


def _alter(path, *statements):
    """Run SQL statements on the file at ``path`` (committed, the connection closed)."""
    con = sqlite3.connect(path)
    for sql in statements:
        con.execute(sql)
    con.commit()
    con.close()
    return path


def _foreign(path):
    return _alter(
        path,
        "CREATE TABLE studies (title TEXT, year INTEGER)",
        "INSERT INTO studies VALUES ('a survey', 2020)",
    )


def _newer(path):
    return _alter(_ours(path), f"PRAGMA user_version = {SCHEMA_VERSION + 1}")


def _directory(path):
    path.mkdir()
    return path


REFUSED = {
    "not SQLite": (_text, "expected an auvtune results database (this file is not SQLite)"),
    "foreign SQLite": (
        _foreign,
        "expected an auvtune results database (this SQLite file's tables are not ours: studies)",
    ),
    "newer schema": (
        _newer,
        f"expected a results database of schema version {SCHEMA_VERSION} or older (this one "
        f"is version {SCHEMA_VERSION + 1}: written by a newer auvtune)",
    ),
    "directory": (_directory, "expected a database file (this is a directory)"),
}


@pytest.mark.parametrize("command", ["tune", "results"])
@pytest.mark.parametrize("case", list(REFUSED))
def test_a_file_that_is_not_our_database_is_refused_untouched(case, command, capsys, tmp_path):
    make, expected = REFUSED[case]
    db = make(tmp_path / "x.db")
    before = _state(db)
    argv = [*TUNE, "--db", db] if command == "tune" else ["results", "--db", db]
    code, _, err = run(argv, capsys)
    one_line_error(code, err, f"error: --db = '{db}': {expected}", preflight=False)
    assert _state(db) == before


@pytest.mark.parametrize("case", list(REFUSED))
def test_the_library_refuses_the_same_files(case, tmp_path):
    make, expected = REFUSED[case]
    db = make(tmp_path / "x.db")
    before = _state(db)
    for create in (True, False):
        with pytest.raises(ValidationError) as exc:
            SQLiteStore(db, create=create)
        assert str(exc.value) == f"--db = '{db}': {expected}"
    assert _state(db) == before


@contextlib.contextmanager
def _read_only(path):
    """Make ``path`` read-only even for root (the immutable attribute), then undo it."""
    if os.geteuid() != 0:
        folder = os.path.isdir(path)
        os.chmod(path, 0o555 if folder else 0o444)
        try:
            yield
        finally:
            os.chmod(path, 0o755 if folder else 0o644)
        return
    r = subprocess.run(["chattr", "+i", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot make a file read-only as root here: {r.stderr.strip()}")
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


def test_a_read_only_database_is_refused_to_write_and_still_read(capsys, tmp_path):
    db = _ours(tmp_path / "x.db")
    with _read_only(db):
        before = _state(db)
        code, _, err = run([*TUNE, "--db", db], capsys)
        one_line_error(
            code,
            err,
            f"error: --db = '{db}': expected a database file auvtune can write (this one is "
            "read-only)",
            preflight=False,
        )
        assert _state(db) == before
        # reading needs no writing: the ranking of an archived study still prints
        code, out, err = run(["results", "--db", db, "--json"], capsys)
        assert code == 0, err
        assert _state(db)[0] == before[0]  # (SQLite may add its -shm beside it to read)


def test_a_database_in_a_folder_no_one_may_write_is_still_read(capsys, tmp_path):
    """Read-only media: SQLite cannot make the shared-memory file a WAL database needs beside
    it, and the file, with no write-ahead log left, is read as it is."""
    folder = tmp_path / "archive"
    folder.mkdir()
    src = _ours(tmp_path / "x.db")
    code, want, err = run(["results", "--db", src, "--json"], capsys)
    assert code == 0, err
    wal = tmp_path / "x.db-wal"
    assert not wal.exists() or wal.stat().st_size == 0  # every row is in the file itself
    db = folder / "x.db"
    db.write_bytes(src.read_bytes())  # archived alone, as it is copied to other media
    files = [db]
    with _read_only(db), _read_only(folder):
        code, out, err = run(["results", "--db", db, "--json"], capsys)
        assert code == 0, err
        assert out == want
        code, _, err = run([*TUNE, "--db", db], capsys)
        assert code == 2 and "\n" not in err.strip() and err.startswith(f"error: --db = '{db}'")
    assert sorted(folder.iterdir()) == files
    # a write-ahead log beside it: a connection may have the file open, or rows may be in
    # the log only; not read unlocked, but refused in one line
    (folder / "x.db-wal").write_bytes(b"")
    with _read_only(db), _read_only(folder):
        code, _, err = run(["results", "--db", db], capsys)
    one_line_error(
        code,
        err,
        f"--db = '{db}': expected a database file auvtune can open (in a directory it can write)",
        preflight=False,
    )


def test_an_empty_file_is_a_new_database_to_a_writer_and_no_study_to_a_reader(capsys, tmp_path):
    db = tmp_path / "x.db"
    db.touch()
    code, _, err = run(["results", "--db", db], capsys)
    one_line_error(code, err, f"--db = '{db}': no study", preflight=False)
    assert db.stat().st_size == 0  # a reader wrote nothing into it
    code, _, err = run([*TUNE, "--db", db], capsys)
    assert code == 0, err
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    con.close()


def test_databases_written_before_the_schema_version_was_recorded_still_open(tmp_path):
    db = _alter(_ours(tmp_path / "old.db"), "PRAGMA user_version = 0")
    assert search.load_study(db, "s").counts()["complete"]
    again = search.run_study(search.default_config("surge", accuracy=20), db, name="s")
    assert again.stats["evaluated"] == 0


def test_a_schema_cut_short_is_completed_and_extra_tables_are_tolerated(tmp_path):
    db = tmp_path / "x.db"
    con = sqlite3.connect(db)
    ours = SQLiteStore(":memory:")
    create = ours.con.execute("SELECT sql FROM sqlite_master WHERE name = 'studies'").fetchone()
    ours.close()
    con.execute(create[0])  # a creation that stopped after the first table
    con.commit()
    con.close()
    assert search.list_studies(db) == []  # a reader sees no study and changes nothing
    _alter(_ours(db), "CREATE TABLE notes (text TEXT)")  # the user's own table beside ours
    assert search.load_study(db, "s").counts()["candidates"] == 9


def _version_1(path):
    """A database as version 1 wrote it: no p5 or tracking_time column."""
    return _alter(
        _ours(path),
        "ALTER TABLE trials DROP COLUMN p5",
        "ALTER TABLE trials DROP COLUMN tracking_time",
        "DROP TABLE assumption_sets",
        "PRAGMA user_version = 1",
    )


def test_a_version_1_database_is_read_untouched_and_upgraded_by_a_writer(tmp_path):
    db = _version_1(tmp_path / "v1.db")
    before = _state(db)
    st = search.load_study(db, "s")  # a reader: p5 seen as NULL, nothing written
    assert st.counts()["candidates"] == 9 and len(st.best().params) == 2
    key = st.store.keys(st.info.id, 0)[0]
    assert key[4] is None and key[8] is None  # p5, tracking_time
    st.store.close()
    assert _state(db) == before
    again = search.run_study(search.default_config("surge", accuracy=20), db, name="s")
    assert again.stats["evaluated"] == 0  # the same study, resumed
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3
    assert {"p5", "tracking_time"} <= {r[1] for r in con.execute("PRAGMA table_info(trials)")}
    assert "assumption_sets" in {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
    con.close()


def test_a_version_2_database_is_read_untouched_and_gains_the_assumption_sets_table(tmp_path):
    db = _alter(_ours(tmp_path / "v2.db"), "DROP TABLE assumption_sets", "PRAGMA user_version = 2")
    before = _state(db)
    st = search.load_study(db, "s")  # a reader sees the studies, and no assumption set
    assert st.counts()["candidates"] == 9
    assert list(st.store.trials(st.info.id, table="assumption_sets")) == []
    assert st.store.counts(st.info.id, table="assumption_sets")["total"] == 0
    st.store.close()
    assert _state(db) == before
    again = search.run_study(search.default_config("surge", accuracy=20), db, name="s")
    assert again.stats["evaluated"] == 0
    again.store.close()
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert "assumption_sets" in {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
    con.close()


def test_an_old_file_cut_short_is_completed_and_upgraded_in_one_go(tmp_path):
    """A version-0 file without p5 and tracking_time whose runs table is missing: a writer
    completes the tables and adds the columns before its first write."""
    db = _alter(_version_1(tmp_path / "cut.db"), "DROP TABLE runs", "PRAGMA user_version = 0")
    st = search.run_study(search.default_config("surge", accuracy=10), db, name="s2")
    assert st.counts()["complete"]
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert {"p5", "tracking_time"} <= {r[1] for r in con.execute("PRAGMA table_info(trials)")}
    con.close()


def test_a_study_closes_the_database_it_opened_and_only_that(tmp_path):
    db = tmp_path / "s.db"
    cfg = search.default_config("surge", accuracy=20)
    with search.run_study(cfg, db) as st:
        assert st.best() is not None
        assert (tmp_path / "s.db-wal").exists()  # open, in WAL mode
    # the last connection closed: SQLite folded its log into the file and removed it
    assert not (tmp_path / "s.db-wal").exists()
    with search.load_study(db) as again:
        assert again.counts()["complete"]
    assert not (tmp_path / "s.db-wal").exists()
    given = SQLiteStore(db)
    with search.run_study(cfg, given) as st:
        pass
    assert given.con.execute("SELECT COUNT(*) FROM studies").fetchone()[0] == 1  # still open
    given.close()


# ------------------------------------------------- failures met after the file was opened
def _study(store):
    cfg = search.default_config("heading", accuracy=10)
    return store.open_study("s", cfg.to_dict(), cfg.identity(), "v")


def test_a_lock_held_too_long_by_another_program_is_one_line(tmp_path):
    db = tmp_path / "x.db"
    SQLiteStore(db).close()
    other = sqlite3.connect(db, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")
    try:
        st = SQLiteStore(db, timeout=0.2)
        with pytest.raises(StoreError) as exc:
            _study(st)
        st.close()
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert str(exc.value) == (
        f"--db = '{db}': database is locked: expected a database no other program holds "
        "locked for more than 0.2 s (the chunks finished before are kept)"
    )


def test_a_full_disk_mid_sweep_is_one_line_and_keeps_what_was_written(tmp_path):
    """SQLite's page limit stands in for a disk that fills after two chunks of the sweep:
    those two stay whole, and the same sweep resumed (space freed) ends as a whole run."""
    db = tmp_path / "x.db"
    cfg = search.default_config("heading", accuracy=0.5)
    with SQLiteStore(db) as st:

        def fill_the_disk(p):
            if p.done == 1000:  # two chunks committed: room for no third
                pages = st.con.execute("PRAGMA page_count").fetchone()[0]
                st.con.execute(f"PRAGMA max_page_count = {pages + 2}")

        with pytest.raises(StoreError) as exc:
            search.run_study(cfg, st, chunk_size=500, progress=fill_the_disk)
    assert str(exc.value).startswith(f"--db = '{db}': database or disk is full: expected free")
    with SQLiteStore(db, create=False) as st:
        sid = st.studies()[0].id
        assert st.counts(sid)["total"] == 1000
        assert st.chunk_counts(sid, 0)["done"] == 2
    resumed = search.run_study(cfg, db, chunk_size=500)
    assert resumed.stats["resumed_from"] == 1000 and resumed.counts()["complete"]
    assert_same_trials(resumed, search.run_study(cfg, search.MemoryStore(), chunk_size=500))
    resumed.store.close()


def test_a_corrupt_page_or_record_met_while_reading_is_one_line(capsys, tmp_path):
    db = tmp_path / "x.db"
    search.run_study(search.default_config("heading", accuracy=1), db).store.close()
    # a stored configuration that no longer parses (another program wrote it)
    bad = tmp_path / "json.db"
    bad.write_bytes(db.read_bytes())
    _alter(bad, "UPDATE studies SET config = '{not json'")
    code, _, err = run(["results", "--db", bad], capsys)
    one_line_error(code, err, f"--db = '{bad}': a stored study or level record does not parse")
    # random bytes over the trials' pages, past the schema SQLite reads on opening
    data = bytearray(db.read_bytes())
    assert len(data) > 60_000
    data[len(data) // 2 : len(data) // 2 + 8192] = os.urandom(8192)
    broken = tmp_path / "broken.db"
    broken.write_bytes(bytes(data))
    code, _, err = run(["results", "--db", broken, "--csv", tmp_path / "all.csv"], capsys)
    one_line_error(code, err, f"--db = '{broken}'", "expected an intact auvtune results database")


def test_rows_deleted_by_another_tool_are_evaluated_again_on_resume(tmp_path):
    """A chunk marked done whose rows are gone would leave the study incomplete for ever:
    resuming evaluates it again, and the study ends equal to one never touched."""
    db = tmp_path / "x.db"
    cfg = search.default_config("heading", accuracy=2)
    whole = search.run_study(cfg, db, chunk_size=50)
    want = [(t.index, t.params, t.iae) for t in whole.trials()]
    whole.store.close()
    _alter(
        db, "DELETE FROM trials WHERE idx IN (3, 120, 121)", "DELETE FROM trials WHERE idx > 180"
    )
    with SQLiteStore(db, create=False) as st:
        assert not search.Study(st, st.studies()[0]).counts()["complete"]
    notes, seen = [], []
    again = search.run_study(
        cfg, db, chunk_size=50, notice=notes.append, progress=lambda p: seen.append(p)
    )
    assert again.stats["evaluated"] == 50 + 50 + 40  # chunks 0 and 2 and the last one
    assert again.stats["resumed_from"] == 50  # chunk 1, whole: the rows kept
    assert notes == [
        "level 0: 3 chunks marked done had rows missing (deleted outside auvtune?): evaluated "
        "again"
    ]
    assert all(p.done <= p.total and p.level_done <= p.level_total for p in seen[:-1])
    assert seen[-1].done == 190
    assert again.counts()["complete"]
    assert [(t.index, t.params, t.iae) for t in again.trials()] == want
    again.store.close()


def test_a_reader_in_a_snapshot_sees_one_moment_while_a_sweep_writes(capsys, tmp_path):
    """What `results` reads in one snapshot: another connection finishing the sweep
    meanwhile changes neither the counts nor the rows it sees, until the block ends."""
    db = tmp_path / "x.db"
    cfg = search.default_config("heading", accuracy=2)
    with pytest.raises(KeyboardInterrupt):
        search.run_study(cfg, db, chunk_size=50, progress=interrupt_at(1))
    with SQLiteStore(db, create=False) as reader:
        sid = reader.studies()[0].id
        with reader.snapshot():
            assert reader.counts(sid)["total"] == 50
            search.run_study(cfg, db, chunk_size=50).store.close()  # the sweep, finished
            assert reader.counts(sid)["total"] == 50
            assert len(list(reader.trials(sid))) == 50
            assert reader.top(sid, 1000)[-1]["idx"] < 50
        assert reader.counts(sid)["total"] == 190
    code, out, err = run(["results", "--db", db, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["studies"][0]["candidates"] == 190


_FILE_SIZE_LIMIT = """
import os, resource, signal, sys
import numpy as np
from auvtune.store import TRIAL_COLUMNS, LevelInfo, SQLiteStore, StoreError, new_owner
db = sys.argv[1]
st = SQLiteStore(db)
sid = st.open_study("s", {}, "id", "v").id
st.ensure_level(sid, LevelInfo(0, "grid", 1.0, 2000, 0, 2000, {}))
owner = new_owner()
(ch,) = st.claim(sid, 0, owner)
cols = {c: np.zeros(2000) for c in TRIAL_COLUMNS}
cols["status"], cols["reason"] = np.zeros(2000, int), [""] * 2000
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails, not the process
size = max(os.path.getsize(db), os.path.getsize(db + "-wal"))
resource.setrlimit(resource.RLIMIT_FSIZE, (size, resource.RLIM_INFINITY))
try:
    st.write_chunk(sid, ch, owner, np.arange(ch.lo, ch.hi), cols)
except StoreError as exc:
    print(exc)
"""


def test_an_input_output_error_is_one_line_that_says_so(tmp_path):
    """A write the system refuses (a file-size limit here: SQLite's SQLITE_IOERR_WRITE) is
    one line under SQLite's I/O family, with SQLite's words once."""
    import sys

    db = tmp_path / "x.db"
    r = subprocess.run(
        [sys.executable, "-c", _FILE_SIZE_LIMIT, str(db)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    (line,) = r.stdout.splitlines()
    assert line.startswith(f"--db = '{db}': disk I/O error: expected a disk that reads and ")
    assert line.count("disk I/O error") == 1


def test_a_store_used_after_it_was_closed_is_a_programming_error_not_the_files(tmp_path):
    """The one-line refusals are for what the file or its disk does; a store used wrongly is
    a bug to see whole."""
    st = SQLiteStore(tmp_path / "x.db")
    st.close()
    with pytest.raises(sqlite3.ProgrammingError):
        st.studies()
