"""`auvtune experiment` and `auvtune identify` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvtune import sysid
from auvtune.allocation import allocation_matrix
from auvtune.cli import main
from auvtune.errors import ValidationError
from auvtune.thrusters import t200_16v
from auvtune.vehicle import load_vehicle


def _run(args, capsys):
    try:
        main(args)
    except SystemExit as exc:
        assert exc.code in (0, None), capsys.readouterr().err
    return capsys.readouterr()


@pytest.mark.slow
def test_experiment_then_identify_json_and_vehicle_file(tmp_path, capsys):
    log = tmp_path / "heave.csv"
    out = _run(
        [
            "experiment",
            "--model",
            "heave",
            "--duration",
            "60",
            "--seed",
            "3",
            "--out",
            str(log),
            "--json",
        ],
        capsys,
    )
    info = json.loads(out.out)
    assert info["samples"] == 3001 and info["noise_std"] == {"w": 0.01, "z_n": 0.01}
    assert log.read_text().startswith("# auvtune experiment: model heave")
    veh = tmp_path / "heave_vehicle.toml"
    out = _run(
        [
            "identify",
            str(log),
            "--model",
            "heave",
            "--initial",
            "Z_w=-1,Z_wdot=1",
            "--out",
            str(veh),
            "--json",
        ],
        capsys,
    )
    res = json.loads(out.out)
    for key in ("estimates", "std_errors", "fit"):
        assert set(res[key]) >= {"sim", "pem"}
    assert set(res["fit"]["sim"]) == {"w", "z_n"} and res["fit"]["sim"]["z_n"] > 95
    for p, true in (("Z_w", -3.0), ("Z_wdot", 3.5)):
        assert abs(res["estimates"]["sim"][p] - true) < 4 * res["std_errors"]["sim"][p]
    assert res["fit"]["initial"]["w"] < res["fit"]["sim"]["w"]  # from Table 1's initial guesses
    v = load_vehicle(veh)
    assert v.Z_w == pytest.approx(res["estimates"]["sim"]["Z_w"])
    assert v.provenance["method"] == "sim" and v.provenance["logs"] == [str(log)]
    assert v.provenance["model"] == "heave" and "w" in v.provenance["fit_percent"]
    assert v.M_w == pytest.approx(
        0.0001
    )  # the heave row's M_w = 0 is a model assumption, not an estimate


def test_identify_table_output(tmp_path, capsys):
    log = tmp_path / "surge.csv"
    _run(
        [
            "experiment",
            "--model",
            "surge",
            "--duration",
            "30",
            "--excitation",
            "steps",
            "--out",
            str(log),
        ],
        capsys,
    )
    out = _run(["identify", str(log), "--model", "surge", "--method", "sim"], capsys).out
    assert (
        "Table 1 row: Surge" in out
        and "nlgreyest" in out
        and "X_udot" in out
        and "m - X_udot" in out
    )


def test_identify_ros_topic_dumps_with_pwm(tmp_path, capsys, vehicle):
    """One experiment as two topic files: IMU and thruster PWM, nanosecond stamps, --map."""
    exp = sysid.experiment("yaw", duration=60, rate=50, noise="realistic", seed=9, pwm=True)
    curve = t200_16v()
    pwm = np.rint(curve.pwm(exp.tau @ allocation_matrix(vehicle).T)).astype(int)
    stamps = 1_700_000_000_000_000_000 + np.round(exp.t * 1e9).astype(np.int64) + 5_000_000
    d = tmp_path / "pool_run"
    d.mkdir()
    with open(d / "imu.csv", "w") as fh:
        fh.write("%time,field.header.frame_id,field.angular_velocity.z,field.yaw\n")
        for s, r, p in zip(stamps, exp.outputs["r"], exp.outputs["psi"]):
            fh.write(
                f"{s},imu_link,{float(r)!r},{float(np.angle(np.exp(1j * p)))!r}\n"
            )  # heading wrapped as an AHRS gives it
    with open(d / "rc_out.csv", "w") as fh:
        fh.write("%time," + ",".join(f"field.channels{i}" for i in range(5)) + "\n")
        for s, row in zip(stamps, pwm):
            fh.write(f"{s}," + ",".join(str(x) for x in row) + "\n")
    maps = ["imu:field.angular_velocity.z=r", "imu:field.yaw=psi"] + [
        f"rc_out:field.channels{i}=pwm{i + 1}" for i in range(5)
    ]
    args = ["identify", str(d), "--model", "yaw", "--json"] + [
        a for m in maps for a in ("--map", m)
    ]
    res = json.loads(_run(args, capsys).out)
    for p, true in (("N_r", 1.3), ("N_rdot", 0.5)):
        assert abs(res["estimates"]["sim"][p] - true) < 4 * res["std_errors"]["sim"][p]
    assert res["fit"]["sim"]["psi"] > 90


@pytest.mark.slow
def test_identify_both_methods_table_columns_line_up(tmp_path, capsys, monkeypatch):
    """With two methods and coloured intervals, each combination's estimate sits under its
    own method's column, and the coloured-interval columns hold "-" for it."""

    from auvtune import cli

    log = tmp_path / "dive.csv"
    _run(
        ["experiment", "--model", "diving", "--excitation", "prbs", "--duration", "60"]
        + ["--noise", "0.01", "--seed", "2", "--out", str(log)],
        capsys,
    )
    # the one console every command prints on, made wide and read back
    monkeypatch.setattr(cli.console, "width", 600)
    with cli.console.capture() as shown:
        _run(["identify", str(log), "--model", "diving", "--method", "both"], capsys)
    lines = shown.get().splitlines()
    header = next(ln for ln in lines if "coloured residuals" in ln)
    heads = [c.strip() for c in header.split("┃")[1:-1]]
    data = json.loads(
        _run(["identify", str(log), "--model", "diving", "--method", "both", "--json"], capsys).out
    )
    assert data["combinations"]["pem"], "no combination to check"
    for name, c in data["combinations"]["pem"].items():
        row = next(ln for ln in lines if ln.startswith(f"│ {name} "))
        cells = dict(zip(heads, (c.strip() for c in row.split("│")[1:-1])))
        assert len(cells) == len(heads) == 6
        assert cells["pem estimate +- std error [95 %] (white noise)"].startswith(
            f"{c['estimate']:.5g} +- "
        )
        sim = data["combinations"]["sim"][name]["estimate"]
        assert cells["sim estimate +- std error [95 %] (white noise)"].startswith(f"{sim:.5g}")
        assert cells["sim [95 %] coloured residuals"] == "-"
        assert cells["pem [95 %] coloured residuals"] == "-"


