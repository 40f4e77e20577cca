"""Thruster curves: ESC PWM command to thrust.

The thrusts f1..f5 of eq. (9) are forces; real logs usually record the PWM pulse
width sent to each ESC instead. A :class:`ThrustCurve` maps one to the other by
linear interpolation in a table of (PWM in microseconds, thrust). auvtune packages
Blue Robotics' measured T200 sheets at 10, 12, 14, 16, 18 and 20 V
(``data/t200/t200_<V>v.csv``, :func:`t200`); the default is 16 V. Each file's
header says where its numbers come from and how the few rows where the sheet's
thrust dips (by at most 7 gf, mostly at full command) were made monotone.

The second half of the module is the thruster *model* of the simulation:
per-thruster thrust limits read from such a curve, a first-order
lag, and the strategy that decides what gives when a demanded generalised
force is beyond the limits (:class:`ThrusterModel`). It is data: the optional
``[thruster_model]`` table of a vehicle file (see ``docs/realistic.md``), off
unless a vehicle file or ``--thrusters`` asks for it, so the paper's ideal
thrusters stay the default.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np

from .errors import ValidationError
from .files import packaged_text, packaged_toml, read_text, read_toml
from .validation import (
    MISSING,
    Array,
    Boolean,
    ListOf,
    Options,
    Real,
    String,
    Table,
    check,
    check_fields,
    invalid,
    resolve_path,
    sourced,
)

#: Standard gravity: kilogram-force to newton.
G0 = 9.80665
#: Neutral ESC command (us).
NEUTRAL_PWM = 1500.0


@dataclasses.dataclass(frozen=True)
class ThrustCurve:
    """A monotone PWM -> thrust table.

    Attributes
    ----------
    pwm_us : ndarray
        Strictly increasing pulse widths (microseconds).
    thrust_n : ndarray
        Thrust at each pulse width (N); non-decreasing, zero in the dead band.
    name, source : str
        What the table is and where it came from (the file's header comment).
    """

    pwm_us: np.ndarray
    thrust_n: np.ndarray
    name: str = "thrust curve"
    source: str = ""

    @property
    def pwm_range(self) -> tuple[float, float]:
        return float(self.pwm_us[0]), float(self.pwm_us[-1])

    @property
    def max_forward(self) -> float:
        """Largest thrust (N), at the top of the PWM range."""
        return float(self.thrust_n.max())

    @property
    def max_reverse(self) -> float:
        """Most negative thrust (N)."""
        return float(self.thrust_n.min())

    @property
    def dead_band(self) -> tuple[float, float]:
        """The PWM interval of zero thrust (us)."""
        zero = np.flatnonzero(self.thrust_n == 0.0)
        if zero.size == 0:
            return (NEUTRAL_PWM, NEUTRAL_PWM)
        return float(self.pwm_us[zero[0]]), float(self.pwm_us[zero[-1]])

    def out_of_range(self, pwm) -> np.ndarray:
        """Boolean mask of commands outside the table (no extrapolation is done)."""
        p = np.asarray(pwm, float)
        lo, hi = self.pwm_range
        return ~((p >= lo) & (p <= hi))

    def thrust(self, pwm) -> np.ndarray:
        """Thrust (N) for PWM commands (us), linear between table rows.

        Raises
        ------
        ValidationError
            A command outside the table's range (extrapolating a thruster curve
            would invent thrust the thruster cannot make).
        """
        p = np.asarray(pwm, float)
        bad = self.out_of_range(p)
        if np.any(bad):
            i = int(np.flatnonzero(bad.ravel())[0])
            lo, hi = self.pwm_range
            within = Real(lo=lo, hi=hi, unit="us").describe()
            raise invalid(
                f"PWM command [{i}]",
                float(p.ravel()[i]),
                f"{within}, the range of the thrust table ({self.name})",
            )
        return np.interp(p, self.pwm_us, self.thrust_n)

    def pwm(self, thrust) -> np.ndarray:
        """Inverse: the PWM (us) that gives ``thrust`` (N); 1500 us for zero.

        Thrust beyond the table's limits is clipped to them: the command that
        comes closest.
        """
        f = np.clip(np.asarray(thrust, float), self.max_reverse, self.max_forward)
        lo_db, hi_db = self.dead_band
        fwd = self.pwm_us >= hi_db
        rev = self.pwm_us <= lo_db
        out = np.full(f.shape, NEUTRAL_PWM)
        pos, neg = f > 0, f < 0
        out[pos] = np.interp(f[pos], self.thrust_n[fwd], self.pwm_us[fwd])
        out[neg] = np.interp(f[neg], self.thrust_n[rev], self.pwm_us[rev])
        return out


#: Largest magnitude of a thrust in a table (kgf or N): beyond any thruster, and small enough
#: for the conversion to N and the allocation's products to stay finite.
MAX_TABLE_THRUST = 1e9
_TABLE_THRUST = Array(lo=-MAX_TABLE_THRUST, hi=MAX_TABLE_THRUST, monotonic="non-decreasing")
#: The columns of a thrust table, in file units (one of the two thrust columns).
CURVE_COLUMNS = {
    "pwm_us": Array(min_size=2, monotonic="increasing"),
    "thrust_kgf": _TABLE_THRUST,
    "thrust_n": _TABLE_THRUST,
}


#: Supply voltages of the packaged, measured T200 sheets.
T200_VOLTAGES = (10, 12, 14, 16, 18, 20)
#: The packaged curves by name (``curve = "t200_12v"`` in a ``[thruster_model]`` table): voltage.
PACKAGED_CURVES = {f"t200_{v}v": v for v in T200_VOLTAGES}
DEFAULT_VOLTAGE = 16


def load_curve(path: str | Path | None = None) -> ThrustCurve:
    """Read a thrust table: CSV with ``pwm_us`` and ``thrust_kgf`` (or ``thrust_n``) columns.

    Lines starting with ``#`` before the header are the table's documentation
    and are kept as :attr:`ThrustCurve.source`; other columns are ignored.
    ``None`` gives the T200 at 16 V (:func:`t200`).
    """
    if path is None:
        return t200(DEFAULT_VOLTAGE)
    return _parse_curve(
        read_text(path, "thrust curve file", "a CSV file of pwm_us, thrust_kgf"), str(path)
    )


@functools.lru_cache(maxsize=len(T200_VOLTAGES))
def t200(voltage: int = DEFAULT_VOLTAGE) -> ThrustCurve:
    """Blue Robotics' measured T200 curve at ``voltage`` (10, 12, 14, 16, 18 or 20 V).

    From the manufacturer's performance sheet (Basic ESC R3, bollard thrust,
    4 us steps); see the packaged file's header (:attr:`ThrustCurve.source`).
    """
    v = check("voltage", voltage, Options(*T200_VOLTAGES))
    name = f"t200/t200_{v}v.csv"
    return _parse_curve(packaged_text(name), name)


def _parse_curve(text: str, where: str) -> ThrustCurve:
    """The :class:`ThrustCurve` of a table's text (``where`` names it in messages)."""
    comments, rows = [], []
    header = None
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if header is None:
                comments.append(s.lstrip("# "))
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            header = cells
            continue
        rows.append((n, cells))
    if header is None or "pwm_us" not in header or not ({"thrust_kgf", "thrust_n"} & set(header)):
        raise invalid(
            "header", header, "columns pwm_us and thrust_kgf (or thrust_n)", source=where
        )
    kgf = "thrust_kgf" in header
    columns = ("pwm_us", "thrust_kgf" if kgf else "thrust_n")
    at = [header.index(c) for c in columns]
    values: list[list[float]] = [[], []]
    for n, cells in rows:
        try:
            for col, i in zip(values, at):
                col.append(float(cells[i]))
        except (ValueError, IndexError):
            raise invalid(f"line {n}", ",".join(cells), "two numbers", source=where) from None
    table = check_fields(dict(zip(columns, values)), CURVE_COLUMNS, source=where)
    p, f = table["pwm_us"], table[columns[1]] * (G0 if kgf else 1.0)
    name = comments[0] if comments else where
    return ThrustCurve(p, f, name=name, source="\n".join(comments))


