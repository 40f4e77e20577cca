"""Study configurations: what a study file and the keywords of default_config may hold.

Every refusal has the one form ``[SOURCE: ]FIELD = VALUE: expected ...``; each
case below checks that the message names the field, the value and what was
expected. Valid inputs are recorded exactly as before (the identity of a
stored study must not change).
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvtune import search
from auvtune.errors import GridTooLargeError, ValidationError
from auvtune.executors import make_executor
from auvtune.search import StudyConfig
from auvtune.store import MemoryStore, SQLiteStore, open_store

#: ``[SOURCE: ]FIELD = VALUE: expected DESCRIPTION`` on one line
FORM = re.compile(r"^(?:[^=]+?: )?[^=:]+ = .+: expected .+$")
GRID = "[grid]\naccuracy = 10.0\nrange = [0.0, -40.0]\n"
HEADING = f'subsystem = "heading"\n{GRID}'


def refused(call, *args, **kw) -> str:
    """The one-line message of the ValidationError ``call`` raises."""
    with pytest.raises(ValidationError) as ei:
        call(*args, **kw)
    msg = str(ei.value)
    assert "\n" not in msg and FORM.match(msg), msg
    return msg


def file_refusal(tmp_path, text: str) -> str:
    f = tmp_path / "s.toml"
    f.write_text(text)
    msg = refused(search.load_config, f)
    assert msg.startswith(f"{f}: "), msg
    return msg


def assert_names(msg: str, field_value: str, expected: str) -> None:
    assert f"{field_value}: expected {expected}" in msg, msg


# ------------------------------------------------- the gaps that are now refused
def test_smooth_must_be_a_real_bool(tmp_path):
    msg = file_refusal(tmp_path, HEADING + '[reference]\nsmooth = "no"\n')
    assert_names(msg, "reference.smooth = 'no'", "true or false")
    msg = refused(search.default_config, "heading", smooth="no")
    assert_names(msg, "--smooth = 'no'", "true or false")


@pytest.mark.parametrize("value", [0, -1, 2.5, True, "10"])
def test_max_candidates_must_be_a_positive_integer(value):
    cfg = search.default_config("heading", accuracy=10)
    msg = refused(search.make_plan, cfg, max_candidates=value, calibrate=False)
    assert_names(msg, f"--max-candidates = {value!r}", "a positive integer")
    msg = refused(search.run_study, cfg, MemoryStore(), max_candidates=value, calibrate=False)
    assert_names(msg, f"--max-candidates = {value!r}", "a positive integer")


def test_max_candidates_none_is_the_default():
    cfg = search.default_config("heading")
    plan = search.make_plan(cfg, max_candidates=None, calibrate=False)
    assert plan.max_candidates == search.DEFAULT_MAX_CANDIDATES


def test_refinement_finer_than_the_accuracy_is_refused_not_dropped(tmp_path):
    msg = refused(search.default_config, "heading", refine=0.5)
    assert_names(msg, "--refine = 0.5", "a step >= the accuracy 1")
    # a refinement inherited from the study file: named as the file names it
    msg = refused(search.default_config, "diving", accuracy=2)
    assert_names(msg, "refine.coarse = 1.0", "a step >= the accuracy 2")
    msg = file_refusal(tmp_path, HEADING + "[refine]\ncoarse = 5.0\n")
    assert_names(msg, "refine.coarse = 5.0", "a step >= the accuracy 10")
    # a refinement that starts at the accuracy is the complete grid: accepted as before
    cfg = search.default_config("diving", accuracy=1)
    assert cfg.refine.coarse == 1.0 and not cfg.refining
    assert search.default_config("diving", accuracy=2, refine=None).refine is None


def test_refinement_coarser_than_the_range_is_refused():
    msg = refused(search.default_config, "heading", refine=50)
    assert_names(msg, "--refine = 50.0", "a step that divides the range (50 does not divide")


@pytest.mark.parametrize("text", ["nan", '"x"', "0.0", "-1.0", "inf"])
def test_engine_bound_is_a_finite_number_above_zero(tmp_path, text):
    msg = file_refusal(tmp_path, HEADING + f"[engine]\nbound = {text}\n")
    shown = repr(tomllib.loads(f"v = {text}")["v"])
    assert_names(msg, f"engine.bound = {shown}", "a positive finite number")
    msg = refused(search.default_config, "heading", bound=float("nan"))
    assert_names(msg, "--bound = nan", "a positive finite number")


@pytest.mark.parametrize("sub", ["surge", "heading", "diving"])
@pytest.mark.parametrize("accuracy", [1e-14, 1e-20, 1e-300])
def test_accuracy_below_the_grid_decimals_is_refused_before_the_preflight(sub, accuracy):
    msg = refused(search.default_config, sub, accuracy=accuracy)
    assert_names(msg, f"--accuracy = {accuracy!r}", "a positive step >= 1e-12")


@pytest.mark.parametrize("sub", ["surge", "heading", "diving"])
def test_finest_accuracy_is_refused_by_the_preflight_with_its_count(sub):
    cfg = search.default_config(sub, accuracy=1e-12, refine=None)
    with pytest.raises(GridTooLargeError) as ei:
        search.make_plan(cfg, calibrate=False)
    msg = str(ei.value)
    assert "exceed --max-candidates" in msg and f"{cfg.space().count:.3g}" in msg
    assert "Feasible: refinement" in msg  # a refinement reaching 1e-12 is offered


def test_table2_without_error_is_refused_at_load(tmp_path):
    msg = file_refusal(tmp_path, HEADING + "[table2]\nparams = [-0.0, -39.0, -40.0]\n")
    assert_names(msg, "table2.error = <missing>", "a finite number >= 0")
    msg = file_refusal(tmp_path, HEADING + "[table2]\nerror = 2.98\nparams = [-39.0, -40.0]\n")
    assert_names(msg, "table2.params = [-39.0, -40.0]", "3 numbers (h_h1, h_h2, h_h3)")


def test_an_accuracy_beyond_the_range_is_refused_not_a_single_value():
    msg = refused(search.default_config, "heading", accuracy=1e11)
    assert_names(msg, "--accuracy = 100000000000.0", "a step <= 40")


def test_a_range_too_fine_to_index_is_refused():
    msg = refused(search.default_config, "surge", range=(0, 1e6), accuracy=1e-12)
    assert_names(msg, "--accuracy = 1e-12", "at most 2^53 steps")


# ------------------------------------------------------------ one case per section
@pytest.mark.parametrize(
    "text,field_value,expected",
    [
        (f"speed = 2\n{HEADING}", "speed = 2", "one of the known keys subsystem, description"),
        (f'subsystem = "roll"\n{GRID}', "subsystem = 'roll'", "surge, heading or diving"),
        (GRID, "subsystem = <missing>", "surge, heading or diving"),
        (f"description = 3\n{HEADING}", "description = 3", "a string"),
        (f"vehicle = 3\n{HEADING}", "vehicle = 3", "None, a vehicle file path or a table"),
        ('subsystem = "heading"\n', "grid = <missing>", "a table"),
        ('subsystem = "heading"\ngrid = 3\n', "grid = 3", "a table"),
        (
            'subsystem = "heading"\n[grid]\nrange = [0.0, -40.0]\n',
            "grid.accuracy = <missing>",
            "a positive step",
        ),
        (
            'subsystem = "heading"\n[grid]\naccuracy = 1.0\nrange = [0.0]\n',
            "grid.range = [0.0]",
            "[LO, HI], two finite numbers",
        ),
        (
            HEADING + 'enumerate = "all"\n',
            "grid.enumerate = 'all'",
            "one of 'combinations', 'product', 'multiset'",
        ),
        (HEADING + 'constraint = "one"\n', "grid.constraint = 'one'", "zero or none"),
        (
            HEADING + 'enumerate = "product"\n[grid.params]\nh_h1 = [0.0, -4.0]\n',
            "grid.params.h_h1 = [0.0, -4.0]",
            "[START, STOP, STEP], three finite numbers",
        ),
        (
            HEADING + 'enumerate = "product"\n[grid.params]\nh_h9 = [0.0, -4.0, 1.0]\n',
            "grid.params.h_h9 = (0.0, -4.0, 1.0)",
            "one of h_h1, h_h2, h_h3 (unknown parameter of heading",
        ),
        (
            HEADING + "[grid.search]\nomega_o = [1.0, 3.0, 1.0]\n",
            "grid.search.omega_o = (1.0, 3.0, 1.0)",
            "reference.smooth = true",
        ),
        (HEADING + "[refine]\n", "refine.coarse = <missing>", "a positive step"),
        (
            HEADING + "[refine]\ncoarse = 20.0\nfactor = 1\n",
            "refine.factor = 1",
            "an integer in [2, 1000]",
        ),
        (
            HEADING + '[refine]\ncoarse = 20.0\nverify = "yes"\n',
            "refine.verify = 'yes'",
            "true or false",
        ),
        (
            HEADING + "[refine]\ncoarse = 20.0\nkeep = 1.5\n",
            "refine.keep = 1.5",
            "an integer >= 1",
        ),
        (HEADING + "[refine]\ncoarse = 20.0\nsteps = 2\n", "refine.steps = 2", "one of the known"),
        (
            HEADING + '[reference]\nsignal = "chirp"\n',
            "reference.signal = 'chirp'",
            "one of 'schedule', 'step'",
        ),
        (
            HEADING + "[reference]\nduration = -3.0\n",
            "reference.duration = -3.0",
            "None or a positive finite number (s)",
        ),
        (
            HEADING + '[objective]\nerror = "mean"\n',
            "objective.error = 'mean'",
            "sum or integral",
        ),
        (HEADING + "[controller]\nphi = 0\n", "controller.phi = 0", "a positive finite number"),
        (HEADING + "[controller]\neta = -1.0\n", "controller.eta = -1.0", "a finite number >= 0"),
        (
            'subsystem = "surge"\n[grid]\naccuracy = 10.0\nrange = [0.0, 40.0]\n'
            "[controller]\neta = 1.0\n",
            "controller.eta = 1.0",
            "nothing for surge (the PI design has no eta or phi)",
        ),
        (
            HEADING + '[controller]\nantiwindup = "conditional"\n',
            "controller.antiwindup = 'conditional'",
            "nothing for a sliding-mode loop",
        ),
        (
            HEADING + "[engine]\nsubsteps = 1.5\n",
            "engine.substeps = 1.5",
            "an integer in [1, 10000]",
        ),
        (HEADING + '[engine]\nmethod = "RK4"\n', "engine.method = 'RK4'", "one of 'rk4'"),
        (HEADING + "[engine]\ndt = 0.0\n", "engine.dt = 0.0", "a positive finite number (s)"),
        (
            HEADING + "[engine]\nepsilon = 1.0\n",
            "engine.epsilon = 1.0",
            "a number in [0, 1)",
        ),
        (
            HEADING + '[robust]\nstatistic = "median"\n',
            "robust.statistic = 'median'",
            "one of 'mean', 'worst', 'percentile'",
        ),
        (f"robust = 3\n{HEADING}", "robust = 3", "None or a table"),
    ],
)
def test_each_section_names_field_value_and_expectation(tmp_path, text, field_value, expected):
    assert_names(file_refusal(tmp_path, text), field_value, expected)


def test_vehicle_of_a_record_and_of_a_file(tmp_path):
    rec = search.default_config("heading", accuracy=10).to_dict()
    rec["vehicle"] = {"name": "v", "toml": "x = ["}
    msg = refused(StudyConfig.from_dict, rec, source="study 'h'")
    assert msg.startswith("study 'h': vehicle.toml = 'x = [': expected the text of a vehicle file")
    rec["vehicle"] = {"name": "v"}
    msg = refused(StudyConfig.from_dict, rec)
    assert_names(msg, "vehicle.toml = <missing>", "a string")
    (tmp_path / "s.toml").write_text(f'vehicle = "nope.toml"\n{HEADING}')
    with pytest.raises(ValidationError, match="not found") as ei:
        search.load_config(tmp_path / "s.toml")
    assert str(tmp_path / "nope.toml") in str(ei.value)  # relative to the study file


def test_top_level_must_be_a_table():
    assert refused(StudyConfig.from_dict, [1], source="x") == (
        "x: top level = [1]: expected a table"
    )


# ------------------------------------------------------------------- keywords
@pytest.mark.parametrize(
    "kw,field_value,expected",
    [
        (dict(accuracy=0), "--accuracy = 0", "a positive step >= 1e-12"),
        (dict(accuracy="1"), "--accuracy = '1'", "a positive step"),
        (dict(accuracy=0.3), "--accuracy = 0.3", "a step that divides the range (0.3 does"),
        (dict(range=(0,)), "--range = (0,)", "[LO, HI], two finite numbers"),
        (dict(range=(5, 5)), "--range = [5, 5]", "LO != HI (5:5 is an empty range)"),
        (dict(range=(-1, -40)), "--range = [-1, -40]", "a range that includes 0 (-1..-40"),
        (dict(refine=4, keep=0), "--keep = 0", "an integer >= 1"),
        (dict(keep=3), "--keep = 3", "a refinement to apply to (--refine COARSE)"),
        (dict(refine=4, moves=-1), "--moves = -1", "an integer >= 0"),
        (dict(refine=4, halfwidth=0), "--halfwidth = 0", "a number in (0, 1e+06]"),
        (dict(refine=True), "--refine = True", "None, False, a RefineSpec or a positive step"),
        (dict(omega_o=0), "--omega-o = 0", "a positive finite number (rad/s)"),
        (dict(dt=-0.01), "--dt = -0.01", "a positive finite number (s)"),
        (dict(phi=0.0), "--phi = 0.0", "a positive finite number"),
        (dict(error="mean"), "--error = 'mean'", "sum or integral"),
        (dict(vehicle=3), "--vehicle = 3", "a Vehicle or a vehicle file path"),
        (dict(params={"h_h1": (0, -4)}), "--grid h_h1 = (0, -4)", "[START, STOP, STEP]"),
        (
            dict(params={"h_h1": (0, -4, 0.3)}),
            "--grid h_h1 = [0, -4, 0.3]",
            "a step that divides the range (0.3 does not divide the range 0..-4",
        ),
        (dict(search={"zeta_s": (0, 1, 1)}), "--grid zeta_s = (0, 1, 1)", "one of eta, phi"),
        (dict(accuracy_=1), "accuracy_ = 1", "one of the known keywords accuracy, range"),
        (dict(grid=3), "grid = 3", "a GridSpec"),
    ],
)
def test_keywords_are_named_as_options(kw, field_value, expected):
    assert_names(refused(search.default_config, "heading", **kw), field_value, expected)


def test_surge_keeps_no_eigenvalue_constraint():
    msg = refused(search.default_config, "surge", constraint="zero")
    assert_names(msg, "--constraint = 'zero'", "none for surge")


def test_unknown_subsystem():
    msg = refused(search.default_config, "roll")
    assert_names(msg, "subsystem = 'roll'", "surge, heading or diving")


@pytest.mark.parametrize(
    "kw,field_value,expected",
    [
        (dict(chunk_size=0), "--chunk-size = 0", "a positive integer"),
        (dict(chunk_size=2.5), "--chunk-size = 2.5", "a positive integer"),
        (dict(name="  "), "--study = '  '", "a non-empty name"),
        (dict(name=3), "--study = 3", "a non-empty name"),
        (dict(executor="spark"), "--executor = 'spark'", "local or dask"),
        (dict(scheduler="tcp://x:1"), "--scheduler = 'tcp://x:1'", "None with the local"),
    ],
)
def test_run_study_keywords(kw, field_value, expected):
    cfg = search.default_config("heading", accuracy=10)
    msg = refused(search.run_study, cfg, MemoryStore(), calibrate=False, **kw)
    assert_names(msg, field_value, expected)


def test_store_and_executor_arguments(tmp_path):
    assert_names(refused(open_store, 3), "store = 3", "a Store or a database path")
    msg = refused(SQLiteStore, tmp_path / "none.db", create=False)
    assert_names(msg, f"--db = '{tmp_path / 'none.db'}'", "an existing results database")
    msg = refused(SQLiteStore, tmp_path)
    assert_names(msg, f"--db = '{tmp_path}'", "a database file (this is a directory)")
    msg = refused(MemoryStore().top, 1, 3, by="error")
    assert_names(msg, "by = 'error'", "sae or iae")
    assert_names(refused(make_executor, "spark"), "--executor = 'spark'", "local or dask")
    msg = refused(make_executor, object())
    assert msg.startswith("executor = <object") and msg.endswith(
        ": expected local, dask, a Client or an executor object"
    )


def test_unknown_study_name(tmp_path):
    db = tmp_path / "s.db"
    search.run_study(search.default_config("surge", accuracy=20), db, name="s", calibrate=False)
    msg = refused(search.load_study, db, "nope")
    assert_names(msg, "--study = 'nope'", "one of s (the studies in")


# ------------------------------------------------------- what is recorded
def test_numbers_are_recorded_as_written(tmp_path):
    """Checking a value does not change it: the study's identity hashes its JSON."""
    f = tmp_path / "s.toml"
    f.write_text(
        HEADING
        + "[refine]\ncoarse = 20\nhalfwidth = 2\n[reference]\nomega_o = 3\n"
        + "[controller]\neta = 2\n[engine]\nbound = 1000000\n"
    )
    d = search.load_config(f).to_dict()
    assert type(d["refine"]["coarse"]) is int and type(d["refine"]["halfwidth"]) is int
    assert type(d["reference"]["omega_o"]) is int and type(d["controller"]["eta"]) is int
    assert type(d["engine"]["bound"]) is int
    # the grid's numbers are floats, as they always were
    assert type(d["grid"]["accuracy"]) is float
    kw = search.default_config("heading", accuracy=2, range=(0, -20), eta=2).to_dict()
    assert kw["grid"]["accuracy"] == 2.0 and type(kw["grid"]["accuracy"]) is float
    assert kw["grid"]["range"] == [0, -20] and type(kw["grid"]["range"][0]) is int
    assert type(kw["controller"]["eta"]) is int
    # an integral float is accepted where a count is expected, and recorded as an int
    cfg = search.default_config("heading", accuracy=0.5, refine=4.0, keep=2.0)
    assert cfg.refine.keep == 2 and type(cfg.refine.keep) is int


