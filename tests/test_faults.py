"""The faults the service survives, made real: a worker killed with SIGKILL, Redis killed and
restarted, PostgreSQL unreachable, runs on a corrupt bag and on files that went missing, a cancel.

One service for the module: PostgreSQL reached through a proxy the tests can cut, a private Redis
they can kill, the API server, the scheduler and one worker. Heartbeats, the reconciler and its
grace are set short (see SETTINGS) so a lost run is noticed in seconds. docs/reliability.md points
here for each promise.
"""

from __future__ import annotations

import re
import shutil
import signal
import time
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from rosbags.rosbag1 import Reader
from sqlalchemy.engine import make_url

from conftest import rendered
from lo_core.datasets import DATASETS
from lo_core.metrics import ATE_METRICS, RTE_METRICS, STANDARD_WINDOWS, metric_name, parse_window
from lo_core.se3 import poses_to_tq
from lo_core.sources.bag_writer import OUSTER_CLOUD_TOPIC, write_bag
from lo_core.types import NS_PER_S
from service import crud
from service.ablation import expand, parse_spec
from service.core.config import Settings
from service.core.db import session_factory, upgrade
from service.jobs import execute_run
from service.models import Experiment, Run, RunState
from conftest import scratch_database
from tests.faults import RedisServer, Service, TcpProxy, service, stored_results
from tests.service_processes import wait_for

SETTINGS = {
    "LOBENCH_HEARTBEAT_S": "0.2",
    "LOBENCH_HEARTBEAT_TIMEOUT_S": "6",  # longer than the database outage below, or its runs would start over
    "LOBENCH_RECONCILE_EVERY_S": "1",
    "LOBENCH_ENQUEUE_GRACE_S": "2",
    "LOBENCH_MAX_ATTEMPTS": "3",
}
#: what every completed run stores: the ATE pair and the RTE pair at every standard window
STANDARD_METRICS = {*ATE_METRICS, *(metric_name(m, parse_window(w).label) for w in STANDARD_WINDOWS
                                    for m in RTE_METRICS)}
FINISH_S = 90


def spec(name: str, sequence: str, scans: int, sectors: list[int]) -> dict:
    return {"name": name, "sequences": [sequence], "scans": scans, "grid": {"features.sectors": sectors}}


@dataclass
class Faults:
    service: Service
    broker: RedisServer
    #: the proxy the service reaches PostgreSQL through
    database: TcpProxy
    #: LOBENCH_DATA of the service's processes
    data: Path


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    data, evalio = tmp / "data", tmp / "evalio"
    data.mkdir()
    evalio.mkdir()
    with scratch_database() as url, closing(RedisServer(tmp / "redis")) as broker, closing(TcpProxy()) as proxy:
        through_proxy = make_url(url).set(port=proxy.port).render_as_string(hide_password=False)
        with service(tmp / "logs", through_proxy, broker.url, direct_database_url=url, LOBENCH_DATA=str(data),
                     EVALIO_DATA=str(evalio), **SETTINGS) as running:
            yield Faults(running, broker, proxy, data)


def assert_stored_once(faults: Faults, run: Run) -> None:
    names, artifacts, counted, alike = stored_results(faults.service.sessions, run)
    assert names == STANDARD_METRICS, f"run {run.id}"
    assert artifacts == 1, f"run {run.id}"
    assert counted == alike, f"run {run.id}: the leaderboard counts {counted} runs like it, there are {alike}"


def write_newer_college_2021(root: Path, sequences: list[str], scans: int) -> dict[str, Path]:
    """Newer College 2021 sequences laid out as the dataset ships them, from simulated OS1-64 sweeps
    (one bag and the ground-truth CSV each); returns each sequence's bag."""
    definition = DATASETS["newer_college_2021"]
    sim = rendered("synthetic_short/campus_handheld_os1_64", scans)
    exported = write_bag(sim, root / "export", limit=scans, storage="ros1") / "recording.bag"
    truth = sim.ground_truth().right_multiplied(definition.setup.imu_T_gt)
    csv = "#sec,nsec,x,y,z,qx,qy,qz,qw\n" + "".join(
        f"{s // NS_PER_S},{s % NS_PER_S},{','.join(map(repr, tq))}\n"
        for s, tq in zip(truth.stamps_ns.tolist(), poses_to_tq(truth.poses).tolist()))
    bags = {}
    for name in sequences:
        files = definition.sequences[name]
        folder = root / definition.name / name
        folder.mkdir(parents=True)
        (folder / files.ground_truth).write_text(csv)
        bags[name] = shutil.copyfile(exported, folder / files.bags[0])
    return bags


