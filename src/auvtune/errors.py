"""Exception hierarchy of auvtune.

Every error that bad input can cause is an :class:`AuvtuneError`; the CLI turns
each into one line on stderr and exit code 2. They also subclass the matching
built-in so that ``except ValueError`` keeps working for library users.
"""

from __future__ import annotations

import tomllib
from pathlib import Path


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


def read_toml(path, what: str, expected: str = "an existing TOML file") -> dict:
    """Read a TOML input file, turning I/O and syntax problems into one-line errors.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for the message (``"vehicle file"``, ``"study file"``...).
    expected : str
        What a missing file's message asks for instead.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ValidationError(f"{what} '{p}': not found: expected {expected}") from None
    except (OSError, ValueError) as exc:  # ValueError: not UTF-8 text, a NUL in the name
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise ValidationError(
            f"{what} '{p}': cannot be read ({reason}): expected a readable TOML file"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError(f"{p}: malformed TOML ({exc}): expected a valid TOML file") from None
