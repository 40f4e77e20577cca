"""Refused identification inputs: one line ``[SOURCE: ]FIELD = VALUE: expected ...``.

Every option of the identification package (experiment design, estimator
options, log loading, ``--map`` rules, the grey-box model table) is checked
against a declared constraint, and every problem of a log's data is a
:class:`~auvtune.errors.LogError` of the same form naming the file, the line,
the column and the row. A last test gives random option values to
``experiment`` and ``identify``: nothing but a ValidationError may come out.
"""

from __future__ import annotations

import math
import warnings
from importlib import resources

import numpy as np
import pytest
from cli_helpers import one_line_error, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import auvtune as at
from auvtune import sysid
from auvtune.errors import LogError, ValidationError
from auvtune.sysid.models import load_models


def refused(call, field: str, value: str, expected: str, cls=ValidationError) -> str:
    """``call()`` raises ``cls``, one line naming ``field = value`` and ``expected``."""
    with pytest.raises(cls) as info:
        call()
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert f"{field} = {value}: expected " in msg, msg
    assert expected in msg.split(": expected ", 1)[1], msg
    return msg


@pytest.fixture(scope="module")
def surge():
    return sysid.experiment("surge", duration=6, rate=20, seed=1)


def _rows(n=30, dt=0.02):
    return [f"{dt * k:.2f},1.0,{0.01 * k}" for k in range(n)]


def _log(tmp_path, rows, header="time,X,u", name="log.csv"):
    f = tmp_path / name
    f.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return f


# ------------------------------------------------------------------ experiment design
@pytest.mark.parametrize(
    "kw, field, value, expected",
    [
        ({"seed": -1}, "seed", "-1", "an integer >= 0"),
        ({"seed": 1.5}, "seed", "1.5", "an integer >= 0"),
        ({"rate": 0}, "rate", "0", "a finite number > 0 (Hz)"),
        ({"rate": math.nan}, "rate", "nan", "a finite number > 0 (Hz)"),
        ({"duration": -30.0}, "duration", "-30.0", "a finite number > 0 (s)"),
        ({"duration": 0.1}, "duration", "0.1", "at rate = 50 Hz (20 to"),
        ({"excitation": "chirp"}, "excitation", "'chirp'", "one of 'steps', 'prbs', 'multisine'"),
        ({"noise": -0.1}, "noise", "-0.1", "a finite number >= 0"),
        ({"noise": "u=-1"}, "noise.u", "-1.0", "a finite number >= 0"),
        ({"noise": "u=x"}, "noise.u", "'x'", "a finite number >= 0"),
        ({"noise": "psi=0.1"}, "noise", "'psi=0.1'", "OUTPUT=STD,... with OUTPUT one of u"),
        ({"noise": "loud"}, "noise", "'loud'", "'realistic', a finite number >= 0"),
        ({"noise": {"uu": 0.1}}, "noise.uu", "0.1", "one of the known keys"),
        ({"noise": 1.7e308}, "noise.u", "1.7e+308", "keeps the log within the 1e+09"),
        ({"noise": 5e306}, "noise.u", "5e+306", "keeps the log within the 1e+09"),
        # finite, but a log the reader would refuse
        ({"noise": 1e300}, "noise.u", "1e+300", "a log's cell may hold (at most 2.5e+07"),
        ({"amplitude": {"Y": 1.0}}, "amplitude.Y", "1.0", "one of the known keys X"),
        ({"amplitude": {"X": math.inf}}, "amplitude.X", "inf", "a number in [-1e+09, 1e+09]"),
        # finite, but past what a log's cell holds (a multisine's scaling overflowed)
        (
            {"amplitude": {"X": 1e300}, "excitation": "multisine"},
            "amplitude.X",
            "1e+300",
            "a number in [-1e+09, 1e+09] (N or N m)",
        ),
        ({"substeps": 0}, "substeps", "0", "an integer >= 1"),
        ({"pwm": "yes"}, "pwm", "'yes'", "true or false"),
    ],
)
def test_experiment_options_are_refused(kw, field, value, expected):
    refused(lambda: sysid.experiment("surge", **{"duration": 5, **kw}), field, value, expected)


