"""Thrusters by position and direction: eq. (9)'s T built as [d; r x d] for any count, the
allocation for 6 and 8 thrusters against independent references, bad geometry refused in
one line, ``vehicle init``."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
import reference_model as rm
from cli_helpers import one_line_error, run, run_json
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

import auvtune as at
from auvtune.allocation import allocation_matrix
from auvtune.dynamics import lever_arm_geometry, thruster_matrix
from auvtune.engine import allocate_limited
from auvtune.errors import ValidationError
from auvtune.thrusters import ThrusterModel, default_model
from auvtune.vehicle import PACKAGED, default_vehicle, packaged_vehicle, vehicle_from_dict

PAPER = default_vehicle()


def _data(veh=PAPER):
    return tomllib.loads(veh.to_toml())


def _geometry_vehicle(thrusters, base=PAPER, **extra):
    d = _data(base)
    d.pop("thrusters", None)
    d["thruster"] = thrusters
    d.update(extra)
    return vehicle_from_dict(d, source="v.toml")


# --------------------------------------------------------------- eq. (9) itself
def test_eq9_layout_in_the_geometry_form_gives_eq9_matrix_exactly():
    geo = _geometry_vehicle(lever_arm_geometry(PAPER))
    assert geo.n_thrusters == 5 and geo.thruster_names == ("f1", "f2", "f3", "f4", "f5")
    T9 = np.array(
        [
            [0, 0, 1, 1, 0],
            [0, 0, 0, 0, 0],
            [-1, -1, 0, 0, -1],
            [PAPER.l_y1, -PAPER.l_y2, 0, 0, 0],
            [-PAPER.l_x1, -PAPER.l_x2, 0, 0, PAPER.l_x5],
            [0, 0, -PAPER.l_y3, PAPER.l_y4, 0],
        ]
    )
    assert np.array_equal(thruster_matrix(geo), T9)  # every element, to the bit
    assert np.array_equal(thruster_matrix(PAPER), T9)
    # and so the allocation, the simulation's and the paper's pinv(T)
    assert np.array_equal(allocation_matrix(geo), allocation_matrix(PAPER))
    P = np.linalg.pinv(T9)
    P[np.abs(P) < 1e-12 * np.abs(P).max()] = 0.0
    assert np.array_equal(allocation_matrix(PAPER), P)


def test_geometry_form_round_trips_through_the_file(tmp_path):
    v = packaged_vehicle("bluerov2-heavy")
    p = tmp_path / "h.toml"
    v.save(p)
    w = at.load_vehicle(p)
    assert w.geometry == v.geometry and np.array_equal(thruster_matrix(w), thruster_matrix(v))
    assert "l_y1" not in w.parameters() and w.parameters()["m"] == v.m


# ------------------------------------------------------------ shipped vehicles
@pytest.mark.parametrize("name, n", [("bluerov2", 6), ("bluerov2-heavy", 8)])
def test_shipped_vehicles_columns_are_force_and_moment_about_the_cg(name, n):
    v = packaged_vehicle(name)
    T = thruster_matrix(v)
    assert T.shape == (6, n) and v.n_thrusters == n
    c = np.sqrt(0.5)
    # front right: r = (0.156, 0.111, 0.085), d = (c, -c, 0), by hand
    fr = [c, -c, 0, -0.085 * -c, 0.085 * c, 0.156 * -c - 0.111 * c]
    np.testing.assert_allclose(T[:, 0], fr, rtol=0, atol=1e-15)
    ref = rm.Plant(v).T  # numpy's cross product
    np.testing.assert_allclose(T, ref, rtol=0, atol=1e-15)
    # the demanded forces are met exactly by the allocation, and sway is held at zero
    Ta = allocation_matrix(v)
    for axis in (0, 2, 5):
        tau = np.zeros(6)
        tau[axis] = 1.0
        got = T @ (Ta @ tau)
        assert abs(got[axis] - 1.0) < 1e-12 and abs(got[1]) < 1e-12
        np.testing.assert_allclose(
            Ta @ tau, rm.Plant(v).thrusts(*(tau[[0, 2, 5]])), rtol=0, atol=1e-12
        )
    assert v.source in PACKAGED.values() and "[W]" not in v.description


def test_bluerov2_pitch_follows_surge_and_the_heavy_cancels_it():
    """The 6-thruster frame cannot balance its horizontal thrusters' pitch moment (their
    8.5 cm below the CG); the Heavy's four verticals can."""
    for name, pitch in (("bluerov2", 0.085), ("bluerov2-heavy", 0.0)):
        v = packaged_vehicle(name)
        tau = thruster_matrix(v) @ (allocation_matrix(v) @ np.array([1.0, 0, 0, 0, 0, 0]))
        assert abs(tau[0] - 1.0) < 1e-12 and abs(tau[4] - pitch) < 1e-12


