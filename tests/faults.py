"""Faults made real for the fault tests: a private Redis server to kill and restart, a TCP proxy in
front of PostgreSQL to cut and restore, and checks of what a run stored.

Nothing here touches the machine's own Redis or PostgreSQL server: the faults happen to a private
redis-server and to the proxy, which the service under test is pointed at instead.
"""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import threading
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path
from select import select as wait_readable

import httpx
import redis
from sqlalchemy import func, select

from service.core.db import session_factory, upgrade
from service.core.security import create_token
from service.models import ExperimentRun, LeaderboardCell, Metric, Run, RunArtifacts, RunState
from tests.service_processes import api_server, free_port, process, service_env, wait_for

POSTGRES = ("127.0.0.1", 5432)


class RedisServer:
    """A private ``redis-server`` on a free port, with no persistence: a restart forgets everything."""

    def __init__(self, workdir: Path):
        self.port = free_port()
        self.workdir = workdir
        self.proc: subprocess.Popen | None = None
        self.start()

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        with open(self.workdir / f"redis-{self.port}.log", "a") as log:
            self.proc = subprocess.Popen(
                ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                 "--dir", str(self.workdir)], stdout=log, stderr=subprocess.STDOUT)
        client = redis.Redis(port=self.port, socket_connect_timeout=1)
        deadline = time.monotonic() + 10
        while True:
            try:
                if client.ping():
                    return
            except redis.ConnectionError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"redis-server on port {self.port} did not start") from None
                time.sleep(0.05)

    def kill(self) -> None:
        """SIGKILL: the server dies with every message it held."""
        self.proc.kill()
        self.proc.wait()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.kill()


