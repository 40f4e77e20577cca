"""The conditions a batch of runs is simulated in: plant, T_loss, current, sensor noise, thrusters.

One object, :class:`Environment`, carries everything about a simulation that
is not the controller or the reference, and every ``simulate_*`` function of
:mod:`auvtune.engine` takes it as ``environment=`` (default :data:`NOMINAL`:
the design vehicle in still water with perfect sensors and the vehicle file's
thrusters). docs/realistic.md describes each feature.

The fields are checked here, once, against the constraints of :data:`FIELDS`
(types, finiteness, ranks) and against each other (index ranges, a common
number of rows). Only the engine knows the number of samples ``K+1`` and of
runs ``N`` of a call; it checks those.

>>> import numpy as np
>>> Environment(current=[0.2, 0.0, 0.0]).current
array([0.2, 0. , 0. ])
>>> Environment(tloss=np.zeros((2, 5, 6)), dist_idx=[0, 2])
Traceback (most recent call last):
...
auvtune.errors.ValidationError: environment.dist_idx = [0, 2]: expected indices < 2 \
(the rows of tloss, current and noise)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .thrusters import ThrusterModel
from .validation import Array, Constraint, InstanceOf, ListOf, Options, check, invalid
from .vehicle import Vehicle

__all__ = ["FIELDS", "NOMINAL", "Environment"]


class _Indices(Array):
    """Run indices: a 1-D array of integers >= 0 (integral floats accepted), coerced to int64."""

    def __init__(self):
        super().__init__(shape=(None,), lo=0, desc="a 1-D array of integers >= 0")

    def _coerce(self, value):
        a = super()._coerce(value)
        if isinstance(a, np.ndarray) and np.all(a == np.round(a)):
            return a.astype(np.int64)
        raise ValueError("not run indices")  # a refusal (validation.check reports it)


class _Series(Constraint):
    """A time series of ``width`` columns: constant, one (K+1, width) or E (E, K+1, width).

    Coerced to a float ndarray of the rank given (the engine broadcasts it).
    """

    def __init__(self, width: int, what: str, constant: bool = True):
        shapes = ([(width,)] if constant else []) + [(None, width), (None, None, width)]
        self.forms = [Array(shape=s, min_size=1) for s in shapes]
        texts = [f"({width},)"] * constant + [f"(K+1, {width})", f"(E, K+1, {width})"]
        self.desc = f"{what} of shape {', '.join(texts[:-1])} or {texts[-1]}"

    def _coerce(self, value):
        for form in self.forms:
            a = form._coerce(value)
            if isinstance(a, np.ndarray):
                return a
        raise ValueError("not a series")  # a refusal (validation.check reports it)

    def _describe(self) -> str:
        return self.desc


#: The constraint of each field (``None`` in a list: the field may be left unset).
FIELDS = {
    "vehicles": [
        None,
        ListOf(InstanceOf(Vehicle), nonempty=True, desc="a non-empty list of Vehicles"),
        Array(shape=(None, None), min_size=1, desc="vehicle parameter rows (V, P)"),
    ],
    "veh_idx": [None, _Indices()],
    "tloss": [None, _Series(6, "finite T_loss accelerations (m/s^2, rad/s^2)")],
    "current": [None, _Series(3, "a finite NED current (m/s)")],
    "noise": [None, _Series(12, "finite sensor noise", constant=False)],
    "dist_idx": [None, _Indices()],
    "thrusters": [None, Options(False), InstanceOf(ThrusterModel)],
}


@dataclasses.dataclass(frozen=True, eq=False)
class Environment:
    """Plant, disturbances, sensor noise and thrusters of a batch of runs (all optional).

    Row ``i`` of a batch (candidate ``i``) runs on vehicle ``veh_idx[i]`` and
    reads row ``dist_idx[i]`` of ``tloss``, ``current`` and ``noise``.

    Parameters
    ----------
    vehicles : tuple of Vehicle, ndarray (V, P) or None
        The simulated plants: V vehicles, or their parameter rows
        (:func:`auvtune.engine.vehicle_rows`). ``None``: the design vehicle
        (the ``vehicle`` argument of the engine call). The controllers are
        always designed on the design vehicle.
    veh_idx : ndarray (N,) of int or None
        The vehicle of each run; ``None`` needs V = 1 (all runs) or V = N (run i, vehicle i).
    tloss : ndarray (6,), (K+1, 6) or (E, K+1, 6), optional
        T_loss, the unmodelled accelerations added to the plant (eq. 1): m/s^2
        on u, v, w and rad/s^2 on p, q, r (:data:`auvtune.scenarios.TLOSS_AXES`
        order); constant, one series, or E series.
    current : ndarray (3,), (K+1, 3) or (E, K+1, 3), optional
        Ocean current in the NED frame (m/s): the damping acts on the velocity
        relative to the water.
    noise : ndarray (K+1, 12) or (E, K+1, 12), optional
        Sensor noise added to the measured state, in
        :data:`auvtune.dynamics.FULL_STATE` order (m/s, rad/s, m, rad).
    dist_idx : ndarray (N,) of int or None
        The row of ``tloss``, ``current`` and ``noise`` of each run; ``None``
        needs E = 1 or E = N.
    thrusters : ThrusterModel, False or None
        Real thrusters (limits, lag, dead band); ``False``: ideal thrusters;
        ``None``: the design vehicle file's (ideal if it has none).

    Raises
    ------
    ValidationError
        A field of the wrong type, rank or width, a non-finite value, an
        index out of range, or 3-D series with different numbers of rows.
    """

    vehicles: tuple | np.ndarray | None = None
    veh_idx: np.ndarray | None = None
    tloss: np.ndarray | None = None
    current: np.ndarray | None = None
    noise: np.ndarray | None = None
    dist_idx: np.ndarray | None = None
    thrusters: ThrusterModel | bool | None = None

    def __post_init__(self):
        for name, spec in FIELDS.items():
            object.__setattr__(self, name, check(f"environment.{name}", getattr(self, name), spec))
        V = 1 if self.vehicles is None else len(self.vehicles)
        if self.veh_idx is not None and self.veh_idx.size and self.veh_idx.max() >= V:
            raise invalid(
                "environment.veh_idx", self.veh_idx, f"indices < {V} (the vehicles given)"
            )
        rows = {a.shape[0] for a in (self.tloss, self.current, self.noise) if _many(a)} - {1}
        if len(rows) > 1:
            raise invalid(
                "environment.tloss, current, noise",
                sorted(rows),
                "series with 1 row or one common number of rows E",
            )
        if self.dist_idx is not None and self.dist_idx.size:
            E = rows.pop() if rows else 1
            if self.dist_idx.max() >= E:
                raise invalid(
                    "environment.dist_idx",
                    self.dist_idx,
                    f"indices < {E} (the rows of tloss, current and noise)",
                )

    @property
    def rows(self) -> int:
        """E: the number of rows of the T_loss, current and noise series (1 when none has more)."""
        return max(
            (a.shape[0] for a in (self.tloss, self.current, self.noise) if _many(a)), default=1
        )


def _many(a) -> bool:
    """A 3-D series (E rows)."""
    return a is not None and a.ndim == 3


#: Nominal conditions: the design vehicle, still water, perfect sensors, the vehicle's thrusters.
NOMINAL = Environment()