def test_model_name_is_refused():
    refused(lambda: sysid.experiment("swim"), "model", "'swim'", "one of 'surge', 'heave'")


def test_table1_options_are_refused():
    refused(lambda: sysid.reproduce_table1(hold="middle"), "hold", "'middle'", "one of 'final'")
    refused(lambda: sysid.reproduce_table1(seed=-1), "seed", "-1", "an integer >= 0")
    refused(lambda: sysid.reproduce_table1(models=["swim"]), "model", "'swim'", "one of")


# ------------------------------------------------------------------ estimator options
@pytest.mark.parametrize(
    "kw, field, value, expected",
    [
        ({"method": "ols"}, "method", "'ols'", "one of 'sim', 'pem', 'both'"),
        ({"free": ["N_r"]}, "free", "['N_r']", "each a parameter of model surge (X_u,"),
        ({"free": []}, "free", "[]", "a non-empty list"),
        ({"free": "X_u"}, "free", "'X_u'", "a non-empty list"),
        ({"free": ["X_u", "X_u"]}, "free", "['X_u', 'X_u']", "distinct items"),
        ({"initial": {"N_r": 1.0}}, "initial.N_r", "1.0", "one of the known keys X_u"),
        ({"initial": {"X_u": math.nan}}, "initial.X_u", "nan", "a finite number"),
        ({"initial": {"X_u": "-5"}}, "initial.X_u", "'-5'", "a finite number"),
        ({"initial": {"X_u": -1e200}}, "initial.X_u", "-1e+200", "magnitude <= 1e+09"),
        ({"initial": {"m": 0.0}}, "initial.m", "0.0", "a number in (0, 1e+09] (kg)"),
        # a start whose effective mass is 0: refused before the fit, not warned after it
        ({"initial": {"X_udot": 10.0}}, "effective m - X_udot", "0.0", "a non-zero effective"),
        ({"bounds": {"X_uu": (0, 1)}}, "bounds.X_uu", "(0, 1)", "one of the known keys X_u"),
        ({"bounds": {"X_u": (-1, -9)}}, "bounds.X_u", "(-1, -9)", "lower < upper"),
        ({"bounds": {"X_u": (math.nan, 1)}}, "bounds.X_u", "(nan, 1)", "a list of 2 numbers"),
        # wholly past a vehicle's numbers: it was held to the empty range [-1e9, -1e9]
        (
            {"bounds": {"X_u": (-1e10, -1e9)}},
            "bounds.X_u",
            "(-10000000000.0, -1000000000.0)",
            "a range that overlaps a vehicle's numbers, [-1e+09, 1e+09]",
        ),
        ({"bounds": {"X_u": (0, 1)}}, "initial.X_u", "-5.0", "within its bounds [0, 1]"),
        ({"horizon": 0}, "horizon", "0", "an integer >= 1"),
        ({"horizon": 500, "method": "pem"}, "horizon", "500", "at most 120"),
        ({"noise_std": 0.0}, "noise_std", "0.0", "a number in [1e-12, 1e+09]"),
        ({"noise_std": {"u": -1}}, "noise_std.u", "-1", "a number in [1e-12, 1e+09]"),
        # weights of 1e-300 underflowed the covariance (numpy warnings, NaN intervals)
        ({"noise_std": 1e300}, "noise_std", "1e+300", "a number in [1e-12, 1e+09]"),
    ],
)
def test_identify_options_are_refused(surge, kw, field, value, expected):
    refused(lambda: sysid.identify([surge], "surge", **kw), field, value, expected)


