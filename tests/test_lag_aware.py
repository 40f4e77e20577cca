"""The lag-aware sliding mode and the thrust-bounded switching term.

References: the augmented model (x, F) with ``lag F_dot = u - F`` written out here from
the hand models of tests/test_control.py, python-control's ``acker`` on it, and a
per-candidate closed loop written out here (the controller's model of F by the exact
first-order lag of the clipped command; the plant by solve_ivp over each zero-order-hold
interval, as tests/test_scenarios_engine.py's reference).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog
from test_control import _check_design, _hand_model
from test_scenarios_engine import TOL, Tmat, V, _case, lag_step, ode, rel, subsystem_rhs

import auvtune as at
from auvtune import reference as R
from auvtune.control import Status, bounded_switching
from auvtune.engine import CombinedDesign, design_force
from auvtune.errors import ValidationError
from auvtune.search import default_config
from auvtune.simulation import param_names
from auvtune.thrusters import ThrusterModel, default_model

LAG = 0.1
VT = V.with_thrusters(default_model())


def _augmented(sub, lag=LAG):
    A, b = _hand_model(sub)
    n = len(b)
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n], Aa[:n, n], Aa[n, n] = A, b, -1 / lag
    ba = np.zeros(n + 1)
    ba[n] = 1 / lag
    return Aa, ba


@pytest.mark.parametrize(
    "sub, lam",
    [
        ("heading", (0, -39, -40, -10)),
        ("heading", (0, -2, -20, -40)),
        ("heading", (-5, 0, -5, -5)),  # repeated
        ("diving", (0, -1, -4, -10, -10)),
        ("diving", (-2, 0, -1, -3, -20)),
    ],
)
def test_lag_aware_design_places_one_more_eigenvalue_on_the_augmented_plant(sub, lam):
    Aa, ba = _augmented(sub)
    d = at.design_smc(V, sub, [lam], lag=LAG)
    assert d.status[0] == Status.OK, d.reason(0)
    assert d.k.shape == (1, len(lam)) and d.lag == LAG and d.lag_aware
    _check_design(d, 0, lam, Aa, ba, tol_poly=1e-7)
    np.testing.assert_allclose(d.A, Aa, rtol=1e-12)


def test_the_papers_design_is_unchanged_and_counts_are_checked():
    p = at.design_smc(V, "heading", [[0, -39, -40]])
    assert p.lag == 0 and not p.lag_aware and p.k.shape == (1, 3)
    with pytest.raises(ValidationError, match="one more, for the thrust lag"):
        at.design_smc(V, "heading", [[0, -39, -40]], lag=LAG)
    with pytest.raises(ValidationError, match="lag = -0.1"):
        at.design_smc(V, "heading", [[0, -1, -2, -3]], lag=-0.1)
    assert param_names("heading", V, LAG) == ("h_h1", "h_h2", "h_h3", "h_h4")
    assert param_names("diving", V, LAG) == ("h_d1", "h_d2", "h_d3", "h_d4", "h_d5")
    # the BlueROV2's decoupled heading: the controllable part (r, psi) and F
    b2 = at.load_vehicle("bluerov2")
    assert param_names("heading", b2, LAG) == ("h_h1", "h_h2", "h_h3")
    d = at.design_smc(b2, "heading", [[0, -2, -10]], lag=LAG)
    assert d.status[0] == Status.OK and d.h[0, 0] == 0.0  # h sees no sway


def _reference_loop(sub, d, ref, thr, *, cur, noise, tl, fd):
    """The lag-aware loop from the equations: one candidate, one subsystem.

    ``fd``: (K + 1, 2) the desired applied force and its derivative; the controller's
    model of F follows the clipped command through the exact lag (as the thrusters).
    """
    K1, dt = ref.steps, ref.dt
    T = Tmat(V)
    a = np.linalg.pinv(T)[:, {"heading": 5, "diving": 2}[sub]]
    axis = {"heading": 5, "diving": 2}[sub]
    Aub = np.concatenate([a[:, None], -a[:, None]])
    bub = np.concatenate([np.array(thr.f_max), -np.array(thr.f_min)])
    F_hi = linprog([-1.0], A_ub=Aub, b_ub=bub, bounds=[(None, None)]).x[0]
    F_lo = linprog([1.0], A_ub=Aub, b_ub=bub, bounds=[(None, None)]).x[0]
    idx = {"heading": [7, 11, 5], "diving": [8, 10, 4, 2]}[sub]
    n = len(idx)
    k, h, hb = d.k[0], d.h[0], d.hb[0]
    xd, xdd = at.reference.desired_state(sub, ref, V, "paper")
    y = np.zeros(12)
    fl = np.zeros(5)
    Fm = 0.0  # the controller's model of the applied force
    out = {"x": np.zeros((K1, n)), "F": np.zeros(K1), "f": np.zeros((K1, 5))}
    for kk in range(K1):
        xm = np.append((y + noise[kk])[idx], Fm)
        xa_d = np.append(xd[kk], fd[kk, 0])
        xa_dd = np.append(xdd[kk], fd[kk, 1])
        s = h @ (xm - xa_d)
        F = -k @ xm + (h @ xa_dd - math.tanh(s)) / hb  # eta = phi = 1
        out["x"][kk], out["F"][kk] = y[idx], F
        Fc = min(max(F, F_lo), F_hi)
        Fm = lag_step(Fc, Fm, LAG, dt)[1]
        fapp = np.zeros(5)
        for j in range(5):
            fapp[j], fl[j] = lag_step(a[j] * Fc, fl[j], LAG, dt)
        out["f"][kk] = fapp
        if kk == K1 - 1:
            break
        tau = np.zeros(6)
        tau[axis] = (T @ fapp)[axis]

        y[idx] = ode(subsystem_rhs(idx, tau, cur[kk], tl[kk]), y[idx], kk * dt, (kk + 1) * dt)
    return out


def _desired_force(sub, ref):
    """F_d = (m_eff xdot_d - linear terms of x_d) on the input's row, from Table 1's
    values written out here, and its forward difference."""
    xd, xdd = at.reference.desired_state(sub, ref, V, "paper")
    if sub == "heading":  # (I_z - N_rdot) r_dot = N_v v + N_r r + N
        fd = (0.015 - 0.5) * xdd[:, 1] - (10 * xd[:, 0] + 1.3 * xd[:, 1])
    else:  # (m - Z_wdot) w_dot = Z_w w + Z_q q + Z
        fd = 6.5 * xdd[:, 0] - (-3 * xd[:, 0] + 1 * xd[:, 1])
    # the derivative over the interval each command is held for (forward difference)
    return np.column_stack([fd, np.append(np.diff(fd) / ref.dt, 0.0)])


@pytest.mark.parametrize(
    "sub, lam", [("heading", (0, -5, -8, -12)), ("diving", (0, -1, -2, -3, -10))]
)
def test_lag_aware_loop_vs_reference_with_limits_lag_noise_current(sub, lam, accuracy):
    """Small limits (the loop saturates), a lag, noise, a current and T_loss; a sine
    reference so that the desired force F_d and its derivative are not zero."""
    _, cur, noise, tl = _case(sub, 8.0)
    K1 = cur.shape[0]
    t = np.arange(K1) * 0.01
    w = 0.8
    ref = R.Reference(
        "sine", 0.01, 0.5 * np.sin(w * t), 0.5 * w * np.cos(w * t), -0.5 * w * w * np.sin(w * t)
    )
    thr = ThrusterModel(f_min=(-6.0,) * 5, f_max=(8.0,) * 5, lag=LAG)
    vt = V.with_thrusters(thr)
    d = at.design_smc(vt, sub, [lam], lag=LAG)
    env = at.Environment(current=cur, noise=noise, tloss=tl)
    res = at.simulate_smc(vt, d, ref, environment=env, record=1)
    fd = _desired_force(sub, ref)
    assert np.abs(fd[:, 0]).max() > 0.1 and np.abs(fd[:, 1]).max() > 0.1
    out = _reference_loop(sub, d, ref, thr, cur=cur, noise=noise, tl=tl, fd=fd)
    tr = res.trajectory(0)
    names = {"heading": ["v", "r", "psi"], "diving": ["w", "q", "theta", "z_n"]}[sub]
    x = np.column_stack([tr[c] for c in names])
    accuracy(f"lag-aware {sub}: states", rel(x, out["x"]), TOL)
    accuracy(
        f"lag-aware {sub}: force commanded",
        rel(tr["N" if sub == "heading" else "Z"], out["F"]),
        TOL,
    )
    f = np.column_stack([tr[f"f{j}"] for j in range(1, 6)])
    accuracy(f"lag-aware {sub}: applied thrusts", rel(f, out["f"]), TOL)
    assert res.time_in_saturation[0] > 0  # the case saturates


def test_lag_aware_keeps_the_papers_fast_design_stable_under_the_lag():
    """Lag only (no limits): the paper's heading optimum diverges; designed with the lag
    (its own eigenvalue -1 / lag beside) it runs, near the ideal loop's error."""
    vl = V.with_thrusters(ThrusterModel(lag=LAG, limits=False))
    ref = R.schedule("heading")
    ideal = at.simulate_smc(V, at.design_smc(V, "heading", [[0, -39, -40]]), ref)
    paper = at.simulate_smc(vl, at.design_smc(vl, "heading", [[0, -39, -40]]), ref)
    aware = at.simulate_smc(vl, at.design_smc(vl, "heading", [[0, -39, -40, -50]], lag=LAG), ref)
    assert paper.status[0] == Status.DIVERGED
    assert aware.status[0] == Status.OK
    assert aware.sae[0] < 1.1 * ideal.sae[0]


