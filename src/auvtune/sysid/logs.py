"""Measurement logs: CSV files and ROS topic dumps, joined on time into experiments.

A log is what a pool test leaves behind: one CSV per sensor or topic (``rostopic
echo -p`` writes a ``%time`` column in integer nanoseconds and ``field.*``
columns), each with its own timestamps, rate and gaps, or a single CSV with
everything on one clock. :func:`load_experiment` turns one log (a file, a
directory of files or a list of files) into :class:`Experiment` segments on a
common uniform time grid; :func:`write_log` writes a synthetic one.

How files are joined (docs/sysid.md has the long form):

1. every file's time column is parsed (seconds, or integer nanoseconds for
   ``%time``/``time_ns``) and checked: finite, strictly increasing, plausible
   units, enough samples;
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

Inputs are thrusts ``f1..f5`` (N), thruster PWM ``pwm1..pwm5`` (us, converted
by a :class:`~auvtune.thrusters.ThrustCurve`, the T200 at 16 V by default) or
generalised forces ``X, Y, Z, K, M, N``; thrusts become generalised forces
through eq. (9), ``tau = T f``. Every error is a :class:`~auvtune.errors.LogError`
naming the file, the column and the row.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from ..allocation import achieved, allocate
from ..dynamics import FULL_STATE
from ..errors import LogError, ValidationError
from ..thrusters import ThrustCurve, t200_16v
from ..vehicle import Vehicle, default_vehicle

FORCES = ("X", "Y", "Z", "K", "M", "N")
THRUSTS = ("f1", "f2", "f3", "f4", "f5")
PWMS = ("pwm1", "pwm2", "pwm3", "pwm4", "pwm5")
OUTPUTS = FULL_STATE
ANGLES = ("phi", "theta", "psi")
TIME_FIELDS = ("time", "time_s", "time_ns")
INPUT_FIELDS = FORCES + THRUSTS + PWMS
FIELDS = TIME_FIELDS + INPUT_FIELDS + OUTPUTS
#: Column names mapped without ``--map``: every field name, and ROS's ``%time``.
AUTO_COLUMNS = {**{f: f for f in FIELDS}, "%time": "time_ns", "t": "time"}
#: Fewest samples a file or an experiment segment may have.
MIN_SAMPLES = 20
#: A gap is an interval longer than this many median intervals of its file.
GAP_FACTOR = 5.0
#: Plausibility limits of timestamps, used to catch unit mistakes.
_MAX_SECONDS = 1e11  # later than the year 5000: nanoseconds read as seconds
_MAX_STEP_S = 1e4  # hours between samples
_MIN_STEP_NS = 100.0  # 10 MHz: seconds (or ms) read as nanoseconds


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
        n = self.samples
        if n < 2:
            raise LogError(f"{self.source}: {n} samples: expected at least 2")
        d = np.diff(self.t)
        if not (np.all(d > 0) and np.ptp(d) <= 1e-6 * d[0]):
            raise LogError(f"{self.source}: time: expected a uniform, increasing grid")
        if self.tau.shape != (n, 6) or not np.all(np.isfinite(self.tau)):
            raise LogError(
                f"{self.source}: inputs: expected {n} finite rows of 6 generalised forces"
            )
        for k, y in self.outputs.items():
            if k not in OUTPUTS:
                raise LogError(
                    f"{self.source}: output {k!r}: expected one of {', '.join(OUTPUTS)}"
                )
            if np.shape(y) != (n,) or not np.all(np.isfinite(y)):
                raise LogError(f"{self.source}: output {k}: expected {n} finite samples")


def check_positive(name: str, value, expected: str) -> None:
    """Raise ``name = value: expected ...`` unless ``value`` is a finite positive number."""
    if not (math.isfinite(value) and value > 0):
        raise ValidationError(f"{name} = {value!r}: expected {expected}")


def pwm_commands(tau, vehicle: Vehicle, curve: ThrustCurve) -> np.ndarray:
    """Whole-microsecond PWM commands (..., 5) that demand generalised forces ``tau`` (..., 6).

    The thrusts ``f = pinv(T) tau`` (eq. 9) through the inverse thrust curve,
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


