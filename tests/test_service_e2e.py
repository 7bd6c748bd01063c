"""End to end with real processes: the API server and a Celery worker on PostgreSQL and Redis.

A spec goes in over HTTP; the answers of the ablation and leaderboard endpoints are
checked against runs computed directly in this process.
"""

from __future__ import annotations

import threading

import httpx
import pytest
from sqlalchemy import func, select

from lo_core.catalogue import open_sequence
from lo_core.metrics import evaluate_metrics, percent_change
from lo_core.run import compute_run
from lo_core.trajectory_files import read_trajectory
from service.ablation import expand, parse_spec
from service.core.db import session_factory
from service.models import Run
from test_pipelines import evalio_names, needs_evalio
from tests.service_processes import api_server, lobench, process, service_env, wait_for

SEQ = "synthetic_short/forest_trail_atv_vlp16"
#: a worker that is also the scheduler's consumer (a small deployment): it publishes a submission's runs,
#: then computes them
WORKER = ["worker", "--queues", "lobench,lobench.control", "--concurrency", "1"]
SPEC = {"name": "e2e", "sequences": [SEQ], "scans": 12, "metrics": ["ate_trans_m", "rte_trans_m@5"],
        "grid": {"method": {"base": {"dewarp.method": "none"}, "imu": {"dewarp.method": "imu"},
                            "kiss": {"pipeline": "kiss_icp"}}},
        "baseline": {"method": "base"}}


@pytest.fixture
def service(postgres_url, redis_url, tmp_path):
    env = service_env(postgres_url, redis_url, tmp_path / "cache")
    with api_server(env, tmp_path / "api.log") as base:
        created = lobench("token", "create", "e2e", env=env)
        assert created.returncode == 0, created.stderr
        yield {"base": f"{base}/api/v1", "env": env, "tmp": tmp_path, "db": postgres_url,
               "auth": {"Authorization": f"Bearer {created.stdout.strip()}"}}


