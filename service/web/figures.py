"""Every chart the dashboard draws, as plain functions returning Plotly figures.

An experiment's figures are drawn from what :mod:`service.figure_data` prepared (the same
preparation ``lobench report`` draws with matplotlib); a run's figures from its metrics and
stored arrays. Nothing here touches the database.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go

from lo_core.metrics import ate, match_by_stamp, parse_metric, parse_window
from lo_core.types import NS_PER_S, Trajectory
from service.figure_data import (
    ALL_COLOUR,
    SYMLOG_LINEAR,
    PercentFigure,
    ablation_dots,
    group_style,
    median_intervals,
    symlog,
)
from service.palette import PAPER_COLOURS

GROUND_TRUTH_COLOUR = ALL_COLOUR
_AXIS = {"gridcolor": "#e8ecf1", "linecolor": "#c9d0d8", "zerolinecolor": "#c9d0d8", "ticks": "outside",
         "tickcolor": "#c9d0d8", "automargin": True}
#: a small white style of our own: Plotly's "plotly_white" carries defaults for every trace type, which cost
#: ~10 kB of JSON and a deep copy per figure
TEMPLATE = {"layout": {"paper_bgcolor": "white", "plot_bgcolor": "white", "colorway": list(PAPER_COLOURS),
                       "font": {"family": "system-ui, -apple-system, Segoe UI, Roboto, sans-serif", "size": 12,
                                "color": "#1d232a"},
                       "hoverlabel": {"align": "left"}, "xaxis": _AXIS, "yaxis": _AXIS}}


def group_label(group: str) -> str:
    return group_style(group).label


# ----------------------------------------------------------------------- the experiment


def _hover_sequence(metric: str) -> str:
    return ("%{customdata[0]}<br>%{customdata[1]}<br>change %{customdata[2]:+.1f}%<br>"
            f"{metric} %{{customdata[3]:.4g}} (baseline %{{customdata[4]:.4g}})<extra></extra>")


def _trace(figure: PercentFigure, series) -> go.Scatter:
    style = series.style
    items = series.items
    x = [i.x for i in items]
    if figure.kind == "sequence":
        return go.Scatter(
            x=x, y=symlog([d.change for d in items]).tolist(), mode="markers", name=style.label,
            marker={"color": style.fill, "symbol": style.marker, "size": 10, "line": {"width": 1, "color": "#333"}},
            customdata=[[d.sequence, d.variant, d.change, d.value, d.baseline_value, d.run_id] for d in items],
            hovertemplate=_hover_sequence(figure.metric), meta={"kind": "sequence"})
    median = symlog([i.median for i in items])
    return go.Scatter(
        x=x, y=median.tolist(), mode="markers", name=style.label,
        marker={"color": style.fill, "size": 10, "symbol": style.marker, "line": {"width": 1, "color": "#333"}},
        error_y={"type": "data", "symmetric": False, "array": (symlog([i.high for i in items]) - median).tolist(),
                 "arrayminus": (median - symlog([i.low for i in items])).tolist(), "color": style.line,
                 "thickness": 1.5, "width": 4},
        customdata=[[i.variant, i.median, i.low, i.high, i.sequences, i.improved, i.worsened] for i in items],
        hovertemplate=(f"{style.label}<br>%{{customdata[0]}}<br>median %{{customdata[1]:+.1f}}% "
                       "[%{customdata[2]:+.1f}, %{customdata[3]:+.1f}]<br>%{customdata[4]} sequences: "
                       "%{customdata[5]} better, %{customdata[6]} worse<extra></extra>"),
        meta={"kind": "median"})


def percent_figure(figure: PercentFigure) -> go.Figure:
    """A :class:`~service.figure_data.PercentFigure` drawn by Plotly: the percent axis through
    :func:`symlog`, ticks labelled in real percent, the baseline's zero line, the legend below."""
    axis = figure.axis
    columns = len(figure.columns)
    # dotted where the axis turns logarithmic, faint lines between columns
    edges = [{"type": "line", "xref": "paper", "x0": 0, "x1": 1, "y0": float(symlog(y)), "y1": float(symlog(y)),
              "line": {"dash": "dot", "color": "#bbb", "width": 1}}
             for y in (-SYMLOG_LINEAR, SYMLOG_LINEAR) if axis.low <= y <= axis.high]
    separators = [{"type": "line", "yref": "paper", "y0": 0, "y1": 1, "x0": k + 0.5, "x1": k + 0.5,
                   "line": {"color": "#eee", "width": 1}} for k in range(columns - 1)]
    layout = _layout(
        figure.title, 480, margin={"l": 70, "r": 20, "t": 70, "b": 60},
        legend={"orientation": "h", "x": 0, "y": -0.18, "yanchor": "top"}, showlegend=True,
        xaxis={"title": {"text": figure.x_title}, "tickvals": list(range(columns)),
               "ticktext": ["<br>".join(lines) for lines in figure.column_labels],
               "range": [-0.6, columns - 0.4], "showgrid": False, "zeroline": False},
        yaxis={"title": {"text": figure.y_title}, "tickvals": symlog(axis.ticks).tolist(),
               "ticktext": list(axis.labels), "range": [float(symlog(axis.low)), float(symlog(axis.high))],
               "zeroline": True, "zerolinecolor": "#666", "zerolinewidth": 1.5},
        shapes=edges + separators)
    layout["title"]["subtitle"] = {"text": figure.subtitle, "font": {"size": 12, "color": "#555"}}
    return go.Figure(data=[_trace(figure, s) for s in figure.series], layout=layout)


