"""Every chart the dashboard draws, as plain functions returning Plotly figures.

Builders take what the analysis returns (``service.analysis.ablation``'s dict, grouped
by :func:`service.report.grouped` as the report groups it; a run's metrics; its stored
arrays) and never touch the database.

Colours are the paper's (Table I, :mod:`service.palette`): each public dataset has its
own, and a synthetic twin takes the colour of the dataset it imitates, drawn as a
diamond instead of a circle so the two can share a chart.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go

from lo_core.metrics import ate, match_by_stamp, parse_metric, parse_window
from lo_core.types import NS_PER_S, Trajectory
from service.analysis import ALL_DATASETS
from service.palette import (
    PAPER_COLOURS,
    dataset_group,
    group_colour,
    group_order,
    group_title,
)

#: summaries over every dataset
ALL_COLOUR = "#222222"
GROUND_TRUTH_COLOUR = "#222222"
#: the percent-change axis is linear inside +-this and logarithmic outside, as in the paper's features figure
SYMLOG_LINEAR = 100.0
_AXIS = {"gridcolor": "#e8ecf1", "linecolor": "#c9d0d8", "zerolinecolor": "#c9d0d8", "ticks": "outside",
         "tickcolor": "#c9d0d8", "automargin": True}
#: a small white style of our own: Plotly's "plotly_white" carries defaults for every trace type, which cost
#: ~10 kB of JSON and a deep copy per figure
TEMPLATE = {"layout": {"paper_bgcolor": "white", "plot_bgcolor": "white", "colorway": list(PAPER_COLOURS),
                       "font": {"family": "system-ui, -apple-system, Segoe UI, Roboto, sans-serif", "size": 12,
                                "color": "#1d232a"},
                       "hoverlabel": {"align": "left"}, "xaxis": _AXIS, "yaxis": _AXIS}}


def group_style(group: str) -> dict:
    """Marker of a dataset group (:func:`service.palette.dataset_group`): its colour, a diamond for twins."""
    if group == ALL_DATASETS:
        return {"color": ALL_COLOUR, "symbol": "circle"}
    return {"color": group_colour(group), "symbol": "diamond" if group.endswith(" twin") else "circle"}


def group_label(group: str) -> str:
    return "all datasets" if group == ALL_DATASETS else group_title(group)


def _group_order(group: str) -> tuple:
    return (group == ALL_DATASETS, *group_order(group))


# ----------------------------------------------------------------------- symmetric-log axis


def symlog(values) -> np.ndarray:
    """Linear inside +-SYMLOG_LINEAR, one decade per SYMLOG_LINEAR of axis outside it."""
    v = np.asarray(values, dtype=float)
    magnitude = np.abs(v)
    outside = SYMLOG_LINEAR * (1.0 + np.log10(np.maximum(magnitude, SYMLOG_LINEAR) / SYMLOG_LINEAR))
    return np.where(magnitude <= SYMLOG_LINEAR, v, np.sign(v) * outside)


def symlog_axis(percent: np.ndarray) -> dict:
    """Axis settings for data plotted through :func:`symlog`: ticks labelled in real percent, the linear
    part always in view."""
    percent = np.asarray(percent, dtype=float)
    low = min(float(np.min(percent, initial=0.0)), -SYMLOG_LINEAR)
    high = max(float(np.max(percent, initial=0.0)), SYMLOG_LINEAR)
    ticks = [-SYMLOG_LINEAR, -SYMLOG_LINEAR / 2, 0.0, SYMLOG_LINEAR / 2, SYMLOG_LINEAR]
    decade = SYMLOG_LINEAR * 10
    while decade / 10 < max(high, -low):  # ticks past the data's range are simply not drawn
        ticks = [-decade, *ticks, decade]
        decade *= 10
    pad = 0.06 * float(symlog(high) - symlog(low))
    return {"tickvals": symlog(ticks).tolist(), "ticktext": [f"{t:+g}%" if t else "0%" for t in ticks],
            "range": [float(symlog(low)) - pad, float(symlog(high)) + pad], "zeroline": True,
            "zerolinecolor": "#888", "zerolinewidth": 1}


# ----------------------------------------------------------------------- the experiment


def compared_variants(table: dict, variants: list[str] | None = None) -> list[str]:
    """The figure's columns, in ``variants``' order if given: variants compared with a baseline (a baseline
    against itself says nothing)."""
    compared = {e["variant"] for e in table["entries"] if not e["is_baseline"]}
    return [v for v in (variants or table["variants"]) if v in compared]


def plotted_entries(table: dict) -> list[dict]:
    """One dot per (variant, sequence) with a percent change: what :func:`ablation_figure` draws."""
    return [e for e in table["entries"] if not e["is_baseline"] and e["percent_change"] is not None]


def _column_label(variant: str) -> str:
    return variant.replace(",", "<br>")


def _offsets(count: int, width: float = 0.5) -> np.ndarray:
    """Positions of ``count`` side-by-side groups within one column."""
    if count <= 1:
        return np.zeros(max(count, 1))
    return np.linspace(-width / 2, width / 2, count)


def ablation_figure(table: dict, variants: list[str] | None = None) -> go.Figure:
    """The paper's ablation figure: percent change against the baseline, one column per variant, one dot per
    sequence, coloured by dataset, on a symmetric-log axis."""
    columns = compared_variants(table, variants)
    entries = plotted_entries(table)
    metric = table["metric"]
    groups: dict[str, list[dict]] = defaultdict(list)
    for e in entries:
        groups[dataset_group(e["sequence"], e["dataset"])].append(e)
    ordered = sorted(groups, key=_group_order)
    traces = []
    for group, offset in zip(ordered, _offsets(len(ordered), width=0.4)):
        points = groups[group]
        # sequences of one group in one column spread a little so equal values stay visible
        x = [columns.index(e["variant"]) + offset + 0.03 * ((k % 5) - 2) for k, e in enumerate(points)]
        traces.append(go.Scatter(
            x=x, y=symlog([e["percent_change"] for e in points]).tolist(), mode="markers", name=group_label(group),
            marker={**group_style(group), "size": 10, "line": {"width": 1, "color": "#333"}},
            customdata=[[e["sequence"], e["variant"], e["percent_change"], e["value"], e["baseline_value"], e["run_id"]]
                        for e in points],
            hovertemplate=("%{customdata[0]}<br>%{customdata[1]}<br>change %{customdata[2]:+.1f}%<br>"
                           f"{metric} %{{customdata[3]:.4g}} (baseline %{{customdata[4]:.4g}})<extra></extra>"),
            meta={"kind": "sequence"},
        ))
    return go.Figure(data=traces, layout=_percent_layout(
        columns, [e["percent_change"] for e in entries],
        f"Change in {metric} against the baseline ({_baseline_text(table)})"))


def median_figure(table: dict, variants: list[str] | None = None) -> go.Figure:
    """Per dataset group (and over all of them): the median percent change of each variant and its bootstrap
    95% interval, on the same axis as :func:`ablation_figure`. ``table["summary"]`` is per group."""
    columns = compared_variants(table, variants)
    rows = [s for s in table["summary"] if s["variant"] in columns]
    datasets = sorted({s["dataset"] for s in rows}, key=_group_order)
    offsets = _offsets(len(datasets), width=0.4)
    traces, shown = [], []
    for dataset, offset in zip(datasets, offsets):
        colour = group_style(dataset)["color"]
        mine = [s for s in rows if s["dataset"] == dataset]
        median = np.array([s["median_change"] for s in mine])
        low = np.array([s["interval_95"][0] for s in mine])
        high = np.array([s["interval_95"][1] for s in mine])
        shown += [*median, *low, *high]
        label = group_label(dataset)
        traces.append(go.Scatter(
            x=[columns.index(s["variant"]) + offset for s in mine], y=symlog(median).tolist(), mode="markers",
            name=label, marker={"color": colour, "size": 11, "symbol": "line-ew-open", "line": {"width": 3, "color": colour}},
            error_y={"type": "data", "symmetric": False, "array": (symlog(high) - symlog(median)).tolist(),
                     "arrayminus": (symlog(median) - symlog(low)).tolist(), "color": colour,
                     "thickness": 1.5, "width": 4},
            customdata=[[s["variant"], s["median_change"], s["interval_95"][0], s["interval_95"][1], s["sequences"],
                         s["improved"], s["worsened"]] for s in mine],
            hovertemplate=(f"{label}<br>%{{customdata[0]}}<br>median %{{customdata[1]:+.1f}}% "
                           "[%{customdata[2]:+.1f}, %{customdata[3]:+.1f}]<br>%{customdata[4]} sequences: "
                           "%{customdata[5]} better, %{customdata[6]} worse<extra></extra>"),
            meta={"kind": "median"},
        ))
    return go.Figure(data=traces, layout=_percent_layout(
        columns, shown, f"Median change in {table['metric']} per dataset, with 95% interval"))


def _percent_layout(columns: list[str], percent: list[float], title: str) -> dict:
    # dotted where the axis turns logarithmic, faint lines between columns
    edges = [{"type": "line", "xref": "paper", "x0": 0, "x1": 1, "y0": float(symlog(y)), "y1": float(symlog(y)),
              "line": {"dash": "dot", "color": "#bbb", "width": 1}} for y in (-SYMLOG_LINEAR, SYMLOG_LINEAR)]
    separators = [{"type": "line", "yref": "paper", "y0": 0, "y1": 1, "x0": k + 0.5, "x1": k + 0.5,
                   "line": {"color": "#eee", "width": 1}} for k in range(len(columns) - 1)]
    return _layout(
        title, 460, margin={"l": 70, "r": 20, "t": 50, "b": 90}, legend={"orientation": "h", "y": -0.25},
        xaxis={"tickvals": list(range(len(columns))), "ticktext": [_column_label(c) for c in columns],
               "range": [-0.6, len(columns) - 0.4], "showgrid": False},
        yaxis={"title": "change (%)", **symlog_axis(np.array(percent, dtype=float))}, shapes=edges + separators,
    )


def _layout(title: str, height: int, **layout) -> dict:
    """A whole layout, given to the Figure at once: every later update re-validates (and copies) it."""
    return {"template": TEMPLATE, "title": {"text": title, "font": {"size": 15}}, "height": height,
            "margin": {"l": 60, "r": 20, "t": 50, "b": 50}, **layout}


def _baseline_text(table: dict) -> str:
    return ", ".join(f"{axis}={value}" for axis, value in (table.get("baseline") or {}).items()) or "base"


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
        "Trajectory, top-down (first poses aligned)", 460, xaxis={"title": "x (m)"},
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
