"""The T200 thrust curve: the packaged table, interpolation, inverse, errors."""

from __future__ import annotations

import csv
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune.errors import ValidationError
from auvtune.thrusters import G0, T200_VOLTAGES, load_curve, t200, t200_16v


def _raw_table():
    """The packaged CSV read with the csv module, independently of load_curve."""
    text = resources.files("auvtune.data").joinpath("t200/t200_16v.csv").read_text()
    rows = [
        r
        for r in csv.reader(
            line for line in text.splitlines() if line and not line.startswith("#")
        )
    ]
    assert rows[0][:2] == ["pwm_us", "thrust_kgf"]
    return np.array([[float(a), float(b)] for a, b, *_ in rows[1:]])


SHEETS = Path(__file__).resolve().parents[2] / "shared" / "data" / "t200"


def test_packaged_curve_has_the_manufacturers_headline_figures():
    c = t200_16v()
    # Blue Robotics at 16 V: 5.25 kgf forward, about 4.1 kgf reverse, dead band 1472-1528 us
    assert c.max_forward == pytest.approx(5.24504 * 9.80665, rel=1e-12)
    assert c.max_reverse == pytest.approx(-4.06948 * 9.80665, rel=1e-12)
    assert c.dead_band == (1472.0, 1528.0)
    assert c.pwm_range == (1100.0, 1900.0)
    assert float(c.thrust(1500.0)) == 0.0
    assert "MEASURED" in c.source  # the manufacturer's sheet, not a constructed table


@pytest.mark.parametrize("volts", T200_VOLTAGES)
def test_each_packaged_voltage_is_the_measured_sheet_made_monotone(volts):
    c = t200(volts)
    assert c is t200(volts) and f"{volts} V" in c.name
    assert np.all(np.diff(c.thrust_n) >= 0) and c.pwm_range == (1100.0, 1900.0)
    sheet = SHEETS / f"t200_{volts}v.csv"
    if not sheet.exists():  # a clone without the shared data: the packaged file alone
        return
    with sheet.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    pwm = np.array([float(r["pwm_us"]) for r in rows])
    measured = np.array([float(r["force_kgf"]) for r in rows]) * G0
    np.testing.assert_array_equal(c.pwm_us, pwm)
    # isotonic regression: every row that is in order stays, each run of rows that dips is
    # pooled to its mean (a few rows per sheet, by grams-force)
    changed = np.abs(c.thrust_n - measured) > 1e-9
    assert changed.sum() <= 4 and np.max(np.abs(c.thrust_n - measured)) < 0.01 * G0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], changed.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        assert np.ptp(c.thrust_n[a:b]) < 1e-9  # one value per pooled run
        # the pooled mean, to the file's 6 significant digits
        assert np.mean(c.thrust_n[a:b]) == pytest.approx(np.mean(measured[a:b]), abs=2e-4)


def test_a_voltage_without_a_sheet_is_refused():
    with pytest.raises(ValidationError, match=r"voltage = 15: expected one of 10, 12, 14"):
        t200(15)


def test_thrust_at_table_rows_and_between_them():
    raw = _raw_table()
    c = t200_16v()
    np.testing.assert_allclose(c.thrust(raw[:, 0]), raw[:, 1] * G0, rtol=0, atol=1e-12)
    mid = 0.5 * (raw[:-1, 0] + raw[1:, 0])
    np.testing.assert_allclose(c.thrust(mid), 0.5 * (raw[:-1, 1] + raw[1:, 1]) * G0, atol=1e-12)
    assert np.all(np.diff(c.thrust(np.linspace(1100, 1900, 801))) >= 0)


@settings(max_examples=60, deadline=None)
@given(st.floats(1100, 1900).filter(lambda p: not 1472 <= p <= 1528))
def test_inverse_recovers_the_command_outside_the_dead_band(p):
    c = t200_16v()
    assert float(c.pwm(c.thrust(p))) == pytest.approx(p, abs=1e-6)


def test_inverse_of_zero_is_neutral_and_beyond_limits_is_clipped():
    c = t200_16v()
    assert float(c.pwm(0.0)) == 1500.0
    assert float(c.pwm(1e3)) == 1900.0
    assert float(c.pwm(-1e3)) == 1100.0


def test_out_of_range_commands_are_refused():
    with pytest.raises(
        ValidationError,
        match=r"PWM command \[1\] = 2000\.0: expected a number in \[1100, 1900\] \(us\)",
    ):
        t200_16v().thrust([1500, 2000])


def test_user_curve_in_newton_and_bad_files(tmp_path):
    f = tmp_path / "my.csv"
    f.write_text("# my thruster\npwm_us,thrust_n\n1000,-10\n1500,0\n2000,20\n")
    c = load_curve(f)
    assert float(c.thrust(1750)) == pytest.approx(10.0)
    assert c.name == "my thruster"
    bad = tmp_path / "bad.csv"
    bad.write_text("pwm_us,thrust_n\n1000,5\n1500,0\n")
    with pytest.raises(ValidationError, match="non-decreasing"):
        load_curve(bad)
    bad.write_text("pwm,force\n1,2\n")
    with pytest.raises(ValidationError, match="expected columns pwm_us"):
        load_curve(bad)
