"""Resource limits: what one command may allocate, checked before it allocates.

A command sizes its arrays from its input: a reference of ``duration / dt``
samples, a sweep of candidates x samples x scenarios, the time span of a log.
Before allocating, it passes the arrays it is about to create (name, shape,
dtype) to :func:`preflight`, which refuses them over a limit in one line: what
would be allocated (GiB and the counts), the limit, and a feasible alternative
(a coarser ``dt``, a shorter duration, fewer scenarios).

Limits (defaults; an environment variable overrides each one):

* samples per signal, :data:`DEFAULT_MAX_SAMPLES` (``AUVTUNE_MAX_SAMPLES``,
  a positive integer);
* memory of one command's arrays, :data:`DEFAULT_MAX_MEMORY`
  (``AUVTUNE_MAX_MEMORY``, bytes, or a number with a unit: ``8GiB``,
  ``512MiB``, ``2e9``, ``3G``).

The variables are read at every check, so a test or a shell may change them
between calls.

:class:`BoundedCache` keeps results a command computes again and again (a smoothed
reference, a scenario set's series) within a memory bound of its own.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import re
import threading
from collections.abc import Callable, Hashable, Iterable

import numpy as np

from .errors import ValidationError
from .validation import message

#: Samples per signal: 1e7 samples at the default 0.01 s are 28 hours of simulated time.
DEFAULT_MAX_SAMPLES = 10_000_000
#: Memory of the arrays one command allocates: a quarter of a 16 GiB workstation.
DEFAULT_MAX_MEMORY = 4 * 2**30
ENV_MAX_SAMPLES = "AUVTUNE_MAX_SAMPLES"
ENV_MAX_MEMORY = "AUVTUNE_MAX_MEMORY"

_UNITS = {
    "": 1,
    "b": 1,
    "k": 10**3,
    "kb": 10**3,
    "kib": 2**10,
    "m": 10**6,
    "mb": 10**6,
    "mib": 2**20,
    "g": 10**9,
    "gb": 10**9,
    "gib": 2**30,
    "t": 10**12,
    "tb": 10**12,
    "tib": 2**40,
}
_SIZE = re.compile(r"\s*([0-9.eE+]+)\s*([A-Za-z]*)\s*")


class ResourceError(ValidationError):
    """A command would allocate more than a resource limit allows (nothing was allocated)."""


@dataclasses.dataclass(frozen=True)
class ArraySpec:
    """An array a command is about to allocate."""

    name: str
    shape: tuple
    dtype: object = np.float64

    @property
    def size(self) -> int:
        """Elements (a Python int: no overflow for any shape)."""
        return math.prod(int(n) for n in self.shape)

    @property
    def nbytes(self) -> int:
        return self.size * np.dtype(self.dtype).itemsize

    def describe(self) -> str:
        dims = " x ".join(count(n) for n in self.shape)
        return f"{self.name} {dims} {np.dtype(self.dtype).name}"


def _env_error(name: str, text: str, expected: str) -> ValidationError:
    err = ValidationError(message(name, text, expected, source="environment"))
    err.field, err.value, err.expected, err.source = name, text, expected, "environment"
    return err


def max_samples() -> int:
    """Samples per signal: ``AUVTUNE_MAX_SAMPLES``, else :data:`DEFAULT_MAX_SAMPLES`."""
    text = os.environ.get(ENV_MAX_SAMPLES, "").strip()
    if not text:
        return DEFAULT_MAX_SAMPLES
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 1 and value == int(value)):
        raise _env_error(ENV_MAX_SAMPLES, text, "a positive integer number of samples")
    return int(value)


def max_memory() -> int:
    """Bytes of one command's arrays: ``AUVTUNE_MAX_MEMORY``, else :data:`DEFAULT_MAX_MEMORY`."""
    text = os.environ.get(ENV_MAX_MEMORY, "").strip()
    if not text:
        return DEFAULT_MAX_MEMORY
    m = _SIZE.fullmatch(text)
    value = math.nan
    if m and m.group(2).lower() in _UNITS:
        try:
            value = float(m.group(1)) * _UNITS[m.group(2).lower()]
        except ValueError:
            pass
    if not (math.isfinite(value) and value >= 1):
        raise _env_error(
            ENV_MAX_MEMORY, text, "a positive number of bytes, or with a unit (8GiB, 512MiB, 2e9)"
        )
    return int(value)


def count(n: float) -> str:
    """``30,000,000,001``; beyond 1e15, ``1.8e+308``: a count that stays short."""
    return f"{int(n):,}" if n < 1e15 else f"{float(n):.3g}"


def human_size(nbytes: float) -> str:
    """``224 GiB``, ``0.5 GiB``, ``894 KiB``: a byte count, three significant digits."""
    for unit, f in (("GiB", 2**30), ("MiB", 2**20)):
        if nbytes >= 0.1 * f:
            return f"{nbytes / f:.3g} {unit}"
    return f"{nbytes / 2**10:.3g} KiB"


def total_bytes(arrays: Iterable[ArraySpec | tuple]) -> int:
    return sum(_spec(a).nbytes for a in arrays)


def _spec(a) -> ArraySpec:
    return a if isinstance(a, ArraySpec) else ArraySpec(*a)