def corrupt_cloud(bag: Path, k: int) -> None:
    """Overwrite the record header of the bag's ``k``-th cloud: the bag opens, and reading stops there."""
    with Reader(bag) as reader:
        cloud = next(c for c in reader.connections if c.topic == OUSTER_CLOUD_TOPIC)
        entry = reader.indexes[cloud.id][k]
        where = reader.chunks[entry.chunk_pos].datapos + entry.offset
    with open(bag, "r+b") as f:
        f.seek(where)
        f.write(b"\xff" * 16)


def test_failing_runs_are_failed_with_their_message_and_the_others_finish(faults):
    svc = faults.service
    svc.stop_worker()  # the files change after submission, before any worker reaches the runs
    bags = write_newer_college_2021(faults.data, ["quad_easy", "quad_medium", "quad_hard"], scans=6)
    corrupt_cloud(bags["quad_easy"], 5)  # past the five clouds opening a bag reads
    experiment = svc.submit({"name": "failures", "scans": 6, "sequences": [
        "synthetic_short/campus_handheld_os1_64", "newer_college_2021/quad_easy",
        "newer_college_2021/quad_medium", "newer_college_2021/quad_hard"]})
    bags["quad_medium"].unlink()
    svc.worker()

    runs = {r.sequence: r for r in svc.wait_until_finished(experiment, FINISH_S)}
    corrupt, missing = runs["newer_college_2021/quad_easy"], runs["newer_college_2021/quad_medium"]
    assert corrupt.state == RunState.failed, corrupt.error
    assert corrupt.error.startswith(f"BagFormatError: {bags['quad_easy']}: topic {OUSTER_CLOUD_TOPIC}, message 5: "
                                    "cannot read the bag (truncated or corrupt?)"), corrupt.error
    assert missing.state == RunState.failed, missing.error
    assert missing.error.startswith(f"DatasetFilesMissing: {bags['quad_medium'].parent}: sequence "
                                    f"newer_college_2021/quad_medium is missing {bags['quad_medium'].name}")
    assert corrupt.traceback and missing.traceback and corrupt.attempts == missing.attempts == 1
    for name in ("synthetic_short/campus_handheld_os1_64", "newer_college_2021/quad_hard"):
        assert runs[name].state == RunState.done and runs[name].scans_done == 6, runs[name].error
        assert_stored_once(faults, runs[name])

    shown = httpx.get(f"{svc.base}/experiments/{experiment}", timeout=10).json()
    assert {k: shown["progress"][k] for k in ("done", "failed", "total")} == {"done": 2, "failed": 2, "total": 4}
    assert {r["sequence"]: r["error"] for r in shown["runs"] if r["state"] == "failed"} == {
        corrupt.sequence: corrupt.error, missing.sequence: missing.error}

    # the files put back and the sequence submitted again: its failed run is retried, and finishes
    shutil.copyfile(bags["quad_hard"], bags["quad_medium"])
    (retried,) = svc.wait_until_finished(svc.submit(
        {"name": "files back", "scans": 6, "sequences": ["newer_college_2021/quad_medium"]}), FINISH_S)
    assert (retried.id, retried.state, retried.attempts, retried.error) == (missing.id, RunState.done, 1, None)
    assert_stored_once(faults, retried)


