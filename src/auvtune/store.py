"""Results database of the brute-force search (the paper's step 9, sorted as in step 11).

A *store* holds studies. A study is one search: its full configuration (vehicle,
grid, enumeration, constraints, reference, smoothing, error measure, controller
and engine settings, auvtune version) and one row per evaluated candidate
(*trial*). Trials are grouped in *levels* (level 0 is the grid; refinement adds
levels 1, 2, ...) and, within a level, in *chunks* of consecutive candidate
indices: the unit of work, of claiming and of commit.

The interface is :class:`Store`; :class:`SQLiteStore` (one file, stdlib
``sqlite3``) is the default and :class:`MemoryStore` a second, in-process
backend. Both pass the same contract test suite (``tests/test_store_contract.py``).

Safety rules every backend keeps:

* a chunk's trials and its ``done`` mark are committed together (one
  transaction per chunk, rows inserted in bulk), so an interruption at any
  moment loses at most the chunks in flight and never leaves half a chunk;
* ``(study, level, index)`` is unique: a candidate is never recorded twice;
* a process writes a chunk only while it holds that chunk's claim. Claims of a
  process that is gone (same host, pid no longer alive) or whose lease expired
  are taken over, which is how a run resumes after ``kill -9`` and how several
  processes cooperate on one study;
* every run is recorded with its time: the commit of a chunk also records the
  time its run has taken so far, so a run that ends without a word (``kill
  -9``) keeps the time its committed chunks account for; the next process
  that opens the study marks it ``lost`` (:data:`RUN_STATES`).

:class:`SQLiteStore` opens only its own files: a file that is not SQLite, an
SQLite file with other tables, one written by a newer schema
(:data:`SCHEMA_VERSION`) or, to write, a read-only file, is refused as one
line before anything in it is touched.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import functools
import inspect
import json
import math
import os
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .control import Status
from .errors import AuvtuneError, StudyMismatchError
from .validation import InstanceOf, Options, PathLike, check, invalid

#: Columns of a trial row besides (study, level, index), in storage order.
#: p1..p5 are the design parameters in the order of
#: :data:`auvtune.simulation.PARAM_NAMES` (unused ones are NULL; p5 holds the lag-aware
#: diving design's fifth eigenvalue). The thrust
#: figures are over the five thrusters: the largest peak |f_i|, the summed total
#: variation and the summed integral of f_i^2. A subsystem drives the thrusters
#: through one force F with f_i = a_i F (the allocation column recorded in the
#: study's configuration), so each thruster's figure follows from these.
TRIAL_COLUMNS = (
    "p1",
    "p2",
    "p3",
    "p4",
    "p5",
    "eta",
    "phi",
    "omega_o",
    "tracking_time",
    "sae",
    "iae",
    "responsiveness",
    "normalised_responsiveness",
    "excluded_samples",
    "status",
    "reason",
    "thrust_peak",
    "thrust_tv",
    "thrust_int_sq",
)
STATUS_TEXT = {int(s): s.text for s in Status}  # the status column's values
#: The columns that identify a candidate within a level (Store.keys).
KEY_COLUMNS = ("p1", "p2", "p3", "p4", "p5", "eta", "phi", "omega_o", "tracking_time")
#: How many design parameters a trial row holds (p1..p5).
MAX_PARAMS = 5
ERROR_COLUMN = {"sum": "sae", "integral": "iae"}
#: The trial column of each thrust effort measure (scenarios.EFFORTS).
EFFORT_COLUMN = {"int_sq": "thrust_int_sq", "tv": "thrust_tv"}
#: The columns of a row of ``assumption_sets``: one set of a search of the assumptions a
#: paper leaves open (:mod:`auvtune.report.explain`), as JSON (name -> value), its distance
#: to the paper's figures, and ``ok`` when every figure of it was computed or ``partial``
#: when some (a run that diverged, a mass that leaves no vehicle) count as a penalty.
SET_COLUMNS = ("assumptions", "distance", "status")
#: The tables of evaluated candidates: a study of controllers writes ``trials``, a search of
#: assumptions ``assumption_sets``; the chunks, levels and runs of both are the same.
TABLES = {"trials": TRIAL_COLUMNS, "assumption_sets": SET_COLUMNS}
TABLE = Options(*TABLES)
#: The statuses a table's rows take, in the order :meth:`Store.counts` lists them.
TABLE_STATUSES = {
    "trials": ("ok", "design-failed", "diverged", "pruned"),
    "assumption_sets": ("ok", "partial"),
}
#: The column a ranking sorts by, per table (trials: only the ``ok`` ones are ranked).
RANK_BY = {
    "trials": Options(*ERROR_COLUMN.values(), desc="sae or iae"),
    "assumption_sets": Options("distance"),
}
#: Seconds a claim stays valid without a write from its owner (other hosts,
#: or a pid reused on this host). Claims of dead local processes go at once.
DEFAULT_LEASE = 600.0
#: What a run's ``state`` says: still ``running``; ended ``complete``; stopped by a
#: signal (Ctrl-C, SIGTERM) as ``interrupted``, or by an error as ``failed``, each with
#: its time so far; ``lost``: its process died without a word (kill -9) and a later
#: process found it gone, keeping the time up to its last committed chunk.
RUN_STATES = ("running", "complete", "interrupted", "failed", "lost")


class StoreError(AuvtuneError):
    """The database cannot be used (unreadable, locked for too long, inconsistent)."""


@dataclasses.dataclass(frozen=True)
class StudyInfo:
    """A study's record: id, name, configuration (as a dict) and its identity hash."""

    id: int
    name: str
    identity: str
    config: dict
    version: str
    created: float