def test_bounded_switching_caps_the_term_at_the_thrust_and_keeps_its_slope():
    d = at.design_smc(VT, "heading", [[0, -39, -40], [0, -2, -20], [0, 0, -3]])
    F = design_force(VT, "heading")
    assert 0 < F < math.inf
    # the yaw moment the T200s give (N m), from the limits through pinv(T)'s column
    a = np.linalg.pinv(Tmat(V))[:, 5]
    lo, hi = VT.thrusters.limits_for(5)
    bound = min(min(hi[j] / abs(a[j]), -lo[j] / abs(a[j])) for j in range(5) if a[j] != 0)
    assert F == pytest.approx(bound, rel=1e-12)
    eta, phi = bounded_switching(d, np.array([1.0, 1e-4, 1.0]), np.array([1.0, 2.0, 1.0]), F)
    assert eta[0] == pytest.approx(abs(d.hb[0]) * F, rel=1e-12)  # capped: |eta / h^T b| = F
    assert eta[0] / phi[0] == pytest.approx(1.0, rel=1e-12)  # slope kept
    assert (eta[1], phi[1]) == (1e-4, 2.0)  # within the thrust: unchanged
    assert (eta[2], phi[2]) == (1.0, 1.0)  # a failed design: untouched
    assert d.status[2] == Status.DESIGN_FAILED
    same = bounded_switching(d, np.ones(3), np.ones(3), math.inf)
    assert np.array_equal(same[0], np.ones(3))
    ref = R.schedule("heading")
    cap = at.simulate_smc(VT, d, ref, eta=1.0, phi=1.0, bound_switching=True)
    e1, p1 = bounded_switching(d, np.ones(3), np.ones(3), F)
    low = at.simulate_smc(VT, d, ref, eta=e1, phi=p1)
    assert np.array_equal(cap.sae[:2], low.sae[:2])
    assert cap.sae[0] != at.simulate_smc(VT, d, ref).sae[0]  # the bound did act