def test_validate_uses_the_delay_the_identification_found(tmp_path, capsys):
    """A vehicle identified with an input delay records it; validate applies it unless
    told otherwise, and says so on stderr."""
    log, veh = tmp_path / "s.csv", tmp_path / "v.toml"
    _run(
        ["experiment", "--model", "surge", "--duration", "60", "--seed", "1"]
        + ["--out", str(log)],
        capsys,
    )
    _run(["identify", str(log), "--model", "surge", "--delay", "0.2", "--out", str(veh)], capsys)
    assert load_vehicle(veh).provenance["input_delay_s"] == 0.2

    def fit(*extra):
        got = _run(
            ["validate", str(log), "--model", "surge", "--vehicle", str(veh), "--json", *extra],
            capsys,
        )
        return json.loads(got.out)["fit"], got.err

    (default, note), (given, _), (none, _) = fit(), fit("--delay", "0.2"), fit("--delay", "0")
    assert "input delay 0.2 s" in note
    assert default == given and default != none


def test_identify_writes_no_vehicle_from_logs_whose_inputs_are_all_zero(tmp_path, capsys):
    # the yaw rate is sensor noise: N_r and N_rdot keep values near their start, which
    # the Jacobian cannot call drifted, but nothing in the log determines them
    log, veh = tmp_path / "yaw.csv", tmp_path / "yaw.toml"
    _run(
        ["experiment", "--model", "yaw", "--duration", "30", "--amplitude", "N=0"]
        + ["--out", str(log)],
        capsys,
    )
    args = ["identify", str(log), "--model", "yaw", "--method", "sim", "--out", str(veh)]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--json"])
    out = capsys.readouterr()
    res = json.loads(out.out)
    assert exc.value.code == 2 and not veh.exists() and res["vehicle_file"] is None
    assert res["unexcited"] == ["N"] and res["drifted"]["sim"] == []
    assert res["not_written"].startswith("input N is zero in every log")
    err = out.err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in out.err
    assert err[0].startswith(f"error: --out = {str(veh)!r}: expected estimates the logs")
    assert "input N is zero in every log" in err[0]


