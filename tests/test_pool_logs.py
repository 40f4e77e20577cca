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
    # these closed-loop logs make it large, and identify says so
    big = v.effective["I_z - N_rdot"] > 10 * v.I_z
    assert big == any(
        "I_z - N_rdot = " in w and "times the rigid body's I_z" in w
        for w in res["warnings"]["sim"]
    )
    assert res["fit"]["sim"]["psi"] > 80.0
    val = run_json(
        ["validate", log("112950"), "--model", "yaw", "--vehicle", out, "--json", *ARGS], capsys
    )
    assert val["fit"]["psi"] > 50.0 and val["files"]["telemetry_log_20260731_112950.csv"]


@pytest.mark.slow
def test_two_halves_of_the_pool_logs_agree_only_within_the_across_experiment_intervals(capsys):
    """Yaw fitted on two disjoint sets of four logs. The two-sample check z = (a - b) /
    sqrt(se_a^2 + se_b^2) fails with the white-noise errors by tens of standard errors, is at
    the edge with the coloured-residual ones (closed-loop holds: the structure, not the noise,
    differs between the sets), and holds with the errors across experiments (each log's
    segments left out in turn), the only ones that see that spread."""

    def fit(stamps):
        argv = ["identify", *(log(s) for s in stamps), "--model", "yaw", "--method", "sim"]
        argv += ["--free", "N_r,N_rdot,N_0", "--vehicle", VEHICLE, "--across", "--json"]
        return run_json([*argv, *ARGS], capsys)

    a = fit(("094244", "095000", "095620", "100058"))
    b = fit(("105630", "112541", "112950", "114323"))

    def se(r, kind):
        if kind == "across":
            return r["across"]["sim"]["std_errors"]
        return r["std_errors" if kind == "white" else "coloured_std_errors"]["sim"]

    z = {
        kind: {
            p: abs(a["estimates"]["sim"][p] - b["estimates"]["sim"][p])
            / (se(a, kind)[p] ** 2 + se(b, kind)[p] ** 2) ** 0.5
            for p in a["free"]
        }
        for kind in ("white", "coloured", "across")
    }
    assert max(z["white"].values()) > 10.0, z
    assert all(x < 1.96 for x in z["across"].values()), z
    assert all(z["across"][p] < z["coloured"][p] < z["white"][p] for p in a["free"]), z
