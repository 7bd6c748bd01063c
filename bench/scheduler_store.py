#!/usr/bin/env python
"""What the scheduler's store of an accepted spec costs (issue 20): ``crud.store_accepted`` in this process.

On a throw-away PostgreSQL database, the grid of ``bench/service_submit.py`` (``--runs``: a power of ten, one
axis of ten values per zero, one sequence) is accepted (``crud.accept_experiment``, the API's work above
``LOBENCH_STORE_INLINE_RUNS``) and then stored (``crud.store_accepted``, the scheduler's), ``--repeats`` times
with new runs each time, and each store is timed with where it spent its time: Python, or waiting on
PostgreSQL. To compare two versions, run it from two worktrees (``PYTHONPATH=<worktree>``), alternated.

    python bench/scheduler_store.py --runs 100000 --repeats 2
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _service as svc
from service_submit import AXES, spec


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=100_000, choices=[10 ** k for k in range(2, len(AXES) + 1)])
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    axes = len(str(args.runs)) - 1
    rows = []
    with svc.redis_db() as broker_url, svc.postgres_database() as url:
        os.environ.update(LOBENCH_DATABASE_URL=url, LOBENCH_BROKER_URL=broker_url)
        from service import crud
        from service.ablation import parse_spec, prepare_grid
        from service.core.db import session_factory, upgrade

        upgrade(url)
        sessions = session_factory(url)
        for repeat in range(args.repeats):
            start = time.perf_counter()
            grid = prepare_grid(parse_spec(spec(f"store-{repeat}", axes, 300 + repeat)), args.runs)
            grid.check()
            with sessions() as session:
                accepted = crud.accept_experiment(session, grid)
            accept_s = time.perf_counter() - start
            profile = cProfile.Profile()
            start = time.perf_counter()
            profile.enable()
            with sessions() as session:
                stored = crud.store_accepted(session, accepted.experiment.id, args.runs)
            profile.disable()
            store_s = time.perf_counter() - start
            if (stored.runs, stored.already_known) != (args.runs, 0):
                raise RuntimeError(f"stored {stored.runs} runs, {stored.already_known} known")
            waiting = sum(stat[3] for func, stat in pstats.Stats(profile).stats.items()
                          if func[2] == "wait" and "psycopg" in func[0])
            rows.append([f"#{repeat + 1}", f"{accept_s:.2f}", f"{store_s:.2f}", f"{waiting:.2f}",
                         f"{store_s - waiting:.2f}"])
            svc.log(f"store #{repeat + 1}: {store_s:.2f} s (load {svc.load_average()})")
        svc.dispose_engine(url)
    print(f"\n{args.runs:,} runs accepted and stored in-process on PostgreSQL (load {svc.load_average()}):\n")
    print(svc.table(["submission", "check + accept s", "store s", "waiting on PostgreSQL s", "in Python s"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
