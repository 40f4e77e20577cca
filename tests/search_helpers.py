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
