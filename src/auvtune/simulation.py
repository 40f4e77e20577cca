"""One-call simulation of a subsystem from its design parameters.

This is the library counterpart of ``auvtune simulate``: it designs the
controller from the paper's design parameters, builds the reference and runs
the batched engine with a batch of one.
"""

from __future__ import annotations

import numpy as np

from . import reference as refmod
from .control import (
    DEFAULT_ETA,
    DEFAULT_PHI,
    PIDesign,
    SMCDesign,
    design_pi,
    design_smc,
    smc_model,
)
from .dynamics import STATE_NAMES, check_subsystem
from .engine import DEFAULT_SETTINGS, BatchResult, Settings, simulate_smc, simulate_surge
from .environment import NOMINAL, Environment
from .validation import Array, check
from .vehicle import Vehicle

PARAM_NAMES = {
    "surge": ("zeta_s", "omega_ns"),
    "heading": ("h_h1", "h_h2", "h_h3"),
    "diving": ("h_d1", "h_d2", "h_d3", "h_d4"),
}


def _shape_constraints(names: tuple[str, ...], why: str = "") -> list:
    n = len(names)
    return [
        Array(shape=(n,), finite=False, desc=f"{n} numbers ({', '.join(names)})"),
        Array(shape=(None, n), finite=False, desc="rows of them" + why),
    ]


#: The lag-aware design's parameters: one eigenvalue more than the paper's, named on.
LAG_AWARE_NAMES = {
    "heading": PARAM_NAMES["heading"] + ("h_h4",),
    "diving": PARAM_NAMES["diving"] + ("h_d5",),
}


#: The constraints on a subsystem's design parameters: one vector or rows of them, of the
#: subsystem's length, then finite.
PARAM_SHAPES = {sub: _shape_constraints(names) for sub, names in PARAM_NAMES.items()}
PARAM_VALUES = Array(shape=(None, None), desc="finite numbers")


def param_names(
    subsystem: str, vehicle: Vehicle | None = None, lag: float = 0.0
) -> tuple[str, ...]:
    """A subsystem's design parameters on ``vehicle`` (the paper's names).

    Heading and diving on a vehicle whose input reaches only part of the subsystem
    (:func:`auvtune.control.smc_model`) have as many as that part's order: the first
    of the paper's names. ``lag`` > 0 (the lag-aware design) adds one (h_h4, h_d5).
    """
    check_subsystem(subsystem)
    if subsystem == "surge":
        return PARAM_NAMES[subsystem]
    names = LAG_AWARE_NAMES[subsystem] if lag > 0 else PARAM_NAMES[subsystem]
    if vehicle is None:
        return names
    model = smc_model(vehicle, subsystem, lag)
    return names[: model.order] if model.stable else names


def check_params(
    subsystem: str, params, vehicle: Vehicle | None = None, lag: float = 0.0
) -> np.ndarray:
    """Validate a design-parameter vector (or rows of them) for a subsystem; rows (N, n).

    With ``vehicle``, the count is that of :func:`param_names` on it.
    """
    names = param_names(subsystem, vehicle, lag)
    if names == PARAM_NAMES[subsystem]:
        shapes = PARAM_SHAPES[subsystem]
    else:  # a lag-aware design, or a vehicle whose input reaches part of the subsystem
        model = None if vehicle is None else smc_model(vehicle, subsystem, lag)
        if model is None or not model.reduced:
            why = " (the lag-aware design: one more for the thrust lag)"
        else:
            reach = ", ".join(model.states)
            why = f" (on vehicle {vehicle.name!r} the {subsystem} input reaches only {reach})"
        shapes = _shape_constraints(names, why)
    p = np.atleast_2d(check("params", params, shapes))
    return check("params", p, PARAM_VALUES)


def design_candidates(
    vehicle: Vehicle,
    subsystem: str,
    params,
    *,
    antiwindup: str = "none",
    tracking_time=None,
    lag: float = 0.0,
) -> PIDesign | SMCDesign:
    """The controllers of candidate rows (validated as :func:`check_params`).

    The PI of eqs. (5)-(6) for surge (with ``antiwindup``, :func:`auvtune.control.design_pi`),
    the sliding mode of eqs. (7)-(8) for heading and diving (``lag`` > 0: the lag-aware
    design, :func:`auvtune.control.design_smc`).
    """
    p = check_params(subsystem, params, vehicle, lag)
    if subsystem == "surge":
        return design_pi(vehicle, p[:, 0], p[:, 1], antiwindup, tracking_time)
    return design_smc(vehicle, subsystem, p, lag)


def simulate(
    vehicle: Vehicle,
    subsystem: str,
    params,
    ref: refmod.Reference,
    *,
    eta: float = DEFAULT_ETA,
    phi: float = DEFAULT_PHI,
    settings: Settings = DEFAULT_SETTINGS,
    record: int = 0,
    environment: Environment = NOMINAL,
    ref_idx=None,
    design: PIDesign | SMCDesign | None = None,
    prune=None,
    bound_switching: bool = False,
) -> BatchResult:
    """Design and simulate a batch of candidates of one subsystem.

    Parameters
    ----------
    params : array_like (N, n_params) or (n_params,)
        (zeta_s, omega_ns) for surge, (h_h1, h_h2, h_h3) for heading,
        (h_d1, h_d2, h_d3, h_d4) for diving.
    ref, ref_idx
        The reference, or a list of them and the one each candidate tracks.
    environment : Environment
        The simulated vehicles (a scenario's samples), T_loss, ocean current,
        sensor noise and thrusters (:class:`auvtune.environment.Environment`,
        docs/realistic.md). Default: ``vehicle`` with its file's thrusters,
        still water, perfect sensors. The controllers are designed on ``vehicle``.
    design
        The controllers of ``params`` when already designed
        (:func:`design_candidates`).
    prune
        Stop a candidate whose running sum |e| passes this (status ``PRUNED``;
        :func:`auvtune.engine.simulate_surge`).
    bound_switching
        Keep the switching term within the thrust (:func:`auvtune.engine.simulate_smc`).
    """
    lag = design.lag if isinstance(design, SMCDesign) else 0.0
    p = check_params(subsystem, params, vehicle, lag)
    if design is None:
        design = design_candidates(vehicle, subsystem, p)
    kw = dict(
        ref_idx=ref_idx, settings=settings, record=record, environment=environment, prune=prune
    )
    if subsystem == "surge":
        return simulate_surge(vehicle, design, ref, **kw)
    return simulate_smc(
        vehicle, design, ref, eta=eta, phi=phi, bound_switching=bound_switching, **kw
    )


def trajectory_columns(
    subsystem: str, thrusters: tuple[str, ...] = ("f1", "f2", "f3", "f4", "f5")
) -> tuple[str, ...]:
    """Columns of a subsystem's trajectory table: time, desired, actual, states, force, thrusts.

    ``thrusters``: the vehicle's names (:attr:`auvtune.vehicle.Vehicle.thruster_names`).
    """
    force = {"surge": "X", "heading": "N", "diving": "Z"}[subsystem]
    return ("t", "desired", "actual") + STATE_NAMES[subsystem] + (force,) + tuple(thrusters)
