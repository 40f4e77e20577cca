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
    P = np.linalg.pinv(thruster_matrix(v))
    # pinv leaves ~1e-17 round-off where eq. (9) has structural zeros; those
    # would show up as phantom thrust on thrusters that a force does not use.
    P[np.abs(P) < 1e-12 * np.abs(P).max()] = 0.0
    return P


def allocate(v: Vehicle, tau: np.ndarray) -> np.ndarray:
    """Thrusts ``f = pinv(T) tau`` for demands ``tau`` of shape (..., 6)."""
    return np.asarray(tau) @ allocation_matrix(v).T


def achieved(v: Vehicle, f: np.ndarray) -> np.ndarray:
    """Generalised forces ``tau = T f`` produced by thrusts of shape (..., 5)."""
    return np.asarray(f) @ thruster_matrix(v).T
