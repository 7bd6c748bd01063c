"""What an experiment's figures show, prepared once and drawn twice: by Plotly on the dashboard
(:mod:`service.web.figures`) and by matplotlib in ``lobench report`` (:mod:`service.report`).

Everything a reader takes from a figure is decided here, so the two drawings cannot drift apart:
the columns, their order and labels; where each sequence's dot sits in its column; each dataset
group's colour and marker; the percent axis' ticks and range; titles that name the metric in words
and the baseline, and say that lower is better. The drawings only translate this into their
library's calls.
"""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np

from lo_core.metrics import parse_metric, parse_window
from service.ablation import AblationSpec, axis_variants, variant_label
from service.analysis import ALL_DATASETS, summarise
from service.palette import dataset_group, group_colour, group_order, group_title

#: the percent-change axis is linear inside +-this and logarithmic outside, one decade taking as much
#: height as the linear half (the paper's features figure)
SYMLOG_LINEAR = 100.0
#: a column's dataset groups spread over this share of the column's width; a group's sequences a little more
GROUP_SPREAD = 0.4
SEQUENCE_JITTER = 0.03
#: pooled over every dataset, and the ground truth: near black
ALL_COLOUR = "#222222"
#: lines, bars and text need this contrast against the white background (WCAG's for graphics)
MIN_CONTRAST = 3.0
LOWER_IS_BETTER = "lower is better"


# ----------------------------------------------------------------------- the table, grouped


def variant_order(spec: AblationSpec) -> list[str]:
    """The grid's variant labels in the order the spec lists its axes and values."""
    axes = [(axis, list(axis_variants(axis, values, spec.pipeline))) for axis, values in spec.grid.items()]
    return [variant_label(dict(zip([a for a, _ in axes], combo)))
            for combo in itertools.product(*(labels for _, labels in axes))]


def grouped(table: dict[str, Any], variants: list[str] | None = None) -> dict[str, Any]:
    """An ablation table whose entries carry their dataset group, and whose summary is per group.

    ``analysis.ablation`` summarises by the run's dataset, which is ``synthetic`` for every
    twin; the paper's figures are per real dataset, so twins are grouped by what they twin.
    The summary is ordered by variant (``variants``, else by name), then Table I, "all" last.
    """
    entries = [{**e, "group": dataset_group(e["sequence"], e["dataset"])} for e in table["entries"]]
    rank = {v: i for i, v in enumerate(variants or sorted({e["variant"] for e in entries}))}
    summary = sorted(summarise([{**e, "dataset": e["group"]} for e in entries]),
                     key=lambda s: (rank.get(s["variant"], len(rank)), s["variant"], s["dataset"] == ALL_DATASETS,
                                    group_order(s["dataset"])))
    return {**table, "entries": entries, "summary": summary}


def compared_variants(table: dict, variants: list[str] | None = None) -> list[str]:
    """The figure's columns, in ``variants``' order if given: variants compared with a baseline (a baseline
    against itself says nothing)."""
    compared = {e["variant"] for e in table["entries"] if not e["is_baseline"]}
    return [v for v in (variants or table["variants"]) if v in compared]


def plotted_entries(table: dict) -> list[dict]:
    """One dot per (variant, sequence) with a percent change: what the ablation figure draws."""
    return [e for e in table["entries"] if not e["is_baseline"] and e["percent_change"] is not None]


# ----------------------------------------------------------------------- words


_QUANTITIES = {"trans_m": ("translation", "m"), "rot_deg": ("rotation", "deg")}


def metric_name(metric: str) -> str:
    """``rte_trans_m@10s`` -> "RTE over 10 s, translation"; ``ate_rot_deg`` -> "ATE, rotation"."""
    base, window = parse_metric(metric)
    kind, _, quantity = base.partition("_")
    text = kind.upper()
    if window is not None:
        w = parse_window(window)
        text += " over " + {"seconds": f"{w.value:g} s", "metres": f"{w.value:g} m",
                            "scans": f"{int(w.value)} scans"}[w.kind]
    return f"{text}, {_QUANTITIES[quantity][0]}"


def metric_unit(metric: str) -> str:
    return _QUANTITIES[parse_metric(metric)[0].partition("_")[2]][1]


