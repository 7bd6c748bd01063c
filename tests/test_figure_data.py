"""The figures' shared preparation (``service.figure_data``) and its two drawings: what a reader of the
dashboard's Plotly and the report's matplotlib figures takes from them must be the same thing."""

from __future__ import annotations

import numpy as np
import pytest

from service.figure_data import (
    MIN_CONTRAST,
    ablation_dots,
    axis_titles,
    contrast_on_white,
    group_style,
    inverse_symlog,
    median_intervals,
    metric_name,
    percent_axis,
    readable_colour,
    symlog,
    variant_lines,
)
from service.palette import DATASET_COLOURS, PAPER_COLOURS
from service.report import MAX_WIDTH_IN, ablation_figure, collect_from, medians_figure, window_figure
from service.web import figures as plotly_figures
from tests.test_report import store


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    url = f"sqlite:///{tmp_path_factory.mktemp('figures') / 'lobench.db'}"
    return collect_from(url, store(url))


def test_metrics_are_named_in_words():
    assert metric_name("rte_trans_m@10s") == "RTE over 10 s, translation"
    assert metric_name("rte_rot_deg@30m") == "RTE over 30 m, rotation"
    assert metric_name("rte_trans_m@100") == "RTE over 100 scans, translation"
    assert metric_name("ate_trans_m") == "ATE, translation"


def test_variant_labels_keep_which_block_they_set():
    """The report once showed ``method=constant_velocity`` for an initialization variant."""
    variants = ["initialization.method=constant_velocity,features.types=planar",
                "initialization.method=imu,features.types=planar"]
    assert variant_lines(variants)[variants[0]] == ["initialization: constant_velocity", "types: planar"]
    # one axis: the axis title names it, the columns give the values
    assert variant_lines(["dewarp.method=imu"]) == {"dewarp.method=imu": ["imu"]}
    assert variant_lines(["dewarp.method=imu"], name_axes=True) == {"dewarp.method=imu": ["dewarp: imu"]}
    assert axis_titles(["registration.planar_residual"]) == {"registration.planar_residual": "planar residual"}
    # two axes that would read alike keep their whole names
    assert axis_titles(["dewarp.method", "initialization.dewarp.method"]) == {
        "dewarp.method": "dewarp.method", "initialization.dewarp.method": "initialization.dewarp.method"}


@pytest.mark.parametrize("top, expected", [(300.0, {200.0}), (2950.0, {200.0, 500.0, 1000.0, 2000.0}),
                                           (40.0, set())])
def test_the_percent_axis_labels_every_decade_the_data_reach(top, expected):
    axis = percent_axis([-50.0, 10.0, top])
    assert {t for t in axis.ticks if t > 100} == expected
    assert axis.low < -50 and axis.high > top  # every dot inside, with room
    assert all(axis.low <= t <= axis.high for t in axis.ticks)
    assert dict(zip(axis.ticks, axis.labels))[0.0] == "0%"
    if top > 100:
        assert dict(zip(axis.ticks, axis.labels))[200.0] == "+200%"
    else:
        assert len(axis.ticks) >= 4  # evenly spaced inside +-100 %
    assert inverse_symlog(symlog([-70.0, 40.0, 300.0, 5000.0])) == pytest.approx([-70.0, 40.0, 300.0, 5000.0])


def test_every_line_colour_stands_out_on_white_and_dots_keep_the_papers():
    botanic = DATASET_COLOURS["botanic_garden"]
    assert contrast_on_white(botanic) < 2.0  # the paper's pink, invisible as a line
    assert contrast_on_white(readable_colour(botanic)) >= MIN_CONTRAST
    assert readable_colour(PAPER_COLOURS[0]) == PAPER_COLOURS[0]  # dark enough already
    for group in [*DATASET_COLOURS, *(f"{d} twin" for d in DATASET_COLOURS), "all"]:
        style = group_style(group)
        assert contrast_on_white(style.line) >= MIN_CONTRAST, group
    assert group_style("botanic_garden twin").fill == botanic and group_style("botanic_garden twin").marker == "diamond"