@dataclasses.dataclass(frozen=True)
class LevelInfo:
    """One level of a study: the grid (0) or a refinement level."""

    level: int
    kind: str  # "grid", "refine" or "exhaustive"
    accuracy: float
    count: int
    excluded: int
    chunk_size: int
    info: dict

    @property
    def n_chunks(self) -> int:
        return -(-self.count // self.chunk_size) if self.count else 0


@dataclasses.dataclass(frozen=True)
class Chunk:
    level: int
    chunk: int
    lo: int
    hi: int


def new_owner() -> str:
    """A claim owner token: ``host:pid:random``."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def owner_alive(owner: str) -> bool:
    """Whether the process behind ``owner`` may still be running.

    Only a process on this host can be checked; one on another host counts as
    alive until its lease expires.
    """
    try:
        host, pid, _ = owner.rsplit(":", 2)
        pid = int(pid)
    except ValueError:
        return False
    if host != socket.gethostname():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run_gone(owner: str, started: float, seconds: float | None, now: float) -> bool:
    """Whether a run still recorded as running has no process behind it any more.

    Its owner is dead (:func:`owner_alive`), or it has not committed a chunk for
    longer than a lease (another host, or a pid reused here), as for its claims.
    ``started + seconds`` is the time of its last commit.
    """
    return not owner_alive(owner) or started + (seconds or 0.0) + DEFAULT_LEASE < now


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def config_diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted paths where two configurations differ (for the mismatch message)."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "<absent>"), new.get(key, "<absent>")
        path = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, path + ".")
        elif _canonical(a) != _canonical(b):
            out.append(path)
    return out


#: Order in which differences are reported (the most telling first).
_DIFF_ORDER = (
    "subsystem",
    "grid",
    "refine",
    "reference",
    "objective",
    "controller",
    "engine",
    "vehicle",
    "auvtune_version",
    "allocation",
)
#: Notes that do not change the trials and so never make two studies differ.
_NOT_IDENTITY = ("description", "table2")


def mismatch_error(name: str, where: str, old: dict, new: dict) -> StudyMismatchError:
    """The error for study ``name`` asked with configuration ``new`` but stored with ``old``.

    It names the most telling difference first (the grid before the engine, ...).
    """

    def rank(path):
        top = path.split(".")[0]
        return (_DIFF_ORDER.index(top) if top in _DIFF_ORDER else len(_DIFF_ORDER), path)

    diff = sorted(
        (p for p in config_diff(old, new) if p.split(".")[0] not in _NOT_IDENTITY), key=rank
    )
    diff = diff or ["identity"]
    first = diff[0]

    def get(d):
        for part in first.split("."):
            d = d.get(part, "<absent>") if isinstance(d, dict) else "<absent>"
        s = repr(d)
        return s if len(s) <= 60 else s[:57] + "..."

    more = (
        f" (and {len(diff) - 1} more: {', '.join(diff[1:4])}{', ...' if len(diff) > 4 else ''})"
        if len(diff) > 1
        else ""
    )
    return StudyMismatchError(
        f"study {name!r} in {where}: {first} = {get(new)} requested but {get(old)} stored{more}: "
        "expected the configuration the study was created with (use another --study name or --db)"
    )


class Store(abc.ABC):
    """Interface of a results store. See the module docstring for the rules."""

    where: str = "<store>"

    # -- studies -------------------------------------------------------------
    @abc.abstractmethod
    def open_study(self, name: str, config: dict, identity: str, version: str) -> StudyInfo:
        """Create the study, or return it if it exists with the same identity.

        Opening an existing study marks its runs whose process is gone
        (:func:`run_gone`) ``lost``: ``evaluated`` becomes the candidates of
        the chunks they committed and ``finished`` their last commit; their
        ``seconds`` (the time up to that commit) are kept.

        Raises
        ------
        StudyMismatchError
            The name is taken by a study with another configuration.
        """

    @abc.abstractmethod
    def get_study(self, name: str) -> StudyInfo | None:
        """The study called ``name`` or ``None``."""

    @abc.abstractmethod
    def studies(self) -> list[StudyInfo]:
        """Every study, oldest first."""

    # -- levels and chunks -----------------------------------------------------
    @abc.abstractmethod
    def ensure_level(self, study: int, level: LevelInfo) -> LevelInfo:
        """Create a level with all its chunks 'todo', or return the stored one.

        A stored level wins (its chunk size is kept on resume); a stored level
        with another kind, accuracy or count raises :class:`StoreError`. A stored chunk
        marked done whose rows are not all there (deleted by another tool) is 'todo'
        again, so that resuming evaluates it again.
        """

    @abc.abstractmethod
    def levels(self, study: int) -> list[LevelInfo]:
        """Levels of a study in order."""

    @abc.abstractmethod
    def claim(
        self, study: int, level: int, owner: str, n: int = 1, lease: float = DEFAULT_LEASE
    ) -> list[Chunk]:
        """Claim up to ``n`` chunks: 'todo' ones first, then stale claims of others."""

    @abc.abstractmethod
    def release(self, study: int, owner: str) -> int:
        """Give back every chunk ``owner`` claimed but did not write; returns how many."""

    @abc.abstractmethod
    def write_chunk(
        self,
        study: int,
        chunk: Chunk,
        owner: str,
        idx: np.ndarray,
        cols: dict,
        lease: float = DEFAULT_LEASE,
        table: str = "trials",
    ) -> bool:
        """Record a chunk's rows (``cols``: the columns of :data:`TABLES` ``[table]``) and
        mark it done, atomically.

        In the same commit, the run begun by ``owner`` (if any) records the
        seconds since it started, so its time survives a crash; a run marked
        ``lost`` while its process was in fact alive is ``running`` again.
        Returns ``False`` (and writes nothing) when ``owner`` no longer holds
        the claim (it went stale and another process took it over).
        """

    @abc.abstractmethod
    def chunk_counts(self, study: int, level: int) -> dict[str, int]:
        """``{"todo": .., "claimed": .., "done": ..}`` for a level."""

    @abc.abstractmethod
    def written(self, study: int, owner: str) -> int:
        """The candidates of the chunks ``owner`` wrote (done) on ``study``, every level:
        what its run evaluated, counted from what is stored (a run that ends, or one found
        lost)."""

    def holders(self, study: int, level: int) -> dict[str, tuple[int, float]]:
        """The claims of a level by owner: ``{owner: (chunks, lease)}``, ``lease`` the
        latest time (epoch seconds) its claims run to. A backend without it answers ``{}``
        (a run waiting for another's claims then waits without saying whose)."""
        return {}

    # -- runs --------------------------------------------------------------------
    @abc.abstractmethod
    def begin_run(self, study: int, owner: str, executor: str) -> int:
        """Record the start of a run (one process working on a study)."""

    @abc.abstractmethod
    def end_run(self, run: int, evaluated: int, seconds: float, state: str) -> None:
        """Record the end of a run: ``state`` is one of :data:`RUN_STATES` but ``running``."""

    @abc.abstractmethod
    def runs(self, study: int) -> list[dict]:
        """The runs of a study, oldest first (owner, executor, started, finished,
        evaluated, seconds, state)."""

    # -- queries -----------------------------------------------------------------
    @abc.abstractmethod
    def top(
        self,
        study: int,
        k: int,
        by: str = "sae",
        level: int | None = None,
        table: str = "trials",
    ) -> list[dict]:
        """The ``k`` best rows sorted ascending by ``by`` (step 11), ties by level, index:
        the ok trials, or any assumption set (``by="distance"``)."""

    @abc.abstractmethod
    def counts(
        self, study: int, level: int | None = None, table: str = "trials"
    ) -> dict[str, int]:
        """Number of rows per status (:data:`TABLE_STATUSES`) and ``total``."""

    @abc.abstractmethod
    def trials(
        self, study: int, level: int | None = None, table: str = "trials"
    ) -> Iterator[dict]:
        """Every row of ``table``, by level then index (streamed, bounded memory)."""

    @abc.abstractmethod
    def keys(self, study: int, level: int) -> list[tuple]:
        """``(p1, .., p5, eta, phi, omega_o, tracking_time)`` of every trial of a level (None where
        empty), in no particular order: what a refinement skips as already evaluated."""

    def close(self) -> None:  # pragma: no cover - trivial
        """Release what the store holds (a connection); by default it holds nothing."""
        return None

    @contextlib.contextmanager
    def snapshot(self):
        """Reads inside see the store as it was when the block began, whatever another
        process writes meanwhile (a ranking and its counts that agree while a sweep runs).
        Nothing may be written inside. By default reads are consistent already."""
        yield self

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _check_by(by: str, table: str) -> str:
    return check("by", by, RANK_BY[check("table", table, TABLE)])


def _check_end_state(state: str) -> str:
    return check("state", state, Options(*RUN_STATES[1:]))


def _chunk_indices(chunk: Chunk, idx) -> np.ndarray:
    """The candidate indices written for ``chunk``: every index of its range, no other."""
    idx = np.asarray(idx, np.int64)
    if len(idx) != chunk.hi - chunk.lo or (
        len(idx) and (idx.min() < chunk.lo or idx.max() >= chunk.hi)
    ):
        raise StoreError(
            f"chunk {chunk.chunk}: {len(idx)} indices given: expected [{chunk.lo}, {chunk.hi})"
        )
    return idx


def _row_lists(idx: np.ndarray, cols: dict, table: str = "trials") -> list[list]:
    """Column lists ready for binding: NaN/inf become NULL, a trial's status becomes text."""
    out = [np.asarray(idx, np.int64).tolist()]
    for c in TABLES[check("table", table, TABLE)]:
        a = cols[c]
        if c == "status" and table == "trials":
            out.append([STATUS_TEXT[int(s)] for s in np.asarray(a)])
        elif c == "reason":
            out.append(list(a))
        elif c in ("assumptions", "status"):
            out.append([str(x) for x in a])
        else:
            a = np.asarray(a, np.float64)
            # SQLite stores NaN as NULL; infinities (failed candidates) must go too
            out.append(np.where(np.isfinite(a), a, np.nan).tolist())
    return out


def _none_nan(v):
    return None if isinstance(v, float) and math.isnan(v) else v


# ============================================================================ SQLite
_SCHEMA = """
CREATE TABLE IF NOT EXISTS studies (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    identity TEXT NOT NULL,
    config TEXT NOT NULL,
    version TEXT NOT NULL,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS levels (
    study_id INTEGER NOT NULL REFERENCES studies(id),
    level INTEGER NOT NULL,
    kind TEXT NOT NULL,
    accuracy REAL NOT NULL,
    count INTEGER NOT NULL,
    excluded INTEGER NOT NULL,
    chunk_size INTEGER NOT NULL,
    info TEXT NOT NULL,
    PRIMARY KEY (study_id, level)
);
CREATE TABLE IF NOT EXISTS chunks (
    study_id INTEGER NOT NULL,
    level INTEGER NOT NULL,
    chunk INTEGER NOT NULL,
    lo INTEGER NOT NULL,
    hi INTEGER NOT NULL,
    state TEXT NOT NULL,
    owner TEXT,
    lease REAL,
    PRIMARY KEY (study_id, level, chunk)
);
CREATE INDEX IF NOT EXISTS chunks_state ON chunks (study_id, level, state);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    study_id INTEGER NOT NULL,
    owner TEXT NOT NULL,
    executor TEXT NOT NULL,
    started REAL NOT NULL,
    finished REAL,
    evaluated INTEGER,
    seconds REAL,
    state TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS trials (
    study_id INTEGER NOT NULL,
    level INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    p1 REAL, p2 REAL, p3 REAL, p4 REAL, p5 REAL,
    eta REAL, phi REAL, omega_o REAL, tracking_time REAL,
    sae REAL, iae REAL,
    responsiveness REAL, normalised_responsiveness REAL, excluded_samples INTEGER,
    status TEXT NOT NULL, reason TEXT,
    thrust_peak REAL, thrust_tv REAL, thrust_int_sq REAL,
    UNIQUE (study_id, level, idx)
);
CREATE TABLE IF NOT EXISTS assumption_sets (
    study_id INTEGER NOT NULL,
    level INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    assumptions TEXT NOT NULL,
    distance REAL,
    status TEXT NOT NULL,
    UNIQUE (study_id, level, idx)
);
"""
_INSERT = {
    t: f"INSERT INTO {t} (study_id, level, idx, {', '.join(c)}) VALUES "
    f"({', '.join(['?'] * (len(c) + 3))})"
    for t, c in TABLES.items()
}
#: The layout of :data:`_SCHEMA`, recorded in the file's ``PRAGMA user_version``. Files
#: written before the version was recorded hold 0 and the layout of version 1, which had
#: neither p5 nor tracking_time (:data:`ADDED`): a writer adds them
#: (:meth:`SQLiteStore._upgrade`), a reader sees them as NULL. Version 3 added the table
#: ``assumption_sets`` (:data:`ADDED_TABLES`): a writer creates it, a reader of an older
#: file sees it empty.
SCHEMA_VERSION = 3
#: The trial columns version 2 added.
ADDED = ("p5", "tracking_time")
#: The tables version 3 added.
ADDED_TABLES = ("assumption_sets",)
#: What is refused, by SQLite's error name, as the ``expected`` part of the message.
_SQLITE_REFUSALS = {
    "SQLITE_NOTADB": "an auvtune results database (this file is not SQLite)",
    "SQLITE_CORRUPT": "an auvtune results database (this SQLite file is corrupt)",
    "SQLITE_READONLY": "a database file auvtune can write (this one is read-only)",
    "SQLITE_CANTOPEN": "a database file auvtune can open (in a directory it can write)",
    "SQLITE_PERM": "a database file auvtune may open",
}


def _table_statement(table: str) -> str:
    """The ``CREATE TABLE`` statement of ``table`` in :data:`_SCHEMA`."""
    return next(st for st in _SCHEMA.split(";") if f" EXISTS {table} (" in st).strip()


@functools.cache
def _schema_tables() -> dict[str, set[str]]:
    """Table -> columns of :data:`_SCHEMA` (read from SQLite itself, so never out of step)."""
    con = sqlite3.connect(":memory:")
    try:
        con.executescript(_SCHEMA)
        return _tables(con)
    finally:
        con.close()


def _tables(con: sqlite3.Connection) -> dict[str, set[str]]:
    """Table -> columns of a database, SQLite's own tables left out."""
    names = [
        r[0]
        for r in con.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"
        )
    ]
    return {
        n: {r[0] for r in con.execute("SELECT name FROM pragma_table_info(?)", (n,))}
        for n in names
    }


def _foreign(tables: dict[str, set[str]], version: int) -> str | None:
    """Why a database is not one this version may use (the ``expected`` part), or None.

    Ours: no table yet, or every table of :data:`_SCHEMA` that it has with at
    least our columns (a schema cut short at creation is completed), and a
    schema version no newer than :data:`SCHEMA_VERSION`.
    """
    if version > SCHEMA_VERSION:
        return (
            f"a results database of schema version {SCHEMA_VERSION} or older (this one is "
            f"version {version}: written by a newer auvtune)"
        )
    ours = _schema_tables()
    shared = [t for t in ours if t in tables]
    if tables and (not shared or any(not ours[t] <= tables[t] for t in shared)):
        found = sorted(tables)
        listed = ", ".join(found[:5]) + (", ..." if len(found) > 5 else "")
        return f"an auvtune results database (this SQLite file's tables are not ours: {listed})"
    return None


def _writable(path: Path) -> bool:
    return os.access(path, os.W_OK)


def check_database_path(path: str | Path, create: bool = True) -> None:
    """Refuse a database path that cannot serve, before anything is run or written.

    A writer (``create``) needs an existing, writable file or a writable directory
    to create it in; a reader needs the file. What the file holds is checked when
    it is opened (:class:`SQLiteStore`).

    Raises
    ------
    ValidationError
        One line naming ``--db``, the path and what was expected.
    """
    if str(path) == ":memory:":
        return
    p = Path(path)
    if not create and not p.exists():
        raise invalid("--db", str(p), "an existing results database (not found)")
    if p.exists() and p.is_dir():
        raise invalid("--db", str(p), "a database file (this is a directory)")
    if not p.parent.exists():
        raise invalid("--db", str(p), f"a file in an existing directory ('{p.parent}' is not one)")
    if create and p.exists() and not _writable(p):
        raise invalid("--db", str(p), _SQLITE_REFUSALS["SQLITE_READONLY"])
    if create and not p.exists() and not _writable(p.parent):
        raise invalid("--db", str(p), f"a file in a writable directory ('{p.parent}' is not)")


class SQLiteStore(Store):
    """One SQLite file (stdlib ``sqlite3``), WAL mode.

    WAL lets readers (``auvtune results``) run while a sweep writes, and
    ``synchronous=NORMAL`` keeps every committed chunk through a process crash
    (kill -9); only a power cut can lose the last commits. Writers serialise
    on ``BEGIN IMMEDIATE`` with a busy timeout, so several processes can work
    on one file.

    Parameters
    ----------
    path : str or Path
        The database file (created if missing) or ``":memory:"``.
    timeout : float
        Seconds to wait for another writer's lock before giving up.
    create : bool
        A writer: create the file and its tables if missing. False: a reader; the
        file must exist and nothing is written to it (without auvtune's tables, it
        holds no study).

    Raises
    ------
    ValidationError
        The file is not one auvtune may use (see the module docstring), as one
        line naming ``--db``, the path and what was expected.
    """

    def __init__(self, path: str | Path, timeout: float = 60.0, create: bool = True):
        self.path = str(path)
        self.where = self.path
        self.timeout = float(timeout)
        self._lock = threading.RLock()
        self._writing = False  # a transaction of _tx is open
        check_database_path(self.path, create)
        self.con = None
        try:
            self.con = sqlite3.connect(
                self.path, timeout=timeout, isolation_level=None, check_same_thread=False
            )
            try:
                # read what the file holds before anything could write to it
                tables = _tables(self.con)
            except sqlite3.OperationalError as exc:
                if not self._archived(exc, create):
                    raise
                # a WAL file on read-only media: SQLite cannot make the shared-memory file
                # beside it, but with no write-ahead log the file alone holds every row and
                # is read as it is
                self.con.close()
                self.con = sqlite3.connect(
                    Path(self.path).resolve().as_uri() + "?immutable=1",
                    uri=True,
                    isolation_level=None,
                    check_same_thread=False,
                )
                tables = _tables(self.con)
            version = self.con.execute("PRAGMA user_version").fetchone()[0]
            # an older layout: the same but for (some of) the columns version 2 added
            missing = [c for c in ADDED if c not in tables.get("trials", ADDED)]
            old = bool(missing) and version <= SCHEMA_VERSION
            if old:
                tables["trials"] = tables["trials"] | set(ADDED)
            problem = _foreign(tables, version)
            if problem:
                raise invalid("--db", self.path, problem)
            complete = set(_schema_tables()) <= set(tables)
            # an older file lacks only the tables later versions added
            older = set(_schema_tables()) - set(ADDED_TABLES) <= set(tables)
            # a reader of a file without our tables (empty) sees no study and writes nothing
            self._empty = not older and not create
            if create:
                self.con.execute("PRAGMA journal_mode=WAL")
                if not complete:  # a schema cut short: its tables completed
                    self._create_schema()
                if old:  # an older layout's trials table gets version 2's columns
                    self._upgrade()
            else:
                if old:
                    # a temporary view shadows the file's table in this connection only:
                    # the reader writes nothing and sees the added columns as NULL
                    nulls = ", ".join(f"NULL AS {c}" for c in missing)
                    self.con.execute(
                        f"CREATE TEMP VIEW trials AS SELECT *, {nulls} FROM main.trials"
                    )
                if older and not complete:  # and the added tables, empty, likewise
                    for t in ADDED_TABLES:
                        if t not in tables:
                            self.con.execute(
                                _table_statement(t).replace(" TABLE ", " TEMP TABLE ", 1)
                            )
            self.con.execute("PRAGMA synchronous=NORMAL")
        except sqlite3.DatabaseError as exc:
            self.close()
            expected = _SQLITE_REFUSALS.get(
                getattr(exc, "sqlite_errorname", ""), f"an auvtune results database ({exc})"
            )
            raise invalid("--db", self.path, expected) from None
        except BaseException:
            self.close()
            raise

    def _archived(self, exc: sqlite3.OperationalError, create: bool) -> bool:
        """Whether a reader's failure to open is a file on read-only media, complete in
        itself: SQLite could not make its companions beside it, no write-ahead log is there
        (so no connection has it open), and nobody may write its folder (a read-only file
        system, or a folder without write permission for anyone, or one even root cannot
        write), so no sweep can start on it while it is read unlocked."""
        if create or getattr(exc, "sqlite_errorname", "") != "SQLITE_CANTOPEN":
            return False
        if os.path.exists(self.path + "-wal"):
            return False
        folder = os.path.dirname(os.path.abspath(self.path))
        try:
            if os.statvfs(folder).f_flag & os.ST_RDONLY:
                return True
            if not os.stat(folder).st_mode & 0o222:
                return True
        except OSError:
            return False
        return os.geteuid() == 0 and not os.access(folder, os.W_OK)

    def _create_schema(self) -> None:
        """The tables and the schema version, in one transaction: never half a schema."""
        with self._tx() as c:
            # CREATE ... IF NOT EXISTS is idempotent, so racing creators are harmless
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    c.execute(statement)
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def _upgrade(self) -> None:
        """A version-1 file to version 2 (the columns :data:`ADDED`), in one transaction."""
        with self._tx() as c:
            have = {r[0] for r in c.execute("SELECT name FROM pragma_table_info('trials')")}
            for col in ADDED:
                if col not in have:  # another writer may have upgraded it meanwhile
                    c.execute(f"ALTER TABLE trials ADD COLUMN {col} REAL")
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    # a transaction that takes the write lock at once (no upgrade deadlocks)
    class _Tx:
        def __init__(self, store, immediate=True):
            self.s, self.immediate = store, immediate

        def __enter__(self):
            self.s._lock.acquire()
            try:
                if self.s.con.in_transaction and self.s._writing:
                    # one an interrupt left open between its last statement and its COMMIT
                    # (Ctrl-C raises between any two instructions): unfinished, so undone,
                    # as a crash would leave it, before the clean-up writes
                    self.s.con.execute("ROLLBACK")
                self.s.con.execute("BEGIN IMMEDIATE" if self.immediate else "BEGIN")
                self.s._writing = True
            except BaseException:
                # an interrupt just after BEGIN must not leave the transaction open
                try:
                    if self.s.con.in_transaction:
                        self.s.con.execute("ROLLBACK")
                finally:
                    self.s._lock.release()
                raise
            return self.s.con

        def __exit__(self, et, ev, tb):
            try:
                if et is None:
                    self.s.con.execute("COMMIT")
                elif self.s.con.in_transaction:  # a full disk has SQLite roll back itself
                    self.s.con.execute("ROLLBACK")
                self.s._writing = False
            finally:
                self.s._lock.release()
            return False

    def _tx(self, immediate=True):
        return SQLiteStore._Tx(self, immediate)

    @contextlib.contextmanager
    def snapshot(self):
        # one read transaction: in WAL mode its first read fixes what every later read sees
        with self._lock:
            if self.con.in_transaction:
                yield self
                return
            try:  # from BEGIN on: an interrupt anywhere after it still ends the transaction
                try:
                    self.con.execute("BEGIN")
                    self.con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
                except sqlite3.DatabaseError as exc:
                    raise _refusal(self, exc) from None
                yield self
            finally:
                # a read transaction holds nothing to keep: ending it cannot lose a row, and
                # a failure to end it must not hide the failure that ended the block
                with contextlib.suppress(sqlite3.DatabaseError):
                    if self.con.in_transaction:
                        self.con.execute("ROLLBACK")

    def close(self) -> None:
        if self.con is None:
            return
        try:
            self.con.close()
        except sqlite3.Error:  # pragma: no cover
            pass

    # -- studies -------------------------------------------------------------
    def _info(self, row) -> StudyInfo:
        return StudyInfo(row[0], row[1], row[2], json.loads(row[3]), row[4], row[5])

    def open_study(self, name, config, identity, version):
        with self._tx() as c:
            row = c.execute(
                "SELECT id, name, identity, config, version, created FROM studies WHERE name = ?",
                (name,),
            ).fetchone()
            if row is None:
                c.execute(
                    "INSERT INTO studies (name, identity, config, version, created) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (name, identity, _canonical(config), version, time.time()),
                )
                row = c.execute(
                    "SELECT id, name, identity, config, version, created FROM studies "
                    "WHERE name = ?",
                    (name,),
                ).fetchone()
            elif row[2] == identity:
                self._mark_lost(c, row[0])
        info = self._info(row)
        if info.identity != identity:
            raise mismatch_error(name, self.where, info.config, config)
        return info

    @staticmethod
    def _mark_lost(c, study: int) -> None:
        now = time.time()
        for run, owner, started, seconds in c.execute(
            "SELECT id, owner, started, seconds FROM runs "
            "WHERE study_id = ? AND state = 'running'",
            (study,),
        ).fetchall():
            if run_gone(owner, started, seconds, now):
                c.execute(
                    "UPDATE runs SET state = 'lost', evaluated = ?, finished = ? WHERE id = ?",
                    (SQLiteStore._written(c, study, owner), started + (seconds or 0.0), run),
                )

    @staticmethod
    def _written(c, study: int, owner: str) -> int:
        (n,) = c.execute(
            "SELECT COALESCE(SUM(hi - lo), 0) FROM chunks "
            "WHERE study_id = ? AND owner = ? AND state = 'done'",
            (study, owner),
        ).fetchone()
        return int(n)

    def written(self, study, owner):
        return self._written(self.con, study, owner)

    def get_study(self, name):
        if self._empty:
            return None
        row = self.con.execute(
            "SELECT id, name, identity, config, version, created FROM studies WHERE name = ?",
            (name,),
        ).fetchone()
        return None if row is None else self._info(row)

    def studies(self):
        if self._empty:
            return []
        rows = self.con.execute(
            "SELECT id, name, identity, config, version, created FROM studies ORDER BY id"
        ).fetchall()
        return [self._info(r) for r in rows]

    # -- levels ----------------------------------------------------------------
    @staticmethod
    def _level(row) -> LevelInfo:
        return LevelInfo(row[0], row[1], row[2], row[3], row[4], row[5], json.loads(row[6]))

    def ensure_level(self, study, level):
        with self._tx() as c:
            row = c.execute(
                "SELECT level, kind, accuracy, count, excluded, chunk_size, info FROM levels "
                "WHERE study_id = ? AND level = ?",
                (study, level.level),
            ).fetchone()
            if row is None:
                c.execute(
                    "INSERT INTO levels VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        study,
                        level.level,
                        level.kind,
                        level.accuracy,
                        level.count,
                        level.excluded,
                        level.chunk_size,
                        _canonical(level.info),
                    ),
                )
                cs = level.chunk_size
                c.executemany(
                    "INSERT INTO chunks VALUES (?, ?, ?, ?, ?, 'todo', NULL, NULL)",
                    (
                        (study, level.level, j, j * cs, min((j + 1) * cs, level.count))
                        for j in range(level.n_chunks)
                    ),
                )
                return level
            stored = self._level(row)
            _check_level(self.where, stored, level)
            self._redo_emptied(c, study, level.level)
        return stored

    @staticmethod
    def _redo_emptied(c, study: int, level: int) -> None:
        """Chunks marked done whose rows are not all there (rows deleted by another tool)
        go back to 'todo', their remaining rows removed, so that resuming does them again
        (a study's rows are in one table: the one that holds any)."""
        (done,) = c.execute(
            "SELECT COALESCE(SUM(hi - lo), 0) FROM chunks "
            "WHERE study_id = ? AND level = ? AND state = 'done'",
            (study, level),
        ).fetchone()
        have = sum(
            c.execute(
                f"SELECT COUNT(*) FROM {t} WHERE study_id = ? AND level = ?", (study, level)
            ).fetchone()[0]
            for t in TABLES
        )
        if have >= done:
            return
        held = [
            t
            for t in TABLES
            if c.execute(f"SELECT 1 FROM {t} WHERE study_id = ? LIMIT 1", (study,)).fetchone()
        ]
        t = held[0] if held else "trials"
        short = c.execute(
            "SELECT ch.chunk, ch.lo, ch.hi FROM chunks ch WHERE ch.study_id = ? AND "
            f"ch.level = ? AND ch.state = 'done' AND (SELECT COUNT(*) FROM {t} r "
            "WHERE r.study_id = ch.study_id AND r.level = ch.level "
            "AND r.idx >= ch.lo AND r.idx < ch.hi) < ch.hi - ch.lo",
            (study, level),
        ).fetchall()
        for chunk, lo, hi in short:
            c.execute(
                f"DELETE FROM {t} WHERE study_id = ? AND level = ? AND idx >= ? AND idx < ?",
                (study, level, lo, hi),
            )
            c.execute(
                "UPDATE chunks SET state = 'todo', owner = NULL, lease = NULL "
                "WHERE study_id = ? AND level = ? AND chunk = ?",
                (study, level, chunk),
            )

    def levels(self, study):
        rows = self.con.execute(
            "SELECT level, kind, accuracy, count, excluded, chunk_size, info FROM levels "
            "WHERE study_id = ? ORDER BY level",
            (study,),
        ).fetchall()
        return [self._level(r) for r in rows]

    # -- chunks ------------------------------------------------------------------
    def claim(self, study, level, owner, n=1, lease=DEFAULT_LEASE):
        now = time.time()
        with self._tx() as c:
            rows = c.execute(
                "SELECT chunk, lo, hi FROM chunks WHERE study_id = ? AND level = ? "
                "AND state = 'todo' ORDER BY chunk LIMIT ?",
                (study, level, n),
            ).fetchall()
            if len(rows) < n:
                for chunk, lo, hi, other, until in c.execute(
                    "SELECT chunk, lo, hi, owner, lease FROM chunks "
                    "WHERE study_id = ? AND level = ? "
                    "AND state = 'claimed' AND owner != ? ORDER BY chunk",
                    (study, level, owner),
                ).fetchall():
                    if len(rows) >= n:
                        break
                    if until < now or not owner_alive(other):
                        rows.append((chunk, lo, hi))
            c.executemany(
                "UPDATE chunks SET state = 'claimed', owner = ?, lease = ? "
                "WHERE study_id = ? AND level = ? AND chunk = ?",
                [(owner, now + lease, study, level, r[0]) for r in rows],
            )
        return [Chunk(level, r[0], r[1], r[2]) for r in rows]

    def release(self, study, owner):
        with self._tx() as c:
            cur = c.execute(
                "UPDATE chunks SET state = 'todo', owner = NULL, lease = NULL "
                "WHERE study_id = ? AND owner = ? AND state = 'claimed'",
                (study, owner),
            )
            return cur.rowcount

    def write_chunk(self, study, chunk, owner, idx, cols, lease=DEFAULT_LEASE, table="trials"):
        idx = _chunk_indices(chunk, idx)
        lists = _row_lists(idx, cols, table)
        n = len(idx)
        head = [study] * n, [chunk.level] * n
        rows = zip(*head, *lists)
        try:
            with self._tx() as c:
                cur = c.execute(
                    "UPDATE chunks SET state = 'done', lease = NULL "
                    "WHERE study_id = ? AND level = ? "
                    "AND chunk = ? AND state = 'claimed' AND owner = ?",
                    (study, chunk.level, chunk.chunk, owner),
                )
                if cur.rowcount != 1:
                    raise _LostClaim
                c.executemany(_INSERT[table], rows)
                now = time.time()
                c.execute(
                    "UPDATE chunks SET lease = ? "
                    "WHERE study_id = ? AND owner = ? AND state = 'claimed'",
                    (now + lease, study, owner),
                )
                c.execute(
                    "UPDATE runs SET seconds = ? - started, state = 'running' "
                    "WHERE study_id = ? AND owner = ? AND state IN ('running', 'lost')",
                    (now, study, owner),
                )
        except _LostClaim:
            return False
        except sqlite3.IntegrityError as exc:
            raise StoreError(
                f"{self.where}: chunk {chunk.chunk} of level {chunk.level}: {exc}: "
                "expected every candidate to be recorded once"
            ) from None
        return True

    def chunk_counts(self, study, level):
        out = {"todo": 0, "claimed": 0, "done": 0}
        for state, n in self.con.execute(
            "SELECT state, COUNT(*) FROM chunks WHERE study_id = ? AND level = ? GROUP BY state",
            (study, level),
        ):
            out[state] = n
        return out

    def holders(self, study, level):
        return {
            o: (n, until)
            for o, n, until in self.con.execute(
                "SELECT owner, COUNT(*), MAX(lease) FROM chunks WHERE study_id = ? "
                "AND level = ? AND state = 'claimed' GROUP BY owner ORDER BY owner",
                (study, level),
            )
        }

    # -- runs --------------------------------------------------------------------
    def begin_run(self, study, owner, executor):
        with self._tx() as c:
            cur = c.execute(
                "INSERT INTO runs (study_id, owner, executor, started, state) "
                "VALUES (?, ?, ?, ?, 'running')",
                (study, owner, executor, time.time()),
            )
            return cur.lastrowid

    def end_run(self, run, evaluated, seconds, state):
        state = _check_end_state(state)
        with self._tx() as c:
            c.execute(
                "UPDATE runs SET finished = ?, evaluated = ?, seconds = ?, state = ? WHERE id = ?",
                (time.time(), evaluated, seconds, state, run),
            )

    def runs(self, study):
        cols = ("owner", "executor", "started", "finished", "evaluated", "seconds", "state")
        rows = self.con.execute(
            f"SELECT {', '.join(cols)} FROM runs WHERE study_id = ? ORDER BY id", (study,)
        )
        return [dict(zip(cols, r)) for r in rows]

    # -- queries -----------------------------------------------------------------
    _COLS = {t: ("level", "idx") + c for t, c in TABLES.items()}

    def _dicts(self, cur, table):
        for r in cur:
            yield {k: v for k, v in zip(self._COLS[table], r)}

    def top(self, study, k, by="sae", level=None, table="trials"):
        by = _check_by(by, table)
        where, args = "study_id = ?" + (" AND status = 'ok'" if table == "trials" else ""), [study]
        if level is not None:
            where += " AND level = ?"
            args.append(level)
        cur = self.con.execute(
            f"SELECT {', '.join(self._COLS[table])} FROM {table} WHERE {where} "
            f"ORDER BY {by} ASC, level ASC, idx ASC LIMIT ?",
            (*args, int(k)),
        )
        return list(self._dicts(cur, table))

    def counts(self, study, level=None, table="trials"):
        where, args = "study_id = ?", [study]
        if level is not None:
            where += " AND level = ?"
            args.append(level)
        out = dict.fromkeys(TABLE_STATUSES[check("table", table, TABLE)], 0)
        for s, n in self.con.execute(
            f"SELECT status, COUNT(*) FROM {table} WHERE {where} GROUP BY status", args
        ):
            out[s] = n
        out["total"] = sum(out.values())
        return out

    def trials(self, study, level=None, table="trials"):
        check("table", table, TABLE)
        where, args = "study_id = ?", [study]
        if level is not None:
            where += " AND level = ?"
            args.append(level)
        # a separate cursor, fetched in pages, so an export never holds the table
        cur = self.con.cursor()
        cur.execute(
            f"SELECT {', '.join(self._COLS[table])} FROM {table} WHERE {where} "
            "ORDER BY level, idx",
            args,
        )
        while True:
            page = cur.fetchmany(5000)
            if not page:
                break
            yield from self._dicts(page, table)

    def keys(self, study, level):
        return self.con.execute(
            f"SELECT {', '.join(KEY_COLUMNS)} FROM trials WHERE study_id = ? AND level = ?",
            (study, level),
        ).fetchall()