def lp_reference(v, m, X, Z, N):
    """The thrusts within the limits by LPs (scipy): the lexicographic fractions of (X, Z, N)
    met (priority), or the largest factor of the whole demand (scale)."""
    P = rm.Plant(v)
    D = np.column_stack([P.thrusts(X=X), P.thrusts(Z=Z), P.thrusts(N=N)])
    lo, hi = m.limits_for(v.n_thrusters)
    A, b = np.concatenate([D, -D]), np.concatenate([hi, -lo])
    if m.allocation == "scale":
        s = D.sum(1, keepdims=True)
        r = linprog([-1.0], A_ub=np.concatenate([s, -s]), b_ub=b, bounds=[(0, 1)], method="highs")
        return s[:, 0] * r.x[0]
    fixed = [(0.0, 1.0)] * 3
    for k in [{"X": 0, "Z": 1, "N": 2}[a] for a in m.priority]:
        c = np.zeros(3)
        c[k] = -1.0
        r = linprog(c, A_ub=A, b_ub=b, bounds=fixed, method="highs")
        assert r.status == 0
        fixed[k] = (max(r.x[k] - 1e-10, 0.0), r.x[k])
    r = linprog(np.zeros(3), A_ub=A, b_ub=b, bounds=fixed, method="highs")
    return D @ r.x


@pytest.mark.parametrize(
    "name, alloc",
    [
        pytest.param("bluerov2", "priority", marks=pytest.mark.slow),
        pytest.param("bluerov2-heavy", "scale", marks=pytest.mark.slow),
        ("bluerov2-heavy", "priority"),
    ],
)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tau=st.lists(
        st.tuples(st.floats(-250, 250), st.floats(-250, 250), st.floats(-40, 40)),
        min_size=1,
        max_size=6,
    ),
    prio=st.permutations(["N", "Z", "X"]).map(tuple),
)
def test_limited_allocation_of_6_and_8_thrusters_against_linprog(name, alloc, tau, prio):
    """The Heavy's allocation of X uses the verticals too (they cancel the horizontals' pitch
    moment), so X, Z and N share thrusters: one priority group of three, ordered by the
    three-force lexicographic maximum (against scipy's sequential LPs), or the scale
    strategy."""
    v = packaged_vehicle(name)
    m = ThrusterModel(
        f_min=default_model().f_min, f_max=default_model().f_max, priority=prio, allocation=alloc
    )
    f, sat = allocate_limited(v, np.array(tau), m)
    lo, hi = m.limits_for(v.n_thrusters)
    assert f.shape == (len(tau), v.n_thrusters)
    assert np.all(f >= lo) and np.all(f <= hi)
    for i, (X, Z, N) in enumerate(tau):
        f0 = rm.Plant(v).thrusts(X=X, Z=Z, N=N)
        scale = max(1.0, np.abs(f0).max())
        if np.all(f0 >= lo) and np.all(f0 <= hi):
            assert np.abs(f[i] - f0).max() <= 1e-11 * scale and sat[i] == 0
        else:
            assert np.abs(f[i] - lp_reference(v, m, X, Z, N)).max() <= 1e-7 * scale
            assert sat[i] != 0