def preflight(
    field: str,
    value,
    arrays: Iterable[ArraySpec | tuple],
    *,
    samples: int | None = None,
    counts: str = "",
    alternative: str | Callable[[int], str] | None = None,
    source: str | None = None,
) -> int:
    """Refuse, before allocating, arrays over the sample or the memory limit.

    Parameters
    ----------
    field, value : str, object
        The option or file field that sizes the arrays, and its value (named
        first in the message).
    arrays : iterable of ArraySpec or (name, shape[, dtype])
        Every array the command is about to allocate at once.
    samples : int, optional
        Samples per signal (``K + 1``), checked against :func:`max_samples`.
    counts : str
        The counts behind the figure (``"4,096 candidates x 3,001 samples x 32
        scenarios"``).
    alternative : str or callable, optional
        A feasible alternative; a callable receives the most samples per signal
        that fit both limits (assuming memory proportional to samples) and
        returns it.
    source : str, optional
        The file the value came from.

    Returns
    -------
    int
        The bytes of the arrays (under the limit).

    Raises
    ------
    ResourceError
        Over a limit: one line with what would be allocated, the limit and the
        alternative.
    ValidationError
        ``AUVTUNE_MAX_SAMPLES`` or ``AUVTUNE_MAX_MEMORY`` is malformed.
    """
    specs = [_spec(a) for a in arrays]
    nbytes = sum(a.nbytes for a in specs)
    s_lim, m_lim = max_samples(), max_memory()
    over_samples = samples is not None and samples > s_lim
    if not over_samples and nbytes <= m_lim:
        return nbytes
    what = counts + ": " if counts else ""
    if over_samples:
        what += f"{count(samples)} samples per signal"
        limit = f"at most {s_lim:,} samples per signal ({ENV_MAX_SAMPLES})"
    else:
        limit = f"at most {human_size(m_lim)} of arrays ({ENV_MAX_MEMORY})"
    largest = max(specs, key=lambda a: a.nbytes, default=None)
    what += f"{', ' if over_samples else ''}{human_size(nbytes)} of arrays"
    if largest is not None and len(specs) > 1:
        what += f", the largest {largest.describe()}"
    elif largest is not None:
        what += f" ({largest.describe()})"
    text = f"{limit}, not {what}; nothing was allocated"
    if callable(alternative):
        fit = s_lim
        if samples is not None and nbytes > 0:
            fit = min(fit, int(samples * m_lim / nbytes))
        alternative = alternative(fit) if fit >= 2 else None
    if alternative:
        text += f". Feasible: {alternative}"
    err = ResourceError(message(field, value, text, source=source))
    err.field, err.value, err.expected, err.source = field, value, text, source
    raise err


def grid_alternative(duration: float, dt: float) -> Callable[[int], str]:
    """The alternative of a time grid: ``a dt of at least X s, or a duration of at most Y s``."""

    def alt(fit: int) -> str:
        return (
            f"a dt of at least {_up(duration / (fit - 1))} s, or a duration of at most "
            f"{_down(dt * (fit - 1))} s"
        )

    return alt


def _up(x: float) -> str:
    """``x`` rounded up to four significant digits (a dt that surely fits)."""
    if x <= 0 or not math.isfinite(x):
        return f"{x:g}"
    e = math.floor(math.log10(x)) - 3
    return f"{math.ceil(x / 10**e) * 10**e:.4g}"


def _down(x: float) -> str:
    """``x`` rounded down to four significant digits (a duration that surely fits)."""
    if x <= 0 or not math.isfinite(x):
        return f"{x:g}"
    e = math.floor(math.log10(x)) - 3
    return f"{math.floor(x / 10**e) * 10**e:.4g}"


class BoundedCache:
    """Values by key, the least recently used dropped once their summed sizes pass ``limit``.

    The memo of pure functions whose results are arrays: whoever stores a value hands
    over its arrays read-only (or never hands them out), so that no caller can change
    what the next one is given. A size is what its user measures (bytes, runs); a value
    larger than the limit on its own is not kept.

    >>> c = BoundedCache(100)
    >>> c.put("a", 1, size=60); c.put("b", 2, size=60)
    >>> c.get("a"), c.get("b"), len(c)
    (None, 2, 1)
    """

    def __init__(self, limit: int):
        self.limit = int(limit)
        self._values: collections.OrderedDict = collections.OrderedDict()
        self._held = 0
        # a dask worker evaluates its tasks in threads of one process
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._values)

    def get(self, key: Hashable):
        """The value stored under ``key`` (now the most recently used), or None."""
        with self._lock:
            hit = self._values.get(key)
            if hit is None:
                return None
            self._values.move_to_end(key)
            return hit[0]

    def put(self, key: Hashable, value, size: float) -> None:
        """Store ``value`` under ``key`` (``size``: its size, in bytes the key's included)."""
        if size > self.limit:
            return
        with self._lock:
            old = self._values.pop(key, None)
            if old is not None:
                self._held -= old[1]
            self._values[key] = (value, size)
            self._held += size
            while self._held > self.limit:
                _, (_, n) = self._values.popitem(last=False)
                self._held -= n

    def clear(self) -> None:
        """Drop every value (a benchmark timing the computation itself)."""
        with self._lock:
            self._values.clear()
            self._held = 0


def read_only(*arrays: np.ndarray) -> None:
    """Mark arrays read-only in place: they are shared through a :class:`BoundedCache`."""
    for a in arrays:
        a.setflags(write=False)
