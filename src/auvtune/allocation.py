"""Thrust allocation, eq. (9): generalised forces to the five thrusters.

The paper writes ``f = T^-1 tau`` for a 6x5 matrix; the only reading that
makes sense is the Moore-Penrose pseudo-inverse, ``f = pinv(T) tau``. With
eq. (9)'s geometry T has rank 5 and its Y row is zero, so any demand with
``Y = 0`` is met exactly: ``T pinv(T) tau = tau``.
"""

from __future__ import annotations

import numpy as np

from .dynamics import thruster_matrix
from .vehicle import Vehicle


def allocation_matrix(v: Vehicle) -> np.ndarray:
    """``pinv(T)`` (5 x 6): thrusts per unit generalised force."""
    return np.linalg.pinv(thruster_matrix(v))


def allocate(v: Vehicle, tau: np.ndarray) -> np.ndarray:
    """Thrusts ``f = pinv(T) tau`` for demands ``tau`` of shape (..., 6)."""
    return np.asarray(tau) @ allocation_matrix(v).T


def achieved(v: Vehicle, f: np.ndarray) -> np.ndarray:
    """Generalised forces ``tau = T f`` produced by thrusts of shape (..., 5)."""
    return np.asarray(f) @ thruster_matrix(v).T
