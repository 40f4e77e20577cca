"""Vehicle data, linear models, open-loop stability, thruster matrix and allocation.

Every expected matrix here is computed by hand from Table 1 (the numbers are
written out in the test), never taken from auvtune itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference_model as rm
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune.allocation import achieved, allocate, allocation_matrix
from auvtune.dynamics import linear_model, thruster_matrix, velocity_model
from auvtune.errors import ValidationError
from auvtune.vehicle import SCHEMA, default_vehicle, load_vehicle, vehicle_from_dict

# Table 1 final estimates (and the conventions page's m = 10 kg, g = 9.81 and lever arms)
TABLE1 = dict(
    X_u=-5,
    X_udot=2,
    Y_r=-1,
    Y_v=-10,
    Y_vdot=6,
    I_z=0.015,
    N_v=10,
    N_r=1.3,
    N_rdot=0.5,
    z_b=0.002,
    Z_q=1,
    Z_w=-3,
    Z_wdot=3.5,
    I_y=0.001,
    M_w=0.0001,
    M_q=0.35,
    M_qdot=0.35,
    I_x=0.001,
    K_p=0.3,
    K_pdot=0.4,
    l_y1=0.11,
    l_y2=0.11,
    l_y3=0.11,
    l_y4=0.11,
    l_x1=0.17,
    l_x2=0.17,
    l_x5=0.17,
    m=10.0,
    g=9.81,
)


def test_default_vehicle_is_table1(vehicle):
    for name, value in TABLE1.items():
        assert getattr(vehicle, name) == value, name
    for name in ("X_uu", "Y_vv", "Z_ww", "K_pp", "M_qq", "N_rr"):
        assert getattr(vehicle, name) == 0.0, f"{name}: quadratic damping is absent from Table 1"
    # the mass is an assumption and must say so
    assert "m" in vehicle.assumptions and "10" in vehicle.assumptions["m"]


def test_effective_masses_by_hand(vehicle):
    e = vehicle.effective
    assert e["m - X_udot"] == pytest.approx(8.0)
    assert e["m - Y_vdot"] == pytest.approx(4.0)
    assert e["m - Z_wdot"] == pytest.approx(6.5)
    assert e["I_x - K_pdot"] == pytest.approx(-0.399)
    assert e["I_y - M_qdot"] == pytest.approx(-0.349)
    assert e["I_z - N_rdot"] == pytest.approx(-0.485)
    assert vehicle.W == pytest.approx(98.1)


def test_heading_linear_model_printed_values(vehicle):
    A, b = linear_model(vehicle, "heading")
    printed_A = np.array([[-2.5, -0.25, 0], [-20.62, -2.68, 0], [0, 1, 0]])
    printed_b = np.array([0, -2.06, 0])
    # to the printed precision (two decimals)
    np.testing.assert_allclose(A, printed_A, atol=0.005)
    np.testing.assert_allclose(b, printed_b, atol=0.005)
    # and exactly, by hand: Y_v/(m-Y_vdot), Y_r/(m-Y_vdot); N_v/(I_z-N_rdot), N_r/(I_z-N_rdot)
    exact = np.array([[-10 / 4, -1 / 4, 0], [10 / -0.485, 1.3 / -0.485, 0], [0, 1, 0]])
    np.testing.assert_allclose(A, exact, rtol=1e-14, atol=0)
    np.testing.assert_allclose(b, [0, 1 / -0.485, 0], rtol=1e-14)


def test_diving_and_surge_linear_models_by_hand(vehicle):
    A, b = linear_model(vehicle, "diving")
    m_w = 10 - 3.5  # m - Z_wdot
    I_ye = 0.001 - 0.35  # I_y - M_qdot
    Wzb = 10 * 9.81 * 0.002
    hand = np.array(
        [
            [-3 / m_w, 1 / m_w, 0, 0],  # w_dot = (Z_w w + Z_q q + Z) / (m - Z_wdot)
            [
                0.0001 / I_ye,
                0.35 / I_ye,
                Wzb / I_ye,
                0,
            ],  # q_dot = (M_q q + M_w w + W z_b theta) / (I_y - M_qdot)
            [0, 1, 0, 0],  # theta_dot = q
            [1, 0, 0, 0],  # z_n_dot = w (theta = 0)
        ]
    )
    np.testing.assert_allclose(A, hand, rtol=1e-14, atol=0)
    np.testing.assert_allclose(b, [1 / m_w, 0, 0, 0], rtol=1e-14)
    # printed to 4 decimals: -0.4615, 0.1538, -0.0003, -1.0029, -0.5622
    np.testing.assert_allclose(
        A[:2, :3], [[-0.4615, 0.1538, 0], [-0.0003, -1.0029, -0.5622]], atol=5e-5
    )
    A, b = linear_model(vehicle, "surge")
    np.testing.assert_allclose(A, [[-5 / 8]], rtol=1e-15)
    np.testing.assert_allclose(b, [1 / 8], rtol=1e-15)


@pytest.mark.parametrize("subsystem", ["surge", "heading", "diving"])
def test_linear_model_is_jacobian_of_independent_nonlinear_model(vehicle, subsystem):
    """A and b equal the finite-difference Jacobian of the reference model's eqs. (2)-(4)
    (with quadratic damping switched on: it must vanish at the origin)."""
    veh = vehicle.replace(X_uu=-3.0, Y_vv=-5.0, Z_ww=-4.0, M_qq=0.2, N_rr=0.5)
    P = rm.Plant(veh)

    def f(x, F):
        if subsystem == "surge":
            return np.array([P.u_dot(x[0], F)])
        if subsystem == "heading":
            tau = P.forces(P.thrusts(N=F))
            return np.array([P.v_dot(x[0], x[1], tau[1]), P.r_dot(x[1], x[0], tau[5]), x[1]])
        tau = P.forces(P.thrusts(Z=F))
        return np.array(
            [
                P.w_dot(x[0], x[1], tau[2]),
                P.q_dot(x[1], x[0], x[2], tau[4]),
                x[1],
                x[0] * math.cos(x[2]),
            ]
        )

    A, b = linear_model(veh, subsystem)
    n = A.shape[0]
    eps = 1e-8  # the |x| x terms leave c * eps in a central difference
    J = np.column_stack(
        [(f(eps * np.eye(n)[j], 0.0) - f(-eps * np.eye(n)[j], 0.0)) / (2 * eps) for j in range(n)]
    )
    Jb = (f(np.zeros(n), eps) - f(np.zeros(n), -eps)) / (2 * eps)
    np.testing.assert_allclose(A, J, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(b, Jb, rtol=1e-6, atol=1e-7)


def test_velocity_states_open_loop_stable_literal_reading(vehicle):
    """Read literally (negative I_z - N_rdot and I_y - M_qdot, positive N_r, M_q), every
    velocity state u, v, w, p, q, r is open-loop stable."""
    I_xe, I_ye, I_ze = 0.001 - 0.4, 0.001 - 0.35, 0.015 - 0.5
    hand = np.zeros((6, 6))
    hand[0, 0] = -5 / 8
    hand[1, 1], hand[1, 5] = -10 / 4, -1 / 4
    hand[2, 2], hand[2, 4] = -3 / 6.5, 1 / 6.5
    hand[3, 3] = 0.3 / I_xe
    hand[4, 2], hand[4, 4] = 0.0001 / I_ye, 0.35 / I_ye
    hand[5, 1], hand[5, 5] = 10 / I_ze, 1.3 / I_ze
    np.testing.assert_allclose(velocity_model(vehicle), hand, rtol=1e-14, atol=0)
    eig = np.linalg.eigvals(hand)
    assert np.all(eig.real < -0.05), eig
    # the price of the literal reading: yaw and pitch input gains are negative
    assert linear_model(vehicle, "heading")[1][1] < 0
    assert 1 / I_ye < 0


@pytest.mark.parametrize("subsystem,tracked", [("heading", 2), ("diving", 3)])
def test_psi_and_depth_are_integrators(vehicle, subsystem, tracked):
    A, _ = linear_model(vehicle, subsystem)
    eig = np.linalg.eigvals(A)
    zero = np.abs(eig) < 1e-12
    assert zero.sum() == 1, eig
    assert np.all(eig[~zero].real < 0), eig
    # the zero mode is the tracked state itself: A e_tracked = 0
    e = np.zeros(A.shape[0])
    e[tracked] = 1.0
    np.testing.assert_array_equal(A @ e, 0.0)


def test_fossen_signs_give_usual_behaviour(vehicle):
    """A vehicle in Fossen's usual signs (negative added mass and damping derivatives)
    gets positive input gains and stable velocity states from the same equations."""
    v = vehicle.replace(
        X_udot=-2,
        Y_vdot=-6,
        Z_wdot=-3.5,
        K_pdot=-0.04,
        M_qdot=-0.035,
        N_rdot=-0.05,
        K_p=-0.3,
        M_q=-0.35,
        N_r=-1.3,
        N_v=-1.0,
        M_w=-0.0001,
    )
    assert linear_model(v, "heading")[1][1] > 0
    assert np.all(np.linalg.eigvals(velocity_model(v)).real < 0)


# ------------------------------------------------------------------ thrusters
def test_thruster_matrix_is_eq9(vehicle):
    ly, lx = 0.11, 0.17
    hand = np.array(
        [
            [0, 0, 1, 1, 0],
            [0, 0, 0, 0, 0],
            [-1, -1, 0, 0, -1],
            [ly, -ly, 0, 0, 0],
            [-lx, -lx, 0, 0, lx],
            [0, 0, -ly, ly, 0],
        ]
    )
    np.testing.assert_array_equal(thruster_matrix(vehicle), hand)
    assert np.linalg.matrix_rank(hand) == 5


def test_allocation_meets_every_demand_without_sway(vehicle):
    rng = np.random.default_rng(1)
    tau = rng.normal(size=(200, 6)) * [10, 0, 10, 1, 1, 1]
    tau[:, 1] = 0.0
    T = rm.Plant(vehicle).T  # written from eq. (9) in the reference model
    f = allocate(vehicle, tau)
    assert f.shape == (200, 5)
    np.testing.assert_allclose(f @ T.T, tau, rtol=0, atol=1e-12)
    np.testing.assert_allclose(achieved(vehicle, f), tau, rtol=0, atol=1e-12)
    # it is the minimum-norm solution: pinv(T) computed independently
    np.testing.assert_allclose(allocation_matrix(vehicle), np.linalg.pinv(T), atol=1e-14)


def test_allocation_structure(vehicle):
    P = allocation_matrix(vehicle)
    # surge X only on the horizontal thrusters, equally shared
    np.testing.assert_allclose(P[:, 0], [0, 0, 0.5, 0.5, 0], atol=1e-15)
    # yaw N: f4 - f3 with lever 0.11: f3 = -N / 0.22, f4 = N / 0.22
    np.testing.assert_allclose(P[:, 5], [0, 0, -1 / 0.22, 1 / 0.22, 0], rtol=1e-12)
    # heave Z on the vertical thrusters, with no roll or pitch moment
    fz = P[:, 2]
    assert fz[2] == 0 and fz[3] == 0
    T = thruster_matrix(vehicle)
    np.testing.assert_allclose(T @ fz, [0, 0, 1, 0, 0, 0], atol=1e-14)
    # eq. (4)'s heave sign resolved by T: positive Z (down) needs negative vertical thrust
    assert np.all(fz[[0, 1, 4]] < 0)


# ------------------------------------------------------------------ validation
def _toml(vehicle, **changes):
    """The default vehicle's TOML with some lines replaced (key -> new text or None)."""
    lines = vehicle.to_toml().splitlines()
    out = []
    for ln in lines:
        key = ln.split("=")[0].strip()
        if key in changes:
            if changes[key] is not None:
                out.append(f"{key} = {changes[key]}")
            continue
        out.append(ln)
    return "\n".join(out) + "\n"


