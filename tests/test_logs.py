"""Logs: CSV and ROS topic dumps joined on time; bad logs named by file, column and row."""

from __future__ import annotations

import re

import numpy as np
import pytest

from auvtune.allocation import allocation_matrix
from auvtune.cli import main
from auvtune.dynamics import thruster_matrix
from auvtune.errors import LogError, ValidationError
from auvtune.sysid import (
    Experiment,
    experiment,
    load_experiment,
    load_experiments,
    parse_map,
    write_log,
)
from auvtune.thrusters import t200_16v

EPOCH_NS = 1_700_000_000_123_456_789  # ns since 1970: more digits than a double holds


def _ros_dump(path, times_ns, columns: dict):
    """A file as `rostopic echo -p` writes it: %time in ns, header fields, field.* data."""
    names = ["%time", "field.header.seq", "field.header.stamp", "field.header.frame_id"] + list(
        columns
    )
    with open(path, "w") as fh:
        fh.write(",".join(names) + "\n")
        for i, t in enumerate(times_ns):
            vals = [str(t), str(i), str(t), "base_link"] + [
                repr(float(columns[c][i])) for c in columns
            ]
            fh.write(",".join(vals) + "\n")


def _irregular(rate, duration, jitter, rng, start=0.0):
    n = int(duration * rate)
    t = start + np.arange(n) / rate + rng.uniform(-jitter, jitter, n)
    return np.sort(t)


def _pwm_at(t):
    """Thruster commands: a new PWM pair every second."""
    k = np.floor(t).astype(int)
    return 1500 + 150 * np.sin(1.3 * k), 1500 - 120 * np.cos(0.7 * k)


def _r(t):
    return 0.3 * np.sin(0.5 * t)


def _psi(t):
    return 0.6 * (1 - np.cos(0.5 * t))  # the integral of r


def _zn(t):
    return 1.0 + 0.2 * np.sin(0.2 * t)


def _topics(tmp_path, rng, gap=None):
    d = tmp_path / "run1"
    d.mkdir()
    ti = _irregular(100, 30, 0.001, rng, start=0.013)
    _ros_dump(
        d / "imu.csv",
        (EPOCH_NS + np.round(ti * 1e9)).astype(np.int64).tolist(),
        {"field.angular_velocity.z": _r(ti), "field.yaw_deg": np.degrees(_psi(ti))},
    )
    tt = _irregular(50, 30, 0.002, rng, start=0.004)
    p3, p4 = _pwm_at(tt)
    _ros_dump(
        d / "thrusters.csv",
        (EPOCH_NS + np.round(tt * 1e9)).astype(np.int64).tolist(),
        {"field.channels2": p3, "field.channels3": p4},
    )
    td = _irregular(20, 30, 0.003, rng, start=0.031)
    if gap is not None:
        td = td[(td < gap[0]) | (td > gap[1])]
    _ros_dump(
        d / "depth.csv",
        (EPOCH_NS + np.round(td * 1e9)).astype(np.int64).tolist(),
        {"field.data": _zn(td)},
    )
    starts = [ti[0], tt[0], td[0]]
    return d, max(starts), (ti, tt, td)


MAPS = [
    "imu:field.angular_velocity.z=r",
    "imu:field.yaw_deg=psi*0.017453292519943295",
    "thrusters:field.channels2=pwm3",
    "thrusters:field.channels3=pwm4",
    "depth:field.data=z_n",
]