def t200_16v() -> ThrustCurve:
    """The measured T200 curve at 16 V, the default (:func:`t200`)."""
    return t200(16)


# ============================================================ thruster model
#: The forces the controllers demand (tau_c = (X, 0, Z, 0, 0, N)), by index in ``tau``.
DEMANDED = {"X": 0, "Z": 2, "N": 5}
ALLOCATIONS = ("priority", "scale")
#: Most thrusters a vehicle may have (the kernels' per-thruster slots).
MAX_THRUSTERS = 12
PACKAGED_CURVE = "t200_16v"  # the default curve of a [thruster_model] table
_FORWARD = Real(lo=0.0, unit="N")
_REVERSE = Real(hi=0.0, unit="N")
#: The ``[thruster_model]`` table: key -> constraint (see :func:`model_from_dict`).
MODEL_FIELDS = {
    "curve": [Options(*PACKAGED_CURVES), String(desc="a CSV path")],
    "lag": Real(lo=0.0, unit="s"),
    "allocation": Options(*ALLOCATIONS),
    "priority": ListOf(Options(*DEMANDED), length=len(DEMANDED), unique=True),
    "dead_band": Real(lo=0.0, unit="N"),
    "max_forward": [
        _FORWARD,
        Array(
            (None,), lo=0.0, min_size=1, desc="a list of finite numbers >= 0 (N), one per thruster"
        ),
    ],
    "max_reverse": [
        _REVERSE,
        Array(
            (None,), hi=0.0, min_size=1, desc="a list of finite numbers <= 0 (N), one per thruster"
        ),
    ],
    "limits": Boolean(),
}
MODEL_KEYS = tuple(MODEL_FIELDS)
#: Constraints of a :class:`ThrusterModel`'s own fields, however it is built.
_MODEL_ATTRIBUTES = {
    "f_min": Array((None,), finite=False, hi=0.0, min_size=1, unit="N"),
    "f_max": Array((None,), finite=False, lo=0.0, min_size=1, unit="N"),
    **{k: MODEL_FIELDS[k] for k in ("lag", "allocation", "priority", "dead_band", "limits")},
    "curve": String(),
}


