"""Logs as they come from a real vehicle: normalised commands through a mixer, rows chosen by
mode and depth, repeated and bursty stamps, yaw in degrees that wraps, rates derived from
angles, dead channels, constant forces (net buoyancy) estimated, and ``validate`` on
held-out logs. The logs are synthetic, in the shapes of a BlueROV2-style pool session."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import one_line_error, run, run_json

import auvtune as at
from auvtune import sysid
from auvtune.errors import AuvtuneError, ValidationError
from auvtune.thrusters import t200

POOL = Path(__file__).resolve().parents[1] / "examples" / "pool-bluerov2.toml"
DEG = math.pi / 180
MAPS = [
    "t_epoch=time",
    f"yaw_deg=psi*{DEG!r}",
    "depth_m=z_n",
    "surge_cmd=cmd_surge",
    "strafe_cmd=cmd_strafe",
    "heave_cmd=cmd_heave",
    "yaw_cmd=cmd_yaw",
    "throttle_pct=gain*0.01",
]
WHERE = ["mode!=idle", "depth_m>0.2"]
#: The vehicle the synthetic pool logs come from: the pool file with net buoyancy and a yaw
#: bias, the quantities a field identification must find.
TRUE = {"Z_0": -2.5, "N_0": -0.05}


def pool_vehicle(**changes):
    return at.load_vehicle(POOL).replace(**changes)


def _commands(rng, n, dt):
    """Joystick-like commands: held for 1-4 s, yaw and heave only, throttle 30 %; the heave
    command about the -0.28 that holds the buoyant vehicle's depth."""
    c = np.zeros((n, 4))
    k = 0
    while k < n:
        hold = int(rng.uniform(1.0, 4.0) / dt)
        c[k : k + hold, 2] = -0.28 + rng.choice([-0.1, -0.05, 0.0, 0.05, 0.1])
        c[k : k + hold, 3] = rng.choice([-0.6, -0.3, 0.0, 0.3, 0.6])
        k += hold
    return c


def write_pool_log(path, seed=0, duration=120.0, vehicle=None, idle=3.0, lag=0):
    """A pool log: t_epoch at 10 Hz with jitter and repeated stamps, an idle start at the
    surface with blank sensor cells, then joystick driving; yaw in degrees wrapping at
    +-180, depth positive down."""
    rng = np.random.default_rng(seed)
    v = vehicle or pool_vehicle(**TRUE)
    dt = 0.1
    n = int(duration / dt) + 1
    cmd = _commands(rng, n, dt)
    n_idle = int(idle / dt)
    cmd[:n_idle] = [0.0, 0.0, -0.28, 0.0]  # idle: the depth hold only
    gain = 0.3
    f = v.mixer.thrusts(cmd, gain)
    tau = f @ at.thruster_matrix(v).T
    if lag:  # the vehicle acts on each command `lag` samples later
        tau = np.concatenate([np.repeat(tau[:1], lag, axis=0), tau])[: len(tau)]
    x0 = np.zeros((1, 12))
    x0[0, 2] = 1.5  # submerged at 1.5 m
    xend, rec, status = at.engine.simulate_open_loop(
        v, tau[None], dt, x0=x0, record=1, settings=at.Settings(dt=dt, substeps=4)
    )
    assert status[0] == 0
    x = rec[0]
    t = 1785504868.9 + np.arange(n) * dt + rng.uniform(-0.01, 0.01, n)
    yaw = (np.degrees(x[:, 5]) + 180.0) % 360.0 - 180.0 + rng.normal(0, 0.2, n)
    depth = x[:, 2] + rng.normal(0, 0.003, n)
    lines = [
        "t_epoch,depth_m,yaw_deg,gyro_r,mode,surge_cmd,strafe_cmd,heave_cmd,yaw_cmd,throttle_pct"
    ]
    for k in range(n):
        mode = "idle" if k < n_idle else "joystick"
        d = "" if k < 5 else f"{depth[k]:.4f}"  # no sensor yet in the first rows
        y = "" if k < 5 else f"{yaw[k]:.2f}"
        row = (
            f"{t[k]:.4f},{d},{y},0.0,{mode},{cmd[k, 0]:+.3f},{cmd[k, 1]:+.3f},"
            f"{cmd[k, 2]:+.3f},{cmd[k, 3]:+.3f},30.0"
        )
        lines.append(row)
        if k % 97 == 50:  # the logger wrote a row twice in one tick
            lines.append(row)
    Path(path).write_text("\n".join(lines) + "\n")
    return x, cmd