def test_ros_topics_join_on_a_common_grid(tmp_path, vehicle):
    rng = np.random.default_rng(0)
    d, t_start, (ti, tt, td) = _topics(tmp_path, rng)
    exps = load_experiment(d, MAPS, outputs=["r", "psi"])
    assert len(exps) == 1
    e = exps[0]
    # grid: the slowest output stream's median interval (20 Hz depth)
    assert e.dt == pytest.approx(0.05, abs=1e-6)
    tabs = t_start + e.t
    # outputs interpolated linearly: error below |y''| h^2 / 8 for the stream's own spacing
    h = np.max(np.diff(ti))
    np.testing.assert_allclose(e.outputs["r"], _r(tabs), atol=0.3 * 0.25 * h**2 / 8 + 1e-9)
    np.testing.assert_allclose(e.outputs["psi"], _psi(tabs), atol=0.6 * 0.25 * h**2 / 8 + 1e-9)
    hd = np.max(np.diff(td))
    np.testing.assert_allclose(e.outputs["z_n"], _zn(tabs), atol=0.2 * 0.04 * hd**2 / 8 + 1e-9)
    # inputs held: the command of the last thruster message at or before each grid time
    p3, p4 = _pwm_at(tt)
    c = t200_16v()
    for k in range(0, e.samples, 37):
        j = max(i for i in range(len(tt)) if tt[i] <= tabs[k] + 1e-9)
        f3, f4 = float(c.thrust(p3[j])), float(c.thrust(p4[j]))
        assert e.tau[k, 0] == pytest.approx(f3 + f4, abs=1e-9)  # X = f3 + f4 (eq. 9)
        assert e.tau[k, 5] == pytest.approx(-vehicle.l_y3 * f3 + vehicle.l_y4 * f4, abs=1e-9)  # N
    assert np.all(e.tau[:, [1, 2, 3, 4]] == 0)
    assert any("f1, f2, f5" in n for n in e.notes)


def test_gap_splits_the_log_into_segments(tmp_path):
    rng = np.random.default_rng(1)
    d, t_start, _ = _topics(tmp_path, rng, gap=(12.0, 15.0))
    exps = load_experiment(d, MAPS)
    assert len(exps) == 2
    a, b = exps
    assert t_start + a.t[-1] < 12.0 and t_start + a.t[-1] > 11.5
    assert "segment 1 of 2" in a.source and "segment 2 of 2" in b.source
    assert b.samples > 100
    # a segment too short to use is dropped and said so
    exps = load_experiment(d, MAPS, min_samples=250)
    assert len(exps) == 1 and any("dropped" in n for n in exps[0].notes)


def test_nanosecond_stamps_keep_their_precision(tmp_path):
    f = tmp_path / "a.csv"
    n = 50
    stamps = [EPOCH_NS + k * 20_000_000 for k in range(n)]  # exactly 50 Hz
    with open(f, "w") as fh:
        fh.write("%time,X,u\n")
        for k, s in enumerate(stamps):
            fh.write(f"{s},{k % 3},{0.1 * k}\n")
    e = load_experiment(f)[0]
    np.testing.assert_array_equal(e.t, np.arange(n) * 0.02)
    np.testing.assert_allclose(e.outputs["u"], 0.1 * np.arange(n), atol=1e-12)
    np.testing.assert_array_equal(e.tau[:, 0], np.arange(n) % 3)


def test_wrapped_heading_is_unwrapped(tmp_path):
    t = np.arange(60) * 0.1
    psi = 3.0 + 0.01 * np.arange(60)  # crosses pi
    wrapped = np.angle(np.exp(1j * psi))
    f = tmp_path / "a.csv"
    f.write_text(
        "time,N,psi\n" + "".join(f"{float(a)!r},0.1,{float(b)!r}\n" for a, b in zip(t, wrapped))
    )
    e = load_experiment(f)[0]
    np.testing.assert_allclose(e.outputs["psi"], psi, atol=1e-12)


