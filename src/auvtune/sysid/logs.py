"""Measurement logs: CSV files and ROS topic dumps, joined on time into experiments.

A log is what a pool test leaves behind: one CSV per sensor or topic (``rostopic
echo -p`` writes a ``%time`` column in integer nanoseconds and ``field.*``
columns), each with its own timestamps, rate and gaps, or a single CSV with
everything on one clock. :func:`load_experiment` turns one log (a file, a
directory of files or a list of files) into :class:`Experiment` segments on a
common uniform time grid; :func:`write_log` writes a synthetic one.

How files are joined (docs/sysid.md has the long form):

1. every file's time column is parsed (seconds, milliseconds for ``time_ms``, or
   integer nanoseconds for ``%time``/``time_ns``) and checked: finite, strictly
   increasing, plausible units, enough samples;
2. the common span is where all files have data; the grid interval is the
   slowest output stream's median interval (or ``dt``), so the grid never
   invents more samples than the sensors gave;
3. a grid point inside a gap of any file (an interval longer than
   ``gap_factor`` times that file's median interval, or ``max_gap`` seconds)
   is dropped, and the grid is split there into segments, each one an
   experiment with its own initial state; segments shorter than
   ``min_samples`` are dropped;
4. outputs (sensors) are interpolated linearly; inputs (commands) are held:
   the value at a grid point is the last command at or before it, as the ESC
   holds it. Angles are unwrapped before interpolation.

Inputs are thrusts ``f1..fn`` (N, the vehicle's n thrusters in its order),
thruster PWM ``pwm1..pwmn`` (us, converted by a
:class:`~auvtune.thrusters.ThrustCurve`, the T200 at 16 V by default),
normalised commands ``cmd_surge, cmd_strafe, ...`` and a ``gain`` through the
vehicle's mixer (:class:`~auvtune.thrusters.Mixer`), or generalised forces
``X, Y, Z, K, M, N``; thrusts become generalised forces through eq. (9),
``tau = T f``.

Rows can be chosen by ``where`` rules (a mode, a depth); rows that repeat a stamp
keep the last; outputs a log lacks are derived (a rate from its angle, the heave
speed from depth) by a Savitzky-Golay derivative; an output that never moves
(a dead sensor) is refused.

Files are read as UTF-8 (a byte-order mark before the header is dropped). A
refused option (``dt``, ``max_gap``, a ``--map`` rule) is a
:class:`~auvtune.errors.ValidationError` checked against its declared
constraint (:data:`LOAD_FIELDS`, :data:`MAP_FIELDS`); a problem of the data is
a :class:`~auvtune.errors.LogError` of the same one-line form naming the file,
its line, the column and the data row (counted from 1)::

    log.csv:13: time[row 12] = 0.1: expected increasing times (after row 11's 0.2)
    log.csv:6: u[row 5] = inf: expected a finite number of magnitude <= 1e+09
    log.csv: u = <missing>: expected a column named u or --map COLUMN=u
"""

from __future__ import annotations

import array
import contextlib
import csv
import dataclasses
import itertools
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..allocation import achieved, allocate
from ..dynamics import FULL_STATE
from ..errors import LogError, ValidationError
from ..files import read_text
from ..resources import DEFAULT_MAX_SAMPLES, preflight
from ..thrusters import COMMANDS, MAX_THRUSTERS, ThrustCurve, t200_16v
from ..validation import (
    MAGNITUDE,
    MISSING,
    Array,
    InstanceOf,
    Integer,
    ListOf,
    Options,
    PathLike,
    Real,
    String,
    check,
    check_fields,
    invalid,
)
from ..vehicle import Vehicle, default_vehicle

FORCES = ("X", "Y", "Z", "K", "M", "N")
#: Thrust and PWM columns of thruster j (1-based) of the vehicle, in its order.
THRUSTS = tuple(f"f{j + 1}" for j in range(MAX_THRUSTERS))
PWMS = tuple(f"pwm{j + 1}" for j in range(MAX_THRUSTERS))
#: Normalised commands through the vehicle's mixer, and the throttle gain (1: full range).
COMMAND_FIELDS = tuple(f"cmd_{c}" for c in COMMANDS) + ("gain",)
OUTPUTS = FULL_STATE
ANGLES = ("phi", "theta", "psi")
TIME_FIELDS = ("time", "time_s", "time_ms", "time_ns")
INPUT_FIELDS = FORCES + THRUSTS + PWMS + COMMAND_FIELDS
FIELDS = TIME_FIELDS + INPUT_FIELDS + OUTPUTS
#: Column names mapped without ``--map``: every field name, and ROS's ``%time`` (receive
#: time) and ``field.header.stamp`` (the message's own stamp, preferred when both exist).
AUTO_COLUMNS = {
    **{f: f for f in FIELDS},
    "%time": "time_ns",
    "field.header.stamp": "time_ns",
    "t": "time",
}
#: Outputs a log may lack, derived from another by a smoothing differentiator:
#: rate <- angle, heave speed <- depth (w = z_n_dot at zero pitch).
DERIVABLE = {"r": "psi", "q": "theta", "p": "phi", "w": "z_n"}
#: Window (s) of the Savitzky-Golay differentiator of derived outputs (order 2).
DERIVE_WINDOW = 0.5
#: Fewest samples a file or an experiment segment may have.
MIN_SAMPLES = 20
#: A gap is an interval longer than this many median intervals of its file.
GAP_FACTOR = 5.0
#: Most samples of an experiment by default (more is a gap or a unit mistake in a log's stamps,
#: or a synthetic experiment too long to hold in memory); ``AUVTUNE_MAX_SAMPLES`` changes the
#: limit of a log's grid (:mod:`auvtune.resources`).
MAX_SAMPLES = DEFAULT_MAX_SAMPLES
#: Plausibility limits of timestamps, used to catch unit mistakes.
_MAX_SECONDS = 1e11  # later than the year 5000: nanoseconds read as seconds
_MAX_STEP_S = 1e4  # hours between samples
#: A typical step longer than this (s) is no log of a vehicle's motion: milliseconds read
#: as seconds (a 10 Hz log's 100 "s" steps).
_MAX_DYNAMICS_STEP_S = 10.0
_MIN_STEP_NS = 100.0  # 10 MHz: seconds (or ms) read as nanoseconds

# ====================================================================== declarations
#: A data cell of a log (any column but time).
#: Larger (SI units; us for PWM) is an export or unit mistake, and its square would
#: overflow the fit.
_VALUE = MAGNITUDE
#: A time stamp in seconds (beyond the limit: nanoseconds read as seconds).
_SECONDS = Real(
    lo=-_MAX_SECONDS, hi=_MAX_SECONDS, desc=f"a time in seconds of magnitude <= {_MAX_SECONDS:g}"
)
_MILLISECONDS = Real(
    lo=-1e3 * _MAX_SECONDS,
    hi=1e3 * _MAX_SECONDS,
    desc=f"a time in milliseconds of magnitude <= {1e3 * _MAX_SECONDS:g}",
)
#: A time stamp in integer nanoseconds, as ROS writes ``%time``.
_NANOSECONDS = Integer(lo=-(2**63), hi=2**63 - 1, desc="integer nanoseconds (int64)")
_POSITIVE_S = Real(lo=0.0, closed="neither", unit="s")


def log_error(field: str, value, expected: str, *, source: str | None = None) -> LogError:
    """The :class:`~auvtune.errors.LogError` of :func:`auvtune.validation.invalid`, to ``raise``.

    For a problem of a log's data (a cell, a column, the time stamps): the same
    one-line form ``[SOURCE: ]FIELD = VALUE: expected ...`` and attributes.
    """
    return _as_log_error(invalid(field, value, expected, source=source))


def _as_log_error(exc: ValidationError) -> LogError:
    err = LogError(str(exc))
    err.field, err.value, err.expected, err.source = exc.field, exc.value, exc.expected, exc.source
    return err


@contextlib.contextmanager
def _log_data() -> Iterator[None]:
    """Refusals raised inside are :class:`~auvtune.errors.LogError`: the log's data is wrong."""
    try:
        yield
    except LogError:
        raise
    except ValidationError as exc:
        raise _as_log_error(exc) from None


