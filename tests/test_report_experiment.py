"""The reproduction's settings (data/reproduce.toml): validated once, and what the run reads."""

from __future__ import annotations

import copy
import dataclasses
import importlib

import pytest

from auvtune.errors import ValidationError
from auvtune.files import packaged_toml
from auvtune.report import experiment, load_experiment, study_config, using_experiment
from auvtune.search import default_config


@pytest.fixture
def data():
    return copy.deepcopy(packaged_toml("reproduce.toml"))


def test_the_packaged_settings_load_and_are_the_ones_the_run_reads():
    e = experiment()
    assert e == load_experiment(packaged_toml("reproduce.toml"))
    assert set(e.quick) == {"surge", "heading", "diving"}
    assert all(e.quick[s] for s in e.quick)  # each subsystem has an override
    assert set(e.controllers) == {"heading", "diving"}
    start, stop, step = e.tracking_times
    assert 0 < start <= stop and step > 0
    for xs in e.causes.values():  # bisected between neighbours: increasing
        assert list(xs) == sorted(xs)


def test_quick_study_configs_take_the_files_overrides():
    """--quick's grids come from the settings in force: changed settings give changed grids,
    and leaving :func:`using_experiment` gives the packaged ones back."""
    changed = dataclasses.replace(
        experiment(),
        quick={
            "surge": {"accuracy": 5.0},
            "heading": {"accuracy": 4.0},
            "diving": {"refine_to": 1.0},
        },
    )
    packaged = study_config("heading", quick=True).grid.accuracy
    with using_experiment(changed):
        assert study_config("surge", quick=True).grid.accuracy == 5.0
        assert study_config("heading", quick=True).grid.accuracy == 4.0
        diving = study_config("diving", quick=True)
        assert diving.grid.accuracy == 1.0
        assert diving.refine == default_config("diving").refine
        # without --quick the file's overrides do not apply: Table 2's grids
        assert study_config("heading").grid.accuracy == default_config("heading").grid.accuracy
    assert study_config("heading", quick=True).grid.accuracy == packaged != 4.0


def test_the_settings_go_to_results_json_in_the_files_form_and_back(data):
    """``to_data`` gives the file's form: loading it gives the same settings, and it is
    what results.json keeps (JSON lists, not tuples)."""
    import json

    e = load_experiment(data)
    assert e.to_data() == json.loads(json.dumps(data))
    assert load_experiment(json.loads(json.dumps(e.to_data()))) == e
    data["causes"]["m"] = [2.0, 4.0]
    assert load_experiment(load_experiment(data).to_data()).causes["m"] == (2.0, 4.0)


