"""``lobench report``: an experiment's figures as the paper draws them, as files.

From the results in the database (:func:`service.analysis.ablation`) it writes

* ``ablation.png/.svg``: percent change against the baseline, one column per variant,
  one dot per sequence coloured by dataset (:mod:`service.palette`), a symmetric-log
  axis past +-100 % (the paper's features figure; linear inside);
* ``medians.png/.svg``: per dataset, the median change with its 95 % bootstrap interval;
* ``window.png/.svg``, for an RTE metric: RTE against window length (the paper's window
  figure), one panel per variant, one line per sequence;
* ``report.html``: the figures inlined (base64 SVG) and the tables, no request of any kind;
* ``summary.md``: one row per (dataset, variant), plus one over all datasets per variant.

The directory appears complete or not at all: everything is written into a temporary
sibling that replaces ``out`` at the end.
"""

from __future__ import annotations

import base64
import html
import io
import itertools
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.engine import make_url
from sqlalchemy.exc import SQLAlchemyError

from lo_core.metrics import parse_metric, parse_window
from service.ablation import AblationSpec, axis_variants, parse_spec, variant_label
from service.analysis import ALL_DATASETS, ablation, summarise
from service.palette import (
    dataset_colour,
    dataset_group,
    group_colour,
    group_order,
    group_title,
)

#: linear inside +-this percent, logarithmic outside (the paper's features figure)
SYMLOG_LINEAR_PERCENT = 100.0
FIGURES = ("ablation", "medians", "window")
ALL_COLOUR = "#000000"


class ReportError(ValueError):
    """An experiment that cannot be reported; the message names what is at fault."""


@dataclass
class ReportData:
    experiment_id: int
    name: str
    spec: AblationSpec
    metric: str
    #: :func:`service.analysis.ablation`, with each entry's ``group`` (:func:`dataset_group`) added
    table: dict[str, Any]
    states: dict[str, int]
    #: per-dataset-group summary (:func:`service.analysis.summarise` over groups, "all" last)
    summary: list[dict]
    #: grid variants in the spec's order
    variants: list[str]
    #: (variant, sequence) -> [(window length, value)], for RTE metrics: every stored window of the metric's kind
    windows: dict[tuple[str, str], list[tuple[float, float]]] = field(default_factory=dict)
    window_unit: str = ""
    #: (sequence, variant, error) of the runs that failed
    failures: list[tuple[str, str, str]] = field(default_factory=list)

    @property
    def compared_variants(self) -> list[str]:
        """Variants with a percent change (every variant that is not its own baseline)."""
        compared = {e["variant"] for e in self.table["entries"] if not e["is_baseline"]}
        return [v for v in self.variants if v in compared]


# --------------------------------------------------------------------------- collecting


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


def collect(session, experiment_id: int, metric: str | None = None) -> ReportData:
    from service.crud import progress_counts
    from service.models import Experiment, ExperimentRun, Metric, Run, RunState

    experiment = session.get(Experiment, experiment_id)
    if experiment is None:
        known = session.scalars(select(Experiment.id).order_by(Experiment.id.desc()).limit(10)).all()
        raise ReportError(f"experiment {experiment_id}: no such experiment"
                          + (f" (latest here: {', '.join(map(str, known))})" if known else " (the database has none)"))
    spec = parse_spec(experiment.spec)
    metric = metric or spec.primary_metric
    base, window = parse_metric(metric)
    order = variant_order(spec)
    table = grouped(ablation(session, experiment, metric), order)
    states = progress_counts(session, experiment_id)
    if not any(e["value"] is not None for e in table["entries"]):
        done = states.get("done", 0)
        raise ReportError(f"experiment {experiment_id}: no run has a value of {metric} yet "
                          f"({done} of {states['total']} runs done"
                          + (f"; a window longer than the runs gives no {metric}" if done else "") + ")")
    data = ReportData(experiment_id, experiment.name, spec, metric, table, states, table["summary"], order)
    data.failures = [tuple(r) for r in session.execute(
        select(ExperimentRun.sequence, ExperimentRun.variant, Run.error).join(Run, Run.id == ExperimentRun.run_id)
        .where(ExperimentRun.experiment_id == experiment_id, Run.state == RunState.failed)
        .order_by(ExperimentRun.variant, ExperimentRun.sequence))]
    if window is not None:
        kind = parse_window(window).kind
        run_of = {(e["variant"], e["sequence"]): e["run_id"] for e in table["entries"]}
        rows = session.execute(
            select(Metric.run_id, Metric.name, Metric.value)
            .join(ExperimentRun, ExperimentRun.run_id == Metric.run_id)
            .where(ExperimentRun.experiment_id == experiment_id, Metric.name.like(f"{base}@%"),
                   Metric.value.is_not(None)).distinct()
        ).all()
        by_run: dict[int, list[tuple[float, float]]] = {}
        for run_id, name, value in rows:
            w = parse_window(parse_metric(name)[1])
            if w.kind == kind:
                by_run.setdefault(run_id, []).append((float(w.value), value))
        data.windows = {key: sorted(by_run[rid]) for key, rid in run_of.items() if len(by_run.get(rid, [])) >= 2}
        data.window_unit = {"seconds": "s", "metres": "m", "scans": "scans"}[kind]
    return data