@dataclasses.dataclass
class Experiment:
    """One experiment on a uniform time grid.

    Attributes
    ----------
    t : ndarray (K+1,)
        Sample times (s), uniform.
    tau : ndarray (K+1, 6)
        Generalised forces (X, Y, Z, K, M, N) applied from each sample to the next.
    outputs : dict[str, ndarray]
        Measured outputs by state name (``u``, ``psi``, ``z_n``...), each (K+1,).
    source : str
        Where the data came from (files and segment).
    notes : list[str]
        What the loader did (dropped segments, inputs assumed zero).
    truth : dict or None
        Synthetic experiments only: the true parameters and noise-free outputs.
    """

    t: np.ndarray
    tau: np.ndarray
    outputs: dict
    source: str = "<memory>"
    notes: list = dataclasses.field(default_factory=list)
    truth: dict | None = None

    @property
    def samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def check(self) -> None:
        """Raise :class:`LogError` if the arrays are inconsistent."""
        with _log_data():
            t = check(
                "t",
                self.t,
                Array(min_size=2, monotonic="increasing", copy=False),
                source=self.source,
            )
            d = np.diff(t)
            if np.ptp(d) > 1e-6 * d[0]:
                raise invalid("t", self.t, "a uniform grid (equal steps)", source=self.source)
            n = t.shape[0]
            check("tau", self.tau, Array((n, 6), copy=False), source=self.source)
            check_fields(
                self.outputs,
                dict.fromkeys(OUTPUTS, Array((n,), copy=False)),
                source=self.source,
                prefix="outputs.",
            )


def pwm_commands(tau, vehicle: Vehicle, curve: ThrustCurve) -> np.ndarray:
    """Whole-microsecond PWM commands (..., n) that demand generalised forces ``tau`` (..., 6).

    The thrusts ``f = Ta tau`` (eq. 9) through the inverse thrust curve,
    rounded as an ESC receives them.
    """
    return np.rint(curve.pwm(allocate(vehicle, tau)))


# ---------------------------------------------------------------- column mapping
@dataclasses.dataclass(frozen=True)
class MapRule:
    """``[FILE:]COLUMN=FIELD[*FACTOR]``: which column holds which field, in which unit."""

    column: str
    field: str
    scale: float = 1.0
    file: str | None = None
    text: str = ""


#: The parts of a ``--map`` rule ``[FILE:]COLUMN=FIELD[*FACTOR]`` (:func:`parse_map`).
MAP_FIELDS = {
    "column": String(nonempty=True),
    "field": Options(*FIELDS),
    "factor": [
        Real(lo=0.0, closed="neither", desc="a non-zero finite number"),
        Real(hi=0.0, closed="neither", desc="a non-zero finite number"),
    ],
}


def _number(text: str):
    """``text`` as a float if it reads as one, else ``text`` itself (its constraint refuses it)."""
    try:
        return float(text)
    except ValueError:
        return text


def parse_map(specs) -> list[MapRule]:
    """Parse ``--map`` entries such as ``field.data=z_n``, ``imu:field.yaw=psi*0.0174533``.

    A ``FILE:`` prefix (file name or stem) restricts the rule to one file of a
    multi-file log; ``*FACTOR`` converts units (degrees to radians, a sign flip).
    The parts are checked by :data:`MAP_FIELDS`.
    """
    rules = []
    for spec in check("--map", specs, [None, ListOf(String())]) or ():
        left, eq, right = spec.rpartition("=")
        if not eq or not left or not right:
            raise invalid("--map", spec, "[FILE:]COLUMN=FIELD[*FACTOR] (e.g. field.data=z_n)")
        field, star, factor = right.partition("*")
        parts = {"column": left, "field": field.strip()}
        if star:
            parts["factor"] = _number(factor)
        where = f"--map {spec!r}"
        got = check_fields(parts, MAP_FIELDS, source=where)
        if star and got["field"] in TIME_FIELDS:
            raise invalid(
                "factor",
                got["factor"],
                "none: a time column is in seconds (time, time_s), milliseconds (time_ms) or "
                "nanoseconds (time_ns)",
                source=where,
            )
        file = None
        if ":" in left:
            f, _, c = left.partition(":")
            if f and c:
                file, left = f, c
        rules.append(MapRule(left, got["field"], got.get("factor", 1.0), file, spec))
    return rules


# ---------------------------------------------------------------- CSV reading
#: Data rows converted to numbers at a time: bounds the Python objects a long log costs.
_CHUNK_ROWS = 8192
#: Grid points joined at a time (the temporaries of a long log's join stay a few MB).
_GRID_BLOCK = 262144


def _text_lines(text: str) -> Iterator[str]:
    """The lines of ``text`` (``\\n`` ends one: :func:`read_table` made it the only line
    end) one at a time.

    A generator, not ``splitlines``: a long log would otherwise exist twice, once as
    a list of line strings.
    """
    pos, n = 0, len(text)
    while pos < n:
        end = text.find("\n", pos)
        if end < 0:
            end = n
        yield text[pos:end]
        pos = end + 1


@dataclasses.dataclass
class _Cells:
    """One column's values, converted; ``bads`` its cells that are no value of the kind
    asked for (row index, cell text or value), in row order."""

    values: np.ndarray
    bads: tuple = ()

    @property
    def bad(self) -> tuple[int, object] | None:
        """The first cell that is no value, or None."""
        return self.bads[0] if self.bads else None

    def kept(self, keep: np.ndarray) -> _Cells:
        """The cells of the rows ``keep`` (a boolean mask) says stay."""
        new = np.cumsum(keep) - 1
        return _Cells(self.values[keep], tuple((int(new[i]), x) for i, x in self.bads if keep[i]))


# ---------------------------------------------------------------- row selection
@dataclasses.dataclass(frozen=True)
class Where:
    """``COLUMN OP VALUE``: the rows of a log to use (``mode=hold:DY``, ``depth_m>0.2``).

    ``=`` and ``!=`` compare the cell's text (spaces stripped), ``>``, ``>=``, ``<``, ``<=``
    its number (a cell that is no number is not selected).
    """

    column: str
    op: str
    value: str
    text: str = ""

    def test(self, cell: str) -> bool:
        c = cell.strip()
        if self.op == "=":
            return c == self.value
        if self.op == "!=":
            return c != self.value
        try:
            x = float(c)
        except ValueError:
            return False
        y = float(self.value)
        return {">": x > y, ">=": x >= y, "<": x < y, "<=": x <= y}[self.op]


_WHERE_OPS = ("!=", ">=", "<=", "=", ">", "<")


def parse_where(specs) -> list[Where]:
    """Parse ``--where`` rules: ``COLUMN=TEXT``, ``COLUMN!=TEXT``, ``COLUMN>NUMBER`` (also
    ``>=``, ``<``, ``<=``). Several rules: a row must pass all."""
    out = []
    for s in specs or ():
        if isinstance(s, Where):
            out.append(s)
            continue
        text = check("--where", s, String(nonempty=True))
        for op in _WHERE_OPS:
            col, sep, val = text.partition(op)
            if sep and col.strip():
                if op not in ("=", "!=") and not isinstance(_number(val.strip()), float):
                    raise invalid(
                        "--where",
                        text,
                        f"COLUMN{op}NUMBER (after {op!r}: a number, not {val.strip()!r})",
                    )
                out.append(Where(col.strip(), op, val.strip(), text))
                break
        else:
            raise invalid(
                "--where", text, "COLUMN=TEXT, COLUMN!=TEXT or COLUMN>NUMBER (>=, <, <=)"
            )
    return out


def _negation_hint(wheres) -> str:
    """A hint for ``COLUMN=!TEXT``, read as "equals '!TEXT'" (the negation is ``!=``)."""
    w = next((w for w in wheres if w.op == "=" and w.value.startswith("!")), None)
    return f" (did you mean '{w.column}!={w.value[1:]}'?)" if w else ""


