"""``lobench reproduce``: the paper's experiments run here, and whether each of its conclusions held.

The experiments are the specs in ``examples/paper/`` with the sequences, scan count and
metric the caller chooses. Each conclusion is judged by a rule over the ablation tables
(:func:`service.analysis.ablation`): a list of conditions, each true, false, or undecided
(missing data, or a difference within :data:`TIE_PP`). A claim *held* when every condition
is true, *did not hold* when any is false, and is *inconclusive* otherwise. The rules are
pure functions of the tables, so they are tested on hand-made tables.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lo_core.metrics import percent_change
from service.ablation import AblationSpec, parse_spec
from service.palette import twin_spec

PAPER_SPECS = Path(__file__).resolve().parents[1] / "examples" / "paper"
#: scans per run unless ``--scans`` says otherwise: the first 15 s of every sequence, so that the whole
#: reproduction (238 runs) fits in about half an hour on 2 cores (docs/reproduction.md gives the measured
#: time). The specs keep the paper's 3000, which on the 180 s twins is about 6 h with 2 workers.
DEFAULT_SCANS = 150
#: the reproduction the issue asks for: the synthetic catalogue at the default length, 2 workers
DEFAULT_COMMAND = "lobench reproduce --workers 2"
#: differences of medians within this many percentage points decide nothing
TIE_PP = 1.0
#: "similar" / "matters little": medians within this many percentage points of each other
SIMILAR_PP = 10.0
#: "far more sensitive": a change larger by at least this many percentage points
FAR_PP = 50.0
VEHICLE, HANDHELD = "vehicle", "handheld"
UNSTRUCTURED_WORLDS = ("forest", "urban_road")
STRUCTURED_WORLDS = ("campus", "indoor")
HELD, NOT_HELD, INCONCLUSIVE = "held", "did not hold", "inconclusive"


class ReproduceError(ValueError):
    """The reproduction cannot be run as asked; the message names the option or file at fault."""


# --------------------------------------------------------------------------- the rules


@dataclass(frozen=True)
class Condition:
    text: str
    holds: bool | None


@dataclass
class Finding:
    number: int
    claim: str
    rule: str
    measured: str
    conditions: list[Condition]
    details: dict[str, Any] = field(default_factory=dict)
    #: the spec in examples/paper/ it was judged on (its file stem), set by :func:`judge`
    experiment: str = ""

    @property
    def verdict(self) -> str:
        if any(c.holds is False for c in self.conditions):
            return NOT_HELD
        if self.conditions and all(c.holds for c in self.conditions):
            return HELD
        return INCONCLUSIVE


def less(a: float | None, b: float | None, tie: float = TIE_PP) -> bool | None:
    """a < b by more than ``tie``: True; b < a by more than ``tie``: False; otherwise undecided."""
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return None
    if a < b - tie:
        return True
    if a > b + tie:
        return False
    return None


def within(a: float | None, b: float | None, band: float = SIMILAR_PP) -> bool | None:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return None
    return abs(a - b) <= band


def matches(entry: dict, point: dict[str, str]) -> bool:
    return all(entry["point"].get(axis) == label for axis, label in point.items())


def changes(table: dict, point: dict[str, str], sequences: set[str] | None = None) -> list[float]:
    """Percent changes against the baseline of the entries at ``point`` (axis -> label), of ``sequences`` if given."""
    return [e["percent_change"] for e in table["entries"]
            if matches(e, point) and e["percent_change"] is not None and not e["is_baseline"]
            and (sequences is None or e["sequence"] in sequences)]


def values(table: dict, point: dict[str, str]) -> dict[str, float]:
    """sequence -> metric value at ``point``."""
    return {e["sequence"]: e["value"] for e in table["entries"] if matches(e, point) and e["value"] is not None}


def median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


def paired_changes(table: dict, of: dict[str, str], against: dict[str, str]) -> dict[str, float]:
    """sequence -> percent change of the value at ``of`` against the value at ``against``."""
    a, b = values(table, of), values(table, against)
    return {s: percent_change(a[s], b[s]) for s in sorted(a.keys() & b.keys()) if b[s] != 0}


def pct(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:+.1f}%"


def counts(xs: list[float]) -> str:
    return f"{len(xs)} sequences, {sum(x < 0 for x in xs)} improved, {sum(x > 0 for x in xs)} worsened"


def sequences_where(table: dict, predicate: Callable[[Any], bool]) -> set[str]:
    """Sequences whose simulated twin (or the twin of their dataset) satisfies ``predicate``."""
    out = set()
    for e in table["entries"]:
        spec = twin_spec(e["sequence"])
        if spec is not None and predicate(spec):
            out.add(e["sequence"])
    return out


def claim_dewarp(table: dict) -> Finding:
    cv = changes(table, {"dewarp.method": "constant_velocity"})
    imu = changes(table, {"dewarp.method": "imu"})
    m_cv, m_imu = median(cv), median(imu)
    return Finding(
        1, "IMU dewarping beats constant-velocity dewarping, which beats none.",
        "median change against no dewarping over all sequences: IMU < CV < 0",
        f"median vs none: CV {pct(m_cv)} ({counts(cv)}); IMU {pct(m_imu)} ({counts(imu)})",
        [Condition(f"CV dewarping beats none: median {pct(m_cv)} < 0", less(m_cv, 0.0)),
         Condition(f"IMU beats CV: median {pct(m_imu)} < {pct(m_cv)}", less(m_imu, m_cv))])


def claim_initialization(table: dict) -> Finding:
    cv_vs_imu = paired_changes(table, {"initialization.guess": "constant_velocity"},
                               {"initialization.guess": "imu"})
    vehicle = sequences_where(table, lambda s: s.motion.kind == VEHICLE)
    handheld = sequences_where(table, lambda s: s.motion.kind == HANDHELD)
    r_vehicle = [v for s, v in cv_vs_imu.items() if s in vehicle]
    r_handheld = [v for s, v in cv_vs_imu.items() if s in handheld]
    m_v, m_h = median(r_vehicle), median(r_handheld)
    return Finding(
        2, "Constant-velocity initialization is better for smooth vehicle motion, IMU initialization "
           "for aggressive handheld motion.",
        "error of the CV guess relative to the IMU guess (no optimization), per sequence, "
        "100 (CV - IMU) / IMU: median < 0 on the vehicle twins, > 0 on the handheld twins",
        f"CV vs IMU: vehicle twins {pct(m_v)} ({len(r_vehicle)} sequences), "
        f"handheld twins {pct(m_h)} ({len(r_handheld)} sequences)",
        [Condition(f"CV better on vehicles: median {pct(m_v)} < 0", less(m_v, 0.0)),
         Condition(f"IMU better handheld: median {pct(m_h)} > 0", less(0.0, m_h))],
        {"cv_vs_imu_percent": cv_vs_imu})


def claim_curvature(table: dict) -> Finding:
    se = median(changes(table, {"features.curvature": "scanline_eigen"}))
    nn = median(changes(table, {"features.curvature": "nn_eigen"}))
    return Finding(
        3, "The three curvature methods give similar drift.",
        f"medians against LOAM's curvature (0 by definition) pairwise within {SIMILAR_PP:g} percentage points",
        f"median vs LOAM: scan-line eigen {pct(se)}, nearest-neighbour eigen {pct(nn)}",
        [Condition(f"scan-line eigen within {SIMILAR_PP:g} of LOAM: {pct(se)}", within(se, 0.0)),
         Condition(f"nearest-neighbour eigen within {SIMILAR_PP:g} of LOAM: {pct(nn)}", within(nn, 0.0)),
         Condition(f"the two eigen methods within {SIMILAR_PP:g} of each other: {pct(se)} vs {pct(nn)}",
                   within(se, nn))])


def _labels(table: dict, axis: str) -> list[str]:
    return sorted({e["point"][axis] for e in table["entries"] if axis in e["point"]}, key=_as_number)


def _as_number(label: str) -> float:
    try:
        return float(label)
    except ValueError:
        return math.inf


def claim_epsilon(table: dict) -> Finding:
    eps, init = "registration.epsilon", "initialization.method"
    conditions = []
    worse = {}
    for method in ("ground_truth", "constant_velocity"):
        for e in _labels(table, eps):
            if _as_number(e) > 0:
                m = median(changes(table, {"registration.epsilon": e, "initialization.method": method}))
                worse[(method, e)] = m
                conditions.append(Condition(f"epsilon {e} worse than 0 ({method} init): median {pct(m)} > 0",
                                            less(0.0, m)))
    sensitivity = {e: median(list(paired_changes(table, {eps: e, init: "constant_velocity"},
                                                 {eps: e, init: "ground_truth"}).values()))
                   for e in _labels(table, eps)}
    one = next((e for e in sensitivity if _as_number(e) == 1.0), None)
    for e, s in sensitivity.items():
        if e != one:
            conditions.append(Condition(
                f"epsilon 1 more sensitive to initialization than epsilon {e}: "
                f"{pct(sensitivity.get(one))} > {pct(s)}", less(s, sensitivity.get(one))))
    return Finding(
        4, "Any epsilon > 0 in pseudo-point-to-plane degrades accuracy; epsilon = 1 (point-to-point) is the "
           "most sensitive to initialization.",
        "every epsilon > 0 has median change > 0 against epsilon = 0 (for both initializations); the median "
        "change from ground-truth to CV initialization is largest at epsilon = 1",
        "vs epsilon 0: " + ", ".join(f"{e} ({'GT' if m == 'ground_truth' else 'CV'}) {pct(v)}"
                                     for (m, e), v in worse.items())
        + "; GT -> CV init: " + ", ".join(f"eps {e} {pct(s)}" for e, s in sensitivity.items()),
        conditions, {"init_sensitivity_percent": sensitivity})


def claim_plane_to_plane(table: dict) -> Finding:
    p2p = changes(table, {"registration.planar_residual": "plane_to_plane"})
    m = median(p2p)
    return Finding(
        5, "Plane-to-plane beats point-to-plane.",
        "median change of plane-to-plane against point-to-plane over all sequences < 0",
        f"median vs point-to-plane: {pct(m)} ({counts(p2p)})",
        [Condition(f"plane-to-plane better: median {pct(m)} < 0", less(m, 0.0))])


def claim_point_features(table: dict) -> Finding:
    conditions, measured = [], []
    for method in ("identity", "constant_velocity"):
        point = median(changes(table, {"features.types": "point", "initialization.method": method}))
        planar = median(changes(table, {"features.types": "planar", "initialization.method": method}))
        measured.append(f"{method}: point {pct(point)}, planar {pct(planar)}")
        conditions.append(Condition(
            f"from GT to {method} init, point's change {pct(point)} exceeds planar's {pct(planar)} "
            f"by more than {FAR_PP:g} points", less(None if planar is None else planar + FAR_PP, point)))
    return Finding(
        6, "Point features are far more sensitive to initialization than planar features.",
        f"median change from ground-truth initialization, for identity and for CV initialization: point "
        f"features' exceeds planar features' by more than {FAR_PP:g} percentage points",
        "median change from GT init: " + "; ".join(measured), conditions)


def claim_edges(table: dict) -> Finding:
    unstructured = sequences_where(table, lambda s: s.world.kind in UNSTRUCTURED_WORLDS)
    structured = sequences_where(table, lambda s: s.world.kind in STRUCTURED_WORLDS)
    u = changes(table, {"features.types": "planar_edge"}, unstructured)
    s = changes(table, {"features.types": "planar_edge"}, structured)
    m_u, m_s = median(u), median(s)
    return Finding(
        7, "Edge features help in unstructured environments and matter little in structured ones.",
        f"median change of planar + edge against planar: < 0 on the unstructured twins (forest, urban road), "
        f"below the structured twins' (campus, indoor), which is within {SIMILAR_PP:g} points of 0",
        f"planar + edge vs planar: unstructured {pct(m_u)} ({counts(u)}); structured {pct(m_s)} ({counts(s)})",
        [Condition(f"edges help unstructured: median {pct(m_u)} < 0", less(m_u, 0.0)),
         Condition(f"edges help more unstructured than structured: {pct(m_u)} < {pct(m_s)}", less(m_u, m_s)),
         Condition(f"edges matter little structured: |{pct(m_s)}| <= {SIMILAR_PP:g}", within(m_s, 0.0))])


#: (the spec in examples/paper/ a conclusion is judged on, the rule judging it)
CLAIMS: list[tuple[str, Callable[[dict], Finding]]] = [
    ("2_dewarp", claim_dewarp),
    ("1_initialization", claim_initialization),
    ("3_curvature", claim_curvature),
    ("4_pseudo_epsilon", claim_epsilon),
    ("5_plane_to_plane", claim_plane_to_plane),
    ("6_features_init", claim_point_features),
    ("7_edges", claim_edges),
]


def judge(tables: dict[str, dict]) -> list[Finding]:
    """Every conclusion's finding, from the ablation tables keyed by spec stem (e.g. ``2_dewarp``)."""
    findings = []
    for stem, rule in CLAIMS:
        finding = rule(tables.get(stem, {"entries": []}))
        finding.experiment = stem
        findings.append(finding)
    return sorted(findings, key=lambda f: f.number)


