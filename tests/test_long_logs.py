"""Long logs: read in chunks, simulated in windows, with bounded memory and the same results.

The log reader converts a chunk of rows at a time and the estimators give the
engine a window of samples (or a block of one-step predictions) per call. The
tests shrink those sizes until every boundary is crossed many times and check
that nothing changes: the same numbers, the same row named in an error, the
same estimates to the last bit. A memory test bounds what loading a log
allocates (traced by :mod:`tracemalloc`, so not a timing and not flaky).
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from auvtune import sysid
from auvtune.errors import LogError
from auvtune.resources import ResourceError
from auvtune.sysid import estimators, load_experiment, logs

EPOCH_NS = 1_700_000_000_123_456_789


def _log(path, n, *, newline="\n", bad=None):
    """A surge log of ``n`` rows at 50 Hz; ``bad`` = (row, text) puts a non-number in u."""
    rng = np.random.default_rng(1)
    t = np.arange(n) / 50.0
    x = np.where(np.sin(0.7 * t) > 0, 5.0, -5.0)
    u = rng.normal(0, 0.1, n)
    lines = ["# a comment", "time,X,u,note"]
    for i in range(n):
        cell = bad[1] if bad and i == bad[0] else repr(float(u[i]))
        lines.append(f"{float(t[i])!r},{float(x[i])!r},{cell},text {i}")
    path.write_text(newline.join(lines) + newline, encoding="utf-8")
    return t, x, u


@pytest.fixture
def small_chunks(monkeypatch):
    monkeypatch.setattr(logs, "_CHUNK_ROWS", 7)
    monkeypatch.setattr(logs, "_GRID_BLOCK", 11)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_chunked_reading_gives_the_values_of_the_file(tmp_path, monkeypatch, newline):
    t, x, u = _log(tmp_path / "log.csv", 300, newline=newline)
    (whole,) = load_experiment(tmp_path / "log.csv")
    monkeypatch.setattr(logs, "_CHUNK_ROWS", 7)
    monkeypatch.setattr(logs, "_GRID_BLOCK", 11)
    (e,) = load_experiment(tmp_path / "log.csv")
    assert e.samples == 300
    for a, b in [(e.t, whole.t), (e.tau, whole.tau), (e.outputs["u"], whole.outputs["u"])]:
        np.testing.assert_array_equal(a, b)  # chunks change nothing
    # the grid k/50 s is the file's stamps up to rounding: its values, interpolated
    np.testing.assert_allclose(e.outputs["u"], u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(e.tau[:, 0], x)
    np.testing.assert_allclose(e.t, t, rtol=0, atol=1e-12)


def test_a_bad_cell_past_the_first_chunk_is_named_by_its_row_and_line(tmp_path, small_chunks):
    _log(tmp_path / "log.csv", 100, bad=(57, "oops"))
    with pytest.raises(LogError) as info:
        load_experiment(tmp_path / "log.csv")
    # two lines before the data (a comment, the header): data row 58 is file line 60
    text = str(info.value).replace(f"{tmp_path}/", "")
    assert text.startswith("log.csv:60: u[row 58] = 'oops': expected a finite")


def test_a_text_column_nobody_uses_is_not_converted(tmp_path):
    _log(tmp_path / "log.csv", 50)  # the "note" column holds text
    (e,) = load_experiment(tmp_path / "log.csv")
    assert set(e.outputs) == {"u"}


def test_nanosecond_stamps_stay_exact_across_chunks(tmp_path, small_chunks):
    n = 200
    stamps = [EPOCH_NS + 20_000_000 * i + (i % 3) for i in range(n)]
    rows = ["%time,X,u"] + [f"{s},1.0,{0.01 * i!r}" for i, s in enumerate(stamps)]
    (tmp_path / "ros.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    tab = logs.read_table(tmp_path / "ros.csv")
    tab.parse({"%time": "int"})
    assert tab.cells("%time").values.tolist() == stamps
    (e,) = load_experiment(tmp_path / "ros.csv")
    assert e.samples == n


def test_a_nanosecond_stamp_outside_int64_is_refused_with_its_row(tmp_path, small_chunks):
    rows = ["%time,X,u"] + [f"{EPOCH_NS + 20_000_000 * i},1.0,0.0" for i in range(30)]
    rows[25] = f"{2**63},1.0,0.0"
    (tmp_path / "ros.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    with pytest.raises(LogError, match=r"ros.csv:26: %time\[row 25\] = 9223372036854775808"):
        load_experiment(tmp_path / "ros.csv")


def test_an_unclosed_quote_is_one_line(tmp_path):
    rows = ["time,X,u"] + [f"{0.02 * i!r},1.0,0.0" for i in range(30)]
    rows[10] = '0.18,"1.0,0.0'
    (tmp_path / "log.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    with pytest.raises(LogError) as info:
        load_experiment(tmp_path / "log.csv")
    text = str(info.value).replace(f"{tmp_path}/", "")
    assert "\n" not in text and text.startswith("log.csv:31: row 10 = ")


@pytest.mark.slow
def test_loading_allocates_a_few_times_the_file_size(tmp_path):
    path = tmp_path / "log.csv"
    _log(path, 100_000)
    size = path.stat().st_size
    tracemalloc.start()
    try:
        (e,) = load_experiment(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert e.samples == 100_000
    # the experiment itself (t, six forces, u: 64 bytes a sample) is 1.5 times this file
    assert peak < 5 * size, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB log"


# ------------------------------------------------------------------ estimators in windows
def _surge(samples=1501, seed=3):
    return sysid.experiment("surge", duration=(samples - 1) / 50.0, rate=50.0, seed=seed)


@pytest.mark.parametrize(
    "model, method",
    [
        ("surge", "sim"),
        ("surge", "pem"),
        ("heading", "sim"),
        pytest.param("heading", "pem", marks=pytest.mark.slow),
    ],
)
def test_windows_and_blocks_do_not_change_an_estimate(monkeypatch, method, model):
    exps = [
        sysid.experiment(model, duration=20.0, rate=50.0, seed=1),
        sysid.experiment(model, duration=14.0, rate=50.0, seed=2),
    ]
    whole = estimators.make_estimator(method, model).fit(exps)
    monkeypatch.setattr(estimators, "RECORD_BUDGET", 3 * 20 * 331)  # 248 samples x 3 candidates
    monkeypatch.setattr(estimators, "PREDICTION_BLOCK", 997)
    windowed = estimators.make_estimator(method, model).fit(exps)
    assert windowed.n_engine_calls_ > whole.n_engine_calls_
    assert windowed.estimates_ == whole.estimates_  # to the last bit
    assert windowed.std_errors_ == whole.std_errors_
    assert windowed.fit_ == whole.fit_
    for a, b in zip(windowed.simulated_, whole.simulated_):
        for o in a:
            np.testing.assert_array_equal(a[o], b[o])


def test_a_fit_over_the_memory_limit_is_refused_before_it_starts(monkeypatch):
    exp = _surge()
    monkeypatch.setenv("AUVTUNE_MAX_MEMORY", "64KiB")
    with pytest.raises(ResourceError) as info:
        estimators.make_estimator("sim", "surge").fit(exp)
    text = str(info.value)
    assert text.startswith("experiments = '1,501 samples': expected at most")
    assert "nothing was allocated" in text and "Feasible: at most" in text