def test_the_combined_vehicle_refuses_a_lag_aware_design():
    d = CombinedDesign(
        surge=at.design_pi(VT, 2.0, 9.0),
        heading=at.design_smc(VT, "heading", [[0, -2, -20, -40]], lag=LAG),
        diving=at.design_smc(VT, "diving", [[0, -1, -2, -3]]),
    )
    with pytest.raises(ValidationError, match=r"design.heading.lag = 0.1: expected 0"):
        at.simulate_vehicle(VT, d, heading=R.schedule("heading"))


def test_lag_aware_study_configuration():
    base = default_config("heading")
    assert "lag_aware" not in base.to_dict()["controller"]  # identities unchanged
    cfg = base.replace(vehicle=VT, lag_aware=True)
    assert cfg.names == ("h_h1", "h_h2", "h_h3", "h_h4") and cfg.design_lag == LAG
    assert cfg.table2 is None  # Table 2's optimum has three eigenvalues
    assert cfg.identity() != base.replace(vehicle=VT).identity()
    back = type(cfg).from_dict(cfg.to_dict())
    assert back.identity() == cfg.identity() and back.lag_aware
    with pytest.raises(ValidationError, match="--lag-aware = True: expected a vehicle with a"):
        base.replace(lag_aware=True)  # ideal thrusters: no lag to design on
    with pytest.raises(ValidationError, match="--lag-aware = True: expected false for surge"):
        default_config("surge").replace(vehicle=VT, lag_aware=True)
    with pytest.raises(ValidationError, match="--bound-switching = True: expected a vehicle"):
        base.replace(bound_switching=True)


