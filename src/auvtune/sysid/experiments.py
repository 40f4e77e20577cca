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

from ..allocation import achieved
from ..dynamics import FULL_STATE
from ..engine import Settings, simulate_open_loop
from ..errors import ValidationError
from ..thrusters import ThrustCurve, t200_16v
from ..vehicle import Vehicle, default_vehicle
from .logs import FORCES, MIN_SAMPLES, Experiment, check_positive, pwm_commands
from .models import _model_vehicle, get_model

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
    raise ValidationError(f"excitation = {kind!r}: expected one of {', '.join(EXCITATIONS)}")


def noise_levels(noise, outputs) -> dict:
    """Resolve a noise specification: ``"realistic"``, one std for every output (SI
    units), or a dict ``{output: std}`` (missing outputs get 0)."""
    if isinstance(noise, str):
        s = noise.strip()
        if s == "realistic":
            return {o: REALISTIC_NOISE[o] for o in outputs}
        if "=" in s:
            out = {o: 0.0 for o in outputs}
            for part in s.split(","):
                k, _, v = part.partition("=")
                k = k.strip()
                if k not in outputs:
                    raise ValidationError(
                        f"noise {part!r}: output {k!r}: expected one of {', '.join(outputs)}"
                    )
                try:
                    out[k] = float(v)
                except ValueError:
                    raise ValidationError(f"noise {part!r}: expected OUTPUT=STD") from None
            noise = out
        else:
            try:
                noise = float(s)
            except ValueError:
                raise ValidationError(
                    f"noise = {noise!r}: expected a number, 'realistic' or OUTPUT=STD,..."
                ) from None
    if isinstance(noise, dict):
        out = {o: float(noise.get(o, 0.0)) for o in outputs}
    else:
        out = {o: float(noise) for o in outputs}
    for o, v in out.items():
        if not (math.isfinite(v) and v >= 0):
            raise ValidationError(f"noise {o} = {v!r}: expected a non-negative standard deviation")
    return out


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
    m = get_model(model)
    v = vehicle or default_vehicle()
    check_positive("rate", rate, "a positive sampling rate (Hz)")
    duration = float(m.excitation["duration"] if duration is None else duration)
    check_positive("duration", duration, "a positive duration (s)")
    dt = 1.0 / rate
    K = int(round(duration * rate))
    if K + 1 < MIN_SAMPLES:
        raise ValidationError(
            f"duration x rate = {K + 1} samples: expected at least {MIN_SAMPLES}"
        )
    t = np.arange(K + 1) * dt
    amps = dict(m.excitation["amplitude"])
    for k, a in (amplitude or {}).items():
        if k not in m.inputs:
            raise ValidationError(
                f"amplitude {k!r}: expected one of the model's inputs {', '.join(m.inputs)}"
            )
        amps[k] = float(a)
    ss = np.random.SeedSequence(int(seed))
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
        raise ValidationError(
            f"experiment {m.name}: the simulation diverged: expected smaller input amplitudes"
        )
    states = rec[0, :, :12]
    sig = noise_levels(noise, m.outputs)
    rng = streams[-1]
    outs, clean = {}, {}
    for o in m.outputs:
        y = states[:, FULL_STATE.index(o)].copy()
        clean[o] = y
        outs[o] = y + sig[o] * rng.standard_normal(K + 1)
    truth = {
        "parameters": {p: getattr(v, p) for p in m.parameters},
        "overrides": dict(m.overrides),
        "outputs": clean,
        "noise_std": sig,
        "excitation": excitation,
        "seed": int(seed),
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
