"""A pipeline in a process of its own, so compiled code that crashes or hangs fails its run, not its host.

:class:`IsolatedPipeline` starts ``python -m lo_core.isolated``, which builds the
real pipeline from an importable factory and its (picklable) arguments, then
answers one scan at a time over its standard input and output. The host waits
for each answer at most ``scan_timeout_s``: a child that dies (a segfault, an
abort in C++) raises :class:`PipelineCrashed` with its exit signal and the end
of what it wrote to standard error; one that takes too long is killed and
raises :class:`PipelineTimedOut`. Either becomes the run's failure message.

A subprocess rather than ``multiprocessing``: Celery's pool processes are
daemonic, and daemonic processes may not have multiprocessing children.
"""

from __future__ import annotations

import importlib
import os
import pickle
import select
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

from lo_core.odometry import ScanReport
from lo_core.types import Scan

#: how much of the child's standard error a failure message quotes
STDERR_TAIL_CHARS = 2000


class PipelineCrashed(RuntimeError):
    """The pipeline's process died."""


class PipelineTimedOut(RuntimeError):
    """The pipeline's process took longer than its timeout and was killed."""


class IsolatedPipeline:
    """``factory(*args)`` (``"module:callable"``) built and run in a child process, one scan per message."""

    def __init__(self, name: str, factory: str, args: tuple[Any, ...], scan_timeout_s: float):
        self.name = name
        self.scan_timeout_s = scan_timeout_s
        self._scans = 0
        self._stderr = tempfile.TemporaryFile()
        self._child = subprocess.Popen([sys.executable, "-m", "lo_core.isolated"], stdin=subprocess.PIPE,
                                       stdout=subprocess.PIPE, stderr=self._stderr)
        try:
            self._send((factory, args))
            ready = self._receive("while starting")
        except BaseException:
            self.close()
            raise
        self.version, self.pose_offset_s, self._params = ready["version"], ready["pose_offset_s"], ready["params"]

    def params(self) -> dict:
        return dict(self._params)

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        self._scans += 1
        self._send(scan)
        return self._receive(f"on scan {self._scans} (stamp {scan.stamp_ns / 1e9:.3f} s)")

    def close(self) -> None:
        if self._child.poll() is None:
            try:
                self._send(None)
                self._child.wait(timeout=10)
            except (PipelineCrashed, subprocess.TimeoutExpired):
                pass
        if self._child.poll() is None:
            self._child.kill()
            self._child.wait()
        for stream in (self._child.stdin, self._child.stdout, self._stderr):
            try:
                stream.close()
            except OSError:  # what was still buffered for a child that died
                pass

    def __del__(self) -> None:
        if getattr(self, "_child", None) is not None:
            self.close()

    # ------------------------------------------------------------------ the conversation

    def _send(self, message: Any) -> None:
        try:
            pickle.dump(message, self._child.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._child.stdin.flush()
        except (BrokenPipeError, OSError):
            raise self._crashed("before it could read its input") from None

    def _receive(self, doing: str) -> Any:
        ready, _, _ = select.select([self._child.stdout], [], [], self.scan_timeout_s)
        if not ready:
            self._child.kill()
            self._child.wait()
            raise PipelineTimedOut(f"{self.name} took more than {self.scan_timeout_s:g} s {doing} "
                                   f"and was stopped{self._stderr_tail()}")
        try:
            kind, payload = pickle.load(self._child.stdout)
        except (EOFError, pickle.UnpicklingError, OSError):
            raise self._crashed(doing) from None
        if kind == "error":
            raise RuntimeError(f"{self.name} failed {doing}: {payload}")
        return payload

    def _crashed(self, doing: str) -> PipelineCrashed:
        code = self._child.wait()
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        return PipelineCrashed(f"{self.name} crashed {doing} ({how}){self._stderr_tail()}")

    def _stderr_tail(self) -> str:
        self._stderr.seek(0, os.SEEK_END)
        size = self._stderr.tell()
        self._stderr.seek(max(0, size - STDERR_TAIL_CHARS))
        tail = self._stderr.read().decode(errors="replace").strip()
        return f"; its last words: {tail}" if tail else ""


def _serve(inbox, outbox) -> None:
    """The child's side: build the pipeline, then answer each scan with (pose, report) until None."""

    def answer(kind: str, payload: Any) -> None:
        pickle.dump((kind, payload), outbox, protocol=pickle.HIGHEST_PROTOCOL)
        outbox.flush()

    factory, args = pickle.load(inbox)
    try:
        module, _, attribute = factory.partition(":")
        pipeline = getattr(importlib.import_module(module), attribute)(*args)
    except Exception as e:
        answer("error", f"{type(e).__name__}: {e}")
        return
    answer("ready", {"version": pipeline.version, "pose_offset_s": pipeline.pose_offset_s,
                     "params": pipeline.params()})
    while (scan := pickle.load(inbox)) is not None:
        started = time.perf_counter()
        try:
            pose, report = pipeline.process(scan)
        except Exception as e:
            answer("error", f"{type(e).__name__}: {e}")
            continue
        report.seconds = time.perf_counter() - started  # the pipeline's own time, without the messages
        answer("ok", (pose, report))


if __name__ == "__main__":
    # the messages own standard output; anything the pipeline prints goes to standard error
    channel = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    _serve(sys.stdin.buffer, channel)