@pytest.mark.parametrize("sub", ["surge", "heading"])
def test_subsystems_on_8_real_thrusters_with_a_dead_band_keep_every_limit(sub):
    """Per-thruster dead band and lag (one state per thruster, 8 of them): each thrust stays
    in its limits and the force applied is T's row times them; without the lag, each thrust
    is zero or outside the dead band, and the band changes the run."""
    v = _geometry_vehicle([t.__dict__ for t in packaged_vehicle("bluerov2-heavy").geometry])
    ref = at.reference.schedule(sub)

    def run(lag, dead_band):
        lim = default_model()
        m = ThrusterModel(f_min=lim.f_min, f_max=lim.f_max, lag=lag, dead_band=dead_band)
        env = at.Environment(thrusters=m)
        if sub == "surge":
            d = at.design_pi(v, [2, 1], [9, 2])
            return m, at.simulate_surge(v, d, ref, environment=env, record=2)
        d = at.design_smc(v, "heading", [[0, -39, -40], [0, -20, -30]])
        return m, at.simulate_smc(v, d, ref, environment=env, record=2)

    n_state, axis = (1, 0) if sub == "surge" else (3, 5)
    m, res = run(0.1, 0.5)
    lo, hi = m.limits_for(8)
    row = thruster_matrix(v)[axis]

    def thrusts(res, i):
        rec = res.records[i, : int(res.steps_run[i])]
        assert rec.shape[1] == n_state + 10
        return rec, rec[:, n_state + 1], rec[:, n_state + 2 : n_state + 10]

    for i in range(2):
        rec, Fa, f = thrusts(res, i)
        assert np.all(f >= lo) and np.all(f <= hi)
        np.testing.assert_allclose(f @ row, Fa, rtol=1e-12, atol=1e-12)
        assert np.abs(f).max() > 1.0
        assert res.thrust_peak.shape == (2, 8)
        np.testing.assert_allclose(res.thrust_peak[i], np.abs(f).max(axis=0), rtol=1e-12)
    # the lag smooths a thrust through the band; without it the band shows as it is
    _, sharp = run(0.0, 0.5)
    _, no_band = run(0.0, 0.0)
    for i in range(2):
        _, _, f = thrusts(sharp, i)
        _, _, f0 = thrusts(no_band, i)
        assert np.all((f == 0) | (np.abs(f) >= 0.5))
        assert (f == 0).sum() > 100  # commands inside the band, given as zero
        assert np.any((np.abs(f0) > 0) & (np.abs(f0) < 0.5))  # which the run without it keeps


# ------------------------------------------------------------------ bad geometry
GOOD = [{"position": [0.1, 0.0, 0.0], "direction": [1.0, 0.0, 0.0]}]


@pytest.mark.parametrize(
    "thrusters, extra, words",
    [
        ([{"position": [0.1, 0, 0]}], {}, ["thruster[0].direction", "missing"]),
        (
            [{"position": [0.1, 0, 0], "direction": [0, 0, 0]}],
            {},
            ["thruster[0].direction", "non-zero direction"],
        ),
        (
            [{"position": [0.1, 0], "direction": [1, 0, 0]}],
            {},
            ["thruster[0].position", "3"],
        ),
        (
            [{"position": [1e3, 0, 0], "direction": [1, 0, 0]}],
            {},
            ["thruster[0].position", "in [-100, 100] (m)"],
        ),
        (
            [{"name": "a", "position": [0, 0, 0], "direction": [1, 0, 0]}] * 2,
            {},
            ["thruster[1].name", "'a'", "no other thruster"],
        ),
        (
            [{"name": "psi", "position": [0, 0, 0], "direction": [1, 0, 0]}],
            {},
            ["thruster[0].name", "'psi'", "not a state"],
        ),
        (
            [{"position": [0, 0, 0], "direction": [1, 0, 0], "power": 3}],
            {},
            ["thruster[0].power"],
        ),
        (GOOD * 13, {}, ["thruster", "13 tables", "1 to 12"]),
        (GOOD, {}, ["thruster", "no thruster produces Z, N", "independently"]),
        (
            [
                {"position": [0, 0, 0], "direction": [1, 0, 0]},
                {"position": [0, 0, 0], "direction": [0, 0, 1]},
                {"position": [0, 0, 0], "direction": [1, 0, 1]},
            ],
            {},
            ["no thruster produces N"],
        ),
        ("none", {}, ["thruster = 'none'", "[[thruster]] tables"]),
        (
            [t.__dict__ for t in packaged_vehicle("bluerov2").geometry],
            {"thruster_model": {"max_forward": [40.0] * 5}},
            ["thruster_model.max_forward", "5 values", "or 6"],
        ),
    ],
)
def test_bad_geometry_is_one_line_naming_the_field(thrusters, extra, words):
    with pytest.raises(ValidationError) as ei:
        _geometry_vehicle(thrusters, **extra)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("v.toml: ")
    for w in words:
        assert w in msg, (w, msg)


