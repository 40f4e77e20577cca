"""Thrust allocation, eq. (9): generalised forces to the thrusters.

The paper writes ``f = T^-1 tau`` for a 6x5 matrix; the only reading that
makes sense is the Moore-Penrose pseudo-inverse. For a geometry of any number
of thrusters the allocation solves for the rows it can serve
(:func:`allocated_rows`): the three forces the controllers demand (X, Z, N)
first, then each of Y, K and M that the thrusters can produce independently
of the rows already taken, held at zero. ``f = pinv(T_A) tau_A``: the demanded
forces are met exactly, the rows held at zero get nothing, and a row the
geometry cannot control on its own (the BlueROV2's pitch moment, which its
horizontal thrusters produce with every surge force) is left to follow.

With eq. (9)'s geometry every row but Y is taken and the Y row is zero, so this
is ``pinv(T)`` itself (and is computed as such): ``T pinv(T) tau = tau`` for any
demand with ``Y = 0``.
"""

from __future__ import annotations

import functools

import numpy as np

from .dynamics import thruster_matrix
from .vehicle import Vehicle

#: The order in which rows of ``tau = (X, Y, Z, K, M, N)`` are taken: demanded first.
ROW_ORDER = (0, 2, 5, 1, 3, 4)
_RANK_TOL = 1e-9


def allocated_rows(T: np.ndarray) -> list[int]:
    """Rows of ``tau`` the allocation serves, in :data:`ROW_ORDER`, each raising the rank."""
    T = np.asarray(T, np.float64)
    scale = max(float(np.abs(T).max()), 1e-300)
    rows: list[int] = []
    rank = 0
    for r in ROW_ORDER:
        k = int(np.linalg.matrix_rank(T[rows + [r]] / scale, tol=_RANK_TOL))
        if k > rank:
            rows, rank = rows + [r], k
    return rows


def allocation_matrix(v: Vehicle) -> np.ndarray:
    """The allocation (n x 6): thrusts per unit generalised force, ``f = Ta tau``."""
    T = np.ascontiguousarray(thruster_matrix(v), np.float64)
    # a copy: the cached array is shared by every later call with this geometry
    return _allocation(T.shape, T.tobytes()).copy()


@functools.lru_cache(maxsize=64)
def _allocation(shape: tuple[int, int], data: bytes) -> np.ndarray:
    """:func:`allocation_matrix` of the thruster matrix ``data`` (float64, ``shape``).

    Cached on the matrix's bytes: every simulation asks for it (identification several
    hundred times per fit), the geometry rarely changes, and the rank tests and
    pseudo-inverse cost about 0.1 ms a call.
    """
    T = np.frombuffer(data, np.float64).reshape(shape)
    rows = allocated_rows(T)
    dropped = [r for r in range(6) if r not in rows]
    if not np.any(T[dropped]):
        P = np.linalg.pinv(T)
    else:
        P = np.zeros((T.shape[1], 6))
        P[:, sorted(rows)] = np.linalg.pinv(T[sorted(rows)])
    # pinv leaves ~1e-17 round-off where the geometry has structural zeros; those
    # would show up as phantom thrust on thrusters that a force does not use.
    P[np.abs(P) < 1e-12 * np.abs(P).max()] = 0.0
    return P


def allocate(v: Vehicle, tau: np.ndarray) -> np.ndarray:
    """Thrusts ``f = Ta tau`` for demands ``tau`` of shape (..., 6)."""
    return np.asarray(tau) @ allocation_matrix(v).T


def achieved(v: Vehicle, f: np.ndarray) -> np.ndarray:
    """Generalised forces ``tau = T f`` produced by thrusts of shape (..., n)."""
    return np.asarray(f) @ thruster_matrix(v).T
