"""Exception hierarchy of auvtune.

Every error that bad input can cause is an :class:`AuvtuneError`; the CLI turns
each into one line on stderr and exit code 2. They also subclass the matching
built-in so that ``except ValueError`` keeps working for library users.
"""

from __future__ import annotations


class AuvtuneError(Exception):
    """Base class of every error raised deliberately by auvtune."""


class ValidationError(AuvtuneError, ValueError):
    """An input (file, argument, option) is malformed or out of range.

    The message names the field, the value and what was expected
    (``[SOURCE: ]FIELD = VALUE: expected DESCRIPTION``, written by
    :mod:`auvtune.validation`, which also sets the four attributes below on
    the errors it builds; they stay ``None`` on the others).
    """

    field: str | None = None
    value: object = None
    expected: str | None = None
    source: str | None = None


class DesignError(AuvtuneError, ValueError):
    """A controller cannot be designed from the requested parameters."""


class GridTooLargeError(ValidationError):
    """A search grid exceeds the configured candidate limit."""


class StudyMismatchError(ValidationError):
    """A database already holds a different study under the same name."""


class LogError(ValidationError):
    """A measurement log cannot be used (missing column, NaN, bad time stamps)."""