def test_the_heavy_has_one_priority_group_of_three_and_a_saturating_demand_keeps_the_first():
    """X, Z and N share the Heavy's thrusters: one group, in the model's priority order; a
    demand beyond the limits meets the first force in full where the others can give way."""
    v = packaged_vehicle("bluerov2-heavy")
    m = default_model()
    g = m.groups(allocation_matrix(v))
    assert g.tolist() == [[5, 2, 0]]  # N, Z, X: the default priority
    f, sat = allocate_limited(v, np.array([[400.0, 10.0, 5.0]]), m)
    tau = thruster_matrix(v) @ f[0]
    assert tau[5] == pytest.approx(5.0, abs=1e-9) and tau[2] == pytest.approx(10.0, abs=1e-9)
    assert 0 < tau[0] < 400.0 and sat[0] == 1  # surge short, flagged


def test_both_forms_of_the_thrusters_are_refused():
    d = _data()
    d["thruster"] = GOOD
    with pytest.raises(ValidationError, match=r"thrusters = .*one form of the thrusters"):
        vehicle_from_dict(d, source="v.toml")


def test_a_bad_geometry_file_is_exit_2_one_line_from_the_cli(tmp_path, capsys):
    d = _data()
    d.pop("thrusters")
    p = tmp_path / "v.toml"
    p.write_text(
        at.vehicle.Vehicle.to_toml(PAPER).split("\n[thrusters]")[0]
        + '\n[[thruster]]\nposition = [0, 0, 0]\ndirection = "up"\n'
    )
    code, _, err = run(["vehicle", "show", p], capsys)
    one_line_error(code, err, "thruster[0].direction", "'up'", preflight=False)
    code, _, err = run(["simulate", "surge", "--params", "2,9", "--vehicle", p], capsys)
    one_line_error(code, err, "thruster[0].direction", preflight=False)


# ------------------------------------------------------------------ vehicle init
@pytest.mark.parametrize("name", list(PACKAGED))
def test_vehicle_init_writes_an_annotated_file_that_loads_as_the_packaged_one(
    name, tmp_path, capsys
):
    out = tmp_path / f"{name}.toml"
    code, text, err = run(["vehicle", "init", "--from", name, "--out", out], capsys)
    assert code == 0, err
    body = out.read_text()
    assert body.startswith("# Written by 'auvtune vehicle init") and "ASSUMPTION" in body
    v, ref = at.load_vehicle(out), packaged_vehicle(name)
    assert v.parameters() == ref.parameters() and v.geometry == ref.geometry
    assert np.array_equal(thruster_matrix(v), thruster_matrix(ref))
    shown = run_json(["vehicle", "show", out, "--json"], capsys)
    assert len(shown["thrusters"]) == ref.n_thrusters
    assert np.array(shown["allocation_matrix"]).shape == (ref.n_thrusters, 6)
    # an existing file is not overwritten without --force
    code, _, err = run(["vehicle", "init", "--from", name, "--out", out], capsys)
    one_line_error(code, err, "--out", "does not exist yet", preflight=False)
    code, _, err = run(["vehicle", "init", "--from", name, "--out", out, "--force"], capsys)
    assert code == 0, err


def test_vehicle_init_refuses_an_unknown_source_and_a_missing_folder(tmp_path, capsys):
    code, _, err = run(["vehicle", "init", "--from", "nautilus", "--out", tmp_path / "a"], capsys)
    assert code == 2 and "nautilus" in err and "Traceback" not in err
    code, _, err = run(["vehicle", "init", "--out", tmp_path / "no" / "a.toml"], capsys)
    one_line_error(code, err, "--out", "does not exist", preflight=False)