class _Table:
    """One CSV file of a log: its header at once, the columns a caller needs on request.

    :func:`read_table` checks the header; :meth:`parse` reads the data rows once,
    converting only the requested columns, a chunk of rows at a time, so that a
    long log costs its text and one array per used column, not a Python string
    per cell.

    Attributes
    ----------
    path : str
    header : list of str
        The column names.
    lines : ndarray of int64
        The file line of each data row (after :meth:`parse`).
    """

    def __init__(self, path: str, header: list, text: str, skip: int):
        self.path = path
        self.header = header
        self.lines = np.zeros(0, np.int64)
        self._text = text
        self._skip = skip
        self._cells: dict[str, _Cells] = {}
        self.notes: list[str] = []
        #: Per parsed row: its data-row index in the file (0-based, rows left out counted),
        #: and True where rows were left out just before it (the log is split there).
        self.rows = np.zeros(0, np.int64)
        self.breaks = np.zeros(0, bool)

    @property
    def n_rows(self) -> int:
        return int(self.lines.shape[0])

    def has(self, column: str) -> bool:
        """A column of the header, or ``NAME[i]``: element i of an array-valued column."""
        return _element(column, self.header) is not None

    def row_number(self, i: int) -> int:
        """The file's data row (counted from 1) of parsed row ``i`` (counted from 0), rows
        left out by ``where`` rules or repeated stamps counted."""
        return int(self.rows[i]) + 1 if len(self.rows) > i else i + 1

    def cell_error(self, column: str, i: int, value, expected: str) -> LogError:
        """``FILE:LINE: COLUMN[row I] = VALUE: expected ...``; ``i`` counts data rows from 0."""
        row = self.row_number(i)
        return log_error(
            f"{column}[row {row}]", value, expected, source=f"{self.path}:{self.lines[i]}"
        )

    def parse(self, kinds: dict[str, str], where: list[Where] = ()) -> None:
        """Read the data rows, converting the columns ``kinds`` names (``"float"``, or
        ``"int"`` for exact integer nanoseconds); the file's text is dropped after.
        Rows that fail a ``where`` rule of one of this file's columns are skipped (their
        cells are never read as numbers).

        Raises
        ------
        LogError
            A row with another number of fields than the header, or a row the CSV
            parser cannot read.
        """
        text, self._text = self._text, None
        if text is None:
            raise RuntimeError("a table is parsed once")
        cols = [c for c in kinds if self.has(c)]
        where_in = [_element(c, self.header) for c in cols]
        rules = [(self.header.index(w.column), w) for w in where if w.column in self.header]
        skipped = 0
        convert = [_ints if kinds[c] == "int" else _floats_of for c in cols]
        parts: list[list] = [[] for _ in cols]
        bad: list[list] = [[] for _ in cols]
        lines, chunk = array.array("q"), []
        rownums, brk, gap_before = array.array("q"), [], False
        width = len(self.header)

        def flush():
            offset = len(lines) - len(chunk)
            for k, column in enumerate(zip(*chunk) if chunk else [()] * len(cols)):
                values, bads = convert[k](column)
                parts[k].append(values)
                bad[k].extend((offset + i, x) for i, x in bads)
            chunk.clear()

        reader = csv.reader(itertools.islice(_text_lines(text), self._skip, None))
        try:
            next(reader)  # the header, checked by read_table
            for row in reader:
                line = reader.line_num + self._skip
                if not row or (not row[0] or row[0].isspace()) and all(not c.strip() for c in row):
                    continue
                if len(row) != width:
                    raise log_error(
                        f"row {len(lines) + skipped + 1}",
                        ",".join(row),
                        f"{width} fields, one per header column (found {len(row)})",
                        source=f"{self.path}:{line}",
                    )
                if rules and not all(w.test(row[j]) for j, w in rules):
                    skipped += 1
                    gap_before = True
                    continue
                chunk.append(
                    [row[j] if e is None else _cell_element(row[j], e) for j, e in where_in]
                )
                lines.append(line)
                rownums.append(len(lines) - 1 + skipped)
                brk.append(gap_before and len(lines) > 1)
                gap_before = False
                if len(chunk) == _CHUNK_ROWS:
                    flush()
        except csv.Error as exc:
            raise log_error(
                f"row {len(lines) + 1}",
                str(exc),
                "a CSV row (fields separated by commas, quotes closed)",
                source=f"{self.path}:{reader.line_num + self._skip}",
            ) from None
        flush()
        if rules:
            self.notes.append(
                f"{Path(self.path).name}: {len(lines):,} rows selected by "
                f"{', '.join(repr(w.text or w.column) for _, w in rules)}, {skipped:,} left out"
            )
        del text, reader  # the text (held by the reader's line generator) goes before the join
        self.lines = np.array(lines, dtype=np.int64)
        self.rows = np.array(rownums, dtype=np.int64)
        self.breaks = np.array(brk, dtype=bool)
        for k, c in enumerate(cols):
            dtype = np.int64 if kinds[c] == "int" else np.float64
            values = np.concatenate(parts[k]) if parts[k] else np.zeros(0, dtype)
            self._cells[c] = _Cells(values, tuple(bad[k]))

    def cells(self, column: str) -> _Cells:
        """A column :meth:`parse` converted."""
        return self._cells[column]

    def keep_rows(self, keep: np.ndarray) -> None:
        """Keep only the rows ``keep`` (a boolean mask over the parsed rows) says stay."""
        # a row left out before a dropped one is left out before the next kept one
        brk = self.breaks.copy()
        for i in np.flatnonzero(~keep):
            if i + 1 < len(brk):
                brk[i + 1] |= brk[i]
        self.lines, self.rows, self.breaks = self.lines[keep], self.rows[keep], brk[keep]
        self._cells = {c: cells.kept(keep) for c, cells in self._cells.items()}

    def release(self) -> None:
        """Forget the converted columns (their arrays live on where they were taken)."""
        self._cells.clear()


def _element(column: str, header: list):
    """(header index, element or None) of ``column`` or ``NAME[i]``; None if neither."""
    if column in header:
        return header.index(column), None
    name, sep, rest = column.partition("[")
    if sep and rest.endswith("]") and rest[:-1].isdigit() and name in header:
        return header.index(name), int(rest[:-1])
    return None


def _cell_element(cell: str, i: int) -> str:
    """Element ``i`` of an array-valued cell (``[1500 1500 1480]``, ``1500;1500``): its text,
    or, where it has no such element, text that is no number and says so (then refused: a
    plain number's element 3 read as the number was a silent misreading)."""
    parts = cell.strip().strip("[]()").replace(",", " ").replace(";", " ").split()
    return parts[i] if i < len(parts) else f"{cell.strip()} (no element {i})"


def _plain(text: str) -> bool:
    """Whether ``text`` holds none of what Python's ``float`` and ``int`` read as a number
    but no CSV writer writes (``1_000``, digits of other scripts such as full-width ``１２``)."""
    return "_" not in text and text.isascii()


def _csv_float(text: str) -> float:
    """A CSV cell's number: Python's ``float`` on :func:`_plain` text only."""
    if not _plain(text):
        raise ValueError(text)
    return float(text)


def _floats_of(cells) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """Numbers of a chunk of cells (NaN where a cell is none) and the cells that are none."""
    if _plain("".join(cells)):
        try:
            return np.array(list(map(float, cells)), dtype=np.float64), []
        except ValueError:
            pass
    out = np.empty(len(cells))
    bads = []
    for i, s in enumerate(cells):
        try:
            out[i] = _csv_float(s)
        except ValueError:
            out[i] = np.nan
            bads.append((i, s.strip()))
    return out, bads


def _ints(cells) -> tuple[np.ndarray, list[tuple[int, object]]]:
    """Exact integers of a chunk of cells (0 where a cell is none, or outside int64) and
    those cells (their text, or their integer value when it is one outside int64)."""
    if _plain("".join(cells)):
        try:
            return np.array(list(map(int, cells)), dtype=np.int64), []
        except (ValueError, OverflowError):
            pass
    out = np.zeros(len(cells), np.int64)
    bads = []
    for i, s in enumerate(cells):
        try:
            if not _plain(s):
                raise ValueError(s)
            x = int(s)
        except ValueError:
            x = s.strip()
        if isinstance(x, int) and _NANOSECONDS.accepts(x):
            out[i] = x
        else:
            bads.append((i, x))
    return out, bads


