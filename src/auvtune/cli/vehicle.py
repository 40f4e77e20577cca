"""``auvtune vehicle init`` and ``auvtune vehicle show``: start and inspect vehicle files."""

from __future__ import annotations

import datetime
from pathlib import Path

import click
import numpy as np
from rich.markup import escape
from rich.table import Table

from ..allocation import allocation_matrix
from ..dynamics import SUBSYSTEMS, linear_model, thruster_matrix, velocity_model
from ..engine import STATE_NAMES
from ..files import packaged_text
from ..validation import invalid
from ..vehicle import PACKAGED, load_vehicle
from .app import cli
from .options import option
from .output import console, emit_json, show_table


@cli.group()
def vehicle():
    """Start and inspect vehicle files (showing one checks it)."""


@vehicle.command("init")
@click.option(
    "--from",
    "source",
    type=click.Choice(list(PACKAGED)),
    default="bluerov-paper",
    show_default=True,
    help="The packaged vehicle to start from.",
)
@click.option("--out", "out", required=True, type=click.Path(), help="The vehicle file to write.")
@click.option("--force", is_flag=True, help="Overwrite an existing file.")
def vehicle_init(source, out, force):
    """Write an annotated vehicle file to edit: a packaged vehicle, sources and assumptions marked.

    Every value says where it comes from; ASSUMPTION marks the ones no source gives. Check
    the result with `auvtune vehicle show FILE`.
    """
    p = Path(out)
    if p.exists() and not force:
        raise invalid("--out", out, "a file that does not exist yet (or --force to overwrite it)")
    if p.is_dir():
        raise invalid("--out", out, "a file path, not a folder")
    if not p.parent.exists():
        raise invalid("--out", out, f"a path in an existing folder ({p.parent} does not exist)")
    text = packaged_text(PACKAGED[source])
    head = (
        f"# Written by 'auvtune vehicle init --from {source}' on {datetime.date.today()}.\n"
        "# Edit the values to your vehicle; keep or replace the sources named. Lines marked\n"
        "# ASSUMPTION are values no source gives. Check with: auvtune vehicle show THIS_FILE\n\n"
    )
    try:
        p.write_text(head + text, encoding="utf-8")
    except OSError as exc:
        raise invalid("--out", out, f"a file that can be written ({exc.strerror})") from None
    v = load_vehicle(p)
    console.print(f"wrote {p}: '{v.name}', {v.n_thrusters} thrusters (from '{source}')")