def test_round_trip(tmp_path, vehicle):
    p = tmp_path / "v.toml"
    vehicle.save(p)
    v2 = load_vehicle(p)
    assert v2.parameters() == vehicle.parameters()
    assert v2.assumptions == vehicle.assumptions


@pytest.mark.parametrize(
    "text_change,words",
    [
        ({"m": "-1.0"}, ["rigid_body.m = -1.0", "expected a finite number > 0 (kg)"]),
        ({"m": "0.0"}, ["rigid_body.m = 0.0", "expected a finite number > 0 (kg)"]),
        ({"X_u": "nan"}, ["surge.X_u", "nan", "finite"]),
        ({"Y_v": "inf"}, ["sway.Y_v", "inf", "finite"]),
        ({"N_rdot": "0.015"}, ["I_z - N_rdot", "0.0", "non-zero effective"]),
        ({"Z_wdot": "10.0"}, ["m - Z_wdot", "non-zero effective"]),
        ({"Z_q": '"one"'}, ["heave.Z_q = 'one'", "expected a finite number"]),
        ({"K_p": "true"}, ["roll.K_p = True", "expected a finite number"]),
        ({"M_w": None}, ["pitch.M_w = <missing>", "expected a finite number"]),
        ({"l_x5": "-0.17"}, ["thrusters.l_x5 = -0.17", "expected a finite number > 0 (m)"]),
    ],
)
def test_bad_values_name_the_field(tmp_path, vehicle, text_change, words):
    p = tmp_path / "bad.toml"
    p.write_text(_toml(vehicle, **text_change))
    with pytest.raises(ValidationError) as exc:
        load_vehicle(p)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_keys_and_malformed_toml(tmp_path, vehicle):
    p = tmp_path / "bad.toml"
    p.write_text(vehicle.to_toml().replace("[surge]", "[surge]\nX_uuu = 1.0"))
    with pytest.raises(
        ValidationError, match=r"surge\.X_uuu = 1\.0: expected one of the known keys X_u, X_udot"
    ):
        load_vehicle(p)
    p.write_text(vehicle.to_toml() + "\n[hull]\nlength = 0.4\n")
    with pytest.raises(
        ValidationError, match=r"hull = \{'length': 0\.4\}: expected one of the known keys rigid"
    ):
        load_vehicle(p)
    p.write_text("[surge\nX_u = 1")
    with pytest.raises(ValidationError, match=r"expected valid TOML \(malformed TOML\)"):
        load_vehicle(p)
    with pytest.raises(ValidationError, match=r"not found"):
        load_vehicle(tmp_path / "missing.toml")


