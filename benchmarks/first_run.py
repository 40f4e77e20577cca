"""Benchmark of what a user waits for at the command line: not a test.

Each command runs in a fresh process, as a user types it, with numba's cache in a
temporary directory (``NUMBA_CACHE_DIR``): first empty (cold: the process compiles
every kernel it uses and writes the cache), then populated (warm: it loads them). The
warm run of the same command is the baseline measured in the same run: cold / warm
is what compiling costs.

* ``auvtune simulate heading --params=-0,-39,-40`` (Table 2's heading optimum: one
  simulation, its table, trajectory.csv and response.png): bar cold <= 8 s;
* ``auvtune reproduce --quick``: bars cold <= 40 s, warm <= 8 s;
* ``auvtune reproduce`` (the README's first command), warm: bar <= 35 s
  (``--skip-full`` leaves it out: it takes about a minute).

Run it on an idle machine: the kernels use both cores, and a cold start is mostly
the compiler on one.

Usage::

    python benchmarks/first_run.py [--skip-full]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe as machine  # noqa: E402

BARS = {
    ("simulate", "cold"): 8.0,
    ("reproduce --quick", "cold"): 40.0,
    ("reproduce --quick", "warm"): 8.0,
    ("reproduce", "warm"): 35.0,
}


def timed(argv: list[str], cache: Path, cwd: Path) -> float:
    """Wall time of ``auvtune ARGV`` in a fresh process with numba's cache in ``cache``."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-c", "import sys; from auvtune.cli import main; sys.exit(main())"]
    t0 = time.perf_counter()
    p = subprocess.run([*cmd, *argv], env=env, cwd=cwd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"auvtune {' '.join(argv)} failed ({p.returncode}):\n{p.stderr}")
    return seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-full", action="store_true", help="leave out the full reproduce")
    a = ap.parse_args(argv)
    print(f"{machine()} at the start (other processes slow a cold start and the kernels)")
    commands = {
        "simulate": ["simulate", "heading", "--params=-0,-39,-40", "--out", "sim"],
        "reproduce --quick": ["reproduce", "--quick", "--out", "quick"],
    }
    if not a.skip_full:
        commands["reproduce"] = ["reproduce", "--out", "full"]
    rows = []
    with tempfile.TemporaryDirectory(prefix="auvtune-first-run-") as tmp:
        work = Path(tmp)
        for name, argv_ in commands.items():
            cache = work / f"cache-{name.replace(' ', '')}"
            times = {}
            for label in ("cold", "warm"):
                if label == "cold" and name == "reproduce":
                    # the full run compiles what --quick compiled: its cold start is not a bar
                    shutil.copytree(work / "cache-reproduce--quick", cache)
                    continue
                shutil.rmtree(work / argv_[-1], ignore_errors=True)
                before = sum(1 for _ in cache.rglob("*.nbi")) if cache.exists() else 0
                times[label] = timed(argv_, cache, work)
                compiled = sum(1 for _ in cache.rglob("*.nbi")) - before
                if label == "warm" and compiled:
                    print(f"note: warm auvtune {name} compiled {compiled} functions more")
            rows.append((name, times))
    print(f"\n{'command':<27}{'cold s':>9}{'warm s':>9}{'cold / warm':>13}")
    for name, t in rows:
        cold = f"{t['cold']:9.1f}" if "cold" in t else f"{'-':>9}"
        ratio = f"{t['cold'] / t['warm']:13.1f}" if "cold" in t else f"{'-':>13}"
        print(f"{'auvtune ' + name:<27}{cold}{t['warm']:9.1f}{ratio}")
    ok = True
    print()
    for name, t in rows:
        for label, secs in t.items():
            bar = BARS.get((name, label))
            if bar is None:
                continue
            passed = secs <= bar
            ok &= passed
            verdict = "PASS" if passed else "FAIL"
            print(f"{verdict}  {label} auvtune {name} <= {bar:g} s  ({secs:.1f} s)")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
