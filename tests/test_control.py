"""Controller design: PI pole placement (eqs. 5-6) and sliding-mode design (eqs. 7-8).

References: characteristic polynomials by numpy.poly (coefficients, never computed
eigenvalues, which are off by ~1e-3 for a triple root), python-control's
``acker`` for the gains, scipy's null space for the sliding surface, and the
closed-loop matrices built by hand from Table 1.
"""

from __future__ import annotations

import re
import sys
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune.control import (
    R_INPUT,
    R_MANY_ZERO,
    R_NO_ZERO,
    R_NONFINITE,
    R_TRACK,
    TRACK_TOL,
    Status,
    design_pi,
    design_smc,
    design_smc_one,
)
from auvtune.dynamics import linear_model
from auvtune.errors import DesignError, ValidationError

TRACKED = {"heading": 2, "diving": 3}


def _hand_model(subsystem):
    """Linear models of the default vehicle, by hand from Table 1 (see test_vehicle)."""
    if subsystem == "heading":
        I_ze = 0.015 - 0.5
        return (
            np.array([[-2.5, -0.25, 0], [10 / I_ze, 1.3 / I_ze, 0], [0, 1, 0]]),
            np.array([0, 1 / I_ze, 0]),
        )
    m_w, I_ye, Wzb = 6.5, 0.001 - 0.35, 10 * 9.81 * 0.002
    return (
        np.array(
            [
                [-3 / m_w, 1 / m_w, 0, 0],
                [0.0001 / I_ye, 0.35 / I_ye, Wzb / I_ye, 0],
                [0, 1, 0, 0],
                [1, 0, 0, 0],
            ]
        ),
        np.array([1 / m_w, 0, 0, 0]),
    )


def _acker(A, b, lam):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(control.acker(A, b[:, None], lam), float).ravel()


def _check_design(d, i, lam, A, b, tol_poly=1e-9):
    """Closed-loop polynomial, h^T A_c = 0, h sees the tracked state, gains = acker."""
    k, h = d.k[i], d.h[i]
    Ac = A - np.outer(b, k)
    want = np.poly(lam)  # from the requested roots, exact for repeated roots
    got = np.poly(Ac)  # characteristic polynomial of the achieved closed loop
    scale = np.maximum(1.0, np.abs(want))
    assert np.all(np.abs(got - want) <= tol_poly * scale), (lam, got, want)
    # h is a unit left null vector of A_c
    assert np.linalg.norm(h) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(h @ Ac).max() <= 1e-9 * max(1.0, np.abs(Ac).max()), h @ Ac
    t = TRACKED[d.subsystem]
    assert h[t] >= TRACK_TOL
    assert d.hb[i] == pytest.approx(h @ b, rel=1e-12)
    kk = _acker(A, b, lam)
    np.testing.assert_allclose(k, kk, rtol=1e-8, atol=1e-8 * np.abs(kk).max())


# ------------------------------------------------------------------------- PI
def test_pi_gains_eq6(vehicle):
    d = design_pi(vehicle, [2.0, 0.7], [40.0, 3.0])
    m_u = 10 - 2
    np.testing.assert_allclose(d.proportional_gain, [2 * 2 * 40 * m_u - 5, 2 * 0.7 * 3 * m_u - 5])
    np.testing.assert_allclose(d.integral_gain, [40**2 * m_u, 9 * m_u])


@settings(max_examples=60, deadline=None)
@given(zeta=st.floats(0.05, 40), omega=st.floats(0.05, 40))
def test_pi_closed_loop_polynomial(vehicle, zeta, omega):
    """Linear surge u_dot = (X_u u + X)/(m - X_udot), X = K_p e + K_i I, I_dot = e, e = u_d - u:
    the closed-loop matrix on (u, I) has characteristic polynomial s^2 + 2 zeta w s + w^2."""
    d = design_pi(vehicle, zeta, omega)
    Kp, Ki = d.proportional_gain[0], d.integral_gain[0]
    m_u, X_u = 8.0, -5.0
    Acl = np.array([[(X_u - Kp) / m_u, Ki / m_u], [-1.0, 0.0]])
    got = np.poly(Acl)
    want = np.array([1.0, 2 * zeta * omega, omega**2])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_pi_rejects_non_finite(vehicle):
    msg = r"zeta_s = \[nan\]: expected a list of finite numbers"
    with pytest.raises(ValidationError, match=msg):
        design_pi(vehicle, float("nan"), 1.0)


