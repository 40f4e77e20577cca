"""``auvtune simulate``: one controller on one reference, its figures and plots."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich.table import Table

from .. import reference as refmod
from .. import search
from ..control import Status
from ..engine import Settings
from ..environment import Environment
from ..errors import DesignError
from ..plots import active_output, plot_response
from ..simulation import (
    PARAM_NAMES,
    check_params,
    design_candidates,
    param_names,
    trajectory_columns,
)
from ..simulation import simulate as simulate_one
from ..validation import invalid
from .app import cli
from .options import (
    SUBSYSTEM,
    Checked,
    OutputPath,
    check_samples,
    check_sliding_mode,
    check_smoothing,
    check_trajectory,
    controller_overrides,
    declared,
    option,
    options,
    vehicle_option,
    with_overrides,
)
from .output import console, emit_json, show_table, write_csv


@cli.command(short_help="Simulate one controller and print its figures (and plots).")
@click.argument("subsystem", type=Checked(SUBSYSTEM))
@click.option(
    "--params",
    "params",
    required=True,
    type=declared("--params"),
    help="Design parameters: zeta_s,omega_ns (surge); h_h1,h_h2,h_h3 (heading); "
    "h_d1,h_d2,h_d3,h_d4 (diving). Use --params=-0,-39,-40 for negatives.",
)
@option("--signal", default="schedule", show_default=True)
@click.option("--smooth", is_flag=True, help="Pass the reference through the smoothing filter.")
@click.option(
    "--omega-o",
    default=2.0,
    show_default=True,
    type=declared("--omega-o"),
    help="Smoothing filter omega_o.",
)
@options("--eta", "--phi")
@click.option(
    "--dt",
    default=refmod.DEFAULT_DT,
    show_default=True,
    type=declared("--dt"),
    help="Controller sample interval (s).",
)
@click.option(
    "--substeps",
    default=1,
    show_default=True,
    type=declared("--substeps"),
    help="Plant integration steps per dt.",
)
@click.option("--method", default="rk4", show_default=True, type=declared("--method"))
@click.option(
    "--duration",
    default=None,
    type=declared("--duration"),
    help="Duration (s); default 30 for the schedule, 10 for test signals.",
)
@options(option("--desired", default="paper", show_default=True), "--vehicle", "--thrusters")
@click.option(
    "--current",
    default=None,
    metavar="V_N,V_E,V_D",
    type=declared("--current"),
    help="Constant ocean current in the NED frame (m/s), e.g. --current=-0.2,0,0.",
)
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=OutputPath(directory=True),
    help="Write trajectory.csv and response.png/.svg/.pdf here.",
)
@options("--controller", "--antiwindup", "--tracking-time", "--bound-switching", "--json")
def simulate(
    subsystem,
    params,
    signal,
    smooth,
    omega_o,
    eta,
    phi,
    dt,
    substeps,
    method,
    duration,
    desired,
    vehicle_file,
    thrusters,
    current,
    out_dir,
    controller,
    antiwindup,
    tracking_time,
    bound_switching,
    as_json,
):
    """Simulate one controller of SUBSYSTEM (surge, heading, diving) and print its figures."""
    check_sliding_mode(subsystem)
    check_smoothing(smooth)
    check_samples(signal, duration, dt)
    v = vehicle_option(vehicle_file, thrusters)
    # the controller a tuned study names (--controller, --antiwindup, ...), checked as a
    # study's configuration is
    ctl = None
    if (controller, antiwindup, tracking_time, bound_switching) != (None, None, None, False):
        over = controller_overrides(subsystem, controller, antiwindup, bound_switching)
        ctl = with_overrides(
            search.default_config(subsystem),
            {**over, "tracking_time": tracking_time, "vehicle": v},
        )
    lag = 0.0 if ctl is None else ctl.design_lag
    if lag == 0.0 and subsystem != "surge":  # one number too many: the lag-aware design's count
        names = param_names(subsystem, v)
        full = names == PARAM_NAMES[subsystem]  # a reduced vehicle has its own refusal
        if full and np.ndim(params) == 1 and len(params) == len(names) + 1:
            raise invalid(
                "params",
                tuple(params),
                f"{len(names)} numbers ({', '.join(names)}); {len(names) + 1} are the "
                "lag-aware design's: add --controller lag-aware (on a vehicle with a thrust lag)",
            )
    params = check_params(subsystem, params, v, lag)
    settings = Settings(dt=dt, substeps=substeps, method=method, desired=desired)
    ref = refmod.make(signal, subsystem, dt=dt, duration=duration, smooth=smooth, omega_o=omega_o)
    check_trajectory(subsystem, ref, v.thruster_names)
    env = Environment(current=None if current is None else list(current))
    design = design_candidates(
        v,
        subsystem,
        params,
        antiwindup="none" if ctl is None else ctl.antiwindup,
        tracking_time=None if ctl is None else ctl.tracking_time,
        lag=lag,
    )
    res = simulate_one(
        v,
        subsystem,
        params,
        ref,
        eta=eta,
        phi=phi,
        settings=settings,
        record=1,
        environment=env,
        design=design,
        bound_switching=bool(ctl is not None and ctl.bound_switching),
    )
    summary = res.summary(0)
    if subsystem != "surge":
        summary["design_reason"] = design.reason(0)
        summary["k"] = design.k[0].tolist()
        summary["h"] = design.h[0].tolist()
    title = f"{subsystem} {signal}{' (smoothed)' if smooth else ''}"
    out = {
        "subsystem": subsystem,
        "params": params[0].tolist(),
        "signal": signal,
        "smoothed": smooth,
        "eta": eta if subsystem != "surge" else None,
        "phi": phi if subsystem != "surge" else None,
        "dt": dt,
        "duration": float((ref.steps - 1) * dt),
        "vehicle": v.name,
        "thrusters": "ideal" if v.thrusters is None else v.thrusters.to_dict(),
        "current": current,
        "controller": "lag-aware"
        if lag > 0
        else ("antiwindup" if ctl and ctl.antiwindup != "none" else "paper"),
        "antiwindup": None if ctl is None else ctl.antiwindup,
        **summary,
    }
    if out_dir and res.status[0] != Status.DESIGN_FAILED:
        how = out["controller"] + (
            f" controller, {v.thrusters.curve or 'custom'} thrusters"
            if v.thrusters is not None
            else " controller, ideal thrusters"
        )
        out["files"] = _write_response(
            Path(out_dir),
            res.trajectory(0),
            subsystem,
            f"{title}, params {params[0].tolist()}, {how}",
        )
    if as_json:
        emit_json(out)
    if res.status[0] == Status.DESIGN_FAILED:
        # A set that cannot be designed is bad input for a single simulation.
        shown = search.format_values(params[0], negative=None, short=True)
        raise DesignError(f"--params = {shown}: design failed: {summary.get('design_reason')}")
    if as_json:
        return
    t = Table(title=f"{subsystem} on {signal}{' (smoothed)' if smooth else ''}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("status", Status(int(res.status[0])).text)
    t.add_row("sum of |e| over samples (sae)", f"{summary['sae']:.6g}")
    t.add_row("integral of |e| (iae = sae dt)", f"{summary['iae']:.6g}")
    t.add_row("responsiveness eq. (10) %", f"{summary['responsiveness']:.4g}")
    t.add_row(
        "  excluded near-zero samples", f"{summary['excluded_samples']} of {summary['samples']}"
    )
    t.add_row("normalised responsiveness %", f"{summary['normalised_responsiveness']:.4g}")
    t.add_row("peak |f_i| (N)", ", ".join(f"{x:.4g}" for x in summary["peak_thrust"]))
    t.add_row(
        "total variation of f_i (N)",
        ", ".join(f"{x:.4g}" for x in summary["thrust_total_variation"]),
    )
    if v.thrusters is not None:
        t.add_row(
            "time in saturation (s: the limits cut the demand)",
            f"{summary['time_in_saturation']:.4g}",
        )
    show_table(t)
    for f in out.get("files", []):
        console.print(f"wrote {f}")


def _write_response(d: Path, tr: dict, subsystem: str, label: str) -> list[str]:
    """``trajectory.csv`` and ``response.png`` (and its other formats) of one simulated
    trajectory in ``d``: the files written."""
    d.mkdir(parents=True, exist_ok=True)
    cols = trajectory_columns(subsystem, tr["thrusters"]) + tuple(
        c for c in tr if c.endswith("_applied")
    )
    rows = ([f"{x:.10g}" for x in row] for row in zip(*(tr[c] for c in cols)))
    write_csv(d / "trajectory.csv", cols, rows)
    tracked = {"surge": "u", "heading": "psi", "diving": "z_n"}[subsystem]
    png = Path(plot_response([(label, tr)], d / "response.png", tracked=tracked))
    return [str(d / "trajectory.csv")] + [
        str(png.with_suffix(f".{ext}")) for ext in active_output().formats
    ]
