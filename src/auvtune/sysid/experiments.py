"""Synthetic experiments: excitation signals, sensor noise, logs made by the model itself.

:func:`experiment` excites a model's inputs (random steps, a maximum-length
PRBS or a multisine, :func:`excitation_signal`), simulates the "true" plant
with the one engine (4 RK4 steps per sample where the estimators use 1, so the
data are not made by the estimators' own discretisation) and adds sensor
noise (:func:`noise_levels`, :data:`REALISTIC_NOISE`). The result is an
:class:`~auvtune.sysid.Experiment` like one read from a log, with the truth
attached.
"""

from __future__ import annotations

import math

import numpy as np

from .. import kernels as kn
from ..allocation import achieved
from ..dynamics import FULL_STATE
from ..engine import Settings, simulate_open_loop
from ..resources import max_samples, preflight
from ..thrusters import ThrustCurve, t200_16v
from ..validation import (
    MAX_MAGNITUDE,
    Boolean,
    InstanceOf,
    Integer,
    Options,
    Real,
    String,
    Table,
    check,
    check_fields,
    describe,
    invalid,
)
from ..vehicle import Vehicle, default_vehicle
from .logs import FORCES, MIN_SAMPLES, Experiment, pwm_commands
from .models import AMPLITUDE, GreyBoxModel, _model_vehicle, get_model

#: Stated realistic sensor noise (standard deviation, SI units): a DVL-class
#: velocity 0.01 m/s, a MEMS gyro 0.01 rad/s, an AHRS angle 0.5 degrees, a
#: pressure depth sensor 1 cm. Used by :func:`experiment` and the Table 1
#: reproduction; the estimators never assume it (they estimate the noise).
REALISTIC_NOISE = {
    "x_n": 0.1,
    "y_n": 0.1,
    "z_n": 0.01,
    "phi": math.radians(0.5),
    "theta": math.radians(0.5),
    "psi": math.radians(0.5),
    "u": 0.01,
    "v": 0.01,
    "w": 0.01,
    "p": 0.01,
    "q": 0.01,
    "r": 0.01,
}
EXCITATIONS = ("steps", "prbs", "multisine")

# ====================================================================== declarations
#: A sensor noise standard deviation (SI units, rad).
_STD = Real(lo=0.0)
#: A noise specification (:func:`noise_levels`): a table is checked by output.
NOISE = [
    Options("realistic"),
    _STD,
    Table(desc="a table {output: std}"),
    String(desc="OUTPUT=STD,... or a number as text"),
]
#: The options of :func:`experiment` (``noise``: :data:`NOISE`; ``amplitude``: by input).
EXPERIMENT_FIELDS = {
    "model": [InstanceOf(GreyBoxModel), String()],
    "vehicle": [None, InstanceOf(Vehicle)],
    "excitation": Options(*EXCITATIONS),
    "duration": [None, Real(lo=0.0, closed="neither", unit="s")],
    "rate": Real(lo=0.0, closed="neither", unit="Hz"),
    "seed": Integer(lo=0),
    "amplitude": [None, Table()],
    "pwm": Boolean(),
    "curve": [None, InstanceOf(ThrustCurve)],
    "substeps": Integer(lo=1),
}


def _lfsr_prbs(n_bits: int, rng) -> np.ndarray:
    """Maximum-length binary sequence (x^10 + x^7 + 1, period 1023) as +-1, random start."""
    state = int(rng.integers(1, 1 << 10))
    out = np.empty(n_bits)
    for i in range(n_bits):
        bit = ((state >> 9) ^ (state >> 6)) & 1
        state = ((state << 1) | bit) & 0x3FF
        out[i] = 1.0 if bit else -1.0
    return out


