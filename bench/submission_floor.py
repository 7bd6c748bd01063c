#!/usr/bin/env python
"""The floor of storing a 100,000-run grid synchronously in PostgreSQL (issue 20), set-based.

Nothing of lo-bench runs here: tables shaped like ``runs`` (no configuration JSON) and
``experiment_runs``, with their indexes, in a throw-away database. The grid of ``bench/service_submit.py``
(five axes of ten values: 100,000 points on one sequence) is made in SQL: a cross join of axis tables,
each point's configuration text joined from its section parts, its configuration key and run key hashed
by ``sha256()`` in SQL, then the runs and the members inserted with ``INSERT .. SELECT``. Python sends
only the axes and the ~1,100 distinct section parts. It prints each statement's time per repeat.

If this alone takes more than 2 s, no synchronous submission of 100,000 runs answers in 2 s on this
machine, however it is written: that is why large specs are stored by the scheduler.

    python bench/submission_floor.py [--repeats 2]
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _service as svc

SECTION_BYTES = 280  # a lo_core section's JSON is ~280 bytes: 1.4 KB over five sections


def schema(cur) -> None:
    cur.execute("""CREATE TABLE runs (id serial PRIMARY KEY, key varchar(64) UNIQUE, pipeline varchar(32),
      config_key varchar(64), sequence varchar(200), dataset varchar(100), sequence_digest varchar(64), scans int,
      sequence_scans int, algorithm_version varchar(64), state varchar(16), attempts int, enqueues int,
      worker varchar(200), created_at timestamptz, started_at timestamptz, heartbeat_at timestamptz,
      finished_at timestamptz, scans_done int, failed_scans int, seconds float, scan_median_ms float, error text,
      traceback text)""")
    cur.execute("CREATE INDEX ON runs (config_key)")
    cur.execute("CREATE INDEX ON runs (state)")
    cur.execute("""CREATE TABLE experiment_runs (experiment_id int, variant varchar(500), sequence varchar(200),
      point json, run_id int, PRIMARY KEY (experiment_id, variant, sequence))""")
    cur.execute("CREATE INDEX ON experiment_runs (run_id)")
    cur.execute("CREATE TABLE configurations (config_key varchar(64) PRIMARY KEY, pipeline varchar(32), parts int[])")
    cur.execute("CREATE TABLE config_parts (id serial PRIMARY KEY, section varchar(32), body text, "
                "digest varchar(64) UNIQUE)")


def one_submission(cur, rep: int) -> dict[str, float]:
    times, last = {}, time.perf_counter()

    def lap(name: str) -> None:
        nonlocal last
        now = time.perf_counter()
        times[name], last = now - last, now

    names = ["registration.epsilon", "registration.robust_scale", "registration.max_iterations",
             "features.max_planar", "features.max_edge"]
    cur.execute("CREATE TEMP TABLE axis_labels (axis int, idx int, label text) ON COMMIT DROP")
    with cur.copy("COPY axis_labels FROM STDIN") as copy:
        for a, name in enumerate(names):
            for i in range(10):
                copy.write_row((a, i, f"{name}={i * 0.1 + rep:.1f}"))
    with cur.copy("COPY config_parts (section, body, digest) FROM STDIN") as copy:
        for section, count in (("registration", 1000), ("features", 100), ("preprocess", 1), ("dewarp", 1),
                               ("initialization", 1)):
            for k in range(count):
                copy.write_row((section, "x" * SECTION_BYTES + f"{k}.{rep}",
                                hashlib.sha256(f"{section}{k}{rep}".encode()).hexdigest()))
    cur.execute("SELECT section, min(id) FROM config_parts WHERE body LIKE %s GROUP BY section", (f"%.{rep}",))
    first_part = dict(cur.fetchall())
    lap("axes and parts (COPY)")
    cur.execute("""CREATE TEMP TABLE points ON COMMIT DROP AS
      SELECT a0.idx * 100 + a1.idx * 10 + a2.idx AS registration, a3.idx * 10 + a4.idx AS features,
             concat_ws(',', a0.label, a1.label, a2.label, a3.label, a4.label) AS variant,
             json_build_object('e', a0.label, 'r', a1.label, 'm', a2.label, 'p', a3.label, 'd', a4.label) AS point
      FROM axis_labels a0, axis_labels a1, axis_labels a2, axis_labels a3, axis_labels a4
      WHERE a0.axis = 0 AND a1.axis = 1 AND a2.axis = 2 AND a3.axis = 3 AND a4.axis = 4""")
    lap("grid points (cross join)")
    cur.execute("""CREATE TEMP TABLE configured ON COMMIT DROP AS
      SELECT variant, point, params, encode(sha256(convert_to('lo_core|' || params, 'UTF8')), 'hex') AS config_key
      FROM (SELECT variant, point, '{"preprocess":' || pp.body || ',"features":' || f.body || ',"registration":'
                   || r.body || '}' AS params
            FROM points JOIN config_parts r ON r.id = %s + points.registration
                        JOIN config_parts f ON f.id = %s + points.features
                        JOIN config_parts pp ON pp.id = %s) joined""",
                (first_part["registration"], first_part["features"], first_part["preprocess"]))
    lap("configurations joined and hashed")
    cur.execute("""CREATE TEMP TABLE incoming ON COMMIT DROP AS SELECT variant, point, config_key,
      'synthetic_short/forest_trail_atv_vlp16' AS sequence,
      encode(sha256(convert_to('lo_core|1.0|' || params || '|synthetic_short/forest_trail_atv_vlp16|d|40|0.2',
                               'UTF8')), 'hex') AS key FROM configured""")
    lap("run keys hashed")
    cur.execute("INSERT INTO configurations SELECT DISTINCT ON (config_key) config_key, 'lo_core', ARRAY[1, 2, 3] "
                "FROM configured ORDER BY config_key ON CONFLICT DO NOTHING")
    lap("configurations inserted")
    cur.execute("""INSERT INTO runs (key, pipeline, config_key, sequence, dataset, sequence_digest, scans,
      sequence_scans, algorithm_version, state, attempts, enqueues, scans_done, created_at)
      SELECT DISTINCT ON (key) key, 'lo_core', config_key, sequence, 'x', repeat('d', 64), 40, 150, '0.2.0',
             'queued', 0, 1, 0, now() FROM incoming ORDER BY key ON CONFLICT (key) DO NOTHING""")
    lap("runs inserted")
    cur.execute("INSERT INTO experiment_runs SELECT %s, variant, incoming.sequence, point, runs.id FROM incoming "
                "JOIN runs USING (key)", (rep,))
    lap("members inserted")
    cur.connection.commit()
    lap("commit")
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2, help="submissions of new runs, one after another")
    args = parser.parse_args(argv)
    import psycopg

    with svc.postgres_database("lobench_floor") as url:
        with psycopg.connect(url.replace("postgresql+psycopg", "postgresql")) as connection:
            cur = connection.cursor()
            schema(cur)
            connection.commit()
            results = [one_submission(cur, rep) for rep in range(args.repeats)]
    parts = list(results[0])
    rows = [[part, *(f"{r[part]:.2f}" for r in results)] for part in parts]
    rows.append(["total", *(f"{sum(r.values()):.2f}" for r in results)])
    print(f"\n100,000 runs stored set-based (load {svc.load_average()}):\n")
    print(svc.table(["part", *(f"#{i + 1} s" for i in range(args.repeats))], rows))
    best = min(sum(r.values()) for r in results)
    return svc.verdict("a synchronous set-based store of 100,000 runs fits in 2 s", best < 2.0, f"best {best:.2f} s")


if __name__ == "__main__":
    sys.exit(main())
