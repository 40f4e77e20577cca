"""Input files as text: UTF-8 (a byte-order mark accepted), TOML parsed, errors in one line.

Every file a user gives auvtune (vehicle, study, scenario, thruster, model and
waypoint TOML files, logs, curves, disturbance tables) is read here, so that a
missing, unreadable or mis-encoded file is refused the same way everywhere; so
are auvtune's own data files (:func:`packaged_text`), whatever the locale::

    vehicle file = 'v.toml': expected an existing TOML file (not found)
    v.toml:3: byte 41 = b'\\xb0': expected UTF-8 text (save the file as UTF-8)
    v.toml: TOML = 'Expected '=' after a key (at line 2, column 5)': expected valid TOML

A spreadsheet saving "CSV UTF-8" writes a byte-order mark before the header; a
file in another encoding (a Latin-1 degree sign in a column name) is refused
naming the file, the line and the byte, not with a traceback.
"""

from __future__ import annotations

import codecs
import os
import stat
import tomllib
from importlib import resources
from pathlib import Path

from .resources import ENV_MAX_MEMORY, human_size, max_memory
from .validation import invalid

#: The package that holds auvtune's own data files (the paper's vehicle, studies, scenarios).
DATA_PACKAGE = "auvtune.data"


def decode(raw: bytes, source: str) -> str:
    """The text of a file's bytes: UTF-8, a leading byte-order mark dropped.

    Raises
    ------
    ValidationError
        ``SOURCE:LINE: byte N = b'\\xff': expected UTF-8 text ...``, N counting
        the file's bytes from 0.
    """
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        # positions of utf-8-sig count from after the mark; the message counts the file's bytes
        at = exc.start + (len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0)
        line = raw.count(b"\n", 0, at) + 1
        bad = raw[at : at + exc.end - exc.start]
        raise invalid(
            f"byte {at}",
            bad,
            "UTF-8 text (save the file as UTF-8)",
            source=f"{source}:{line}",
        ) from None


def _read_at_most(fh, limit: int) -> bytes | None:
    """The file's bytes, or None when it has more than ``limit``. Read a MiB at a time,
    whatever the file says its size is (a device or a /proc file says 0; ``read(n)``
    allocates n bytes at once)."""
    st = os.fstat(fh.fileno())
    if stat.S_ISREG(st.st_mode) and st.st_size > limit:
        return None
    parts, got = [], 0
    while got <= limit:
        part = fh.read(min(2**20, limit + 1 - got))
        if not part:
            break
        parts.append(part)
        got += len(part)
    return None if got > limit else b"".join(parts)


def read_text(path, what: str, expected: str) -> str:
    """The text of the file ``path`` (:func:`decode`); ``what`` and ``expected`` name it.

    Raises
    ------
    ValidationError
        ``WHAT = 'PATH': expected EXPECTED (not found)``, unreadable, or not UTF-8.
    """
    p = Path(path)
    # parsing holds several times the text in memory; a device such as /dev/zero never ends
    limit = max(max_memory() // 8, 1)
    try:
        with p.open("rb") as fh:
            raw = _read_at_most(fh, limit)
    except FileNotFoundError:
        raise invalid(what, str(p), f"{expected} (not found)") from None
    except (OSError, ValueError) as exc:  # a directory, no permission, a NUL in the name
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise invalid(what, str(p), f"{expected} (cannot be read: {reason})") from None
    if raw is None:
        raise invalid(
            what,
            str(p),
            f"{expected} of at most {human_size(limit)} "
            f"(an eighth of {ENV_MAX_MEMORY}: its text is parsed in memory)",
        )
    return decode(raw, str(p))


def read_toml(path, what: str, expected: str = "an existing TOML file") -> dict:
    """Read a TOML input file (:func:`read_text`, then :mod:`tomllib`).

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for the message (``"vehicle file"``, ``"study file"``...).
    expected : str
        What a missing file should have been.

    Raises
    ------
    ValidationError
        One line: the file not found, unreadable, not UTF-8, or not valid TOML (with
        tomllib's line and column).
    """
    text = read_text(path, what, expected)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise invalid("TOML", str(exc), "valid TOML (malformed TOML)", source=str(path)) from None
    except ValueError as exc:  # valid syntax Python cannot hold: an integer of 4,300+ digits
        raise invalid(
            "TOML", str(exc).split(";")[0], "values Python can read", source=str(path)
        ) from None
    except RecursionError:
        raise invalid(
            "TOML", "arrays or tables nested too deeply", "valid TOML", source=str(path)
        ) from None


def packaged_text(name: str) -> str:
    """The text of one of auvtune's own data files, e.g. ``"studies/heading.toml"`` (UTF-8)."""
    ref = resources.files(DATA_PACKAGE)
    for part in name.split("/"):
        ref = ref.joinpath(part)
    return decode(ref.read_bytes(), name)


def packaged_toml(name: str) -> dict:
    """One of auvtune's own TOML data files, parsed (:func:`packaged_text`)."""
    return tomllib.loads(packaged_text(name))