def excitation_signal(
    kind: str, t: np.ndarray, amplitude: float, hold: float, band, rng
) -> np.ndarray:
    """An input signal sampled at ``t``.

    * ``steps``: piecewise constant, levels from {-1, -1/2, 0, 1/2, 1} x amplitude,
      each held 0.5..1.5 x ``hold`` seconds;
    * ``prbs``: a maximum-length pseudo-random binary sequence of +-amplitude
      with a bit time of ``hold / 2``;
    * ``multisine``: 12 sines log-spaced over ``band`` (Hz) with random phases,
      scaled to peak ``amplitude``.
    """
    n = t.shape[0]
    T = float(t[-1] - t[0]) if n > 1 else 0.0
    if kind == "steps":
        levels = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
        out = np.empty(n)
        t0, last = 0.0, None
        k = 0
        while k < n:
            d = hold * rng.uniform(0.5, 1.5)
            lv = rng.choice(levels)
            while lv == last:
                lv = rng.choice(levels)
            last = lv
            j = int(np.searchsorted(t, t[0] + t0 + d - 1e-12))
            out[k : max(j, k + 1)] = lv * amplitude
            k = max(j, k + 1)
            t0 += d
        return out
    if kind == "prbs":
        tb = hold / 2.0
        nb = int(T // tb) + 2
        bits = _lfsr_prbs(nb, rng)
        return amplitude * bits[np.minimum(((t - t[0]) // tb).astype(int), nb - 1)]
    if kind == "multisine":
        lo, hi = float(band[0]), float(band[1])
        freqs = np.geomspace(lo, hi, 12)
        ph = rng.uniform(0, 2 * np.pi, freqs.size)
        s = np.sum(np.cos(2 * np.pi * freqs[None, :] * (t[:, None] - t[0]) + ph[None, :]), axis=1)
        return amplitude * s / np.max(np.abs(s))
    raise invalid("excitation", kind, EXPERIMENT_FIELDS["excitation"].describe())


def _text_number(text: str):
    """``text`` as a float if it reads as one, else ``text`` itself (its constraint refuses it)."""
    try:
        return float(text)
    except ValueError:
        return text


def noise_levels(noise, outputs, *, field: str = "noise", std: Real = _STD) -> dict:
    """Resolve a noise specification (:data:`NOISE`) to ``{output: std}``.

    ``"realistic"`` (:data:`REALISTIC_NOISE`), one std for every output (SI
    units), a dict ``{state: std}`` (outputs not in it get 0, states that are
    not outputs are ignored) or the text ``OUTPUT=STD,...`` (each a model
    output). Every std must satisfy ``std`` (by default a finite number >= 0);
    ``field`` names the option in messages.
    """
    check(field, noise, NOISE)
    if isinstance(noise, str):
        text = noise.strip()
        if text == "realistic":
            return {o: REALISTIC_NOISE[o] for o in outputs}
        if "=" in text:
            parts = [part.partition("=") for part in text.split(",")]
            if not all(eq and k.strip() in outputs for k, eq, _ in parts):
                expected = f"OUTPUT=STD,... with OUTPUT one of {', '.join(outputs)}"
                raise invalid(field, noise, expected)
            noise = {k.strip(): _text_number(v) for k, _, v in parts}
        elif isinstance(_text_number(text), float):
            noise = _text_number(text)
        else:
            raise invalid(field, noise, describe(NOISE))
    if isinstance(noise, dict):
        # a table may hold every sensor's noise: the states that are not outputs are ignored
        known = {state: std if state in outputs else _STD for state in FULL_STATE}
        check_fields(noise, known, prefix=f"{field}.")
        levels = {o: noise.get(o, 0.0) for o in outputs}
    else:
        levels = dict.fromkeys(outputs, check(field, noise, std))
    return check_fields(levels, dict.fromkeys(outputs, std), prefix=f"{field}.")


def experiment_samples(
    model, duration: float, rate: float = 50.0, vehicle: Vehicle | None = None
) -> int:
    """The samples of a synthetic experiment of ``model`` (:func:`experiment`), refused
    before anything is allocated when they are fewer than MIN_SAMPLES or the arrays would
    pass the memory limit.

    Raises
    ------
    ValidationError
        ``duration = ...: expected at least ... s`` (too few samples).
    GridTooLargeError
        The pre-flight's refusal (too many).
    """
    m = get_model(model)
    v = vehicle or default_vehicle()
    intervals = duration * rate
    n = int(round(min(intervals, 1e300))) + 1  # a Python int: no overflow before the check
    if n < MIN_SAMPLES:
        raise invalid(
            "duration",
            duration,
            f"at least {(MIN_SAMPLES - 1) / rate:g} s at rate = {rate:g} Hz ({MIN_SAMPLES} to "
            f"{max_samples():,} samples)",
        )
    preflight(
        "duration",
        duration,
        [
            ("simulation record", (n, kn.crec_columns(v.n_thrusters))),
            ("engine inputs", (n, kn.N_CREF)),
            ("inputs", (3, n, 6)),
            ("outputs", (2 * len(m.outputs) + 1, n)),
        ],
        samples=n,
        counts=f"{duration:g} s at rate = {rate:g} Hz",
        alternative=lambda fit: f"a duration of at most {(fit - 1) / rate:g} s at {rate:g} Hz",
    )
    return n


def experiment(
    model,
    vehicle: Vehicle | None = None,
    *,
    excitation: str = "prbs",
    duration: float | None = None,
    rate: float = 50.0,
    noise="realistic",
    seed: int = 0,
    amplitude: dict | None = None,
    pwm: bool = False,
    curve: ThrustCurve | None = None,
    substeps: int = 4,
) -> Experiment:
    """A synthetic experiment: excite a model, simulate it, add sensor noise.

    Parameters
    ----------
    model : str or GreyBoxModel
        Which Table 1 row; its inputs are excited, its outputs recorded.
    vehicle : Vehicle, optional
        The "true" vehicle (default: the paper's, i.e. Table 1's final estimates).
    excitation : {"steps", "prbs", "multisine"}
        See :func:`excitation_signal`; each input gets an independent signal.
    duration, rate : float
        Length (s; default the model's) and sampling rate (Hz).
    noise : "realistic", float or dict
        Sensor noise standard deviations (:func:`noise_levels`; ``REALISTIC_NOISE``).
    seed : int
        Seeds the excitation and the noise.
    amplitude : dict, optional
        Input amplitudes (N, N m) replacing the model's defaults.
    pwm : bool
        Apply the thrust the five thrusters make from whole-microsecond PWM
        commands (T200 curve) instead of the exact demanded forces, so that a
        log written with PWM columns reproduces the simulated forces.
    substeps : int
        RK4 steps per sample for the "true" plant (the estimators use 1): the
        data are not made by the estimators' own discretisation.

    Returns
    -------
    Experiment
        ``truth`` holds the true parameters, the noise-free outputs and the noise levels.
    """
    opts = check_fields(
        {
            "model": model,
            "vehicle": vehicle,
            "excitation": excitation,
            "duration": duration,
            "rate": rate,
            "seed": seed,
            "amplitude": amplitude,
            "pwm": pwm,
            "curve": curve,
            "substeps": substeps,
        },
        EXPERIMENT_FIELDS,
    )
    m = get_model(model)
    v = vehicle or default_vehicle()
    sig = noise_levels(noise, m.outputs)
    rate = opts["rate"]
    duration = float(m.excitation["duration"] if duration is None else duration)
    dt = 1.0 / rate
    n = experiment_samples(m, duration, rate, v)
    K = n - 1
    t = np.arange(K + 1) * dt
    amps = dict(m.excitation["amplitude"])
    amps.update(
        check_fields(amplitude or {}, dict.fromkeys(m.inputs, AMPLITUDE), prefix="amplitude.")
    )
    ss = np.random.SeedSequence(opts["seed"])
    streams = [np.random.default_rng(s) for s in ss.spawn(len(m.inputs) + 1)]
    tau = np.zeros((K + 1, 6))
    for i, name in enumerate(m.inputs):
        tau[:, FORCES.index(name)] = excitation_signal(
            excitation, t, amps[name], m.excitation["hold"], m.excitation["band"], streams[i]
        )
    if pwm:
        curve = curve or t200_16v()
        tau = achieved(v, curve.thrust(pwm_commands(tau, v, curve)))
    applied = np.zeros_like(tau)
    idx = [FORCES.index(i) for i in m.inputs]
    applied[:, idx] = tau[:, idx]  # the model is the subsystem driven by its own inputs
    truev = _model_vehicle(v, m)
    _, rec, status = simulate_open_loop(
        truev, applied[None], dt, record=1, settings=Settings(dt=dt, substeps=substeps, bound=1e8)
    )
    if status[0] != 0:
        # inputs a millionth of these diverge too: the model, not the amplitudes, is at fault
        _, _, tiny = simulate_open_loop(
            truev, 1e-6 * applied[None], dt, settings=Settings(dt=dt, substeps=substeps, bound=1e8)
        )
        if tiny[0] != 0:
            raise invalid(
                "vehicle",
                v.source,
                f"a vehicle whose {m.name} model is stable (its simulation diverges even under "
                "inputs a millionth of these: a damping term of the wrong sign?)",
            )
        raise invalid(
            "amplitude", amps, f"smaller input amplitudes (the simulation of {m.name} diverged)"
        )
    states = rec[0, :, :12]
    rng = streams[-1]
    outs, clean = {}, {}
    for o in m.outputs:
        y = states[:, FULL_STATE.index(o)].copy()
        clean[o] = y
        # refused where 40 standard deviations (a distance no draw reaches: the same noise
        # is refused whatever the seed) pass what a log may hold, which the reader refuses
        with np.errstate(over="ignore"):
            reach = 40.0 * sig[o] + np.abs(y).max()
        if not reach <= MAX_MAGNITUDE:
            most = max(0.0, (MAX_MAGNITUDE - np.abs(y).max()) / 40.0)
            raise invalid(
                f"noise.{o}",
                sig[o],
                f"a standard deviation that keeps the log within the {MAX_MAGNITUDE:g} a log's "
                f"cell may hold (at most {most:.3g} here: 40 of them past the signal)",
            )
        outs[o] = y + sig[o] * rng.standard_normal(K + 1)
    truth = {
        "parameters": {p: getattr(v, p) for p in m.parameters},
        "overrides": dict(m.overrides),
        "outputs": clean,
        "noise_std": sig,
        "excitation": excitation,
        "seed": opts["seed"],
        "amplitude": amps,
        "vehicle": v.name,
    }
    return Experiment(
        t=t,
        tau=tau,
        outputs=outs,
        truth=truth,
        source=f"synthetic {m.name} ({excitation}, {duration:g} s at {rate:g} Hz, seed {seed})",
    )