def axis_titles(axes: list[str]) -> dict[str, str]:
    """A grid axis as a reader names it: ``dewarp.method`` -> "dewarp", ``features.curvature`` ->
    "curvature", ``registration.planar_residual`` -> "planar residual"; the whole dotted name where two
    axes would read alike."""
    def short(axis: str) -> str:
        parts = axis.split(".")
        name = parts[-2] if len(parts) > 1 and parts[-1] == "method" else parts[-1]
        return name.replace("_", " ")

    titles = {a: short(a) for a in axes}
    if len(set(titles.values())) < len(titles):
        return {a: a for a in axes}
    return titles


def variant_axes(variants: list[str]) -> list[str]:
    """The grid axes the variants vary, in the order they are written."""
    return list(dict.fromkeys(part.split("=", 1)[0] for v in variants for part in v.split(",") if "=" in part))


def variant_lines(variants: list[str], name_axes: bool = False) -> dict[str, list[str]]:
    """Each variant as one line per axis, ``"<axis title>: <value>"``; just the value where the variants
    vary one axis (the figure's axis title names it) unless ``name_axes``."""
    axes = variant_axes(variants)
    titles = axis_titles(axes)

    def line(part: str) -> str:
        if "=" not in part:
            return part
        axis, value = part.split("=", 1)
        return value if len(axes) == 1 and not name_axes else f"{titles[axis]}: {value}"

    return {v: [line(p) for p in v.split(",")] for v in variants}


def baseline_text(baseline: dict[str, str] | None) -> str:
    """The baseline, as the columns name their variants: "dewarp: none"."""
    titles = axis_titles(list(baseline or {}))
    return ", ".join(f"{titles[axis]}: {value}" for axis, value in (baseline or {}).items()) or "the base"


# ----------------------------------------------------------------------- colours and markers


def _luminance(colour: str) -> float:
    channels = [int(colour[i:i + 2], 16) / 255 for i in (1, 3, 5)]
    linear = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in channels]
    return 0.2126 * linear[0] + 0.7152 * linear[1] + 0.0722 * linear[2]


def contrast_on_white(colour: str) -> float:
    """WCAG contrast ratio of ``#rrggbb`` against white (1 to 21)."""
    return 1.05 / (_luminance(colour) + 0.05)


def readable_colour(colour: str) -> str:
    """``colour`` darkened just enough to stand out on white as a line or a bar (Botanic Garden's pink
    and the paper's yellow do not: 1.6:1 and 1.3:1); colours that already do are returned as they are."""
    rgb = [int(colour[i:i + 2], 16) for i in (1, 3, 5)]
    darker = colour
    for k in range(1, 21):
        if contrast_on_white(darker) >= MIN_CONTRAST:
            break
        darker = "#" + "".join(f"{round(c * (1 - 0.05 * k)):02x}" for c in rgb)
    return darker


@dataclass(frozen=True)
class GroupStyle:
    """How one dataset group is drawn: dots filled with its dataset's colour and outlined dark (so a
    light colour still shows), lines and bars in its readable colour; twins as diamonds, real data as
    circles, the pool of every dataset as black squares."""

    group: str
    label: str
    fill: str
    line: str
    marker: str  # "circle" | "diamond" | "square"


def group_style(group: str) -> GroupStyle:
    if group == ALL_DATASETS:
        return GroupStyle(group, "all datasets", ALL_COLOUR, ALL_COLOUR, "square")
    colour = group_colour(group)
    return GroupStyle(group, group_title(group), colour, readable_colour(colour),
                      "diamond" if group.endswith(" twin") else "circle")


def _group_rank(group: str) -> tuple:
    return (group == ALL_DATASETS, *group_order(group))


# ----------------------------------------------------------------------- the percent axis


def symlog(values) -> np.ndarray:
    """Linear inside +-SYMLOG_LINEAR, one decade per SYMLOG_LINEAR of axis outside it."""
    v = np.asarray(values, dtype=float)
    magnitude = np.abs(v)
    outside = SYMLOG_LINEAR * (1.0 + np.log10(np.maximum(magnitude, SYMLOG_LINEAR) / SYMLOG_LINEAR))
    return np.where(magnitude <= SYMLOG_LINEAR, v, np.sign(v) * outside)


