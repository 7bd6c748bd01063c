"""``lobench run``: a spec on local processes into SQLite, resumable, equal to direct runs."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml
from sqlalchemy import select

from lo_core.catalogue import open_sequence
from lo_core.metrics import evaluate_metrics
from lo_core.run import compute_run
from service.ablation import expand, parse_spec
from service.core.db import session_factory
from service.models import Metric, Run, RunState

SPEC = {"name": "local", "sequences": ["synthetic_short/forest_trail_atv_vlp16"], "scans": 8,
        "metrics": ["ate_trans_m"], "grid": {"initialization.method": ["ground_truth", "constant_velocity"]},
        "baseline": {"initialization.method": "ground_truth"}}


def lobench(*args, env=None):
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "200", **(env or {})}, timeout=600)


def test_run_spec_locally_then_resume(tmp_path):
    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(SPEC))
    url = f"sqlite:///{tmp_path / 'results' / 'lobench.db'}"
    first = lobench("run", str(spec_file), "--workers", "2", "--database", url, "--quiet")
    assert first.returncode == 0, first.stderr
    assert "2 runs (0 already known)" in first.stdout
    assert "percent change in ate_trans_m" in first.stdout and "leaderboard" in first.stdout

    with session_factory(url)() as s:
        runs = s.scalars(select(Run).order_by(Run.id)).all()
        assert [r.state for r in runs] == [RunState.done, RunState.done]
        stored = {r.params["initialization"]["method"]: s.scalar(
            select(Metric.value).where(Metric.run_id == r.id, Metric.name == "ate_trans_m")) for r in runs}
        finished = [r.finished_at for r in runs]
    sequence = open_sequence(SPEC["sequences"][0])
    for planned in expand(parse_spec(SPEC), 10):
        direct, _ = compute_run(sequence, planned.definition.run_spec(scans=8))
        expected = evaluate_metrics(direct.trajectory, sequence.ground_truth())["ate_trans_m"]
        assert stored[planned.point["initialization.method"]] == pytest.approx(expected, rel=1e-9)

    again = lobench("run", str(spec_file), "--database", url, "--quiet")
    assert again.returncode == 0, again.stderr
    assert "2 runs (2 already known)" in again.stdout
    with session_factory(url)() as s:
        assert [r.finished_at for r in s.scalars(select(Run).order_by(Run.id))] == finished  # nothing recomputed

    # a window the finished runs lack is added from their trajectories, again without recomputing
    spec_file.write_text(yaml.safe_dump({**SPEC, "metrics": ["rte_trans_m@3"]}))
    windowed = lobench("run", str(spec_file), "--database", url, "--quiet")
    assert windowed.returncode == 0, windowed.stderr
    assert "percent change in rte_trans_m@3" in windowed.stdout
    with session_factory(url)() as s:
        assert [r.finished_at for r in s.scalars(select(Run).order_by(Run.id))] == finished
        values = s.scalars(select(Metric.value).where(Metric.name == "rte_trans_m@3")).all()
    assert len(values) == 2 and all(v is not None and v > 0 for v in values)


def test_bad_spec_fails_clearly_and_creates_nothing(tmp_path):
    spec_file = tmp_path / "bad.yaml"
    spec_file.write_text(yaml.safe_dump({**SPEC, "grid": {"registration.epsilon": [0.0, 7.0]}}))
    db = tmp_path / "results" / "lobench.db"
    result = lobench("run", str(spec_file), "--database", f"sqlite:///{db}")
    assert result.returncode != 0
    assert "bad.yaml" in result.stderr and "registration.epsilon" in result.stderr
    assert not db.exists()


def test_a_spec_file_with_a_key_twice_is_refused_naming_its_line(tmp_path):
    """YAML keeps the last of two equal keys: the first grid would silently not run."""
    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(SPEC) + "grid: {features.curvature: [loam]}\n")
    done = lobench("run", str(spec_file), "--database", f"sqlite:///{tmp_path / 'db.sqlite'}", "--quiet")
    lines = len(yaml.safe_dump(SPEC).splitlines()) + 1
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"spec.yaml: line {lines}: the key 'grid' appears twice in one mapping" in done.stderr
    assert not (tmp_path / "db.sqlite").exists()


def test_a_run_before_its_first_scan_says_it_is_opening_its_sequence(tmp_path):
    """It sat at '0/N running' while its twin rendered, saying nothing (issue 17)."""
    from rich.progress import Progress

    from service import crud
    from service.core.db import upgrade
    from service.local_runner import _refresh

    url = f"sqlite:///{tmp_path / 'db.sqlite'}"
    upgrade(url)
    sessions = session_factory(url)
    spec = parse_spec(SPEC)
    with sessions() as s:
        (first, _), (second, _) = crud.submit_experiment(s, spec, expand(spec, 10)).to_enqueue
        crud.claim_run(s, first, "here")
        crud.claim_run(s, second, "here")
        crud.heartbeat(s, second, "here", 3)
    with Progress(disable=True) as progress:
        bars = {rid: progress.add_task(str(rid), total=8, state="queued", visible=False) for rid in (first, second)}
        _refresh(progress, bars, sessions)
        tasks = {t.id: t for t in progress.tasks}
    assert tasks[bars[first]].fields["state"] == "opening the sequence" and tasks[bars[first]].visible
    assert tasks[bars[second]].fields["state"] == "running" and tasks[bars[second]].completed == 3
