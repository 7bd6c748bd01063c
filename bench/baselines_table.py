#!/usr/bin/env python
"""The README's baselines leaderboard: the ranking lo-bench itself computes (``GET /leaderboard``,
``service.analysis.leaderboard``) for the runs of ``examples/baselines.yaml``, as a Markdown table,
with each pipeline's per-scan time and failures from the same runs.

    lobench run examples/baselines.yaml --workers 2
    python bench/baselines_table.py --database sqlite:///lobench-results/lobench.db
"""

from __future__ import annotations

import argparse
import statistics

#: the twins' datasets in the order the README lists them, with a short column title
COLUMNS = {"newer_college_2020 twin": "NC 2020", "newer_college_2021 twin": "NC 2021", "hilti_2022 twin": "Hilti",
           "oxford_spires twin": "Spires", "multi_campus twin": "MCD", "helipr twin": "HeLiPR",
           "botanic_garden twin": "Botanic"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--database", default="sqlite:///lobench-results/lobench.db", help="results database URL")
    parser.add_argument("--metric", default="rte_trans_m@10s", help="the metric ranked (lower is better)")
    parser.add_argument("--experiment", default="baselines", help="the experiment's name in the spec")
    args = parser.parse_args(argv)

    from sqlalchemy import select

    from service.analysis import leaderboard
    from service.core.db import session_factory, upgrade
    from service.models import Experiment, ExperimentRun, Run, RunState

    upgrade(args.database)
    with session_factory(args.database)() as session:
        experiment = session.scalars(select(Experiment).where(Experiment.name == args.experiment)
                                     .order_by(Experiment.id.desc())).first()
        if experiment is None:
            parser.error(f"{args.database}: no experiment named {args.experiment!r}; run examples/baselines.yaml first")
        runs = session.execute(select(ExperimentRun.variant, Run).join(Run, Run.id == ExperimentRun.run_id)
                               .where(ExperimentRun.experiment_id == experiment.id)).all()
        board = leaderboard(session, args.metric, limit=100)
    keys = {run.config_key for _, run in runs}
    variant_of = {run.config_key: variant.removeprefix("pipeline=") for variant, run in runs}
    timing: dict[str, list[float]] = {}
    failed: dict[str, int] = {}
    for _, run in runs:
        if run.state == RunState.done and run.scan_median_ms is not None:
            timing.setdefault(run.config_key, []).append(run.scan_median_ms)
        failed[run.config_key] = failed.get(run.config_key, 0) + (run.state == RunState.failed)
    datasets = [d for d in COLUMNS if d in board["datasets"]] + [d for d in board["datasets"] if d not in COLUMNS]
    print(f"| # | pipeline | {' | '.join(COLUMNS.get(d, d) for d in datasets)} | mean rank | ms/scan | failed |")
    print("|---|---|" + "---|" * len(datasets) + "---|---|---|")
    position = 0
    for entry in board["entries"]:
        key = entry["config_key"]
        if key not in keys:
            continue  # another experiment's configuration in the same database
        position += 1
        cells = [f"{entry['datasets'][d]['mean']:.3f}" if d in entry["datasets"] else "-" for d in datasets]
        ms = f"{statistics.median(timing[key]):.0f}" if key in timing else "-"
        print(f"| {position} | {variant_of[key]} | {' | '.join(cells)} | {entry['mean_rank']:.1f} | {ms} | "
              f"{failed.get(key, 0)} |")
    missing = sorted(variant_of[k] for k in keys if k not in {e["config_key"] for e in board["entries"]})
    if missing:
        print(f"\nNo finished run with {args.metric} yet: {', '.join(missing)}.")
    states = {}
    for _, run in runs:
        states[run.state.value] = states.get(run.state.value, 0) + 1
    print(f"\n{len(runs)} runs: " + ", ".join(f"{n} {s}" for s, n in sorted(states.items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