def inverse_symlog(values) -> np.ndarray:
    y = np.asarray(values, dtype=float)
    magnitude = np.abs(y)
    outside = SYMLOG_LINEAR * 10.0 ** (np.maximum(magnitude, SYMLOG_LINEAR) / SYMLOG_LINEAR - 1.0)
    return np.where(magnitude <= SYMLOG_LINEAR, y, np.sign(y) * outside)


@dataclass(frozen=True)
class PercentAxis:
    """Ticks (in percent) with their labels, and the range (in percent) of a percent-change axis."""

    ticks: tuple[float, ...]
    labels: tuple[str, ...]
    low: float
    high: float


def _nice_step(span: float) -> float:
    """A 1-2-2.5-5 step giving about five ticks over ``span``."""
    raw = span / 5.0
    magnitude = 10.0 ** math.floor(math.log10(raw))
    return next(m * magnitude for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * magnitude >= raw)


def percent_label(value: float) -> str:
    return f"{value:+g}%" if value else "0%"


def percent_axis(values) -> PercentAxis:
    """Every tick a reader needs: evenly spaced inside +-100 %; past it, 1-2-5 in every decade the data
    reach (+200 %, +500 %, +1000 %, ...), so a dot at +300 % sits between labelled ticks."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    low, high = min(finite + [-10.0]), max(finite + [10.0])
    if max(high, -low) <= SYMLOG_LINEAR:
        step = _nice_step(high - low)
        ticks = list(np.arange(math.floor(low / step), math.ceil(high / step) + 1) * step)
    else:
        ticks = [t for t in (-100.0, -50.0, 0.0, 50.0, 100.0)]
        decade = SYMLOG_LINEAR
        while decade < max(high, -low):
            for m in (2.0, 5.0, 10.0):
                ticks += [m * decade, -m * decade]
            decade *= 10
    pad = 0.06 * float(symlog(high) - symlog(low))
    low_edge, high_edge = (float(inverse_symlog(symlog(low) - pad)), float(inverse_symlog(symlog(high) + pad)))
    shown = sorted({round(t, 9) for t in ticks if low_edge <= t <= high_edge})
    return PercentAxis(tuple(shown), tuple(percent_label(t) for t in shown), low_edge, high_edge)


# ----------------------------------------------------------------------- the two percent figures


@dataclass(frozen=True)
class Dot:
    """One sequence's percent change under one variant."""

    x: float
    change: float
    sequence: str
    variant: str
    value: float
    baseline_value: float
    run_id: int


@dataclass(frozen=True)
class Interval:
    """One group's median change under one variant, with its 95 % bootstrap interval."""

    x: float
    median: float
    low: float
    high: float
    variant: str
    sequences: int
    improved: int
    worsened: int


@dataclass(frozen=True)
class Series:
    style: GroupStyle
    items: tuple  # Dot or Interval


@dataclass(frozen=True)
class PercentFigure:
    """The ablation figure (``kind`` "sequence": one dot per sequence) or the medians figure (``kind``
    "median": one median and interval per dataset group), one column per compared variant."""

    kind: str
    title: str
    subtitle: str  # the metric's key, the baseline, and that lower is better
    x_title: str
    y_title: str
    metric: str
    columns: tuple[str, ...]  # variants
    column_labels: tuple[tuple[str, ...], ...]  # one line per axis
    series: tuple[Series, ...]
    axis: PercentAxis


def _offsets(count: int) -> list[float]:
    """Where ``count`` side-by-side groups sit within a column."""
    if count <= 1:
        return [0.0] * max(count, 1)
    return list(np.linspace(-GROUP_SPREAD / 2, GROUP_SPREAD / 2, count))


def _frame(table: dict, variants: list[str] | None) -> tuple[list[str], dict, str, str]:
    columns = compared_variants(table, variants)
    lines = variant_lines(columns)
    x_title = " × ".join(axis_titles(variant_axes(columns)).values()) or "variant"
    subtitle = f"{table['metric']} against {baseline_text(table.get('baseline'))}; {LOWER_IS_BETTER}"
    return columns, lines, x_title, subtitle


