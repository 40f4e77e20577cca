"""Grids and enumeration by index, checked against itertools.

itertools enumerates the candidates by materialising them; the search never
does. Every unranking here is compared with the itertools sequence (filtered
by a plain Python predicate for the constraint), not with itself.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune import search
from auvtune.errors import GridTooLargeError, ValidationError
from auvtune.search import Axis, ProductSpace, SetSpace


# ------------------------------------------------------------------------ axes
def test_axis_values_follow_table2_direction_and_have_no_float_noise():
    a = Axis(0, -40, 1)
    assert a.n == 41 and a.zero == 0
    assert a.value(np.array([0, 1, 40])).tolist() == [0.0, -1.0, -40.0]
    b = Axis(0, -10, 0.1)
    v = b.values()
    assert len(v) == 101
    assert v[3] == -0.3 and v[-1] == -10.0  # 0.1 * 3 would be 0.30000000000000004
    assert not np.any(np.signbit(v[:1]))  # -0.0 is stored as 0.0
    c = Axis(-5, 5, 2.5)
    assert c.values().tolist() == [-5.0, -2.5, 0.0, 2.5, 5.0] and c.zero == 2
    assert Axis(-1, -40, 1).zero is None


@pytest.mark.parametrize(
    "lo,hi,step,match",
    [
        (0, 0, 1, "empty range"),
        (0, -40, 0, "positive step"),
        (0, -40, -1, "positive step"),
        (0, -40, 0.3, r"does not divide the range 0..-40 .*0\.25 or 0\.4.*0..-39.9"),
        (0, float("nan"), 1, "finite"),
    ],
)
def test_axis_rejects_bad_input_with_one_line(lo, hi, step, match):
    with pytest.raises(ValidationError, match=match) as exc:
        Axis(lo, hi, step, "--range")
    assert "\n" not in str(exc.value)


# ------------------------------------------------------------------ counting
def test_table2_counts_of_model_conventions():
    h = search.default_config("heading").space()
    assert (h.count, h.unconstrained) == (780, 10_660)
    d = search.default_config("diving", accuracy=1, refine=None).space()
    assert (d.count, d.unconstrained) == (120, 330)
    s = search.default_config("surge").space()
    assert s.count == 41 * 41
    literal = search.default_config("diving", refine=None).space()
    # C(10^6, 3) sets of the other three eigenvalues with the zero: ~1.7e17
    assert literal.count == math.comb(1_000_000, 3)
    assert 1.66e17 < literal.count < 1.67e17


# ----------------------------------------------------- unranking vs itertools
def _vals(axis):
    return list(range(axis.n))


@pytest.mark.parametrize("V,k", [(7, 3), (9, 4), (5, 1), (6, 6), (12, 2)])
def test_combinations_unrank_equals_itertools_order(V, k):
    sp = SetSpace(Axis(0, V - 1, 1), k)
    got = sp.unrank(np.arange(sp.count))
    want = np.array(list(itertools.combinations(range(V), k)))
    assert sp.count == len(want)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(sp.rank(want), np.arange(len(want)))


@pytest.mark.parametrize("V,k", [(6, 3), (4, 4), (8, 2)])
def test_multiset_unrank_equals_itertools_order(V, k):
    sp = SetSpace(Axis(0, V - 1, 1), k, repeats=True)
    want = np.array(list(itertools.combinations_with_replacement(range(V), k)))
    np.testing.assert_array_equal(sp.unrank(np.arange(sp.count)), want)
    np.testing.assert_array_equal(sp.rank(want), np.arange(len(want)))


@pytest.mark.parametrize(
    "lo,hi,k,repeats",
    [(0, -8, 3, False), (0, -6, 4, False), (-4, 4, 3, False), (4, -4, 3, True), (0, -5, 3, True)],
)
def test_zero_constrained_sets_equal_filtered_itertools(lo, hi, k, repeats):
    ax = Axis(lo, hi, 1)
    sp = SetSpace(ax, k, repeats=repeats, zero=True)
    gen = itertools.combinations_with_replacement if repeats else itertools.combinations
    want = np.array([c for c in gen(range(ax.n), k) if sum(i == ax.zero for i in c) == 1])
    assert sp.count == len(want)
    np.testing.assert_array_equal(sp.unrank(np.arange(sp.count)), want)
    np.testing.assert_array_equal(sp.rank(want), np.arange(len(want)))


@pytest.mark.parametrize("zero", [False, True])
def test_product_unrank_equals_filtered_itertools_product(zero):
    axes = [Axis(0, -3, 1), Axis(2, -2, 1), Axis(-1, -3, 1), Axis(0, 2, 1)]
    sp = ProductSpace(axes, zero=zero)
    want = [
        t
        for t in itertools.product(*[range(a.n) for a in axes])
        if not zero or sum(a.zero is not None and i == a.zero for i, a in zip(t, axes)) == 1
    ]
    want = np.array(want)
    assert sp.count == len(want)
    np.testing.assert_array_equal(sp.unrank(np.arange(sp.count)), want)
    np.testing.assert_array_equal(sp.rank(want), np.arange(len(want)))


@settings(max_examples=60, deadline=None)
@given(V=st.integers(3, 400), k=st.integers(1, 4), data=st.data())
def test_rank_inverts_unrank_on_random_indices(V, k, data):
    sp = SetSpace(Axis(0, -(V - 1), 1), k, zero=True)
    if sp.count == 0:
        return
    idx = np.array(
        data.draw(st.lists(st.integers(0, sp.count - 1), min_size=1, max_size=20)), np.int64
    )
    rows = sp.unrank(idx)
    assert np.all(np.diff(rows, axis=1) > 0)  # distinct values in grid order
    assert np.all((rows == 0).sum(axis=1) == 1)  # exactly one zero
    np.testing.assert_array_equal(sp.rank(rows), idx)


def test_far_indices_of_a_huge_grid_unrank_without_materialising():
    # heading at accuracy 0.001 over 0..-40: C(40000, 2) ~ 8e8 sets. Any chunk is
    # addressed directly; the last set is the two most negative values.
    cfg = search.default_config("heading", accuracy=0.001)
    sp = cfg.space()
    M = 40_000  # nonzero values
    assert sp.count == math.comb(M, 2)
    params, _ = sp.decode(np.array([0, sp.count - 1]))
    np.testing.assert_array_equal(params, [[0.0, -0.001, -0.002], [0.0, -39.999, -40.0]])
    # independent closed form of the lexicographic rank of a pair (a < b) of the
    # nonzero values: the pairs starting before a, then b's offset after a
    rng = np.random.default_rng(1)
    idx = rng.integers(0, sp.count, 200)
    ix = sp.design.unrank(idx)
    a, b = ix[:, 1] - 1, ix[:, 2] - 1  # positions among the nonzero values
    closed = a * (2 * M - a - 1) // 2 + (b - a - 1)
    np.testing.assert_array_equal(closed, idx)
    p, _ = sp.decode(idx)
    np.testing.assert_allclose(p[:, 1:], -(ix[:, 1:] * 0.001), rtol=0, atol=1e-12)


def test_extras_multiply_the_space_and_decode_in_mixed_radix():
    cfg = search.default_config(
        "heading", accuracy=10, search={"eta": (1, 3, 1), "phi": (0.5, 1, 0.5)}
    )
    sp = cfg.space()
    assert sp.count == 6 * 3 * 2  # C(4, 2) sets x 3 eta x 2 phi
    params, ex = sp.decode(np.arange(sp.count))
    want = [
        (d, e, f)
        for d in itertools.combinations([-10, -20, -30, -40], 2)
        for e in (1, 2, 3)
        for f in (0.5, 1.0)
    ]
    assert [(tuple(p[1:]), e, f) for p, e, f in zip(params.tolist(), ex["eta"], ex["phi"])] == [
        ((float(a), float(b)), float(e), f) for (a, b), e, f in want
    ]


# ----------------------------------------------------------------- config errors
@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(params={"h_h9": (0, -1, 1)}), "unknown parameter"),
        (dict(search={"zeta_s": (0, 1, 1)}), "unknown searched parameter"),
        (dict(enumerate="combinations", params={"h_h1": (0, -4, 1)}), "expected product"),
        (dict(range=(-1, -40)), "does not contain 0"),
        (dict(error="mean"), "expected sum or integral"),
        (dict(phi=0.0), "positive"),
    ],
)
def test_config_errors_name_the_field(kw, match):
    with pytest.raises(ValidationError, match=match):
        search.default_config("heading", **kw)


def test_literal_diving_grid_is_refused_with_the_figures():
    cfg = search.default_config("diving", refine=None)
    with pytest.raises(GridTooLargeError) as exc:
        search.make_plan(cfg, calibrate=False)
    msg = str(exc.value)
    assert "\n" not in msg
    assert "1.67e+17" in msg and "years" in msg and "database" in msg
    assert "--refine 1" in msg  # the feasible alternative
    # the default reaches the same accuracy by refinement and says so
    plan = search.make_plan(search.default_config("diving"), calibrate=False)
    assert [lv.accuracy for lv in plan.levels] == [1.0, 0.1, 0.01, 0.001, 0.0001, 0.00001]
    assert any("refinement" in n and "1.667e+17" in n for n in plan.notes)


def test_max_candidates_limit_is_configurable():
    cfg = search.default_config("heading")
    with pytest.raises(GridTooLargeError, match="exceed --max-candidates = 500"):
        search.make_plan(cfg, max_candidates=500, calibrate=False)
    assert search.make_plan(cfg, max_candidates=780, calibrate=False).candidates == 780


def test_refine_steps_reach_the_accuracy_exactly():
    assert search.refine_steps(1, 1e-5, 10) == [1, 0.1, 0.01, 0.001, 0.0001, 1e-05]
    assert search.refine_steps(1, 0.04, 10) == [1, 0.2, 0.04]
    with pytest.raises(ValidationError, match="multiple of the accuracy"):
        search.refine_steps(1, 0.3, 10)


def test_refinement_window_keeps_exactly_one_zero_and_grid_order():
    cfg = search.default_config("diving", accuracy=0.1, refine=1.0)
    P, X, dropped = search.refine_candidates(cfg, [((0.0, -1.0, -2.0, -10.0), {})], 0.1, 1.0)
    assert len(P) > 0 and dropped > 0
    assert np.all((P == 0).sum(axis=1) == 1)
    assert np.all(np.diff(P, axis=1) < 0)  # distinct, from 0 towards -10
    assert P.min() >= -10 and P.max() <= 0
    assert np.all(np.abs(P * 10 - np.round(P * 10)) < 1e-9)  # on the 0.1 grid
    assert len(np.unique(P, axis=0)) == len(P)