#: What a database error met after the file was opened is refused as, by SQLite's error name
#: (``expected`` part of the one-line message); the others name SQLite's own words.
_SQLITE_FAILURES = {
    "SQLITE_FULL": "free space on its disk (the chunks finished before are kept: free some "
    "and run the same command to resume)",
    "SQLITE_BUSY": "a database no other program holds locked for more than {timeout:g} s (the "
    "chunks finished before are kept)",
    "SQLITE_CORRUPT": "an intact auvtune results database (SQLite finds this one malformed; "
    "'PRAGMA integrity_check' in the sqlite3 shell says where)",
    "SQLITE_READONLY": "a database file auvtune can write (this one is read-only)",
    "SQLITE_IOERR": "a disk that reads and writes (the system reported an input/output "
    "error, or a limit on file size or quota; the chunks finished before are kept)",
}


#: A store used wrongly (closed, from another thread): a bug to see whole, not the file's fault.
_PROGRAMMING_ERRORS = (sqlite3.ProgrammingError, sqlite3.InterfaceError)


def _refusal(store: SQLiteStore, exc: Exception) -> StoreError:
    """One line for a failure SQLite (or a stored record's JSON) met while working."""
    if isinstance(exc, json.JSONDecodeError):
        return StoreError(
            f"--db = {store.path!r}: a stored study or level record does not parse ({exc}): "
            "expected the records auvtune wrote (was the file changed by another program?)"
        )
    name = getattr(exc, "sqlite_errorname", "")
    # extended codes (SQLITE_IOERR_WRITE, SQLITE_BUSY_SNAPSHOT, ...) under their primary one
    base = next((k for k in _SQLITE_FAILURES if name == k or name.startswith(k + "_")), "")
    expected = _SQLITE_FAILURES.get(base, "a database SQLite can use").format(
        timeout=store.timeout
    )
    return StoreError(f"--db = {store.path!r}: {exc}: expected {expected}")