def test_both_drawings_put_each_dot_where_the_preparation_does(data):
    prepared = ablation_dots(data.table, data.variants)
    plotly = {t.name: t for t in plotly_figures.ablation_figure(data.table, data.variants).data}
    drawn = ablation_figure(data)
    ax = drawn.axes[0]
    by_gid = {c.get_gid(): c for c in ax.collections if (c.get_gid() or "").startswith("points-")}
    for g, series in enumerate(prepared.series):
        trace = plotly[series.style.label]
        assert list(trace.x) == [d.x for d in series.items]
        assert list(trace.y) == pytest.approx(symlog([d.change for d in series.items]).tolist())
        assert trace.marker.symbol == series.style.marker and trace.marker.color == series.style.fill
        offsets = np.concatenate([by_gid[gid].get_offsets() for gid in sorted(by_gid) if gid.endswith(f"-{g}")])
        assert sorted(map(tuple, offsets.tolist())) == sorted((d.x, d.change) for d in series.items)
    # the same ticks, labels and titles in both
    layout = plotly_figures.ablation_figure(data.table, data.variants).layout
    assert list(layout.yaxis.ticktext) == list(prepared.axis.labels)
    assert [t.get_text() for t in ax.get_yticklabels()] == list(prepared.axis.labels)
    assert layout.xaxis.title.text == ax.get_xlabel() == "dewarp"
    assert layout.xaxis.zeroline is False and layout.showlegend is True
    assert layout.title.text == drawn._suptitle.get_text() == "Change in RTE over 10 s, translation, per sequence"
    assert "lower is better" in layout.title.subtitle.text and "lower is better" in ax.get_title()
    assert "dewarp: none" in ax.get_title()


def test_medians_are_prepared_per_dataset_and_over_all(data):
    prepared = median_intervals(data.table, data.variants)
    assert [s.style.group for s in prepared.series][-1] == "all"
    assert prepared.series[-1].style.marker == "square"
    plotly = plotly_figures.median_figure(data.table, data.variants)
    assert [t.name for t in plotly.data] == [s.style.label for s in prepared.series]
    for trace, series in zip(plotly.data, prepared.series):
        assert trace.error_y.color == series.style.line  # bars in a colour that shows on white


def _texts(fig):
    from matplotlib.text import Text

    fig.canvas.draw() if hasattr(fig.canvas, "draw") else None
    return [t for t in fig.findobj(Text) if t.get_text().strip() and t.get_visible()]


@pytest.mark.parametrize("draw", [ablation_figure, medians_figure, window_figure])
def test_report_figures_stay_legible_inside_the_report_page(data, draw):
    """The window figure was ~16 in wide and shrunk to ~6 px text in report.html; legends at the side took
    40 % of the width."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = draw(data)
    FigureCanvasAgg(fig)
    fig.canvas.draw()
    assert fig.get_figwidth() <= MAX_WIDTH_IN  # report.html (max 1100 px) shows it at full size
    assert min(t.get_fontsize() for t in _texts(fig)) >= 7.5
    legend = fig.legends[0].get_window_extent()
    lowest = min(ax.get_window_extent().y0 for ax in fig.axes if ax.get_visible())
    assert legend.y1 <= lowest + 1  # below every panel, not beside them
    assert legend.width <= fig.bbox.width


def test_a_wide_grid_keeps_the_report_figures_inside_the_page(data):
    """Eleven epsilon values (the paper's grid) still fit: columns narrow, labels turn."""
    from service.figure_data import PercentFigure
    from service.report import percent_plot

    prepared = ablation_dots(data.table, data.variants)
    wide = PercentFigure(**{**prepared.__dict__, "columns": tuple(f"registration.epsilon={k / 10:g}" for k in range(11)),
                            "column_labels": tuple((f"{k / 10:g}",) for k in range(11))})
    assert percent_plot(wide).get_figwidth() <= MAX_WIDTH_IN