def read_table(path) -> _Table:
    """Read the header of a CSV log file; ``#`` lines before the header are comments.

    The file is UTF-8 (a byte-order mark before the header is dropped). The data
    rows are read by :meth:`_Table.parse`, for the columns a log's mapping uses.
    """
    p = Path(path)
    with _log_data():
        text = read_text(p, "log file", "an existing CSV file")
    if "\r" in text:  # Windows (\r\n) and old Mac (\r) line ends, once for every later pass
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    skip = 0
    for line in _text_lines(text):
        if line.strip() and not line.lstrip().startswith("#"):
            break
        skip += 1
    else:
        raise log_error("header", MISSING, "a CSV header naming the columns", source=str(p))
    where = f"{p}:{skip + 1}"
    try:
        header = next(csv.reader(itertools.islice(_text_lines(text), skip, None)))
    except csv.Error as exc:
        raise log_error(
            "header", str(exc), "a CSV header naming the columns", source=where
        ) from None
    header = [h.strip() for h in header]
    if len(header) == 1:
        sep = next((c for c in (";", "\t", "|") if c in header[0]), None)
        if sep is not None:  # a spreadsheet's export in another locale, a TSV
            shown = header[0] if len(header[0]) <= 40 else header[0][:37] + "..."
            raise log_error(
                "header",
                shown,
                f"comma-separated columns (this file separates them by {sep!r}: export it "
                "as CSV with commas)",
                source=where,
            )
    for k, h in enumerate(header):
        if not h:
            raise log_error(f"header[column {k + 1}]", h, "a column name", source=where)
        if h in header[:k]:
            first = header.index(h) + 1
            raise log_error(
                f"header[column {k + 1}]",
                h,
                f"unique column names (column {first} has this one)",
                source=where,
            )
    return _Table(str(p), header, text, skip)


def _first_refused(values: np.ndarray, cell: Real) -> int | None:
    """Index of the first value the constraint ``cell`` refuses (None: it accepts them all)."""
    column = Array(finite=cell.finite, lo=cell.lo, hi=cell.hi, closed=cell.closed)
    if column.accepts(values):
        return None
    return next(i for i, x in enumerate(values.tolist()) if not cell.accepts(x))


def _floats(tab: _Table, column: str, cell: Real = _VALUE, hint: str = "") -> np.ndarray:
    """The numbers of a column, each accepted by ``cell`` (``hint`` follows its description)."""
    got = tab.cells(column)
    if got.bad is not None:
        if got.bad[1] == "" and not hint:  # a logger's rows before a sensor reports
            hint = " (a blank cell: --where rules can leave out the rows without this sensor)"
        raise tab.cell_error(column, got.bad[0], got.bad[1], cell.describe() + hint)
    i = _first_refused(got.values, cell)
    if i is not None:
        raise tab.cell_error(column, i, float(got.values[i]), cell.describe() + hint)
    return got.values


#: Intervals over which a file's rate is measured (:func:`_typical_step`).
_RATE_WINDOW = 16


#: A sample that jumps from both neighbours, in opposite directions, by more than this many
#: times its column's typical change from one row to the next is noted as a glitch.
GLITCH_FACTOR = 1000.0
#: A given dt this many times finer than the logs' sampling is noted.
FINE_GRID_FACTOR = 10.0


def _note_glitch(tab: _Table, column: str, vals: np.ndarray, least: float) -> None:
    """Note the first isolated spike of a sensor column (a pressure sensor's 1e9 m, a yaw
    of 1e9 degrees, which unwrapping would fold out of sight): kept, but said, with its row.
    A jump must also exceed ``least`` (two turns for an angle: a wrap is one)."""
    d = np.diff(vals)
    a = np.abs(d)
    moving = a[a > 0]
    if moving.size == 0:
        return
    thr = max(GLITCH_FACTOR * float(np.median(moving)), least)
    spikes = np.flatnonzero((a[:-1] > thr) & (a[1:] > thr) & (d[:-1] * d[1:] < 0))
    if spikes.size:
        i = int(spikes[0]) + 1
        more = f" (and {spikes.size - 1:,} more)" if spikes.size > 1 else ""
        tab.notes.append(
            f"{Path(tab.path).name}: {column}[row {tab.row_number(i)}] = {vals[i]:g} jumps from "
            f"both neighbours by over {GLITCH_FACTOR:g} times the column's typical change: a "
            f"glitch?{more} It is kept; a --where rule on {column} can leave such rows out"
        )


def _refuse_degrees(tab: _Table, column: str, field: str, vals: np.ndarray) -> None:
    """Refuse an angle in degrees read as radians: a column within +-360 that steps by
    about 360 from one sample to the next (degrees wrapping at +-180 or at 0/360; radians
    wrap at 2 pi, and no vehicle turns 300 rad in a sample). Read as radians it gives rates
    57 times too large, and an identification fits them without complaint (an effective
    inertia 10,000 times the vehicle's)."""
    finite = vals[np.isfinite(vals)]
    if finite.size < 2 or not 2.0 * np.pi < np.max(np.abs(finite)) <= 360.0 + 1e-6:
        return
    d = np.diff(vals)
    wraps = np.flatnonzero((np.abs(d) > 300.0) & (np.abs(d) <= 360.0 + 1e-6))
    if wraps.size:
        i = int(wraps[0]) + 1
        raise tab.cell_error(
            column,
            i,
            float(vals[i]),
            f"{field} in radians (it steps from {vals[i - 1]:g}, as degrees wrap: "
            f"--map {column}={field}*0.017453292519943295)",
        )


def _typical_step(d: np.ndarray) -> tuple[float, float]:
    """A file's typical sample interval, and the spacing its gaps are judged against.

    Receive-time stamps of a topic arrive in bursts (a 100 Hz topic with a median
    interval of 0.1 ms, then a pause): the median interval describes the bursts, and a
    few of it would call every pause a gap. The step is the median over the file of the
    mean interval of :data:`_RATE_WINDOW` consecutive ones (the rate; a few real gaps do
    not move a median) where that is longer than the median interval, else the median (an
    even clock), unless the median is more than 1.2 times the rate (stamps that jitter
    late and early around an even clock); the spacing is the median of the intervals
    longer than that step (the usual pause between bursts; the step itself on an even
    clock).
    """
    m = min(_RATE_WINDOW, len(d))
    c = np.concatenate([[0.0], np.cumsum(d)])
    med, rate = float(np.median(d)), float(np.median((c[m:] - c[:-m]) / m))
    # the median, or the rate where longer (bursts); a median far above the rate is jitter
    # (a late stamp, then an early one: 180 ms, 20 ms, ...), where the rate is the clock
    step = rate if med > 1.2 * rate else max(med, rate)
    longer = d[d > step * (1.0 + 1e-6)]
    # bursts: a pause after every few messages, a good share of all intervals; on an even
    # clock the few longer intervals are the gaps themselves and must not set the spacing
    if longer.size < 0.05 * d.size:
        return step, step
    return step, max(step, min(float(np.median(longer)), 10.0 * step))


def _times(tab: _Table, column: str, unit: str, min_samples: int):
    """Parse and check a time column; returns (absolute first stamp in s, relative times in s)."""
    n = tab.n_rows
    if n < min_samples:
        raise log_error(
            f"samples of {column}", n, f"at least {min_samples} (min_samples)", source=tab.path
        )
    if unit == "ns":
        hint = f" (a column in seconds is mapped as time_s: --map {column}=time_s)"
        got = tab.cells(column)
        if got.bad is not None:
            raise tab.cell_error(column, got.bad[0], got.bad[1], _NANOSECONDS.describe() + hint)
        raw = got.values
        first = int(raw[0])
        if int(raw.max()) - int(raw.min()) < 2**62:
            # integer arithmetic first: epoch nanoseconds do not fit a double exactly
            rel = (raw - raw[0]).astype(np.float64) * 1e-9
        else:  # a span of centuries: refused below or by the pre-flight, exactness moot
            rel = (raw.astype(np.float64) - float(first)) * 1e-9
        absolute = first * 1e-9
        stamps = raw
    elif unit == "ms":
        vals = _floats(tab, column, _MILLISECONDS)
        absolute = float(vals[0]) * 1e-3
        rel = (vals - vals[0]) * 1e-3
        stamps = vals
    else:
        hint = (
            f" (a larger stamp is milliseconds or nanoseconds read as seconds: map the "
            f"column as time_ms or time_ns, --map {column}=time_ms)"
        )
        vals = _floats(tab, column, _SECONDS, hint)
        absolute = float(vals[0])
        rel = vals - vals[0]
        stamps = vals
    d = np.diff(rel)
    bad = np.flatnonzero(d < 0)
    if bad.size:
        i = int(bad[0]) + 1
        expected = (
            f"increasing times (after row {tab.row_number(i - 1)}'s {stamps[i - 1].item()!r})"
        )
        raise tab.cell_error(column, i, stamps[i].item(), expected)
    same = d == 0
    if same.any():
        # a logger that writes a row per received message repeats a stamp when two arrive
        # in one tick: the last row of each stamp is the latest state, and is kept
        keep = np.ones(len(rel), bool)
        keep[:-1][same] = False
        tab.keep_rows(keep)
        rel, stamps = rel[keep], stamps[keep]
        tab.notes.append(
            f"{Path(tab.path).name}: {int(same.sum()):,} rows repeat the previous row's "
            f"{column}: the last row of each stamp is kept"
        )
        if len(rel) < min_samples:
            raise log_error(
                f"samples of {column}",
                len(rel),
                f"at least {min_samples} (min_samples) distinct stamps",
                source=tab.path,
            )
        d = np.diff(rel)
    step = float(np.median(d))
    # a step no clock of this unit has: (what it says, the field that reads the column)
    wrong = None
    if unit == "s" and step > _MAX_STEP_S:
        wrong = f"the median step {step:g} s says nanoseconds read as seconds", "time_ns"
    elif unit == "s" and step > _MAX_DYNAMICS_STEP_S:
        wrong = (
            f"the median step {step:g} s is no log of a vehicle's motion: milliseconds read "
            "as seconds?",
            "time_ms",
        )
    elif unit == "ns" and step < _MIN_STEP_NS * 1e-9:
        wrong = f"the median step {step * 1e9:g} ns says seconds read as nanoseconds", "time_s"
    if wrong is not None:
        says, field = wrong
        kind = "integer nanoseconds" if unit == "ns" else "seconds"
        raise tab.cell_error(
            column,
            0,
            stamps[0].item(),
            f"{kind} ({says}: map the column as {field}, --map {column}={field})",
        )
    return absolute, rel