def test_a_record_reads_back_to_the_same_identity():
    for cfg in (
        search.default_config("heading"),
        search.default_config("diving"),
        search.default_config("surge", accuracy=10.0, search={"omega_o": (1.0, 3.0, 1.0)}),
    ):
        back = StudyConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
        assert back.identity() == cfg.identity() and back.to_dict() == cfg.to_dict()


# --------------------------------------------------- any dict: a config or a refusal
_KEYS = [
    "subsystem",
    "description",
    "vehicle",
    "grid",
    "refine",
    "reference",
    "objective",
    "controller",
    "engine",
    "table2",
    "robust",
    "accuracy",
    "range",
    "params",
    "search",
    "coarse",
    "factor",
    "keep",
    "moves",
    "smooth",
    "bound",
    "error",
    "toml",
    "h_h1",
    "eta",
]
_WORDS = ["heading", "surge", "diving", "sum", "product", "zero", "none", "rk4", "schedule"]
_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 2, 10, -40, 0.5, 1e-12, 1e-14, 1e300]),
    st.text(max_size=6),
    st.sampled_from(_WORDS),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.sampled_from(_KEYS) | st.text(max_size=4), inner, max_size=4)
    ),
    max_leaves=12,
)
_BASES = [
    search.default_config("heading", accuracy=10).to_dict(),
    search.default_config("diving", accuracy=0.5, range=(0, -4)).to_dict(),
    search.default_config(
        "surge", accuracy=10, params={"zeta_s": (0, 40, 20)}, search={"omega_o": (1, 3, 1)}
    ).to_dict(),
    tomllib.loads(
        HEADING + "[refine]\ncoarse = 20.0\n[table2]\nerror = 1.0\nparams = [0.0, -1.0, -2.0]\n"
    ),
]


@st.composite
def _study_dicts(draw):
    """A valid study record with a few fields replaced, deleted or added, at any depth."""
    d = copy.deepcopy(draw(st.sampled_from(_BASES)))
    for _ in range(draw(st.integers(1, 3))):
        node = d
        while True:
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            if not keys:
                break
            k = draw(st.sampled_from(keys))
            child = node[k]
            if isinstance(child, (dict, list)) and child and draw(st.booleans()):
                node = child
                continue
            action = draw(st.sampled_from(["replace", "delete", "add"]))
            if action == "replace":
                node[k] = draw(_VALUES)
            elif action == "delete" and isinstance(node, dict):
                del node[k]
            elif isinstance(node, dict):
                node[draw(st.sampled_from(_KEYS))] = draw(_VALUES)
            break
    return d


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(_study_dicts() | _VALUES)
def test_from_dict_returns_a_config_or_raises_validation_error(d):
    try:
        cfg = StudyConfig.from_dict(d, source="x.toml")
    except ValidationError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("x.toml: ") and "expected" in msg, msg
        return
    assert isinstance(cfg, StudyConfig)
    json.dumps(cfg.to_dict())  # what a database records
    assert math.isfinite(cfg.grid.accuracy) and len(cfg.identity()) == 64
