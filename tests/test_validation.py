"""Declared validation: every constraint's accepted and refused values, the one message form.

The expected values and descriptions are written out here; the property tests
throw arbitrary values at every kind of constraint: a value is either returned
coerced (and accepted again as it is) or refused with a one-line
:class:`ValidationError` in the documented form, never another exception.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune.errors import LogError, ValidationError
from auvtune.validation import (
    MISSING,
    Array,
    Boolean,
    InstanceOf,
    Integer,
    ListOf,
    NoneOK,
    Options,
    PathLike,
    Real,
    String,
    Table,
    check,
    check_fields,
    describe,
    invalid,
    message,
    resolve_path,
    sourced,
)

#: ``[SOURCE: ]FIELD = VALUE: expected DESCRIPTION``
FORM = re.compile(
    r"^(?:(?P<source>[^=]+?): )?(?P<field>[^=:]+) = (?P<value>.+): expected (?P<exp>.+)$"
)


def refusal(spec, value, field="f", source=None) -> str:
    with pytest.raises(ValidationError) as ei:
        check(field, value, spec, source=source)
    msg = str(ei.value)
    assert "\n" not in msg and FORM.match(msg), msg
    return msg


# ------------------------------------------------------------------------ Real
@pytest.mark.parametrize(
    "value, want",
    [(3, 3.0), (-2.5, -2.5), (np.float32(0.5), 0.5), (np.int64(7), 7.0), (0, 0.0)],
)
def test_real_accepts_numbers_as_float(value, want):
    got = check("x", value, Real())
    assert got == want and type(got) is float


@pytest.mark.parametrize(
    "value",
    [True, False, np.bool_(True), "1.0", None, [1.0], math.nan, math.inf, -math.inf, 10**400],
)
def test_real_refuses_bools_strings_and_non_finite(value):
    msg = refusal(Real(), value, field="surge.X_udot", source="my.toml")
    shown = repr(value) if len(repr(value)) < 100 else repr(value)[:117] + "..."
    assert msg == f"my.toml: surge.X_udot = {shown}: expected a finite number"


def test_real_bounds_in_every_closure():
    cases = {
        "both": ("a number in [0, 1]", [0, 0.5, 1], [-0.1, 1.1]),
        "left": ("a number in [0, 1)", [0, 0.5], [1, -0.1]),
        "right": ("a number in (0, 1]", [0.5, 1], [0, 1.1]),
        "neither": ("a number in (0, 1)", [0.5], [0, 1]),
    }
    for closed, (text, good, bad) in cases.items():
        c = Real(0, 1, closed=closed)
        assert c.describe() == text
        for v in good:
            assert check("p", v, c) == v
        for v in bad:
            assert refusal(c, v, field="p") == f"p = {v!r}: expected {text}"
    assert Real(lo=0, closed="neither").describe() == "a finite number > 0"
    assert Real(lo=0).describe() == "a finite number >= 0"
    assert Real(hi=0, closed="neither").describe() == "a finite number < 0"
    assert Real(hi=2.5).describe() == "a finite number <= 2.5"
    assert Real(lo=0, unit="s").describe() == "a finite number >= 0 (s)"
    assert refusal(Real(lo=0, closed="neither"), 0.0, field="--accuracy") == (
        "--accuracy = 0.0: expected a finite number > 0"
    )


def test_real_without_finite_takes_infinity_but_never_nan_within_bounds():
    c = Real(lo=0, finite=False)
    assert c.describe() == "a number >= 0"
    assert check("f", math.inf, c) == math.inf
    refusal(c, math.nan)
    refusal(c, -math.inf)
    assert math.isnan(check("f", math.nan, Real(finite=False)))


def test_bad_declarations_are_programming_errors_not_validation_errors():
    with pytest.raises(ValueError) as ei:
        Real(closed="open")
    assert not isinstance(ei.value, ValidationError)
    with pytest.raises(TypeError):
        check("x", 1, [Real(), "a number"])
    with pytest.raises(ValueError):
        check_fields({}, {"a": Real()}, required=("b",))
    with pytest.raises(ValueError):
        Array((None, None), monotonic="increasing")


# --------------------------------------------------------------------- Integer
def test_integer_accepts_ints_and_integral_floats():
    assert check("n", 3, Integer()) == 3
    got = check("n", 3.0, Integer(lo=1))
    assert got == 3 and type(got) is int
    assert check("n", np.int32(4), Integer()) == 4
    assert check("n", 10**30, Integer()) == 10**30
    assert Integer().describe() == "an integer"
    assert Integer(lo=1).describe() == "an integer >= 1"
    assert Integer(0, 10).describe() == "an integer in [0, 10]"
    assert Integer(hi=5).describe() == "an integer <= 5"


@pytest.mark.parametrize("value", [3.5, True, "3", math.nan, math.inf, None, 0, [1]])
def test_integer_refuses(value):
    msg = refusal(Integer(lo=1), value, field="uncertainty.samples")
    assert msg == f"uncertainty.samples = {value!r}: expected an integer >= 1"


# ------------------------------------------------------- Boolean, Options, ...
def test_boolean_is_a_real_bool():
    assert check("b", True, Boolean()) is True
    assert check("b", np.bool_(False), Boolean()) is False
    for v in ("no", "true", 0, 1, None):
        assert refusal(Boolean(), v, field="limits") == f"limits = {v!r}: expected true or false"


def test_options_compare_value_and_kind():
    c = Options("rk4", "euler")
    assert c.describe() == "one of 'rk4', 'euler'"
    assert check("method", "euler", c) == "euler"
    assert refusal(c, "RK4", field="method") == "method = 'RK4': expected one of 'rk4', 'euler'"
    refusal(c, np.array(["rk4", "euler"]))  # compared without an ambiguous array truth value
    refusal(Options(1, 2), True)
    refusal(Options(True), 1)
    assert check("x", 2, Options(1.0, 2.0)) == 2.0
    assert Options("t200_16v").describe() == "'t200_16v'"


def test_string_path_table_instance_and_none():
    assert check("s", "", String()) == ""
    assert refusal(String(nonempty=True), "") == "f = '': expected a non-empty string"
    assert refusal(String(), 3) == "f = 3: expected a string"
    assert check("p", "a/b.csv", PathLike()) == Path("a/b.csv")
    assert check("p", Path("c.csv"), PathLike()) == Path("c.csv")
    assert refusal(PathLike(), "") == "f = '': expected a file path"
    assert check("t", {"a": 1}, Table()) == {"a": 1}
    assert refusal(Table(), [1]) == "f = [1]: expected a table"
    assert check("m", 2.0, InstanceOf(float)) == 2.0
    assert InstanceOf(Path).describe() == "a Path" and InstanceOf(int).describe() == "an int"
    assert check("n", None, NoneOK()) is None
    assert check("n", None, [None, String()]) is None
    assert refusal([None, String()], 3) == "f = 3: expected None or a string"


def test_a_domain_description_replaces_the_generated_one():
    c = Options("u", "v", desc="a body axis")
    assert refusal(c, "x", field="axis") == "axis = 'x': expected a body axis"


# ----------------------------------------------------------------------- Array
def test_array_coerces_to_a_float_copy_of_the_right_shape():
    src = np.arange(5.0)
    got = check("a", src, Array((5,)))
    assert got.dtype == np.float64 and np.array_equal(got, src) and got is not src
    got[0] = 99.0
    assert src[0] == 0.0
    assert check("a", [1, 2], Array((-1,))).tolist() == [1.0, 2.0]
    assert check("a", [[1, 2], [3, 4]], Array((None, 2))).shape == (2, 2)
    assert check("a", 2, Array(())).shape == ()


@pytest.mark.parametrize(
    "value",
    [
        [1.0, 2.0],  # wrong length
        [1.0, True, 2.0, 3.0, 4.0],  # a bool in the list
        np.array([True] * 5),
        "12345",
        [1, 2, "3", 4, 5],
        [[1, 2], [3]] * 2 + [1],  # ragged
        [1, 2, math.nan, 4, 5],
        [1, 2, -3, 4, 5],  # below lo
        {"a": 1},
        None,
        np.ones((5, 1)),
        [1j, 0, 0, 0, 0],
    ],
)
def test_array_refuses(value):
    c = Array((5,), lo=0.0, unit="N")
    assert c.describe() == "a list of 5 finite numbers >= 0 (N)"
    refusal(c, value, field="thruster_model.max_forward")


def test_array_size_order_and_descriptions():
    c = Array(min_size=2, monotonic="increasing")
    assert c.describe() == "a list of at least 2 finite numbers, strictly increasing"
    assert check("t", [0, 1, 3], c).tolist() == [0.0, 1.0, 3.0]
    refusal(c, [0.0])
    refusal(c, [0, 1, 1])
    nd = Array(monotonic="non-decreasing")
    assert check("f", [0, 1, 1], nd).tolist() == [0.0, 1.0, 1.0]
    refusal(nd, [1, 0])
    assert Array((3, 3)).describe() == "a 3 x 3 array of finite numbers"
    assert Array((None, 3)).describe() == "a 2-D array of finite numbers of shape (any, 3)"
    assert Array().describe() == "a list of finite numbers"
    assert Array(finite=False, hi=0).describe() == "a list of numbers <= 0"
    assert Array(lo=0, hi=1).describe() == "a list of numbers in [0, 1]"


def test_large_values_are_cut_in_the_message():
    msg = refusal(Array((2,)), list(range(1000)), field="a")
    assert msg.startswith("a = [0, 1, 2") and "..." in msg and len(msg) < 200
    msg = refusal(Array((2,)), np.zeros((50, 50)), field="a")
    assert "a = <array of shape (50, 50)>: expected a list of 2 finite numbers" == msg


# ---------------------------------------------------------------------- ListOf
def test_list_of_items():
    c = ListOf(Options("X", "Z", "N"), length=3, unique=True)
    assert c.describe() == "a list of 3 distinct items, each one of 'X', 'Z', 'N'"
    assert check("priority", ["N", "Z", "X"], c) == ("N", "Z", "X")
    for bad in (["N", "X"], ["N", "N", "X"], ["N", "Z", "Y"], "NZX", ("N", "Z", 1)):
        refusal(c, bad, field="priority")
    names = ListOf(String(), nonempty=True)
    assert names.describe() == "a non-empty list of items, each a string"
    assert check("n", ("a",), names) == ("a",)
    refusal(names, [])
    assert check("x", [1, None], ListOf([None, Real()])) == (1.0, None)


# ------------------------------------------------------------- several allowed
def test_a_list_of_constraints_passes_if_any_does_the_first_coerces():
    spec = [Real(lo=0), Array((5,), lo=0)]
    assert check("m", 3, spec) == 3.0
    assert check("m", [1, 2, 3, 4, 5], spec).tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert describe(spec) == "a finite number >= 0 or a list of 5 finite numbers >= 0"
    assert describe([Options("a"), String(), None]) == "'a', a string or None"
    msg = refusal(spec, -1, field="m", source="v.toml")
    assert (
        msg == "v.toml: m = -1: expected a finite number >= 0 or a list of 5 finite numbers >= 0"
    )


# ---------------------------------------------------------------- check_fields
FIELDS = {"samples": Integer(lo=1), "percent": Real(lo=0), "name": String()}


def test_check_fields_returns_the_coerced_present_fields_in_file_order():
    got = check_fields({"percent": 20, "samples": 8.0}, FIELDS, required=("samples",))
    assert got == {"percent": 20.0, "samples": 8} and list(got) == ["percent", "samples"]
    assert type(got["samples"]) is int and type(got["percent"]) is float
    assert check_fields({}, FIELDS) == {}


def test_check_fields_refuses_unknown_keys_listing_the_known_ones():
    with pytest.raises(ValidationError) as ei:
        check_fields({"sample": 3}, FIELDS, source="s.toml", prefix="uncertainty.")
    assert str(ei.value) == (
        "s.toml: uncertainty.sample = 3: expected one of the known keys samples, percent, name"
    )
    got = check_fields({"sample": [3], "samples": 2}, FIELDS, allow_unknown=True)
    assert got == {"sample": [3], "samples": 2}


def test_check_fields_names_the_missing_required_field_after_unknown_ones():
    with pytest.raises(ValidationError) as ei:
        check_fields({"percent": 1}, FIELDS, source="s.toml", required=("samples",))
    assert str(ei.value) == "s.toml: samples = <missing>: expected an integer >= 1"
    assert ei.value.value is MISSING
    with pytest.raises(ValidationError, match="known keys"):
        check_fields({"sampels": 1}, FIELDS, required=("samples",))


def test_check_fields_refuses_a_non_table_and_bad_values():
    with pytest.raises(ValidationError) as ei:
        check_fields([1, 2], FIELDS, source="s.toml", prefix="noise.")
    assert str(ei.value) == "s.toml: noise = [1, 2]: expected a table"
    with pytest.raises(ValidationError) as ei:
        check_fields(3, FIELDS)
    assert str(ei.value) == "top level = 3: expected a table"
    with pytest.raises(ValidationError) as ei:
        check_fields({"samples": 0}, FIELDS, prefix="u.")
    assert str(ei.value) == "u.samples = 0: expected an integer >= 1"


# ------------------------------------------------------- messages and sources
def test_message_form_and_error_attributes():
    assert message("a.b", "x", "a number") == "a.b = 'x': expected a number"
    assert message("a.b", 1, "a string", source="f.toml") == "f.toml: a.b = 1: expected a string"
    assert message("k", "two\nlines", "x") == "k = 'two\\nlines': expected x"
    exc = invalid("lag", -1, "a number >= 0", source="v.toml")
    assert isinstance(exc, ValidationError) and isinstance(exc, ValueError)
    assert (exc.field, exc.value, exc.expected, exc.source) == (
        "lag",
        -1,
        "a number >= 0",
        "v.toml",
    )

    class Odd:
        def __repr__(self):
            raise RuntimeError("no repr")

    assert message("o", Odd(), "x") == "o = <Odd>: expected x"


def test_sourced_names_the_file_once():
    with pytest.raises(ValidationError) as ei, sourced("v.toml"):
        check("thruster_model.lag", -1, Real(lo=0))
    assert str(ei.value) == "v.toml: thruster_model.lag = -1: expected a finite number >= 0"
    assert ei.value.source == "v.toml"
    with pytest.raises(ValidationError) as ei, sourced("outer.toml"):
        check("x", "a", Real(), source="inner.toml")
    assert str(ei.value).startswith("inner.toml: x")
    with pytest.raises(LogError) as ei, sourced("log.csv"):
        raise LogError("column 'u': missing")
    assert str(ei.value) == "log.csv: column 'u': missing"
    with pytest.raises(ValidationError) as ei, sourced(None):
        check("x", "a", Real())
    assert str(ei.value) == "x = 'a': expected a finite number"


def test_resolve_path_relative_to_the_naming_file(tmp_path):
    assert resolve_path("c.csv", tmp_path) == tmp_path / "c.csv"
    assert resolve_path("/abs/c.csv", tmp_path) == Path("/abs/c.csv")
    assert resolve_path("c.csv", None) == Path("c.csv")


# ------------------------------------------------------------ property tests
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
    | st.complex_numbers(allow_nan=True)
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=6)
        | st.tuples(inner, inner)
        | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=20,
) | st.builds(np.array, st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6))
CONSTRAINTS = [
    Real(),
    Real(lo=0, closed="neither", unit="s"),
    Real(-1, 1, closed="left", finite=False),
    Integer(),
    Integer(lo=1, hi=10),
    Boolean(),
    Options("rk4", "euler"),
    Options(1, 2.5, True),
    String(nonempty=True),
    PathLike(),
    Table(),
    InstanceOf(tuple),
    NoneOK(),
    Array(),
    Array((2,), lo=0),
    Array((None, 2), finite=False),
    Array(min_size=2, monotonic="increasing"),
    Array(()),
    ListOf(Options("X", "Z", "N"), length=3, unique=True),
    ListOf([None, Real()], nonempty=True),
    [None, Real(lo=0), Array((3,))],
]


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(VALUES, st.sampled_from(range(len(CONSTRAINTS))))
def test_any_value_passes_coerced_or_is_refused_in_one_line(value, k):
    spec = CONSTRAINTS[k]
    try:
        got = check("field", value, spec, source="src.toml")
    except ValidationError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("src.toml: field = "), msg
        assert msg.endswith(f": expected {describe(spec)}"), msg
        return
    # what passed is accepted again as it is (coercion is idempotent)
    again = check("field", got, spec)
    if isinstance(got, np.ndarray):
        assert np.array_equal(again, got, equal_nan=True) and again.dtype == np.float64
    elif isinstance(got, float) and math.isnan(got):
        assert math.isnan(again)
    else:
        assert again == got and type(again) is type(got)


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["samples", "percent", "name", "other"]), VALUES))
def test_any_table_passes_coerced_or_is_refused_in_one_line(data):
    try:
        got = check_fields(data, FIELDS, source="s.toml", required=("samples",))
    except ValidationError as exc:
        assert "\n" not in str(exc) and FORM.match(str(exc)), str(exc)
        return
    assert "other" not in got and got["samples"] >= 1
