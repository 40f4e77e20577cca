"""Thruster curves: ESC PWM command to thrust.

The thrusts f1..f5 of eq. (9) are forces; real logs usually record the PWM pulse
width sent to each ESC instead. A :class:`ThrustCurve` maps one to the other by
linear interpolation in a table of (PWM in microseconds, thrust). The default is
the Blue Robotics T200 at 16 V (``data/t200_16v.csv``); read that file's header
for where its numbers come from (a table constructed from the published
headline figures, not the measured sheet).

Thrust limits and thruster lag (issue 6) belong in this module too; so far it
only converts.
"""

from __future__ import annotations

import dataclasses
import functools
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ValidationError

#: Standard gravity: kilogram-force to newton.
G0 = 9.80665
#: Neutral ESC command (us).
NEUTRAL_PWM = 1500.0


@dataclasses.dataclass(frozen=True)
class ThrustCurve:
    """A monotone PWM -> thrust table.

    Attributes
    ----------
    pwm_us : ndarray
        Strictly increasing pulse widths (microseconds).
    thrust_n : ndarray
        Thrust at each pulse width (N); non-decreasing, zero in the dead band.
    name, source : str
        What the table is and where it came from (the file's header comment).
    """

    pwm_us: np.ndarray
    thrust_n: np.ndarray
    name: str = "thrust curve"
    source: str = ""

    @property
    def pwm_range(self) -> tuple[float, float]:
        return float(self.pwm_us[0]), float(self.pwm_us[-1])

    @property
    def max_forward(self) -> float:
        """Largest thrust (N), at the top of the PWM range."""
        return float(self.thrust_n.max())

    @property
    def max_reverse(self) -> float:
        """Most negative thrust (N)."""
        return float(self.thrust_n.min())

    @property
    def dead_band(self) -> tuple[float, float]:
        """The PWM interval of zero thrust (us)."""
        zero = np.flatnonzero(self.thrust_n == 0.0)
        if zero.size == 0:
            return (NEUTRAL_PWM, NEUTRAL_PWM)
        return float(self.pwm_us[zero[0]]), float(self.pwm_us[zero[-1]])

    def out_of_range(self, pwm) -> np.ndarray:
        """Boolean mask of commands outside the table (no extrapolation is done)."""
        p = np.asarray(pwm, float)
        lo, hi = self.pwm_range
        return ~((p >= lo) & (p <= hi))

    def thrust(self, pwm) -> np.ndarray:
        """Thrust (N) for PWM commands (us), linear between table rows.

        Raises
        ------
        ValidationError
            A command outside the table's range (extrapolating a thruster curve
            would invent thrust the thruster cannot make).
        """
        p = np.asarray(pwm, float)
        bad = self.out_of_range(p)
        if np.any(bad):
            i = int(np.flatnonzero(bad.ravel())[0])
            lo, hi = self.pwm_range
            raise ValidationError(
                f"PWM command [{i}] = {p.ravel()[i]!r} us: expected {lo:g}..{hi:g} us ({self.name})"
            )
        return np.interp(p, self.pwm_us, self.thrust_n)

    def pwm(self, thrust) -> np.ndarray:
        """Inverse: the PWM (us) that gives ``thrust`` (N); 1500 us for zero.

        Thrust beyond the table's limits is clipped to them: the command that
        comes closest.
        """
        f = np.clip(np.asarray(thrust, float), self.max_reverse, self.max_forward)
        lo_db, hi_db = self.dead_band
        fwd = self.pwm_us >= hi_db
        rev = self.pwm_us <= lo_db
        out = np.full(f.shape, NEUTRAL_PWM)
        pos, neg = f > 0, f < 0
        out[pos] = np.interp(f[pos], self.thrust_n[fwd], self.pwm_us[fwd])
        out[neg] = np.interp(f[neg], self.thrust_n[rev], self.pwm_us[rev])
        return out


def load_curve(path: str | Path | None = None) -> ThrustCurve:
    """Read a thrust table: CSV with ``pwm_us`` and ``thrust_kgf`` (or ``thrust_n``) columns.

    Lines starting with ``#`` before the header are the table's documentation
    and are kept as :attr:`ThrustCurve.source`. ``None`` gives the T200 at 16 V.
    """
    if path is None:
        text = resources.files("auvtune.data").joinpath("t200_16v.csv").read_text()
        where = "t200_16v.csv"
    else:
        where = str(path)
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ValidationError(f"thrust curve file '{where}': cannot be read ({exc.strerror})") from None
    comments, rows = [], []
    header = None
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if header is None:
                comments.append(s.lstrip("# "))
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            header = cells
            continue
        rows.append((n, cells))
    if header is None or "pwm_us" not in header or not ({"thrust_kgf", "thrust_n"} & set(header)):
        raise ValidationError(f"{where}: header {header!r}: expected columns pwm_us and thrust_kgf (or thrust_n)")
    ip = header.index("pwm_us")
    kgf = "thrust_kgf" in header
    it = header.index("thrust_kgf" if kgf else "thrust_n")
    pwm, thr = [], []
    for n, cells in rows:
        try:
            pwm.append(float(cells[ip]))
            thr.append(float(cells[it]))
        except (ValueError, IndexError):
            raise ValidationError(f"{where}: line {n} = {','.join(cells)!r}: expected two numbers") from None
    p, f = np.array(pwm), np.array(thr) * (G0 if kgf else 1.0)
    if p.size < 2 or np.any(np.diff(p) <= 0) or not np.all(np.isfinite(p) & np.isfinite(f)):
        raise ValidationError(f"{where}: pwm_us: expected at least two finite, strictly increasing values")
    if np.any(np.diff(f) < 0):
        raise ValidationError(f"{where}: thrust: expected thrust non-decreasing with PWM")
    name = comments[0] if comments else where
    return ThrustCurve(p, f, name=name, source="\n".join(comments))


@functools.lru_cache(maxsize=1)
def t200_16v() -> ThrustCurve:
    """The packaged Blue Robotics T200 curve at 16 V (see the CSV header for its provenance)."""
    return load_curve(None)
