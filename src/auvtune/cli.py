"""Command-line interface: a thin layer over the library API.

Every deliberate error (:class:`~auvtune.errors.AuvtuneError`) becomes one line
on stderr and exit code 2; click's own usage errors also exit with 2.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from . import __version__
from . import reference as refmod
from .control import STATUS_NAMES
from .errors import AuvtuneError, ValidationError

console = Console()
err_console = Console(stderr=True)


def parse_floats(text: str, option: str) -> list[float]:
    """Parse ``"0,-39,-40"`` into floats, naming the option on failure."""
    try:
        vals = [float(x) for x in text.split(",") if x.strip() != ""]
    except ValueError:
        raise ValidationError(f"{option} = {text!r}: expected comma-separated numbers") from None
    if not vals:
        raise ValidationError(f"{option} = {text!r}: expected comma-separated numbers")
    return vals


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _finite(o):
    """Strict JSON: NaN and infinities become null."""
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    if isinstance(o, np.generic):
        return _finite(o.item())
    return o


def emit_json(obj) -> None:
    """Print one strict JSON object (non-finite numbers as null)."""
    click.echo(json.dumps(_finite(obj), default=_json_default, allow_nan=False))


@click.group()
@click.version_option(__version__, prog_name="auvtune")
def cli():
    """auvtune: model, tune and check the motion controllers of a small AUV."""


# ----------------------------------------------------------------- vehicle show
@cli.group()
def vehicle():
    """Inspect vehicle files."""


@vehicle.command("show")
@click.argument("file", required=False, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def vehicle_show(file, as_json):
    """Print a vehicle's parameters and derived quantities (default: the paper's BlueROV)."""
    from .dynamics import SUBSYSTEMS, linear_model, thruster_matrix, velocity_model
    from .vehicle import SCHEMA, load_vehicle

    v = load_vehicle(file)
    lin = {}
    for s in SUBSYSTEMS:
        A, b = linear_model(v, s)
        lin[s] = {"A": A, "b": b, "eigenvalues": np.linalg.eigvals(A)}
    vel_eig = np.linalg.eigvals(velocity_model(v))
    if as_json:
        emit_json({
            "name": v.name, "source": v.source, "parameters": v.parameters(), "W": v.W,
            "effective": v.effective, "assumptions": v.assumptions,
            "linear_models": {s: {"A": d["A"], "b": d["b"],
                                  "eigenvalues": [[float(e.real), float(e.imag)] for e in d["eigenvalues"]]}
                              for s, d in lin.items()},
            "velocity_eigenvalues": [[float(e.real), float(e.imag)] for e in vel_eig],
            "thruster_matrix": thruster_matrix(v),
        })
        return
    console.print(f"[bold]{v.name}[/bold]  ({v.source})")
    if v.description:
        console.print(v.description)
    t = Table(title="Parameters", show_lines=False)
    t.add_column("section")
    t.add_column("parameters")
    for sec, fields in SCHEMA.items():
        t.add_row(sec, "  ".join(f"{f}={getattr(v, f):g}" for f in fields))
    console.print(t)
    for k, text in v.assumptions.items():
        console.print(f"[yellow]assumption[/yellow] {k}: {text}")
    t = Table(title="Effective masses and inertias (eqs. 2-4 denominators)")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for k, val in v.effective.items():
        t.add_row(k, f"{val:.6g}")
    t.add_row("W = m g", f"{v.W:.6g}")
    console.print(t)
    for s, d in lin.items():
        with np.printoptions(precision=4, suppress=True):
            console.print(f"[bold]{s}[/bold] linear model x_dot = A x + b u")
            console.print(f"A =\n{d['A']}\nb = {d['b']}\neigenvalues = {np.round(d['eigenvalues'], 5)}")
    stable = bool(np.all(vel_eig.real < 0))
    console.print(f"velocity states (u, v, w, p, q, r) open-loop eigenvalues: "
                  f"{np.round(vel_eig.real, 4)} -> {'stable' if stable else 'NOT stable'}")
    with np.printoptions(precision=3, suppress=True):
        console.print(f"thruster matrix T (eq. 9), tau = T f:\n{thruster_matrix(v)}")


# -------------------------------------------------------------------- simulate
@cli.command()
@click.argument("subsystem", type=click.Choice(["surge", "heading", "diving"]))
@click.option("--params", "params_text", required=True,
              help="Design parameters: zeta_s,omega_ns (surge); h_h1,h_h2,h_h3 (heading); "
                   "h_d1,h_d2,h_d3,h_d4 (diving). Use --params=-0,-39,-40 for negatives.")
@click.option("--signal", default="schedule", show_default=True,
              help="schedule (Table 2), step, ramp, parabolic or sinusoid.")
@click.option("--smooth", is_flag=True, help="Pass the reference through the smoothing filter.")
@click.option("--omega-o", default=2.0, show_default=True, type=float, help="Smoothing filter omega_o.")
@click.option("--eta", default=None, type=float, help="SMC switching gain eta (default 1).")
@click.option("--phi", default=None, type=float, help="SMC boundary layer phi (default 1, the paper's tanh(s)).")
@click.option("--dt", default=0.01, show_default=True, type=float, help="Controller sample interval (s).")
@click.option("--substeps", default=1, show_default=True, type=int, help="Plant integration steps per dt.")
@click.option("--method", default="rk4", show_default=True, type=click.Choice(["rk4", "euler"]))
@click.option("--duration", default=None, type=float,
              help="Duration (s); default 30 for the schedule, 10 for test signals.")
@click.option("--desired", default="paper", show_default=True, type=click.Choice(["paper", "feasible"]),
              help="Heading desired state: as eq. (7) implies, or with the feasible sway v_d.")
@click.option("--vehicle", "vehicle_file", default=None, type=click.Path(dir_okay=False),
              help="Vehicle TOML file (default: the paper's BlueROV).")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False),
              help="Write trajectory.csv and response.png here.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def simulate(subsystem, params_text, signal, smooth, omega_o, eta, phi, dt, substeps, method,
             duration, desired, vehicle_file, out_dir, as_json):
    """Simulate one controller of SUBSYSTEM (surge, heading, diving) and print its figures."""
    from .control import DEFAULT_ETA, DEFAULT_PHI
    from .engine import Settings
    from .simulation import check_params, simulate as run, trajectory_columns
    from .vehicle import load_vehicle

    v = load_vehicle(vehicle_file)
    params = check_params(subsystem, parse_floats(params_text, "--params"))
    if signal not in refmod.SIGNALS:
        raise ValidationError(f"--signal = {signal!r}: expected one of {', '.join(refmod.SIGNALS)}")
    settings = Settings(dt=dt, substeps=substeps, method=method, desired=desired)
    ref = refmod.make(signal, subsystem, dt=dt, duration=duration, smooth=smooth, omega_o=omega_o)
    eta = DEFAULT_ETA if eta is None else eta
    phi = DEFAULT_PHI if phi is None else phi
    res = run(v, subsystem, params, ref, eta=eta, phi=phi, settings=settings, record=1)
    summary = res.summary(0)
    if subsystem != "surge":
        from .control import design_smc

        d = design_smc(v, subsystem, params)
        summary["design_reason"] = d.reason(0)
        summary["k"] = d.k[0].tolist()
        summary["h"] = d.h[0].tolist()
    out = {
        "subsystem": subsystem, "params": params[0].tolist(), "signal": signal, "smoothed": smooth,
        "eta": eta if subsystem != "surge" else None, "phi": phi if subsystem != "surge" else None,
        "dt": dt, "duration": float((ref.steps - 1) * dt), "vehicle": v.name, **summary,
    }
    if out_dir and res.status[0] != 1:
        from .plots import plot_response

        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        tr = res.trajectory(0)
        cols = trajectory_columns(subsystem)
        with (d / "trajectory.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for row in zip(*(tr[c] for c in cols)):
                w.writerow([f"{x:.10g}" for x in row])
        tracked = {"surge": "u", "heading": "psi", "diving": "z_n"}[subsystem]
        label = f"{subsystem} {signal}{' (smoothed)' if smooth else ''}, params {params[0].tolist()}"
        plot_response([(label, tr)], d / "response.png", tracked=tracked)
        out["files"] = [str(d / "trajectory.csv"), str(d / "response.png")]
    if as_json:
        emit_json(out)
        return
    if res.status[0] == 1:
        console.print(f"[red]design failed[/red]: {summary.get('design_reason')}")
        return
    t = Table(title=f"{subsystem} on {signal}{' (smoothed)' if smooth else ''}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("status", STATUS_NAMES[int(res.status[0])])
    t.add_row("sum of |e| over samples (sae)", f"{summary['sae']:.6g}")
    t.add_row("integral of |e| (iae = sae dt)", f"{summary['iae']:.6g}")
    t.add_row("responsiveness eq. (10) %", f"{summary['responsiveness']:.4g}")
    t.add_row("  excluded near-zero samples", f"{summary['excluded_samples']} of {summary['samples']}")
    t.add_row("normalised responsiveness %", f"{summary['normalised_responsiveness']:.4g}")
    t.add_row("peak |f_i| (N)", ", ".join(f"{x:.4g}" for x in summary["peak_thrust"]))
    t.add_row("total variation of f_i (N)", ", ".join(f"{x:.4g}" for x in summary["thrust_total_variation"]))
    console.print(t)
    for f in out.get("files", []):
        console.print(f"wrote {f}")


def main(argv=None) -> None:
    """Entry point: run the CLI, turning auvtune errors into one line and exit code 2."""
    try:
        cli.main(args=argv, prog_name="auvtune", standalone_mode=False)
    except click.exceptions.Abort:
        err_console.print("aborted")
        sys.exit(130)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(2 if exc.exit_code == 2 else exc.exit_code)
    except AuvtuneError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