def test_spec_over_http_computed_by_a_celery_worker(service):
    base, auth = service["base"], service["auth"]
    response = httpx.post(f"{base}/experiments", json=SPEC, headers=auth, timeout=60)
    assert response.status_code == 201, response.text
    experiment = response.json()
    assert experiment["runs"] == 3 and experiment["already_known"] == 0

    with process(WORKER, service["env"], service["tmp"] / "worker.log"):
        def finished():
            progress = httpx.get(f"{base}/experiments/{experiment['id']}", timeout=10).json()["progress"]
            return progress if progress["done"] + progress["failed"] == progress["total"] else None

        progress = wait_for(finished, 300, "the worker to finish the experiment")
    assert progress["done"] == 3, (service["tmp"] / "worker.log").read_text()[-3000:]

    # the same runs, computed here directly
    sequence = open_sequence(SEQ)
    direct = {}
    for planned in expand(parse_spec(SPEC), 10):
        run, _ = compute_run(sequence, planned.definition.run_spec(scans=12))
        direct[planned.point["method"]] = evaluate_metrics(run.trajectory, sequence.ground_truth(), windows=["5", "7"])

    ablation = httpx.get(f"{base}/experiments/{experiment['id']}/ablation", timeout=10).json()
    assert ablation["metric"] == "ate_trans_m"
    entries = {e["point"]["method"]: e for e in ablation["entries"]}
    for method, metrics in direct.items():
        assert entries[method]["value"] == pytest.approx(metrics["ate_trans_m"], rel=1e-9)
    assert entries["imu"]["percent_change"] == pytest.approx(
        percent_change(direct["imu"]["ate_trans_m"], direct["base"]["ate_trans_m"]), rel=1e-9)
    other = httpx.get(f"{base}/experiments/{experiment['id']}/ablation", params={"metric": "rte_trans_m@5"}).json()
    assert other["entries"][0]["value"] == pytest.approx(direct[other["entries"][0]["point"]["method"]]["rte_trans_m@5"])

    board = httpx.get(f"{base}/leaderboard", params={"metric": "ate_trans_m"}, timeout=10).json()
    order = sorted(direct, key=lambda m: direct[m]["ate_trans_m"])
    expected_labels = {"base": "lo_core (paper base case)", "imu": "lo_core dewarp.method=imu",
                       "kiss": "kiss_icp (defaults)"}
    assert [e["label"] for e in board["entries"]] == [expected_labels[m] for m in order]

    run_id = entries["imu"]["run_id"]
    run = httpx.get(f"{base}/runs/{run_id}", timeout=10).json()
    assert run["state"] == "done" and run["attempts"] == 1 and run["scans_done"] == 12
    csv = httpx.get(f"{base}/runs/{run_id}/trajectory", timeout=10)
    path = service["tmp"] / "run.csv"
    path.write_text(csv.text)
    assert len(read_trajectory(path)) == 12
    tum = httpx.get(f"{base}/runs/{run_id}/trajectory", params={"format": "tum"}, timeout=10).text
    assert len(tum.strip().splitlines()) == 12
    scans = httpx.get(f"{base}/runs/{run_id}/scans", timeout=10).json()
    assert len(scans["iterations"]) == 12 and scans["ok"][0] is True

    # a later spec asks for a window these finished runs were computed without: the scheduler's queue
    # adds it from their stored trajectories, and nothing is computed again
    later = httpx.post(f"{base}/experiments", json={**SPEC, "name": "later", "metrics": ["rte_trans_m@7"]},
                       headers=auth, timeout=60).json()
    assert later["already_known"] == 3

    def added():
        found = httpx.get(f"{base}/experiments/{later['id']}/ablation", params={"metric": "rte_trans_m@7"},
                          timeout=10).json()["entries"]
        return found if found and all(e["value"] is not None for e in found) else None

    with process(["worker", "--queues", "lobench.control", "--concurrency", "1"], service["env"],
                 service["tmp"] / "control.log"):
        late = wait_for(added, 120, "the metrics task to add the window")
    for entry in late:
        assert entry["value"] == pytest.approx(direct[entry["point"]["method"]]["rte_trans_m@7"], rel=1e-9)
    assert httpx.get(f"{base}/runs/{run_id}", timeout=10).json()["attempts"] == 1


@needs_evalio
def test_every_evalio_pipeline_through_a_celery_worker(service):
    """One spec whose pipeline axis names every compiled pipeline: each computed by a worker (in a process
    of its own), each on the leaderboard under its name, one of them checked against a direct run."""
    names = evalio_names()
    base, auth = service["base"], service["auth"]
    listed = httpx.get(f"{base}/pipelines", timeout=30).json()
    assert {p["name"] for p in listed["pipelines"]} >= {"lo_core", "kiss_icp", *names}
    spec = {"name": "compiled", "sequences": [SEQ], "scans": 6, "metrics": ["ate_trans_m"],
            "grid": {"pipeline": names}, "base": {"evalio/genz.voxel_size": 0.5}}
    response = httpx.post(f"{base}/experiments", json=spec, headers=auth, timeout=60)
    assert response.status_code == 201, response.text
    experiment = response.json()
    with process(WORKER, service["env"], service["tmp"] / "worker.log"):
        def finished():
            progress = httpx.get(f"{base}/experiments/{experiment['id']}", timeout=10).json()["progress"]
            return progress if progress["done"] + progress["failed"] == progress["total"] else None

        progress = wait_for(finished, 300, "the worker to finish the compiled pipelines")
    assert progress["done"] == len(names), (service["tmp"] / "worker.log").read_text()[-3000:]
    ablation = httpx.get(f"{base}/experiments/{experiment['id']}/ablation", timeout=10).json()
    entries = {e["point"]["pipeline"]: e for e in ablation["entries"]}
    assert set(entries) == set(names)
    run = httpx.get(f"{base}/runs/{entries['evalio/genz']['run_id']}", timeout=10).json()
    assert run["params"]["voxel_size"] == 0.5 and run["scans_done"] == 6

    planned = next(p for p in expand(parse_spec(spec), 100) if p.definition.pipeline == "evalio/kiss")
    direct, _ = compute_run(open_sequence(SEQ), planned.definition.run_spec(scans=6))
    ate = evaluate_metrics(direct.trajectory, open_sequence(SEQ).ground_truth(), windows=[])["ate_trans_m"]
    assert entries["evalio/kiss"]["value"] == pytest.approx(ate, rel=1e-9)
    board = httpx.get(f"{base}/leaderboard", params={"metric": "ate_trans_m"}, timeout=10).json()
    labels = {e["label"] for e in board["entries"]}
    assert {"evalio/loam (defaults)", "evalio/genz voxel_size=0.5"} <= labels