# --------------------------------------------------------------------------- running


@dataclass
class ExperimentRecord:
    stem: str
    spec: AblationSpec
    experiment_id: int
    runs: int
    already_known: int
    states: dict[str, int]
    seconds: float
    table: dict
    #: the scan counts its runs had (a sequence shorter than the spec's cap runs in full)
    scans: list[int] = field(default_factory=list)


def paper_specs(sequences: list[str] | None, scans: int | None, metric: str | None, max_runs: int,
                directory: Path = PAPER_SPECS) -> dict[str, AblationSpec]:
    """The paper's specs with the caller's sequences, scan count and metric (first, so it is computed),
    each checked by expanding it, before anything is computed."""
    from service.ablation import SpecError, expand

    specs = {}
    for path in sorted(directory.glob("*.yaml")):
        data = yaml.safe_load(path.read_text())
        if sequences:
            data["sequences"] = list(sequences)
        if scans is not None:
            data["scans"] = scans
        if metric:
            data["metrics"] = [metric, *[m for m in data.get("metrics", []) if m != metric]]
        try:
            specs[path.stem] = spec = parse_spec(data)
            expand(spec, max_runs)
        except SpecError as e:
            option = {"sequences": "--sequences", "scans": "--scans", "metrics": "--metric"}.get(
                e.field.split(".")[0])
            raise ReproduceError(f"{option}: {e.message}" if option else f"{path}: {e}") from None
    if not specs:
        raise ReproduceError(f"{directory}: no experiment specs (*.yaml)")
    return specs


