"""Declared validation: what an input field may hold, stated as data, checked by one function.

Every value a user writes (a key of a vehicle file, a thruster table, a
scenario set, a command-line option) is checked against a *constraint*
declared next to the code that reads it, and every refusal reads the same::

    [SOURCE: ]FIELD = VALUE: expected DESCRIPTION

for instance ``my.toml: surge.X_udot = 'x': expected a finite number`` or
``--accuracy = 0.0: expected a finite number > 0``. The description is written
by the constraint itself, so the message and the check cannot disagree.

Constraints (each coerces what it accepts):

* :class:`Real` -- an int or float, never a bool; returned as ``float``.
* :class:`Integer` -- an int, never a bool; a float is accepted when it is
  integral (``3.0``: JSON and numpy often write counts that way), ``3.5`` is
  not; returned as ``int``.
* :class:`Boolean` -- ``true`` or ``false`` itself (TOML ``"no"`` is a string).
* :class:`Options`, :class:`String`, :class:`PathLike`, :class:`Table`,
  :class:`InstanceOf`, :class:`NoneOK`.
* :class:`Array` -- numbers of a given shape, returned as a float ndarray;
  :class:`ListOf` -- a list whose items each satisfy a constraint (a tuple).

A field may declare a list of constraints: the value passes if any of them
does (the first that accepts it coerces it), as scikit-learn's
``_parameter_constraints``. ``None`` in such a list stands for
:class:`NoneOK`.

>>> check("lag", 1, Real(lo=0, unit="s"))
1.0
>>> check("lag", -1, Real(lo=0, unit="s"), source="v.toml")
Traceback (most recent call last):
...
auvtune.errors.ValidationError: v.toml: lag = -1: expected a finite number >= 0 (s)
>>> check_fields({"n": 3}, {"n": Integer(lo=1), "name": String()}, prefix="set.")
{'n': 3}
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os
import pathlib
import re
from collections.abc import Iterator, Mapping, Sequence

import numpy as np

from .errors import ValidationError

__all__ = [
    "MISSING",
    "Array",
    "Boolean",
    "Constraint",
    "InstanceOf",
    "Integer",
    "ListOf",
    "NoneOK",
    "Options",
    "PathLike",
    "Real",
    "String",
    "Table",
    "check",
    "check_fields",
    "describe",
    "invalid",
    "message",
    "resolve_path",
    "sourced",
]

#: Longest rendering of an offending value in a message (longer ones are cut).
_SHOW_MAX = 120
_CLOSED = ("both", "left", "right", "neither")
# a TOML bare key: shown as it is in a field name; any other key is shown quoted
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


class _Missing:
    """The value of a required field that is absent."""

    def __repr__(self) -> str:
        return "<missing>"


#: Stands for the value of a required field that is absent (shown as ``<missing>``).
MISSING = _Missing()
# What a constraint's _coerce returns for a value it does not accept.
_REFUSED = object()


# ==================================================================== messages
def _show(value) -> str:
    """One line, at most ``_SHOW_MAX`` characters, for the offending value."""
    try:
        if isinstance(value, np.ndarray):
            # a few elements say enough; a large array is not turned into text whole
            text = repr(value.tolist()) if value.size <= 32 else f"<array of shape {value.shape}>"
        else:
            text = repr(value)
    except Exception:  # a value whose repr fails still gets a message
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split("\n"))
    return text if len(text) <= _SHOW_MAX else text[: _SHOW_MAX - 3] + "..."


def message(field: str, value, expected: str, *, source: str | None = None) -> str:
    """The one-line refusal ``[SOURCE: ]FIELD = VALUE: expected DESCRIPTION``.

    Parameters
    ----------
    field : str
        The key or option, with its table path (``"surge.X_udot"``, ``"--dt"``).
    value : object
        The offending value (its ``repr`` is shown, cut to one short line);
        :data:`MISSING` for an absent required field.
    expected : str
        What would have been accepted.
    source : str, optional
        Where the value came from (a file name).
    """
    where = f"{_one_line(source)}: " if source else ""
    return f"{where}{_one_line(field)} = {_show(value)}: expected {_one_line(expected)}"


def _one_line(text: str) -> str:
    return str(text).replace("\r", "\\r").replace("\n", "\\n")


def _key(key) -> str:
    """A table key as it appears in a field name: bare if TOML allows, else quoted."""
    return key if isinstance(key, str) and _BARE_KEY.fullmatch(key) else repr(key)


def _error(cls, field, value, expected, source) -> ValidationError:
    exc = cls(message(field, value, expected, source=source))
    exc.field, exc.value, exc.expected, exc.source = field, value, expected, source
    return exc


def invalid(field: str, value, expected: str, *, source: str | None = None) -> ValidationError:
    """The :class:`~auvtune.errors.ValidationError` for a refused value (to ``raise``).

    For conditions no single constraint states (a relation between fields);
    the message has the form of :func:`message`, and the error keeps
    ``field``, ``value``, ``expected`` and ``source`` as attributes.
    """
    return _error(ValidationError, field, value, expected, source)


@contextlib.contextmanager
def sourced(source: str | None) -> Iterator[None]:
    """Name ``source`` in every refusal raised inside the block that does not name one yet.

    Lets an object validate itself on construction (which knows its fields
    but not the file) while the reader of a file reports where the bad value
    came from.
    """
    try:
        yield
    except ValidationError as exc:
        if not source or exc.source is not None:
            raise
        if exc.field is not None:
            raise _error(type(exc), exc.field, exc.value, exc.expected, source) from None
        text = str(exc)
        if text.startswith(f"{source}:"):
            raise
        raise type(exc)(f"{source}: {text}") from None


# ================================================================ constraints
class Constraint:
    """A condition on one value that coerces what it accepts and describes itself.

    Subclasses define ``_coerce(value)`` (the coerced value, or the private
    refusal marker) and ``_describe()``. ``desc``, when given, replaces the
    description (for a domain name such as ``"a vehicle coefficient"``).
    """

    desc: str | None = None

    def describe(self) -> str:
        """What the constraint accepts, as the end of "expected ..."."""
        return self.desc or self._describe()

    def accepts(self, value) -> bool:
        """Whether ``value`` satisfies the constraint."""
        return _try(self, value) is not _REFUSED

    def _coerce(self, value):  # pragma: no cover - abstract
        raise NotImplementedError

    def _describe(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {self.describe()}>"


def _try(constraint: Constraint, value):
    try:
        return constraint._coerce(value)
    except (TypeError, ValueError, ArithmeticError):
        # a value so odd that the test itself fails (an overflowing int, a broken __eq__)
        return _REFUSED


def _is_number(value) -> bool:
    if type(value) in (float, int):  # the common case, without the slower ABC check
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _bounds_text(lo, hi, closed: str) -> str:
    """``"> 0"``, ``"<= 100"``, ``"in [0, 1)"``; empty without bounds."""
    lo_in, hi_in = closed in ("both", "left"), closed in ("both", "right")
    if lo is not None and hi is not None:
        return f"in {'[' if lo_in else '('}{_fmt(lo)}, {_fmt(hi)}{']' if hi_in else ')'}"
    if lo is not None:
        return f"{'>=' if lo_in else '>'} {_fmt(lo)}"
    if hi is not None:
        return f"{'<=' if hi_in else '<'} {_fmt(hi)}"
    return ""


def _within(x, lo, hi, closed: str):
    """``lo <(=) x <(=) hi``, elementwise for an array (NaN is never within bounds)."""
    if isinstance(x, np.ndarray):
        ok = np.ones(x.shape, bool)
        if lo is not None:
            ok &= (x >= lo) if closed in ("both", "left") else (x > lo)
        if hi is not None:
            ok &= (x <= hi) if closed in ("both", "right") else (x < hi)
        return ok
    if lo is not None and not ((x >= lo) if closed in ("both", "left") else (x > lo)):
        return False
    return hi is None or bool((x <= hi) if closed in ("both", "right") else (x < hi))


def _check_closed(closed: str) -> None:
    if closed not in _CLOSED:
        raise ValueError(f"closed = {closed!r}: expected one of {', '.join(_CLOSED)}")


class Real(Constraint):
    """A real number: an int or float, never a bool; coerced to ``float``.

    Parameters
    ----------
    lo, hi : float, optional
        Bounds; ``closed`` says which are included (``"both"``, ``"left"``,
        ``"right"``, ``"neither"``).
    finite : bool
        Refuse ``nan`` and ``inf`` (bounds refuse ``nan`` in any case).
    unit : str
        Appended to the description (``"a finite number >= 0 (s)"``).
    desc : str, optional
        Replaces the description.
    """

    def __init__(self, lo=None, hi=None, closed="both", finite=True, unit="", desc=None):
        _check_closed(closed)
        self.lo, self.hi, self.closed, self.finite = lo, hi, closed, finite
        self.unit, self.desc = unit, desc

    def _coerce(self, value):
        if not _is_number(value):
            return _REFUSED
        x = float(value)
        if self.finite and not math.isfinite(x):
            return _REFUSED
        if not _within(x, self.lo, self.hi, self.closed):
            return _REFUSED
        return x

    def _noun(self, plural: bool) -> str:
        """The description without its article: ``"finite numbers >= 0"``, ``"number in [0, 1]"``.

        Two bounds imply finite; ``plural`` for the elements of an :class:`Array`.
        """
        noun = "numbers" if plural else "number"
        bounds = _bounds_text(self.lo, self.hi, self.closed)
        two_sided = self.lo is not None and self.hi is not None
        text = f"{'finite ' if self.finite and not two_sided else ''}{noun}"
        text += f" {bounds}" if bounds else ""
        return text + (f" ({self.unit})" if self.unit else "")

    def _describe(self) -> str:
        return "a " + self._noun(plural=False)


#: Largest magnitude of a number auvtune takes from a file or an argument (a vehicle's
#: parameter, a log's cell, a reference value, an input amplitude): products, squares and
#: finite differences of a few of them must stay finite, and well within float64's range.
MAX_MAGNITUDE = 1e9
#: A finite number within :data:`MAX_MAGNITUDE`.
MAGNITUDE = Real(
    lo=-MAX_MAGNITUDE, hi=MAX_MAGNITUDE, desc=f"a finite number of magnitude <= {MAX_MAGNITUDE:g}"
)


class Integer(Constraint):
    """An integer, never a bool; an integral float (``3.0``) is accepted; coerced to ``int``.

    Parameters
    ----------
    lo, hi : int, optional
        Inclusive bounds.
    """

    def __init__(self, lo=None, hi=None, desc=None):
        self.lo, self.hi, self.desc = lo, hi, desc

    def _coerce(self, value):
        if not _is_number(value):
            return _REFUSED
        if isinstance(value, numbers.Integral):
            n = int(value)
        else:
            x = float(value)
            if not (math.isfinite(x) and x.is_integer()):
                return _REFUSED
            n = int(x)
        if not _within(n, self.lo, self.hi, "both"):
            return _REFUSED
        return n

    def _describe(self) -> str:
        bounds = _bounds_text(self.lo, self.hi, "both")
        return "an integer" + (f" {bounds}" if bounds else "")


class Boolean(Constraint):
    """``true`` or ``false`` itself (not ``"no"``, not ``0``)."""

    def __init__(self, desc=None):
        self.desc = desc

    def _coerce(self, value):
        return bool(value) if isinstance(value, (bool, np.bool_)) else _REFUSED

    def _describe(self) -> str:
        return "true or false"


def _same(value, choice) -> bool:
    """Equal and of the same kind (so ``1`` is not ``True`` and an array is not compared)."""
    kinds = (str, bool, numbers.Integral, numbers.Real)
    kind = next((k for k in kinds if isinstance(choice, k)), type(choice))
    if not isinstance(value, kind) or (isinstance(value, bool) != isinstance(choice, bool)):
        return False
    return bool(value == choice)


class Options(Constraint):
    """One of the given values (returned as the declared choice).

    >>> Options("rk4", "euler").describe()
    "one of 'rk4', 'euler'"
    """

    def __init__(self, *choices, desc=None):
        if not choices:
            raise ValueError("Options: expected at least one choice")
        self.choices, self.desc = tuple(choices), desc

    def _coerce(self, value):
        for c in self.choices:
            if _same(value, c):
                return c
        return _REFUSED

    def _describe(self) -> str:
        if len(self.choices) == 1:
            return repr(self.choices[0])
        return "one of " + ", ".join(repr(c) for c in self.choices)


class String(Constraint):
    """A string (``nonempty``: with at least one character)."""

    def __init__(self, nonempty=False, desc=None):
        self.nonempty, self.desc = nonempty, desc

    def _coerce(self, value):
        if not isinstance(value, str) or (self.nonempty and not value):
            return _REFUSED
        return value

    def _describe(self) -> str:
        return "a non-empty string" if self.nonempty else "a string"


class PathLike(Constraint):
    """A file path: a non-empty string or an ``os.PathLike``; coerced to :class:`pathlib.Path`."""

    def __init__(self, desc=None):
        self.desc = desc

    def _coerce(self, value):
        if isinstance(value, str) and value:
            return pathlib.Path(value)
        if isinstance(value, os.PathLike):
            return pathlib.Path(value)
        return _REFUSED

    def _describe(self) -> str:
        return "a file path"


class Table(Constraint):
    """A table (a TOML table, a dict), returned as it is: :func:`check_fields` checks its keys."""

    def __init__(self, desc=None):
        self.desc = desc

    def _coerce(self, value):
        return value if isinstance(value, Mapping) else _REFUSED

    def _describe(self) -> str:
        return "a table"


class InstanceOf(Constraint):
    """An instance of a class (an object built in Python, not read from a file)."""

    def __init__(self, cls: type, desc=None):
        self.cls, self.desc = cls, desc

    def _coerce(self, value):
        return value if isinstance(value, self.cls) else _REFUSED

    def _describe(self) -> str:
        name = self.cls.__name__
        return f"{'an' if name[:1] in 'AEIOUaeiou' else 'a'} {name}"


class NoneOK(Constraint):
    """``None`` (a field that may be left unset); ``None`` in a list of constraints means this."""

    def __init__(self, desc=None):
        self.desc = desc

    def _coerce(self, value):
        return None if value is None else _REFUSED

    def _describe(self) -> str:
        return "None"


def _has_bool(value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return False


class Array(Constraint):
    """Numbers of a given shape (a list, nested for 2-D, a tuple or an ndarray); a float ndarray.

    Parameters
    ----------
    shape : tuple
        Length of each axis; ``None`` or ``-1``: any length. ``()`` is a single number.
    finite : bool
        Refuse ``nan`` and ``inf`` elements.
    lo, hi, closed : optional
        Bounds on every element, as :class:`Real`.
    min_size : int
        Fewest elements.
    monotonic : {None, "increasing", "non-decreasing"}
        Order of a 1-D array (``"increasing"``: strictly).
    unit : str
        Appended to the description.
    copy : bool
        Return a new array (the default), or the value itself when it already is a
        float64 ndarray: for a large array that is checked, not kept.

    Booleans are refused, also inside a list (``[1.0, true]``).
    """

    def __init__(
        self,
        shape=(None,),
        finite=True,
        lo=None,
        hi=None,
        closed="both",
        min_size=0,
        monotonic=None,
        unit="",
        desc=None,
        copy=True,
    ):
        _check_closed(closed)
        if monotonic not in (None, "increasing", "non-decreasing"):
            raise ValueError(f"monotonic = {monotonic!r}: expected increasing or non-decreasing")
        if monotonic is not None and len(shape) != 1:
            raise ValueError("Array: monotonic applies to a 1-D shape")
        self.shape = tuple(None if n is None or n < 0 else int(n) for n in shape)
        self.element = Real(lo=lo, hi=hi, closed=closed, finite=finite, unit=unit)
        self.min_size, self.monotonic, self.desc = min_size, monotonic, desc
        self.copy = bool(copy)

    def _coerce(self, value):
        if isinstance(value, (str, bytes, Mapping)) or _has_bool(value):
            return _REFUSED
        a = np.asarray(value)
        if a.dtype.kind not in "iuf" or a.ndim != len(self.shape):
            return _REFUSED
        if any(n is not None and n != m for n, m in zip(self.shape, a.shape)):
            return _REFUSED
        a = np.array(a, dtype=np.float64) if self.copy else np.asarray(a, dtype=np.float64)
        e = self.element
        if a.size < self.min_size or (e.finite and not np.all(np.isfinite(a))):
            return _REFUSED
        if not np.all(_within(a, e.lo, e.hi, e.closed)):
            return _REFUSED
        step = np.diff(a) if self.monotonic else None
        if self.monotonic == "increasing" and not np.all(step > 0):
            return _REFUSED
        if self.monotonic == "non-decreasing" and not np.all(step >= 0):
            return _REFUSED
        return a

    def _describe(self) -> str:
        elements = self.element._noun(plural=True)
        if self.shape == ():
            return self.element._describe()
        if len(self.shape) == 1:
            n = self.shape[0]
            if n is not None:
                count = f"{n} "
            else:
                count = f"at least {self.min_size} " if self.min_size else ""
            text = f"a list of {count}{elements}"
        elif None not in self.shape:
            text = f"a {' x '.join(map(str, self.shape))} array of {elements}"
        else:
            dims = ", ".join("any" if n is None else str(n) for n in self.shape)
            text = f"a {len(self.shape)}-D array of {elements} of shape ({dims})"
        if self.monotonic == "increasing":
            text += ", strictly increasing"
        elif self.monotonic == "non-decreasing":
            text += ", non-decreasing"
        return text


class ListOf(Constraint):
    """A list (or tuple) whose items each satisfy ``item``; coerced to a tuple of coerced items.

    Parameters
    ----------
    item : constraint or list of constraints
    length : int, optional
        Exact number of items.
    unique : bool
        No item twice.
    nonempty : bool
        At least one item.

    >>> ListOf(Options("X", "Z", "N"), length=3, unique=True).describe()
    "a list of 3 distinct items, each one of 'X', 'Z', 'N'"
    """

    def __init__(self, item, length=None, unique=False, nonempty=False, desc=None):
        self.item = _as_list(item)
        self.length, self.unique, self.nonempty, self.desc = length, unique, nonempty, desc

    def _coerce(self, value):
        if not isinstance(value, (list, tuple)):
            return _REFUSED
        if (self.length is not None and len(value) != self.length) or (
            self.nonempty and not value
        ):
            return _REFUSED
        out = []
        for v in value:
            c = _first(self.item, v)
            if c is _REFUSED:
                return _REFUSED
            out.append(c)
        if self.unique and any(_same(a, b) for i, a in enumerate(out) for b in out[:i]):
            return _REFUSED
        return tuple(out)

    def _describe(self) -> str:
        count = f"{self.length} " if self.length is not None else ""
        kind = "distinct items" if self.unique else "items"
        lead = "a non-empty list" if self.nonempty and self.length is None else "a list"
        return f"{lead} of {count}{kind}, each {describe(self.item)}"


# ==================================================================== checking
ConstraintSpec = Constraint | None | Sequence


def _as_list(spec) -> list[Constraint]:
    items = list(spec) if isinstance(spec, (list, tuple)) else [spec]
    out = []
    for c in items:
        c = NoneOK() if c is None else c
        if not isinstance(c, Constraint):
            raise TypeError(f"{c!r}: expected a validation constraint")
        out.append(c)
    if not out:
        raise ValueError("expected at least one constraint")
    return out


def _first(constraints: list[Constraint], value):
    for c in constraints:
        got = _try(c, value)
        if got is not _REFUSED:
            return got
    return _REFUSED


def describe(spec: ConstraintSpec) -> str:
    """The description of a constraint or a list of them (``"a string or None"``)."""
    # one description for alternatives that read alike (a number either side of 0)
    parts = list(dict.fromkeys(c.describe() for c in _as_list(spec)))
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " or " + parts[-1]


def check(field: str, value, spec: ConstraintSpec, *, source: str | None = None):
    """The value coerced by the first constraint of ``spec`` that accepts it.

    Parameters
    ----------
    field : str
        Name shown in the message (``"surge.X_u"``, ``"--dt"``).
    value : object
    spec : Constraint, None or list of them
        The value must satisfy at least one.
    source : str, optional
        File (or other origin) named at the start of the message.

    Raises
    ------
    ValidationError
        ``[SOURCE: ]FIELD = VALUE: expected DESCRIPTION``, one line.
    """
    constraints = _as_list(spec)
    got = _first(constraints, value)
    if got is _REFUSED:
        raise invalid(field, value, describe(constraints), source=source)
    return got


def check_fields(
    data,
    constraints: Mapping[str, ConstraintSpec],
    *,
    source: str | None = None,
    prefix: str = "",
    required: Sequence[str] = (),
    allow_unknown: bool = False,
) -> dict:
    """Check a table against declared constraints; return its coerced values.

    Parameters
    ----------
    data : dict
        The table (e.g. one section of a TOML file).
    constraints : dict
        Field name -> constraint or list of constraints.
    source : str, optional
        The file, named at the start of every message.
    prefix : str
        Prepended to the field names in messages (``"thruster_model."``).
    required : sequence of str
        Fields that must be present.
    allow_unknown : bool
        Keep keys that are not declared, unchecked, instead of refusing them.

    Returns
    -------
    dict
        The fields present in ``data`` (in its order), each coerced by its
        constraint; absent optional fields are left out (the caller's
        defaults apply).

    Raises
    ------
    ValidationError
        ``data`` is not a table; a key is unknown (the message lists the known
        ones); a required key is missing (its value shown as ``<missing>``);
        a value fails its constraint. The first problem found, in that order.
    """
    for name in required:
        if name not in constraints:
            raise ValueError(f"required field {name!r} has no constraint")
    if not isinstance(data, Mapping):
        raise invalid(prefix.rstrip(".") or "top level", data, "a table", source=source)
    if not allow_unknown:
        for key, value in data.items():
            if key not in constraints:
                raise invalid(
                    f"{prefix}{_key(key)}",
                    value,
                    "one of the known keys " + ", ".join(constraints),
                    source=source,
                )
    for name in required:
        if name not in data:
            raise invalid(f"{prefix}{name}", MISSING, describe(constraints[name]), source=source)
    return {
        key: (
            check(f"{prefix}{key}", value, constraints[key], source=source)
            if key in constraints
            else value
        )
        for key, value in data.items()
    }


# ======================================================================= paths
def resolve_path(path, base) -> pathlib.Path:
    """A path named in a file: relative ones are relative to that file's folder ``base``.

    ``base`` ``None`` (a table built in memory) leaves the path as it is.
    """
    p = pathlib.Path(path)
    return p if base is None or p.is_absolute() else pathlib.Path(base) / p