def test_lag_aware_in_a_study_file_and_on_the_command_line(tmp_path, capsys):
    from cli_helpers import one_line_error, run, run_json

    from auvtune import search

    p = tmp_path / "s.toml"
    p.write_text(
        'subsystem = "heading"\n[grid]\naccuracy = 10.0\nrange = [0.0, -40.0]\n'
        "[controller]\nlag_aware = true\n"
    )
    code, _, err = run(["tune", "heading", "--study-file", p, "--db", tmp_path / "a.db"], capsys)
    one_line_error(code, err, "controller.lag_aware = True", "thrust lag", "--thrusters t200")
    code, _, err = run(
        ["tune", "heading", "--controller", "lag-aware", "--db", tmp_path / "a.db"], capsys
    )
    one_line_error(code, err, "--controller = 'lag-aware'", "ideal thrusters")
    code, _, err = run(
        ["tune", "surge", "--controller", "lag-aware", "--db", tmp_path / "a.db"], capsys
    )
    one_line_error(code, err, "--controller = 'lag-aware'", "paper or antiwindup for surge")
    code, _, err = run(
        ["tune", "diving", "--controller", "antiwindup", "--db", tmp_path / "a.db"], capsys
    )
    one_line_error(code, err, "--controller = 'antiwindup'", "paper or lag-aware")
    p.write_text(p.read_text().replace("lag_aware", "bound_switching").replace("heading", "surge"))
    code, _, err = run(["tune", "surge", "--study-file", p, "--db", tmp_path / "a.db"], capsys)
    one_line_error(code, err, "controller.bound_switching = True", "nothing for surge")
    # a five-eigenvalue diving study: the store's p5, the ranking's names
    out = run_json(
        [
            "tune",
            "diving",
            "--controller",
            "lag-aware",
            "--thrusters",
            "t200",
            "--accuracy",
            "2",
            "--range",
            "0:-10",
            "--no-refine",
            "--json",
            "--db",
            tmp_path / "d.db",
        ],
        capsys,
    )
    assert list(out["best"]["params"]) == ["h_d1", "h_d2", "h_d3", "h_d4", "h_d5"]
    st = search.load_study(tmp_path / "d.db", out["study"])
    assert st.config.lag_aware and st.config.vehicle.thrusters.lag == LAG
    top = st.top(3)
    assert len(top) == 3 and all(len(t.params) == 5 for t in top)
    assert [t.error for t in top] == sorted(t.error for t in top)
    out = run_json(
        [
            "robust",
            "heading",
            "--controller",
            "lag-aware",
            "--accuracy",
            "10",
            "--json",
            "--db",
            tmp_path / "r.db",
        ],
        capsys,
    )
    assert len(out["best"]["params"]) == 4 and out["scenarios"] == 32