# ---------------------------------------------------------------- loading
_LOG = PathLike(desc="a CSV file or a directory of CSV files")
#: Several logs (:func:`load_experiments`): each one a file, a directory or a list of files.
_LOGS = [
    _LOG,
    ListOf([_LOG, ListOf(_LOG)], nonempty=True, desc="a non-empty list of such logs (or lists)"),
]


def _files(source) -> list[Path]:
    if isinstance(source, (list, tuple)):
        out = []
        for s in source:
            out.extend(_files(s))
        return out
    p = check("log", source, _LOG)
    if p.is_dir():
        files = sorted(p.glob("*.csv"))
        if not files:
            raise log_error(
                "log directory", str(p), "a directory of CSV files, one per topic (none in it)"
            )
        return files
    if not p.exists():
        raise log_error("log", str(p), f"{_LOG.describe()} (not found)")
    return [p]


def _headers(tables: list[_Table]) -> str:
    """The files of a log and their columns, for a message: ``a.csv (time, u) or b.csv (...)``."""
    return " or ".join(f"{Path(t.path).name} ({', '.join(t.header)})" for t in tables)


def _resolve(tables: list[_Table], rules: list[MapRule]):
    """Decide which column of which table gives which field.

    Returns a list per table of {field: (column, scale)}.
    """
    assign = [dict() for _ in tables]
    explicit_cols = [set() for _ in tables]
    names = [(Path(t.path).name, Path(t.path).stem) for t in tables]
    for r in rules:
        if r.file is not None and not any(r.file in n for n in names):
            # no such file: "a:b" is then a column name that contains ':'
            r = dataclasses.replace(r, column=f"{r.file}:{r.column}", file=None)
        targets = [
            i
            for i, t in enumerate(tables)
            if (r.file is None or r.file in names[i]) and t.has(r.column)
        ]
        rule = f"--map {r.text or f'{r.column}={r.field}'!r}"
        if not targets:
            where = ", ".join(t.path for t in tables)
            raise log_error(
                "column",
                r.column,
                f"a column of the header of {_headers(tables)}",
                source=f"{where}: {rule}",
            )
        if len(targets) > 1 and r.field not in TIME_FIELDS:
            which = ", ".join(tables[i].path for i in targets)
            raise log_error(
                "column",
                r.column,
                "a column of one file (it is in several): FILE:COLUMN=FIELD says which",
                source=f"{which}: {rule}",
            )
        key = "time" if r.field in TIME_FIELDS else r.field
        for i in targets:
            given = assign[i].get(key)
            if given is not None and given[0] != r.column:
                raise log_error(
                    key,
                    (given[0], r.column),
                    f"one column per field ('{given[0]}' and '{r.column}' both give it: "
                    "map one of them)",
                    source=f"{tables[i].path}: {rule}",
                )
            assign[i][key] = (r.column, r.scale, r.field)
            explicit_cols[i].add(r.column)
    for i, t in enumerate(tables):
        # a message's own stamp before its receive time (ROS: field.header.stamp, %time)
        for col in sorted(t.header, key=lambda c: c != "field.header.stamp"):
            if col in explicit_cols[i] or col not in AUTO_COLUMNS:
                continue
            f = AUTO_COLUMNS[col]
            key = "time" if f in TIME_FIELDS else f
            if key not in assign[i]:
                assign[i][key] = (col, 1.0, f)
                if col == "field.header.stamp" and "%time" in t.header:
                    t.notes.append(
                        f"{Path(t.path).name}: time from field.header.stamp (the message's "
                        "own stamp), not %time (its receive time)"
                    )
    # a field may come from one column only
    seen = {}
    for i, t in enumerate(tables):
        for f, (col, _, _) in assign[i].items():
            if f == "time":
                continue
            if f in seen:
                j, cj = seen[f]
                raise log_error(
                    f,
                    (cj, col),
                    f"one column per field (column '{cj}' of {tables[j].path} and '{col}' of "
                    f"{t.path} both give it: choose one with --map)",
                    source=f"{tables[j].path}, {t.path}",
                )
            seen[f] = (i, col)
    return assign


#: The options of :func:`load_experiment`.
LOAD_FIELDS = {
    "mapping": [None, ListOf([String(), InstanceOf(MapRule)])],
    "outputs": [None, ListOf(Options(*OUTPUTS))],
    "dt": [None, _POSITIVE_S],
    "gap_factor": Real(lo=1.0),
    "max_gap": [None, _POSITIVE_S],
    "min_samples": Integer(lo=2),
    "vehicle": [None, InstanceOf(Vehicle)],
    "curve": [None, InstanceOf(ThrustCurve)],
    "where": [None, ListOf([String(), InstanceOf(Where)])],
    "derive_window": _POSITIVE_S,
    "delay": Real(lo=0.0, hi=60.0, unit="s"),
}


