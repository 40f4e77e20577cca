"""Vehicle dynamics: the linear models of the subsystems and the thruster matrix.

The nonlinear equations (eqs. 1-4) are integrated by the kernels in
:mod:`auvtune.kernels`; this module gives the quantities a control engineer
designs with: the thruster configuration matrix of eq. (9) and the linear
models ``x_dot = A x + b u`` about zero used by the controllers (eqs. 5-8).

State orders (docs/model.md):

* surge: ``x = (u,)``, input X;
* heading: ``x = (v, r, psi)``, input N;
* diving: ``x = (w, q, theta, z_n)``, input Z (``z_n_dot ~ w`` at zero pitch).
"""

from __future__ import annotations

import numpy as np

from .validation import Options, check
from .vehicle import Vehicle, configuration_matrix

SUBSYSTEMS = ("surge", "heading", "diving")
STATE_NAMES = {
    "surge": ("u",),
    "heading": ("v", "r", "psi"),
    "diving": ("w", "q", "theta", "z_n"),
}
#: index of the tracked state (the one the reference commands) in each subsystem
TRACKED = {"surge": 0, "heading": 2, "diving": 3}
#: which generalised force (X, Y, Z, K, M, N) drives each subsystem
FORCE_AXIS = {"surge": 0, "heading": 5, "diving": 2}
#: full 6-DOF state order used by the combined vehicle
FULL_STATE = ("x_n", "y_n", "z_n", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")


def check_subsystem(name: str) -> str:
    """``name`` if it is one of :data:`SUBSYSTEMS`; a ValidationError otherwise."""
    return check("subsystem", name, Options(*SUBSYSTEMS))


def thruster_matrix(v: Vehicle) -> np.ndarray:
    """Thruster configuration matrix T of eq. (9): ``tau = (X, Y, Z, K, M, N) = T f``.

    Eq. (9)'s layout (lever arms): columns f1..f5 (f1, f2, f5 vertical; f3, f4
    horizontal). The geometry form: one column ``[d; r x d]`` per ``[[thruster]]``
    (position r, unit direction d), shape (6, n). Used in both directions: the
    dynamics apply ``tau = T f`` and the allocation solves for f
    (:func:`auvtune.allocation.allocation_matrix`; docs/model.md, resolution 2).
    """
    return configuration_matrix(v)


def lever_arm_geometry(v: Vehicle) -> list[dict]:
    """Eq. (9)'s five thrusters as ``[[thruster]]`` tables (position, direction).

    The reading of eq. (9)'s columns: f1 and f2 push up (``d = -z``, NED) at
    ``(-l_x1, -l_y1, 0)`` and ``(-l_x2, l_y2, 0)``, f5 up at ``(l_x5, 0, 0)``; f3 and f4
    push forward at ``(0, l_y3, 0)`` and ``(0, -l_y4, 0)``. Built into a vehicle, they
    give eq. (9)'s matrix exactly (only signs change).
    """
    up, fwd = [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]
    return [
        {"name": "f1", "position": [-v.l_x1, -v.l_y1, 0.0], "direction": up},
        {"name": "f2", "position": [-v.l_x2, v.l_y2, 0.0], "direction": up},
        {"name": "f3", "position": [0.0, v.l_y3, 0.0], "direction": fwd},
        {"name": "f4", "position": [0.0, -v.l_y4, 0.0], "direction": fwd},
        {"name": "f5", "position": [v.l_x5, 0.0, 0.0], "direction": up},
    ]


def linear_model(v: Vehicle, subsystem: str) -> tuple[np.ndarray, np.ndarray]:
    """Linear model (A, b) of a subsystem about the zero state.

    Surge from eq. (2), heading from eq. (3) with ``Y_r r`` in sway, diving
    from eq. (4) with ``theta_dot = q`` and ``z_n_dot = w``. Quadratic damping
    vanishes at zero; ``W z_b sin(theta)`` linearises to ``W z_b theta``.

    Returns
    -------
    A : ndarray, shape (n, n)
    b : ndarray, shape (n,)
    """
    check_subsystem(subsystem)
    e = v.effective
    if subsystem == "surge":
        m_u = e["m - X_udot"]
        return np.array([[v.X_u / m_u]]), np.array([1.0 / m_u])
    if subsystem == "heading":
        m_v, I_ze = e["m - Y_vdot"], e["I_z - N_rdot"]
        A = np.array(
            [
                [v.Y_v / m_v, v.Y_r / m_v, 0.0],
                [v.N_v / I_ze, v.N_r / I_ze, 0.0],
                [0.0, 1.0, 0.0],
            ]
        )
        return A, np.array([0.0, 1.0 / I_ze, 0.0])
    m_w, I_ye = e["m - Z_wdot"], e["I_y - M_qdot"]
    Wzb = v.W * v.z_b
    A = np.array(
        [
            [v.Z_w / m_w, v.Z_q / m_w, 0.0, 0.0],
            [v.M_w / I_ye, v.M_q / I_ye, Wzb / I_ye, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ]
    )
    return A, np.array([1.0 / m_w, 0.0, 0.0, 0.0])


def velocity_model(v: Vehicle) -> np.ndarray:
    """Linearised 6x6 velocity dynamics ``nu_dot = A_nu nu`` (u, v, w, p, q, r).

    The restoring terms are left out (they act on angles, not velocities), so
    the eigenvalues say whether the velocity states are open-loop stable, as
    docs/model.md asks to check for the literal reading of Table 1.
    """
    e = v.effective
    A = np.zeros((6, 6))
    A[0, 0] = v.X_u / e["m - X_udot"]
    A[1, 1] = v.Y_v / e["m - Y_vdot"]
    A[1, 5] = v.Y_r / e["m - Y_vdot"]
    A[2, 2] = v.Z_w / e["m - Z_wdot"]
    A[2, 4] = v.Z_q / e["m - Z_wdot"]
    A[3, 3] = v.K_p / e["I_x - K_pdot"]
    A[4, 2] = v.M_w / e["I_y - M_qdot"]
    A[4, 4] = v.M_q / e["I_y - M_qdot"]
    A[5, 1] = v.N_v / e["I_z - N_rdot"]
    A[5, 5] = v.N_r / e["I_z - N_rdot"]
    return A


def controllability_matrix(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[b, A b, ..., A^(n-1) b]``."""
    n = A.shape[0]
    cols = [b]
    for _ in range(n - 1):
        cols.append(A @ cols[-1])
    return np.column_stack(cols)