def test_a_packaged_name_works_as_vehicle_option(capsys):
    out = run_json(
        ["simulate", "surge", "--params", "2,9", "--vehicle", "bluerov2", "--json"], capsys
    )
    assert out["vehicle"] == "bluerov2" and len(out["peak_thrust"]) == 6


@pytest.mark.parametrize("name", ["bluerov2", "bluerov2-heavy"])
def test_the_6_and_8_thruster_vehicles_tune(name, tmp_path, capsys):
    """Sway and pitch are out of N's and Z's reach on both (Y_r = N_v = Z_q = M_w = 0): the
    sliding-mode designs place two eigenvalues each and tune finds a valid optimum."""
    db = tmp_path / "t.db"
    for sub, names in (("heading", ["h_h1", "h_h2"]), ("diving", ["h_d1", "h_d2"])):
        out = run_json(["tune", sub, "--vehicle", name, "--db", db, "--json"], capsys)
        assert list(out["best"]["params"]) == names and out["ok"] == out["candidates"] > 0
        assert np.isfinite(out["best"]["error"])


@pytest.mark.slow  # a reproduction run; the 8-thruster one, whose allocation is the furthest
def test_the_8_thruster_vehicle_reproduces(tmp_path, capsys):
    """The reproduction runs on a vehicle whose designs place two eigenvalues, with its own
    optimum where the paper's count differs."""
    name = "bluerov2-heavy"
    code, _, err = run(
        ["reproduce", "--quick", "--vehicle", name, "--out", tmp_path / "r"], capsys
    )
    assert code == 0, err
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    assert res["config"]["vehicle"] == name
    assert len(res["table3_params"]["heading"]) == len(res["table3_params"]["diving"]) == 2
    assert "heading: this vehicle's design places 2 eigenvalues" in res["table3_params_note"]
    assert res["paper_optima"]["heading"]["design"].startswith("this vehicle's heading design")
    for kind in ("raw", "smoothed"):  # a heading cell on the combined vehicle
        assert 0 < res["table3"]["heading"][kind]["step"] <= 100
    rows = res["robust"]["subsystems"]["heading"]["rows"]
    assert "paper" not in rows and "robust_mean" in rows
    html = (tmp_path / "r" / "report.html").read_text()
    assert "Traceback" not in html and "nan %" not in html


def test_reproduce_refuses_an_unstable_unreachable_mode_in_one_line(tmp_path, capsys):
    """Pitch out of Z's reach and statically unstable (centre of buoyancy below gravity's)."""
    p = tmp_path / "flipped.toml"
    assert run(["vehicle", "init", "--from", "bluerov2", "--out", p], capsys)[0] == 0
    v = packaged_vehicle("bluerov2")
    p.write_text(p.read_text().replace(f"z_b = {v.z_b!r}", f"z_b = {-v.z_b!r}", 1))
    assert at.load_vehicle(p).z_b == -v.z_b
    code, _, err = run(["reproduce", "--vehicle", p, "--out", tmp_path / "r"], capsys)
    one_line_error(code, err, "--vehicle", "modes its input cannot reach are stable")


def test_the_paper_count_of_eigenvalues_on_a_decoupled_vehicle_is_one_line(capsys):
    code, _, err = run(
        ["simulate", "heading", "--params", "0,-39,-40", "--vehicle", "bluerov2"], capsys
    )
    one_line_error(code, err, "--params", "2 numbers (h_h1, h_h2)", "reaches only r, psi")
    code, _, err = run(
        ["simulate", "diving", "--params", "0,-1,-2,-3", "--vehicle", "bluerov2"], capsys
    )
    one_line_error(code, err, "--params", "2 numbers (h_d1, h_d2)", "reaches only w, z_n")
    out = run_json(
        ["simulate", "diving", "--params", "0,-2", "--vehicle", "bluerov2", "--json"], capsys
    )
    assert out["status"] == "ok"
