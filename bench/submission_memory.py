#!/usr/bin/env python
"""Claim: on PostgreSQL a submission's memory stays bounded (issue 20): streamed, a 100,000-run
submission's peak grows by under a fifth of what holding its planned runs costs (the runs stream into
the COPY as they are expanded, ``ablation.planned_runs``, and the keys and ids stay in the database).

Each measurement is a fresh process on a throw-away PostgreSQL database: it parses a ``--runs``-run spec
(the grid of ``bench/service_submit.py``) and stores it with ``crud.submit_experiment`` in one of two ways:

* ``streamed``: ``planned_runs(spec)`` handed straight to the store, as the API does;
* ``listed``: ``expand(spec)`` first, the whole list of planned runs held, then stored (the way
  before streaming; the SQLite path still does it).

It reports the wall time and the growth of the process' peak resident memory over the store
(``VmHWM``, reset to the resident size just before), for 10,000 and ``--runs`` runs, so the growth
per run shows.

    python bench/submission_memory.py                   # 10,000 and 100,000 runs, ~2 min on 2 cores

Exits 1 if the streamed store's peak grows by more than a fifth of the listed one's at the largest size.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _service as svc

MODES = ("streamed", "listed")


def measure(database_url: str, runs: int, mode: str) -> dict:
    """In this process: store a ``runs``-run spec ``mode``'s way; seconds and peak RSS growth (MB). Each
    (size, mode) has its own ``min_associations``, so every store is of new runs."""
    from service import crud
    from service.ablation import expand, parse_spec, planned_runs
    from service.core.db import session_factory
    from service_submit import spec

    parsed = parse_spec(spec(f"memory-{mode}-{runs}", len(str(runs)) - 1, 300 + 2 * len(str(runs)) + MODES.index(mode)))
    sessions = session_factory(database_url)
    expand(parse_spec(spec("warm", 1, 10)), 10)  # imports and the sequence's digest, outside the measurement
    with sessions() as session:
        before = _reset_peak_kb()
        start = time.perf_counter()
        planned = planned_runs(parsed, runs) if mode == "streamed" else expand(parsed, runs)
        submission = crud.submit_experiment(session, parsed, planned)
        seconds = time.perf_counter() - start
        after = _status_kb("VmHWM")
    if (submission.runs, submission.already_known) != (runs, 0):
        raise RuntimeError(f"{mode} {runs}: {submission.runs} runs, {submission.already_known} known")
    return {"seconds": seconds, "peak_mb": (after - before) / 1024.0}


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith(field + ":"))


def _reset_peak_kb() -> int:
    """The resident size now, with the peak (``VmHWM``) reset to it (Linux: ``clear_refs`` 5): a peak
    reached earlier (imports, the warm-up) would otherwise hide growth below it."""
    with open("/proc/self/clear_refs", "w") as refs:
        refs.write("5")
    return _status_kb("VmRSS")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=100_000, choices=[10 ** k for k in range(4, 6)],
                        help="the largest grid (10,000 is always measured too)")
    parser.add_argument("--child", nargs=3, metavar=("URL", "RUNS", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        url, runs, mode = args.child
        print(json.dumps(measure(url, int(runs), mode)))
        return 0
    sizes = sorted({10_000, args.runs})
    rows, results = [], {}
    with svc.postgres_database() as database_url:
        from service.core.db import upgrade

        upgrade(database_url)
        svc.dispose_engine(database_url)
        for runs in sizes:
            for mode in MODES:
                out = subprocess.run([sys.executable, __file__, "--child", database_url, str(runs), mode],
                                     check=True, capture_output=True, text=True, env=os.environ.copy())
                r = results[runs, mode] = json.loads(out.stdout.strip().splitlines()[-1])
                svc.log(f"{mode} {runs:,}: {r['seconds']:.2f} s, peak +{r['peak_mb']:.0f} MB")
                rows.append([f"{runs:,}", mode, f"{r['seconds']:.2f}", f"{r['peak_mb']:.0f}",
                             f"{r['peak_mb'] * 1024 * 1024 / runs:.0f}"])
    print(f"\nstoring a submission on PostgreSQL, one fresh process each ({os.cpu_count()} cores, "
          f"load {svc.load_average()})\n")
    print(svc.table(["runs", "planned runs", "expand + store s", "peak RSS growth MB", "bytes per run"], rows))
    streamed, listed = results[sizes[-1], "streamed"]["peak_mb"], results[sizes[-1], "listed"]["peak_mb"]
    return svc.verdict(f"streamed, a {sizes[-1]:,}-run submission's peak grows by under a fifth of the listed one's",
                       streamed < listed / 5,
                       f"peak +{streamed:.0f} MB streamed, +{listed:.0f} MB listed")


if __name__ == "__main__":
    sys.exit(main())
