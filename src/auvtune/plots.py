"""Figures: response and thrust plots in the style of the paper's Fig. 2, per-scenario
markers and error-against-effort (Pareto) plots.

Each function draws one figure from plain arrays and labels, writes it as a PNG
(200 dpi) with an SVG and a PDF beside it (:data:`FORMATS`, :data:`DPI`; :func:`output`
sets others for a block of code), and returns the PNG's path; what the figures say
(titles, labels, colours) is the caller's.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import textwrap
from collections.abc import Iterator
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as mticker  # noqa: E402

UNITS = {"u": "surge speed u (m/s)", "psi": "heading psi (rad)", "z_n": "depth z_n (m, down)"}
#: Angles are drawn in degrees unless a caller asks for radians.
DEGREES = {"psi": "heading psi (deg)", "theta": "pitch theta (deg)", "phi": "roll phi (deg)"}
#: The formats every figure is written in (the PNG first: the report embeds it).
FORMATS = ("png", "svg", "pdf")
#: The PNG's resolution (dots per inch).
DPI = 200


@dataclasses.dataclass(frozen=True)
class Output:
    """What the figures are written as.

    Parameters
    ----------
    formats : tuple of str
        A subset of :data:`FORMATS` that holds ``"png"`` (every function returns the
        PNG's path, and the report embeds it), in any order: they are written in
        :data:`FORMATS`' order.
    dpi : int
        The PNG's resolution.
    """

    formats: tuple[str, ...] = FORMATS
    dpi: int = DPI

    def __post_init__(self):
        exts = tuple(self.formats)
        if set(exts) - set(FORMATS) or "png" not in exts:
            raise ValueError(f"formats {exts!r}: a subset of {FORMATS!r} holding 'png'")
        if not (isinstance(self.dpi, int) and self.dpi > 0):
            raise ValueError(f"dpi {self.dpi!r}: a positive integer")
        object.__setattr__(self, "formats", tuple(e for e in FORMATS if e in exts))


# a context variable, not a module global: a block of code sets the output of its own
# figures only, whatever other threads draw meanwhile
_output: contextvars.ContextVar[Output | None] = contextvars.ContextVar(
    "auvtune_figure_output", default=None
)


@contextlib.contextmanager
def output(out: Output) -> Iterator[Output]:
    """Write the figures drawn inside the ``with`` block as ``out`` says.

    Yields
    ------
    Output
        ``out``.

    Examples
    --------
    >>> with output(Output(("png",), dpi=100)):  # a preview: a smaller raster, no vector files
    ...     active_output()
    Output(formats=('png',), dpi=100)
    >>> active_output().formats
    ('png', 'svg', 'pdf')
    """
    token = _output.set(out)
    try:
        yield out
    finally:
        _output.reset(token)


def active_output() -> Output:
    """What a figure drawn now is written as (:data:`FORMATS` at :data:`DPI` unless in
    :func:`output`)."""
    return _output.get() or Output()


def _save(fig, path: str | Path) -> Path:
    """Write ``path`` (PNG) and the same figure in the other formats beside it, as
    :func:`active_output` says (200 dpi, SVG and PDF by default)."""
    fig.tight_layout()
    path = Path(path)
    out = active_output()
    for ext in FORMATS:
        if ext in out.formats:
            fig.savefig(path.with_suffix(f".{ext}"), dpi=out.dpi)
        else:  # an earlier run's SVG or PDF of this name would show another figure
            path.with_suffix(f".{ext}").unlink(missing_ok=True)
    plt.close(fig)
    return path


def coincident(series: dict[str, np.ndarray], rtol: float = 1e-9) -> list[list[str]]:
    """Names of series that lie on top of each other, grouped (each group in order).

    Two series coincide when they differ nowhere by more than ``rtol`` times the largest
    magnitude of all of them: drawn, one would hide the other.
    """
    scale = max((float(np.max(np.abs(v))) for v in series.values() if len(v)), default=0.0)
    groups: list[list[str]] = []
    for name, v in series.items():
        for g in groups:
            w = series[g[0]]
            if len(w) == len(v) and np.all(np.abs(w - v) <= rtol * max(scale, 1e-300)):
                g.append(name)
                break
        else:
            groups.append([name])
    return groups


def _same_label(names: list[str], zero: bool, width: int = 40) -> str:
    """``a = b = c`` (``= 0`` when the thrust is zero throughout), broken into lines of at
    most about ``width`` characters at the ``=`` signs."""
    parts = [*names, "0"] if zero else list(names)
    lines, line = [], parts[0]
    for i, p in enumerate(parts[1:], 1):
        if len(line) + 3 + len(p) > width and not (zero and i == len(parts) - 1):
            lines.append(line + " =")
            line = p
        else:
            line += " = " + p
    return "\n".join([*lines, line])


def plot_response(
    trajectories: list[tuple[str, dict]],
    path: str | Path,
    title: str = "",
    tracked: str = "psi",
    thrusters: tuple[str, ...] | None = None,
    *,
    limits: tuple | None = None,
    limits_label: str = "thrust limits",
    degrees: bool = True,
) -> Path:
    """Desired vs actual on top, the thrusts below, for one or more runs.

    Parameters
    ----------
    trajectories : list of (label, trajectory)
        ``trajectory`` as returned by :meth:`auvtune.engine.BatchResult.trajectory`.
    path : path of the PNG to write (SVG and PDF beside it).
    thrusters : the thrust columns to draw; default: each trajectory's own
        (``trajectory["thrusters"]``, the vehicle's thruster names).
    limits : (lower, upper), optional
        Thrust limits (one value or one per thruster) drawn as dashed lines, labelled
        ``limits_label`` (say whether the run applied them).
    degrees : bool
        Angles (psi) in degrees; radians otherwise.

    Thrusts that coincide over the whole run are drawn once and named together in the
    legend (``f1 = f2 = f5``), so that no legend entry stands for an invisible line.
    """
    ncol = len(trajectories)
    fig, axes = plt.subplots(2, ncol, figsize=(6.0 * ncol, 6.5), sharex="col", squeeze=False)
    angle = degrees and tracked in DEGREES
    k = 180.0 / np.pi if angle else 1.0
    for c, (label, tr) in enumerate(trajectories):
        top, bottom = axes[0, c], axes[1, c]
        top.plot(tr["t"], k * np.asarray(tr["desired"]), "k--", lw=1.5, label="desired")
        top.plot(tr["t"], k * np.asarray(tr["actual"]), "C0", lw=1.2, label="actual")
        top.set_ylabel(DEGREES[tracked] if angle else UNITS.get(tracked, tracked))
        # a long one ran past its column; "lag-aware" stays whole
        top.set_title(textwrap.fill(label, 56, break_on_hyphens=False))
        top.grid(alpha=0.3)
        top.legend(loc="best", fontsize=8)
        names = thrusters or tr["thrusters"]
        groups = coincident({n: np.asarray(tr[n]) for n in names})
        labels = [_same_label(g, not np.any(np.asarray(tr[g[0]]))) for g in groups]
        for i, (g, same) in enumerate(zip(groups, labels)):
            bottom.plot(tr["t"], tr[g[0]], lw=1.0, color=f"C{i % 10}", label=same)
        if limits is not None:
            lo, hi = (float(np.min(limits[0])), float(np.max(limits[1])))
            bottom.axhline(hi, color="0.3", ls="--", lw=0.9, label=limits_label)
            bottom.axhline(lo, color="0.3", ls="--", lw=0.9)
        bottom.set_xlabel("time t (s)")
        # on real thrusters the columns are what the thrusters deliver (lagged, limited),
        # not the demand the controller sent
        real = any(c.endswith("_applied") for c in tr)
        bottom.set_ylabel("thrust delivered (N)" if real else "thrust (N)")
        bottom.grid(alpha=0.3)
        shown = labels + ([limits_label] if limits is not None and limits_label else [])
        widest = max((len(line) for lab in shown for line in lab.split("\n")), default=0)
        # long thruster names (an 8-thruster vehicle's) in one column: three of them side by
        # side were wider than the figure, and squeezed the axes to nothing
        most = 3 if widest <= 26 else 2 if widest <= 34 else 1
        ncol = max(1, min(len(shown), most))
        # room above the thrusts for the legend: "best" has no free corner where every
        # step's spike reaches the top, and it covered a spike or a limit line
        rows = sum(
            max(lab.count("\n") + 1 for lab in shown[i : i + ncol])
            for i in range(0, len(shown), ncol)
        )
        lo, hi = bottom.get_ylim()
        bottom.set_ylim(lo, hi + (0.1 + 0.09 * rows) / (0.9 - 0.09 * rows) * (hi - lo))
        bottom.legend(loc="upper center", fontsize=8, ncol=ncol)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _plain_log_ticks(axis) -> None:
    """A log axis's tick labels as plain numbers (0.03, 3, 10, 20), not 3 x 10^0: the
    decades, and between them 2, 3, 4 and 6 times a decade (the axes this is used on span
    at most two decades)."""
    axis.set_major_formatter(mticker.FuncFormatter(lambda v, _: f"{v:g}"))

    def minor(v, _):
        m = v / 10.0 ** math.floor(math.log10(v)) if v > 0 else 0.0
        return f"{v:g}" if any(abs(m - d) < 1e-6 for d in (2, 3, 4, 6)) else ""

    axis.set_minor_formatter(mticker.FuncFormatter(minor))


def plot_per_scenario(
    series: list[tuple[str, str, np.ndarray, np.ndarray]],
    path: str | Path,
    *,
    block: int,
    top_label: str,
    bottom_label: str,
    xlabel: str,
    title: str,
) -> Path:
    """Two quantities of several candidates in each scenario: one marker per (candidate, scenario).

    Parameters
    ----------
    series : list of (label, colour, top, bottom)
        One candidate: ``top`` (with the legend; on a log scale when the values of all
        candidates span a factor of 3 or more) and
        ``bottom`` (linear), one value per scenario each. The candidates'
        markers are set side by side around each scenario's abscissa.
    block : int
        Scenarios per group; thin vertical lines separate the groups, the abscissa's
        labels number the groups (0, 1, ..., at most 16 labels) at their centres, and a
        minor tick marks each scenario (up to 256 of them).
    """
    fig, ax = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    S = len(series[0][2])
    x = np.arange(S)
    for j, (label, colour, top, bottom) in enumerate(series):
        off = (j - len(series) / 2) * 0.12
        ax[0].plot(x + off, top, "o", color=colour, ms=4, label=label)
        ax[1].plot(x + off, bottom, "o", color=colour, ms=4)
    tops = np.concatenate([np.asarray(t, float) for _, _, t, _ in series])
    tops = tops[np.isfinite(tops) & (tops > 0)]
    # a log scale for errors that span a factor of 3 or more; over a narrower span it only
    # labels its ticks 3.44 x 10^0, 3.45 x 10^0, ...
    if len(tops) and tops.max() >= 3.0 * tops.min():
        ax[0].set_yscale("log")
        if tops.max() < 100.0 * tops.min():  # over more decades the default labels read well
            _plain_log_ticks(ax[0].yaxis)
        else:  # out to whole decades, so that every cluster of points has a labelled one
            ax[0].set_ylim(
                10.0 ** math.floor(math.log10(tops.min())),
                10.0 ** math.ceil(math.log10(tops.max())),
            )
    groups = -(-S // block)
    for d in range(1, groups if groups <= 64 else 0):  # beyond, a grey wash
        for a in ax:
            a.axvline(d * block - 0.5, color="0.75", lw=0.8)
    # numbered groups, not scenarios: ticks every 5 scenarios fell across the groups; at
    # most 16 labels (every 2nd, 5th, ... group), a minor tick per scenario while they
    # stay apart
    step = next((n for n in (1, 2, 5, 10, 20, 50, 100) if groups <= 16 * n), -(-groups // 16))
    shown = range(0, groups, step)
    centres = [g * block + (min(block, S - g * block) - 1) / 2 for g in shown]
    ax[1].set_xticks(centres, [str(g) for g in shown])
    ax[1].set_xticks(x if S <= 256 else [], minor=True)
    ax[1].set_xlim(-0.5, S - 0.5)
    ax[0].set_ylabel(top_label)
    ax[0].legend(fontsize=8, loc="best")
    ax[0].grid(alpha=0.3, which="both", axis="y")
    ax[1].set_ylabel(bottom_label)
    ax[1].set_xlabel(xlabel)
    ax[1].grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    return _save(fig, path)


def plot_pareto(
    cloud: tuple[list[float], list[float], str],
    front: tuple[list[float], list[float], str],
    marked: list[tuple[str, str, float, float]],
    path: str | Path,
    *,
    xlabel: str,
    ylabel: str,
    title: str,
) -> Path:
    """Error against effort on log-log axes: every candidate, the Pareto front, a few marked.

    Parameters
    ----------
    cloud, front : (effort, error, label)
        Every candidate (small grey dots) and the front (a red line through
        its members, in the order given).
    marked : list of (label, colour, effort, error)
        Candidates drawn as stars.
    """
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    ax.loglog(cloud[0], cloud[1], ".", color="0.75", ms=3, label=cloud[2])
    ax.loglog(front[0], front[1], "-o", color="C3", ms=4, lw=1.2, label=front[2])
    for label, colour, effort, error in marked:
        ax.loglog([effort], [error], "*", color=colour, ms=13, label=label)
    errors = np.asarray([*cloud[1], *front[1], *(m[3] for m in marked)], float)
    errors = errors[np.isfinite(errors) & (errors > 0)]
    if len(errors) and errors.max() < 100.0 * errors.min():  # within two decades: 4, 6, 10, 20
        _plain_log_ticks(ax.yaxis)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_cells(
    labels: list[str],
    series: list[tuple[str, list, str]],
    path: str | Path,
    *,
    ylabel: str,
    title: str,
) -> Path:
    """Values per cell as grouped bars, one group per label, one bar per series.

    ``series``: (legend text, one value per label (None: not computed), colour). A value of
    None is drawn as a cross at 0 so that a missing bar is not read as a zero.
    """
    n, k = len(labels), len(series)
    fig, ax = plt.subplots(figsize=(max(10.0, 0.45 * n * k / 2), 5.0))
    x = np.arange(n)
    w = 0.8 / k
    for j, (label, values, colour) in enumerate(series):
        xs = x - 0.4 + w * (j + 0.5)
        v = np.array([np.nan if y is None else y for y in values], float)
        ax.bar(xs, np.nan_to_num(v), width=w, color=colour, label=label)
        missing = ~np.isfinite(v)
        if missing.any():
            ax.plot(xs[missing], np.zeros(missing.sum()), "x", color=colour, ms=7)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


#: Axis labels of the measured outputs of identification (SI units, NED; angles and their
#: rates as drawn: in degrees).
OUTPUT_UNITS = {
    "u": "u (m/s)",
    "v": "v (m/s)",
    "w": "w (m/s, down)",
    "p": "p (deg/s)",
    "q": "q (deg/s)",
    "r": "r (deg/s)",
    "phi": "phi (deg)",
    "theta": "theta (deg)",
    "psi": "psi (deg)",
    "z_n": "z_n (m, down)",
}
#: The outputs drawn in degrees (the data stay in radians).
ANGULAR = {"p", "q", "r", "phi", "theta", "psi"}


def _end_to_end(experiments):
    """Experiments laid end to end on one time axis, 1 s apart: (offsets, total)."""
    off, t0 = [], 0.0
    for e in experiments:
        off.append(t0)
        t0 += float(e["t"][-1]) + 1.0
    return off


def plot_compare(result: dict, path: str | Path) -> list[Path]:
    """Measured against simulated outputs (MATLAB's ``compare``), and the residuals.

    ``result`` is :func:`auvtune.sysid.compare`'s. One column per output: top the
    measured and simulated signals of every experiment laid end to end (a dotted line
    between experiments), bottom the residual. Written as PNG (200 dpi), SVG and PDF
    (unless in :func:`output`); returns the paths written.
    """
    outs, exps = result["outputs"], result["experiments"]
    off = _end_to_end(exps)
    fig, axes = plt.subplots(2, len(outs), figsize=(6.5 * len(outs), 6.0), squeeze=False)
    for j, o in enumerate(outs):
        top, bottom = axes[0, j], axes[1, j]
        k = 180.0 / np.pi if o in ANGULAR else 1.0
        for i, (e, t0) in enumerate(zip(exps, off)):
            t = e["t"] + t0
            y, ys = k * e["measured"][:, j], k * e["simulated"][:, j]
            # measured wide beneath, simulated narrow on top: a close fit shows both
            top.plot(t, y, "k", lw=2.0, label="measured" if i == 0 else None)
            top.plot(t, ys, "C1", lw=0.8, label="simulated" if i == 0 else None)
            bottom.plot(t, y - ys, "C0", lw=0.8)
            if i:
                for ax in (top, bottom):
                    ax.axvline(t0 - 0.5, color="0.6", ls=":", lw=0.8)
        top.set_title(f"{o}: fit {result['fit'][o]:.1f} % over {len(exps)} experiment(s)")
        top.set_ylabel(OUTPUT_UNITS.get(o, o))
        top.legend(loc="best", fontsize=8)
        bottom.set_ylabel(f"residual {OUTPUT_UNITS.get(o, o)}")
        bottom.set_xlabel("time t (s), experiments end to end")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    fig.suptitle(
        f"model {result['model']} with vehicle {result['vehicle']}: measured and simulated"
    )
    return _save_both(fig, path)


def plot_residual_correlation(result: dict, test: dict, path: str | Path) -> list[Path]:
    """MATLAB's ``resid`` for each output: the residual's autocorrelation (top) and its
    cross-correlation with each input (bottom), with their 99 % bands.

    A white residual stays inside ``+-2.58 / sqrt(N)`` at every lag but 0; values outside
    say the model leaves dynamics (or coloured noise) unexplained. A cross-correlation
    outside its band at lags >= 1 (the input leads) says part of the input's effect is not
    in the model; at lags <= 0 it is feedback (a closed-loop log).
    ``test`` is :func:`auvtune.sysid.analysis.residual_test` of ``result``. PNG, SVG and PDF.
    """
    outs = result["outputs"]
    rows = 2 if any(test[o]["inputs"] for o in outs) else 1
    fig, axes = plt.subplots(rows, len(outs), figsize=(5.5 * len(outs), 3.6 * rows), squeeze=False)
    for j, o in enumerate(outs):
        w = test[o]
        ax = axes[0, j]
        lags = len(w["autocorrelation"]) - 1
        ax.bar(np.arange(lags + 1), w["autocorrelation"], width=0.6, color="C0")
        band = w["band"]
        ax.axhspan(-band, band, color="C2", alpha=0.2, label="99 % band of a white residual")
        ax.set_xlabel("lag (samples)")
        ax.set_ylabel(f"autocorrelation of the {o} residual")
        # scaled to lags >= 1 and the band (lag 0 is 1 by definition): on a nearly white
        # residual a -1..1 axis would hide both
        rest = np.abs(np.asarray(w["autocorrelation"][1:], float))
        top = min(1.05, 1.15 * max(3.0 * band, float(rest.max()) if rest.size else 0.0))
        ax.set_ylim(-top, top)
        if top < 1.0:
            ax.annotate(
                "lag 0: 1",
                (0, top),
                xytext=(4, -12),
                textcoords="offset points",
                fontsize=8,
                color="C0",
            )
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
        if rows == 1:
            continue
        ax = axes[1, j]
        k = np.arange(-lags, lags + 1)
        for i, (u, c) in enumerate(w["inputs"].items()):
            colour = f"C{i}"
            ax.plot(k, c["cross_correlation"], "o-", ms=3, color=colour, label=f"with {u}")
            ax.hlines([-c["band"], c["band"]], -lags, lags, colors=colour, linestyles="--", lw=0.9)
        ax.axvline(0, color="0.4", lw=0.8)
        ax.set_xlabel("lag (samples): <= 0 feedback, >= 1 the input leads")
        ax.set_ylabel(f"{o} residual x input")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8, title="dashed: 99 % band", title_fontsize=8)
    fig.suptitle(f"residual analysis, model {result['model']}")
    return _save_both(fig, path)


def _save_both(fig, path: str | Path) -> list[Path]:
    """:func:`_save`, returning every file written."""
    path = _save(fig, path)
    return [path.with_suffix(f".{ext}") for ext in active_output().formats]