def test_bounds_past_a_vehicles_range_are_its_range(surge):
    """Bounds of +-1e300 (open, in effect) let the fit wander where the dynamics overflow;
    they are held to a vehicle's range (its numbers' magnitude <= 1e9), without a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wide = sysid.identify([surge], "surge", bounds={"X_u": (-1e300, 1e300)}, physical=False)
    est = sysid.identify([surge], "surge", physical=False)
    w, e = wide["estimates"], est["estimates"]
    w, e = (w.get("sim", w), e.get("sim", e))  # per method where there are several
    assert w["X_u"] == pytest.approx(e["X_u"], rel=1e-6)
    assert not any(wide["warnings"].values())


def test_estimator_options_are_refused(surge):
    est = sysid.SimulationErrorEstimator("surge", initial_state="guess")
    refused(lambda: est.fit(surge), "initial_state", "'guess'", "one of 'estimate'")
    est = sysid.SimulationErrorEstimator("surge", max_nfev=0)
    refused(lambda: est.fit(surge), "max_nfev", "0", "an integer >= 1")
    est = sysid.SimulationErrorEstimator("surge")
    refused(lambda: est.fit([]), "experiments", "[]", "a non-empty list")
    refused(lambda: est.score(surge), "SimulationErrorEstimator.estimates_", "<missing>", "fit")


# ------------------------------------------------------------------ loading options
def test_max_gap_dt_and_min_samples_are_refused(tmp_path):
    f = _log(tmp_path, _rows())
    refused(lambda: sysid.load_experiment(f, max_gap=-5), "max_gap", "-5", "a finite number > 0")
    refused(lambda: sysid.load_experiment(f, dt=0.0), "dt", "0.0", "a finite number > 0 (s)")
    refused(lambda: sysid.load_experiment(f, gap_factor=0.5), "gap_factor", "0.5", ">= 1")
    refused(lambda: sysid.load_experiment(f, min_samples=1), "min_samples", "1", ">= 2")
    refused(lambda: sysid.load_experiment(f, outputs=["speed"]), "outputs", "['speed']", "one of")


def test_a_grid_interval_with_too_few_samples_is_refused(tmp_path):
    """A 30 s log on a 50 s grid: fewer than the minimum samples, an option error."""
    f = _log(tmp_path, _rows(31, dt=1.0))
    msg = refused(lambda: sysid.load_experiment(f, dt=50), "dt", "50", "at least 20 (min_samples)")
    assert "over the 30 s the files share" in msg
    with pytest.raises(ValidationError) as info:
        sysid.load_experiment(f, dt=50)
    assert not isinstance(info.value, LogError)  # the option is wrong, not the log


@pytest.mark.parametrize(
    "spec, source, field, value, expected",
    [
        ("u=speed", "--map 'u=speed': ", "field", "'speed'", "one of 'time', 'time_s'"),
        (
            "u=u*0",
            "--map 'u=u*0': ",
            "factor",
            "0.0",
            "a non-zero finite number",
        ),
        ("u=u*x", "--map 'u=u*x': ", "factor", "'x'", "a non-zero finite number"),
        ("t=time*2", "--map 't=time*2': ", "factor", "2.0", "none: a time column"),
        ("speed", "", "--map", "'speed'", "[FILE:]COLUMN=FIELD[*FACTOR]"),
    ],
)
def test_map_rules_are_refused(spec, source, field, value, expected):
    msg = refused(lambda: sysid.parse_map([spec]), field, value, expected)
    assert msg.startswith(f"{source}{field} = ")


def test_a_map_to_a_column_that_is_not_there(tmp_path):
    f = _log(tmp_path, _rows())
    msg = refused(
        lambda: sysid.load_experiment(f, ["speed=u"]),
        "column",
        "'speed'",
        "a column of the header of log.csv (time, X, u)",
        cls=LogError,
    )
    assert msg.startswith(f"{f}: --map 'speed=u': ")


@pytest.mark.parametrize(
    "rules, field, value",
    [
        (["speed=u", "u=u"], "u", "('speed', 'u')"),
        (["t2=time", "time=time"], "time", "('t2', 'time')"),
        (["t2=time_s", "time=time_ns"], "time", "('t2', 'time')"),
    ],
)
def test_a_field_given_by_two_columns_of_one_file(tmp_path, rules, field, value):
    """Two rules giving one field from two columns of a file: refused, not the last one
    taken (a repeated rule for the same column stays accepted)."""
    rows = [f"{r},{0.02 * k:.2f},{0.01 * k}" for k, r in enumerate(_rows())]
    f = _log(tmp_path, rows, header="time,X,u,t2,speed")
    msg = refused(
        lambda: sysid.load_experiment(f, rules),
        field,
        value,
        f"one column per field ({value[1:-1].replace(', ', ' and ')} both give it: map one",
        cls=LogError,
    )
    assert msg.startswith(f"{f}: --map '{rules[1]}': {field} = ")
    exp = sysid.load_experiment(f, ["speed=u", "speed=u"])
    assert np.allclose(exp[0].outputs["u"], 0.01 * np.arange(30), rtol=0, atol=1e-12)


def test_a_field_given_by_two_files_or_a_column_in_two_files(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    _log(d, _rows(), header="time,X,u", name="a.csv")
    _log(d, _rows(), header="time,speed,u", name="b.csv")
    msg = refused(
        lambda: sysid.load_experiment(d),
        "u",
        "('u', 'u')",
        f"one column per field (column 'u' of {d / 'a.csv'} and 'u' of {d / 'b.csv'}",
        cls=LogError,
    )
    assert msg.startswith(f"{d / 'a.csv'}, {d / 'b.csv'}: u = ")
    refused(
        lambda: sysid.load_experiment(d, ["speed=w", "u=v"]),
        "column",
        "'u'",
        "a column of one file (it is in several): FILE:COLUMN=FIELD says which",
        cls=LogError,
    )


# ------------------------------------------------------------------ the data of a log
@pytest.mark.parametrize("bad, shown", [("1e200", "1e+200"), ("inf", "inf"), ("-inf", "-inf")])
def test_a_huge_or_infinite_value_is_refused_with_row_and_column(tmp_path, bad, shown):
    rows = _rows()
    rows[11] = f"0.22,1.0,{bad}"
    f = _log(tmp_path, rows)
    msg = refused(
        lambda: sysid.load_experiment(f),
        "u[row 12]",
        shown,
        "a finite number of magnitude <= 1e+09",
        cls=LogError,
    )
    assert msg.startswith(f"{f}:13: ")  # the file's line: the header is line 1


def test_a_time_stamp_going_back_names_row_and_value(tmp_path):
    rows = _rows()
    rows[11] = "0.10,1.0,0.11"
    f = _log(tmp_path, rows)
    msg = refused(
        lambda: sysid.load_experiment(f),
        "time[row 12]",
        "0.1",
        "increasing times (after row 11's 0.2)",
        cls=LogError,
    )
    assert msg.startswith(f"{f}:13: ")


def test_a_header_with_a_byte_order_mark_is_read(tmp_path):
    f = tmp_path / "excel.csv"
    f.write_bytes(b"\xef\xbb\xbf" + ("time,X,u\n" + "\n".join(_rows()) + "\n").encode())
    (e,) = sysid.load_experiment(f, outputs=["u"])
    assert e.samples == 30 and e.outputs["u"][-1] == pytest.approx(0.29)


def test_a_log_that_is_not_utf8_names_the_file_and_the_byte(tmp_path):
    f = tmp_path / "latin1.csv"
    text = "# heading in \u00b0\ntime,X,u\n" + "\n".join(_rows()) + "\n"
    f.write_bytes(text.encode("latin-1"))
    at = text.index("\u00b0")
    msg = refused(
        lambda: sysid.load_experiment(f), f"byte {at}", "b'\\xb0'", "UTF-8 text", cls=LogError
    )
    assert msg.startswith(f"{f}:1: ")
    # a byte-order mark before it: positions still count the file's bytes
    f.write_bytes(b"\xef\xbb\xbf" + text.encode("latin-1"))
    refused(lambda: sysid.load_experiment(f), f"byte {at + 3}", "b'\\xb0'", "UTF-8", cls=LogError)


def test_a_missing_log_is_refused(tmp_path):
    missing = tmp_path / "nope.csv"
    refused(
        lambda: sysid.load_experiment(missing), "log", repr(str(missing)), "(not found)", LogError
    )


# ------------------------------------------------------------------ the grey-box model table
def _models_file(tmp_path, old: str, new: str):
    """The packaged model table with the first ``old`` (in the surge table) replaced."""
    text = resources.files("auvtune.data").joinpath("sysid_models.toml").read_text("utf-8")
    assert old in text
    f = tmp_path / "models.toml"
    f.write_text(text.replace(old, new, 1), encoding="utf-8")
    return f


def test_the_packaged_model_table_is_valid():
    models = load_models()
    assert tuple(models) == sysid.model_names()
    assert models["heave"].overrides == {"M_w": 0.0, "Z_q": 0.0}


@pytest.mark.parametrize(
    "old, new, field, value, expected",
    [
        ('inputs = ["X"]', 'inputs = ["Q"]', "surge.inputs", "['Q']", "one of 'X', 'Y'"),
        ('title = "Surge"\n', "", "surge.title", "<missing>", "a non-empty string"),
        ("hold = 4.0", "hold = -1.0", "surge.excitation.hold", "-1.0", "a finite number > 0 (s)"),
        (
            "band = [0.01, 0.5]",
            "band = [0.5, 0.01]",
            "surge.excitation.band",
            "[0.5, 0.01]",
            "strictly increasing",
        ),
        (
            'free = ["X_u", "X_udot"]',
            'free = ["X_u", "N_r"]',
            "surge.free",
            "['X_u', 'N_r']",
            "each one of its parameters (X_u, X_udot, X_uu, X_0)",
        ),
        (
            'outputs = ["u"]',
            'outputs = ["w"]',
            "surge.outputs",
            "['w']",
            "each one of its states (u)",
        ),
        (
            'parameters = ["X_u", "X_udot", "X_uu", "X_0"]',
            'parameters = ["X_u", "X_udot", "m"]',
            "surge.parameters",
            "['X_u', 'X_udot', 'm']",
            "a vehicle field other than m, g",
        ),
        (
            'expr = "m - X_udot"',
            'expr = "m - X_udot()"',
            "surge.combinations[0].expr",
            "'m - X_udot()'",
            "+ - * / of parameter names and numbers (not Call)",
        ),
        (
            'expr = "m - X_udot"',
            'expr = "m - Q_x"',
            "surge.combinations[0].expr",
            "'m - Q_x'",
            "names of vehicle fields or W = m g (not Q_x)",
        ),
        (
            "final = { X_u = -5.0, X_udot = 2.0 }",
            "final = { X_u = -5.0 }",
            "surge.table1.final.X_udot",
            "<missing>",
            "a finite number",
        ),
    ],
)
def test_the_model_table_is_checked(tmp_path, old, new, field, value, expected):
    f = _models_file(tmp_path, old, new)
    msg = refused(lambda: load_models(f), field, value, expected)
    assert msg.startswith(f"{f}: ")


def test_a_model_file_that_is_not_utf8_or_not_toml(tmp_path):
    f = tmp_path / "models.toml"
    f.write_bytes("# mod\u00e8les\n[surge]\n".encode("latin-1"))
    msg = refused(lambda: load_models(f), "byte 5", "b'\\xe8'", "UTF-8 text")
    assert msg.startswith(f"{f}:1: ")
    f.write_text("[surge\n", encoding="utf-8")
    with pytest.raises(ValidationError) as info:
        load_models(f)
    msg = str(info.value)  # tomllib's reason, with its line and column, as the value
    assert msg.startswith(f"{f}: TOML = \"Expected ']' at the end of a table declaration (at")
    assert msg.endswith(": expected valid TOML (malformed TOML)") and "\n" not in msg


# ------------------------------------------------------------------ from the command line
@pytest.fixture(scope="module")
def log_30s(tmp_path_factory):
    f = tmp_path_factory.mktemp("cli") / "surge.csv"
    sysid.write_log(f, sysid.experiment("surge", duration=30, rate=10, seed=2), forces=("X",))
    return f


def test_cli_refusals_are_one_line(tmp_path, capsys, log_30s):
    out = tmp_path / "x.csv"
    code, _, err = run(["experiment", "--model", "surge", "--seed", "-1", "--out", out], capsys)
    one_line_error(code, err, "seed = -1: expected an integer >= 0")
    assert not out.exists()
    code, _, err = run(["identify", log_30s, "--model", "surge", "--max-gap", "-5"], capsys)
    one_line_error(code, err, "max-gap = -5.0: expected", "a finite number > 0 (s)")
    code, _, err = run(["identify", log_30s, "--model", "surge", "--dt", "50"], capsys)
    one_line_error(code, err, "dt = 50.0: expected at least 20 (min_samples)")


# ------------------------------------------------------------------ random options
_JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e300]),
    st.text(max_size=5),
    st.lists(st.floats(-5, 5), max_size=3),
    st.dictionaries(st.sampled_from(["X", "N", "u", "r"]), st.floats(-5, 5), max_size=2),
)


def _or_junk(valid):
    return st.one_of(valid, _JUNK)


_EXPERIMENT = st.fixed_dictionaries(
    {},
    optional={
        "excitation": _or_junk(st.sampled_from(sysid.EXCITATIONS)),
        "duration": _or_junk(st.floats(-1, 4)),  # short: a valid draw simulates quickly
        "rate": _or_junk(st.floats(-5, 40)),
        "noise": _or_junk(
            st.one_of(st.sampled_from(["realistic", "0.01", "u=0.02", "r=-1", "u=x"]), st.floats())
        ),
        "seed": _or_junk(st.integers(-5, 2**70)),
        "amplitude": _or_junk(
            st.dictionaries(st.sampled_from(["X", "N", "Y"]), _JUNK, max_size=2)
        ),
        "pwm": _or_junk(st.booleans()),
        "substeps": _or_junk(st.integers(-1, 4)),
    },
)
_NAMES = st.sampled_from(["X_u", "X_udot", "X_uu", "N_r", "N_rdot", "m"])
_IDENTIFY = st.fixed_dictionaries(
    {},
    optional={
        "method": _or_junk(st.sampled_from(["sim", "pem", "both"])),
        "free": _or_junk(st.lists(_or_junk(_NAMES), max_size=3)),
        "bounds": _or_junk(
            st.dictionaries(_NAMES, _or_junk(st.tuples(st.floats(-30, 30), st.floats(-30, 30))))
        ),
        "initial": _or_junk(st.dictionaries(_NAMES, _or_junk(st.floats(-30, 30)), max_size=2)),
        "horizon": _or_junk(st.integers(-1, 200)),
        "noise_std": _or_junk(st.one_of(st.sampled_from(["realistic", "u=0.01"]), st.floats())),
    },
)
_FEW = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_FEW
@given(model=_or_junk(st.sampled_from(["surge", "yaw"])), kw=_EXPERIMENT)
def test_random_experiment_options_raise_only_validation_errors(model, kw):
    try:
        e = sysid.experiment(model, **kw)
    except ValidationError:
        return
    e.check()


@pytest.fixture(scope="module")
def short_surge():
    return sysid.experiment("surge", duration=4, rate=20, seed=3)


@_FEW
@given(kw=_IDENTIFY)
def test_random_identify_options_raise_only_validation_errors(short_surge, kw):
    try:
        res = sysid.identify([short_surge], "surge", **kw)
    except ValidationError:
        return
    assert set(res["estimates"]) == set(res["methods"])


def test_an_added_mass_ten_times_the_rigid_bodys_is_warned_of():
    """Only a freed axis, only a positive effective mass past ten times the rigid body's."""
    from auvtune.sysid.estimators import _large_added_masses

    v = at.default_vehicle().replace(Z_wdot=-600.0, N_rdot=-0.1, X_udot=-95.0)
    got = _large_added_masses(v, ["Z_wdot", "N_rdot", "X_udot", "Z_w"])
    assert [w.split(" = ")[0] for w in got] == ["m - Z_wdot", "m - X_udot"]
    assert "61 times the rigid body's m = 10" in got[0]
    assert _large_added_masses(v, ["Z_w", "N_r"]) == []  # not freed: not this fit's doing
    paper = at.default_vehicle()  # negative effective inertias: not "large"
    assert _large_added_masses(paper, ["K_pdot", "M_qdot", "N_rdot"]) == []


def test_a_fit_worse_than_the_mean_is_said_to_be_no_fit():
    """Surge damping held a hundred times too strong: the simulated speed stays near 0, the
    fit is below 0 %, and the estimator says the model does not describe the log."""
    e = sysid.experiment("surge", duration=20, rate=20, seed=1, excitation="steps")
    r = sysid.identify(
        [e],
        "surge",
        method="sim",
        free=["X_u"],
        bounds={"X_u": (-400, -300)},
        initial={"X_u": -350},
    )
    assert r["fit"]["sim"]["u"] < 0
    assert any("worse than a constant at the mean" in w for w in r["warnings"]["sim"])
    good = sysid.identify([e], "surge", method="sim", free=["X_u"])
    assert not any("worse than a constant" in w for w in good["warnings"]["sim"])