def test_a_fit_worse_than_a_constant_is_no_vehicle_to_write():
    res = {
        "methods": ["sim"],
        "inputs": ["N"],
        "unexcited": [],
        "fit": {"initial": {"r": 40.0, "psi": 60.0}, "sim": {"r": -3.0, "psi": 0.0}},
        "drifted": {"sim": []},
    }
    reason = sysid.estimators.not_determined(res)
    assert "no output better than a constant" in reason and "r -3.0, psi 0.0" in reason
    res["fit"]["sim"]["psi"] = float("nan")  # a constant output: no better than its mean
    assert "no output better than a constant" in sysid.estimators.not_determined(res)
    res["fit"]["sim"]["psi"] = 0.5  # one output explained is a model to look at
    assert sysid.estimators.not_determined(res) is None
    res["drifted"]["sim"] = ["N_r"]
    assert sysid.estimators.not_determined(res).startswith("N_r is not determined by")
    res["unexcited"] = ["N"]
    assert "input N is zero in every log" in sysid.estimators.not_determined(res)
    res["inputs"], res["unexcited"] = ["Z", "M"], ["M"]  # one of two: the others judge
    assert sysid.estimators.not_determined(res).startswith("N_r is not")
    with pytest.raises(ValidationError, match="^method = 'pem'"):
        sysid.estimators.not_determined(res, "pem")


@pytest.mark.slow
def test_identify_does_not_write_estimates_the_logs_leave_arbitrary(tmp_path, capsys):
    # no pitching moment: the pitch terms fit sensor noise, and this seed's end the
    # effective pitch inertia 27 times its start
    log, veh = tmp_path / "diving.csv", tmp_path / "diving.toml"
    _run(
        ["experiment", "--model", "diving", "--duration", "60", "--seed", "5"]
        + ["--amplitude", "M=0", "--out", str(log)],
        capsys,
    )
    args = ["identify", str(log), "--model", "diving", "--method", "sim", "--out", str(veh)]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--json"])
    out = capsys.readouterr()
    res = json.loads(out.out)  # the result is still printed, without the file
    assert exc.value.code == 2 and not veh.exists() and res["vehicle_file"] is None
    drifted = res["drifted"]["sim"]
    assert "M_qdot" in drifted and not {"Z_w", "Z_wdot"} & set(drifted)
    assert abs(res["estimates"]["sim"]["M_qdot"] - 0.35) > 10 * 0.35
    err = out.err.strip().splitlines()[-1]
    assert err.startswith(f"error: --out = {str(veh)!r}: expected estimates the logs determine")
    assert f"{', '.join(drifted)} are not determined" in err and "Traceback" not in out.err
    with pytest.raises(SystemExit) as exc:
        main(args)
    out = capsys.readouterr()
    assert exc.value.code == 2 and not veh.exists()
    assert "are not determined by the logs" in out.out  # the table and its warnings first
    # freeing only what the logs determine writes the file
    _run([*args, "--free", "Z_w,Z_wdot"], capsys)
    assert load_vehicle(veh).Z_w == pytest.approx(-3.0, rel=0.05)