def run_experiments(specs: dict[str, AblationSpec], settings, workers: int, show_progress: bool,
                    metric: str | None) -> list[ExperimentRecord]:
    from sqlalchemy import select

    from service.analysis import ablation
    from service.core.db import session_factory
    from service.local_runner import local_workers, run_locally
    from service.models import Experiment, ExperimentRun, Run

    records = []
    with local_workers(settings, workers) as pool:  # one set of processes for every experiment
        for stem, spec in specs.items():
            started = time.perf_counter()
            result = run_locally(spec, settings, show_progress=show_progress, pool=pool)
            seconds = time.perf_counter() - started
            with session_factory(settings.database_url)() as session:
                table = ablation(session, session.get(Experiment, result.experiment_id), metric or spec.primary_metric)
                scans = sorted(session.scalars(
                    select(Run.scans).join(ExperimentRun, ExperimentRun.run_id == Run.id)
                    .where(ExperimentRun.experiment_id == result.experiment_id).distinct()))
            records.append(ExperimentRecord(stem, spec, result.experiment_id, result.runs, result.already_known,
                                            result.states, seconds, table, scans))
    return records


#: the experiment drawn as RTE against window length rather than percent change
WINDOW_EXPERIMENT = "8_window"


def collect_reports(records: list[ExperimentRecord], settings, metric: str) -> dict[str, Any]:
    """Each experiment's report data (``service.report.collect``), or the ReportError saying why there is
    none; the window experiment on its own metric, the others on the claims' metric."""
    from service.core.db import session_factory
    from service.report import ReportError, collect

    reports: dict[str, Any] = {}
    with session_factory(settings.database_url)() as session:
        for record in records:
            own = record.spec.primary_metric if record.stem == WINDOW_EXPERIMENT else metric
            try:
                reports[record.stem] = collect(session, record.experiment_id, own)
            except ReportError as e:
                reports[record.stem] = e
    return reports