def test_workers_killed_mid_run_their_runs_are_finished_once_by_another(faults):
    svc = faults.service
    experiment = svc.submit(spec("sigkill", "synthetic_short/indoor_handheld_xt32", 15, [4, 6]))
    svc.worker()

    def killed_mid_run(run_id: int) -> None:
        with svc.sessions() as s:
            run = s.get(Run, run_id)
            assert run.state == RunState.running and 2 <= run.scans_done < 15, f"run {run_id}: the kill came too late"

    first = svc.wait_until_running(experiment, scans_done=2)
    svc.kill_pool_process()  # the computing process dies; the worker takes the next run with a new one
    killed_mid_run(first.id)
    second = svc.wait_until_running(experiment, scans_done=2, besides=(first.id,))
    svc.stop_worker(signal.SIGKILL)  # now the whole worker
    killed_mid_run(second.id)
    svc.worker()  # a fresh worker; the reconciler hands it each run once its heartbeat has expired

    runs = svc.wait_until_finished(experiment, FINISH_S)
    assert [r.state for r in runs] == [RunState.done, RunState.done], svc.worker_log()[-3000:]
    assert {r.id for r in runs} == {first.id, second.id}
    for run in runs:
        assert (run.attempts, run.scans_done) == (2, 15) and run.enqueues >= 2  # sent again by the reconciler
        assert_stored_once(faults, run)


def test_cancel_queued_runs_never_start_and_the_running_one_stops(faults):
    svc = faults.service
    experiment = svc.submit(spec("cancel", "synthetic_short/campus_backpack_qt64", 15, [4, 6, 8]))
    svc.worker()
    running = svc.wait_until_running(experiment, scans_done=1)
    answer = httpx.post(f"{svc.base}/experiments/{experiment}/cancel", headers=svc.auth, timeout=10)
    assert answer.status_code == 200 and answer.json()["cancelled_runs"] == 3, answer.text

    ids = [r.id for r in svc.runs(experiment)]
    expected = {rid: "cancelled" if rid == running.id else "skipped" for rid in ids}

    def task_outcomes():
        found = dict(re.findall(r"Task lobench\.run\[run-(\d+)-1\] succeeded in [0-9.]+s: '(\w+)'", svc.worker_log()))
        outcomes = {rid: found.get(str(rid)) for rid in ids}
        return outcomes if None not in outcomes.values() else None

    assert wait_for(task_outcomes, 30, "the worker to stop the run and skip the others") == expected
    for run in svc.runs(experiment):
        assert run.state == RunState.cancelled
        if run.id == running.id:
            assert run.attempts == 1 and 1 <= run.scans_done < 15
        else:
            assert run.attempts == 0 and run.started_at is None  # never started
        assert stored_results(svc.sessions, run)[:2] == (set(), 0)


def test_cancelled_run_stops_at_its_next_scan(postgres_url):
    """In process, with heartbeats far apart: the cancel is seen before the next scan, not the next beat."""
    upgrade(postgres_url)
    sessions = session_factory(postgres_url)
    parsed = parse_spec(spec("next-scan", "synthetic_short/forest_trail_atv_vlp16", 8, [4]))
    with sessions() as s:
        submission = crud.submit_experiment(s, parsed, expand(parsed, 10))
    (run_id, _), = submission.to_enqueue
    scans_seen = []

    def cancel_after_two(done, total):
        scans_seen.append(done)
        if done == 2:
            with sessions() as s:
                crud.cancel_experiment(s, s.get(Experiment, submission.experiment.id))

    settings = Settings(database_url=postgres_url, heartbeat_s=600)
    assert execute_run(run_id, sessions, settings, on_progress=cancel_after_two) == "cancelled"
    assert scans_seen == [1, 2]
    with sessions() as s:
        assert s.get(Run, run_id).state == RunState.cancelled


def test_a_run_on_files_replaced_since_submission_is_failed_not_computed(postgres_url, tmp_path, monkeypatch):
    """A worker that opened the sequence for one run must see that its files changed before the next."""
    monkeypatch.setenv("LOBENCH_DATA", str(tmp_path))
    bag = write_newer_college_2021(tmp_path, ["maths_medium"], scans=6)["maths_medium"]
    upgrade(postgres_url)
    sessions = session_factory(postgres_url)
    parsed = parse_spec(spec("replaced", "newer_college_2021/maths_medium", 6, [4, 6]))
    with sessions() as s:
        (first, _), (second, _) = crud.submit_experiment(s, parsed, expand(parsed, 10)).to_enqueue
    settings = Settings(database_url=postgres_url)
    assert execute_run(first, sessions, settings) == "done"
    truth = bag.parent / DATASETS["newer_college_2021"].sequences["maths_medium"].ground_truth
    truth.write_text("".join(truth.read_text().splitlines(keepends=True)[:100]))  # still valid, other data
    assert execute_run(second, sessions, settings) == "failed"
    with sessions() as s:
        assert s.get(Run, second).error == ("RuntimeError: newer_college_2021/maths_medium: its data changed since "
                                            "the run was submitted (digest differs)")
    # submitted again, without restarting anything, the spec names the new data: new runs, computed on it
    with sessions() as s:
        again = crud.submit_experiment(s, parsed, expand(parsed, 10))
    assert (again.runs, again.already_known) == (2, 0)
    assert execute_run(again.to_enqueue[0][0], sessions, settings) == "done"