def test_pi_refuses_gains_that_overflow_by_the_inputs_names(vehicle):
    """omega_ns = 1e200 is finite, its K_i is not: refused in one line, no overflow warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            ValidationError, match=r"zeta_s, omega_ns = \[1.0, 1e\+200\]: expected"
        ):
            design_pi(vehicle, [1.0, 1.0], [2.0, 1e200])


def test_smc_eigenvalues_out_of_range_fail_with_a_reason_not_a_warning(vehicle):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = design_smc(vehicle, "heading", [[0, -1e200, -2], [0, -39, -40]])
    assert list(d.status) == [Status.DESIGN_FAILED, Status.OK]
    assert d.reason(0) == (
        "eigenvalues too large: the design's products of them overflow "
        "(largest |eigenvalue| 1e+200)"
    )
    assert not d.reason(1)


# ------------------------------------------------------------------------ SMC
def test_hand_models_match(vehicle):
    for sub in ("heading", "diving"):
        A, b = linear_model(vehicle, sub)
        Ah, bh = _hand_model(sub)
        np.testing.assert_allclose(A, Ah, rtol=1e-14, atol=1e-18)
        np.testing.assert_allclose(b, bh, rtol=1e-14)


@pytest.mark.parametrize(
    "subsystem,lam",
    [
        ("heading", (0, -39, -40)),  # Table 2's heading optimum
        ("heading", (-0.0, -1, -2)),  # the paper's first set, with -0
        ("heading", (-5, 0, -5)),  # repeated, zero in the middle
        ("heading", (0, -40, -40)),
        ("heading", (-3, -7, 0)),
        ("diving", (0, -1, -2, -3)),
        ("diving", (0, -3, -3, -3)),  # triple root
        ("diving", (-10, 0, -1, -2)),
        ("diving", (-2, -2, 0, -2)),
        ("diving", (0, -10, -9, -8)),
    ],
)
def test_smc_design_places_requested_roots(vehicle, subsystem, lam):
    A, b = _hand_model(subsystem)
    d = design_smc(vehicle, subsystem, [lam])
    assert d.status[0] == Status.OK, d.reason(0)
    _check_design(d, 0, lam, A, b)


def test_triple_root_eigenvalues_are_unreliable_but_coefficients_exact(vehicle):
    """Why coefficients are compared: computed eigenvalues of a triple root are off."""
    A, b = _hand_model("diving")
    d = design_smc(vehicle, "diving", [(0, -3, -3, -3)])
    Ac = A - np.outer(b, d.k[0])
    eig = np.linalg.eigvals(Ac)
    np.testing.assert_allclose(np.poly(Ac), np.poly([0, -3, -3, -3]), rtol=1e-9, atol=1e-9)
    # the eigenvalue solver alone would not pass a 1e-9 test here
    assert (
        np.abs(np.sort_complex(eig) - np.sort_complex(np.array([-3, -3, -3, 0], complex))).max()
        > 1e-7
    )


def test_h_is_left_null_vector_independent(vehicle):
    """h equals scipy's null space of A_c^T (distinct eigenvalues: one-dimensional)."""
    for sub, lam in (("heading", (0, -39, -40)), ("diving", (0, -1, -2, -3))):
        A, b = _hand_model(sub)
        d = design_smc(vehicle, sub, [lam])
        k = _acker(A, b, lam)
        ns = scipy.linalg.null_space((A - np.outer(b, k)).T, rcond=1e-9)
        assert ns.shape[1] == 1
        hn = ns[:, 0] * np.sign(ns[TRACKED[sub], 0])
        np.testing.assert_allclose(d.h[0], hn, atol=1e-8)


def test_sliding_dynamics_on_linear_model(vehicle):
    """With h^T A_c = 0 the control law gives
    s_dot = h^T xdot_d - ... = -eta tanh(s/phi) + h^T xdot_d on the linear model:
    check at random states (independent evaluation of eqs. 7-8)."""
    rng = np.random.default_rng(3)
    for sub, lam in (("heading", (0, -4, -6)), ("diving", (0, -1, -2, -3))):
        A, b = _hand_model(sub)
        d = design_smc(vehicle, sub, [lam])
        k, h, hb = d.k[0], d.h[0], d.hb[0]
        for _ in range(20):
            x, xd, xdd = rng.normal(size=(3, len(b)))
            eta, phi = rng.uniform(0.1, 5, size=2)
            s = h @ (x - xd)
            u = -k @ x + (h @ xdd - eta * np.tanh(s / phi)) / hb
            sdot = h @ (A @ x + b * u) - h @ xdd
            assert sdot == pytest.approx(-eta * np.tanh(s / phi), rel=1e-7, abs=1e-9)