def parse_map(specs) -> list[MapRule]:
    """Parse ``--map`` entries such as ``field.data=z_n``, ``imu:field.yaw=psi*0.0174533``.

    A ``FILE:`` prefix (file name or stem) restricts the rule to one file of a
    multi-file log; ``*FACTOR`` converts units (degrees to radians, a sign flip).
    """
    rules = []
    for spec in specs or ():
        left, eq, right = str(spec).rpartition("=")
        if not eq or not left or not right:
            raise ValidationError(f"--map {spec!r}: expected COLUMN=FIELD (e.g. field.data=z_n)")
        field, star, factor = right.partition("*")
        field = field.strip()
        if field not in FIELDS:
            raise ValidationError(
                f"--map {spec!r}: field {field!r}: expected one of {', '.join(FIELDS)}"
            )
        scale = 1.0
        if star:
            try:
                scale = float(factor)
            except ValueError:
                raise ValidationError(
                    f"--map {spec!r}: factor {factor!r}: expected a number"
                ) from None
            if not math.isfinite(scale) or scale == 0:
                raise ValidationError(
                    f"--map {spec!r}: factor {factor!r}: expected a finite non-zero number"
                )
            if field in TIME_FIELDS:
                raise ValidationError(
                    f"--map {spec!r}: a time column takes no factor: expected time, time_s or "
                    "time_ns"
                )
        file = None
        if ":" in left:
            f, _, c = left.partition(":")
            if f and c:
                file, left = f, c
        rules.append(MapRule(left, field, scale, file, str(spec)))
    return rules


# ---------------------------------------------------------------- CSV reading
@dataclasses.dataclass
class _Table:
    path: str
    header: list
    rows: list
    lines: list  # file line number of each data row

    def where(self, column: str, i: int) -> str:
        """``file: column 'c', row i (line n)``: i counts data rows from 1."""
        return f"{self.path}: column '{column}', row {i + 1} (line {self.lines[i]})"


def read_table(path) -> _Table:
    """Read a CSV with a header row; ``#`` lines before the header are comments."""
    p = Path(path)
    try:
        fh = p.open(newline="")
    except FileNotFoundError:
        raise LogError(f"log file '{p}': not found: expected an existing CSV file") from None
    except OSError as exc:
        raise LogError(f"log file '{p}': cannot be read ({exc.strerror})") from None
    with fh:
        text = fh.read()
    lines = text.splitlines()
    skip = 0
    while skip < len(lines) and (not lines[skip].strip() or lines[skip].lstrip().startswith("#")):
        skip += 1
    if skip == len(lines):
        raise LogError(f"{p}: no header row: expected a CSV header naming the columns")
    reader = csv.reader(lines[skip:])
    header = [h.strip() for h in next(reader)]
    seen = set()
    for h in header:
        if not h:
            raise LogError(
                f"{p}: header (line {skip + 1}): an empty column name: expected every column named"
            )
        if h in seen:
            raise LogError(
                f"{p}: header (line {skip + 1}): column '{h}' appears twice: expected unique names"
            )
        seen.add(h)
    rows, nums = [], []
    for row in reader:
        line = reader.line_num + skip
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise LogError(
                f"{p}: row {len(rows) + 1} (line {line}): {len(row)} fields: expected "
                f"{len(header)}, one per header column"
            )
        rows.append(row)
        nums.append(line)
    return _Table(str(p), header, rows, nums)


def _floats(tab: _Table, column: str) -> np.ndarray:
    j = tab.header.index(column)
    out = np.empty(len(tab.rows))
    for i, row in enumerate(tab.rows):
        s = row[j].strip()
        try:
            x = float(s)
        except ValueError:
            what = "empty" if not s else f"{s!r} is not a number"
            raise LogError(f"{tab.where(column, i)}: {what}: expected a finite number") from None
        if not math.isfinite(x):
            raise LogError(
                f"{tab.where(column, i)}: {s!r}: expected a finite number (NaN or inf found)"
            )
        out[i] = x
    return out


