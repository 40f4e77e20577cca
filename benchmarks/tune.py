"""Benchmark of the brute-force tuner: not a test.

Two sweeps end to end, database writes included (SQLite file, the default):

* heading, accuracy 0.1 over 0..-40: 79,800 sets with the required zero,
  3,001 samples each;
* diving, accuracy 0.1 over 0..-10: 161,700 sets.

In the same run, the route a user would otherwise take: Optuna's GridSampler
with SQLite storage and an objective that designs and simulates one candidate
per trial through the engine (a batch of one), timed on a 500-candidate sample
of the same grid and extrapolated linearly to the sweep's size (linear is
generous to Optuna: its GridSampler looks at every finished trial each time).

Numba's cache is warmed first and process start is not counted. The script
prints the candidates/s of each stage (enumeration, design, simulation,
storage) so the slowest one is visible, the heading sweep again with
``prune = 10`` (its time against the full run's, and whether its best 10 are the
full run's), and PASS/FAIL of the bars: heading <= 1.5 s, diving <= 5 s, pruned
heading <= 0.5 s with the same best 10, >= 100x faster than the Optuna route (needs the ``bench``
extra: ``pip install -e .[bench]``; ``--skip-optuna`` times auvtune alone).

Usage::

    python benchmarks/tune.py [--quick] [--optuna-sample 500]

``--quick`` runs a tenth of each sweep (for a smoke test; the bars then do not apply).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe as machine  # noqa: E402

from auvtune import search  # noqa: E402
from auvtune.control import design_smc  # noqa: E402
from auvtune.engine import simulate_smc  # noqa: E402
from auvtune.reference import schedule  # noqa: E402
from auvtune.search.evaluate import forget_same_runs  # noqa: E402
from auvtune.vehicle import default_vehicle  # noqa: E402

BARS = {"heading": 1.5, "diving": 5.0}
SPEEDUP = 100.0
#: heading at accuracy 0.1 with --prune 10: its time (s), and the same best 10 as the full run
PRUNE_K, PRUNE_BAR = 10, 0.5


def warm():
    """Load every compiled kernel once (numba cache), outside the timings."""
    v = default_vehicle()
    for sub, lam in (("heading", [[0, -1, -2]]), ("diving", [[0, -1, -2, -3]])):
        simulate_smc(v, design_smc(v, sub, lam), schedule(sub))


def sweep(sub: str, accuracy: float, rng: tuple[float, float], workdir: Path, quick: bool) -> dict:
    cfg = search.default_config(sub, accuracy=accuracy, range=rng, refine=None)
    db = workdir / f"{sub}.db"
    t0 = time.perf_counter()
    plan = search.make_plan(cfg)
    t1 = time.perf_counter()
    if quick:  # a tenth of the sets: the same code path on a narrower range
        hi = round(rng[1] / math.sqrt(10) / accuracy) * accuracy
        cfg = search.default_config(
            sub, accuracy=accuracy, range=(rng[0], round(hi, 10)), refine=None
        )
        plan = search.make_plan(cfg, calibrate=False)
    forget_same_runs()  # each sweep simulates its own candidates
    study = search.run_study(cfg, db, plan=plan)
    t2 = time.perf_counter()
    s = study.stats
    n = s["evaluated"]
    best = study.best()
    return {
        "sub": sub,
        "candidates": n,
        "preflight_s": t1 - t0,
        "run_s": t2 - t1,
        "total_s": t2 - t0,
        "stages": {
            "enumeration": n / max(s["decode_s"], 1e-9),
            "design": n / max(s["design_s"], 1e-9),
            "simulation": n / max(s["simulate_s"], 1e-9),
            "storage": n / max(s["storage_s"], 1e-9),
        },
        "stage_s": {
            "enumeration": s["decode_s"],
            "design": s["design_s"],
            "simulation": s["simulate_s"],
            "storage": s["storage_s"],
        },
        "db_mb": db.stat().st_size / 1e6
        + sum(p.stat().st_size for p in workdir.glob(f"{sub}.db-*")) / 1e6,
        "best": best.label(study.negative),
        "best_error": best.error,
        "cfg": cfg,
        "top": [(t.level, t.index, t.params, t.error) for t in study.top(PRUNE_K)],
    }


def pruned_heading(full: dict, workdir: Path) -> dict:
    """The heading sweep again with ``prune = PRUNE_K``: its time and whether its best
    PRUNE_K are the full run's, candidate for candidate and bit for bit."""
    cfg = full["cfg"].replace(prune=PRUNE_K)
    t0 = time.perf_counter()
    plan = search.make_plan(cfg)
    forget_same_runs()  # the full run's chunks are not reused: the pruned run simulates
    study = search.run_study(cfg, workdir / "heading-pruned.db", plan=plan)
    secs = time.perf_counter() - t0
    key = [(t.level, t.index, t.params, t.error) for t in study.top(PRUNE_K)]
    return {
        "total_s": secs,
        "same": key == full["top"],
        "pruned": study.counts()["pruned"],
        "candidates": study.counts()["candidates"],
    }


