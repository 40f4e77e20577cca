"""Benchmark of grey-box identification.

Identifies the diving model (heave + pitch, nonlinear: sin(theta) restoring
moment, z_n_dot = w cos(theta)) from 5 minutes of 50 Hz data (15,001 samples of
w, q, theta, z_n with the stated realistic sensor noise; PRBS on Z and on the
differential vertical thrust M) with both estimators, starting from Table 1's
initial guesses (M_w = 0.01 against the true 0.0001). Budget: 10 s for both.

Prints, per estimator, the wall time, the number of model simulations (work in
full-length simulations of the experiment: finite-difference Jacobian columns
and the k-step predictions are batched engine candidates), the number of
engine calls, the estimates against the truth and the fit. The numba kernels
are compiled (or loaded from the cache) by a warm-up fit that is timed apart.

Usage: ``python benchmarks/sysid.py [--duration 300] [--rate 50] [--seed 0]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe as machine  # noqa: E402

from auvtune import sysid  # noqa: E402

BUDGET_S = 10.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(machine())

    m = sysid.get_model("diving")
    initial = {p: m.table1["initial"][p] for p in m.free}
    t = time.perf_counter()
    warm = sysid.experiment(m, duration=5, rate=args.rate, seed=99)
    for cls in sysid.ESTIMATORS.values():
        cls(m, initial=initial).fit([warm])
    print(f"warm-up (numba compile or cache load, tiny fits): {time.perf_counter() - t:.2f} s")

    exp = sysid.experiment(
        m, duration=args.duration, rate=args.rate, noise="realistic", seed=args.seed
    )
    truth = exp.truth["parameters"]
    print(
        f"data: diving, {exp.samples} samples ({args.duration:g} s at {args.rate:g} Hz), noise "
        + ", ".join(f"{k} {v:.3g}" for k, v in exp.truth["noise_std"].items())
    )
    total = 0.0
    for name, cls in sysid.ESTIMATORS.items():
        t = time.perf_counter()
        est = cls(m, initial=initial).fit([exp])
        dt = time.perf_counter() - t
        total += dt
        print(
            f"\n{name}: {dt:.2f} s, {est.n_simulations_:.0f} model simulations "
            f"({est.n_engine_calls_} engine calls, {est.n_candidates_:,} candidates, "
            f"{est.n_steps_:,} simulated steps), {est.result_.nfev} residual evaluations"
        )
        for p, v in est.estimates_.items():
            se = est.std_errors_[p]
            print(
                f"  {p:8s} {v:12.6g} +- {se:9.2g}   true {truth[p]:<8g} "
                f"({(v - truth[p]) / se:+.1f} se)"
            )
        print("  fit %: " + ", ".join(f"{k} {v:.1f}" for k, v in est.fit_.items()))
        for w in est.warnings_:
            print(f"  warning: {w}")
    verdict = "PASS" if total <= BUDGET_S else "FAIL"
    print(
        f"\nboth estimators: {total:.2f} s (budget {BUDGET_S:g} s, "
        f"{total / BUDGET_S:.2f} of it): {verdict}"
    )


if __name__ == "__main__":
    main()