def test_reproduce_runs_under_the_settings_it_is_given(monkeypatch, tmp_path, vehicle):
    """``reproduce(settings=...)`` puts them in force for the whole run (its parts read
    :func:`experiment`), and the packaged ones otherwise; anything else is refused."""
    reproduce_mod = importlib.import_module("auvtune.report.reproduce")
    seen = []
    monkeypatch.setattr(reproduce_mod, "_reproduce", lambda *a, **k: seen.append(experiment()))
    changed = dataclasses.replace(experiment(), weights=(0.0, 7.0))
    reproduce_mod.reproduce(tmp_path, vehicle, settings=changed)
    reproduce_mod.reproduce(tmp_path, vehicle)
    assert seen == [changed, experiment()]
    assert experiment() != changed
    with pytest.raises(ValidationError, match="settings = .*expected an Experiment"):
        reproduce_mod.reproduce(tmp_path, vehicle, settings={"robust": {}})


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d.pop("causes"),
            "causes = <missing>: expected a table",
        ),
        (
            lambda d: d["quick"].update(speed=2),
            "quick.speed = 2: expected one of the known keys identification_duration, surge, "
            "heading, diving",
        ),
        (
            lambda d: d["quick"]["heading"].update(accuracy=-1.0),
            "quick.heading.accuracy = -1.0: expected a finite number > 0",
        ),
        (
            lambda d: d["quick"].update(surge={}),
            "quick.surge = {}: expected a table with accuracy, refine_to or both",
        ),
        (
            lambda d: d["causes"].update(m=[10.0, 5.0, 20.0]),
            "causes.m = [10.0, 5.0, 20.0]: expected a list of at least 2 finite numbers > 0, "
            "strictly increasing",
        ),
        (
            lambda d: d["causes"].update(eta=[1.0]),
            "causes.eta = [1.0]: expected a list of at least 2 finite numbers > 0, strictly "
            "increasing",
        ),
        (
            lambda d: d["robust"].update(tracking_times=[0.2, 0.1, 0.05]),
            "robust.tracking_times = [0.2, 0.1, 0.05]: expected [start, stop, step], "
            "start <= stop",
        ),
        (
            lambda d: d["robust"].update(tracking_times=[0.01, 0.16]),
            "robust.tracking_times = [0.01, 0.16]: expected a list of 3 items, each a finite "
            "number > 0",
        ),
        (
            lambda d: d["controllers"]["diving"].pop("quick"),
            "controllers.diving.quick = <missing>: expected a finite number > 0",
        ),
        (
            lambda d: d["sensitivity"].update(epsilon=[0.01, 0.9]),
            "sensitivity.epsilon = [0.01, 0.9]: expected a non-empty list of distinct items, "
            "each a number in [0, 0.5]",
        ),
    ],
)
def test_a_malformed_settings_table_is_one_line_naming_the_field(data, edit, message):
    edit(data)
    with pytest.raises(ValidationError) as exc:
        load_experiment(data)
    assert str(exc.value) == message


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (
            lambda d: d["quick"]["heading"].update(accuracy=0.0001),
            ["quick.heading.accuracy = 0.0001: expected a grid of at most 5,000,000", "8e+10"],
        ),
        (
            lambda d: d["controllers"]["diving"].update(quick=0.01),
            ["controllers.diving.quick = 0.01: expected a grid", "1.66e+08 candidates"],
        ),
        (
            lambda d: d["robust"].update(tracking_times=[0.01, 100.0, 1e-6]),
            ["robust.tracking_times = [0.01, 100.0, 1e-06]: expected a grid", "step 1e-06"],
        ),
        (
            lambda d: d["quick"]["heading"].update(accuracy=50.0),
            ["quick.heading.accuracy = 50.0: expected a step that divides the range"],
        ),
        (
            lambda d: d["quick"]["surge"].update(accuracy=2.0, refine_to=0.001),
            ["quick.surge.refine_to = 0.001: expected a grid"],
        ),
        (
            lambda d: d["robust"].update(tracking_times=[0.01, 0.16, 5.0]),
            ["robust.tracking_times = [0.01, 0.16, 5.0]: expected"],
        ),
    ],
    ids=[
        "quick grid",
        "grid on real thrusters",
        "tracking times",
        "a step that does not divide",
        "refine_to named where it sets the step",
        "a tracking-time step past the range",
    ],
)
def test_a_grid_too_large_to_run_is_refused_before_anything_runs(
    edit, words, data, tmp_path, vehicle
):
    """Every grid the settings give is counted before the reproduction starts; one too large,
    or refused otherwise, is refused in one line naming its settings field, and nothing is
    written."""
    from auvtune.errors import GridTooLargeError

    reproduce_mod = importlib.import_module("auvtune.report.reproduce")
    reproduce_mod.check_grids(vehicle, quick=True)  # the packaged settings: every grid runs
    reproduce_mod.check_grids(vehicle, quick=False)
    edit(data)
    settings = load_experiment(data)
    with pytest.raises(ValidationError) as info:  # GridTooLargeError is one
        reproduce_mod.reproduce(tmp_path / "out", vehicle, quick=True, settings=settings)
    assert isinstance(info.value, GridTooLargeError) == ("expected a grid" in words[0])
    line = str(info.value)
    assert "\n" not in line
    for w in words:
        assert w in line, (w, line)
    assert not (tmp_path / "out").exists()


def test_the_grids_are_counted_with_the_vehicles_own_parameters(data):
    """A vehicle whose heading design places fewer eigenvalues has a smaller grid at the
    same step: the count is the run's, not the default vehicle's."""
    from auvtune.errors import GridTooLargeError
    from auvtune.vehicle import load_vehicle

    reproduce_mod = importlib.import_module("auvtune.report.reproduce")
    data["quick"]["heading"]["accuracy"] = 0.01
    with using_experiment(load_experiment(data)):
        v2 = load_vehicle("bluerov2")
        assert len(study_config("heading", True, vehicle=v2).names) == 2
        reproduce_mod.check_grids(v2, quick=True, robust=False)
        with pytest.raises(GridTooLargeError, match="quick.heading.accuracy = 0.01"):
            reproduce_mod.check_grids(load_vehicle("bluerov-paper"), quick=True, robust=False)


def test_changed_fields_are_named_to_the_leaf(data):
    data["quick"]["heading"]["accuracy"] = 3.0
    data["robust"]["weights"] = [0.0, 1.0]
    data["controllers"]["diving"]["quick"] = 2.0
    assert experiment_changed(data) == [
        "quick.heading.accuracy",
        "robust.weights",
        "controllers.diving.quick",
    ]
    del data["quick"]["diving"]["refine_to"]
    data["quick"]["diving"]["accuracy"] = 1.0  # a key the packaged table does not have
    assert "quick.diving.accuracy" in experiment_changed(data)
    assert "quick.diving.refine_to" in experiment_changed(data)


def experiment_changed(data):
    from auvtune.report.experiment import changed_fields

    return changed_fields(load_experiment(data))
