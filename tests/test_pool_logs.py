"""The field path on real pool logs of a 6-thruster BlueROV2-style vehicle (the project's
shared data, beside the repository; skipped where it is absent, as in a user's clone):
yaw identified on two logs, checked on a third it never saw."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import run_json

import auvtune as at

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT.parent / "shared" / "data" / "logs" / "bluerov-pool"
VEHICLE = ROOT / "examples" / "pool-bluerov2.toml"
ARGS = [
    *("--map", "t_epoch=time", "--map", "yaw_deg=psi*0.017453292519943295"),
    *("--map", "depth_m=z_n", "--map", "surge_cmd=cmd_surge", "--map", "strafe_cmd=cmd_strafe"),
    *("--map", "heave_cmd=cmd_heave", "--map", "yaw_cmd=cmd_yaw"),
    *("--map", "throttle_pct=gain*0.01", "--where", "mode!=idle", "--where", "depth_m>0.2"),
]

pytestmark = pytest.mark.skipif(not LOGS.is_dir(), reason="the shared pool logs are not here")


def log(stamp):
    return LOGS / f"telemetry_log_20260731_{stamp}.csv"


def test_yaw_from_real_pool_logs_predicts_a_held_out_log(tmp_path, capsys):
    out = tmp_path / "yaw.toml"
    res = run_json(
        [
            "identify",
            log("100058"),
            log("105630"),
            "--model",
            "yaw",
            "--free",
            "N_r,N_rdot,N_0",
            "--method",
            "sim",
            "--vehicle",
            VEHICLE,
            "--out",
            out,
            "--json",
            *ARGS,
        ],
        capsys,
    )
    v = at.load_vehicle(out)
    assert v.effective["I_z - N_rdot"] > 0 and v.N_r < 0  # a physical, stable yaw axis
    assert res["fit"]["sim"]["psi"] > 80.0
    val = run_json(
        ["validate", log("112950"), "--model", "yaw", "--vehicle", out, "--json", *ARGS], capsys
    )
    assert val["fit"]["psi"] > 50.0 and val["files"]["telemetry_log_20260731_112950.csv"]