TOML_VALUES = st.recursive(
    st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=6,
)
SECTIONS = sorted(SCHEMA) + ["name", "assumptions", "thruster_model", "hull"]


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(SECTIONS),
    st.text(max_size=6) | st.sampled_from(["m", "X_u", "l_x5"]),
    TOML_VALUES,
)
def test_any_change_to_a_vehicle_file_gives_a_vehicle_or_a_one_line_error(section, key, value):
    import tomllib

    data = tomllib.loads(default_vehicle().to_toml())
    if section in data and isinstance(data[section], dict) and key:
        data[section][key] = value
    else:
        data[section] = value
    try:
        v = vehicle_from_dict(data, source="x.toml")
    except ValidationError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("x.toml: "), str(exc)
        return
    assert all(isinstance(x, float) for x in v.parameters().values())


def test_replace_validates(vehicle):
    with pytest.raises(ValidationError, match="I_z - N_rdot"):
        vehicle.replace(I_z=0.5)
    import tomllib

    data = tomllib.loads(vehicle.to_toml())
    data["rigid_body"]["m"] = -2
    with pytest.raises(ValidationError, match=r"x: rigid_body\.m = -2"):
        vehicle_from_dict(data, source="x")
    del data["rigid_body"]["g"]
    with pytest.raises(
        ValidationError, match=r"x: rigid_body\.g = <missing>: expected a finite number > 0"
    ):
        vehicle_from_dict(data, source="x")
    assert default_vehicle().replace(m=12.0).effective["m - X_udot"] == pytest.approx(10.0)