@dataclasses.dataclass(frozen=True)
class ThrusterModel:
    """Real thrusters: limits, first-order lag and a saturating allocation.

    Attributes
    ----------
    f_min, f_max : tuple of floats
        Thrust limits (N), ``f_min <= 0 <= f_max``: one value for every thruster,
        or one per thruster of the vehicle (:meth:`limits_for`). The limit is on
        the thrust ``f_i`` itself, whatever sign the generalised force it
        serves has in the dynamics: with Table 1's literal signs the yaw and
        pitch input gains are negative (b_yaw = 1 / (I_z - N_rdot) = -2.06),
        but the allocation ``f = pinv(T) tau`` of eq. (9) does not involve
        them, so the limits are mapped through ``pinv(T)`` only.
    lag : float
        Time constant T (s) of the thrust response ``T f_dot = f_cmd - f``
        (0: instant). Discretised exactly under the zero-order hold of the
        command (see :meth:`lag_coefficients`).
    allocation : {"priority", "scale"}
        What gives when the demand is beyond the limits (:func:`allocate`).
    priority : tuple of "X", "Z", "N"
        Highest priority first (``priority`` strategy).
    dead_band : float
        Thrust magnitude (N) below which a thruster produces nothing (0: none).
    limits : bool
        ``False`` leaves the thrust unlimited (lag only).
    curve : str
        Where the limits came from (a packaged table's name or a CSV path).
    """

    f_min: tuple = (-math.inf,)
    f_max: tuple = (math.inf,)
    lag: float = 0.0
    allocation: str = "priority"
    priority: tuple = ("N", "Z", "X")
    dead_band: float = 0.0
    limits: bool = True
    curve: str = ""

    def __post_init__(self):
        for name, spec in _MODEL_ATTRIBUTES.items():
            check(f"thruster_model.{name}", getattr(self, name), spec)

    # -- derived ------------------------------------------------------------------
    def limits_for(self, n: int, source: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper thrust limits (N) of ``n`` thrusters; ``-inf, inf`` when limits are off.

        Raises
        ------
        ValidationError
            The model gives per-thruster limits for another number of thrusters.
        """
        for name, v in (("max_reverse", self.f_min), ("max_forward", self.f_max)):
            if len(v) not in (1, n):
                raise invalid(
                    f"thruster_model.{name}",
                    f"{len(v)} values",
                    f"one value, or {n} (one per thruster of the vehicle)",
                    source=source,
                )
        if not self.limits:
            return np.full(n, -math.inf), np.full(n, math.inf)
        lo = np.broadcast_to(np.asarray(self.f_min, np.float64), (n,)).copy()
        return lo, np.broadcast_to(np.asarray(self.f_max, np.float64), (n,)).copy()

    def lag_coefficients(self, dt: float) -> tuple[float, float]:
        """``(e, g)`` of the exact discretisation of ``T f_dot = c - f`` over one interval.

        With the command ``c`` held over ``[t_k, t_k + dt]`` and ``f_k`` the
        thrust at ``t_k``: ``f(t_k + dt) = c + (f_k - c) e`` with
        ``e = exp(-dt / T)``, and the mean thrust over the interval (the one
        the plant receives, held: it delivers the exact impulse) is
        ``c + (f_k - c) g`` with ``g = (T / dt) (1 - e)``. Both are convex
        combinations of ``f_k`` and ``c``, so a thrust inside its limits stays
        inside. ``T = 0`` gives ``e = g = 0``: no lag.
        """
        if self.lag <= 0.0:
            return 0.0, 0.0
        e = math.exp(-dt / self.lag)
        return e, -(self.lag / dt) * math.expm1(-dt / self.lag)

    def force_interval(self, column) -> tuple[float, float]:
        """Feasible interval ``[F_lo, F_hi]`` of a single force whose thrusts are ``f = a F``.

        ``column`` is the allocation column ``a = pinv(T)[:, axis]``. For
        ``a_i > 0`` the limits give ``f_min_i / a_i <= F <= f_max_i / a_i``;
        for ``a_i < 0`` the inequalities turn over. Signs of the input gains
        of the dynamics play no part (see the class docstring).
        """
        a = np.asarray(column, np.float64)
        lo, hi = self.limits_for(a.shape[0])
        F_lo, F_hi = -math.inf, math.inf
        for j in range(a.shape[0]):
            if a[j] > 0:
                F_lo, F_hi = max(F_lo, lo[j] / a[j]), min(F_hi, hi[j] / a[j])
            elif a[j] < 0:
                F_lo, F_hi = max(F_lo, hi[j] / a[j]), min(F_hi, lo[j] / a[j])

        def inside(F):
            with np.errstate(
                invalid="ignore"
            ):  # 0 * inf where a thruster does not serve the force
                f = a * F
            return bool(np.all((a == 0) | ((f >= lo) & (f <= hi))))

        # the quotients are rounded: step inwards until every a_i F is within its limit
        # to the last bit
        while not inside(F_hi):
            F_hi = float(np.nextafter(F_hi, -np.inf))
        while not inside(F_lo):
            F_lo = float(np.nextafter(F_lo, np.inf))
        return float(F_lo), float(F_hi)

    def force_limits(self, Ta) -> dict[str, tuple[float, float]]:
        """What the thrusters can give on each demanded axis alone: ``{"X": (lo, hi), ...}``.

        ``Ta`` is the allocation matrix ``pinv(T)`` of eq. (9)
        (:func:`auvtune.allocation.allocation_matrix`); each interval is
        :meth:`force_interval` of its column (N for X and Z, N m for N).
        """
        Ta = np.asarray(Ta)
        return {ax: self.force_interval(Ta[:, j]) for ax, j in DEMANDED.items()}

    def groups(self, Ta) -> np.ndarray:
        """Groups of the ``priority`` strategy: demanded axes that share thrusters.

        Returns an int array (G, 3) of indices into ``tau`` (X = 0, Z = 2,
        N = 5), highest priority first, -1 for an empty slot. With eq. (9)'s
        geometry X and N share f3, f4 and Z alone drives f1, f2, f5, so the
        priority decides between surge and heading only, and heave is scaled
        on its own thrusters. On the BlueROV2 Heavy the verticals also trim the
        horizontals' pitch moment, so X, Z and N form one group of three.
        """
        Ta = np.asarray(Ta)
        axes = [DEMANDED[a] for a in self.priority]
        used = {m: set(np.flatnonzero(Ta[:, m] != 0).tolist()) for m in axes}
        groups: list[list[int]] = []
        for m in axes:  # in priority order, so each group lists its axes highest first
            hit = [g for g in groups if any(used[m] & used[o] for o in g)]
            if not hit:
                groups.append([m])
                continue
            merged = [x for g in hit for x in g] + [m]
            groups = [g for g in groups if g not in hit] + [sorted(merged, key=axes.index)]
        out = np.full((len(groups), 3), -1, np.int64)
        for i, g in enumerate(groups):
            out[i, : len(g)] = g
        return out

    def to_dict(self) -> dict:
        """The ``[thruster_model]`` table, limits explicit (:func:`model_from_dict` reads it).

        Infinite limits (a model without them, built in code) are left out: a file holds
        finite numbers, and with ``limits = false`` the reader takes none.
        """
        d = {
            "lag": float(self.lag),
            "allocation": self.allocation,
            "priority": list(self.priority),
            "dead_band": float(self.dead_band),
            "limits": bool(self.limits),
        }
        for key, lim in (("max_forward", self.f_max), ("max_reverse", self.f_min)):
            if all(math.isfinite(x) for x in lim):
                d[key] = _listed(lim)
        if self.curve:
            d["curve"] = self.curve
        return d


def _listed(limits: tuple):
    """A limit as a vehicle file writes it: one number for every thruster, else a list."""
    return float(limits[0]) if len(limits) == 1 else [float(x) for x in limits]


def _limits(limit) -> tuple | None:
    """One limit for every thruster, or one per thruster, as a tuple of floats."""
    if limit is None:
        return None
    if isinstance(limit, float):
        return (limit,)
    return tuple(float(x) for x in limit)


def model_from_dict(d: dict, source: str = "<dict>", base: Path | None = None) -> ThrusterModel:
    """The :class:`ThrusterModel` of a ``[thruster_model]`` table, checked by :data:`MODEL_FIELDS`.

    Keys: ``curve`` (``"t200_16v"``, a packaged measured T200 curve
    ``"t200_<V>v"`` for V in :data:`T200_VOLTAGES`, or a CSV path,
    relative to ``base``, the vehicle file's folder), ``max_forward`` /
    ``max_reverse`` (override the curve: one number, or one per thruster), ``lag`` (s),
    ``allocation`` (``priority`` or ``scale``), ``priority`` (e.g.
    ``["N", "Z", "X"]``), ``dead_band`` (N), ``limits`` (bool).
    """
    kw = check_fields(d, MODEL_FIELDS, source=source, prefix="thruster_model.")
    curve_name = kw.pop("curve", None)
    f_max, f_min = _limits(kw.pop("max_forward", None)), _limits(kw.pop("max_reverse", None))
    if kw.get("limits") is False and curve_name is None and f_max is None and f_min is None:
        f_max, f_min, curve_name = (math.inf,), (-math.inf,), ""  # none applied, none read
    curve_name = PACKAGED_CURVE if curve_name is None else curve_name
    if f_max is None or f_min is None:
        curve, _ = _named_curve(curve_name, base, field="thruster_model.curve", source=source)
        f_max = f_max or (curve.max_forward,)
        f_min = f_min or (curve.max_reverse,)
    with sourced(source):
        return ThrusterModel(f_min=f_min, f_max=f_max, curve=curve_name, **kw)


def _named_curve(
    name: str, base: Path | None, field: str = "curve", source: str | None = None
) -> tuple[ThrustCurve, str]:
    """A table's ``curve``: a packaged T200 sheet by name, or a CSV path relative to
    ``base`` (the vehicle file's folder); returns it and its name (the absolute path for a
    CSV). A CSV that cannot be read is refused as ``field`` of ``source``: the file that
    names the curve is the one to fix."""
    if name in PACKAGED_CURVES:
        return t200(PACKAGED_CURVES[name]), name
    path = resolve_path(name, base)
    try:
        return load_curve(path), str(Path(path).resolve())
    except ValidationError as exc:
        raise invalid(
            field,
            name,
            f"one of {', '.join(PACKAGED_CURVES)} or a readable CSV of pwm_us, thrust_kgf "
            f"relative to the vehicle file ({exc})",
            source=source,
        ) from None


def default_model() -> ThrusterModel:
    """The packaged realistic thrusters: T200 at 16 V on every thruster.

    The table is ``data/scenarios/t200.toml``.
    """
    name = "scenarios/t200.toml"
    return model_from_dict(packaged_toml(name)["thruster_model"], source=name)


def load_model(name_or_path: str | Path) -> ThrusterModel:
    """``"t200"`` (the packaged model) or a TOML file with a ``[thruster_model]`` table."""
    if str(name_or_path) == "t200":
        return default_model()
    p = Path(name_or_path)
    data = read_toml(p, "--thrusters", expected="'ideal', 't200' or a TOML file")
    if "thruster_model" not in data:
        raise invalid("thruster_model", MISSING, "a table [thruster_model]", source=str(p))
    return model_from_dict(data["thruster_model"], source=str(p), base=p.parent)


# ===================================================================== mixer
#: The normalised commands a mixer may combine (joystick axes, each in [-1, 1]).
COMMANDS = ("surge", "strafe", "heave", "yaw", "roll", "pitch")
#: The ``[mixer]`` table of a vehicle file (:func:`mixer_from_dict`).
MIXER_FIELDS = {
    "commands": ListOf(Options(*COMMANDS), unique=True, nonempty=True),
    "neutral": Real(lo=0.0, closed="neither", unit="us"),
    "span": Real(lo=0.0, closed="neither", unit="us"),
    "curve": [Options(*PACKAGED_CURVES), String(desc="a CSV path")],
    "matrix": Table(),
}


@dataclasses.dataclass(frozen=True)
class Mixer:
    """Normalised commands to thruster PWM and thrust, as a vehicle's autopilot mixes them.

    ``pwm_j = neutral + span * gain * sum_c matrix[j, c] * command_c``, clipped to the
    curve's PWM range (the ESC's), then ``f_j = curve.thrust(pwm_j)``. ``gain`` is the
    throttle (1: full range), per sample.

    Attributes
    ----------
    commands : tuple of str
        The commands, in the order of the matrix columns (:data:`COMMANDS`).
    matrix : tuple of tuples (n, C)
        One row per thruster (the vehicle's order), one column per command.
    neutral, span : float
        PWM (us) of a zero command, and the change of a mix value of 1 at full gain.
    curve : ThrustCurve
        PWM to thrust of every thruster.
    curve_name : str
        Where the curve came from (a packaged name or a path).
    """

    commands: tuple
    matrix: tuple
    neutral: float
    span: float
    curve: ThrustCurve
    curve_name: str = PACKAGED_CURVE

    def pwm(self, commands: np.ndarray, gain: np.ndarray | float = 1.0) -> np.ndarray:
        """PWM (K, n) of the commands (K, C) at the gains (K,), within the curve's range."""
        c = np.asarray(commands, np.float64)
        g = np.broadcast_to(np.asarray(gain, np.float64), c.shape[:1])
        lo, hi = self.curve.pwm_range
        M = np.array(self.matrix, np.float64)
        return np.clip(self.neutral + self.span * g[:, None] * (c @ M.T), lo, hi)

    def thrusts(self, commands: np.ndarray, gain: np.ndarray | float = 1.0) -> np.ndarray:
        """Thrusts (K, n) in N of the commands (K, C) at the gains (K,)."""
        return self.curve.thrust(self.pwm(commands, gain))

    def to_dict(self, names) -> dict:
        """The ``[mixer]`` table (``names``: the thrusters' names, the matrix's rows)."""
        return {
            "commands": list(self.commands),
            "neutral": float(self.neutral),
            "span": float(self.span),
            "curve": self.curve_name,
            "matrix": {n: [float(x) for x in row] for n, row in zip(names, self.matrix)},
        }


def mixer_from_dict(d: dict, names, source: str = "<dict>", base: Path | None = None) -> Mixer:
    """The :class:`Mixer` of a ``[mixer]`` table for thrusters ``names`` (:data:`MIXER_FIELDS`).

    ``matrix`` has one key per thruster name, each a list of one coefficient per command.
    """
    kw = check_fields(
        d,
        MIXER_FIELDS,
        source=source,
        prefix="mixer.",
        required=("commands", "matrix"),
    )
    commands = kw["commands"]
    rows = kw["matrix"]
    for key in rows:
        if key not in names:
            raise invalid(
                f"mixer.matrix.{key}",
                rows[key],
                f"a row named after a thruster ({', '.join(names)})",
                source=source,
            )
    matrix = np.zeros((len(names), len(commands)))
    coeff = Array(
        (len(commands),),
        lo=-1e3,
        hi=1e3,
        desc=f"a list of {len(commands)} numbers, one per command ({', '.join(commands)})",
    )
    for j, name in enumerate(names):
        if name not in rows:
            raise invalid(
                f"mixer.matrix.{name}",
                MISSING,
                f"a row for every thruster ({len(commands)} coefficients)",
                source=source,
            )
        matrix[j] = check(f"mixer.matrix.{name}", rows[name], coeff, source=source)
    # a CSV by absolute path: a vehicle written elsewhere (identify --out) still finds it
    curve, curve_name = _named_curve(
        kw.get("curve", PACKAGED_CURVE), base, field="mixer.curve", source=source
    )
    return Mixer(
        commands=tuple(commands),
        matrix=tuple(tuple(float(x) for x in row) for row in matrix),
        neutral=float(kw.get("neutral", NEUTRAL_PWM)),
        span=float(kw.get("span", 400.0)),
        curve=curve,
        curve_name=curve_name,
    )