def collect_from(database_url: str, experiment_id: int, metric: str | None = None) -> ReportData:
    """:func:`collect` on a database URL, refusing (without creating it) a SQLite file that is not there."""
    from service.core.db import session_factory

    shown = make_url(database_url).render_as_string(hide_password=True)
    if database_url.startswith("sqlite"):
        path = make_url(database_url).database
        if path and path != ":memory:" and not Path(path).is_file():
            raise ReportError(f"{shown}: no such database")
    try:
        with session_factory(database_url)() as session:
            return collect(session, experiment_id, metric)
    except SQLAlchemyError as e:
        raise ReportError(f"{shown}: cannot read results: {e.__class__.__name__}: "
                          f"{str(e.orig if hasattr(e, 'orig') else e).splitlines()[0]}") from None


# --------------------------------------------------------------------------- figures


def _short_labels(variants: list[str]) -> dict[str, str]:
    """``dewarp.method=imu`` -> ``method=imu``, one axis per line, when the short names stay distinct."""
    axes = {part.split("=", 1)[0] for v in variants for part in v.split(",")}
    short = {a: a.rsplit(".", 1)[-1] for a in axes}
    if len(set(short.values())) < len(axes):
        short = {a: a for a in axes}
    return {v: "\n".join(f"{short[p.split('=', 1)[0]]}={p.split('=', 1)[1]}" if "=" in p else p
                         for p in v.split(",")) for v in variants}


def _groups_of(data: ReportData) -> list[str]:
    return sorted({e["group"] for e in data.table["entries"]}, key=group_order)


