"""What the results say: per-sequence percent change against the baseline, per-dataset
medians with bootstrap intervals, and the leaderboard.

Lower is better for every metric lo-bench reports (errors), so a negative
percent change is an improvement.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from lo_core.config import PipelineConfig
from lo_core.metrics import percent_change
from service.ablation import baseline_point, parse_spec, variant_label
from service.models import Experiment, ExperimentRun, LeaderboardCell, Metric, Run, RunState

BOOTSTRAP_SAMPLES = 2000
ALL_DATASETS = "all"


def bootstrap_median_interval(values: np.ndarray, level: float = 0.95, samples: int = BOOTSTRAP_SAMPLES,
                              seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the median; seeded, so an answer is reproducible."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    medians = np.median(rng.choice(values, size=(samples, len(values)), replace=True), axis=1)
    tail = (1.0 - level) / 2.0 * 100.0
    return (float(np.percentile(medians, tail)), float(np.percentile(medians, 100.0 - tail)))


def ablation(session: Session, experiment: Experiment, metric: str | None = None) -> dict[str, Any]:
    spec = parse_spec(experiment.spec)
    metric = metric or spec.primary_metric
    rows = session.execute(
        select(ExperimentRun.variant, ExperimentRun.sequence, ExperimentRun.point, Run.id, Run.state, Run.dataset,
               Metric.value)
        .join(Run, Run.id == ExperimentRun.run_id)
        .outerjoin(Metric, (Metric.run_id == Run.id) & (Metric.name == metric))
        .where(ExperimentRun.experiment_id == experiment.id)
        .order_by(ExperimentRun.variant, ExperimentRun.sequence)
    ).all()
    value_of = {(r.variant, r.sequence): r.value for r in rows}
    entries = []
    for r in rows:
        base_variant = variant_label(baseline_point(spec, r.point))
        base_value = value_of.get((base_variant, r.sequence))
        change = None
        if r.value is not None and base_value and base_variant != r.variant:
            change = _finite_or_none(percent_change(r.value, base_value))
        entries.append({
            "sequence": r.sequence, "dataset": r.dataset, "variant": r.variant, "point": r.point,
            "run_id": r.id, "state": RunState(r.state).value, "value": r.value, "baseline_variant": base_variant,
            "baseline_value": base_value, "is_baseline": base_variant == r.variant, "percent_change": change,
        })
    return {"experiment_id": experiment.id, "metric": metric, "baseline": spec.baseline,
            "variants": sorted({e["variant"] for e in entries}), "entries": entries, "summary": summarise(entries)}


def summarise(entries: list[dict]) -> list[dict]:
    """Per (dataset, variant), and over all datasets: median change, its 95% interval, improved / worsened."""
    groups: dict[tuple[str, str], list[float]] = defaultdict(list)
    for e in entries:
        if e["percent_change"] is None:
            continue
        groups[(e["dataset"], e["variant"])].append(e["percent_change"])
        groups[(ALL_DATASETS, e["variant"])].append(e["percent_change"])
    out = []
    for (dataset, variant), changes in sorted(groups.items()):
        values = np.array(changes)
        low, high = bootstrap_median_interval(values)
        out.append({
            "dataset": dataset, "variant": variant, "sequences": len(values),
            "median_change": float(np.median(values)), "interval_95": [low, high],
            "improved": int((values < 0).sum()), "worsened": int((values > 0).sum()),
        })
    return out


def leaderboard(session: Session, metric: str, dataset: str | None = None, limit: int = 50,
                offset: int = 0) -> dict[str, Any]:
    """Configurations ranked by their mean metric per dataset, and overall by mean rank over datasets.

    Reads the pre-aggregated cells (one per configuration and dataset) that run completion maintains.
    """
    query = select(LeaderboardCell.config_key, LeaderboardCell.pipeline, LeaderboardCell.dataset,
                   LeaderboardCell.total, LeaderboardCell.count).where(LeaderboardCell.metric == metric)
    if dataset is not None:
        query = query.where(LeaderboardCell.dataset == dataset)
    per_dataset: dict[str, list[tuple[float, str]]] = defaultdict(list)
    cells: dict[str, dict[str, dict]] = defaultdict(dict)
    pipelines: dict[str, str] = {}
    for config_key, pipeline, ds, total, count in session.execute(query).all():
        mean = total / count
        per_dataset[ds].append((mean, config_key))
        cells[config_key][ds] = {"mean": mean, "sequences": count}
        pipelines[config_key] = pipeline
    for ds, ranked in per_dataset.items():
        for rank, (_, key) in enumerate(sorted(ranked), start=1):
            cells[key][ds]["rank"] = rank

    def order(key: str):
        row = cells[key].values()
        return (-len(row), sum(c["rank"] for c in row) / len(row), sum(c["mean"] for c in row) / len(row), key)

    ordered = sorted(cells, key=order)
    page = ordered[offset : offset + limit]
    params = dict(session.execute(
        select(Run.config_key, Run.params).where(Run.config_key.in_(page)).distinct(Run.config_key)
        if session.get_bind().dialect.name == "postgresql"
        else select(Run.config_key, Run.params).where(Run.config_key.in_(page)).group_by(Run.config_key)
    ).all()) if page else {}
    entries = []
    for position, key in enumerate(page, start=offset + 1):
        ranks = [c["rank"] for c in cells[key].values()]
        entries.append({
            "position": position, "config_key": key, "pipeline": pipelines[key],
            "label": describe_config(pipelines[key], params.get(key, {})),
            "mean_rank": sum(ranks) / len(ranks), "datasets": cells[key],
            "sequences": sum(c["sequences"] for c in cells[key].values()),
        })
    return {"metric": metric, "dataset": dataset, "datasets": sorted(per_dataset), "total": len(ordered),
            "limit": limit, "offset": offset, "entries": entries}


def describe_config(pipeline: str, params: dict) -> str:
    """A configuration as its differences from the defaults: what a reader needs to tell entries apart."""
    if pipeline == "kiss_icp":
        return f"kiss-icp (deskew {'on' if params.get('deskew') else 'off'})"
    default = PipelineConfig().model_dump(mode="json")
    diffs = [f"{path}={_label(value)}" for path, value in _flatten(params) if _lookup(default, path) != value]
    return "lo_core " + (", ".join(diffs) if diffs else "(paper base case)")


def _flatten(d: dict, prefix: str = ""):
    for k, v in sorted(d.items()):
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _flatten(v, path + ".")
        else:
            yield path, v


def _lookup(d: dict, path: str):
    for part in path.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _label(value) -> str:
    return "+".join(map(str, value)) if isinstance(value, list) else str(value)


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None
