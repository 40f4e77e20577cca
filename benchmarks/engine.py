"""Benchmark of the simulation engine against a vectorised NumPy baseline.

For a batch of candidate designs (``--n``, default 20000) over Table 2's 30 s
schedules at dt = 0.01 s (3001 samples), times

* the heading subsystem (SMC over v, r, psi),
* the diving subsystem (SMC over w, q, theta, z_n; nonlinear: sin theta, cos theta),
* the combined vehicle of Fig. 1 (PI surge + both SMCs, allocation, 6-DOF plant),

with auvtune's engine and, in the same run and on the same candidates, with the
NumPy implementation of ``benchmarks/_numpy_engine.py`` (state arrays (N, n),
a Python loop over time steps, RK4, the same zero-order-hold controllers). It
checks that both give the same IAE, prints candidate-steps per second, the
ratios and PASS/FAIL against the engine's bars, and measures the first call
in a fresh process with an empty and with a populated numba cache. The
same subsystems with 32 scenarios (T200 limits and lag, saturating allocation,
currents, T_loss series, sensor noise shared by all candidates), as
candidate-scenario-steps/s against the nominal engine's candidate-steps/s
(``--skip-scenarios`` leaves it out; :func:`scenario_cases`).

Candidates (realistic sweep members, seeded):

* heading: eigenvalue sets (0, a, b) with a, b distinct values of Table 2's range
  -0..-40 on the coarsest grid (accuracy 1, 0.5, 0.25, ...) that has enough sets;
* diving: sets (0, a, b, c) from the range -0..-10 likewise;
* surge (combined only): (zeta_s, omega_ns) pairs of Table 2's grid 0..40 step 1
  whose discrete-time surge loop is stable (343 of 1681: the rest diverge at
  dt = 0.01, or grow to IAE > 300; a diverged candidate stops early and would
  flatter the figures, a growing one makes the comparison chaotic);
* combined: heading set i, diving set i and a random stable PI pair.

A candidate-step is one sample of one candidate (controller + metrics + one RK4
interval). Engine figures are the best of ``--repeat`` calls after a warm-up
call; NumPy figures are the best of ``--numpy-repeat``. The ``cores`` column
(CPU time / wall time) shows whether other processes shared the machine.

Usage::

    python benchmarks/engine.py               # 20000 candidates
    python benchmarks/engine.py --n 100000 --numpy-n 20000
    python benchmarks/engine.py --skip-numpy --skip-compile
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _numpy_engine as npe  # noqa: E402
from _machine import describe as machine  # noqa: E402

import auvtune as at  # noqa: E402
from auvtune import reference as R  # noqa: E402
from auvtune.engine import CombinedDesign, Settings  # noqa: E402

BARS = {"heading": 2.5e8, "diving": 1.2e8, "combined": 3e7}
RATIO_BAR = 15.0
#: A fresh process with an empty numba cache: import and the first heading simulation (s).
COLD_BAR = 8.0


# ---------------------------------------------------------------------- candidates
def eigen_sets(lo: float, n: int, N: int, rng) -> np.ndarray:
    """N distinct sets (0, a_1..a_{n-1}) of distinct values of -acc..-lo, on the coarsest grid
    that has N."""
    for acc in (1.0, 0.5, 0.25, 0.1, 0.05, 0.025, 0.01):
        m = int(round(lo / acc))
        grid = -acc * np.arange(1, m + 1)
        count = 1
        for j in range(n - 1):
            count = count * (m - j) // (j + 1)
        if count >= N or acc == 0.01:
            break
    if n == 3:
        i, j = np.triu_indices(m, 1)
        combos = np.column_stack([grid[i], grid[j]])
    else:
        i, j, k = np.array(
            [(a, b, c) for a in range(m) for b in range(a + 1, m) for c in range(b + 1, m)]
        ).T
        combos = np.column_stack([grid[i], grid[j], grid[k]])
    pick = rng.choice(len(combos), N, replace=len(combos) < N)
    return np.column_stack([np.zeros(N), combos[pick]]), acc


def designs(v, sub, lo, n, N, rng):
    lam, acc = eigen_sets(lo, n, 2 * N, rng)  # some sets may fail the design checks
    d = at.design_smc(v, sub, lam)
    ok = np.flatnonzero(d.ok)
    if len(ok) < N:
        raise SystemExit(f"{sub}: only {len(ok)} valid designs on the accuracy-{acc} grid")
    return _take(d, ok[:N]), acc


def _take(d, idx):
    """Sub-batch of an SMCDesign (same candidates, same order)."""
    f = {
        k: (
            getattr(d, k)[idx]
            if isinstance(getattr(d, k), np.ndarray)
            and getattr(d, k).shape[:1] == d.status.shape
            and k not in ("A", "b")
            else getattr(d, k)
        )
        for k in d.__dataclass_fields__
    }
    return type(d)(**f)


def stable_pi(v, N, rng):
    z, w = np.meshgrid(np.arange(41.0), np.arange(41.0), indexing="ij")
    d = at.design_pi(v, z.ravel(), w.ravel())
    r = at.simulate_surge(v, d, R.schedule("surge"))
    ok = np.flatnonzero((r.status == 0) & (r.iae < 10.0))  # unstable ones grow to IAE > 300
    pick = rng.choice(ok, N)
    return at.design_pi(v, d.zeta[pick], d.omega[pick]), len(ok)


# --------------------------------------------------------------------------- timing
def best_of(fn, repeat):
    """Best wall time of ``repeat`` calls, that call's CPU time (all threads) and its output."""
    best, cpu, out = np.inf, np.nan, None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        t, c = time.perf_counter() - t0, time.process_time() - c0
        if t < best:
            best, cpu = t, c
    return best, cpu, out