def _percent_axis(ax, values: list[float]) -> None:
    """Symmetric-log y axis: linear within +-100 %, decades outside, ticks where a reader needs them."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, MaxNLocator

    finite = [v for v in values if math.isfinite(v)]

    def padded(v: float) -> float:  # a little room past the outermost dot, in the axis' own scale
        return v * (2.0 if abs(v) > SYMLOG_LINEAR_PERCENT else 1.15)

    low, high = padded(min(finite + [-10.0])), padded(max(finite + [10.0]))
    ax.set_yscale("symlog", linthresh=SYMLOG_LINEAR_PERCENT, linscale=1.0)
    ax.set_ylim(low, high)
    top = max(-low, high)
    if top > SYMLOG_LINEAR_PERCENT:
        ticks = [-100.0, -50.0, 0.0, 50.0, 100.0]
    else:
        ticks = list(MaxNLocator(nbins=6, symmetric=True).tick_values(-top, top))
    minor = []
    decade = SYMLOG_LINEAR_PERCENT
    while decade <= top:
        ticks += [-decade, decade]
        minor += [sign * k * decade for k in range(2, 10) for sign in (-1, 1) if k * decade <= top]
        decade *= 10
    ticks = [t for t in ticks if low <= t <= high]
    ax.yaxis.set_major_locator(FixedLocator(sorted(set(ticks))))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:+g}" if v else "0"))
    ax.yaxis.set_minor_locator(FixedLocator(minor))
    ax.axhline(0.0, color="#444444", linewidth=0.8, zorder=1)
    ax.grid(axis="y", color="#dddddd", linewidth=0.6)
    ax.set_ylabel("change against the baseline [%]")


def _variant_axis(ax, variants: list[str]) -> None:
    labels = _short_labels(variants)
    long = max((len(line) for v in variants for line in labels[v].split("\n")), default=0) > 14
    ax.set_xticks(range(len(variants)), [labels[v] for v in variants], fontsize=8,
                  rotation=30 if long else 0, ha="right" if long else "center")
    ax.set_xlim(-0.6, len(variants) - 0.4)


def _legend(ax, groups: list[str], extra: list[tuple[str, str]] = ()) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], linestyle="", marker="o", color=group_colour(g), label=group_title(g)) for g in groups]
    handles += [Line2D([], [], linestyle="", marker="D", color=c, label=label) for label, c in extra]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, fontsize=8)


def _column_figure(columns: int):
    """A figure whose plot is ~1.2 in per variant column; labels and legend extend it (saved tight)."""
    from matplotlib.figure import Figure

    width, height = max(2.5, 1.2 * columns), 3.6
    fig = Figure(figsize=(width + 1.0, height + 0.6))
    ax = fig.add_axes((1.0 / (width + 1.0), 0.3 / (height + 0.6), width / (width + 1.0), height / (height + 0.6)))
    return fig, ax


def ablation_figure(data: ReportData):

    variants = data.compared_variants
    groups = _groups_of(data)
    fig, ax = _column_figure(len(variants))
    values = []
    for col, variant in enumerate(variants):
        entries = [e for e in data.table["entries"] if e["variant"] == variant and e["percent_change"] is not None]
        entries.sort(key=lambda e: (group_order(e["group"]), e["sequence"]))
        # dots of one column spread by dataset, so equal values of two datasets stay visible
        offsets = {g: (i - (len(groups) - 1) / 2) * 0.5 / max(len(groups), 1) for i, g in enumerate(groups)}
        xs = [col + offsets[e["group"]] for e in entries]
        ys = [e["percent_change"] for e in entries]
        values += ys
        ax.scatter(xs, ys, c=[dataset_colour(e["sequence"], e["dataset"]) for e in entries], s=28,
                   edgecolors="#222222", linewidths=0.4, zorder=3, gid=f"points-{col}")
    _variant_axis(ax, variants)
    _percent_axis(ax, values)
    ax.set_title(f"{data.name}: {data.metric}, percent change per sequence", fontsize=10)
    _legend(ax, groups)
    return fig


def medians_figure(data: ReportData):

    variants = data.compared_variants
    groups = _groups_of(data) + [ALL_DATASETS]
    fig, ax = _column_figure(len(variants))
    col_of = {v: i for i, v in enumerate(variants)}
    offsets = {g: (i - (len(groups) - 1) / 2) * 0.7 / len(groups) for i, g in enumerate(groups)}
    values = []
    for i, g in enumerate(groups):
        rows = [s for s in data.summary if s["dataset"] == g and s["variant"] in col_of]
        if not rows:
            continue
        xs = [col_of[s["variant"]] + offsets[g] for s in rows]
        med = np.array([s["median_change"] for s in rows])
        low = np.array([s["interval_95"][0] for s in rows])
        high = np.array([s["interval_95"][1] for s in rows])
        values += [*med, *low, *high]
        colour = ALL_COLOUR if g == ALL_DATASETS else group_colour(g)
        ax.errorbar(xs, med, yerr=[med - low, high - med], fmt="D" if g == ALL_DATASETS else "o", color=colour,
                    ecolor=colour, elinewidth=1.2, capsize=2.5, markersize=5, zorder=3, gid=f"medians-{i}")
    _variant_axis(ax, variants)
    _percent_axis(ax, values)
    ax.set_ylabel("median change [%], 95% interval")
    ax.set_title(f"{data.name}: median change in {data.metric} per dataset", fontsize=10)
    _legend(ax, groups[:-1], [("all sequences", ALL_COLOUR)])
    return fig


def window_figure(data: ReportData):
    from matplotlib.figure import Figure

    variants = [v for v in data.variants if any(k[0] == v for k in data.windows)]
    columns = min(len(variants), 4)
    rows = math.ceil(len(variants) / columns)
    fig = Figure(figsize=(3.6 * columns + 2.2, 3.2 * rows))
    axes = fig.subplots(rows, columns, squeeze=False, sharex=True, sharey=True)
    dataset_of = {e["sequence"]: (e["dataset"], e["group"]) for e in data.table["entries"]}
    base, _ = parse_metric(data.metric)
    labels = _short_labels(variants)
    for i, variant in enumerate(variants):
        ax = axes[i // columns][i % columns]
        for (v, sequence), points in sorted(data.windows.items()):
            if v != variant:
                continue
            xs, ys = zip(*points)
            ax.plot(xs, ys, marker="o", markersize=3, linewidth=1.2,
                    color=dataset_colour(sequence, dataset_of[sequence][0]), gid=f"window-{i}")
        ax.set_title(labels[variant].replace("\n", ", "), fontsize=9)
        ax.grid(color="#dddddd", linewidth=0.6)
        ax.set_xlabel(f"window [{data.window_unit}]")
        if i % columns == 0:
            ax.set_ylabel(base)
    for j in range(len(variants), rows * columns):
        axes[j // columns][j % columns].set_visible(False)
    _legend(axes[0][columns - 1], sorted({g for _, g in dataset_of.values()}, key=group_order))
    fig.suptitle(f"{data.name}: {base} against window length", fontsize=10)
    fig.tight_layout()
    return fig


def save_png(fig, path: Path) -> None:
    """The figure as a PNG, closed afterwards; no software tag, so the same data gives the same bytes."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=150, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)