def load_experiment(
    source,
    mapping=(),
    *,
    outputs=None,
    dt: float | None = None,
    gap_factor: float = GAP_FACTOR,
    max_gap: float | None = None,
    min_samples: int = MIN_SAMPLES,
    vehicle: Vehicle | None = None,
    curve: ThrustCurve | None = None,
    where=(),
    derive_window: float = DERIVE_WINDOW,
    delay: float = 0.0,
) -> list[Experiment]:
    """Read one log (a CSV, a directory of CSVs, or a list of CSVs) into experiment segments.

    Parameters
    ----------
    source : path or list of paths
        The files of one experiment; several files are joined on time.
    mapping : list of str or MapRule
        ``[FILE:]COLUMN=FIELD[*FACTOR]`` rules (see :func:`parse_map`). Columns
        named like a field (``time``, ``u``, ``f1``, ``%time``...) need none.
    outputs : list of str, optional
        Outputs the caller needs (a model's); each must be provided, or derivable
        (:data:`DERIVABLE`: r from psi, q from theta, p from phi, w from z_n, by a
        Savitzky-Golay derivative over ``derive_window`` s, order 2, on each segment).
    dt : float, optional
        Grid interval (s); default: the slowest output stream's typical interval.
    gap_factor, max_gap : float
        An interval longer than ``gap_factor`` typical intervals of its file (the
        median, or the mean where longer: bursty receive times), or than ``max_gap``
        s, is a gap; the grid is split there.
    min_samples : int
        Fewest samples per file and per segment.
    vehicle : Vehicle, optional
        Thrusters for ``tau = T f`` (eq. 9) and the mixer of ``cmd_*`` commands;
        default the paper's vehicle.
    curve : ThrustCurve, optional
        PWM -> thrust; default the T200 at 16 V.
    where : list of str or Where
        Rows to use (:func:`parse_where`: ``mode=hold:DY``, ``depth_m>0.2``); the rows
        left out split the log like a gap.
    derive_window : float
        Window (s) of the differentiator of derived outputs.
    delay : float
        Input delay (s, rounded to whole samples): the inputs act this much later (the
        ESC's and the thrusters' latency; ``identify --delay auto`` searches it).

    Returns
    -------
    list of Experiment
        One per segment, in time order.

    Raises
    ------
    ValidationError
        An option breaks :data:`LOAD_FIELDS`, or ``dt`` leaves fewer than
        ``min_samples`` (or more than :data:`MAX_SAMPLES`) grid points.
    LogError
        A problem of the data: one line naming the file, the line, the column
        and the row.
    """
    check_fields(
        {
            "mapping": mapping,
            "outputs": outputs,
            "dt": dt,
            "gap_factor": gap_factor,
            "max_gap": max_gap,
            "min_samples": min_samples,
            "vehicle": vehicle,
            "curve": curve,
            "where": list(where or ()) or None,
            "derive_window": derive_window,
            "delay": delay,
        },
        LOAD_FIELDS,
    )
    wheres = parse_where(where)
    vehicle = vehicle or default_vehicle()
    mapping = list(mapping or ())
    rules = [m for m in mapping if isinstance(m, MapRule)] + parse_map(
        [m for m in mapping if not isinstance(m, MapRule)]
    )
    files = _files(source)
    if not files:
        raise invalid("source", source, f"{_LOG.describe()}, or a non-empty list of them")
    tables = [read_table(f) for f in files]
    assign = _resolve(tables, rules)
    for w in wheres:
        if not any(w.column in t.header for t in tables):
            raise invalid(
                "--where", w.text or w.column, f"a rule on a column of {_headers(tables)}"
            )
    for tab, a in zip(tables, assign):
        ruled_here = any(w.column in tab.header for w in wheres)
        if any(f != "time" for f in a) or (ruled_here and "time" in a):
            tab.parse(
                {col: "int" if field == "time_ns" else "float" for col, _, field in a.values()},
                wheres,
            )
            ruled = [w.text or w.column for w in wheres if w.column in tab.header]
            if ruled and tab.n_rows < min_samples:
                raise log_error(
                    "rows selected",
                    tab.n_rows,
                    f"at least {min_samples} (min_samples) rows passing --where "
                    f"{', '.join(map(repr, ruled))}" + _negation_hint(wheres),
                    source=tab.path,
                )
    label = (
        files[0].name
        if len(files) == 1
        else f"{files[0].parent}/{{{','.join(f.name for f in files)}}}"
    )
    every = ", ".join(str(f) for f in files)
    provided = {f for a in assign for f in a if f != "time"}
    derive = {}
    for o in outputs or ():
        if o not in provided:
            src = DERIVABLE.get(o)
            if src is not None and src in provided:
                derive[o] = src
                continue
            also = f", or a column of {src} to derive it from" if src else ""
            raise log_error(
                o, MISSING, f"a column named {o} or --map COLUMN={o}{also}", source=every
            )
    inputs = provided & set(INPUT_FIELDS)
    nthr = vehicle.n_thrusters
    thr_names = f"f1..f{nthr}" if nthr > 1 else "f1"
    if not inputs:
        raise log_error(
            "inputs",
            MISSING,
            f"columns of thrusts {thr_names}, PWM pwm1..pwm{nthr}, generalised forces X, Y, Z, "
            "K, M, N, or commands cmd_surge.. through the vehicle's mixer (or --map "
            "COLUMN=FIELD)",
            source=every,
        )
    kinds = {
        "thrust" if f in THRUSTS + PWMS else "command" if f in COMMAND_FIELDS else "force"
        for f in inputs
    }
    if len(kinds) > 1:
        raise log_error(
            "inputs",
            tuple(f for f in INPUT_FIELDS if f in inputs),
            f"one kind: thrusts {thr_names} or PWM pwm1..pwm{nthr}, generalised forces X..N, "
            "or commands cmd_* through the mixer",
            source=every,
        )
    beyond = sorted(
        (f for f in inputs if f in THRUSTS + PWMS and int(f.lstrip("fpwm")) > nthr),
        key=lambda f: int(f.lstrip("fpwm")),
    )
    if beyond:
        raise log_error(
            beyond[0],
            "a column",
            f"thrusts {thr_names} (PWM pwm1..pwm{nthr}) of the vehicle's {nthr} thrusters "
            f"({vehicle.name}: --vehicle names the vehicle the log is from)",
            source=every,
        )
    if kinds == {"command"}:
        if vehicle.mixer is None:
            raise log_error(
                "inputs",
                tuple(f for f in COMMAND_FIELDS if f in inputs),
                f"a vehicle with a [mixer] table to turn commands into thrust ({vehicle.name} "
                "has none: --vehicle FILE)",
                source=every,
            )
        unused = [
            f for f in inputs if f.startswith("cmd_") and f[4:] not in vehicle.mixer.commands
        ]
        if unused:
            raise log_error(
                unused[0],
                "a column",
                f"a command of the vehicle's mixer ({', '.join(vehicle.mixer.commands)})",
                source=every,
            )
    curve = curve or t200_16v()
    streams = []  # (table, t_rel, {field: values}, first_abs)
    for tab, a in zip(tables, assign):
        fields = {f: v for f, v in a.items() if f != "time"}
        if not fields and not any(w.column in tab.header for w in wheres):
            continue  # a file with nothing this log uses (a file of rules only stays: its
            # left-out rows cut the others)
        if "time" not in a:
            raise log_error(
                "time",
                MISSING,
                "a column named time or %time, or --map COLUMN=time",
                source=tab.path,
            )
        tcol, _, tfield = a["time"]
        unit = {"time_ns": "ns", "time_ms": "ms"}.get(tfield, "s")
        first, trel = _times(tab, tcol, unit, min_samples)
        data = {}
        for f, (col, scale, _) in fields.items():
            vals = _floats(tab, col)
            if f in OUTPUTS:  # on the file's numbers; two turns for an angle, in its unit
                _note_glitch(tab, col, vals, 4.0 * np.pi / abs(scale) if f in ANGLES else 0.0)
            raw = vals
            if scale != 1.0:
                vals = vals * scale
                # the cells met the magnitude limit; a factor can take them past it (1e22 rad)
                big = np.flatnonzero(~(np.abs(vals) <= MAGNITUDE.hi))
                if big.size:
                    i = int(big[0])
                    raise tab.cell_error(
                        col,
                        i,
                        float(raw[i]),
                        f"{MAGNITUDE.describe()} once scaled by {col}={f}*{scale:g} ({vals[i]:g})",
                    )
            if f in COMMAND_FIELDS:
                lo, hi = (0.0, 1.0) if f == "gain" else (-1.0, 1.0)
                bad = np.flatnonzero((vals < lo - 1e-9) | (vals > hi + 1e-9))
                if bad.size:
                    what = "a throttle gain in [0, 1]" if f == "gain" else "a command in [-1, 1]"
                    i = int(bad[0])
                    hint = (
                        f"a column in percent: --map {col}={f}*0.01"
                        if scale == 1.0
                        else f"{vals[i]:g} once scaled by {col}={f}*{scale:g}"
                    )
                    raise tab.cell_error(col, i, float(raw[i]), f"{what} ({hint})")
            if f in PWMS:
                bad = np.flatnonzero(curve.out_of_range(vals))
                if bad.size:
                    lo, hi = curve.pwm_range
                    within = Real(lo=lo, hi=hi, unit="us").describe()
                    raise tab.cell_error(
                        col,
                        int(bad[0]),
                        float(vals[bad[0]]),
                        f"{within}, the PWM range of {curve.name.split(':')[0]}",
                    )
                vals = curve.thrust(vals)
                f = "f" + f[3:]
            elif f in ANGLES:
                _refuse_degrees(tab, col, f, vals)
                vals = np.unwrap(vals)  # a wrapped heading would be interpolated through 0
            data[f] = vals
        streams.append((tab, trel, data, first, tcol))
        tab.release()
    origin = min(s[3] for s in streams)
    rel_streams = [
        (tab, trel + (first - origin), data, tcol) for tab, trel, data, first, tcol in streams
    ]
    out_streams = [s for s in rel_streams if set(s[2]) & set(OUTPUTS)] or rel_streams
    typical = {id(s[0]): _typical_step(np.diff(s[1])) for s in rel_streams}
    step = {k: v[0] for k, v in typical.items()}
    spacing = {k: v[1] for k, v in typical.items()}
    given_dt = dt is not None
    if dt is None:
        slowest = max(out_streams, key=lambda s: step[id(s[0])])
        d = np.diff(slowest[1])
        if np.ptp(d) <= 1e-6 * step[id(slowest[0])]:
            dt = float(
                (slowest[1][-1] - slowest[1][0]) / (len(slowest[1]) - 1)
            )  # a uniform clock: keep it
        else:
            dt = float(
                f"{step[id(slowest[0])]:.3g}"
            )  # jittered stamps: the nominal 0.05 s, not 0.0499597 s
    fine = []
    sampled = max(step[id(s[0])] for s in out_streams)
    if given_dt and dt * FINE_GRID_FACTOR < sampled:
        # a valid choice (a stiff model), but it costs time and shows the data nothing new
        fine.append(
            f"dt = {dt:g} s is {sampled / dt:.3g} times finer than the logs' sampling "
            f"({sampled:.3g} s): the grid interpolates between samples, and the fit takes as "
            "many times longer; finer integration is --substeps"
        )
    start = max(s[1][0] for s in rel_streams)
    end = min(s[1][-1] for s in rel_streams)
    if end <= start:
        raise log_error(
            "common time span",
            (float(start), float(end)),
            "files that overlap in time (from the latest start to the earliest end)",
            source=every,
        )
    span = float(end - start)
    intervals = span / dt
    # beyond 2**52 grid indices are no longer exact floats (and a dt of 1e-320 makes the
    # count inf): such a grid is refused by the pre-flight below, gaps or not
    n = int(math.floor(intervals + 1e-9)) + 1 if intervals < 2**52 else None
    if n is not None and n < min_samples:
        expected = (
            f"at least {min_samples} (min_samples) samples over the {span:g} s the files "
            f"share, i.e. dt <= {span / (min_samples - 1):g} s"
        )
        if given_dt:
            raise invalid("dt", dt, expected)
        raise log_error("dt", dt, expected, source=every)
    # the gaps first: only the grid points outside them are allocated
    thresholds = [
        max_gap if max_gap is not None else gap_factor * spacing[id(s[0])] for s in rel_streams
    ]
    ranges = [(0, 0)] if n is None else _outside_gaps(rel_streams, thresholds, start, dt, n)
    m = sum(b - a for a, b in ranges) if n is not None else int(min(intervals, 1e300))
    # the dt that leaves ``fit`` points: the span outside the gaps over fit intervals
    outside = dt * m if n is not None else span
    n_out = sum(len(set(s[2]) & set(OUTPUTS)) for s in rel_streams)
    preflight(
        "dt",
        dt,
        [
            ("grid", (m,)),
            ("held indices", (len(rel_streams), m), np.int64),
            ("interpolation temporaries", (4, m)),
            ("inputs and outputs", (m, 5 + 6 + n_out)),
        ],
        samples=m,
        counts=f"the grid outside the gaps of the {span:g} s the files share",
        alternative=lambda fit: f"a dt of at least {outside / fit:.4g} s, or shorter logs",
        source=None if given_dt else every,
    )
    kidx = np.concatenate([np.arange(a, b) for a, b in ranges])
    grid = start + dt * kidx
    tol = 1e-6 * dt
    ok = np.ones(len(kidx), bool)
    held = [np.empty(len(kidx), np.int64) for _ in rel_streams]
    # in blocks of grid points: the temporaries of a long log stay small
    for lo in range(0, len(kidx), _GRID_BLOCK):
        g = grid[lo : lo + _GRID_BLOCK]
        for (tab, trel, _data, _tcol), thr, h in zip(rel_streams, thresholds, held):
            idx = np.searchsorted(trel, g + tol, side="right") - 1
            np.clip(idx, 0, len(trel) - 1, out=idx)
            at_sample = np.abs(trel[idx] - g) <= tol
            nxt = np.minimum(idx + 1, len(trel) - 1)
            # an interval over rows --where left out is a gap, however short
            bridged = ((trel[nxt] - trel[idx]) <= thr) & ~tab.breaks[nxt]
            ok[lo : lo + len(g)] &= at_sample | bridged
            h[lo : lo + len(g)] = idx
    # segments: runs of covered points of consecutive grid indices
    joined = np.diff(kidx) == 1
    prev = np.concatenate([[False], ok[:-1] & joined])
    following = np.concatenate([ok[1:] & joined, [False]])
    segments = list(
        zip(
            np.flatnonzero(ok & ~prev).tolist(),
            (np.flatnonzero(ok & ~following) + 1).tolist(),
        )
    )
    notes = []
    keep = [(a, b) for a, b in segments if b - a >= min_samples]
    for a, b in segments:
        if b - a < min_samples:
            notes.append(
                f"{label}: dropped {b - a} samples at t = {grid[a]:.3f} s between gaps "
                f"(fewer than {min_samples})"
            )
    if not keep:
        # name the widest gap: the row where it ends
        worst = None
        for tab, trel, _data, tcol in rel_streams:
            d = np.diff(trel)
            i = int(np.argmax(d))
            ratio = d[i] / spacing[id(tab)]
            if worst is None or ratio > worst[0]:
                worst = (ratio, tab, tcol, i + 1, d[i])
        _, tab, tcol, i, gap = worst
        thr = max_gap if max_gap is not None else gap_factor * spacing[id(tab)]
        raise log_error(
            f"step to {tcol}[row {i + 1}]",
            float(gap),
            f"at most {thr:g} s (a longer step is a gap; with the other files no stretch of at "
            f"least {min_samples} samples at dt = {dt:g} s remains: a longer log without gaps)",
            source=f"{tab.path}:{tab.lines[i]}",
        )
    notes = [n for t in tables for n in t.notes] + fine + notes
    mixer = vehicle.mixer
    exps = []
    for si, (a, b) in enumerate(keep):
        g = grid[a:b]
        tau = np.zeros((b - a, 6))
        outs = {}
        given = set()
        thrusts = []  # (thruster, values, held indices)
        commands = []  # (command column of the mixer, values, held indices)
        gain = None
        for (_tab, trel, data, _tcol), idx in zip(rel_streams, held):
            for name, vals in data.items():
                if name in THRUSTS:
                    thrusts.append((THRUSTS.index(name), vals, idx))
                    given.add(name)
                elif name in FORCES:
                    tau[:, FORCES.index(name)] = vals[idx[a:b]]
                    given.add(name)
                elif name == "gain":
                    gain = (vals, idx)
                elif name in COMMAND_FIELDS:
                    commands.append((mixer.commands.index(name[4:]), vals, idx))
                    given.add(name)
                else:
                    outs[name] = np.interp(g, trel, vals)
        # eq. (9) a block of samples at a time: the thrusts never exist as one (n, nthr) array
        for lo in range(a, b, _GRID_BLOCK) if thrusts or commands else ():
            hi = min(b, lo + _GRID_BLOCK)
            if commands:
                c = np.zeros((hi - lo, len(mixer.commands)))
                for j, vals, idx in commands:
                    c[:, j] = vals[idx[lo:hi]]
                f = mixer.thrusts(c, 1.0 if gain is None else gain[0][gain[1][lo:hi]])
            else:
                f = np.zeros((hi - lo, nthr))
                for j, vals, idx in thrusts:
                    f[:, j] = vals[idx[lo:hi]]
            tau[lo - a : hi - a] = achieved(vehicle, f)
        for o in [o for o in outs if outputs is None or o in outputs]:
            y = outs[o]
            if np.ptp(y) == 0.0 and b - a > 1:
                hint = f" and {o} is derived from {DERIVABLE[o]}" if o in DERIVABLE else ""
                raise log_error(
                    o,
                    f"{float(y[0]):g} on every sample of t = {g[0]:.3f}..{g[-1]:.3f} s",
                    f"a channel that moves (a constant output is a dead sensor: unmap it{hint})",
                    source=every,
                )
        for o, srcname in derive.items():
            outs[o] = derivative(outs[srcname], dt, derive_window)
        src = (
            label
            if len(keep) == 1
            else f"{label} [segment {si + 1} of {len(keep)}, t = {g[0]:.3f}..{g[-1]:.3f} s]"
        )
        seg_notes = list(notes)
        if kinds == {"thrust"}:
            missing = [x for x in THRUSTS[:nthr] if x not in given]
            if missing:
                seg_notes.append(f"thrusts {', '.join(missing)} not in the log: taken as 0")
        if kinds == {"command"}:
            missing = [c for c in mixer.commands if f"cmd_{c}" not in given]
            if missing:
                seg_notes.append(f"commands {', '.join(missing)} not in the log: taken as 0")
            if gain is None:
                seg_notes.append("no gain column: the mixer's full range (gain 1)")
        for o, srcname in derive.items():
            w = _used_window(b - a, dt, derive_window)
            span = (w - 1) * dt  # what the window covers
            asked = "" if abs(span - derive_window) <= dt else f"; {derive_window:g} s asked"
            seg_notes.append(
                f"{o} derived from {srcname}: Savitzky-Golay derivative, window "
                f"{w} samples ({span:.3g} s{asked}), order 2"
            )
        # from the grid's indices: far from the log's start, g - g[0] loses the steps' equality
        t = dt * (kidx[a:b] - kidx[a]).astype(np.float64)
        exp = Experiment(t=t, tau=tau, outputs=outs, source=src, notes=seg_notes)
        exp.check()
        exps.append(delay_inputs(exp, delay, dt) if delay else exp)
    return exps


