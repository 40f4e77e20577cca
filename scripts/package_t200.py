"""Write auvtune's packaged T200 curves from Blue Robotics' measured sheets.

Input: the CSV export of ``T200-Public-Performance-Data-10-20V-September-2019.xlsx``
(one file per sheet, ``t200_<V>v.csv``: pwm_us, rpm, current_A, voltage_V,
power_W, force_kgf, efficiency_g_per_W). Output: ``src/auvtune/data/t200/t200_<V>v.csv``
with a provenance header and the columns ``pwm_us, thrust_kgf, force_kgf_measured,
current_A``.

A thrust curve must be non-decreasing (its inverse gives the command for a thrust).
The measured sheets are not quite: at some voltages a few rows dip by up to 7
grams-force (mostly at full command, where the thruster saturates). ``thrust_kgf``
is the least-squares non-decreasing fit to ``force_kgf`` (isotonic regression): it
equals the measured value wherever the sheet is monotone and pools the rows that are
not; the header lists every changed row and the largest change::

    python scripts/package_t200.py SHEETS  # a folder of the sheets as t200_<V>v.csv
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import isotonic_regression

VOLTAGES = (10, 12, 14, 16, 18, 20)
OUT = Path(__file__).resolve().parent.parent / "src" / "auvtune" / "data" / "t200"


def package(sheet: Path, volts: int) -> str:
    with sheet.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    pwm = np.array([float(r["pwm_us"]) for r in rows])
    force = np.array([float(r["force_kgf"]) for r in rows])
    current = [r["current_A"] for r in rows]
    fit = isotonic_regression(force, increasing=True).x
    changed = np.flatnonzero(np.abs(fit - force) > 0)
    lines = [
        f"# Blue Robotics T200 thruster at {volts} V: ESC PWM input (us) -> bollard thrust (kgf).",
        "# MEASURED: Blue Robotics' 'T200-Public-Performance-Data-10-20V-September-2019.xlsx',",
        f"# sheet '{volts} V' (Basic ESC R3, BLHeli_S 16.6, bollard thrust, 4 us steps), the",
        "# manufacturer's published performance data, linked from the T200 product page.",
        f"# Dead band (zero thrust) {pwm[force == 0].min():g}-{pwm[force == 0].max():g} us;"
        f" full forward {force.max():.4f} kgf ({force.max() * 9.80665:.2f} N),"
        f" full reverse {force.min():.4f} kgf ({force.min() * 9.80665:.2f} N).",
        "# thrust_kgf: force_kgf made non-decreasing by isotonic regression (least squares),",
    ]
    if changed.size:
        where = ", ".join(f"{pwm[i]:g}" for i in changed)
        lines.append(
            f"# which changes {changed.size} rows (PWM {where} us) by at most "
            f"{1000 * np.max(np.abs(fit - force)[changed]):.1f} gf; force_kgf_measured is "
            "the sheet's."
        )
    else:
        lines.append("# which changes nothing here: the sheet is monotone at this voltage.")
    lines.append("pwm_us,thrust_kgf,force_kgf_measured,current_A")
    for p, t, f, c in zip(pwm, fit, force, current):
        lines.append(f"{p:g},{t:.6g},{f:.6g},{c}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sheets", type=Path, help="folder of t200_<V>v.csv sheets")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    for v in VOLTAGES:
        text = package(args.sheets / f"t200_{v}v.csv", v)
        (OUT / f"t200_{v}v.csv").write_text(text, encoding="utf-8")
        print(f"wrote {OUT / f't200_{v}v.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