def _times(tab: _Table, column: str, unit: str, min_samples: int):
    """Parse and check a time column; returns (absolute first stamp in s, relative times in s)."""
    j = tab.header.index(column)
    n = len(tab.rows)
    if n == 0:
        raise LogError(
            f"{tab.path}: column '{column}': no data rows after the header: expected at least "
            f"{min_samples} samples"
        )
    if n < min_samples:
        raise LogError(
            f"{tab.where(column, n - 1)}: the last of only {n} samples: expected at least "
            f"{min_samples} samples"
        )
    if unit == "ns":
        raw = []
        for i, row in enumerate(tab.rows):
            s = row[j].strip()
            try:
                raw.append(int(s))
            except ValueError:
                what = "empty" if not s else f"{s!r} is not an integer"
                raise LogError(
                    f"{tab.where(column, i)}: {what}: expected integer nanoseconds (a column in "
                    f"seconds is mapped with --map {column}=time_s)"
                ) from None
        first = raw[0]
        # integer arithmetic first: epoch nanoseconds do not fit a double exactly
        rel = np.array([r - first for r in raw], dtype=np.float64) * 1e-9
        absolute = first * 1e-9
    else:
        vals = _floats(tab, column)
        absolute = float(vals[0])
        rel = vals - vals[0]
    shown = [row[j].strip() for row in tab.rows]
    d = np.diff(rel)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        if d[i - 1] == 0:
            raise LogError(
                f"{tab.where(column, i)}: duplicate timestamp {shown[i]} (same as row {i}): "
                "expected strictly increasing time"
            )
        raise LogError(
            f"{tab.where(column, i)}: timestamp {shown[i]} is earlier than row {i} "
            f"({shown[i - 1]}): expected increasing time"
        )
    step = float(np.median(d))
    if unit == "s" and (abs(absolute) > _MAX_SECONDS or step > _MAX_STEP_S):
        raise LogError(
            f"{tab.where(column, 0)}: {shown[0]} s with median step {step:g} s: these look like "
            f"nanoseconds read as seconds: expected seconds (map the column as time_ns: "
            f"--map {column}=time_ns)"
        )
    if unit == "ns" and step < _MIN_STEP_NS * 1e-9:
        raise LogError(
            f"{tab.where(column, 0)}: median step {step * 1e9:g} ns: these look like seconds read "
            f"as nanoseconds: expected integer nanoseconds (map the column as time_s: "
            f"--map {column}=time_s)"
        )
    return absolute, rel