def delay_inputs(exp: Experiment, seconds: float, dt: float | None = None) -> Experiment:
    """``exp`` with its inputs acting ``seconds`` later (whole samples of ``dt``, default the
    experiment's): the first input is held before them, and a note says so."""
    dt = exp.dt if dt is None else dt
    shift = int(round(seconds / dt))
    if not shift:
        return exp
    # the vehicle feels each command that much later: the inputs move on, within the segment
    tau = np.concatenate([np.repeat(exp.tau[:1], min(shift, len(exp.tau)), axis=0), exp.tau])
    note = (
        f"inputs delayed by {shift} samples ({shift * dt:g} s): the vehicle acts on "
        "each command that much later"
    )
    return dataclasses.replace(exp, tau=tau[: len(exp.tau)], notes=[*exp.notes, note])


def _window(dt: float, seconds: float) -> int:
    """The odd number of samples of a differentiator window of about ``seconds``."""
    return max(5, 2 * int(round(seconds / dt / 2)) + 1)


def _used_window(n: int, dt: float, seconds: float) -> int:
    """The window :func:`derivative` uses on ``n`` samples: :func:`_window`, cut to the
    longest odd one that fits."""
    w = _window(dt, seconds)
    return w if w <= n else max(3, n - (1 - n % 2))


