"""Shared fixtures of the test suite.

``accuracy`` records the error a numerical check reached against its independent
reference together with the tolerance it was held to; the figures are printed in
pytest's terminal summary ("accuracy reached"), so a run shows how much margin
each check has, not only that it passed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:  # reference_model.py lives next to the tests
    sys.path.insert(0, str(TESTS))

_ACCURACY: list[tuple[str, float, float]] = []


@pytest.fixture(scope="session")
def vehicle():
    """The paper's BlueROV prototype (the default vehicle)."""
    from auvtune.vehicle import default_vehicle

    return default_vehicle()


@pytest.fixture
def accuracy(request):
    """``accuracy(name, error, tol)``: assert ``error <= tol`` and record both for the summary.

    The figures travel in the test's report (``user_properties``), so that the summary has
    them when the tests run in worker processes (pytest-xdist) as well as in this one."""

    def check(name: str, error: float, tol: float) -> float:
        error = float(error)
        request.node.user_properties.append(("accuracy", (name, error, tol)))
        assert np.isfinite(error) and error <= tol, (
            f"{name}: error {error:.3e} > tolerance {tol:.1e}"
        )
        return error

    return check


def pytest_sessionstart(session):
    """With workers (pytest-xdist), have numba compile the common kernels once, here, before
    they start: on an empty cache (a fresh clone, as on CI) each worker and each dask worker
    process would otherwise compile the same kernels at the same time on two cores (a fresh
    clone's suite took 321-336 s with this, 444-475 s without). A warm cache makes this about
    3 s of loading."""
    config = session.config
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    import importlib

    from auvtune import default_vehicle, design_pi, design_smc, simulate_smc, simulate_surge
    from auvtune import reference as R

    rp = importlib.import_module("auvtune.report.reproduce")
    beside = rp._compiling_beside(True)  # the combined vehicle's and the realistic kernels
    v = default_vehicle()
    simulate_surge(v, design_pi(v, 2.0, 40.0), R.schedule("surge"))
    for sub, params in (("heading", [[0, -39, -40]]), ("diving", [[0, -1, -2, -2.5]])):
        simulate_smc(v, design_smc(v, sub, params), R.schedule(sub))
    if beside is not None:
        beside.join(600)


def pytest_runtest_logreport(report):
    if report.when == "call":
        _ACCURACY.extend(tuple(v) for k, v in report.user_properties if k == "accuracy")


def pytest_terminal_summary(terminalreporter):
    if not _ACCURACY:
        return
    tr = terminalreporter
    tr.section("accuracy reached (error vs independent reference, tolerance)")
    for name, err, tol in _ACCURACY:
        tr.write_line(f"{name:<68} {err:10.3e}  (tol {tol:.0e})")