# ---------------------------------------------------------------- loading
def _files(source) -> list[Path]:
    if isinstance(source, (list, tuple)):
        out = []
        for s in source:
            out.extend(_files(s))
        return out
    p = Path(source)
    if p.is_dir():
        files = sorted(p.glob("*.csv"))
        if not files:
            raise LogError(f"log directory '{p}': no .csv files: expected one CSV per topic")
        return files
    if not p.exists():
        raise LogError(f"log '{p}': not found: expected a CSV file or a directory of CSV files")
    return [p]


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
            if (r.file is None or r.file in names[i]) and r.column in t.header
        ]
        if not targets:
            where = ", ".join(t.path for t in tables)
            cols = "; ".join(f"{Path(t.path).name}: {', '.join(t.header)}" for t in tables)
            raise LogError(
                f"{where}: column '{r.column}' (from --map {r.text}) not found in the header "
                f"(row 1): expected one of the columns ({cols})"
            )
        if len(targets) > 1 and r.field not in TIME_FIELDS:
            which = " and ".join(tables[i].path for i in targets)
            raise LogError(
                f"{which}: column '{r.column}' (from --map {r.text}) is in several files: "
                "expected FILE:COLUMN=FIELD to say which"
            )
        for i in targets:
            assign[i][r.field if r.field not in ("time_s", "time_ns", "time") else "time"] = (
                r.column,
                r.scale,
                r.field,
            )
            explicit_cols[i].add(r.column)
    for i, t in enumerate(tables):
        for col in t.header:
            if col in explicit_cols[i] or col not in AUTO_COLUMNS:
                continue
            f = AUTO_COLUMNS[col]
            key = "time" if f in TIME_FIELDS else f
            if key not in assign[i]:
                assign[i][key] = (col, 1.0, f)
    # a field may come from one column only
    seen = {}
    for i, t in enumerate(tables):
        for f, (col, _, _) in assign[i].items():
            if f == "time":
                continue
            if f in seen:
                j, cj = seen[f]
                raise LogError(
                    f"{tables[j].path}: column '{cj}' and {t.path}: column '{col}' both give "
                    f"'{f}' (header, row 1): expected one column per field (use --map)"
                )
            seen[f] = (i, col)
    return assign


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
        Outputs the caller needs (a model's); each must be provided.
    dt : float, optional
        Grid interval (s); default: the slowest output stream's median interval.
    gap_factor, max_gap : float
        An interval longer than ``gap_factor`` median intervals of its file (or
        than ``max_gap`` s) is a gap; the grid is split there.
    min_samples : int
        Fewest samples per file and per segment.
    vehicle : Vehicle, optional
        Lever arms for ``tau = T f`` (eq. 9); default the paper's vehicle.
    curve : ThrustCurve, optional
        PWM -> thrust; default the T200 at 16 V.

    Returns
    -------
    list of Experiment
        One per segment, in time order.

    Raises
    ------
    LogError
        One line naming the file, the column and the row.
    """
    mapping = list(mapping or ())
    rules = [m for m in mapping if isinstance(m, MapRule)] + parse_map(
        [m for m in mapping if not isinstance(m, MapRule)]
    )
    files = _files(source)
    tables = [read_table(f) for f in files]
    assign = _resolve(tables, rules)
    label = (
        files[0].name
        if len(files) == 1
        else f"{files[0].parent}/{{{','.join(f.name for f in files)}}}"
    )
    every = ", ".join(str(f) for f in files)
    provided = {f for a in assign for f in a if f != "time"}
    for o in outputs or ():
        if o not in provided:
            raise LogError(
                f"{every}: no column gives output '{o}' (header, row 1): expected a column "
                f"named {o} or --map COLUMN={o}"
            )
    if not provided & set(INPUT_FIELDS):
        raise LogError(
            f"{every}: no input column (header, row 1): expected thrusts f1..f5, PWM "
            f"pwm1..pwm5 or generalised forces X, Y, Z, K, M, N (or --map COLUMN=FIELD)"
        )
    kinds = {"thrust" if f in THRUSTS + PWMS else "force" for f in provided & set(INPUT_FIELDS)}
    if len(kinds) > 1:
        raise LogError(
            f"{every}: both thrusts/PWM and generalised forces are mapped (header, row 1): "
            "expected one kind of input"
        )
    curve = curve or t200_16v()
    streams = []  # (table, t_rel, {field: values}, first_abs)
    for tab, a in zip(tables, assign):
        fields = {f: v for f, v in a.items() if f != "time"}
        if not fields:
            continue
        if "time" not in a:
            raise LogError(
                f"{tab.path}: no time column (header, row 1): expected a column named time or "
                "%time, or --map COLUMN=time"
            )
        tcol, _, tfield = a["time"]
        unit = "ns" if tfield == "time_ns" else "s"
        first, trel = _times(tab, tcol, unit, min_samples)
        data = {}
        for f, (col, scale, _) in fields.items():
            vals = _floats(tab, col) * scale
            if f in PWMS:
                bad = np.flatnonzero(curve.out_of_range(vals))
                if bad.size:
                    lo, hi = curve.pwm_range
                    raise LogError(
                        f"{tab.where(col, int(bad[0]))}: {float(vals[bad[0]]):g} us: expected a "
                        f"PWM command within {lo:g}..{hi:g} us ({curve.name.split(':')[0]})"
                    )
                vals = curve.thrust(vals)
                f = "f" + f[3:]
            elif f in ANGLES:
                vals = np.unwrap(vals)  # a wrapped heading would be interpolated through 0
            data[f] = vals
        streams.append((tab, trel, data, first, tcol))
    origin = min(s[3] for s in streams)
    rel_streams = [
        (tab, trel + (first - origin), data, tcol) for tab, trel, data, first, tcol in streams
    ]
    out_streams = [s for s in rel_streams if set(s[2]) & set(OUTPUTS)] or rel_streams
    step = {id(s[0]): float(np.median(np.diff(s[1]))) for s in rel_streams}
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
    check_positive("dt", dt, "a positive grid interval (s)")
    start = max(s[1][0] for s in rel_streams)
    end = min(s[1][-1] for s in rel_streams)
    if end <= start:
        raise LogError(
            f"{every}: the files do not overlap in time (header, row 1): expected files "
            "recorded over the same period"
        )
    n = int(math.floor((end - start) / dt + 1e-9)) + 1
    grid = start + dt * np.arange(n)
    tol = 1e-6 * dt
    ok = np.ones(n, bool)
    held = []
    for tab, trel, _data, _tcol in rel_streams:
        thr = max_gap if max_gap is not None else gap_factor * step[id(tab)]
        idx = np.searchsorted(trel, grid + tol, side="right") - 1
        idx = np.clip(idx, 0, len(trel) - 1)
        at_sample = np.abs(trel[idx] - grid) <= tol
        nxt = np.minimum(idx + 1, len(trel) - 1)
        covered = at_sample | ((trel[nxt] - trel[idx]) <= thr)
        ok &= covered
        held.append(idx)
    segments = []
    k = 0
    while k < n:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j < n and ok[j]:
            j += 1
        segments.append((k, j))
        k = j
    notes = []
    keep = [(a, b) for a, b in segments if b - a >= min_samples]
    for a, b in segments:
        if b - a < min_samples:
            notes.append(
                f"dropped {b - a} samples at t = {grid[a]:.3f} s between gaps "
                f"(fewer than {min_samples})"
            )
    if not keep:
        # name the widest gap: the row where it ends
        worst = None
        for tab, trel, _data, tcol in rel_streams:
            d = np.diff(trel)
            i = int(np.argmax(d))
            ratio = d[i] / step[id(tab)]
            if worst is None or ratio > worst[0]:
                worst = (ratio, tab, tcol, i + 1, d[i])
        _, tab, tcol, i, gap = worst
        raise LogError(
            f"{tab.where(tcol, i)}: {gap:g} s gap; with the other files, no stretch of at least "
            f"{min_samples} samples at dt = {dt:g} s remains: expected a longer log without gaps"
        )
    vehicle = vehicle or default_vehicle()
    exps = []
    for si, (a, b) in enumerate(keep):
        g = grid[a:b]
        f = np.zeros((b - a, 5))
        tau = np.zeros((b - a, 6))
        outs = {}
        given = set()
        for (_tab, trel, data, _tcol), idx in zip(rel_streams, held):
            for name, vals in data.items():
                if name in THRUSTS:
                    f[:, THRUSTS.index(name)] = vals[idx[a:b]]
                    given.add(name)
                elif name in FORCES:
                    tau[:, FORCES.index(name)] = vals[idx[a:b]]
                    given.add(name)
                else:
                    outs[name] = np.interp(g, trel, vals)
        if kinds == {"thrust"}:
            tau = achieved(vehicle, f)
        src = (
            label
            if len(keep) == 1
            else f"{label} [segment {si + 1} of {len(keep)}, t = {g[0]:.3f}..{g[-1]:.3f} s]"
        )
        seg_notes = list(notes)
        if kinds == {"thrust"}:
            missing = [x for x in THRUSTS if x not in given]
            if missing:
                seg_notes.append(f"thrusts {', '.join(missing)} not in the log: taken as 0")
        exp = Experiment(t=g - g[0], tau=tau, outputs=outs, source=src, notes=seg_notes)
        exp.check()
        exps.append(exp)
    return exps


def load_experiments(sources, mapping=(), **kw) -> list[Experiment]:
    """Several logs (each a file or a directory of topic files): all their segments."""
    if isinstance(sources, (str, Path)):
        sources = [sources]
    out = []
    for s in sources:
        out.extend(load_experiment(s, mapping, **kw))
    dts = {round(e.dt, 9) for e in out}
    if len(dts) > 1:
        raise LogError(
            f"{', '.join(str(s) for s in sources)}: grid intervals {sorted(dts)} s differ: "
            "expected one sampling interval for all logs (pass dt)"
        )
    return out


# ---------------------------------------------------------------- writing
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
    ``thrusts`` (f1..f5 = pinv(T) tau, eq. 9) or ``pwm`` (pwm1..pwm5 through the
    inverse thrust curve, rounded to whole microseconds as an ESC receives them).
    """
    p = Path(path)
    cols = ["time"]
    data = [exp.t]
    if inputs == "forces":
        for name in forces:
            cols.append(name)
            data.append(exp.tau[:, FORCES.index(name)])
    elif inputs in ("thrusts", "pwm"):
        vehicle = vehicle or default_vehicle()
        if inputs == "thrusts":
            f = allocate(vehicle, exp.tau)
            cols += list(THRUSTS)
            data += [f[:, i] for i in range(5)]
        else:
            pwm = pwm_commands(exp.tau, vehicle, curve or t200_16v())
            cols += list(PWMS)
            data += [pwm[:, i] for i in range(5)]
    else:
        raise ValidationError(f"inputs = {inputs!r}: expected forces, thrusts or pwm")
    for name, y in exp.outputs.items():
        cols.append(name)
        data.append(y)
    arr = np.column_stack(data)
    with p.open("w", newline="") as fh:
        for c in comments:
            for line in str(c).splitlines():
                fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(cols)
        for row in arr:
            w.writerow([f"{x:.12g}" for x in row])
    return p