def ablation_dots(table: dict, variants: list[str] | None = None) -> PercentFigure:
    """The paper's ablation figure: percent change against the baseline, one column per variant, one dot
    per sequence, coloured by dataset group. ``table`` is :func:`grouped`'s."""
    columns, lines, x_title, subtitle = _frame(table, variants)
    by_group: dict[str, list[dict]] = defaultdict(list)
    for e in plotted_entries(table):
        if e["variant"] in columns:
            by_group[e["group"]].append(e)
    groups = sorted(by_group, key=_group_rank)
    series = []
    for group, offset in zip(groups, _offsets(len(groups))):
        dots = []
        in_column: dict[str, int] = defaultdict(int)
        for e in sorted(by_group[group], key=lambda e: (columns.index(e["variant"]), e["sequence"])):
            k = in_column[e["variant"]]
            in_column[e["variant"]] += 1
            # a group's sequences in one column spread a little, so equal values stay visible
            x = columns.index(e["variant"]) + offset + SEQUENCE_JITTER * ((k % 5) - 2)
            dots.append(Dot(x, e["percent_change"], e["sequence"], e["variant"], e["value"], e["baseline_value"],
                            e["run_id"]))
        series.append(Series(group_style(group), tuple(dots)))
    changes = [d.change for s in series for d in s.items]
    return PercentFigure("sequence", f"Change in {metric_name(table['metric'])}, per sequence", subtitle, x_title,
                         "change against the baseline (%)", table["metric"], tuple(columns),
                         tuple(tuple(lines[c]) for c in columns), tuple(series), percent_axis(changes))


def median_intervals(table: dict, variants: list[str] | None = None) -> PercentFigure:
    """Per dataset group and over all of them: each variant's median change and its bootstrap 95 %
    interval, on the same axis as :func:`ablation_dots`. ``table`` is :func:`grouped`'s."""
    columns, lines, x_title, subtitle = _frame(table, variants)
    rows = [s for s in table["summary"] if s["variant"] in columns]
    groups = sorted({s["dataset"] for s in rows}, key=_group_rank)
    series, shown = [], []
    for group, offset in zip(groups, _offsets(len(groups))):
        items = tuple(Interval(columns.index(s["variant"]) + offset, s["median_change"], s["interval_95"][0],
                               s["interval_95"][1], s["variant"], s["sequences"], s["improved"], s["worsened"])
                      for s in rows if s["dataset"] == group)
        shown += [v for i in items for v in (i.median, i.low, i.high)]
        series.append(Series(group_style(group), items))
    return PercentFigure("median", f"Median change in {metric_name(table['metric'])}, per dataset", subtitle,
                         x_title, "median change, 95% interval (%)", table["metric"], tuple(columns),
                         tuple(tuple(lines[c]) for c in columns), tuple(series), percent_axis(shown))


# ----------------------------------------------------------------------- RTE against window length


@dataclass(frozen=True)
class WindowLine:
    sequence: str
    style: GroupStyle
    windows: tuple[float, ...]
    values: tuple[float, ...]


@dataclass(frozen=True)
class WindowPanels:
    """The paper's window figure: one panel per variant, one line per sequence."""

    title: str
    x_title: str
    y_title: str
    panels: tuple[tuple[str, tuple[WindowLine, ...]], ...]  # (variant title, lines)
    groups: tuple[GroupStyle, ...]  # for the legend


def window_panels(table: dict, variants: list[str], windows: dict[tuple[str, str], list[tuple[float, float]]],
                  metric: str, unit: str) -> WindowPanels:
    """``windows``: (variant, sequence) -> [(window length, value)]; ``unit`` the windows' ("s", "m", "scans")."""
    shown = [v for v in variants if any(k[0] == v for k in windows)]
    lines = variant_lines(shown, name_axes=True)
    group_of = {e["sequence"]: e["group"] for e in table["entries"]}
    panels = []
    for variant in shown:
        panel = tuple(WindowLine(sequence, group_style(group_of[sequence]), tuple(p[0] for p in points),
                                 tuple(p[1] for p in points))
                      for (v, sequence), points in sorted(windows.items()) if v == variant)
        panels.append((", ".join(lines[variant]), panel))
    quantity = _QUANTITIES[parse_metric(metric)[0].partition("_")[2]][0]
    groups = tuple(group_style(g) for g in sorted({group_of[s] for _, s in windows}, key=_group_rank))
    return WindowPanels(f"RTE ({quantity}) against window length; {LOWER_IS_BETTER}", f"window ({unit})",
                        f"RTE, {quantity} ({metric_unit(metric)})", tuple(panels), groups)
