"""Reference signals, the smoothing filter and the desired states of the controllers.

A :class:`Reference` is a signal sampled on the controller's time grid
``t_k = k dt, k = 0..K`` with its first and second derivatives. It is either
*raw* (analytic derivatives between discontinuities, zero for steps: no
impulses) or *smoothed* by the paper's second-order filter

    x_ddot = omega_o^2 (r - x) - 2 zeta omega_o x_dot,   zeta = 1, omega_o = 2,

discretised exactly (zero-order hold on r, matrix exponential), zero initial
state; its second derivative at t_k comes from the filter equation.

Signals:

* ``schedule``: Table 2's piecewise-constant schedule of the subsystem;
* ``step``, ``ramp``, ``parabolic``, ``sinusoid``: Table 3's test signals,
  ``A``, ``A t``, ``A t^2 / 2``, ``A sin(omega t)``;
* :func:`waypoints` (the paper's step 3) and :func:`from_csv` for user signals.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import sys
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from .errors import ValidationError
from .files import read_text, read_toml
from .resources import BoundedCache, grid_alternative, preflight, read_only
from .validation import (
    MAGNITUDE,
    MAX_MAGNITUDE,
    Array,
    InstanceOf,
    Options,
    Real,
    String,
    check,
    check_fields,
    invalid,
    sourced,
)
from .vehicle import Vehicle

SIGNALS = ("schedule", "step", "ramp", "parabolic", "sinusoid")
TEST_SIGNALS = ("step", "ramp", "parabolic", "sinusoid")
DEFAULT_DT = 0.01
SCHEDULE_DURATION = 30.0
#: Duration of Table 3's test signals. The paper gives none; see docs/model.md.
TEST_DURATION = 10.0

# Table 2: values on (0, 6], (6, 12], ..., (24, 30]; 0 at t = 0.
TABLE2_SCHEDULES = {
    "surge": (1.5, 1.0, 0.5, 1.8, 0.0),
    "heading": (math.pi / 4, math.pi / 9, -math.pi / 18, -math.pi / 4, 0.0),
    "diving": (1.3, 0.3, 1.7, 0.2, 2.0),
}
DESIRED_MODES = ("paper", "feasible")


@dataclasses.dataclass(frozen=True)
class Reference:
    """A reference sampled at ``t_k = k dt``: value and first two derivatives."""

    name: str
    dt: float
    value: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    smoothed: bool = False
    omega_o: float | None = None
    zeta_o: float | None = None

    @property
    def t(self) -> np.ndarray:
        return np.arange(len(self.value)) * self.dt

    @property
    def steps(self) -> int:
        """Number of samples K + 1."""
        return len(self.value)


#: The grid of every reference: a sample interval and a duration (s).
_SECONDS = Real(lo=0.0, closed="neither", desc="a positive number of seconds")


def _grid(duration: float, dt: float) -> np.ndarray:
    dt = check("dt", dt, _SECONDS)  # a float: an integer dt of 2**70 is not an int64
    duration = check("duration", duration, _SECONDS)
    intervals = duration / dt
    # a dt of 1e-320 makes the count inf, which round() refuses: the largest float, refused below
    K = int(round(intervals)) if math.isfinite(intervals) else int(sys.float_info.max)
    if K < 1:
        raise ValidationError(
            f"duration = {duration!r}: expected at least one sample interval dt = {dt}"
        )
    check_grid(duration, dt, K + 1)
    return np.arange(K + 1) * dt


def check_grid(duration: float, dt: float, samples: int, signals: int = 1) -> None:
    """Refuse a reference grid of ``samples`` (K + 1) over the resource limits, before allocating.

    A reference holds its times, value and two derivatives on the grid, ``signals`` times
    (one per smoothing filter searched).
    """
    shape = (samples,) if signals == 1 else (signals, samples)
    arrays = [(name, shape) for name in ("t", "value", "d1", "d2")]
    preflight(
        "duration / dt",
        f"{duration:g} s / {dt:g} s",
        arrays,
        samples=samples,
        counts="the reference grid",
        alternative=grid_alternative(duration, dt),
    )


def piecewise(
    times,
    values,
    duration: float,
    dt: float = DEFAULT_DT,
    name: str = "waypoints",
    initial: float = 0.0,
) -> Reference:
    """Piecewise-constant reference: ``values[i]`` on ``(times[i-1], times[i]]``.

    ``initial`` is the value at t = 0 (Table 2's schedules start at 0). Held
    after the last time. Derivatives are zero (no impulses at the jumps).
    """
    t = _grid(duration, dt)
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    if times.shape != values.shape or times.ndim != 1 or len(times) == 0:
        raise ValidationError(
            f"{name}: times and values = {times.shape}, {values.shape}: "
            "expected equal-length lists"
        )
    if np.any(np.diff(times) <= 0) or times[0] <= 0:
        raise ValidationError(
            f"{name}: times = {times.tolist()}: expected positive, strictly increasing times"
        )
    if not np.all(np.isfinite(values)):
        raise ValidationError(f"{name}: values = {values.tolist()}: expected finite numbers")
    # Compare on the sample index so that t = 6.00 belongs to (0, 6] exactly.
    k = np.arange(len(t))
    with np.errstate(over="ignore"):  # a time of 1e308 s: an edge at inf, never reached
        edges = times / dt
    idx = np.searchsorted(edges + 1e-6, k, side="left")
    y = values[np.minimum(idx, len(values) - 1)]
    y[0] = initial
    z = np.zeros_like(y)
    return Reference(name, dt, y, z, z.copy())


def schedule(subsystem: str, dt: float = DEFAULT_DT) -> Reference:
    """Table 2's reference schedule of ``subsystem`` on 0..30 s."""
    if subsystem not in TABLE2_SCHEDULES:
        raise ValidationError(
            f"subsystem = {subsystem!r}: expected one of {', '.join(TABLE2_SCHEDULES)}"
        )
    return piecewise(
        [6, 12, 18, 24, 30],
        TABLE2_SCHEDULES[subsystem],
        SCHEDULE_DURATION,
        dt,
        name=f"schedule-{subsystem}",
    )


#: The shape arguments of :func:`test_signal` (the grid's are checked by the grid).
TEST_SIGNAL_FIELDS = {
    "kind": Options(*SIGNALS[1:]),
    # bounded so that a omega^2 and a t^2 stay finite; a faster sinusoid aliases anyway
    "amplitude": Real(lo=-MAX_MAGNITUDE, hi=MAX_MAGNITUDE),
    "omega": Real(lo=0.0, hi=1e6, unit="rad/s"),
}
#: The smoothing filter's fastest rate times the sample interval, at most (:func:`smoothed`).
#: The exact discretisation is accurate there (a critically damped step to 1e-16), loses
#: digits beyond (4.7e-9 at 1e8) and overflows to NaN near 1e16; a critically damped filter
#: that fast follows a step within a sample anyway.
MAX_FILTER_RATE_DT = 1000.0
#: The smoothing filter's parameters (:func:`smoothed`).
SMOOTHING_FIELDS = {
    "omega_o": Real(lo=0.0, closed="neither", unit="rad/s"),
    "zeta_o": Real(lo=0.0, closed="neither"),
}


def test_signal(
    kind: str,
    duration: float = TEST_DURATION,
    dt: float = DEFAULT_DT,
    amplitude: float = 1.0,
    omega: float = 1.0,
) -> Reference:
    """Table 3's test signals in their textbook unit forms (scaled by ``amplitude``)."""
    check_fields({"kind": kind, "amplitude": amplitude, "omega": omega}, TEST_SIGNAL_FIELDS)
    t = _grid(duration, dt)
    a = float(amplitude)
    omega = float(omega)
    if kind == "step":
        y = np.full_like(t, a)
        y[0] = 0.0  # 0 at t = 0 like Table 2's schedules: the step happens at 0+
        d1 = np.zeros_like(t)
        d2 = np.zeros_like(t)
    elif kind == "ramp":
        y, d1, d2 = a * t, np.full_like(t, a), np.zeros_like(t)
    elif kind == "parabolic":
        y, d1, d2 = a * t**2 / 2, a * t, np.full_like(t, a)
    elif kind == "sinusoid":
        y, d1, d2 = (
            a * np.sin(omega * t),
            a * omega * np.cos(omega * t),
            -a * omega**2 * np.sin(omega * t),
        )
    else:
        raise ValidationError(f"signal = {kind!r}: expected one of {', '.join(SIGNALS)}")
    return Reference(kind, dt, y, d1, d2)


def make(
    signal: str,
    subsystem: str,
    dt: float = DEFAULT_DT,
    duration: float | None = None,
    smooth: bool = False,
    omega_o: float = 2.0,
    zeta_o: float = 1.0,
) -> Reference:
    """Build a named reference for a subsystem (``schedule`` or a test signal)."""
    if signal == "schedule":
        ref = schedule(subsystem, dt)
        if duration is not None and abs(duration - SCHEDULE_DURATION) > 1e-12:
            ref = piecewise(
                [6, 12, 18, 24, 30],
                TABLE2_SCHEDULES[subsystem],
                duration,
                dt,
                name=f"schedule-{subsystem}",
            )
    elif signal in TEST_SIGNALS:
        ref = test_signal(signal, TEST_DURATION if duration is None else duration, dt)
    else:
        raise ValidationError(f"signal = {signal!r}: expected one of {', '.join(SIGNALS)}")
    return smoothed(ref, omega_o, zeta_o) if smooth else ref


#: Smoothed references by everything that decides them: a report smooths the same few
#: schedules hundreds of times (every study, Table 3, the sensitivity runs), and each is a
#: Python loop of one step per sample.
_SMOOTHED = BoundedCache(64 * 2**20)


def smoothed(ref: Reference, omega_o: float = 2.0, zeta_o: float = 1.0) -> Reference:
    """Pass a reference through the paper's second-order smoothing filter.

    Exact zero-order-hold discretisation of
    ``x_ddot = omega_o^2 (r - x) - 2 zeta_o omega_o x_dot`` from rest.

    The result is remembered (:data:`_SMOOTHED`, by the reference's name, ``dt`` and
    values and the filter's parameters), so its arrays are read-only.
    """
    got = check_fields({"omega_o": omega_o, "zeta_o": zeta_o}, SMOOTHING_FIELDS)
    check("ref", ref, InstanceOf(Reference))
    w, z = got["omega_o"], got["zeta_o"]
    # The filter's fastest rate is about omega_o max(1, 2 zeta_o); far past the sample rate
    # the discretisation loses its accuracy, then overflows: omega_o = 1e100 gave a
    # reference of NaN, and NaN figures, silently.
    top = MAX_FILTER_RATE_DT / (max(1.0, 2.0 * z) * ref.dt)
    if not w <= top:
        raise invalid(
            "omega_o",
            w,
            f"at most {top:.4g} rad/s: omega_o max(1, 2 zeta_o) dt <= {MAX_FILTER_RATE_DT:g} "
            f"(zeta_o = {z:g}, dt = {ref.dt:g} s): the filter's fastest rate, past which its "
            "discretisation loses digits",
        )
    r = np.asarray(ref.value)
    if r.dtype.kind not in "biuf":  # no bytes that stand for the values
        return _smooth(ref, w, z)
    key = (ref.name, ref.dt, w, z, r.dtype.str, r.shape, r.tobytes())
    out = _SMOOTHED.get(key)
    if out is None:
        out = _smooth(ref, w, z)
        read_only(out.value, out.d1, out.d2)
        _SMOOTHED.put(key, out, 4 * r.nbytes)  # three arrays, and the key's copy of the values
    return out


def _smooth(ref: Reference, w: float, z: float) -> Reference:
    """:func:`smoothed`'s filter, computed."""
    dt = ref.dt
    Ac = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    Bc = np.array([0.0, w * w])
    # Van Loan: expm of the augmented matrix gives Ad and Bd in one go.
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = Ac * dt, Bc * dt
    E = expm(M)
    Ad, Bd = E[:2, :2], E[:2, 2]
    r = ref.value
    n = len(r)
    x = np.zeros((n, 2))
    for k in range(n - 1):  # 3e3 scalar steps, done once per reference
        x[k + 1] = Ad @ x[k] + Bd * r[k]
    x2 = w * w * (r - x[:, 0]) - 2 * z * w * x[:, 1]
    return Reference(ref.name, dt, x[:, 0].copy(), x[:, 1].copy(), x2, True, w, z)


#: The keys of a waypoint file (:func:`waypoints`).
WAYPOINT_FIELDS = {
    "times": Array(min_size=0, unit="s"),
    # bounded so that their finite-difference rates stay finite
    "values": Array(lo=-MAX_MAGNITUDE, hi=MAX_MAGNITUDE),
    "duration": Real(lo=0, closed="neither", unit="s"),
    "initial": Real(lo=-MAX_MAGNITUDE, hi=MAX_MAGNITUDE),
    "name": String(nonempty=True),
}


def waypoints(path: str | Path, dt: float = DEFAULT_DT) -> Reference:
    """Load a piecewise schedule of waypoints from TOML.

    Format::

        times = [6, 12, 18]     # end of each segment, s
        values = [1.5, 1.0, 0]  # value on (t_{i-1}, t_i]
        duration = 30           # optional, default the last time
        initial = 0             # optional, value at t = 0
    """
    p = Path(path)
    d = check_fields(
        read_toml(p, "waypoint file"),
        WAYPOINT_FIELDS,
        source=str(p),
        required=("times", "values"),
    )
    times = d["times"]
    duration = d.get("duration", float(times[-1]) if len(times) else 0.0)
    with sourced(str(p)):
        return piecewise(
            times.tolist(),
            d["values"].tolist(),
            duration,
            dt,
            name=d.get("name", p.stem),
            initial=d.get("initial", 0.0),
        )


def from_csv(path: str | Path, dt: float = DEFAULT_DT, column: str = "value") -> Reference:
    """Sampled reference from CSV columns ``t`` and ``value``, linearly interpolated onto the grid.

    Derivatives are taken by finite differences of the interpolated signal. The file is
    read as UTF-8 (:func:`auvtune.files.read_text`: a byte-order mark is accepted).
    """
    p = Path(path)
    text = read_text(p, "reference file", "an existing CSV file")
    rows = list(csv.reader(io.StringIO(text, newline="")))
    rows = [r for r in rows if any(c.strip() for c in r)]
    header = [c.strip() for c in rows[0]] if rows else []
    if "t" not in header or column not in header:
        raise invalid("columns", header, f"'t' and '{column}'", source=str(p))
    it, iy = header.index("t"), header.index(column)
    t, y = np.empty(len(rows) - 1), np.empty(len(rows) - 1)
    for n, r in enumerate(rows[1:]):
        line = f"{p}:{n + 2}"
        if len(r) != len(header):
            raise invalid("row", r, f"{len(header)} cells ({', '.join(header)})", source=line)
        t[n] = check("t", _number(r[it]), _CSV_NUMBER, source=line)
        y[n] = check(column, _number(r[iy]), MAGNITUDE, source=line)
    if len(t) < 2:
        raise invalid("rows", len(t), "at least 2 samples", source=str(p))
    if np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise invalid(
            f"t[row {bad + 3}]", float(t[bad + 1]), "strictly increasing times", source=str(p)
        )
    grid = _grid(t[-1] - t[0], dt) + t[0]
    v = np.interp(grid, t, y)
    d1 = np.gradient(v, dt)
    d2 = np.gradient(d1, dt)
    return Reference(p.stem, dt, v, d1, d2)


#: A number read from a CSV cell.
_CSV_NUMBER = Real(desc="a finite number")


def _number(cell: str):
    """A CSV cell as a float when it reads as one, else the text itself (refused by the check)."""
    try:
        return float(cell)
    except ValueError:
        return cell.strip()


def desired_state(
    subsystem: str, ref: Reference, vehicle: Vehicle | None = None, mode: str = "paper"
) -> tuple[np.ndarray, np.ndarray]:
    """Desired state ``x_d`` and its derivative ``xdot_d`` for a subsystem.

    As eqs. (7)-(8) imply ("paper"):

    * surge: ``x_d = (u_d,)``;
    * heading: ``x_d = (0, psi_dot_d, psi_d)``, ``xdot_d = (0, psi_ddot_d, psi_dot_d)``;
    * diving: ``x_d = (z_dot_d, 0, 0, z_d)``, ``xdot_d = (z_ddot_d, 0, 0, z_dot_d)``.

    ``mode="feasible"`` replaces the parts of x_d that the model cannot follow by
    what the model does under the reference (RK4, inputs held per interval):

    * heading (docs/model.md): v_d from
      ``v_d_dot = ((Y_v + Y_vv|v_d|) v_d + Y_r r_d) / (m - Y_vdot)``;
    * diving (auvtune's extension, docs/model.md): q_d, theta_d from the pitch
      model driven by ``w_d = z_dot_d``,
      ``q_d_dot = ((M_q + M_qq|q_d|) q_d + M_w w_d + W z_b sin(theta_d)) / (I_y - M_qdot)``.

    Returns
    -------
    x_d, xdot_d : ndarray, shape (K + 1, n)
        Read-only for ``mode="feasible"`` (heading, diving): remembered
        (:data:`_FEASIBLE`) by the reference, the subsystem and the vehicle
        parameters its model reads.
    """
    if mode not in DESIRED_MODES:
        raise ValidationError(f"desired = {mode!r}: expected one of {', '.join(DESIRED_MODES)}")
    if mode != "feasible" or subsystem not in _FEASIBLE_PARAMETERS or vehicle is None:
        return _desired_state(subsystem, ref, vehicle, mode)
    arrays = [np.asarray(a) for a in (ref.value, ref.d1, ref.d2)]
    if any(a.dtype.kind not in "biuf" for a in arrays):
        return _desired_state(subsystem, ref, vehicle, mode)
    key = (
        subsystem,
        ref.dt,
        # bytes, not numbers: a -0.0 may give another sign of zero than 0.0
        np.array([getattr(vehicle, p) for p in _FEASIBLE_PARAMETERS[subsystem]], float).tobytes(),
        *((a.dtype.str, a.shape, a.tobytes()) for a in arrays),
    )
    out = _FEASIBLE.get(key)
    if out is None:
        out = _desired_state(subsystem, ref, vehicle, mode)
        read_only(*out)
        _FEASIBLE.put(key, out, sum(a.nbytes for a in (*out, *arrays)))
    return out


#: The vehicle parameters the "feasible" desired state integrates (:func:`desired_state`).
_FEASIBLE_PARAMETERS = {
    "heading": ("m", "Y_vdot", "Y_v", "Y_vv", "Y_r"),
    "diving": ("I_y", "M_qdot", "m", "g", "z_b", "M_q", "M_qq", "M_w"),
}
#: Feasible desired states by what decides them: the engine asks for them at every call
#: (hundreds in a report), and each is a Python RK4 loop of one step per sample.
_FEASIBLE = BoundedCache(64 * 2**20)


def _desired_state(
    subsystem: str, ref: Reference, vehicle: Vehicle | None, mode: str
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`desired_state`, computed."""
    n = len(ref.value)
    z = np.zeros(n)
    if subsystem == "surge":
        return ref.value[:, None].copy(), ref.d1[:, None].copy()
    if subsystem == "heading":
        vd, vd_dot = z.copy(), z.copy()
        if mode == "feasible":
            if vehicle is None:
                raise ValidationError(
                    "desired = 'feasible': expected a vehicle to integrate the sway model"
                )
            m_v = vehicle.m - vehicle.Y_vdot

            def f(v, r):
                return ((vehicle.Y_v + vehicle.Y_vv * abs(v)) * v + vehicle.Y_r * r) / m_v

            h = ref.dt
            for k in range(n):
                rd = ref.d1[k]
                vd_dot[k] = f(vd[k], rd)
                if k + 1 < n:
                    a1 = vd_dot[k]
                    a2 = f(vd[k] + h / 2 * a1, rd)
                    a3 = f(vd[k] + h / 2 * a2, rd)
                    a4 = f(vd[k] + h * a3, rd)
                    vd[k + 1] = vd[k] + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        return (
            np.column_stack([vd, ref.d1, ref.value]),
            np.column_stack([vd_dot, ref.d2, ref.d1]),
        )
    if subsystem == "diving":
        qd, thd, qd_dot = z.copy(), z.copy(), z.copy()
        if mode == "feasible":
            # auvtune's extension of the conventions' "feasible" option to diving: with
            # w_d = z_dot_d the pitch model is driven through M_w w, so q_d = theta_d = 0 is
            # not a trajectory of the model; the tiny residual, seen through |h_z| ~ 1e-4,
            # becomes a large depth error. Integrate (q_d, theta_d) from the pitch model.
            if vehicle is None:
                raise ValidationError(
                    "desired = 'feasible': expected a vehicle to integrate the pitch model"
                )
            I_ye = vehicle.I_y - vehicle.M_qdot
            Wzb = vehicle.W * vehicle.z_b

            def g(q, th, w):
                return (
                    (vehicle.M_q + vehicle.M_qq * abs(q)) * q
                    + vehicle.M_w * w
                    + Wzb * math.sin(th)
                ) / I_ye

            h = ref.dt
            for k in range(n):
                wd = ref.d1[k]
                qd_dot[k] = g(qd[k], thd[k], wd)
                if k + 1 < n:
                    q0, t0 = qd[k], thd[k]
                    a1, b1 = qd_dot[k], q0
                    a2, b2 = g(q0 + h / 2 * a1, t0 + h / 2 * b1, wd), q0 + h / 2 * a1
                    a3, b3 = g(q0 + h / 2 * a2, t0 + h / 2 * b2, wd), q0 + h / 2 * a2
                    a4, b4 = g(q0 + h * a3, t0 + h * b3, wd), q0 + h * a3
                    qd[k + 1] = q0 + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
                    thd[k + 1] = t0 + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        return (
            np.column_stack([ref.d1, qd, thd, ref.value]),
            np.column_stack([ref.d2, qd_dot, qd, ref.d1]),
        )
    raise ValidationError(f"subsystem = {subsystem!r}: expected surge, heading or diving")
