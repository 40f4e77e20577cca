"""Default physical bounds of identification: effective masses positive, damping <= 0,
applied per axis where the start is physical (Fossen's signs), never on the paper's yaw
and pitch (negative effective inertias, positive damping: the same physics in other signs)."""

from __future__ import annotations

import math

import pytest
from cli_helpers import run_json

from auvtune import sysid
from auvtune.sysid.estimators import MIN_EFFECTIVE, physical_bounds
from auvtune.vehicle import default_vehicle, packaged_vehicle


def _values(v):
    names = ("m", "I_x", "I_y", "I_z", "X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot")
    names += ("N_rdot", "X_u", "X_uu", "Y_v", "Y_vv", "Z_w", "Z_ww", "K_p", "K_pp")
    return {n: getattr(v, n) for n in names + ("M_q", "M_qq", "N_r", "N_rr")}


def test_bounds_per_axis_where_the_start_is_physical():
    v = packaged_vehicle("bluerov2")
    b, notes = physical_bounds(_values(v), ["Z_w", "Z_wdot", "Z_0", "N_r"])
    assert b == {
        "Z_wdot": (-math.inf, (1 - MIN_EFFECTIVE) * v.m),
        "Z_w": (-math.inf, 0.0),
        "N_r": (-math.inf, 0.0),
    }
    assert len(notes) == 2 and notes[0].startswith("physical bounds on heave")
    # the paper's yaw: I_z - N_rdot < 0 and N_r > 0, left alone, and said so
    b, notes = physical_bounds(_values(default_vehicle()), ["N_r", "N_rdot"])
    assert b == {} and "no physical bounds on yaw" in notes[0] and "-0.485" in notes[0]
    # the user's own bound wins
    b, _ = physical_bounds(_values(v), ["Z_w", "Z_wdot"], given={"Z_w": (-1, 1)})
    assert "Z_w" not in b and "Z_wdot" in b


@pytest.fixture(scope="module")
def pumped():
    """Heave logs of a vehicle whose damping does negative work (Z_w = +0.8): what a
    data set with a feedback loop or a missing term can make an estimate look like."""
    true = packaged_vehicle("bluerov2").replace(Z_w=0.8, Z_ww=0.0)
    return [sysid.experiment("heave", true, duration=40, rate=20, seed=s) for s in (1, 2)]


@pytest.mark.slow
def test_a_bound_that_binds_is_said_and_no_physical_lifts_it(pumped):
    start = packaged_vehicle("bluerov2").replace(Z_ww=0.0)
    kw = dict(vehicle=start, method="sim", free=["Z_w", "Z_wdot"])
    bounded = sysid.identify(pumped, "heave", **kw)
    z = bounded["estimates"]["sim"]["Z_w"]
    assert z == pytest.approx(0.0, abs=1e-9)
    assert any("Z_w" in w and "at its bound" in w for w in bounded["warnings"]["sim"])
    assert bounded["bounds"][0].startswith("physical bounds on heave")
    free = sysid.identify(pumped, "heave", physical=False, **kw)
    assert free["estimates"]["sim"]["Z_w"] == pytest.approx(0.8, rel=0.05)
    assert free["bounds"] == []


def test_identify_cli_prints_the_bounds_and_takes_no_physical(pumped, tmp_path, capsys):
    logs = []
    for i, e in enumerate(pumped):
        p = tmp_path / f"heave{i}.csv"
        sysid.write_log(p, e)
        logs.append(p)
    veh = tmp_path / "v.toml"
    packaged_vehicle("bluerov2").replace(Z_ww=0.0).save(veh)
    args = ["identify", *logs, "--model", "heave", "--method", "sim", "--vehicle", veh]
    args += ["--free", "Z_w,Z_wdot", "--json"]
    out = run_json(args, capsys)
    assert out["bounds"][0].startswith("physical bounds on heave")
    assert out["estimates"]["sim"]["Z_w"] == pytest.approx(0.0, abs=1e-9)
    out = run_json(args + ["--no-physical"], capsys)
    assert out["bounds"] == [] and out["estimates"]["sim"]["Z_w"] > 0.5
