"""Shared checks of the search tests."""

from __future__ import annotations

import numpy as np


def assert_same_trials(a, b):
    """Same candidates and statuses; figures equal to rounding (a candidate's last bit
    can depend on its place in a vectorised batch, and chunks may differ)."""
    ra, rb = list(a.trials()), list(b.trials())
    assert [(t.level, t.index, t.params, t.extras, t.status) for t in ra] == [
        (t.level, t.index, t.params, t.extras, t.status) for t in rb
    ]
    for f in (
        "sae",
        "iae",
        "responsiveness",
        "normalised_responsiveness",
        "thrust_peak",
        "thrust_tv",
        "thrust_int_sq",
        "excluded_samples",
    ):
        x = np.array([getattr(t, f) for t in ra], dtype=float)
        y = np.array([getattr(t, f) for t in rb], dtype=float)
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=0, equal_nan=True, err_msg=f)


def interrupt_at(n: int):
    """A ``progress`` callback that raises KeyboardInterrupt (a Ctrl-C) at its ``n``-th call,
    i.e. after ``n`` chunks are committed."""
    calls = []

    def progress(p):
        calls.append(p.done)
        if len(calls) == n:
            raise KeyboardInterrupt

    return progress


def interrupt_at_instruction(k: int, counter: list):
    """A trace function (``sys.settrace``) that raises KeyboardInterrupt at the k-th
    instruction of Python code the calling thread runs, as a signal handler does: between
    two instructions. ``counter[0]`` counts them."""

    def trace(frame, event, arg):
        frame.f_trace_opcodes = True
        if event == "opcode":
            counter[0] += 1
            if counter[0] == k:
                raise KeyboardInterrupt
        return trace

    return trace


#: The design parameters of the assumption searches' tests (the paper's Table 2 optima, our
#: diving optimum).
EXPLAIN_PARAMS = {
    "surge": [2.0, 40.0],
    "heading": [0.0, -39.0, -40.0],
    "diving": [0.0, -1.5, -1.6, -10.0],
}
#: A small grid of the paper's open assumptions: 16 sets, a second or two.
SMALL_ASSUMPTIONS = {
    "m": [7.5, 10.0],
    "eta": [1.0, 2.0],
    "phi": [1.0],
    "duration": [5.0],
    "amplitude": [1.0],
    "desired": ["paper", "feasible"],
    "epsilon": [0.0],
    "model": ["subsystem"],
    "method": ["euler"],
}


def assumption_grid(values: dict, levels: int = 0) -> dict:
    """A grid of the explain search: ``values``, each first value its default."""
    return {
        "assumptions": values,
        "defaults": {k: v[0] for k, v in values.items()},
        "refine": {"levels": levels},
    }