# ------------------------------------------------------------------- the mixer
def test_mixer_turns_commands_into_pwm_thrust_and_forces_by_hand():
    v = pool_vehicle()
    c = np.array([[0.5, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    pwm = v.mixer.pwm(c, 0.3)
    np.testing.assert_allclose(pwm[0, :4], 1500 + 600 * 0.3 * 0.5)
    np.testing.assert_allclose(pwm[0, 4:], 1500.0)
    np.testing.assert_allclose(pwm[1, 4:], [1680.0, 1320.0])  # v2 = -heave
    f = v.mixer.thrusts(c, 0.3)
    curve = t200(16)
    np.testing.assert_allclose(f[0, :4], curve.thrust(np.array([1590.0]))[0])
    tau = f @ at.thruster_matrix(v).T
    # surge: four horizontal thrusters at 45 deg, forward only
    assert tau[0, 0] == pytest.approx(4 * math.sqrt(0.5) * f[0, 0], rel=1e-12)
    assert abs(tau[0, 1]) < 1e-12 and abs(tau[0, 5]) < 1e-12
    # heave up: the reversed v2 pushes the same way as v1 (a negative Z, NED)
    assert tau[1, 2] < 0 and tau[1, 2] == pytest.approx(-(f[1, 4] - f[1, 5]), rel=1e-12)
    # yaw command positive: anticlockwise seen from above, N < 0 in NED
    assert tau[2, 5] < 0
    # beyond full range the ESC's range clips
    assert v.mixer.pwm(np.array([[1.0, 1.0, 0.0, 1.0]]), 1.0).max() == curve.pwm_range[1]


def test_mixer_round_trips_through_the_vehicle_file(tmp_path):
    v = pool_vehicle()
    p = tmp_path / "p.toml"
    v.save(p)
    w = at.load_vehicle(p)
    assert w.mixer.matrix == v.mixer.matrix and w.mixer.commands == v.mixer.commands
    assert w.mixer.span == 600.0 and w.thruster_names == v.thruster_names


@pytest.mark.parametrize(
    "change, words",
    [
        ({"commands": ["surge", "sideways"]}, ["mixer.commands", "sideways"]),
        ({"span": -1.0}, ["mixer.span", "-1.0"]),
        (
            {"matrix": {"fl": [1.0, 0.0, 0.0, 0.0]}},
            ["mixer.matrix.fr", "a row for every thruster"],
        ),
        ({"matrix_fl": [1.0]}, ["mixer.matrix_fl"]),
        ({"extra_row": True}, ["mixer.matrix.f9", "a row named after a thruster"]),
        ({"short_row": True}, ["mixer.matrix.fl", "a list of 4 numbers"]),
    ],
)
def test_bad_mixer_tables_are_one_line(tmp_path, change, words):
    import tomllib

    data = tomllib.loads(POOL.read_text())
    mix = data["mixer"]
    if change.pop("extra_row", False):
        mix["matrix"]["f9"] = [0.0] * 4
    if change.pop("short_row", False):
        mix["matrix"]["fl"] = [1.0, 0.0]
    mix.update(change)
    with pytest.raises(ValidationError) as ei:
        at.vehicle.vehicle_from_dict(data, source="v.toml")
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("v.toml: ")
    for w in words:
        assert w in msg, (w, msg)


# ------------------------------------------------------------ reading the log
def test_a_pool_log_is_read_as_it_comes(tmp_path):
    p = tmp_path / "telemetry.csv"
    x, cmd = write_pool_log(p, seed=3)  # a run that stays below 0.2 m throughout
    v = pool_vehicle(**TRUE)
    exps = sysid.load_experiment(p, MAPS, outputs=["r", "psi", "w", "z_n"], vehicle=v, where=WHERE)
    assert len(exps) == 1
    e = exps[0]
    notes = " ".join(e.notes)
    assert "rows selected by 'mode!=idle', 'depth_m>0.2'" in notes
    assert "repeat the previous row's t_epoch: the last row of each stamp is kept" in notes
    assert "r derived from psi" in notes and "w derived from z_n" in notes
    assert 0.09 < e.dt < 0.11 and e.samples > 1000
    # yaw unwrapped through +-180 degrees: the heading is continuous in radians
    assert np.abs(np.diff(e.outputs["psi"])).max() < 0.5
    assert np.ptp(e.outputs["psi"]) > math.pi  # it turned more than half a revolution
    # the derived rate follows the true one (noise and smoothing aside)
    k0 = 30  # the idle rows are left out: the experiment starts at the first driven one
    r_true = x[k0:, 11][: e.samples]
    err = np.abs(e.outputs["r"][5:-5] - r_true[5:-5])
    assert np.median(err) < 0.05 * np.abs(r_true).max()
    # the forces are the mixer's (the commands as logged, at 30 % throttle) through the
    # geometry, each held from its row's stamp on the experiment's uniform grid
    log = [r for r in csv.DictReader(p.open()) if r["mode"] != "idle"]
    stamps = np.array([float(r["t_epoch"]) for r in log])
    last = np.append(stamps[1:] != stamps[:-1], True)  # a repeated stamp: its last row
    stamps = stamps[last] - stamps[0]
    names = ("surge_cmd", "strafe_cmd", "heave_cmd", "yaw_cmd")
    logged = np.array([[float(r[c]) for c in names] for r in log])[last]
    row = np.searchsorted(stamps, e.t + 1e-9, side="right") - 1
    want = v.mixer.thrusts(logged[row], 0.3) @ at.thruster_matrix(v).T
    np.testing.assert_allclose(e.tau, want, rtol=1e-12, atol=1e-12)
    assert np.any(row[1:] == row[:-1]) or np.any(row[1:] > row[:-1] + 1)  # the jitter shows
    assert np.abs(e.tau[:, 5]).max() > 0.1 and np.abs(e.tau[:, 2]).max() > 1.0


def test_a_dead_channel_mapped_as_an_output_is_refused(tmp_path):
    p = tmp_path / "telemetry.csv"
    write_pool_log(p, duration=40.0)
    with pytest.raises(AuvtuneError) as ei:
        sysid.load_experiment(
            p, MAPS + ["gyro_r=r"], outputs=["r", "psi"], vehicle=pool_vehicle(), where=WHERE
        )
    msg = str(ei.value)
    assert "r = '0 on every sample" in msg and "dead sensor" in msg and "derived from psi" in msg
    assert "\n" not in msg


def test_the_derivative_is_exact_on_a_quadratic_and_close_on_a_sine():
    dt = 0.1
    t = np.arange(0, 20, dt)
    np.testing.assert_allclose(sysid.derivative(0.3 * t**2 - t, dt), 0.6 * t - 1, atol=1e-9)
    d = sysid.derivative(np.sin(0.5 * t), dt)
    assert np.abs(d - 0.5 * np.cos(0.5 * t)).max() < 2e-3


def test_commands_need_a_mixer_and_thrust_columns_the_vehicle_has(tmp_path, capsys):
    p = tmp_path / "telemetry.csv"
    write_pool_log(p, duration=30.0)
    base = ["--model", "yaw", *sum((["--map", m] for m in MAPS), [])]
    code, _, err = run(["identify", p, *base, "--where", "mode!=idle"], capsys)
    one_line_error(code, err, "inputs", "[mixer] table", "bluerov-paper")
    q = tmp_path / "thrusts.csv"
    q.write_text("time,f7,psi\n" + "".join(f"{k * 0.1:.1f},0.0,{k * 0.01}\n" for k in range(40)))
    code, _, err = run(["identify", q, "--model", "yaw", "--vehicle", POOL], capsys)
    one_line_error(code, err, "f7", "f1..f6", "6 thrusters")


@pytest.mark.parametrize(
    "rule, words",
    [
        ("mode", ["--where = 'mode'", "COLUMN=TEXT"]),
        ("depth_m>deep", ["--where = 'depth_m>deep'", "a number, not 'deep'"]),
        ("colour=red", ["--where = 'colour=red'", "a rule on a column of"]),
        ("mode=!idle", ["rows selected = 0", "(did you mean 'mode!=idle'?)"]),
    ],
)
def test_bad_where_rules_are_one_line(tmp_path, capsys, rule, words):
    p = tmp_path / "telemetry.csv"
    write_pool_log(p, duration=30.0)
    argv = ["identify", p, "--model", "yaw", "--vehicle", POOL, "--where", rule]
    code, _, err = run(argv + sum((["--map", m] for m in MAPS), []), capsys)
    one_line_error(code, err, *words)


def test_header_stamp_is_preferred_and_bursty_receive_times_are_no_gaps(tmp_path):
    """A 100 Hz topic received in bursts of five (median receive interval 0.1 ms): the
    message's own stamp is used, and on receive times alone the gap rule is judged on the
    file's mean interval, not on the bursts."""
    n = 600
    stamp = (1_700_000_000 * 10**9 + np.arange(n) * 10_000_000).astype(np.int64)
    recv = stamp.copy()
    for k in range(0, n, 5):  # five messages arrive 0.1 ms apart after each 50 ms
        recv[k : k + 5] = stamp[k] + 40_000_000 + np.arange(5) * 100_000
    psi = 0.2 * np.sin(np.arange(n) * 0.01)
    rows = "\n".join(
        f"{recv[k]},{stamp[k]},{0.1 * math.sin(k * 0.05):.6f},{psi[k]:.6f}" for k in range(n)
    )
    p = tmp_path / "topic.csv"
    p.write_text("%time,field.header.stamp,N,psi\n" + rows + "\n")
    e = sysid.load_experiment(p, outputs=["psi"])
    assert len(e) == 1 and e[0].samples >= n - 1
    assert any("field.header.stamp (the message's own stamp)" in x for x in e[0].notes)
    q = tmp_path / "received.csv"
    q.write_text("%time,N,psi\n" + "\n".join(f"{recv[k]},0.1,{psi[k]:.6f}" for k in range(n)))
    e = sysid.load_experiment(q, outputs=["psi"])
    assert len(e) == 1  # not split at every pause between bursts
    assert e[0].dt == pytest.approx(0.01, rel=0.1)  # the rate, not the bursts' 0.1 ms


def test_logs_of_different_rates_share_the_slowest_grid(tmp_path):
    def log(path, dt):
        n = int(30 / dt) + 1
        path.write_text(
            "time,N,psi\n"
            + "\n".join(f"{k * dt:.4f},{0.1 * math.sin(k * dt)},{0.01 * k * dt}" for k in range(n))
        )
        return path

    a, b = log(tmp_path / "a.csv", 0.05), log(tmp_path / "b.csv", 0.1)
    exps = sysid.load_experiments([a, b], outputs=["psi"])
    assert {round(e.dt, 9) for e in exps} == {0.1}
    assert all("common grid dt = 0.1 s" in " ".join(e.notes) for e in exps)


# ------------------------------------------------------- identification, validation
@pytest.fixture(scope="module")
def pool_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("pool")
    paths = [d / f"telemetry_{i}.csv" for i in range(3)]
    for i, p in enumerate(paths):
        write_pool_log(p, seed=i + 1, duration=150.0)  # the vehicle surfaces in some: segments
    return paths


def _log_args():
    out = []
    for m in MAPS:
        out += ["--map", m]
    for w in WHERE:
        out += ["--where", w]
    return out


@pytest.mark.slow
def test_net_buoyancy_and_yaw_bias_are_identified_from_pool_logs(pool_logs, tmp_path, capsys):
    """The true vehicle's Z_0 and N_0 (and its heave and yaw damping) come back from the two
    training logs; the third, held out, is predicted as well as the training ones."""
    out = tmp_path / "heave.toml"
    res = run_json(
        [
            "identify",
            *pool_logs[:2],
            "--model",
            "heave",
            "--free",
            "Z_w,Z_wdot,Z_0",
            "--vehicle",
            POOL,
            "--method",
            "sim",
            "--holdout",
            pool_logs[2],
            "--out",
            out,
            "--json",
            *_log_args(),
        ],
        capsys,
    )
    est = res["estimates"]["sim"]
    v = pool_vehicle()
    assert est["Z_0"] == pytest.approx(TRUE["Z_0"], rel=0.1)
    assert est["Z_w"] == pytest.approx(v.Z_w, rel=0.2)
    assert res["test_fit"]["z_n"] > 80.0 and res["holdout"] == [str(pool_logs[2])]
    assert at.load_vehicle(out).Z_0 == pytest.approx(est["Z_0"])
    res = run_json(
        [
            "identify",
            *pool_logs[:2],
            "--model",
            "yaw",
            "--free",
            "N_r,N_rdot,N_0",
            "--vehicle",
            POOL,
            "--method",
            "sim",
            "--json",
            *_log_args(),
        ],
        capsys,
    )
    est = res["estimates"]["sim"]
    assert est["N_0"] == pytest.approx(TRUE["N_0"], rel=0.15)


@pytest.mark.slow
def test_validate_reports_fit_per_file_whiteness_and_writes_the_figures(
    pool_logs, tmp_path, capsys
):
    good = tmp_path / "good.toml"
    pool_vehicle(**TRUE).save(good)
    out = run_json(
        [
            "validate",
            *pool_logs,
            "--model",
            "yaw",
            "--vehicle",
            good,
            "--out",
            tmp_path / "figs",
            "--json",
            *_log_args(),
        ],
        capsys,
    )
    assert set(out["files"]) == {p.name for p in pool_logs}
    assert out["fit"]["psi"] > 90.0
    for p in out["figures"]:
        assert Path(p).stat().st_size > 10_000
    assert {Path(p).name for p in out["figures"]} == {
        f"{n}.{ext}" for n in ("compare", "residuals") for ext in ("png", "svg", "pdf")
    }
    # a wrong vehicle (no yaw bias, twice the damping) fits worse, and says so
    bad = tmp_path / "bad.toml"
    v = pool_vehicle()
    v.replace(N_r=2 * v.N_r - 1.0).save(bad)
    worse = run_json(
        ["validate", *pool_logs, "--model", "yaw", "--vehicle", bad, "--json", *_log_args()],
        capsys,
    )
    assert worse["fit"]["psi"] < out["fit"]["psi"] - 10.0
    assert not all(w["white"] for w in worse["whiteness"].values())
    code, text, err = run(
        ["validate", *pool_logs, "--model", "yaw", "--vehicle", bad, *_log_args()], capsys
    )
    assert code == 0 and "all" in text and "not white" in text + err
    json.dumps(worse)  # plain data


def test_rules_that_leave_no_rows_say_so(tmp_path, capsys):
    p = tmp_path / "telemetry.csv"
    write_pool_log(p, duration=30.0)
    argv = ["identify", p, "--model", "yaw", "--vehicle", POOL, "--where", "depth_m>100"]
    code, _, err = run(argv + sum((["--map", m] for m in MAPS), []), capsys)
    one_line_error(code, err, "rows selected = 0", "passing --where 'depth_m>100'")


def test_identify_out_writes_a_named_vehicle_with_its_provenance(pool_logs, tmp_path, capsys):
    out = tmp_path / "mine.toml"
    code, text, err = run(
        [
            "identify",
            pool_logs[0],
            "--model",
            "yaw",
            "--free",
            "N_r,N_rdot,N_0",
            "--vehicle",
            POOL,
            "--method",
            "sim",
            "--holdout",
            pool_logs[1],
            "--out",
            out,
            "--name",
            "my-rov",
            *_log_args(),
        ],
        capsys,
    )
    assert code == 0, err
    assert "not estimated, taken from" in text and "I_z = 0.16" in text
    assert "fit % on the held-out logs" in text
    v = at.load_vehicle(out)  # valid TOML, a valid vehicle
    prov = v.provenance
    assert v.name == "my-rov" and v.mixer is not None and v.n_thrusters == 6
    assert prov["free"] == ["N_r", "N_rdot", "N_0"] and "I_z" in prov["inherited"]
    assert prov["based_on"] == str(POOL) and prov["holdout_logs"] == [str(pool_logs[1])]
    assert set(prov["test_fit_percent"]) == {"r", "psi"}
    # the file's estimate is near the logs' true one, and its interval is the estimate
    # -+ t se (many samples: t ~ 1.96) of the standard error it records
    assert v.N_0 == pytest.approx(TRUE["N_0"], rel=0.2)
    se = prov["std_errors"]["N_0"]
    assert 0 < se < 0.01
    np.testing.assert_allclose(
        prov["intervals_95"]["N_0"], [v.N_0 - 1.96 * se, v.N_0 + 1.96 * se], rtol=1e-3
    )


# ------------------------------------------------------------ intervals, coloured noise
def _coloured(e, rho, sig, rng):
    """``e`` with AR(1) noise of correlation ``rho`` per sample on every output."""
    outs = {}
    for o, y in e.outputs.items():
        w = rng.normal(0.0, sig * np.std(y) * np.sqrt(1 - rho**2), len(y))
        n = np.zeros(len(y))
        for k in range(1, len(y)):
            n[k] = rho * n[k - 1] + w[k]
        outs[o] = y + n
    return outs


def _halves(e, outs):
    from auvtune.sysid.logs import Experiment

    h = len(e.t) // 2
    return [
        Experiment(
            t=e.t[s] - e.t[s][0],
            tau=e.tau[s],
            outputs={o: y[s] for o, y in outs.items()},
            source=name,
        )
        for s, name in ((slice(0, h), "first half"), (slice(h, None), "second half"))
    ]


def test_coloured_intervals_are_the_white_ones_on_white_noise_and_wider_on_coloured():
    """Newey-West on white residuals gives back the white-noise errors (within sampling); on
    AR(1) residuals (rho = 0.95, a correlation time of 20 samples) it widens them several
    times, as the correlation says it must."""
    e = sysid.experiment("yaw", duration=300.0, rate=10.0, noise=0.0, seed=4)
    rng = np.random.default_rng(7)
    ratios = {}
    for rho in (0.0, 0.95):
        est = sysid.SimulationErrorEstimator(model="yaw").fit(
            _halves(e, _coloured(e, rho, 0.05, rng))[0]
        )
        ratios[rho] = {p: est.coloured_std_errors_[p] / est.std_errors_[p] for p in est.free_}
        assert est.hac_lags_ >= 1
    assert all(0.6 < x < 1.6 for x in ratios[0.0].values()), ratios
    assert all(x > 1.5 for x in ratios[0.95].values()) and max(ratios[0.95].values()) > 3.0


@pytest.mark.slow
def test_two_halves_check_white_intervals_fail_on_coloured_noise():
    """Fit each half of a coloured-noise experiment (AR(1), rho = 0.95) and compare.

    The literal check (each estimate inside the other half's 95 % interval) fails with the
    white-noise intervals in most of 12 experiments (the test can fail), and passes more often
    with the coloured-residual ones; but even exact intervals pass it only about 70 % of the
    time, since both estimates carry their own error. The sound form of the check is the
    two-sample one, ``z = (a - b) / sqrt(se_a^2 + se_b^2)``: with honest standard errors z is
    standard normal. With the coloured-residual errors its spread over the 24 checks is about
    1 and 95 % of them pass |z| < 1.96; with the white-noise errors it is about 3."""
    white = coloured = 0
    zw, zc = [], []
    for seed in range(12):
        e = sysid.experiment("yaw", duration=400.0, rate=10.0, noise=0.0, seed=seed)
        outs = _coloured(e, 0.95, 0.05, np.random.default_rng(100 + seed))
        a, b = (sysid.SimulationErrorEstimator(model="yaw").fit(x) for x in _halves(e, outs))
        for p in a.free_:
            ea, eb = a.estimates_[p], b.estimates_[p]
            inside = lambda ci, x: ci[0] <= x <= ci[1]  # noqa: E731
            white += inside(a.conf_int_[p], eb) and inside(b.conf_int_[p], ea)
            coloured += inside(a.coloured_conf_int_[p], eb) and inside(b.coloured_conf_int_[p], ea)
            zw.append((ea - eb) / np.hypot(a.std_errors_[p], b.std_errors_[p]))
            zc.append((ea - eb) / np.hypot(a.coloured_std_errors_[p], b.coloured_std_errors_[p]))
    checks = len(zc)
    assert white <= checks // 2 + 2, (white, checks)
    assert coloured > white, (coloured, white, checks)
    zw, zc = np.abs(zw), np.abs(zc)
    assert np.sqrt(np.mean(zw**2)) > 2.0, zw
    assert 0.6 < np.sqrt(np.mean(zc**2)) < 1.5, zc
    assert np.mean(zc < 1.96) >= 0.85 and np.mean(zw < 1.96) <= 0.8, (zc, zw)


def test_a_model_that_diverges_at_the_estimate_is_said_to_diverge():
    """With the paper's negative yaw inertia, N_r bounded below -2 makes the yaw axis unstable:
    the fit cannot leave it, and the first warning says the simulation diverges (before the
    "not identifiable" its flat residual would otherwise be blamed on)."""
    e = sysid.experiment("yaw", duration=60.0, rate=10.0, noise=0.01, seed=1)
    est = sysid.SimulationErrorEstimator(
        model="yaw",
        initial={"N_r": -3.0, "N_rdot": 0.5},
        bounds={"N_r": (-5.0, -2.0), "N_rdot": (0.4, 0.6)},
    ).fit(e)
    assert est.warnings_[0].startswith("the model simulated with these estimates diverges")
    good = sysid.SimulationErrorEstimator(model="yaw").fit(e)
    assert not any("diverges" in w for w in good.warnings_)


def test_the_mass_is_set_by_initial_and_said_to_be(pool_logs, tmp_path, capsys):
    out = tmp_path / "m.toml"
    argv = ["identify", pool_logs[0], "--model", "yaw", "--vehicle", POOL, "--method", "sim"]
    code, text, err = run([*argv, "--initial", "m=12.5", "--out", out, *_log_args()], capsys)
    assert code == 0, err
    assert "set by --initial: m = 12.5" in text and at.load_vehicle(out).m == 12.5
    code, _, err = run([*argv, "--initial", "m=-1", *_log_args()], capsys)
    one_line_error(code, err, "initial.m = -1.0", "a number in (0, 1e+09] (kg)", preflight=False)


def test_the_equation_error_start_recovers_a_fit_that_runs_away_from_the_vehicle():
    """From N_r = -3 (an unstable yaw axis with the paper's negative inertia) the simulation
    error diverges; started from the equation-error estimate (no simulation) it finds the
    true N_r = 1.3, N_rdot = 0.5. The start itself is already within 15 %."""
    e = sysid.experiment("yaw", duration=60.0, rate=10.0, noise=0.01, seed=1)
    bad = {"N_r": -3.0, "N_rdot": 0.9}
    ran = sysid.SimulationErrorEstimator(model="yaw", initial=bad).fit(e)
    assert ran.warnings_ and "diverges" in ran.warnings_[0]
    est = sysid.SimulationErrorEstimator(model="yaw", initial=bad, start="equation-error").fit(e)
    assert est.start_["start"] == "equation-error"
    assert est.start_["values"]["N_r"] == pytest.approx(1.3, rel=0.15)
    assert est.estimates_["N_r"] == pytest.approx(1.3, rel=0.01)
    assert est.estimates_["N_rdot"] == pytest.approx(0.5, rel=0.02)
    # a model whose states are not all measured (heading: v) starts from the vehicle, and
    # says why
    h = sysid.experiment("heading", duration=30.0, rate=10.0, noise=0.0, seed=0)
    assert "v" not in h.outputs
    est = sysid.SimulationErrorEstimator(model="heading", start="equation-error").fit(h)
    assert est.start_["start"] == "vehicle" and "v is not" in est.start_["note"]


def test_identify_start_from_the_cli(pool_logs, capsys):
    argv = ["identify", pool_logs[0], "--model", "yaw", "--vehicle", POOL, "--method", "sim"]
    code, text, err = run([*argv, "--start", "equation-error", *_log_args()], capsys)
    assert code == 0, err
    assert "started from the equation-error estimate: N_r = " in text
    code, _, err = run([*argv, "--start", "guess", *_log_args()], capsys)
    assert code == 2 and "guess" in err and "Traceback" not in err


def test_intervals_across_experiments_leave_each_out_and_cover_the_truth():
    """Four synthetic yaw experiments: leaving each out and refitting gives the jackknife
    spread; with white noise it is of the size of the white-noise error (a few times at most)
    and its 95 % interval holds the true value. Fewer than three experiments are refused."""
    exps = [
        sysid.experiment("yaw", duration=60.0, rate=10.0, noise=0.02, seed=s) for s in range(4)
    ]
    res = sysid.identify(exps, "yaw", method="sim", across=True)
    a = res["across"]["sim"]
    assert a["experiments"] == 4 and len(a["estimates_left_out"]["N_r"]) == 4
    for p, truth in (("N_r", 1.3), ("N_rdot", 0.5)):
        lo, hi = a["conf_int"][p]
        assert lo < truth < hi, (p, lo, hi)
        ratio = a["std_errors"][p] / res["std_errors"]["sim"][p]
        assert 0.2 < ratio < 10.0, (p, ratio)
    with pytest.raises(ValidationError, match="at least 3 experiments"):
        sysid.identify(exps[:2], "yaw", method="sim", across=True)


def test_array_valued_cells_are_addressed_as_col_i(tmp_path):
    """A topic dump with all six PWM commands in one cell, ``[1500 1500 ...]``: each mapped
    as ``pwm[i]=pwm(i+1)``; an element the cell does not have is refused in one line."""
    v = pool_vehicle()
    n = 60
    rows = []
    for k in range(n):
        pw = [1500 + (60 if (k // 10) % 2 else -60) * (j in (0, 3)) for j in range(6)]
        rows.append(f'{k * 0.1:.1f},"[{" ".join(str(p) for p in pw)}]",{0.01 * k:.4f}')
    p = tmp_path / "pwm.csv"
    p.write_text("time,pwm,psi\n" + "\n".join(rows) + "\n")
    maps = [f"pwm[{j}]=pwm{j + 1}" for j in range(6)]
    (e,) = sysid.load_experiment(p, maps, outputs=["psi"], vehicle=v)
    f = t200(16).thrust(np.array([1440.0, 1560.0]))
    # thrusters fl and rl (0 and 3 of the file order fr, fl, rr, rl ... ) at 1440 or 1560 us
    fr = np.zeros((2, 6))
    fr[0, [0, 3]] = f[0]
    fr[1, [0, 3]] = f[1]
    taus = fr @ at.thruster_matrix(v).T
    np.testing.assert_allclose(e.tau[0], taus[0], atol=1e-12)
    np.testing.assert_allclose(e.tau[10], taus[1], atol=1e-12)
    with pytest.raises(AuvtuneError, match=r"pwm\[7\]"):
        sysid.load_experiment(p, ["pwm[7]=pwm1"], outputs=["psi"], vehicle=v)
    # a plain number has no element 3: it was read as the number itself, without a word
    with pytest.raises(AuvtuneError, match=r"psi\[3\]\[row 1\] = '0.0000 \(no element 3\)'"):
        sysid.load_experiment(p, [*maps, "psi[3]=psi"], outputs=["psi"], vehicle=v)


@pytest.mark.slow
def test_an_input_delay_is_found_by_searching_it(tmp_path, capsys):
    """A vehicle that acts 0.3 s after each command: identify --delay auto keeps 0.2 or 0.3 s
    (the best of 0 to 0.5 s; the log's jittered stamps already delay a held command by half a
    sample on average), and its fit is better than without the delay."""
    p = tmp_path / "late.csv"
    write_pool_log(p, seed=3, duration=150.0, lag=3)
    argv = ["identify", p, "--model", "yaw", "--free", "N_r,N_rdot,N_0", "--vehicle", POOL]
    res = run_json([*argv, "--method", "sim", "--delay", "auto", "--json", *_log_args()], capsys)
    assert res["input_delay"] == pytest.approx(0.25, abs=0.06)
    fits = {round(d["delay"], 2): d["fit"] for d in res["delay_search"]}
    best = round(res["input_delay"], 2)
    assert fits[best] == max(fits.values()) and fits[best] > fits[0.0] + 1.0
    assert fits[0.5] < fits[best] - 1.0  # and a longer delay is worse again
    code, _, err = run([*argv, "--delay", "-1", *_log_args()], capsys)
    one_line_error(code, err, "--delay = -1.0", "[0, 60] s", preflight=False)


def _cells(path) -> list[list[str]]:
    """A CSV log's lines split into cells (the header first, then data row 1, ...)."""
    return [line.split(",") for line in path.read_text(encoding="utf-8").splitlines()]


def _set_cells(path, changes: dict) -> None:
    """Rewrite cells of a CSV log: ``{(line, column): text}``, line 0 the header (so a data
    row's number is its line's)."""
    rows = _cells(path)
    for (i, j), text in changes.items():
        rows[i][j] = text
    path.write_text("\n".join(",".join(r) for r in rows) + "\n", encoding="utf-8")


def _psi_log(path, n=200, dt=0.1, extra=None, mode=None, gap_at=None, gap=0.0):
    t = np.arange(n) * dt
    if gap_at is not None:
        t[gap_at:] += gap
    cols = "time,N,psi" + (",mode" if mode is not None else "")
    rows = []
    for k in range(n):
        r = f"{t[k]:.4f},{0.1 * math.sin(0.3 * k)},{0.01 * k}"
        if mode is not None:
            r += f",{mode(k)}"
        rows.append(r)
    path.write_text(cols + "\n" + "\n".join(rows) + "\n")
    return path


def test_rows_left_out_split_the_log_however_few(tmp_path):
    """Three rows left out in the middle are a gap (not bridged by interpolation), and a file
    of rules only (time and mode, another topic) cuts the other files too."""
    p = _psi_log(tmp_path / "a.csv", mode=lambda k: "idle" if 100 <= k < 103 else "run")
    exps = sysid.load_experiment(p, outputs=["psi"], where=["mode=run"])
    assert [e.samples for e in exps] == [100, 97]
    d = tmp_path / "topics"
    d.mkdir()
    _psi_log(d / "state.csv")
    (d / "mode.csv").write_text(
        "time,mode\n"
        + "\n".join(f"{k * 0.1:.4f},{'idle' if 100 <= k < 103 else 'run'}" for k in range(200))
    )
    exps = sysid.load_experiment(d, outputs=["psi"], where=["mode=run"])
    assert len(exps) == 2 and exps[0].samples == 100
    assert any("rows selected by 'mode=run'" in n for n in exps[0].notes)


def test_stamps_that_jitter_late_and_early_keep_the_clocks_rate(tmp_path):
    """A 10 Hz clock whose stamps come on time, 50 ms late, 90 ms late (intervals 0.15,
    0.14, 0.01 s): the grid is near the clock's 0.1 s (the mean of 16 intervals), not the
    median interval's 0.14 s."""
    k = np.arange(300)
    t = 0.1 * k + np.array([0.0, 0.05, 0.09])[k % 3]
    p = tmp_path / "jitter.csv"
    p.write_text(
        "time,N,psi\n" + "".join(f"{t[i]:.4f},{0.1 * math.sin(0.3 * i)},{0.01 * i}\n" for i in k)
    )
    assert np.median(np.diff(t)) > 0.13  # the median interval alone would say 7 Hz
    (exp,) = sysid.load_experiment(p, outputs=["psi"])
    assert exp.dt == pytest.approx(0.1, rel=0.05) and exp.samples >= 280


@pytest.mark.parametrize("start_ms", [0.0, 1.7855e12])
def test_milliseconds_are_read_as_time_ms_and_refused_as_seconds(tmp_path, start_ms):
    """Stamps in ms (relative, or epoch): mapped as time_ms they give the log in seconds;
    read as seconds, a 100 "s" step (or an epoch past the year 5000) is refused with the
    mapping that reads them."""
    p = _psi_log(tmp_path / "s.csv")
    rows = p.read_text().splitlines()
    ms = tmp_path / "ms.csv"
    ms.write_text(
        "\n".join(
            [rows[0]]
            + [
                f"{start_ms + 1000 * float(r.split(',')[0]):.1f},{r.split(',', 1)[1]}"
                for r in rows[1:]
            ]
        )
        + "\n"
    )
    (a,) = sysid.load_experiment(p, outputs=["psi"])
    (b,) = sysid.load_experiment(ms, ["time=time_ms"], outputs=["psi"])
    assert a.dt == pytest.approx(b.dt, rel=1e-9) and np.allclose(
        a.outputs["psi"], b.outputs["psi"]
    )
    with pytest.raises(AuvtuneError) as ei:
        sysid.load_experiment(ms, outputs=["psi"])
    msg = str(ei.value)
    assert "\n" not in msg and "--map time=time_ms" in msg, msg


@pytest.mark.parametrize("cell", ["1_000", "\uff11\uff12", "0.5\u00a0"])
def test_what_python_reads_as_a_number_but_no_csv_writer_writes_is_refused(tmp_path, cell):
    """float() reads '1_000' as 1000 and full-width digits as digits; in a log they are a
    corrupted cell, refused with its row."""
    p = _psi_log(tmp_path / "a.csv")
    _set_cells(p, {(31, 2): cell})
    with pytest.raises(AuvtuneError) as ei:
        sysid.load_experiment(p, outputs=["psi"])
    assert "a.csv:32: psi[row 31] = " in str(ei.value), str(ei.value)


@pytest.mark.parametrize("sep", [";", "\t"])
def test_a_file_separated_by_another_character_is_refused_as_such(tmp_path, sep):
    p = tmp_path / "a.csv"
    p.write_text(sep.join(["time", "N", "psi"]) + "\n" + sep.join(["0", "1", "2"]) + "\n")
    with pytest.raises(AuvtuneError) as ei:
        sysid.load_experiment(p, outputs=["psi"])
    assert "a.csv:1: header = " in str(ei.value)
    assert f"comma-separated columns (this file separates them by {sep!r}" in str(ei.value)


@pytest.mark.parametrize("column, value", [("psi", "1e9"), ("psi", "-4e3")])
def test_an_isolated_spike_in_a_sensor_is_noted_with_its_row(tmp_path, column, value):
    """One sample far from both neighbours (a glitch the 1e9 cell limit lets through, an
    angle that unwrapping would fold away): kept, and noted with its file row; a yaw that
    wraps (one turn) is no glitch."""
    p = _psi_log(tmp_path / "a.csv")
    _set_cells(p, {(101, 2): value})
    (exp,) = sysid.load_experiment(p, outputs=["psi"])
    (note,) = [x for x in exp.notes if "glitch" in x]
    assert note.startswith(f"a.csv: {column}[row 101] = {float(value):g} jumps from both")
    wrapped = tmp_path / "wrap.csv"
    k = np.arange(200)
    psi = np.angle(np.exp(1j * 0.2 * k))  # a steady turn, wrapping at +-pi every 31 samples
    wrapped.write_text("time,N,psi\n" + "".join(f"{0.1 * i:.1f},0.1,{psi[i]}\n" for i in k))
    (exp,) = sysid.load_experiment(wrapped, outputs=["psi"])
    assert not [x for x in exp.notes if "glitch" in x]


def test_a_grid_much_finer_than_the_logs_sampling_is_noted(tmp_path):
    """--dt 0.001 on a 10 Hz log: a hundred grid points per sample, said with the factor;
    a grid at the log's own rate, or 5 times finer, is not."""
    p = _psi_log(tmp_path / "a.csv")
    (exp,) = sysid.load_experiment(p, outputs=["psi"], dt=0.001)
    (note,) = [n for n in exp.notes if "finer than the logs' sampling" in n]
    assert note.startswith("dt = 0.001 s is 100 times finer") and "(0.1 s)" in note
    for dt in (None, 0.02):
        (exp,) = sysid.load_experiment(p, outputs=["psi"], dt=dt)
        assert not [n for n in exp.notes if "finer than" in n]


def test_a_gap_on_an_even_clock_splits_the_log(tmp_path):
    """A 0.25 s clock with a 10 s hole (40 intervals): a gap, whatever the spacing rule for
    bursty topics does."""
    p = _psi_log(tmp_path / "even.csv", n=300, dt=0.25, gap_at=150, gap=10.0)
    exps = sysid.load_experiment(p, outputs=["psi"])
    assert [e.samples for e in exps] == [150, 150]


@pytest.mark.parametrize("gap", [600.0, 1e7, 1e10])
def test_a_gap_however_long_splits_the_log_into_uniform_segments(tmp_path, gap):
    """Far from the log's start the grid's times lose digits: each segment's times are
    still whole multiples of its step, the step the other segment's."""
    p = _psi_log(tmp_path / "far.csv", n=300, gap_at=150, gap=gap)
    a, b = sysid.load_experiment(p, outputs=["psi"])
    # the stamps themselves (written to 0.1 ms) lose a sample's phase at 1e10 s
    assert a.samples == 150 and b.samples >= 149 and a.dt == b.dt
    assert np.array_equal(b.t, a.dt * np.arange(b.samples))


def test_the_loaders_notes_reach_the_command_line(tmp_path, capsys):
    """Rows left out, repeated stamps and the derivative's window are said (stderr; the
    JSON's log_notes), and the window is the one used when the segment is shorter."""
    p = _psi_log(tmp_path / "a.csv", n=60, mode=lambda k: "idle" if k < 25 else "run")
    _set_cells(p, {(40, 0): _cells(p)[41][0]})  # row 40 repeats 41's stamp
    argv = ["identify", p, "--model", "yaw", "--method", "sim", "--where", "mode=run"]
    code, _, err = run([*argv, "--derive-window", "10"], capsys)
    assert code == 0, err
    notes = [ln for ln in err.splitlines() if ln.startswith("note: ")]
    assert any("35 rows selected by 'mode=run', 25 left out" in n for n in notes), notes
    assert any("1 rows repeat the previous row's time" in n for n in notes), notes
    # 34 samples: the longest odd window that fits, 33 samples, not the 10 s asked
    assert any("window 33 samples (" in n and "s; 10 s asked), order 2" in n for n in notes)
    data = run_json([*argv, "--json"], capsys)
    assert [f"note: {n}" for n in data["log_notes"][:-1]] == notes[:-1]
    assert "window 5 samples (" in data["log_notes"][-1] and "asked" not in data["log_notes"][-1]


def test_errors_after_selection_name_the_files_data_row(tmp_path):
    p = _psi_log(tmp_path / "a.csv", mode=lambda k: "idle" if k < 50 else "run")
    _set_cells(p, {(61, 2): "nan"})  # data row 61's psi
    with pytest.raises(AuvtuneError) as ei:
        sysid.load_experiment(p, outputs=["psi"], where=["mode=run"])
    assert "a.csv:62: psi[row 61] = nan" in str(ei.value)


def test_time_going_back_after_selection_names_both_of_the_files_rows(tmp_path):
    """The row a stamp goes back from is named as the file counts it, rows left out by
    ``where`` or by a repeated stamp counted (not its place among the rows kept)."""
    p = _psi_log(tmp_path / "a.csv", mode=lambda k: "idle" if k < 50 else "run")
    rows = _cells(p)
    _set_cells(p, {(56, 0): rows[57][0], (58, 0): rows[55][0]})  # 56 repeats 57; 58 is 55's
    with pytest.raises(AuvtuneError) as ei:
        sysid.load_experiment(p, outputs=["psi"], where=["mode=run"])
    msg = str(ei.value)
    assert "a.csv:59: time[row 58] = " in msg, msg
    assert f"expected increasing times (after row 57's {float(rows[57][0])!r})" in msg


def test_commands_in_percent_and_a_holdout_among_the_fitted_are_refused(
    pool_logs, tmp_path, capsys
):
    p = tmp_path / "pct.csv"
    write_pool_log(p, duration=30.0)
    text = p.read_text().replace(",-0.280,", ",-28.0,")  # a heave command in percent
    p.write_text(text)
    argv = ["identify", p, "--model", "heave", "--vehicle", POOL, *_log_args()]
    code, _, err = run(argv, capsys)
    one_line_error(code, err, "heave_cmd[row", "a command in [-1, 1]", "*0.01", preflight=False)
    # a throttle of 300 % with its factor given: the cell's own value, and what it became
    head, _, tail = p.read_text().replace(",-28.0,", ",-0.280,").rpartition(",30.0\n")
    p.write_text(head + ",300.0\n" + tail)  # the last row: driven, submerged
    code, _, err = run(argv, capsys)
    line = one_line_error(code, err, "throttle_pct[row", "= 300.0: expected", preflight=False)
    assert "a throttle gain in [0, 1] (3 once scaled by throttle_pct=gain*0.01)" in line
    # a factor that takes a cell past the magnitude limit: it reached the optimiser
    big = [str(a).replace(f"psi*{DEG!r}", "psi*1e20") for a in argv]
    code, _, err = run(big, capsys)
    line = one_line_error(
        code, err, "yaw_deg[row", "once scaled by yaw_deg=psi*1e+20", preflight=False
    )
    assert "expected a finite number of magnitude <= 1e+09" in line
    argv = ["identify", pool_logs[0], "--model", "yaw", "--vehicle", POOL, *_log_args()]
    code, _, err = run([*argv, "--holdout", pool_logs[0]], capsys)
    one_line_error(code, err, "--holdout", "not among the logs fitted", preflight=False)


def test_a_mixer_curve_file_is_found_after_the_vehicle_is_written_elsewhere(tmp_path):
    import shutil
    import tomllib

    d = tmp_path / "veh"
    d.mkdir()
    src = Path(at.__file__).parent / "data" / "t200" / "t200_12v.csv"
    shutil.copy(src, d / "my_curve.csv")
    data = tomllib.loads(POOL.read_text())
    data["mixer"]["curve"] = "my_curve.csv"  # relative to the vehicle file
    v = at.vehicle.vehicle_from_dict(data, source=str(d / "v.toml"))
    out = tmp_path / "elsewhere" / "w.toml"
    out.parent.mkdir()
    v.save(out)
    w = at.load_vehicle(out)
    assert w.mixer.curve.max_forward == v.mixer.curve.max_forward


def test_lever_arm_uncertainty_on_a_geometry_vehicle_is_one_line():
    from auvtune.scenarios import Uncertainty

    u = Uncertainty(samples=3, parameters=("l_y1",), percent=10.0)
    with pytest.raises(ValidationError, match="uncertainty.parameters = 'l_y1'"):
        u.sample(pool_vehicle())


def test_logs_of_one_name_in_two_folders_are_told_apart(tmp_path, capsys):
    paths = []
    for d, seed in (("monday", 1), ("tuesday", 2)):
        (tmp_path / d).mkdir()
        paths.append(tmp_path / d / "telemetry.csv")
        write_pool_log(paths[-1], seed=seed, duration=60.0)
    good = tmp_path / "good.toml"
    pool_vehicle(**TRUE).save(good)
    out = run_json(
        ["validate", *paths, "--model", "yaw", "--vehicle", good, "--json", *_log_args()], capsys
    )
    assert set(out["files"]) == {str(p) for p in paths}


def test_a_missing_mixer_curve_names_the_vehicle_file_and_the_field(tmp_path, capsys):
    bad = tmp_path / "v.toml"
    text = POOL.read_text()
    assert 'curve = "t200_16v"' in text
    bad.write_text(text.replace('curve = "t200_16v"', 'curve = "nowhere.csv"', 1))
    code, _, err = run(["vehicle", "show", bad], capsys)
    one_line_error(code, err, f"{bad}: mixer.curve = 'nowhere.csv'", "t200_16v", "not found")
