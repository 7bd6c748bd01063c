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

The figures are :mod:`service.figure_data`'s, which the dashboard draws too; here they are
drawn by matplotlib, at most ``MAX_WIDTH_IN`` wide so report.html shows them unscaled.

The directory appears complete or not at all: everything is written into a temporary
sibling that replaces ``out`` at the end.
"""

from __future__ import annotations

import base64
import functools
import html
import io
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
from service.ablation import AblationSpec, parse_spec
from service.analysis import ablation
from service.figure_data import (
    SYMLOG_LINEAR,
    GroupStyle,
    PercentAxis,
    PercentFigure,
    ablation_dots,
    compared_variants,
    grouped,
    median_intervals,
    variant_order,
    window_panels,
)

FIGURES = ("ablation", "medians", "window")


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
        return compared_variants(self.table, self.variants)


# --------------------------------------------------------------------------- collecting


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


MARKERS = {"circle": "o", "diamond": "D", "square": "s"}
#: figures at most this wide (inches) are never scaled down in report.html (1100 px at 96 px per inch,
#: less a margin), so their 8-10 pt text stays 11-13 px on the page
MAX_WIDTH_IN = 10.5
FONT = {"font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "xtick.labelsize": 8.5, "ytick.labelsize": 8.5,
        "legend.fontsize": 8.5, "figure.titlesize": 11}


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(min(width, MAX_WIDTH_IN), height), layout="constrained")


def _in_report_fonts(draw):
    """``draw`` with the report's font sizes (matplotlib reads them as each artist is made)."""
    @functools.wraps(draw)
    def drawn(*args, **kwargs):
        from matplotlib import rc_context

        with rc_context(FONT):
            return draw(*args, **kwargs)
    return drawn


def _legend(fig, styles: list[GroupStyle], kind: str) -> None:
    """Below the plot, across its width: a legend at the side took 40 % of a two-column figure."""
    from matplotlib.lines import Line2D

    if kind == "sequence":
        handles = [Line2D([], [], linestyle="", marker=MARKERS[s.marker], markerfacecolor=s.fill,
                          markeredgecolor="#222222", markeredgewidth=0.5, label=s.label) for s in styles]
    else:
        handles = [Line2D([], [], linestyle="-", marker=MARKERS[s.marker], color=s.line, markerfacecolor=s.fill,
                          markeredgecolor="#222222", markeredgewidth=0.5, label=s.label) for s in styles]
    # as many entries across as fit the figure's width (about 0.065 in per character at 8.5 pt, plus the marker)
    entry = 0.45 + 0.065 * max((len(s.label) for s in styles), default=1)
    across = max(1, min(len(handles), int(fig.get_figwidth() // entry)))
    fig.legend(handles=handles, loc="outside lower center", ncol=across, frameon=False,
               fontsize=FONT["legend.fontsize"])


def _percent_axis(ax, axis: PercentAxis) -> None:
    """The prepared symmetric-log axis: linear within +-100 %, a decade as tall as that half outside
    (``linscale`` 0.9 makes matplotlib's linear half exactly one decade, as the dashboard draws it)."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

    ax.set_yscale("symlog", linthresh=SYMLOG_LINEAR, linscale=0.9)
    ax.set_ylim(axis.low, axis.high)
    ax.yaxis.set_major_locator(FixedLocator(list(axis.ticks)))
    ax.yaxis.set_major_formatter(FixedFormatter(list(axis.labels)))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.grid(axis="y", color="#dddddd", linewidth=0.6)
    for edge in (-SYMLOG_LINEAR, SYMLOG_LINEAR):  # dotted where the axis turns logarithmic
        if axis.low <= edge <= axis.high:
            ax.axhline(edge, color="#bbbbbb", linewidth=0.8, linestyle=":", zorder=1)
    ax.axhline(0.0, color="#444444", linewidth=1.0, zorder=2)
    ax.annotate("baseline", (1.0, 0.0), xycoords=("axes fraction", "data"), xytext=(-2, 2),
                textcoords="offset points", ha="right", va="bottom", fontsize=7.5, color="#444444")


@_in_report_fonts
def percent_plot(figure: PercentFigure):
    """A :class:`~service.figure_data.PercentFigure` drawn by matplotlib."""
    columns = len(figure.columns)
    long = max((len(line) for lines in figure.column_labels for line in lines), default=0) > 18
    fig = _figure(1.5 + max(4.5, (1.0 if long else 1.25) * columns), 4.8)
    ax = fig.add_subplot()
    for g, series in enumerate(figure.series):
        style = series.style
        if figure.kind == "sequence":
            for col in range(columns):  # one group per (column, dataset group): the SVG names each
                dots = [d for d in series.items if d.variant == figure.columns[col]]
                if dots:
                    ax.scatter([d.x for d in dots], [d.change for d in dots], c=style.fill,
                               marker=MARKERS[style.marker], s=30, edgecolors="#222222", linewidths=0.5, zorder=3,
                               gid=f"points-{col}-{g}")
        else:
            med = np.array([i.median for i in series.items])
            low, high = np.array([i.low for i in series.items]), np.array([i.high for i in series.items])
            ax.errorbar([i.x for i in series.items], med, yerr=[med - low, high - med], fmt=MARKERS[style.marker],
                        color=style.line, ecolor=style.line, markerfacecolor=style.fill, markeredgecolor="#222222",
                        markeredgewidth=0.5, elinewidth=1.3, capsize=2.5, markersize=6, zorder=3, gid=f"medians-{g}")
    ax.set_xticks(range(columns), ["\n".join(lines) for lines in figure.column_labels],
                  rotation=30 if long else 0, ha="right" if long else "center")
    ax.set_xlim(-0.6, columns - 0.4)
    ax.set_xlabel(figure.x_title)
    ax.set_ylabel(figure.y_title)
    _percent_axis(ax, figure.axis)
    fig.suptitle(figure.title)
    ax.set_title(figure.subtitle, fontsize=8.5, color="#555555")
    _legend(fig, [s.style for s in figure.series], figure.kind)
    return fig


def ablation_figure(data: ReportData):
    return percent_plot(ablation_dots(data.table, data.variants))


def medians_figure(data: ReportData):
    return percent_plot(median_intervals(data.table, data.variants))


@_in_report_fonts
def window_figure(data: ReportData):
    """The paper's window figure, one panel per variant, at most three across."""
    prepared = window_panels(data.table, data.variants, data.windows, data.metric, data.window_unit)
    count = len(prepared.panels)
    columns = min(count, 3)
    rows = math.ceil(count / columns)
    fig = _figure(0.8 + 3.1 * columns, 0.9 + 2.5 * rows)
    axes = fig.subplots(rows, columns, squeeze=False, sharex=True, sharey=True)
    for i, (title, lines) in enumerate(prepared.panels):
        ax = axes[i // columns][i % columns]
        for line in lines:
            ax.plot(line.windows, line.values, marker=MARKERS[line.style.marker], markersize=3.5, linewidth=1.3,
                    color=line.style.line, gid=f"window-{i}")
        ax.set_title(title, fontsize=9)
        ax.grid(color="#dddddd", linewidth=0.6)
        if i // columns == rows - 1 or i + columns >= count:
            ax.set_xlabel(prepared.x_title)
        if i % columns == 0:
            ax.set_ylabel(prepared.y_title)
    for j in range(count, rows * columns):
        axes[j // columns][j % columns].set_visible(False)
    _legend(fig, list(prepared.groups), "window")
    fig.suptitle(prepared.title)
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
