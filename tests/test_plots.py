"""What a figure is written as: PNG, SVG and PDF at 200 dpi by default, else as
``plots.output`` says for a block of code."""

from __future__ import annotations

import re

import pytest
from PIL import Image

from auvtune import plots


def _pareto(path):
    return plots.plot_pareto(
        ([1.0, 2.0, 3.0], [3.0, 2.0, 1.5], "every candidate"),
        ([1.0, 3.0], [3.0, 1.5], "front"),
        [("marked", "C0", 2.0, 2.0)],
        path,
        xlabel="effort",
        ylabel="error",
        title="t",
    )


def _saved_figures(monkeypatch) -> list:
    """The figures the plotting functions write, kept (laid out, written) to be read."""
    figs, save = [], plots._save

    def spy(fig, path):
        out = save(fig, path)
        figs.append(fig)
        return out

    monkeypatch.setattr(plots, "_save", spy)
    return figs


def test_a_figure_is_written_in_every_format_at_200_dpi_by_default(tmp_path):
    png = _pareto(tmp_path / "f.png")
    assert png == tmp_path / "f.png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf", "f.png", "f.svg"]
    with Image.open(png) as im:
        assert im.size == (7.5 * 200, 5.5 * 200)  # plot_pareto's 7.5 x 5.5 inches


def test_inside_output_only_its_formats_are_written_and_an_earlier_runs_others_go(tmp_path):
    """An SVG or PDF left by an earlier run beside the PNG would show another figure."""
    _pareto(tmp_path / "f.png")
    png = tmp_path / "f.png"
    out = plots.Output(formats=("png",), dpi=100)
    with plots.output(out) as o:
        assert o is out and plots.active_output() is out
        plots.plot_cells(["a", "b"], [("s", [1.0, None], "C0")], png, ylabel="y", title="t")
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]
    with Image.open(png) as im:
        assert im.size == (10 * 100, 5 * 100)  # plot_cells' 10 x 5 inches
    assert plots.active_output() == plots.Output()
    assert plots.Output().formats == plots.FORMATS and plots.Output().dpi == plots.DPI == 200


def test_the_formats_are_written_in_formats_order():
    assert plots.Output(("pdf", "png")).formats == ("png", "pdf")


@pytest.mark.parametrize(
    "formats, dpi, message",
    [
        (("svg",), 200, "holding 'png'"),
        (("png", "eps"), 200, "holding 'png'"),
        ((), 200, "holding 'png'"),
        (("png",), 0, "a positive integer"),
        (("png",), 150.0, "a positive integer"),
    ],
)
def test_an_output_needs_the_png_known_formats_and_a_positive_dpi(formats, dpi, message):
    with pytest.raises(ValueError, match=message):
        plots.Output(formats, dpi)


def test_coinciding_thrusters_with_long_names_keep_the_axes_readable(tmp_path, monkeypatch):
    """An 8-thruster vehicle's four idle verticals, named as its autopilot names them: their
    legend entry is broken into lines at the '=' signs, in one column, and each axes keeps
    its share of the figure (before, three such entries side by side were wider than the
    figure, and the layout squeezed every axes to a sliver)."""
    import numpy as np

    t = np.linspace(0.0, 30.0, 301)
    names = ("front_right", "front_left", "rear_right", "rear_left") + tuple(
        f"vertical_{p}" for p in ("front_right", "front_left", "rear_right", "rear_left")
    )
    tr = {"t": t, "desired": np.sign(np.sin(t)), "actual": np.sin(t), "thrusters": names}
    for i, n in enumerate(names):
        tr[n] = np.zeros_like(t) if n.startswith("vertical") else np.cos(t + (i % 2))
    figs = _saved_figures(monkeypatch)
    with plots.output(plots.Output(("png",), 100)):
        p = plots.plot_response(
            [("a", tr), ("b", tr)], tmp_path / "r.png", tracked="psi", limits=(-40.0, 50.0)
        )
    assert p.stat().st_size > 10_000
    laid_out = [ax.get_position().width for ax in figs[0].axes]  # after tight_layout
    assert len(laid_out) == 4 and min(laid_out) > 0.35  # two columns: each near half
    label = plots._same_label([n for n in names if n.startswith("vertical")], zero=True)
    assert label.endswith("vertical_rear_left = 0") and label.count("\n") == 2
    assert max(len(line) for line in label.splitlines()) <= 44
    assert plots._same_label(["f1", "f2", "f5"], zero=True) == "f1 = f2 = f5 = 0"


def _per_scenario_axes(tmp_path, monkeypatch, series):
    """The error axes of a per-scenario figure of ``series`` (in blocks of four)."""
    figs = _saved_figures(monkeypatch)
    with plots.output(plots.Output(("png",), 100)):
        plots.plot_per_scenario(
            series,
            tmp_path / "s.png",
            block=4,
            top_label="error",
            bottom_label="saturated",
            xlabel="scenario",
            title="t",
        )
    return figs[0].axes[0]