class TcpProxy:
    """Forwards a local port to ``target``. :meth:`cut` makes the target unreachable as a crashed or
    restarting server is: open connections are reset and new ones refused; :meth:`restore` ends that."""

    def __init__(self, target: tuple[str, int] = POSTGRES):
        self.target = target
        self.port = free_port()
        self._up = threading.Event()
        self._threads: list[threading.Thread] = []
        self.restore()

    def restore(self) -> None:
        server = socket.socket()
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", self.port))
        server.listen(128)
        self._up.set()
        self._spawn(self._accept, server)

    def cut(self) -> None:
        """Returns once every forwarded connection is reset and the port refuses new ones."""
        self._up.clear()
        for thread in self._threads:
            thread.join()
        self._threads = []

    def close(self) -> None:
        self.cut()

    def _spawn(self, target, *args) -> None:
        thread = threading.Thread(target=target, args=args, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _accept(self, server: socket.socket) -> None:
        with server:
            while self._up.is_set():
                if not wait_readable([server], [], [], 0.05)[0]:
                    continue
                client, _ = server.accept()
                try:
                    upstream = socket.create_connection(self.target, timeout=5)
                except OSError:
                    _reset(client)
                    continue
                self._spawn(self._forward, client, upstream)

    def _forward(self, client: socket.socket, upstream: socket.socket) -> None:
        other = {client: upstream, upstream: client}
        try:
            while self._up.is_set():
                for source in wait_readable([client, upstream], [], [], 0.05)[0]:
                    data = source.recv(65536)
                    if not data:
                        return
                    other[source].sendall(data)
        except OSError:
            pass
        finally:
            _reset(client)
            _reset(upstream)


def _reset(s: socket.socket) -> None:
    """Close with an RST, as a dead server's host answers, rather than an orderly FIN."""
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    except OSError:
        pass
    s.close()


class Service:
    """The API server and the scheduler (beat + reconciler) against one database and broker, and the
    one computing worker the tests start, kill and restart."""

    def __init__(self, base: str, token: str, env: dict[str, str], logs: Path, database_url: str):
        self.base, self.env, self.logs = base, env, logs
        self.auth = {"Authorization": f"Bearer {token}"}
        #: the test's own view of the database, never through a fault proxy
        self.sessions = session_factory(database_url)
        self._workers = ExitStack()
        self._worker: subprocess.Popen | None = None
        self._started = 0

    def submit(self, spec: dict) -> int:
        response = httpx.post(f"{self.base}/experiments", json=spec, headers=self.auth, timeout=60)
        assert response.status_code == 201, response.text
        return response.json()["id"]

    def runs(self, experiment_id: int) -> list[Run]:
        with self.sessions() as session:
            return list(session.scalars(
                select(Run).join(ExperimentRun, ExperimentRun.run_id == Run.id)
                .where(ExperimentRun.experiment_id == experiment_id).order_by(Run.id)))

    def wait_until_finished(self, experiment_id: int, timeout: float) -> list[Run]:
        def finished():
            runs = self.runs(experiment_id)
            return runs if all(r.state not in (RunState.queued, RunState.running) for r in runs) else None

        return wait_for(finished, timeout, f"experiment {experiment_id} to finish; logs in {self.logs}", interval=0.2)

    def wait_until_running(self, experiment_id: int, scans_done: int = 0, timeout: float = 60,
                           besides: tuple[int, ...] = ()) -> Run:
        """The first run of the experiment (other than those ``besides``) seen running with at least
        ``scans_done`` scans done."""
        def running():
            return next((r for r in self.runs(experiment_id) if r.id not in besides
                         and r.state == RunState.running and r.scans_done >= scans_done), None)

        return wait_for(running, timeout, f"a run of experiment {experiment_id} to get going", interval=0.05)

    def worker(self) -> subprocess.Popen:
        """The computing worker (``lobench worker``, concurrency 1), started if none is alive."""
        if self._worker is None or self._worker.poll() is not None:
            self._started += 1
            self._worker = self._workers.enter_context(
                process(["worker", "--concurrency", "1"], self.env, self.logs / f"worker-{self._started}.log"))
        return self._worker

    def stop_worker(self, sig: int = signal.SIGTERM) -> None:
        """Stop the worker and its pool processes: SIGTERM lets a run finish, SIGKILL is a crash."""
        if self._worker is not None and self._worker.poll() is None:
            os.killpg(self._worker.pid, sig)
            self._worker.wait(timeout=30)

    def kill_pool_process(self) -> None:
        """SIGKILL the worker's pool process, the one computing, as the OOM killer would; the worker's
        main process lives on and starts another."""
        (child,) = Path(f"/proc/{self._worker.pid}/task/{self._worker.pid}/children").read_text().split()
        os.kill(int(child), signal.SIGKILL)

    def worker_log(self) -> str:
        return (self.logs / f"worker-{self._started}.log").read_text() if self._started else ""

    def close(self, *others: subprocess.Popen) -> None:
        """Stop the worker and ``others`` together: shutting down one after the other takes seconds each."""
        for proc in (self._worker, *others):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        self._workers.close()


@contextmanager
def service(logs: Path, database_url: str, broker_url: str, direct_database_url: str | None = None, **settings: str):
    """Migrate, create a token, start the API server and the scheduler; ``settings`` are LOBENCH_* values.
    ``direct_database_url`` is the database itself when ``database_url`` goes through a proxy."""
    logs.mkdir(parents=True, exist_ok=True)
    env = service_env(database_url, broker_url, logs / "cache", **settings)
    direct = direct_database_url or database_url
    upgrade(direct)
    with session_factory(direct)() as session:
        _, token = create_token(session, "faults")
    with api_server(env, logs / "api.log") as base, \
            process(["worker", "--beat", "--queues", "lobench.control", "--concurrency", "1"], env,
                    logs / "scheduler.log") as scheduler:
        running = Service(f"{base}/api/v1", token, env, logs, direct)
        try:
            yield running
        finally:
            running.close(scheduler)


def stored_results(sessions, run: Run) -> tuple[set[str], int, int | None, int]:
    """What the run's completion stored: (its metric names, its artifact rows, the count in the ATE
    leaderboard cell of its configuration, dataset group and length, the done runs that cell should count:
    one per sequence)."""
    from service.palette import dataset_group

    group = dataset_group(run.sequence, run.dataset)
    with sessions() as session:
        names = set(session.scalars(select(Metric.name).where(Metric.run_id == run.id)))
        artifacts = session.scalar(select(func.count()).select_from(RunArtifacts).where(RunArtifacts.run_id == run.id))
        count = session.scalar(select(LeaderboardCell.count).where(
            LeaderboardCell.metric == "ate_trans_m", LeaderboardCell.config_key == run.config_key,
            LeaderboardCell.dataset == group, LeaderboardCell.scan_limit == run.scan_limit))
        candidates = session.scalars(select(Run).where(Run.config_key == run.config_key,
                                                       Run.state == RunState.done)).all()
    alike = len({r.sequence for r in candidates
                 if r.scan_limit == run.scan_limit and dataset_group(r.sequence, r.dataset) == group})
    return names, artifacts, count, alike