@vehicle.command("show")
@click.argument("file", required=False, type=click.Path())
@option("--json")
def vehicle_show(file, as_json):
    """Print a vehicle's parameters and derived quantities (default: the paper's BlueROV)."""
    v = load_vehicle(file)
    lin = {}
    for s in SUBSYSTEMS:
        A, b = linear_model(v, s)
        lin[s] = {"A": A, "b": b, "eigenvalues": np.linalg.eigvals(A)}
    vel_eig = np.linalg.eigvals(velocity_model(v))
    if as_json:
        emit_json(
            {
                "name": v.name,
                "source": v.source,
                "parameters": v.parameters(),
                "W": v.W,
                "effective": v.effective,
                "assumptions": v.assumptions,
                "linear_models": {
                    s: {
                        "A": d["A"],
                        "b": d["b"],
                        "eigenvalues": [[float(e.real), float(e.imag)] for e in d["eigenvalues"]],
                    }
                    for s, d in lin.items()
                },
                "velocity_eigenvalues": [[float(e.real), float(e.imag)] for e in vel_eig],
                "thruster_matrix": thruster_matrix(v),
                "thrusters": [
                    {"name": n, "position": None, "direction": None} for n in v.thruster_names
                ]
                if v.geometry is None
                else [
                    {"name": t.name, "position": list(t.position), "direction": list(t.direction)}
                    for t in v.geometry
                ],
                "allocation_matrix": allocation_matrix(v),
                "thruster_model": None
                if v.thrusters is None
                else {**v.thrusters.to_dict(), "force_limits": _force_limits(v)},
            }
        )
        return
    console.print(f"[bold]{v.name}[/bold]  ({v.source})")
    if v.description:
        console.print(v.description)
    t = Table(title="Parameters", show_lines=False)
    t.add_column("section")
    t.add_column("parameters")
    for sec, fields in v.sections().items():
        t.add_row(sec, "  ".join(f"{f}={getattr(v, f):g}" for f in fields))
    show_table(t)
    if v.geometry is not None:
        t = Table(title=f"Thrusters ({v.n_thrusters}): position r and direction d, body frame")
        for c in ("thruster", "r (m)", "d"):
            t.add_column(c)
        for th in v.geometry:
            t.add_row(
                th.name,
                " ".join(f"{x:+.4g}" for x in th.position),
                " ".join(f"{x:+.4g}" for x in th.direction),
            )
        show_table(t)
    for k, text in v.assumptions.items():
        console.print(f"[yellow]assumption[/yellow] {escape(k)}: {escape(str(text))}")
    console.print(
        "units (SI): masses and added masses kg (kg m^2 about an axis), lengths m, linear "
        "damping N s/m (N m s/rad), quadratic N s^2/m^2 (N m s^2/rad^2)"
    )
    t = Table(title="Effective masses and inertias (eqs. 2-4 denominators)")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_column("unit")
    for k, val in v.effective.items():
        t.add_row(k, f"{val:.6g}", "kg" if k.startswith("m ") else "kg m^2")
    t.add_row("W = m g", f"{v.W:.6g}", "N")
    show_table(t)
    inputs = {"surge": "X (N)", "heading": "N (N m)", "diving": "Z (N)"}
    for s, d in lin.items():
        with np.printoptions(precision=4, suppress=True):
            console.print(
                f"[bold]{s}[/bold] linear model x_dot = A x + b u, x = "
                f"({', '.join(STATE_NAMES[s])}), u = {inputs[s]}"
            )
            console.print(
                f"A =\n{d['A']}\nb = {d['b']}\neigenvalues = {np.round(d['eigenvalues'], 5)}"
            )
    stable = bool(np.all(vel_eig.real < 0))
    console.print(
        f"velocity states (u, v, w, p, q, r) open-loop eigenvalues: "
        f"{np.round(vel_eig.real, 4)} -> {'stable' if stable else 'NOT stable'}"
    )
    with np.printoptions(precision=3, suppress=True):
        console.print(f"thruster matrix T (eq. 9), tau = T f:\n{thruster_matrix(v)}")
    if v.thrusters is None:
        console.print(
            escape(
                "thrusters: ideal (unlimited, instant; add a [thruster_model] table for real ones)"
            )
        )
        return
    m = v.thrusters
    same = len(set(m.f_min)) == 1 and len(set(m.f_max)) == 1

    def limits(x):
        return f"{x[0]:.4g}" if same else "[" + ", ".join(f"{y:.4g}" for y in x) + "]"

    console.print(
        escape(
            f"thrusters: {m.curve or 'custom'}, f_i from {limits(m.f_min)} to {limits(m.f_max)} N"
            f"{'' if m.limits else ' (limits off)'}, lag {m.lag:g} s, "
            f"dead band {m.dead_band:g} N, {m.allocation} allocation"
            + (f" {' > '.join(m.priority)}" if m.allocation == "priority" else "")
        )
    )
    for ax, (lo, hi) in _force_limits(v).items():
        console.print(f"  {ax} alone: {lo:.4g} .. {hi:.4g} {'N m' if ax == 'N' else 'N'}")


def _force_limits(v) -> dict:
    """What the thrusters can give on each demanded axis alone (ThrusterModel.force_limits)."""
    return v.thrusters.force_limits(allocation_matrix(v))