def _guarded(method):
    """``method`` of :class:`SQLiteStore` with SQLite's failures (a full disk, a lock held
    too long, a corrupt page, a stored record that does not parse) as one-line refusals."""
    if inspect.isgeneratorfunction(method):  # the rows of an export fail while it is read

        @functools.wraps(method)
        def rows(self, *args, **kwargs):
            try:
                yield from method(self, *args, **kwargs)
            except _PROGRAMMING_ERRORS:
                raise
            except (sqlite3.DatabaseError, json.JSONDecodeError) as exc:
                raise _refusal(self, exc) from None

        return rows

    @functools.wraps(method)
    def call(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except _PROGRAMMING_ERRORS:
            raise
        except (sqlite3.DatabaseError, json.JSONDecodeError) as exc:
            raise _refusal(self, exc) from None

    return call


class _LostClaim(Exception):
    pass


def _check_level(where: str, stored: LevelInfo, new: LevelInfo) -> None:
    same = (
        stored.kind == new.kind
        and stored.count == new.count
        and math.isclose(stored.accuracy, new.accuracy, rel_tol=1e-12, abs_tol=0.0)
        and _canonical(stored.info.get("centers")) == _canonical(new.info.get("centers"))
    )
    if not same:
        raise StoreError(
            f"{where}: level {new.level} stored as {stored.kind} with {stored.count} candidates "
            f"at accuracy {stored.accuracy:g}, now {new.kind} with {new.count} at "
            f"{new.accuracy:g}: expected the same level (the database was changed outside "
            "auvtune?)"
        )


# every method of the interface, so that a new one is guarded too
for _name in sorted(Store.__abstractmethods__ | {"holders"}):
    setattr(SQLiteStore, _name, _guarded(getattr(SQLiteStore, _name)))


# ============================================================================ memory
class MemoryStore(Store):
    """In-process store (dicts behind a lock): for tests, notebooks and throw-away sweeps.

    Same contract as :class:`SQLiteStore`; nothing survives the process.
    """

    where = "<memory>"

    def __init__(self):
        self._lock = threading.RLock()
        self._studies: dict[str, StudyInfo] = {}
        self._levels: dict[tuple[int, int], LevelInfo] = {}
        self._chunks: dict[tuple[int, int, int], dict] = {}
        self._rows: dict[str, dict[tuple[int, int, int], dict]] = {t: {} for t in TABLES}
        self._runs: list[dict] = []

    def open_study(self, name, config, identity, version):
        with self._lock:
            info = self._studies.get(name)
            if info is None:
                info = StudyInfo(
                    len(self._studies) + 1,
                    name,
                    identity,
                    json.loads(_canonical(config)),
                    version,
                    time.time(),
                )
                self._studies[name] = info
            elif info.identity == identity:
                self._mark_lost(info.id)
        if info.identity != identity:
            raise mismatch_error(name, self.where, info.config, config)
        return info

    def _mark_lost(self, study: int) -> None:
        now = time.time()
        for r in self._runs:
            if (
                r["study"] == study
                and r["state"] == "running"
                and run_gone(r["owner"], r["started"], r["seconds"], now)
            ):
                r.update(
                    state="lost",
                    evaluated=self._written(study, r["owner"]),
                    finished=r["started"] + (r["seconds"] or 0.0),
                )

    def _written(self, study, owner):
        return sum(
            c["hi"] - c["lo"]
            for (s, _, _), c in self._chunks.items()
            if s == study and c["owner"] == owner and c["state"] == "done"
        )

    def written(self, study, owner):
        with self._lock:
            return self._written(study, owner)

    def get_study(self, name):
        return self._studies.get(name)

    def studies(self):
        return sorted(self._studies.values(), key=lambda s: s.id)

    def ensure_level(self, study, level):
        with self._lock:
            stored = self._levels.get((study, level.level))
            if stored is None:
                level = dataclasses.replace(level, info=json.loads(_canonical(level.info)))
                self._levels[(study, level.level)] = level
                cs = level.chunk_size
                for j in range(level.n_chunks):
                    self._chunks[(study, level.level, j)] = {
                        "lo": j * cs,
                        "hi": min((j + 1) * cs, level.count),
                        "state": "todo",
                        "owner": None,
                        "lease": None,
                    }
                return level
        _check_level(self.where, stored, level)
        return stored

    def levels(self, study):
        return [v for (s, _), v in sorted(self._levels.items()) if s == study]

    def _level_chunks(self, study, level):
        return sorted(
            (k[2], v) for k, v in self._chunks.items() if k[0] == study and k[1] == level
        )

    def claim(self, study, level, owner, n=1, lease=DEFAULT_LEASE):
        now = time.time()
        with self._lock:
            chunks = self._level_chunks(study, level)
            picked = [(j, c) for j, c in chunks if c["state"] == "todo"][:n]
            if len(picked) < n:
                for j, c in chunks:
                    if len(picked) >= n:
                        break
                    if (
                        c["state"] == "claimed"
                        and c["owner"] != owner
                        and (c["lease"] < now or not owner_alive(c["owner"]))
                    ):
                        picked.append((j, c))
            for _, c in picked:
                c.update(state="claimed", owner=owner, lease=now + lease)
            return [Chunk(level, j, c["lo"], c["hi"]) for j, c in picked]

    def release(self, study, owner):
        with self._lock:
            n = 0
            for (s, _, _), c in self._chunks.items():
                if s == study and c["owner"] == owner and c["state"] == "claimed":
                    c.update(state="todo", owner=None, lease=None)
                    n += 1
            return n

    def write_chunk(self, study, chunk, owner, idx, cols, lease=DEFAULT_LEASE, table="trials"):
        idx = _chunk_indices(chunk, idx)
        lists = _row_lists(idx, cols, table)
        rows = self._rows[table]
        with self._lock:
            c = self._chunks.get((study, chunk.level, chunk.chunk))
            if c is None or c["state"] != "claimed" or c["owner"] != owner:
                return False
            keys = [(study, chunk.level, i) for i in lists[0]]
            if any(k in rows for k in keys) or len(set(keys)) != len(keys):
                raise StoreError(
                    f"{self.where}: chunk {chunk.chunk} of level {chunk.level}: duplicate index: "
                    "expected every candidate to be recorded once"
                )
            new = {}
            for j, key in enumerate(keys):
                row = {"level": chunk.level, "idx": key[2]}
                for ci, name in enumerate(TABLES[table]):
                    row[name] = _none_nan(lists[ci + 1][j])
                new[key] = row
            # the rows and the chunk's state as one step, as SQLite's transaction: Ctrl-C
            # raises between any two instructions, and rows left without their chunk done
            # would refuse the chunk's next write as a duplicate index
            try:
                rows.update(new)
                c.update(state="done", lease=None)
            except BaseException:
                if c["state"] != "done":
                    for key in new:
                        rows.pop(key, None)
                raise
            now = time.time()
            for (s, _, _), other in self._chunks.items():
                if s == study and other["owner"] == owner and other["state"] == "claimed":
                    other["lease"] = now + lease
            for r in self._runs:
                if (
                    r["study"] == study
                    and r["owner"] == owner
                    and r["state"] in ("running", "lost")
                ):
                    r.update(seconds=now - r["started"], state="running")
            return True

    def chunk_counts(self, study, level):
        out = {"todo": 0, "claimed": 0, "done": 0}
        for _, c in self._level_chunks(study, level):
            out[c["state"]] += 1
        return out

    def holders(self, study, level):
        out: dict[str, tuple[int, float]] = {}
        for _, c in self._level_chunks(study, level):
            if c["state"] == "claimed":
                n, until = out.get(c["owner"], (0, c["lease"]))
                out[c["owner"]] = (n + 1, max(until, c["lease"]))
        return dict(sorted(out.items()))

    def begin_run(self, study, owner, executor):
        with self._lock:
            self._runs.append(
                {
                    "study": study,
                    "owner": owner,
                    "executor": executor,
                    "started": time.time(),
                    "finished": None,
                    "evaluated": None,
                    "seconds": None,
                    "state": "running",
                }
            )
            return len(self._runs) - 1

    def end_run(self, run, evaluated, seconds, state):
        state = _check_end_state(state)
        with self._lock:
            self._runs[run].update(
                finished=time.time(), evaluated=evaluated, seconds=seconds, state=state
            )

    def runs(self, study):
        return [
            {k: v for k, v in r.items() if k != "study"} for r in self._runs if r["study"] == study
        ]

    def _select(self, study, level, table="trials"):
        return [
            r
            for (s, lv, _), r in sorted(self._rows[check("table", table, TABLE)].items())
            if s == study and (level is None or lv == level)
        ]

    def top(self, study, k, by="sae", level=None, table="trials"):
        by = _check_by(by, table)
        rows = [
            r
            for r in self._select(study, level, table)
            if table != "trials" or r["status"] == "ok"
        ]
        # SQLite sorts NULL first
        rows.sort(key=lambda r: (r[by] is not None, r[by] or 0.0, r["level"], r["idx"]))
        return [dict(r) for r in rows[: int(k)]]

    def counts(self, study, level=None, table="trials"):
        out = dict.fromkeys(TABLE_STATUSES[check("table", table, TABLE)], 0)
        for r in self._select(study, level, table):
            out[r["status"]] += 1
        out["total"] = sum(out.values())
        return out

    def trials(self, study, level=None, table="trials"):
        for r in self._select(study, level, table):
            yield dict(r)

    def keys(self, study, level):
        return [tuple(r[c] for c in KEY_COLUMNS) for r in self._select(study, level)]


#: What :func:`open_store` opens: a store, or the path of an SQLite file.
STORE = [InstanceOf(Store), PathLike(desc="a database path")]


def open_store(store: Store | str | Path, create: bool = True) -> Store:
    """A :class:`Store` from a store or a path (SQLite file)."""
    check("store", store, STORE)
    return store if isinstance(store, Store) else SQLiteStore(store, create=create)