def test_redis_killed_and_restarted_loses_no_run(faults):
    svc = faults.service
    experiment = svc.submit(spec("redis", "synthetic_short/forest_trail_atv_vlp16", 12, [4, 6, 8]))
    svc.worker()
    running = svc.wait_until_running(experiment, scans_done=1)
    faults.broker.kill()  # the queued runs' messages, and the running one's, die with it
    try:
        health = httpx.get(f"{svc.base}/health", timeout=20)
        assert health.status_code == 503 and health.json() == {"status": "degraded", "database": True, "broker": False}
        # submitting needs only the database: the run is stored now and sent once the broker is back
        during = svc.submit(spec("during the outage", "synthetic_short/forest_trail_atv_vlp16", 12, [10]))
    finally:
        faults.broker.start()

    runs = svc.wait_until_finished(experiment, FINISH_S)
    (late,) = svc.wait_until_finished(during, FINISH_S)  # sent by the API's own retry, or by the reconciler
    assert [r.state for r in runs + [late]] == [RunState.done] * 4, svc.worker_log()[-3000:]
    for run in runs:
        if run.id == running.id:
            assert run.enqueues == 1  # its message is not needed again
        else:
            assert run.enqueues >= 2, f"queued run {run.id} was not sent again by the reconciler"
    for run in runs + [late]:
        assert run.attempts == 1, f"run {run.id} was computed {run.attempts} times"
        assert_stored_once(faults, run)


def test_postgres_unreachable_the_api_answers_503_and_the_worker_stores_its_result_later(faults):
    svc = faults.service
    experiment = svc.submit(spec("postgres", "synthetic_short/forest_trail_atv_vlp16", 15, [12, 16]))
    svc.worker()
    running = svc.wait_until_running(experiment)
    faults.database.cut()
    cut_at = time.time()
    try:
        for method, path, body in [("GET", f"/experiments/{experiment}", None), ("GET", "/experiments", None),
                                   ("POST", "/experiments", spec("refused", "synthetic_short/forest_trail_atv_vlp16",
                                                                 5, [4]))]:
            started = time.monotonic()
            answer = httpx.request(method, f"{svc.base}{path}", json=body, headers=svc.auth, timeout=30)
            assert time.monotonic() - started < 3, f"{method} {path} took {time.monotonic() - started:.1f} s"
            assert answer.status_code == 503, answer.text
            assert answer.json() == {"message": "the database is unreachable; try again shortly", "field": None}
        health = httpx.get(f"{svc.base}/health", timeout=20)
        assert health.status_code == 503 and health.json() == {"status": "degraded", "database": False, "broker": True}
        time.sleep(max(0.0, cut_at + 3 - time.time()))  # the running run ends its scans meanwhile
    finally:
        restored_at = time.time()  # before: the worker may store the moment the port listens again
        faults.database.restore()
    assert wait_for(lambda: httpx.get(f"{svc.base}/experiments/{experiment}", timeout=10).status_code == 200, 10,
                    "the API to recover by itself", interval=0.2)

    runs = {r.id: r for r in svc.wait_until_finished(experiment, FINISH_S)}
    assert [r.state for r in runs.values()] == [RunState.done, RunState.done], svc.worker_log()[-3000:]
    held = runs[running.id]
    assert held.attempts == 1 and held.started_at.timestamp() < cut_at and held.finished_at.timestamp() >= restored_at, (
        f"attempts {held.attempts}, the outage lasted {restored_at - cut_at:.1f} s: {svc.worker_log()[-3000:]}")
    assert f"run {held.id}: not stored yet, the database is unreachable" in svc.worker_log()
    for run in runs.values():
        assert run.attempts == 1
        assert_stored_once(faults, run)