def _render(fig, stem: Path) -> bytes:
    """Write ``stem.png`` and ``stem.svg``; returns the SVG. Fixed ids and no date: same data, same bytes."""
    from matplotlib import rc_context

    with rc_context({"svg.hashsalt": "lo-bench", "svg.fonttype": "path"}):
        buffer = io.BytesIO()
        fig.savefig(buffer, format="svg", bbox_inches="tight", metadata={"Date": None, "Creator": None})
    save_png(fig, stem.with_suffix(".png"))
    svg = buffer.getvalue()
    stem.with_suffix(".svg").write_bytes(svg)
    return svg


# --------------------------------------------------------------------------- tables


def _num(x: float | None, digits: int = 1) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def summary_rows(summary: list[dict]) -> list[list[str]]:
    return [[s["dataset"], s["variant"], str(s["sequences"]), _num(s["median_change"]),
             f"[{_num(s['interval_95'][0])}, {_num(s['interval_95'][1])}]", str(s["improved"]), str(s["worsened"])]
            for s in summary]


SUMMARY_COLUMNS = ("dataset", "variant", "sequences", "median %", "95% interval", "improved", "worsened")


def markdown_table(columns, rows) -> str:
    def cell(text: str) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _state_line(data: ReportData) -> str:
    s = data.states
    return (f"{s['total']} runs: {s['done']} done, {s['running']} running, {s['queued']} queued, "
            f"{s['failed']} failed, {s['cancelled']} cancelled")


def summary_markdown(data: ReportData) -> str:
    baseline = ", ".join(f"{k} = {v}" for k, v in data.spec.baseline.items()) or "none"
    text = (f"# {data.name} (experiment {data.experiment_id})\n\n"
            f"Percent change in `{data.metric}` against the baseline ({baseline}); negative is better. "
            f"Medians with 95% bootstrap intervals; `all` pools every sequence. {_state_line(data)}.\n\n")
    if data.summary:
        text += markdown_table(SUMMARY_COLUMNS, summary_rows(data.summary))
    else:
        text += "No variant is compared with a baseline in this experiment.\n"
    if data.failures:
        text += "\nFailed runs:\n\n" + "".join(f"- {seq} ({variant}): {error}\n"
                                               for seq, variant, error in data.failures)
    return text


def _html_table(columns, rows) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


HTML_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; }
th { background: #f3f3f3; }
img { max-width: 100%; }
.note { color: #555; }
"""


def report_html(data: ReportData, svgs: dict[str, bytes]) -> str:
    title = f"{data.name} (experiment {data.experiment_id})"
    figures = {"ablation": "Percent change per sequence", "medians": "Median change per dataset",
               "window": "RTE against window length"}
    parts = [f"<h1>{html.escape(title)}</h1>",
             (f"<p class='note'>Metric <code>{html.escape(data.metric)}</code>; negative change is better. "
              f"{html.escape(_state_line(data))}. Written {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC.</p>")]
    for stem, caption in figures.items():
        if stem in svgs:
            encoded = base64.b64encode(svgs[stem]).decode("ascii")
            parts.append(f"<figure><img alt='{html.escape(caption)}' src='data:image/svg+xml;base64,{encoded}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    if data.summary:
        parts += ["<h2>Per dataset</h2>", _html_table(SUMMARY_COLUMNS, summary_rows(data.summary))]
    else:
        parts.append("<p>No variant is compared with a baseline in this experiment.</p>")
    runs = [[e["sequence"], e["group"], e["variant"], e["state"], _num(e["value"], 4), _num(e["percent_change"])]
            for e in data.table["entries"]]
    parts += ["<h2>Runs</h2>", _html_table(("sequence", "dataset", "variant", "state", data.metric, "change %"), runs)]
    if data.failures:
        parts += ["<h2>Failures</h2>", _html_table(("sequence", "variant", "error"), data.failures)]
    return (f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{HTML_STYLE}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")


# --------------------------------------------------------------------------- writing


def check_out(out: Path, replace: bool) -> None:
    """Refuse an output that is a file, or a non-empty directory unless it may be replaced."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ReportError(f"{out}: exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not replace:
        raise ReportError(f"{out}: exists and is not empty (--force replaces it)")


def write_report(data: ReportData, out: Path, replace: bool = False) -> list[Path]:
    """All report files in ``out``, atomically; returns their paths."""
    from lo_core.atomic import staged_directory

    out = Path(out)
    check_out(out, replace)
    with staged_directory(out, replace=replace) as tmp:
        svgs = {}
        if data.compared_variants:
            svgs["ablation"] = _render(ablation_figure(data), tmp / "ablation")
            svgs["medians"] = _render(medians_figure(data), tmp / "medians")
        if data.windows:
            svgs["window"] = _render(window_figure(data), tmp / "window")
        (tmp / "report.html").write_text(report_html(data, svgs))
        (tmp / "summary.md").write_text(summary_markdown(data))
        names = sorted(p.name for p in tmp.iterdir())
    return [out / n for n in names]