def test_heading_psi_gain_is_zero(vehicle):
    """Eq. (7) has no psi term: with a zero eigenvalue Ackermann gives k_psi = 0."""
    d = design_smc(vehicle, "heading", [(0, -39, -40), (0, -5, -5)])
    np.testing.assert_allclose(d.k[:, 2], 0.0, atol=1e-9)
    d = design_smc(vehicle, "diving", [(0, -1, -2, -3)])
    assert abs(d.k[0, 3]) <= 1e-9 * np.abs(d.k[0]).max()


# -------------------------------------------------------------- refusals
@pytest.mark.parametrize(
    "subsystem,lam,code,words",
    [
        ("heading", (-1, -2, -3), R_NO_ZERO, "no zero eigenvalue"),
        ("heading", (0, 0, -5), R_MANY_ZERO, "more than one zero"),
        ("heading", (0, -0.0, -5), R_MANY_ZERO, "more than one zero"),
        ("diving", (-10, -1, -2, -3), R_NO_ZERO, "no zero eigenvalue"),
        ("diving", (0, 0, -1, -2), R_MANY_ZERO, "more than one zero"),
        # Table 2's own diving optimum: a second eigenvalue at -1e-5
        ("diving", (-10, -0.0, -0.00001, -1), R_TRACK, "h does not see the tracked state"),
        ("heading", (0, -1e-9, -5), R_TRACK, "h does not see the tracked state"),
        ("heading", (0, float("nan"), -5), R_NONFINITE, "non-finite"),
    ],
)
def test_refused_sets_batch_and_single(vehicle, subsystem, lam, code, words):
    d = design_smc(vehicle, subsystem, [lam, (0, -1, -2, -3)[: len(lam)]])
    assert d.status[0] == Status.DESIGN_FAILED
    assert d.reason_code[0] == code
    assert words in d.reason(0)
    assert d.status[1] == Status.OK  # a bad set does not affect its neighbour
    assert np.all(d.k[0] == 0) and np.all(d.h[0] == 0)
    with pytest.raises(DesignError) as exc:
        design_smc_one(vehicle, subsystem, lam)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_table2_diving_optimum_h_z_is_tiny(vehicle):
    """|h_z| = 3.7e-9 for (-10, -0, -0.00001, -1), computed independently (null space of A_c^T)."""
    lam = (-10, -0.0, -0.00001, -1)
    A, b = _hand_model("diving")
    k = _acker(A, b, lam)
    ns = scipy.linalg.null_space((A - np.outer(b, k)).T, rcond=1e-12)
    assert ns.shape[1] == 1
    hz = abs(ns[3, 0])
    assert 3.0e-9 < hz < 4.5e-9, hz
    d = design_smc(vehicle, "diving", [lam])
    assert d.reason_code[0] == R_TRACK
    assert d.reason_value[0] == pytest.approx(hz, rel=0.05)
    assert re.search(r"= 3\.7\d*e-09 < ", d.reason(0)), d.reason(0)


def test_two_zeros_h_has_no_psi_component(vehicle):
    """(0, 0, -5): the only left eigenvector of A_c for 0 has no psi component, so a
    surface built on it would not see the heading (the conventions page's example)."""
    A, b = _hand_model("heading")
    Ac = A - np.outer(b, _acker(A, b, (0, 0, -5)))
    lv = scipy.linalg.null_space(Ac.T, rcond=1e-10)
    assert lv.shape[1] == 1  # one eigenvector for the double zero (a Jordan block)
    assert abs(lv[2, 0]) < 1e-9, lv[:, 0]


def test_input_degeneracy_relative_threshold(vehicle):
    """The diving pair is nearly uncontrollable (M_w = 1e-4), so h^T b is tiny compared with b;
    the threshold is relative to |b| and must accept ordinary diving sets."""
    d = design_smc(vehicle, "diving", [(0, -1, -2, -3), (0, -0.5, -1, -1.5)])
    assert np.all(d.status == Status.OK)
    rel = np.abs(d.hb) / np.linalg.norm(_hand_model("diving")[1])
    assert np.all(rel > 1e-9)
    assert R_INPUT not in d.reason_code


