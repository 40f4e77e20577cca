"""Grey-box system identification: the hydrodynamic parameters of Table 1 from logs.

The paper estimates its vehicle's unknown parameters with MATLAB's grey-box
tools (Table 1: initial guesses, NRMSE fit of the initial model "sim", of
``nlgreyest`` and of ``pem``, final estimates). This package does the same for
the models of Table 1's rows (:func:`get_model`: surge, heave, roll, pitch, yaw,
heading, diving), each a subsystem of the core model of eqs. (1)-(4) simulated
by the one engine, :func:`auvtune.engine.simulate_open_loop`. One concern per
module:

* :mod:`~auvtune.sysid.models`: the grey-box models (``data/sysid_models.toml``);
* :mod:`~auvtune.sysid.logs`: measurement logs read into :class:`Experiment` segments;
* :mod:`~auvtune.sysid.experiments`: excitation signals, sensor noise, synthetic experiments;
* :mod:`~auvtune.sysid.estimators`: :class:`SimulationErrorEstimator` (like
  ``nlgreyest``) and :class:`PredictionErrorEstimator` (like ``pem``), scikit-learn
  style (``fit``, then learned attributes ending in ``_``), and :func:`identify`;
* :mod:`~auvtune.sysid.analysis`: identifiability (what the data determine) and the
  fit measure;
* :mod:`~auvtune.sysid.table1`: Table 1's rows and its reproduction.

Examples
--------
>>> from auvtune import sysid
>>> exp = sysid.experiment("surge", duration=60, noise=0.0, seed=1)
>>> est = sysid.SimulationErrorEstimator("surge").fit([exp])
>>> round(est.estimates_["X_u"], 6), round(est.estimates_["X_udot"], 6)
(-5.0, 2.0)
"""

from .analysis import RANK_RTOL, fit_percent
from .estimators import (
    ESTIMATORS,
    METHODS,
    PredictionErrorEstimator,
    SimulationErrorEstimator,
    compare,
    identified_vehicle,
    identify,
    search_delay,
)
from .experiments import (
    EXCITATIONS,
    REALISTIC_NOISE,
    excitation_signal,
    experiment,
    experiment_samples,
    noise_levels,
)
from .logs import (
    ANGLES,
    AUTO_COLUMNS,
    FIELDS,
    FORCES,
    GAP_FACTOR,
    INPUT_FIELDS,
    MIN_SAMPLES,
    OUTPUTS,
    PWMS,
    THRUSTS,
    TIME_FIELDS,
    Experiment,
    MapRule,
    Where,
    delay_inputs,
    derivative,
    load_experiment,
    load_experiments,
    parse_map,
    parse_where,
    read_table,
    write_log,
)
from .models import Combination, GreyBoxModel, get_model, model_names
from .table1 import reproduce_table1, table1_row

__all__ = [
    # models
    "Combination",
    "GreyBoxModel",
    "get_model",
    "model_names",
    # logs
    "ANGLES",
    "AUTO_COLUMNS",
    "FIELDS",
    "FORCES",
    "GAP_FACTOR",
    "INPUT_FIELDS",
    "MIN_SAMPLES",
    "OUTPUTS",
    "PWMS",
    "THRUSTS",
    "TIME_FIELDS",
    "Experiment",
    "MapRule",
    "Where",
    "delay_inputs",
    "derivative",
    "load_experiment",
    "load_experiments",
    "parse_map",
    "parse_where",
    "read_table",
    "write_log",
    # experiments
    "EXCITATIONS",
    "REALISTIC_NOISE",
    "excitation_signal",
    "experiment",
    "experiment_samples",
    "noise_levels",
    # estimators
    "ESTIMATORS",
    "METHODS",
    "PredictionErrorEstimator",
    "SimulationErrorEstimator",
    "compare",
    "identified_vehicle",
    "identify",
    "search_delay",
    # analysis
    "RANK_RTOL",
    "fit_percent",
    # Table 1
    "reproduce_table1",
    "table1_row",
]