def test_submit_wait_says_when_no_worker_comes_and_ends_with_the_table_and_the_dashboard(service, tmp_path):
    import subprocess
    import sys

    spec = tmp_path / "spec.yaml"
    spec.write_text(f"name: waited\nsequences: [{SEQ}]\nscans: 6\nmetrics: [ate_trans_m]\n")
    token = service["auth"]["Authorization"].split()[1]
    url = service["base"].removesuffix("/api/v1")
    log = tmp_path / "submit.log"
    with log.open("w") as out:
        submitting = subprocess.Popen([sys.executable, "-m", "service.cli", "submit", str(spec), "--url", url,
                                       "--token", token, "--wait"], env=service["env"], stdout=out,
                                      stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: "no worker has started a run in 10 s" in log.read_text(), 60, "the no-worker hint")
        with process(WORKER, service["env"], tmp_path / "worker.log"):
            submitting.wait(timeout=300)
    finally:
        if submitting.poll() is None:
            submitting.kill()
    text = log.read_text()
    assert submitting.returncode == 0, text
    assert "1 done, 0 failed, 0 cancelled of 1" in text and "ate_trans_m per sequence" in text
    assert f"dashboard: {url}/experiments/" in text
    assert "{" not in text.splitlines()[-1]  # no raw JSON at the end


def test_concurrent_identical_submissions_make_one_set_of_runs(service):
    base, auth = service["base"], service["auth"]
    spec = {**SPEC, "grid": {"registration.max_iterations": list(range(1, 31))}, "baseline": {}}
    answers = []

    def client():
        answers.append(httpx.post(f"{base}/experiments", json=spec, headers=auth, timeout=60))

    threads = [threading.Thread(target=client) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [a.status_code for a in answers] == [201] * 4
    with session_factory(service["db"])() as s:
        assert s.scalar(select(func.count()).select_from(Run)) == 30


def test_errors_are_json_with_a_message(service):
    base, auth = service["base"], service["auth"]
    assert httpx.post(f"{base}/experiments", json=SPEC).status_code == 401
    assert httpx.post(f"{base}/experiments", json=SPEC, headers={"Authorization": "Bearer nope"}).status_code == 401
    bad = httpx.post(f"{base}/experiments", json={**SPEC, "grid": {"registration.epsilon": [3]}, "baseline": {}}, headers=auth)
    assert bad.status_code == 422 and bad.json()["field"] == "registration.epsilon"
    assert "less than or equal to 1" in bad.json()["message"]
    missing = httpx.get(f"{base}/runs/999999")
    assert missing.status_code == 404 and missing.json()["message"] == "no run 999999"
    assert httpx.get(f"{base}/experiments/999999/ablation").status_code == 404
    unknown = httpx.get(f"{base}/leaderboard", params={"metric": "speed"})
    assert unknown.status_code == 422 and "unknown metric" in unknown.json()["message"]
    assert unknown.json()["field"] == "metric"
    too_big = httpx.post(f"{base}/experiments", content=b"{" + b" " * 2_000_000 + b"}", headers=auth)
    assert too_big.status_code == 413
    assert httpx.get(f"{base}/health").json() == {"status": "ok", "database": True, "broker": True}
    sequences = httpx.get(f"{base}/sequences").json()
    assert {"name": SEQ, "dataset": "synthetic_short"} in sequences
    schema = httpx.get(f"{base}/config-schema").json()
    assert "rte_trans_m@10s" in schema["metrics"] and "properties" in schema["ablation_spec"]