@pytest.mark.parametrize(
    "low, spread, scale", [(3.0, 1.02, "linear"), (3.0, 10.0, "log"), (0.03, 16.0, "log")]
)
def test_per_scenario_errors_on_a_log_scale_only_when_they_span_one(
    tmp_path, monkeypatch, low, spread, scale
):
    """Errors within a factor of 3 on a linear axis (a log one labels its ticks 3.44 x 10^0);
    over more, a log axis whose labels are plain numbers."""
    import numpy as np

    top = low * spread ** np.linspace(0.0, 1.0, 8)
    ax = _per_scenario_axes(tmp_path, monkeypatch, [("a", "C0", top, np.zeros(8))])
    assert ax.get_yscale() == scale
    labels = [t.get_text() for t in ax.get_yticklabels() + ax.get_yticklabels(minor=True)]
    shown = [s.replace("\N{MINUS SIGN}", "-") for s in labels if s]
    assert len(shown) >= 3 and all(re.fullmatch(r"-?[0-9.]+", s) for s in shown), labels


def test_per_scenario_abscissa_numbers_the_groups_and_marks_each_scenario(tmp_path, monkeypatch):
    """Labels at the centres of the groups (blocks of four), a minor tick per scenario, and
    no vertical grid that could be taken for a group's border."""
    import numpy as np

    ax = _per_scenario_axes(tmp_path, monkeypatch, [("a", "C0", np.arange(1.0, 9.0), np.zeros(8))])
    bottom = ax.figure.axes[1]
    assert list(bottom.get_xticks()) == [1.5, 5.5]
    assert [t.get_text() for t in bottom.get_xticklabels()] == ["0", "1"]
    assert list(bottom.get_xticks(minor=True)) == list(range(8))
    assert not any(line.get_visible() for line in bottom.get_xgridlines())
    borders = [ln.get_xdata()[0] for ln in bottom.get_lines() if ln.get_xdata()[0] == 3.5]
    assert borders == [3.5]


def test_per_scenario_abscissa_of_many_groups_keeps_its_labels_apart(tmp_path, monkeypatch):
    import numpy as np

    series = [("a", "C0", np.arange(1.0, 401.0), np.zeros(400))]
    bottom = _per_scenario_axes(tmp_path, monkeypatch, series).figure.axes[1]
    labels = [t.get_text() for t in bottom.get_xticklabels()]
    assert labels == [str(g) for g in range(0, 100, 10)]  # 100 groups, every 10th labelled
    assert len(bottom.get_xticks(minor=True)) == 0  # 400 scenarios: no minor tick each


def test_per_scenario_errors_over_decades_reach_a_labelled_decade_each_side(tmp_path, monkeypatch):
    """Two clusters, at 17 and at 2,900: the log axis runs from 10 to 10^4, so that each
    cluster sits next to a labelled decade (between 10^2 and 10^3 alone, 17 had none)."""
    import numpy as np

    series = [("paper", "k", np.full(8, 2900.0), np.zeros(8))]
    ax = _per_scenario_axes(
        tmp_path, monkeypatch, series + [("robust", "C0", np.full(8, 17.0), np.zeros(8))]
    )
    assert ax.get_yscale() == "log" and ax.get_ylim() == pytest.approx((10.0, 1e4))


@pytest.mark.parametrize("n_thrusters", [5, 8])
def test_the_thrust_legend_covers_no_thrust_and_no_limit_line(tmp_path, monkeypatch, n_thrusters):
    """Spikes at every step that reach the top of the data (Fig. 2's heading): the legend
    sits in the room left above them, clear of every drawn point and of the limit lines."""
    import numpy as np

    t = np.linspace(0.0, 30.0, 3001)
    names = tuple(f"f{j + 1}" for j in range(n_thrusters))
    spikes = sum(np.exp(-((t - s) ** 2) / 0.002) for s in (0.05, 6, 12, 18, 24, 29.9))
    tr = {"t": t, "desired": np.sign(np.sin(t)), "actual": np.sin(t), "thrusters": names}
    for j, n in enumerate(names):
        tr[n] = (1000.0 if j % 2 else -1000.0) * spikes if j in (2, 3) else np.zeros_like(t)
    figs = _saved_figures(monkeypatch)
    with plots.output(plots.Output(("png",), 100)):
        plots.plot_response([("a", tr)], tmp_path / "r.png", tracked="psi", limits=(-40.0, 1000.0))
    (fig,) = figs
    fig.canvas.draw()
    ax = fig.axes[1]
    box = ax.get_legend().get_window_extent()
    for line in ax.get_lines():
        xy = ax.transData.transform(np.column_stack(line.get_data()))
        inside = (
            (xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1)
        )
        assert not inside.any(), line.get_label()