def ablation_figure(table: dict, variants: list[str] | None = None) -> go.Figure:
    """The paper's ablation figure (:func:`service.figure_data.ablation_dots`)."""
    return percent_figure(ablation_dots(table, variants))


def median_figure(table: dict, variants: list[str] | None = None) -> go.Figure:
    """Medians per dataset group with their 95% intervals (:func:`service.figure_data.median_intervals`)."""
    return percent_figure(median_intervals(table, variants))


def _layout(title: str, height: int, **layout) -> dict:
    """A whole layout, given to the Figure at once: every later update re-validates (and copies) it."""
    return {"template": TEMPLATE, "title": {"text": title, "font": {"size": 15}}, "height": height,
            "margin": {"l": 60, "r": 20, "t": 50, "b": 50}, **layout}


# ----------------------------------------------------------------------- one run


@dataclass(frozen=True)
class RunTracks:
    """A run's estimate matched to ground truth by stamp, first poses aligned (the ATE convention)."""

    seconds: np.ndarray  # since the first estimate pose
    estimate_xyz: np.ndarray
    ground_truth_xyz: np.ndarray | None  # the ground truth over the estimate's time span
    error_trans_m: np.ndarray | None  # per matched pose
    error_rot_deg: np.ndarray | None
    error_seconds: np.ndarray | None


def run_tracks(estimate: Trajectory, ground_truth: Trajectory | None) -> RunTracks:
    seconds = (estimate.stamps_ns - estimate.stamps_ns[0]) / NS_PER_S
    if ground_truth is None:
        return RunTracks(seconds, estimate.positions, None, None, None, None)
    matches = match_by_stamp(estimate, ground_truth)
    if len(matches) == 0:
        return RunTracks(seconds, estimate.positions, None, None, None, None)
    est = Trajectory(estimate.stamps_ns[matches.estimate_index], estimate.poses[matches.estimate_index])
    ref = Trajectory(ground_truth.stamps_ns[matches.ground_truth_index],
                     ground_truth.poses[matches.ground_truth_index])
    errors = ate(est, ref, align="first")
    correction = ref.poses[0] @ np.linalg.inv(est.poses[0])
    aligned = (correction @ estimate.poses)[:, :3, 3]
    span = (ground_truth.stamps_ns >= estimate.stamps_ns[0]) & (ground_truth.stamps_ns <= estimate.stamps_ns[-1])
    return RunTracks(seconds, aligned, ground_truth.positions[span], errors.trans, errors.rot,
                     (est.stamps_ns - estimate.stamps_ns[0]) / NS_PER_S)


def trajectory_figure(tracks: RunTracks, colour: str = PAPER_COLOURS[0]) -> go.Figure:
    """Top-down view (x, y) of the estimate and the ground truth, equal scales."""
    traces = []
    if tracks.ground_truth_xyz is not None:
        gt = tracks.ground_truth_xyz
        traces.append(go.Scatter(x=gt[:, 0].tolist(), y=gt[:, 1].tolist(), mode="lines", name="ground truth",
                                 line={"color": GROUND_TRUTH_COLOUR, "width": 2, "dash": "dash"}))
    est = tracks.estimate_xyz
    traces.append(go.Scatter(x=est[:, 0].tolist(), y=est[:, 1].tolist(), mode="lines", name="estimate",
                             line={"color": colour, "width": 2}, customdata=tracks.seconds.tolist(),
                             hovertemplate="t %{customdata:.1f} s<br>x %{x:.2f} m, y %{y:.2f} m<extra></extra>"))
    traces.append(go.Scatter(x=[float(est[0, 0])], y=[float(est[0, 1])], mode="markers", name="start",
                             marker={"color": colour, "size": 10, "symbol": "circle-open", "line": {"width": 2}}))
    return go.Figure(data=traces, layout=_layout(
        "Trajectory, top-down (first poses aligned)", 480, legend={"orientation": "h", "y": -0.18},
        xaxis={"title": "x (m)"},
        yaxis={"title": "y (m)", "scaleanchor": "x", "scaleratio": 1}))


def error_figure(tracks: RunTracks) -> go.Figure:
    """Absolute translation and rotation error of every matched pose against time."""
    seconds = tracks.error_seconds.tolist()
    traces = [go.Scatter(x=seconds, y=tracks.error_trans_m.tolist(), mode="lines", name="translation (m)",
                         line={"color": PAPER_COLOURS[0]}),
              go.Scatter(x=seconds, y=tracks.error_rot_deg.tolist(), mode="lines", name="rotation (deg)",
                         line={"color": PAPER_COLOURS[3], "dash": "dot"}, yaxis="y2")]
    return go.Figure(data=traces, layout=_layout(
        "Error over time (first poses aligned)", 360, margin={"l": 60, "r": 60, "t": 50, "b": 50},
        legend={"orientation": "h", "y": -0.25}, xaxis={"title": "time (s)"},
        yaxis={"title": "translation error (m)", "rangemode": "tozero"},
        yaxis2={"title": "rotation error (deg)", "rangemode": "tozero", "overlaying": "y", "side": "right",
                "showgrid": False}))