def test_wrong_number_of_eigenvalues(vehicle):
    msg = r"eigenvalues of heading = \[\[0, -1, -2, -3\]\]: expected rows of 3 numbers"
    with pytest.raises(ValidationError, match=msg):
        design_smc(vehicle, "heading", [(0, -1, -2, -3)])
    with pytest.raises(ValidationError, match="surge"):
        design_smc(vehicle, "surge", [(0, -1)])


# ------------------------------------------------------------------ hypothesis
@settings(max_examples=60, deadline=None)
@given(
    others=st.lists(st.integers(-40, -1), min_size=2, max_size=2),
    pos=st.integers(0, 2),
)
def test_heading_random_sets_with_a_zero(vehicle, others, pos):
    lam = list(map(float, others))
    lam.insert(pos, 0.0)
    A, b = _hand_model("heading")
    d = design_smc(vehicle, "heading", [lam])
    assert d.status[0] == Status.OK, (lam, d.reason(0))
    _check_design(d, 0, lam, A, b)


@settings(max_examples=60, deadline=None)
@given(
    others=st.lists(st.floats(-10, -0.5, allow_nan=False), min_size=3, max_size=3),
    pos=st.integers(0, 3),
)
def test_diving_random_sets_with_a_zero(vehicle, others, pos):
    lam = list(others)
    lam.insert(pos, 0.0)
    A, b = _hand_model("diving")
    d = design_smc(vehicle, "diving", [lam])
    assert d.status[0] == Status.OK, (lam, d.reason(0))
    _check_design(d, 0, lam, A, b, tol_poly=1e-8)


@settings(max_examples=40, deadline=None)
@given(lam=st.lists(st.floats(-40, -0.01, allow_nan=False), min_size=3, max_size=3))
def test_random_sets_without_zero_are_refused(vehicle, lam):
    d = design_smc(vehicle, "heading", [lam])
    assert d.status[0] == Status.DESIGN_FAILED and d.reason_code[0] == R_NO_ZERO


# ------------------------------------------------------------------ batch
def _count_calls(fn):
    """Number of Python-level function calls made while running fn()."""
    n = 0

    def prof(frame, event, arg):
        nonlocal n
        if event in ("call", "c_call"):
            n += 1

    sys.setprofile(prof)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return n