def derivative(y: np.ndarray, dt: float, window: float = DERIVE_WINDOW) -> np.ndarray:
    """The time derivative of a sampled signal: a Savitzky-Golay filter (scipy.signal),
    order 2, over :func:`_window` samples (fitted at the ends: ``mode="interp"``).

    Order 2 over a window of ``W`` samples differentiates a quadratic exactly and damps
    noise above roughly ``1 / (W dt)`` Hz; angles are unwrapped before (at load).
    """
    # imported here: scipy.signal costs every CLI start 0.8 s
    from scipy.signal import savgol_filter

    w = _used_window(len(y), dt, window)
    return savgol_filter(y, w, min(2, w - 1), deriv=1, delta=dt, mode="interp")


def _outside_gaps(streams, thresholds, start: float, dt: float, n: int) -> list[tuple[int, int]]:
    """Ranges ``[a, b)`` of the grid ``start + k dt, k < n`` that no file's gap surely covers.

    A gap of a file is a step longer than its threshold; the grid points two or more
    intervals inside one are dropped whatever the tolerance of the exact test, so they are
    never allocated. The points left are tested exactly by :func:`load_experiment`.
    """
    lo, hi = [], []
    for (tab, trel, _data, _tcol), thr in zip(streams, thresholds):
        gaps = np.flatnonzero((np.diff(trel) > thr) | tab.breaks[1:])
        lo.append(np.ceil((trel[gaps] - start) / dt) + 2)
        hi.append(np.floor((trel[gaps + 1] - start) / dt) - 1)  # exclusive
    lo = np.clip(np.concatenate(lo), 0, n)
    hi = np.clip(np.concatenate(hi), 0, n)
    keep = hi > lo
    if not keep.any():
        return [(0, n)]
    order = np.argsort(lo[keep], kind="stable")
    lo, hi = lo[keep][order], hi[keep][order]
    reach = np.maximum.accumulate(hi)
    new = np.concatenate([[True], lo[1:] > reach[:-1]])
    last = np.concatenate([new[1:], [True]])
    starts = np.concatenate([[0], reach[last]]).astype(np.int64)
    stops = np.concatenate([lo[new], [n]]).astype(np.int64)
    return [(int(a), int(b)) for a, b in zip(starts, stops) if b > a]


def load_experiments(sources, mapping=(), **kw) -> list[Experiment]:
    """Several logs (each a file or a directory of topic files): all their segments.

    The experiments of one fit share a sample interval. Logs whose own grids differ (and
    no ``dt`` given) are read again on the slowest one's, which invents no samples for
    any of them; every experiment's notes say so.
    """
    check("logs", sources, _LOGS)
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]

    def read(kw):
        names = [Path(s).name for s in sources if isinstance(s, (str, os.PathLike))]
        out = []
        for s in sources:
            exps = load_experiment(s, mapping, **kw)
            if isinstance(s, (str, os.PathLike)) and names.count(Path(s).name) > 1:
                # two logs of one name in different folders: each is told by its path
                for e in exps:
                    if e.source.startswith(Path(s).name):
                        e.source = str(s) + e.source[len(Path(s).name) :]
            out.extend(exps)
        return out

    out = read(kw)
    dts = sorted({round(e.dt, 9) for e in out})
    if len(dts) > 1 and kw.get("dt") is None:
        common = dts[-1]
        own = ", ".join(f"{d:g}" for d in dts)
        try:
            out = read({**kw, "dt": common})
        except ValidationError as exc:
            # the dt was auvtune's choice, not the user's: say so, and how to choose
            raise type(exc)(
                f"{exc} (dt = {common:g} s is the common grid chosen because the logs' own "
                f"intervals differ ({own} s); --dt sets another)"
            ) from None
        for e in out:
            e.notes.append(f"common grid dt = {common:g} s, the slowest of the logs' ({own} s)")
    return out


# ---------------------------------------------------------------- writing
#: The options of :func:`write_log`.
WRITE_FIELDS = {
    "inputs": Options("forces", "thrusts", "pwm"),
    "forces": ListOf(Options(*FORCES), unique=True),
    "vehicle": [None, InstanceOf(Vehicle)],
    "curve": [None, InstanceOf(ThrustCurve)],
}


def write_log(
    path,
    exp: Experiment,
    *,
    inputs: str = "forces",
    forces=FORCES,
    comments=(),
    vehicle: Vehicle | None = None,
    curve: ThrustCurve | None = None,
) -> Path:
    """Write an experiment as one CSV that :func:`load_experiment` reads.

    Columns: ``time`` in s, the inputs, the outputs.

    ``inputs`` is ``forces`` (the generalised forces named in ``forces``),
    ``thrusts`` (f1..fn = Ta tau, eq. 9) or ``pwm`` (pwm1..pwmn through the
    inverse thrust curve, rounded to whole microseconds as an ESC receives them).
    """
    p = check("path", path, PathLike())
    check("exp", exp, InstanceOf(Experiment))
    check_fields(
        {"inputs": inputs, "forces": forces, "vehicle": vehicle, "curve": curve}, WRITE_FIELDS
    )
    cols = ["time"]
    data = [exp.t]
    if inputs == "forces":
        for name in forces:
            cols.append(name)
            data.append(exp.tau[:, FORCES.index(name)])
    else:
        vehicle = vehicle or default_vehicle()
        n = vehicle.n_thrusters
        if inputs == "thrusts":
            f = allocate(vehicle, exp.tau)
            cols += list(THRUSTS[:n])
            data += [f[:, i] for i in range(n)]
        else:
            pwm = pwm_commands(exp.tau, vehicle, curve or t200_16v())
            cols += list(PWMS[:n])
            data += [pwm[:, i] for i in range(n)]
    for name, y in exp.outputs.items():
        cols.append(name)
        data.append(y)
    arr = np.column_stack(data)
    with p.open("w", newline="", encoding="utf-8") as fh:
        for c in comments:
            for line in str(c).splitlines():
                fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(cols)
        for row in arr:
            w.writerow([f"{x:.12g}" for x in row])
    return p
