"""Pipelines that fail the way compiled code does, for the isolation tests (built in a child process)."""

from __future__ import annotations

import ctypes
import sys
import time

import numpy as np

from lo_core.odometry import ScanReport


class Faulty:
    """Identity poses until scan ``at``, then ``how``: 'segfault', 'hang', 'raise' or 'abort'."""

    version = "0"
    pose_offset_s = 0.0

    def __init__(self, how: str, at: int):
        self.how, self.at, self.seen = how, at, 0

    def params(self) -> dict:
        return {"how": self.how, "at": self.at}

    def process(self, scan):
        self.seen += 1
        if self.seen > self.at:
            print(f"faulty pipeline: going to {self.how}", file=sys.stderr, flush=True)
            if self.how == "segfault":
                ctypes.string_at(0)  # a read at address 0, as a bug in C++ would
            elif self.how == "hang":
                time.sleep(3600)
            elif self.how == "raise":
                raise ValueError("no features in this scan")
            elif self.how == "abort":
                print("terminate called after throwing an instance of 'std::runtime_error'", flush=True)
                ctypes.CDLL(None).abort()
        return np.eye(4), ScanReport(stamp_ns=scan.stamp_ns)


def failing_to_start(reason: str):
    raise RuntimeError(reason)