def fmt(x):
    return f"{x:.3g}"


COMPILE_SNIPPET = r"""
import json, time
t_start = t0 = time.perf_counter()
import numpy as np, auvtune as at
from auvtune import reference as R
from auvtune.engine import CombinedDesign
t_import = time.perf_counter() - t0
v = at.default_vehicle()
dh = at.design_smc(v, "heading", [[0, -39, -40]])
dd = at.design_smc(v, "diving", [[0, -1, -2, -3]])
dp = at.design_pi(v, 2, 4)
out = {"import": t_import}
for name, call in (
    ("heading", lambda: at.simulate_smc(v, dh, R.schedule("heading"))),
    ("diving", lambda: at.simulate_smc(v, dd, R.schedule("diving"))),
    ("surge", lambda: at.simulate_surge(v, dp, R.schedule("surge"))),
    ("combined", lambda: at.simulate_vehicle(v, CombinedDesign(dp, dh, dd), R.schedule("surge"),
                                             R.schedule("heading"), R.schedule("diving"))),
):
    t0 = time.perf_counter(); call(); out[name] = time.perf_counter() - t0
out["total"] = time.perf_counter() - t_start
print(json.dumps(out))
"""


def first_call_times():
    """First call of each kernel in a fresh process: empty numba cache, then the populated one."""
    res = {}
    with tempfile.TemporaryDirectory(prefix="auvtune-numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "warm"):
            p = subprocess.run(
                [sys.executable, "-c", COMPILE_SNIPPET], env=env, capture_output=True, text=True
            )
            if p.returncode != 0:
                raise SystemExit(f"compile-time subprocess failed:\n{p.stderr}")
            res[label] = json.loads(p.stdout.strip().splitlines()[-1])
        res["cache_files"] = sum(1 for _ in Path(cache).rglob("*.nbc"))
    return res


# ----------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20000, help="candidates per batch (default 20000)")
    ap.add_argument(
        "--numpy-n",
        type=int,
        default=None,
        help="time the NumPy baseline on the first NUMPY_N candidates only (default: all)",
    )
    ap.add_argument("--repeat", type=int, default=5, help="engine calls timed (best is kept)")
    ap.add_argument("--numpy-repeat", type=int, default=1, help="NumPy calls timed (best is kept)")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--skip-numpy", action="store_true")
    ap.add_argument("--skip-compile", action="store_true")
    ap.add_argument("--only", choices=("heading", "diving", "combined"), action="append")
    ap.add_argument(
        "--skip-scenarios", action="store_true", help="leave out the 32-scenario figures"
    )
    a = ap.parse_args(argv)
    import numba

    rng = np.random.default_rng(a.seed)
    v = at.default_vehicle()
    N = a.n
    Nn = min(N, a.numpy_n or N)
    st = Settings()
    dt, eps = st.dt, st.epsilon
    print(
        f"auvtune {at.__version__}, numba {numba.__version__}, "
        f"numpy {np.__version__}, {numba.get_num_threads()} threads, {machine()} "
        "(other processes slow the 2-thread engine more than NumPy)"
    )

    dh, acc_h = designs(v, "heading", 40, 3, N, rng)
    dd, acc_d = designs(v, "diving", 10, 4, N, rng)
    refs = {s: R.schedule(s) for s in ("surge", "heading", "diving")}
    K1 = refs["heading"].steps
    print(
        f"{N} candidates x {K1} samples "
        f"(dt = {dt} s, 30 s, Table 2 schedules, RK4, 1 step per sample); "
        f"heading grid accuracy {acc_h:g}, diving {acc_d:g}; NumPy on {Nn}"
    )

    rows = []
    wanted = a.only or ["heading", "diving", "combined"]

    def run_case(name, engine_call, numpy_call, iae_of_numpy):
        warm = engine_call()  # compiles or loads the cache
        bad = int(np.count_nonzero(warm.status != 0))
        t_eng, c_eng, r = best_of(engine_call, a.repeat)
        steps = int(r.steps_run.sum())
        rate = steps / t_eng
        row = {
            "name": name,
            "engine_s": t_eng,
            "engine_rate": rate,
            "engine_cores": c_eng / t_eng,
            "not_ok": bad,
        }
        if not a.skip_numpy:
            t_np, c_np, out = best_of(numpy_call, a.numpy_repeat)
            rate_np = Nn * K1 / t_np
            iae_np = iae_of_numpy(out)
            iae_e = r.iae[:Nn]  # (Nn,) for a subsystem, (Nn, 3) for the combined vehicle
            diff = np.abs(iae_np - iae_e)
            row.update(
                numpy_s=t_np,
                numpy_rate=rate_np,
                numpy_cores=c_np / t_np,
                ratio=rate / rate_np,
                iae_maxdiff=float(np.max(diff)),
                iae_maxrel=float(np.max(diff / np.maximum(np.abs(iae_e), 1e-300))),
            )
        rows.append(row)

    if "heading" in wanted:
        xd, xdd = R.desired_state("heading", refs["heading"], v)
        sub = _take(dh, np.arange(Nn))
        run_case(
            "heading",
            lambda: at.simulate_smc(v, dh, refs["heading"]),
            lambda: npe.simulate_smc(
                v, "heading", sub.k, sub.h, sub.hb, 1.0, 1.0, xd, xdd, dt, eps
            ),
            lambda out: out[0].sae[:, 0] * dt,
        )
    if "diving" in wanted:
        xd, xdd = R.desired_state("diving", refs["diving"], v)
        sub = _take(dd, np.arange(Nn))
        run_case(
            "diving",
            lambda: at.simulate_smc(v, dd, refs["diving"]),
            lambda: npe.simulate_smc(
                v, "diving", sub.k, sub.h, sub.hb, 1.0, 1.0, xd, xdd, dt, eps
            ),
            lambda out: out[0].sae[:, 0] * dt,
        )
    if "combined" in wanted:
        dp, n_stable = stable_pi(v, N, rng)
        print(
            f"combined: PI pairs drawn from the {n_stable} of 1681 grid pairs "
            "whose surge loop is stable"
        )
        cd = CombinedDesign(dp, dh, dd)
        sh, sd = _take(dh, np.arange(Nn)), _take(dd, np.arange(Nn))
        hx = R.desired_state("heading", refs["heading"], v)
        dx_ = R.desired_state("diving", refs["diving"], v)
        T, Ta = at.thruster_matrix(v), at.allocation_matrix(v)
        run_case(
            "combined",
            lambda: at.simulate_vehicle(v, cd, refs["surge"], refs["heading"], refs["diving"]),
            lambda: npe.simulate_vehicle(
                v,
                T,
                Ta,
                dp.proportional_gain[:Nn],
                dp.integral_gain[:Nn],
                (sh.k, sh.h, sh.hb, 1.0, 1.0),
                (sd.k, sd.h, sd.hb, 1.0, 1.0),
                refs["surge"].value,
                hx,
                dx_,
                dt,
                eps,
            ),
            lambda out: out[0].sae * dt,
        )

    print()
    hdr = (
        f"{'case':<9} {'engine s':>9} {'cand-steps/s':>12} {'cores':>5} "
        f"{'numpy s':>8} {'cand-steps/s':>12} "
        f"{'cores':>5} {'ratio':>6} {'max|dIAE|':>10} {'max rel':>8} {'bar':>6}"
    )
    print(hdr)
    print("-" * len(hdr))
    verdicts = []
    for r in rows:
        ok_rate = r["engine_rate"] >= BARS[r["name"]]
        line = (
            f"{r['name']:<9} {r['engine_s']:>9.3f} {r['engine_rate']:>12.3e} "
            f"{r['engine_cores']:>5.2f} "
        )
        if "numpy_s" in r:
            line += (
                f"{r['numpy_s']:>8.3f} {r['numpy_rate']:>12.3e} {r['numpy_cores']:>5.2f} "
                f"{r['ratio']:>6.1f} "
                f"{r['iae_maxdiff']:>10.2e} {fmt(r['iae_maxrel']):>8}"
            )
        else:
            line += f"{'-':>8} {'-':>12} {'-':>5} {'-':>6} {'-':>10} {'-':>8}"
        print(line + f" {BARS[r['name']]:>6.2g}")
        if r["not_ok"]:
            print(f"          ({r['not_ok']} candidates not ok: counted by the steps they ran)")
        verdicts.append(
            (
                f"{r['name']} >= {BARS[r['name']]:.2g} candidate-steps/s",
                ok_rate,
                f"{r['engine_rate']:.3e}",
            )
        )
        if "ratio" in r:
            verdicts.append(
                (
                    f"{r['name']} >= {RATIO_BAR:g}x NumPy",
                    r["ratio"] >= RATIO_BAR,
                    f"{r['ratio']:.1f}x",
                )
            )
    print(
        "(cores = CPU time / wall time of the timed call: below 2 for the engine means other "
        "processes"
        " took part of the machine)"
    )

    if not a.skip_scenarios:  # with realistic thrusters and 32 scenarios
        print_scenario_cases(scenario_cases(v, N, rng, a.repeat), verdicts)

    if not a.skip_compile:
        c = first_call_times()
        print(
            "\nfirst call in a fresh process "
            "(import, then one call of each kernel on a batch of one), s:"
        )
        print(
            f"{'':<13}{'import':>8}{'heading':>9}{'diving':>8}{'surge':>8}{'combined':>10}{'total':>8}"
        )
        for label, text in (("cold", "empty cache"), ("warm", "populated")):
            t = c[label]
            print(
                f"{text:<13}{t['import']:>8.2f}{t['heading']:>9.2f}{t['diving']:>8.2f}"
                f"{t['surge']:>8.2f}"
                f"{t['combined']:>10.2f}{t['total']:>8.2f}"
            )
        print(
            f"({c['cache_files']} cache files written; heading and diving are versions of one "
            "kernel, each compiled when first used)"
        )
        cold = c["cold"]["import"] + c["cold"]["heading"]
        verdicts.append(
            (
                f"cold first simulation (import + heading) <= {COLD_BAR:g} s",
                cold <= COLD_BAR,
                f"{cold:.1f} s",
            )
        )

    print(
        f"\nengine threads {numba.get_num_threads()} (Python threads, kernels.run_blocks); "
        f"load average at the end {os.getloadavg()[0]:.2f}"
    )
    for text, ok, val in verdicts:
        print(f"{'PASS' if ok else 'FAIL'}  {text}  ({val})")
    return 0 if all(ok for _, ok, _ in verdicts) else 1


# ------------------------------------------------------- scenario throughput
SCENARIO_BAR = 0.70


def scenario_cases(v, N, rng, repeat, subsystems=("surge", "heading", "diving")):
    """Candidate-scenario-steps/s with the packaged 32 scenarios against nominal candidate-steps/s.

    Realistic: ``N // 32`` candidates x the 32 scenarios of
    ``data/scenarios/realistic.toml`` (vehicle samples, currents, T_loss series,
    sensor noise shared by all candidates) on T200 thrusters (limits, 0.1 s
    lag, saturating allocation) through the engine's index arrays. Nominal:
    the same N runs (each candidate repeated 32 times) on the ideal vehicle.
    The two calls alternate ``repeat`` times and the best of each is kept, so
    a load change on the machine affects both alike.
    """
    from auvtune.scenarios import load_scenarios
    from auvtune.thrusters import default_model

    th = default_model()
    sc = load_scenarios()
    rows = []
    for sub in subsystems:
        ref = R.smoothed(R.schedule(sub)) if sub == "surge" else R.schedule(sub)
        arr = sc.build(v, ref.steps, ref.dt)
        S = arr.S
        n = max(1, N // S)
        rep = np.tile(
            np.arange(n), S
        )  # run s n + c: candidate c in scenario s (ScenarioArrays.environment)
        env = arr.environment(n, thrusters=th)
        if sub == "surge":
            dp, _ = stable_pi(v, n, rng)
            d = at.design_pi(v, dp.zeta[rep], dp.omega[rep])
            nominal = functools.partial(at.simulate_surge, v, d, ref)
            real = functools.partial(at.simulate_surge, v, d, ref, environment=env)
        else:
            dd, _ = designs(
                v, sub, 40 if sub == "heading" else 10, 3 if sub == "heading" else 4, n, rng
            )
            d = _take(dd, rep)
            nominal = functools.partial(at.simulate_smc, v, d, ref)
            real = functools.partial(at.simulate_smc, v, d, ref, environment=env)
        nominal(), real()  # compile or load the cache
        tn = tr = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            rn = nominal()
            tn = min(tn, time.perf_counter() - t0)
            t0 = time.perf_counter()
            rr = real()
            tr = min(tr, time.perf_counter() - t0)
        rate_n, rate_r = rn.steps_run.sum() / tn, rr.steps_run.sum() / tr
        rows.append(
            {
                "name": sub,
                "runs": len(d),
                "candidates": n,
                "nominal_rate": rate_n,
                "scenario_rate": rate_r,
                "ratio": rate_r / rate_n,
                "saturated": float(np.mean(rr.time_in_saturation > 0)),
                "not_ok": int(np.count_nonzero(rr.status != 0)),
            }
        )
    return rows


def print_scenario_cases(rows, verdicts):
    print(
        "\nscenarios: 32 scenarios (8 vehicle samples x 4 disturbance cases, sensor noise), "
        "T200 limits + 0.1 s lag + saturating allocation"
    )
    hdr = (
        f"{'case':<9} {'candidates':>10} {'runs':>7} {'nominal cand-steps/s':>21} "
        f"{'scenario cand-scen-steps/s':>27} {'ratio':>6} {'saturating':>10}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(
            f"{r['name']:<9} {r['candidates']:>10} {r['runs']:>7} {r['nominal_rate']:>21.3e} "
            f"{r['scenario_rate']:>27.3e} {r['ratio']:>6.2f} {100 * r['saturated']:>9.0f}%"
        )
        if r["not_ok"]:
            print(f"          ({r['not_ok']} runs not ok: counted by the steps they ran)")
        verdicts.append(
            (
                f"{r['name']} with 32 scenarios >= {SCENARIO_BAR:.0%} of nominal",
                r["ratio"] >= SCENARIO_BAR,
                f"{r['ratio']:.2f}",
            )
        )


if __name__ == "__main__":
    sys.exit(main())
