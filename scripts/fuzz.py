"""Fuzz auvtune's readers and commands for a given time each; count and keep the crashes.

Runs the targets of ``tests/test_fuzz.py`` (the same strategies the suite runs
with a small budget): for each, inputs are drawn for ``--seconds-per-reader``
seconds and each run is accepted, refused (auvtune's own one-line error) or
crashed (anything else, a timeout included). Prints one line of counts per
target; every crashing input is saved in ``--crashes`` with its traceback::

    python scripts/fuzz.py --seconds-per-reader 600
    python scripts/fuzz.py --seconds-per-reader 60 --targets vehicle,log --crashes out/fuzz

Crashes listed in the test module's ``KNOWN`` (owned by modules being reworked)
are counted apart as "known". The exit code is 1 when a crash is not known.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import sys
import time
import warnings
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, settings

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_fuzz  # noqa: E402  (the strategies live with the suite's fuzz tests)


class _TimeUp(Exception):
    """The target's time is over (stops hypothesis's generation)."""


def _save(folder: Path, target, value, result) -> Path:
    """The crashing input (the file's bytes, or the argument list as JSON) and its traceback."""
    folder.mkdir(parents=True, exist_ok=True)
    raw = value if isinstance(value, bytes) else json.dumps(value, default=repr).encode()
    digest = hashlib.sha1(raw).hexdigest()[:12]
    suffix = Path(target.file).suffix if target.file else ".json"
    path = folder / f"{target.name}-{digest}{suffix}"
    path.write_bytes(raw)
    path.with_suffix(path.suffix + ".txt").write_text(
        f"{target.name}: {result.known or 'not known'}\n\n{result.detail}", encoding="utf-8"
    )
    return path


def fuzz(target, scratch, seconds: float, timeout: float, crashes: Path) -> dict:
    """Run ``target`` on drawn inputs for ``seconds``; return the counts."""
    counts = {"tried": 0, "accepted": 0, "refused": 0, "crashed": 0, "known": 0}
    end = time.monotonic() + seconds

    @settings(
        max_examples=10**9,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(value=target.inputs)
    def one(value):
        if time.monotonic() > end:
            raise _TimeUp
        result = target(value, scratch, timeout=timeout)
        counts["tried"] += 1
        counts[result.kind] += 1
        if result.kind == "crashed":
            counts["known"] += result.known is not None
            _save(crashes, target, value, result)

    try:
        one()
    except _TimeUp:
        pass
    return counts


#: Commands that compile every kernel variant a command target can reach (ideal and
#: realistic thrusters, a current, sensor noise; each subsystem and the open loop).
WARM_UP = [
    [sub, f"--params={params}", *extra]
    for sub, params in [("surge", "2,40"), ("heading", "-0,-39,-40"), ("diving", "0,-1,-2,-3")]
    for extra in ([], ["--thrusters=t200", "--current=0.1,0,0"], ["--method=euler"])
]


def warm_up(scratch) -> float:
    """Compile the kernels before any input is timed: a cold numba compile of the realistic
    kernels takes 20-40 s, which the per-input timeout would count as a hang."""
    start = time.monotonic()
    with scratch.run_dir() as d:
        for argv in WARM_UP:
            test_fuzz.cli(["simulate", *argv, "--duration=1"])
        test_fuzz.cli(["experiment", "--model=surge", "--duration=1", f"--out={d / 'w.csv'}"])
        test_fuzz.cli(["identify", d / "w.csv", "--model=surge"])
    return time.monotonic() - start


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds-per-reader", type=float, default=600.0)
    ap.add_argument(
        "--targets",
        default=",".join(test_fuzz.TARGETS),
        help="comma-separated (default: all: %(default)s)",
    )
    ap.add_argument("--crashes", type=Path, default=Path("fuzz-crashes"))
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per input")
    ap.add_argument(
        "--cold", action="store_true", help="skip the kernel warm-up (a compile then counts)"
    )
    ap.add_argument(
        "--memory-gb",
        type=float,
        default=8.0,
        help="address-space limit: a runaway allocation is a MemoryError, not the OOM killer",
    )
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.targets.split(",") if n.strip()]
    unknown = [n for n in names if n not in test_fuzz.TARGETS]
    if unknown:
        ap.error(
            f"unknown target(s) {', '.join(unknown)}: expected {', '.join(test_fuzz.TARGETS)}"
        )
    limit = int(args.memory_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    warnings.simplefilter("ignore")  # overflow warnings of accepted extreme values
    scratch = test_fuzz.Scratch()
    unknown_crashes = 0
    try:
        if not args.cold:
            print(f"kernels compiled in {warm_up(scratch):.1f} s (untimed)", flush=True)
        for name in names:
            c = fuzz(
                test_fuzz.TARGETS[name],
                scratch,
                args.seconds_per_reader,
                args.timeout,
                args.crashes,
            )
            unknown_crashes += c["crashed"] - c["known"]
            print(
                f"{name:12s} tried {c['tried']:8,d}  accepted {c['accepted']:8,d}  "
                f"refused {c['refused']:8,d}  crashed {c['crashed']:6,d} "
                f"(known {c['known']:,d})",
                flush=True,
            )
    finally:
        scratch.close()
    if unknown_crashes:
        print(f"{unknown_crashes} crash(es) not known: inputs and tracebacks in {args.crashes}")
    return 1 if unknown_crashes else 0


if __name__ == "__main__":
    sys.exit(main())
