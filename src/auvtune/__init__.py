"""auvtune: tuned, checked motion controllers for small underwater vehicles.

Implements the method of Yusof et al., "Responsive surging, heading and diving
controls of AUV based on brute forcing and smoothing of controllers": the
vehicle model (eqs. 1-4, 9), PI and sliding-mode controllers (eqs. 5-8), the
smoothing filter, the responsiveness metric (eq. 10) and the brute-force search.
"""

from . import reference
from ._version import __version__
from .allocation import allocate, allocation_matrix
from .control import PIDesign, SMCDesign, design_pi, design_smc, design_smc_one
from .dynamics import linear_model, thruster_matrix
from .engine import (
    BatchResult,
    CombinedDesign,
    Settings,
    simulate_open_loop,
    simulate_smc,
    simulate_surge,
    simulate_vehicle,
)
from .environment import NOMINAL, Environment
from .errors import AuvtuneError, DesignError, ValidationError
from .vehicle import Vehicle, default_vehicle, load_vehicle

__all__ = [
    "reference",
    "allocate",
    "allocation_matrix",
    "PIDesign",
    "SMCDesign",
    "design_pi",
    "design_smc",
    "design_smc_one",
    "linear_model",
    "thruster_matrix",
    "BatchResult",
    "CombinedDesign",
    "Settings",
    "simulate_open_loop",
    "simulate_smc",
    "simulate_surge",
    "simulate_vehicle",
    "Environment",
    "NOMINAL",
    "AuvtuneError",
    "DesignError",
    "ValidationError",
    "Vehicle",
    "default_vehicle",
    "load_vehicle",
    "__version__",
]