def optuna_route(cfg: search.StudyConfig, n_trials: int, workdir: Path) -> dict:
    """Optuna GridSampler + SQLite storage, one candidate simulated per trial."""
    import optuna

    optuna.logging.set_verbosity(logging.WARNING)
    v = cfg.vehicle
    sub = cfg.subsystem
    ref = schedule(sub)
    values = [float(x) for x in cfg.axes()[0].values() if x != 0]  # the zero is h_1, fixed
    names = cfg.names[1:]
    space = {n: values for n in names}
    lo, hi = min(values), max(values)

    def objective(trial):
        p = [0.0] + [trial.suggest_float(n, lo, hi) for n in names]
        d = design_smc(v, sub, [p])
        r = simulate_smc(v, d, ref, eta=cfg.eta, phi=cfg.phi)
        e = float(r.iae[0])
        return e if math.isfinite(e) else 1e300

    storage = f"sqlite:///{workdir / f'optuna-{sub}.db'}"
    t0 = time.perf_counter()
    study = optuna.create_study(
        storage=storage,
        sampler=optuna.samplers.GridSampler(space, seed=0),
        direction="minimize",
        study_name=sub,
    )
    t1 = time.perf_counter()
    study.optimize(objective, n_trials=n_trials)
    t2 = time.perf_counter()
    return {"setup_s": t1 - t0, "trials": n_trials, "per_trial_s": (t2 - t1) / n_trials}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a tenth of each sweep (smoke test)")
    ap.add_argument(
        "--optuna-sample", type=int, default=500, help="Optuna trials timed (default 500)"
    )
    ap.add_argument("--skip-optuna", action="store_true", help="time auvtune alone")
    a = ap.parse_args(argv)
    print(machine())
    if not a.skip_optuna:
        try:
            import optuna  # noqa: F401
        except ImportError:
            print(
                "benchmarks/tune.py: optuna is not installed: pip install -e .[bench], "
                "or --skip-optuna",
                file=sys.stderr,
            )
            return 2
    warm()
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        runs = [
            sweep("heading", 0.1, (0.0, -40.0), work, a.quick),
            sweep("diving", 0.1, (0.0, -10.0), work, a.quick),
        ]
        print(
            f"{'sweep':<8} {'candidates':>10} {'pre-flight s':>12} {'sweep s':>8} "
            f"{'total s':>8}  {'enumeration/s':>13} {'design/s':>10} {'simulation/s':>12} "
            f"{'storage/s':>10}  db MB"
        )
        for r in runs:
            st = r["stages"]
            print(
                f"{r['sub']:<8} {r['candidates']:>10,} {r['preflight_s']:>12.2f} "
                f"{r['run_s']:>8.2f} {r['total_s']:>8.2f}  {st['enumeration']:>13,.0f} "
                f"{st['design']:>10,.0f} {st['simulation']:>12,.0f} {st['storage']:>10,.0f}"
                f"  {r['db_mb']:.1f}"
            )
            slowest = min(st, key=st.get)
            print(
                f"         slowest stage: {slowest} ({r['stage_s'][slowest]:.2f} s); "
                f"best {r['best']} (integral error {r['best_error']:.6g})"
            )
        p = pruned_heading(runs[0], work)
        p_ok = p["total_s"] <= PRUNE_BAR and p["same"]
        if not a.quick:
            ok &= p_ok
        print(
            f"heading with prune = {PRUNE_K}: {p['total_s']:.2f} s ({p['pruned']:,} of "
            f"{p['candidates']:,} pruned; best {PRUNE_K} {'the same as' if p['same'] else 'NOT'} "
            f"the full run's); full run {runs[0]['total_s']:.2f} s: ratio "
            f"{runs[0]['total_s'] / p['total_s']:.2f}x"
        )
        print(
            f"  {'PASS' if p_ok else 'FAIL'} heading pruned sweep {p['total_s']:.2f} s <= "
            f"{PRUNE_BAR:g} s with the same best {PRUNE_K}"
            + ("  (--quick: bars not applied)" if a.quick else "")
        )
        print()
        for r in runs:
            bar_t = BARS[r["sub"]]
            t_ok = r["total_s"] <= bar_t
            if a.skip_optuna:
                ok &= t_ok or a.quick
                print(
                    f"  {'PASS' if t_ok else 'FAIL'} {r['sub']} sweep {r['total_s']:.2f} s "
                    f"<= {bar_t:g} s (Optuna not timed)"
                )
                continue
            o = optuna_route(r["cfg"], a.optuna_sample, work)
            extrapolated = o["setup_s"] + o["per_trial_s"] * r["candidates"]
            ratio = extrapolated / r["total_s"]
            bar_t = BARS[r["sub"]]
            t_ok = r["total_s"] <= bar_t
            r_ok = ratio >= SPEEDUP
            if not a.quick:
                ok &= t_ok and r_ok
            print(
                f"{r['sub']}: Optuna GridSampler + SQLite, {o['trials']} trials at "
                f"{o['per_trial_s'] * 1e3:.1f} ms ({1 / o['per_trial_s']:,.0f} candidates/s), "
                f"setup {o['setup_s']:.2f} s -> {extrapolated:,.0f} s for {r['candidates']:,}; "
                f"auvtune {r['total_s']:.2f} s: ratio {ratio:,.0f}x"
            )
            if a.quick:
                print(
                    f"  (--quick: bars not applied) time {r['total_s']:.2f} s, "
                    f"speed-up {ratio:,.0f}x"
                )
            else:
                print(
                    f"  {'PASS' if t_ok else 'FAIL'} {r['sub']} sweep {r['total_s']:.2f} s "
                    f"<= {bar_t:g} s"
                )
                print(
                    f"  {'PASS' if r_ok else 'FAIL'} {r['sub']} {ratio:,.0f}x >= {SPEEDUP:g}x "
                    "faster than Optuna"
                )
    print("overall:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