@pytest.mark.parametrize("kind", ["forces", "thrusts", "pwm"])
def test_write_and_read_back(tmp_path, kind, vehicle):
    rng = np.random.default_rng(2)
    n = 40
    tau = np.zeros((n, 6))
    tau[:, 2] = rng.uniform(-5, 5, n)
    tau[:, 4] = rng.uniform(-0.3, 0.3, n)
    if kind == "pwm":  # forces a whole-microsecond command can make
        c = t200_16v()
        tau = (
            c.thrust(np.rint(c.pwm(tau @ allocation_matrix(vehicle).T)))
            @ thruster_matrix(vehicle).T
        )
    e = Experiment(
        t=np.arange(n) * 0.02,
        tau=tau,
        outputs={"w": rng.normal(size=n), "theta": rng.normal(size=n)},
    )
    write_log(tmp_path / "x.csv", e, inputs=kind, forces=("Z", "M"), comments=["made by a test"])
    back = load_experiment(tmp_path / "x.csv")[0]
    np.testing.assert_allclose(back.t, e.t, atol=1e-12)
    np.testing.assert_allclose(back.tau[:, [2, 4]], e.tau[:, [2, 4]], atol=1e-9)
    for k in e.outputs:
        np.testing.assert_allclose(back.outputs[k], e.outputs[k], rtol=1e-11)


def test_several_logs_and_map_syntax(tmp_path):
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_text(
            "t_s,thrust,speed\n" + "".join(f"{0.1 * k},{1.0},{0.01 * k}\n" for k in range(30))
        )
    exps = load_experiments(
        [tmp_path / "a.csv", tmp_path / "b.csv"], ["t_s=time", "thrust=X", "speed=u*2"]
    )
    assert len(exps) == 2
    np.testing.assert_allclose(exps[1].outputs["u"], 0.02 * np.arange(30), atol=1e-12)
    rules = parse_map(["imu:field.z=r*-1"])
    assert (rules[0].file, rules[0].column, rules[0].field, rules[0].scale) == (
        "imu",
        "field.z",
        "r",
        -1.0,
    )
    with pytest.raises(
        ValidationError, match=r"--map 'u=speed': field = 'speed': expected one of"
    ):
        parse_map(["u=speed"])


# ------------------------------------------------------------------ bad logs
def _csv(tmp_path, rows, header="time,X,u", name="log.csv"):
    f = tmp_path / name
    f.write_text(header + "\n" + "\n".join(rows) + "\n")
    return f


def _good_rows(n=30):
    return [f"{0.02 * k:.2f},{1.0},{0.01 * k}" for k in range(n)]


def _bad(kind, tmp_path):
    rows = _good_rows()
    maps = []
    if kind == "missing":
        return (
            _csv(tmp_path, [r.rsplit(",", 1)[0] for r in rows], header="time,X"),
            maps,
            r"log\.csv: u = <missing>: expected a column named u or --map COLUMN=u",
        )
    if kind == "misnamed":
        return (
            _csv(tmp_path, rows, header="time,X,speed"),
            ["velocity=u"],
            r"--map 'velocity=u': column = 'velocity': expected a column of the header "
            r"of log\.csv \(time, X, speed\)",
        )
    if kind == "nan":
        rows[4] = "0.08,1.0,nan"
        return _csv(tmp_path, rows), maps, r"log\.csv:6: u\[row 5\] = nan: expected a finite"
    if kind == "empty":
        rows[6] = "0.12,,0.06"
        return (
            _csv(tmp_path, rows),
            maps,
            r"log\.csv:8: X\[row 7\] = '': expected a finite .*\(a blank cell: --where rules",
        )
    if kind == "non-monotonic":
        rows[9] = "0.10,1.0,0.09"
        return (
            _csv(tmp_path, rows),
            maps,
            r"log\.csv:11: time\[row 10\] = 0\.1: expected increasing times \(after row 9's "
            r"0\.16\)",
        )
    if kind == "duplicate":  # a repeated stamp keeps the last row; too few distinct is refused
        rows = [f"{0.02 * (k // 3):.2f},1.0,{0.01 * k}" for k in range(30)]
        return (
            _csv(tmp_path, rows),
            maps,
            r"log\.csv: samples of time = 10: expected at least 20 \(min_samples\) distinct "
            r"stamps",
        )
    if kind == "too-few":
        return (
            _csv(tmp_path, rows[:5]),
            maps,
            r"log\.csv: samples of time = 5: expected at least 20",
        )
    if kind == "ns-as-s":
        rows = [f"{EPOCH_NS + k * 20_000_000},1.0,{0.01 * k}" for k in range(30)]
        return (
            _csv(tmp_path, rows),
            maps,
            r"log\.csv:2: time\[row 1\] = 1\.7\d*e\+18: expected .*nanoseconds read as seconds",
        )
    if kind == "s-as-ns":
        return (
            _csv(tmp_path, rows, header="%time,X,u"),
            maps,
            r"log\.csv:2: %time\[row 1\] = '0\.00': expected integer nanoseconds",
        )
    if kind == "fields":
        rows[2] = "0.04,1.0"
        return _csv(tmp_path, rows), maps, r"log\.csv:4: row 3 = '0\.04,1\.0': expected 3 fields"
    if kind == "pwm-range":
        rows = [f"{0.02 * k:.2f},{1500 if k != 11 else 2100},{0.01 * k}" for k in range(30)]
        return (
            _csv(tmp_path, rows, header="time,pwm3,u"),
            maps,
            r"log\.csv:13: pwm3\[row 12\] = 2100\.0: expected a number in \[1100, 1900\] \(us\)",
        )
    raise AssertionError(kind)