def write_figures(reports: dict[str, Any], directory: Path) -> dict[str, str]:
    """The paper-style figure of each experiment as ``directory/<stem>.png`` (all at once, replacing what
    was there): percent change per sequence, or RTE against window length for the window experiment.
    Returns each figure's path relative to the findings file, by experiment."""
    from lo_core.sources.atomic import staged_directory
    from service.report import ReportError, ablation_figure, save_png, window_figure

    figures = {}
    with staged_directory(directory, replace=True) as staged:
        for stem, data in reports.items():
            if isinstance(data, ReportError):
                continue
            window = stem == WINDOW_EXPERIMENT
            if not (data.windows if window else data.compared_variants):
                continue
            save_png((window_figure if window else ablation_figure)(data), staged / f"{stem}.png")
            figures[stem] = f"{directory.name}/{stem}.png"
    return figures


def window_table(data) -> str:
    """RTE against window length, per sequence, for the window experiment (its report data, or the
    ReportError saying why there is none)."""
    from service.report import ReportError, markdown_table

    if isinstance(data, ReportError):
        return f"No RTE against window length: {data}.\n"
    if not data.windows:
        return "No RTE against window length: no run has two windows.\n"
    windows = sorted({w for points in data.windows.values() for w, _ in points})
    rows = []
    for (variant, sequence), points in sorted(data.windows.items()):
        at = dict(points)
        rows.append([sequence, *(f"{at[w]:.3f}" if w in at else "-" for w in windows)])
    return markdown_table(["sequence", *(f"{w:g} {data.window_unit}" for w in windows)], rows)


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the local runner's worker processes)."""
    import resource

    return sum(u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def findings_markdown(findings: list[Finding], records: list[ExperimentRecord], command: str, metric: str,
                      total_seconds: float, window: str = "", reduced: bool = False,
                      cpu_seconds: float | None = None, figures: dict[str, str] | None = None) -> str:
    from lo_core import __version__
    from service.report import grouped, markdown_table, summary_rows

    by_stem = {r.stem: r for r in records}
    sequences = sorted({e["sequence"] for r in records for e in r.table["entries"]})
    scans = sorted({n for r in records for n in r.scans})
    scans_text = (f"{scans[0]}" if len(scans) == 1 else f"{scans[0]} to {scans[-1]}") if scans else "no"
    computed = sum(r.runs - r.already_known for r in records)
    lines = [
        "# The paper's conclusions, reproduced",
        "",
        "```bash",
        command,
        "```",
        "",
        (f"lo-bench {__version__}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC; metric `{metric}`; "
         f"{len(sequences)} sequences ({', '.join(f'`{s}`' for s in sequences) or 'none'}); "
         f"{scans_text} scans per run; "
         f"{total_seconds / 60:.1f} minutes in all"
         + (f" ({cpu_seconds / 60:.1f} CPU-minutes: about {cpu_seconds / 120:.0f} minutes on 2 idle cores)"
            if cpu_seconds else "")
         + f"; {computed} runs computed, the rest shared between "
         f"experiments or already in the database."),
        "",
        *([f"A reduced run: the default is `{DEFAULT_COMMAND}`, the synthetic catalogue at {DEFAULT_SCANS} "
           "scans per run.", ""] if reduced else []),
        "| # | claim | measured here | verdict |",
        "|---|---|---|---|",
    ]
    for f in findings:
        lines.append(f"| {f.number} | {f.claim} | {f.measured.replace('|', '/')} | **{f.verdict}** |")
    lines += [
        "",
        "## How a verdict is reached",
        "",
        ("Percent change is `100 (a - b) / b` in the metric (an error: negative is better), per sequence, "
         "against the experiment's baseline; medians are over sequences. Each claim is a list of conditions. "
         f"A comparison of two medians is true when they differ by more than {TIE_PP:g} percentage point in "
         "the claimed direction, false when they differ by more than that the other way, and undecided when "
         f"they are within {TIE_PP:g} point or a median has no sequences. A claim **held** when every "
         "condition is true, **did not hold** when any is false, and is **inconclusive** otherwise. "
         f"\"Similar\" and \"matters little\" mean within {SIMILAR_PP:g} points; \"far more\" means by more "
         f"than {FAR_PP:g} points. Twins are grouped by their simulated motion (vehicle: ATV, car, trail ATV; "
         "handheld: handheld, aggressive, indoor walk, backpack) and world (unstructured: forest, urban road; "
         "structured: campus, indoor), from `lo_core/simulator/catalogue.py`."),
        "",
        "## Details",
        "",
    ]
    for f in findings:
        record = by_stem.get(f.experiment)
        lines += [f"### {f.number}. {f.claim}", "", f"Rule: {f.rule}. Verdict: **{f.verdict}**.", ""]
        lines += [f"- {'yes' if c.holds else 'no' if c.holds is False else 'undecided'}: {c.text}"
                  for c in f.conditions]
        lines.append("")
        if record is None:
            lines += ["Experiment not run.", ""]
            continue
        failed = record.states.get("failed", 0)
        lines.append(f"Experiment {record.experiment_id} (`{record.stem}.yaml`, `{record.spec.name}`): "
                     f"{record.runs} runs ({record.already_known} already known), "
                     f"{record.seconds:.0f} s{f', {failed} failed' if failed else ''}. "
                     f"All figures: `lobench report {record.experiment_id} --out DIR` on the same database.")
        lines.append("")
        if record.stem in (figures or {}):
            lines += [f"![{record.spec.name}: percent change in {metric} per sequence]({figures[record.stem]})", ""]
        from service.report import variant_order

        table = grouped(record.table, variant_order(record.spec))
        if table["summary"]:
            from service.report import SUMMARY_COLUMNS

            lines.append(markdown_table(SUMMARY_COLUMNS, summary_rows(table["summary"])))
        else:
            lines += ["No percent changes: no run has a value of the metric.", ""]
    if window:
        window_record = by_stem.get(WINDOW_EXPERIMENT)
        lines += ["### RTE against window length", ""]
        if window_record is not None:
            lines.append(f"Experiment {window_record.experiment_id} (`8_window.yaml`), the paper's base case:")
            lines.append("")
        if WINDOW_EXPERIMENT in (figures or {}):
            lines += [f"![RTE against window length]({figures[WINDOW_EXPERIMENT]})", ""]
        lines.append(window)
    lines += ["### Time per experiment", "",
              markdown_table(["experiment", "runs", "already known", "seconds"],
                             [[r.stem, str(r.runs), str(r.already_known), f"{r.seconds:.0f}"] for r in records])]
    return "\n".join(lines)


def write_text_atomically(path: Path, text: str) -> None:
    from lo_core.trajectory_files import write_lines_atomically

    path.parent.mkdir(parents=True, exist_ok=True)
    write_lines_atomically(path, [text], [])


def reproduce(settings, out: Path, command: str, sequences: list[str] | None = None, scans: int | None = None,
              workers: int = 1, metric: str | None = None, show_progress: bool = True) -> list[Finding]:
    """Run the paper's experiments, judge its conclusions, write the findings to ``out``."""
    scans = DEFAULT_SCANS if scans is None else scans
    specs = paper_specs(sequences, scans, metric, settings.max_runs)
    metric = metric or specs[CLAIMS[0][0]].primary_metric
    own = yaml.safe_load((PAPER_SPECS / f"{CLAIMS[0][0]}.yaml").read_text())
    reduced = bool(sequences and list(sequences) != own["sequences"]) or scans < DEFAULT_SCANS
    started, cpu_started = time.perf_counter(), _cpu_seconds()
    records = run_experiments(specs, settings, workers, show_progress, metric)
    total, cpu = time.perf_counter() - started, _cpu_seconds() - cpu_started
    findings = judge({r.stem: r.table for r in records})
    reports = collect_reports(records, settings, metric)
    window = window_table(reports[WINDOW_EXPERIMENT]) if WINDOW_EXPERIMENT in reports else ""
    out = Path(out)
    figures = write_figures(reports, out.with_name(out.stem))
    write_text_atomically(out, findings_markdown(findings, records, command, metric, total, window, reduced,
                                                 cpu, figures))
    return findings
