"""One-call simulation of a subsystem from its design parameters.

This is the library counterpart of ``auvtune simulate``: it designs the
controller from the paper's design parameters, builds the reference and runs
the batched engine with a batch of one.
"""

from __future__ import annotations

import numpy as np

from . import reference as refmod
from .control import DEFAULT_ETA, DEFAULT_PHI, PIDesign, SMCDesign, design_pi, design_smc
from .dynamics import STATE_NAMES, check_subsystem
from .engine import BatchResult, Settings, simulate_smc, simulate_surge
from .errors import ValidationError
from .vehicle import Vehicle

PARAM_NAMES = {
    "surge": ("zeta_s", "omega_ns"),
    "heading": ("h_h1", "h_h2", "h_h3"),
    "diving": ("h_d1", "h_d2", "h_d3", "h_d4"),
}


def check_params(subsystem: str, params) -> np.ndarray:
    """Validate a design-parameter vector (or rows of them) for a subsystem."""
    check_subsystem(subsystem)
    p = np.atleast_2d(np.asarray(params, float))
    names = PARAM_NAMES[subsystem]
    if p.shape[1] != len(names):
        raise ValidationError(
            f"params = {p.shape[1]} values: expected {len(names)} ({', '.join(names)}) for {subsystem}"
        )
    if not np.all(np.isfinite(p)):
        raise ValidationError(f"params = {p.tolist()}: expected finite numbers")
    return p


def design_candidates(vehicle: Vehicle, subsystem: str, params) -> PIDesign | SMCDesign:
    """The controllers of candidate rows (validated as :func:`check_params`).

    The PI of eqs. (5)-(6) for surge, the sliding mode of eqs. (7)-(8) for heading and diving.
    """
    p = check_params(subsystem, params)
    if subsystem == "surge":
        return design_pi(vehicle, p[:, 0], p[:, 1])
    return design_smc(vehicle, subsystem, p)


def simulate(
    vehicle: Vehicle,
    subsystem: str,
    params,
    ref: refmod.Reference,
    *,
    ref_idx=None,
    eta: float = DEFAULT_ETA,
    phi: float = DEFAULT_PHI,
    settings: Settings = Settings(),
    record: int = 0,
    disturbance=None,
    thrusters=None,
    current=None,
    noise=None,
    vehicles=None,
    veh_idx=None,
    dist_idx=None,
    design: PIDesign | SMCDesign | None = None,
) -> BatchResult:
    """Design and simulate a batch of candidates of one subsystem.

    Parameters
    ----------
    params : array_like (N, n_params) or (n_params,)
        (zeta_s, omega_ns) for surge, (h_h1, h_h2, h_h3) for heading,
        (h_d1, h_d2, h_d3, h_d4) for diving.
    thrusters, current, noise
        Real thrusters, ocean current and sensor noise, as in
        :func:`auvtune.engine.simulate_surge` (docs/realistic.md). Default: the
        vehicle file's thrusters, still water, perfect sensors.
    ref, ref_idx
        The reference, or a list of them and the one each candidate tracks.
    vehicles, veh_idx, dist_idx
        The plant's parameter row(s) when it is not ``vehicle`` (a scenario's
        sample) and the row of ``vehicles`` and of the disturbance, current
        and noise arrays of each candidate; the controllers are designed on
        ``vehicle``.
    design
        The controllers of ``params`` when already designed
        (:func:`design_candidates`).
    """
    p = check_params(subsystem, params)
    if design is None:
        design = design_candidates(vehicle, subsystem, p)
    kw = dict(
        ref_idx=ref_idx,
        settings=settings,
        record=record,
        disturbance=disturbance,
        thrusters=thrusters,
        current=current,
        noise=noise,
        vehicles=vehicles,
        veh_idx=veh_idx,
        dist_idx=dist_idx,
    )
    if subsystem == "surge":
        return simulate_surge(vehicle, design, ref, **kw)
    return simulate_smc(vehicle, design, ref, eta=eta, phi=phi, **kw)


def trajectory_columns(subsystem: str) -> tuple[str, ...]:
    force = {"surge": "X", "heading": "N", "diving": "Z"}[subsystem]
    return (
        ("t", "desired", "actual") + STATE_NAMES[subsystem] + (force, "f1", "f2", "f3", "f4", "f5")
    )
