"""The reproduction's own settings: what ``auvtune reproduce`` tries beside the paper's.

``data/reproduce.toml`` holds them: the quick run's coarser grids, the values of the
sensitivity runs and of the search for the causes of Table 2's gap, and the searches
beyond the paper (the effort weights, back-calculation's tracking times, the grids of the
controllers that know the thrusters). The paper's published figures are in
``data/paper.toml``; Table 2's grids are the packaged studies (``data/studies``).

A run may use other settings (:func:`using_experiment`, ``auvtune reproduce --settings
FILE``); the run writes the ones it used into its results.json, and ``auvtune report``
renders the folder under them again, not under the packaged file's.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..files import packaged_toml, read_toml
from ..validation import Array, ListOf, Real, Table, check_fields, invalid, sourced

_POSITIVE = Real(lo=0.0, closed="neither")
_STEP = {"accuracy": _POSITIVE, "refine_to": _POSITIVE}
_POSITIVES = ListOf(_POSITIVE, nonempty=True, unique=True)


@dataclass(frozen=True)
class Experiment:
    """The settings of ``data/reproduce.toml``, validated (:func:`load_experiment`).

    Attributes
    ----------
    quick : dict
        ``--quick``'s Table 2 overrides per subsystem: ``accuracy`` (the grid's step)
        and/or ``refine_to`` (where the refinement stops).
    identification_duration : float
        ``--quick``'s length of each Table 1 experiment (s).
    sensitivity : dict
        The values of m (kg), eta and eq. (10)'s epsilon the sensitivity runs try.
    causes : dict
        The values of eta and m, increasing, between which the error at the paper's
        Table 2 optimum is bisected to meet the paper's.
    weights : tuple of float
        The robust section's effort weights, in units of lambda_0.
    tracking_times : tuple of float
        Back-calculation's tracking times T_t searched (s), as start, stop, step.
    controllers : dict
        Grid step of each subsystem's search on real thrusters: ``(full, quick)``.
    source : str or None
        The file the settings were read from (None: a dict, or the packaged file), named
        in the refusals of the grids they give (:func:`auvtune.report.check_grids`); not
        compared.
    """

    quick: dict
    identification_duration: float
    sensitivity: dict
    causes: dict
    weights: tuple
    tracking_times: tuple
    controllers: dict
    source: str | None = field(default=None, compare=False)

    def to_data(self) -> dict:
        """The settings in ``data/reproduce.toml``'s form (what results.json keeps):
        ``load_experiment(e.to_data()) == e``."""
        return {
            "quick": {
                "identification_duration": self.identification_duration,
                **{s: dict(step) for s, step in self.quick.items()},
            },
            "sensitivity": {k: list(v) for k, v in self.sensitivity.items()},
            "causes": {k: list(v) for k, v in self.causes.items()},
            "robust": {
                "weights": list(self.weights),
                "tracking_times": list(self.tracking_times),
            },
            "controllers": {
                s: {"accuracy": full, "quick": quick}
                for s, (full, quick) in self.controllers.items()
            },
        }


def load_experiment(data: dict | str | Path | None = None) -> Experiment:
    """The reproduction's settings, validated.

    Parameters
    ----------
    data : dict, str, Path or None
        A dict of ``data/reproduce.toml``'s form, a TOML file of that form, or None: the
        packaged file.

    Raises
    ------
    ValidationError
        The file not found or not TOML; a missing or unknown table or key, or a value out of
        its range, named (with the file's name when read from one).
    """
    if isinstance(data, (str, Path)):
        source = str(data)
        table = read_toml(data, "settings file")
        with sourced(source):
            return replace(load_experiment(table), source=source)
    data = packaged_toml("reproduce.toml") if data is None else data
    if not isinstance(data, dict):
        raise invalid("settings", data, "a table of data/reproduce.toml's form")
    tables = ("quick", "sensitivity", "causes", "robust", "controllers")
    top = check_fields(data, dict.fromkeys(tables, Table()), required=tables)
    subs = ("surge", "heading", "diving")
    quick = check_fields(
        top["quick"],
        {"identification_duration": _POSITIVE, **dict.fromkeys(subs, Table())},
        prefix="quick.",
        required=("identification_duration", *subs),
    )
    steps = {s: check_fields(quick[s], _STEP, prefix=f"quick.{s}.") for s in subs}
    for s, step in steps.items():
        if not step:
            raise invalid(f"quick.{s}", {}, "a table with accuracy, refine_to or both")
    sens = check_fields(
        top["sensitivity"],
        {
            "m": _POSITIVES,
            "eta": ListOf(Real(lo=0.0), nonempty=True, unique=True),
            "epsilon": ListOf(Real(lo=0.0, hi=0.5), nonempty=True, unique=True),
        },
        prefix="sensitivity.",
        required=("m", "eta", "epsilon"),
    )
    # bisected between neighbours: two values at least, increasing
    rising = Array(lo=0.0, closed="neither", min_size=2, monotonic="increasing")
    causes = check_fields(
        top["causes"], {"eta": rising, "m": rising}, prefix="causes.", required=("eta", "m")
    )
    causes = {k: tuple(float(x) for x in v) for k, v in causes.items()}
    robust = check_fields(
        top["robust"],
        {
            "weights": ListOf(Real(lo=0.0), nonempty=True, unique=True),
            "tracking_times": ListOf(_POSITIVE, length=3),
        },
        prefix="robust.",
        required=("weights", "tracking_times"),
    )
    start, stop, step = robust["tracking_times"]
    if stop < start:
        raise invalid(
            "robust.tracking_times",
            list(robust["tracking_times"]),
            "[start, stop, step], start <= stop",
        )
    grids = check_fields(
        top["controllers"],
        {"heading": Table(), "diving": Table()},
        prefix="controllers.",
        required=("heading", "diving"),
    )
    controllers = {}
    for s, table in grids.items():
        g = check_fields(
            table,
            {"accuracy": _POSITIVE, "quick": _POSITIVE},
            prefix=f"controllers.{s}.",
            required=("accuracy", "quick"),
        )
        controllers[s] = (g["accuracy"], g["quick"])
    return Experiment(
        quick=steps,
        identification_duration=quick["identification_duration"],
        sensitivity=dict(sens),
        causes=causes,
        weights=robust["weights"],
        tracking_times=robust["tracking_times"],
        controllers=controllers,
    )


def changed_fields(settings: Experiment) -> list[str]:
    """The fields of ``settings`` that differ from ``data/reproduce.toml``'s, dotted
    (``quick.heading.accuracy``), in the file's order; a field only one of them has counts.

    >>> changed_fields(experiment())
    []
    >>> changed_fields(load_experiment(dict(experiment().to_data(), causes={"eta": [1, 2],
    ...     "m": [3.0, 5.0, 10.0, 20.0, 40.0]})))
    ['causes.eta']
    """

    def walk(a, b, prefix):
        if isinstance(a, dict) and isinstance(b, dict):
            keys = list(a) + [k for k in b if k not in a]
            return [f for k in keys for f in walk(a.get(k), b.get(k), f"{prefix}{k}.")]
        return [] if a == b else [prefix[:-1]]

    return walk(settings.to_data(), _packaged().to_data(), "")


@functools.cache
def _packaged() -> Experiment:
    return load_experiment()


_active: contextvars.ContextVar[Experiment | None] = contextvars.ContextVar(
    "experiment", default=None
)


def experiment() -> Experiment:
    """The settings in force: those of the enclosing :func:`using_experiment`, else
    ``data/reproduce.toml``'s (:func:`load_experiment`, read once per process)."""
    return _active.get() or _packaged()


@contextlib.contextmanager
def using_experiment(settings: Experiment) -> Iterator[Experiment]:
    """Run the reproduction's parts, or render its report, under ``settings``.

    >>> e = experiment()
    >>> mine = load_experiment(dict(e.to_data(), causes={"eta": [1, 2], "m": [9, 90]}))
    >>> with using_experiment(mine):
    ...     experiment().causes
    {'eta': (1.0, 2.0), 'm': (9.0, 90.0)}
    >>> experiment() == e
    True
    """
    if not isinstance(settings, Experiment):
        raise invalid("settings", settings, "an Experiment (load_experiment)")
    token = _active.set(settings)
    try:
        yield settings
    finally:
        _active.reset(token)