def test_batch_design_20k_vectorised(vehicle):
    rng = np.random.default_rng(7)
    N = 20000
    lam = -rng.integers(0, 41, size=(N, 3)).astype(float)
    lam[: N // 2, 0] = 0.0  # half of them contain a zero
    d = design_smc(vehicle, "heading", lam)
    nzero = (lam == 0).sum(axis=1)
    assert np.all(d.status[nzero != 1] == Status.DESIGN_FAILED)
    assert np.all(d.reason_code[nzero == 0] == R_NO_ZERO)
    assert np.all(d.reason_code[nzero > 1] == R_MANY_ZERO)
    ok = d.status == Status.OK
    assert np.all(ok[nzero == 1])  # integer grid sets with one zero are all fine for heading
    A, b = _hand_model("heading")
    Ac = A[None] - b[None, :, None] * d.k[ok][:, None, :]
    hAc = np.einsum("ni,nij->nj", d.h[ok], Ac)
    assert np.abs(hAc).max() <= 1e-9 * np.abs(Ac).max()
    # characteristic polynomial of every A_c (3x3 closed form) vs the requested roots
    tr = np.trace(Ac, axis1=1, axis2=2)
    tr2 = np.trace(Ac @ Ac, axis1=1, axis2=2)
    c = np.column_stack([np.ones(ok.sum()), -tr, (tr**2 - tr2) / 2, -np.linalg.det(Ac)])
    L = lam[ok]
    want = np.column_stack(
        [
            np.ones(len(L)),
            -L.sum(1),
            L[:, 0] * L[:, 1] + L[:, 0] * L[:, 2] + L[:, 1] * L[:, 2],
            -L.prod(1),
        ]
    )
    assert np.abs(c - want).max() <= 1e-9 * np.abs(want).max()
    # gains vs python-control on a sample
    for i in rng.choice(np.flatnonzero(ok), 25, replace=False):
        np.testing.assert_allclose(d.k[i], _acker(A, b, lam[i]), rtol=1e-9, atol=1e-9)
    # no Python loop over candidates: the number of Python calls does not grow with N
    small = _count_calls(lambda: design_smc(vehicle, "heading", lam[:200]))
    large = _count_calls(lambda: design_smc(vehicle, "heading", lam))
    assert large <= small + 50, (small, large)


def test_batch_equals_single(vehicle):
    lam = [(0, -1, -2, -3), (-10, 0, -1, -2), (-1, -2, -3, -4), (0, -3, -3, -3)]
    d = design_smc(vehicle, "diving", lam)
    for i, row in enumerate(lam):
        s = design_smc(vehicle, "diving", [row])
        assert s.status[0] == d.status[i]
        np.testing.assert_allclose(s.k[0], d.k[i], rtol=1e-12)
        np.testing.assert_allclose(s.h[0], d.h[i], rtol=1e-12, atol=1e-15)


# ------------------------------------------------------- reduced order (decoupled vehicles)
@pytest.mark.parametrize(
    "sub,lam,keep",
    [
        ("heading", (0.0, -2.5), [1, 2]),  # N reaches (r, psi), not sway
        ("heading", (-7.0, 0.0), [1, 2]),
        ("diving", (0.0, -1.5), [0, 3]),  # Z reaches (w, z_n), not pitch
        ("diving", (-4.0, 0.0), [0, 3]),
    ],
)
def test_reduced_order_design_on_the_bluerov2(sub, lam, keep):
    """Y_r = N_v = Z_q = M_w = 0: the design places len(lam) eigenvalues on the states the
    input reaches (python-control's acker on that pair, picked by hand), leaves the others'
    eigenvalues where they are, and h and k are zero on the unreachable states."""
    from auvtune.vehicle import packaged_vehicle

    v = packaged_vehicle("bluerov2")
    A, b = linear_model(v, sub)
    rest = [i for i in range(A.shape[0]) if i not in keep]
    d = design_smc(v, sub, [lam])
    assert d.status[0] == Status.OK, d.reason(0)
    k, h = d.k[0], d.h[0]
    np.testing.assert_allclose(k[keep], _acker(A[np.ix_(keep, keep)], b[keep], lam), rtol=1e-10)
    assert np.all(k[rest] == 0) and np.all(h[rest] == 0)
    Ac = A - np.outer(b, k)
    want = np.polymul(np.poly(lam), np.poly(A[np.ix_(rest, rest)]))
    np.testing.assert_allclose(np.poly(Ac), want, rtol=1e-9, atol=1e-9)
    assert np.abs(h @ Ac).max() <= 1e-12 * np.abs(Ac).max()
    assert np.linalg.norm(h) == pytest.approx(1.0) and h[TRACKED[sub]] > TRACK_TOL
    # the paper's count is refused in one line that says why
    with pytest.raises(ValidationError, match=r"rows of 2 numbers \(this vehicle's") as e:
        design_smc(v, sub, [(0.0, -1.0, -2.0, -3.0)[: A.shape[0]]])
    assert "\n" not in str(e.value)


def test_reduced_order_cancels_what_the_unreachable_mode_feeds_in():
    """N_v != 0 with Y_r = 0: sway is out of N's reach but drives yaw. k's sway entry must
    cancel it, so that h^T A_c = 0 on the whole state (s_dot = -eta tanh(s / phi))."""
    from auvtune.vehicle import packaged_vehicle

    v = packaged_vehicle("bluerov2").replace(N_v=0.8)
    A, b = linear_model(v, "heading")
    d = design_smc(v, "heading", [(0.0, -3.0)])
    assert d.status[0] == Status.OK
    k, h = d.k[0], d.h[0]
    Ac = A - np.outer(b, k)
    assert k[0] != 0 and h[0] == 0
    assert np.abs(h @ Ac).max() <= 1e-12 * np.abs(Ac).max()
    np.testing.assert_allclose(
        np.poly(Ac), np.polymul(np.poly([0.0, -3.0]), [1.0, -A[0, 0]]), rtol=1e-9, atol=1e-9
    )


def test_an_unstable_unreachable_mode_fails_every_candidate():
    """Pitch out of Z's reach and statically unstable (the centre of buoyancy below the centre
    of gravity): no sliding surface keeps it bounded."""
    from auvtune.control import R_UNCONTROLLABLE
    from auvtune.vehicle import packaged_vehicle

    v = packaged_vehicle("bluerov2")
    v = v.replace(z_b=-v.z_b)
    d = design_smc(v, "diving", [(0.0, -1.0, -2.0, -3.0)])
    assert d.status[0] == Status.DESIGN_FAILED and d.reason_code[0] == R_UNCONTROLLABLE
    assert "not all stable" in d.reason(0)