def window_points(metrics: dict[str, float | None], base: str = "rte_trans_m") -> tuple[list[float], list[float]]:
    """(window seconds, value) of every stored ``<base>@<N>s`` metric with a value, by window."""
    points = []
    for name, value in metrics.items():
        try:
            metric, window = parse_metric(name)
        except ValueError:
            continue
        if metric != base or window is None or value is None or not math.isfinite(value):
            continue
        parsed = parse_window(window)
        if parsed.kind == "seconds":
            points.append((float(parsed.value), float(value)))
    points.sort()
    return [p[0] for p in points], [p[1] for p in points]


def window_figure(metrics: dict[str, float | None], colour: str = PAPER_COLOURS[0], name: str = "RTE") -> go.Figure:
    """The paper's window figure for one run: translational RTE against the window length in seconds."""
    windows, values = window_points(metrics)
    trace = go.Scatter(x=windows, y=values, mode="lines+markers", name=name, line={"color": colour},
                       marker={"size": 8}, hovertemplate="window %{x:g} s<br>RTE %{y:.4g} m<extra></extra>")
    return go.Figure(data=[trace], layout=_layout(
        "RTE against window length", 360,
        xaxis={"title": "window (s)", "type": "log", "tickvals": windows, "ticktext": [f"{w:g}" for w in windows]},
        yaxis={"title": "RTE translation (m)", "rangemode": "tozero"}))


def scan_figure(columns: dict[str, np.ndarray]) -> go.Figure:
    """Per scan, stacked over one time axis: solver iterations (failed scans marked), correspondences of
    each kind, processing time. A panel a pipeline reports nothing for is left out (kiss-icp and the
    compiled pipelines report no iterations or correspondences): an empty panel or a flat 0 reads as
    a measurement."""
    stamps = np.asarray(columns["stamp_ns"], dtype=np.int64)
    seconds = (stamps - stamps[0]) / NS_PER_S if len(stamps) else np.zeros(0)
    iterations = np.asarray(columns["iterations"])
    ms = np.asarray(columns["ms"])
    kinds = sorted(k for k in columns if k.startswith("correspondences_") and np.asarray(columns[k]).any())
    panels = ["ms"] + (["correspondences"] if kinds else []) + (["iterations"] if iterations.any() else [])
    axis = {name: "y" if k == 0 else f"y{k + 1}" for k, name in enumerate(panels)}  # from the bottom up
    traces = [go.Scatter(x=seconds.tolist(), y=ms.tolist(), mode="lines", name="ms", line={"color": PAPER_COLOURS[7]})]
    if "iterations" in axis:
        traces.append(go.Scatter(x=seconds.tolist(), y=iterations.tolist(), mode="lines", name="iterations",
                                 line={"color": PAPER_COLOURS[0], "shape": "hv"}, yaxis=axis["iterations"]))
    for k, kind in enumerate(kinds):
        traces.append(go.Scatter(x=seconds.tolist(), y=np.asarray(columns[kind]).tolist(), mode="lines",
                                 name=kind.removeprefix("correspondences_"), yaxis=axis["correspondences"],
                                 line={"color": PAPER_COLOURS[(k + 1) % len(PAPER_COLOURS)]}))
    failed = ~np.asarray(columns["ok"], dtype=bool)
    if failed.any():  # on the top panel: iterations where there are some, else time
        on = "iterations" if "iterations" in axis else "ms"
        traces.append(go.Scatter(x=seconds[failed].tolist(), y=(iterations if on == "iterations" else ms)[failed].tolist(),
                                 mode="markers", name="failed scan", yaxis=axis[on],
                                 marker={"color": PAPER_COLOURS[3], "symbol": "x", "size": 9}))
    titles = {"ms": "ms per scan", "correspondences": "correspondences", "iterations": "iterations"}
    gap, height = 0.065, (1.0 - 0.065 * (len(panels) - 1)) / len(panels)
    axes = {}
    for k, name in enumerate(panels):
        key = "yaxis" if k == 0 else f"yaxis{k + 1}"
        low = k * (height + gap)
        axes[key] = {"title": titles[name], "domain": [round(low, 3), round(min(1.0, low + height), 3)],
                     "rangemode": "tozero"}
    # the panels share the one x axis at the bottom
    return go.Figure(data=traces, layout=_layout(
        "Per scan", 220 + 200 * len(panels), legend={"orientation": "h", "y": -0.12},
        xaxis={"title": "time (s)", "anchor": "y"}, **axes))


def figure_json(figure: go.Figure) -> str:
    """The figure as JSON that is safe inside an HTML ``<script>`` element."""
    # "<" appears only inside JSON strings, where its escape means the same and cannot close the element
    return figure.to_json().replace("<", "\\u003c")