BAD = [
    "missing",
    "misnamed",
    "nan",
    "empty",
    "non-monotonic",
    "duplicate",
    "too-few",
    "ns-as-s",
    "s-as-ns",
    "fields",
    "pwm-range",
]


@pytest.mark.parametrize("kind", BAD)
def test_bad_logs_name_file_column_and_row(tmp_path, kind):
    f, maps, pattern = _bad(kind, tmp_path)
    with pytest.raises(LogError) as info:
        load_experiment(f, maps, outputs=["u"])
    msg = str(info.value)
    assert str(f) in msg and "\n" not in msg
    assert re.search(pattern, msg), msg


@pytest.mark.parametrize("kind", ["missing", "nan", "non-monotonic", "duplicate", "ns-as-s"])
def test_bad_logs_exit_2_from_the_cli(tmp_path, kind, capsys):
    f, maps, pattern = _bad(kind, tmp_path)
    args = ["identify", str(f), "--model", "surge"] + [a for m in maps for a in ("--map", m)]
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(f) in err and re.search(pattern, err), err


def test_files_that_do_not_overlap(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "a.csv").write_text("time,X\n" + "".join(f"{0.1 * k},1\n" for k in range(30)))
    (d / "b.csv").write_text("time,u\n" + "".join(f"{100 + 0.1 * k},1\n" for k in range(30)))
    with pytest.raises(LogError, match="common time span = .*: expected files that overlap in"):
        load_experiment(d)


def test_a_repeated_stamp_keeps_the_last_row_and_says_so(tmp_path):
    rows = [f"{0.02 * k:.2f},1.0,{0.01 * k}" for k in range(30)]
    rows.insert(3, "0.06,1.0,99.0")  # the same stamp as the next row, an older value
    (e,) = load_experiment(_csv(tmp_path, rows), outputs=["u"])
    assert e.samples == 30 and np.all(e.outputs["u"] < 1.0)  # 99 was dropped
    assert any("1 rows repeat the previous row's time: the last row" in n for n in e.notes)


def test_a_common_grid_that_fails_says_it_was_chosen_not_given(tmp_path):
    """Logs of 100 Hz and 2 Hz share the 2 Hz grid; the short 100 Hz log has too few samples
    on it: the refusal says the dt was the common grid auvtune chose, and how to choose."""
    a, b = tmp_path / "fast.csv", tmp_path / "slow.csv"
    write_log(a, experiment("yaw", duration=2, rate=100, seed=1))
    write_log(b, experiment("yaw", duration=60, rate=2, seed=2))
    with pytest.raises(ValidationError) as ei:
        load_experiments([a, b])
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("dt = 0.5: expected at least 20")
    assert "the common grid chosen because the logs' own intervals differ (0.01, 0.5 s)" in msg
    assert "--dt sets another" in msg