def test_a_jump_of_the_desired_force_is_one_samples_impulse_of_its_size():
    """On the smoothed schedule the filter's acceleration jumps at every step, and with it
    F_d: its derivative is nonzero only on the sample before each jump's interval ends, and
    sums to the jump (no half impulse ahead of it, none doubled at t = 0)."""
    from auvtune.engine import lag_desired

    ref = R.make("schedule", "heading", smooth=True, omega_o=2.0)
    d = at.design_smc(VT, "heading", [[0, -2, -20, -40]], lag=LAG)
    des = [at.reference.desired_state("heading", ref, VT, "paper")]
    fd, fdd = lag_desired(d, des, ref.dt)[0].T
    want = _desired_force("heading", ref)
    np.testing.assert_allclose(fd, want[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fdd, want[:, 1], rtol=1e-9, atol=1e-9)
    assert np.sum(fdd) * ref.dt == pytest.approx(fd[-1] - fd[0], abs=1e-9)
    jumps = np.flatnonzero(np.abs(np.diff(fd)) > 0.5)  # the steps of the schedule
    assert len(jumps) == 5
    for k in jumps:
        assert fdd[k] * ref.dt == pytest.approx(fd[k + 1] - fd[k], rel=1e-9)
        assert abs(fdd[k - 1]) < abs(fdd[k]) / 50  # nothing of it a sample early


def test_lag_aware_lanes_that_stop_leave_the_others_figures_unchanged():
    """Half of a block pruned early: the lag-aware rows are carried when the running lanes
    are moved together, so the others' figures are those of the batch without pruning."""
    rng = np.random.default_rng(3)
    lam = np.column_stack(
        [
            np.zeros(256),
            -rng.uniform(0.5, 5, 256),
            -rng.uniform(6, 20, 256),
            -rng.uniform(21, 40, 256),
        ]
    )
    d = at.design_smc(VT, "heading", lam, lag=LAG)
    ref = R.schedule("heading")
    full = at.simulate_smc(VT, d, ref)
    cut = np.where(np.arange(256) % 2 == 0, 1.0, np.inf)  # every other one stops at once
    part = at.simulate_smc(VT, d, ref, prune=cut)
    keep = np.arange(256) % 2 == 1
    assert np.all(part.status[~keep] == Status.PRUNED)
    assert np.array_equal(part.sae[keep], full.sae[keep])
    assert np.array_equal(part.thrust_tv[keep], full.thrust_tv[keep])


def test_the_controllers_section_skips_what_the_thrusters_do_not_have(tmp_path):
    """Thrusters without lag and without limits: no lag-aware or bounded rows, said so, and
    no failure after the stages before it."""
    from auvtune.report import controllers_study
    from auvtune.report.controllers import controllers_section

    vt = V.with_thrusters(ThrusterModel(lag=0.0, limits=False))
    rob = {"subsystems": {"surge": {"rows": {}}}}
    res = controllers_study(V, vt, tmp_path / "r.db", tmp_path, rob, quick=True)
    for sub in ("heading", "diving"):
        info = res["subsystems"][sub]
        assert "no lag" in info["skipped"]
        assert not any(r.startswith("lag") for r in info["rows"]) and "robust" in info["rows"]
    text = "\n".join(p for sec in controllers_section(res, tmp_path) for p in sec.paragraphs)
    assert "No lag-aware rows: the thrusters have no lag" in text


def test_controller_options_that_contradict_each_other_are_refused(tmp_path, capsys):
    from cli_helpers import one_line_error, run

    db = tmp_path / "c.db"
    cases = [
        (
            ["tune", "surge", "--controller", "antiwindup", "--antiwindup", "none"],
            ("--antiwindup = 'none'", "an anti-windup kind with --controller antiwindup"),
        ),
        (
            ["tune", "heading", "--controller", "paper", "--antiwindup", "conditional"],
            ("--antiwindup = 'conditional'", "the anti-windup is the surge PI's"),
        ),
        (
            ["tune", "surge", "--controller", "paper", "--antiwindup", "conditional"],
            ("--antiwindup = 'conditional'", "eq. 5's PI has none"),
        ),
        (
            ["tune", "heading", "--grid", "h_h4=0:-10:5"],
            ("--grid h_h4", "the lag-aware design's", "--controller lag-aware"),
        ),
        (
            ["tune", "surge", "--bound-switching", "--thrusters", "t200"],
            ("--bound-switching = True", "an option of the sliding mode"),
        ),
        (  # the lag-aware design's count, without the lag-aware controller
            ["simulate", "heading", "--params=0,-2,-36,-40", "--out", tmp_path],
            ("--params = (0.0, -2.0, -36.0, -40.0)", "expected 3 numbers", "lag-aware"),
        ),
        (
            ["simulate", "diving", "--params=0,-1,-2,-2.5,-3", "--out", tmp_path],
            ("expected 4 numbers (h_d1, h_d2, h_d3, h_d4)", "--controller lag-aware"),
        ),
    ]
    for argv, words in cases:
        extra = [] if argv[0] == "simulate" else ["--db", db]
        code, _, err = run([*argv, *extra], capsys)
        one_line_error(code, err, *words)


def test_a_model_without_limits_round_trips_through_its_table():
    """Infinite limits are not written (a file holds finite numbers), and a table with
    limits = false and none given reads back as the same model, so a study's record of
    such a vehicle rebuilds it."""
    from auvtune.thrusters import model_from_dict

    m = ThrusterModel(lag=0.05, limits=False)
    d = m.to_dict()
    assert "max_forward" not in d and "max_reverse" not in d
    back = model_from_dict(d)
    assert back.to_dict() == d and back.limits is False and back.lag == 0.05
    assert model_from_dict(default_model().to_dict()) == default_model()


def test_simulate_runs_the_controller_a_study_tuned(capsys):
    """``simulate --controller lag-aware`` and ``--controller antiwindup --tracking-time``:
    the figures of the library's run of the same design."""
    from cli_helpers import run_json

    out = run_json(
        [
            "simulate",
            "heading",
            "--params=0,-2,-36,-40",
            "--controller",
            "lag-aware",
            "--thrusters",
            "t200",
            "--json",
        ],
        capsys,
    )
    d = at.design_smc(VT, "heading", [[0, -2, -36, -40]], lag=LAG)
    r = at.simulate_smc(VT, d, R.schedule("heading"))
    assert out["controller"] == "lag-aware" and out["sae"] == r.sae[0]
    assert out["k"] == d.k[0].tolist() and len(out["h"]) == 4
    out = run_json(
        [
            "simulate",
            "surge",
            "--params=2,40",
            "--controller",
            "antiwindup",
            "--tracking-time",
            "0.01",
            "--thrusters",
            "t200",
            "--json",
        ],
        capsys,
    )
    pi = at.design_pi(VT, 2.0, 40.0, "back-calculation-delivered", 0.01)
    assert out["antiwindup"] == "back-calculation-delivered"
    assert out["sae"] == at.simulate_surge(VT, pi, R.schedule("surge")).sae[0]


def test_robust_takes_the_refinement_options_its_messages_name(tmp_path, capsys):
    """``robust diving`` refines by default (Table 2's diving row); the refusal of an accuracy
    coarser than the refinement's start names --no-refine, which robust takes."""
    from cli_helpers import one_line_error, run, run_json

    from auvtune import search

    db = tmp_path / "r.db"
    code, _, err = run(["robust", "diving", "--accuracy", "2", "--db", db], capsys)
    one_line_error(code, err, "refine.coarse = 1.0", "--no-refine")
    out = run_json(
        [
            "robust",
            "diving",
            "--accuracy",
            "2",
            "--range",
            "0:-6",
            "--no-refine",
            "--json",
            "--db",
            db,
        ],
        capsys,
    )
    st = search.load_study(db, out["study"])
    assert st.config.refine is None and [lv.kind for lv in st.levels] == ["grid"]
    code, _, err = run(["robust", "diving", "--refine", "2", "--no-refine", "--db", db], capsys)
    one_line_error(code, err, "--refine = 2", "either --refine or --no-refine")
