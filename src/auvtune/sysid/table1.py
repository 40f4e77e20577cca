"""Table 1 of the paper: a fit result as one of its rows, and the whole table reproduced.

:func:`table1_row` shapes an :func:`~auvtune.sysid.identify` result like a
row of Table 1 (motion, initial guesses, the *sim*, *nlgreyest* and *pem* fit
columns, final estimates); :func:`reproduce_table1` runs every row on
synthetic experiments generated from Table 1's final estimates and compares
the recovered parameters and fits with the paper's (docs/sysid.md).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..validation import Integer, ListOf, Options, String, check_fields
from ..vehicle import default_vehicle
from .estimators import (
    METHODS,
    SimulationErrorEstimator,
    _compare_sim,
    final_method,
    make_estimator,
)
from .experiments import experiment
from .models import _VEHICLE_FIELDS, _namespace, get_model, model_names

#: The options of :func:`reproduce_table1` that it reads itself (the experiment's and the
#: estimators' are checked by :func:`~auvtune.sysid.experiment` and the estimators).
TABLE1_OPTIONS = {
    "seed": Integer(lo=0),
    "hold": Options("final", "initial"),
    "models": [None, ListOf(String(), nonempty=True, unique=True)],
}


def _mean_fit(fit: dict) -> float:
    """One number for a fit column: the mean over the outputs (NaN for a column not run)."""
    return float(np.mean(list(fit.values()))) if fit else math.nan


def table1_row(result: dict) -> dict:
    """One line in the shape of Table 1.

    Motion, initial guesses, the three fit columns, final estimates. A column
    with several outputs shows each output's fit; the single number is their
    mean.
    """

    def fmt(d):
        return ", ".join(f"{k} = {v:.4g}" for k, v in d.items())

    final_m = final_method(result)
    return {
        "motion": result["title"],
        "initial": fmt(result["initial"]),
        "sim": _mean_fit(result["fit"]["initial"]),
        "nlgreyest": _mean_fit(result["fit"].get("sim", {})),
        "pem": _mean_fit(result["fit"].get("pem", {})),
        "final": fmt(result["estimates"][final_m]),
        "final_method": final_m,
    }


def reproduce_table1(
    seed: int = 0,
    *,
    noise="realistic",
    excitation: str = "prbs",
    rate: float = 50.0,
    duration: float | None = None,
    hold: str = "final",
    models=None,
    horizon: int = 1,
) -> dict:
    """Reproduce Table 1 on synthetic experiments.

    For each row: a synthetic experiment of the row's model is generated from
    Table 1's final estimates (the default vehicle) with sensor noise; both
    estimators start from Table 1's initial guesses and estimate the model's
    default free set restricted to the row's printed parameters (the
    identifiable ones). A printed parameter the data cannot separate from its
    partner (I_x from K_pdot...) is held at its final value (``hold="final"``,
    as a user supplies it from CAD or a swing test) or at its initial guess
    (``hold="initial"``: then its partner absorbs the difference and only the
    identifiable combination is recovered; the paper's heading row does this).

    The three fit columns are the simulation NRMSE fit % (MATLAB ``compare``)
    of the initial model with every printed initial guess ("sim"), of the
    simulation-error estimate ("nlgreyest") and of the prediction-error
    estimate ("pem"), per output and as their mean, next to the paper's.

    Parameters
    ----------
    seed : int
        Row i uses ``seed + i`` for its excitation and noise.
    noise : "realistic", float or dict
        Sensor noise (:data:`REALISTIC_NOISE`: 0.01 m/s, 0.01 rad/s, 0.5 deg, 1 cm).
    excitation, rate, duration
        Experiment design (:func:`experiment`; default the model's duration).
    hold : {"final", "initial"}
    models : list of str, optional
        Rows to run (default all seven).
    horizon : int
        Prediction horizon of the pem-like estimator.

    Returns
    -------
    dict
        ``rows``: list of dicts (motion, model, free, held, initial, true, estimates,
        std_errors, conf_int, relative_error, covered, combinations, fit, fit_mean,
        paper_fit, warnings, seconds, n_simulations); plus the settings used.
    """
    # checked, not coerced: the result records the options as given
    check_fields({"seed": seed, "hold": hold, "models": models}, TABLE1_OPTIONS)
    names = list(models or model_names())
    for name in names:
        get_model(name)  # every row's name is checked before the first row is fitted
    truth_v = default_vehicle()
    rows = []
    t_all = time.perf_counter()
    for i, name in enumerate(names):
        t0 = time.perf_counter()
        m = get_model(name)
        tb = m.table1
        exp = experiment(
            m,
            truth_v,
            excitation=excitation,
            duration=duration,
            rate=rate,
            noise=noise,
            seed=seed + i,
        )
        free = [p for p in m.free if p in tb["params"]]
        held = [p for p in tb["params"] if p not in free]
        initial = {p: float(tb["initial"][p]) for p in free}
        for p in held:
            initial[p] = float(tb[hold][p])
        fitted = {}
        for meth in METHODS:
            est = make_estimator(
                meth, m, horizon=horizon, vehicle=truth_v, free=free, initial=initial
            )
            fitted[meth] = est.fit([exp])
        # the "sim" column: every printed initial guess, as the paper's initial model
        init_est = SimulationErrorEstimator(
            m,
            vehicle=truth_v,
            free=free,
            initial={p: float(tb["initial"][p]) for p in tb["params"]},
        )
        prob = init_est._setup([exp])
        fit_init, _, _, _ = _compare_sim(prob, init_est._theta0, 1.0 / prob.y_std)
        true = {p: float(getattr(truth_v, p)) for p in tb["params"]}
        params_true = _namespace({f: getattr(truth_v, f) for f in _VEHICLE_FIELDS})
        row = {
            "motion": m.title,
            "model": name,
            "free": free,
            "held": {p: initial[p] for p in held},
            "initial": {p: float(tb["initial"][p]) for p in tb["params"]},
            "true": true,
            "estimates": {k: e.estimates_ for k, e in fitted.items()},
            "std_errors": {k: e.std_errors_ for k, e in fitted.items()},
            "conf_int": {
                k: {p: list(v) for p, v in e.conf_int_.items()} for k, e in fitted.items()
            },
            "relative_error": {
                k: {p: (v - true[p]) / abs(true[p]) for p, v in e.estimates_.items()}
                for k, e in fitted.items()
            },
            "covered": {
                k: {p: bool(e.conf_int_[p][0] <= true[p] <= e.conf_int_[p][1]) for p in free}
                for k, e in fitted.items()
            },
            "combinations": {
                c.name: {
                    "true": c.value(params_true),
                    **{
                        k: e.combinations_.get(c.name, {}).get("estimate")
                        for k, e in fitted.items()
                    },
                    **{
                        f"{k}_std_error": e.combinations_.get(c.name, {}).get("std_error")
                        for k, e in fitted.items()
                    },
                }
                for c in m.combinations
            },
            "fit": {"sim": fit_init, "nlgreyest": fitted["sim"].fit_, "pem": fitted["pem"].fit_},
            "fit_mean": {
                "sim": _mean_fit(fit_init),
                "nlgreyest": _mean_fit(fitted["sim"].fit_),
                "pem": _mean_fit(fitted["pem"].fit_),
            },
            "paper_fit": dict(tb["fit"]),
            "paper_final": dict(tb["final"]),
            "noise_std": exp.truth["noise_std"],
            "warnings": {k: e.warnings_ for k, e in fitted.items()},
            "n_simulations": {k: e.n_simulations_ for k, e in fitted.items()},
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
    return {
        "description": "Table 1 reproduced on synthetic experiments generated from Table 1's "
        "final estimates (the default vehicle, m = 10 kg assumed) with sensor noise; estimators "
        "start from Table 1's initial guesses.",
        "keys": "A row's fit, fit_mean and paper_fit are keyed by the paper's Table 1 columns: "
        "sim (the model at the initial guesses), nlgreyest (the simulation-error estimator) and "
        "pem; its estimates, std_errors, conf_int, relative_error, covered, warnings, "
        "n_simulations and the combinations' estimates by the estimator's own name, as "
        "auvtune identify --method names it: sim (the simulation-error estimator) and pem.",
        "seed": seed,
        "noise": noise,
        "excitation": excitation,
        "rate": rate,
        "duration": duration,
        "hold": hold,
        "horizon": horizon,
        "rows": rows,
        "seconds": time.perf_counter() - t_all,
    }
