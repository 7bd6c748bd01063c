"""A disk cache of rendered scans, so a simulated sequence is rendered once per machine.

Rendering costs about as much as registering, and an ablation grid runs the
same sequence dozens of times. Each scan is one ``.npz`` under
``<cache>/scans/<digest>/``, written to a temporary name and renamed, so
concurrent workers can share the cache with no lock: at worst two of them
render the same scan once each, and a reader never sees half a file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from lo_core.sequence import Sequence
from lo_core.types import ImuMeasurements, Scan, Trajectory


class CachedScans(Sequence):
    """``sequence`` with its scans served from (and added to) ``directory``.

    The wrapped sequence must offer ``render(k)``: scan ``k`` on its own. The cache is keyed by its
    ``scans_digest()``, so variants that differ only in their IMU share their renders.
    """

    def __init__(self, sequence: Sequence, directory: Path):
        if not hasattr(sequence, "render"):
            raise TypeError(f"{sequence.name}: only sequences that render scans on demand are cached")
        self.inner = sequence
        self.name, self.dataset = sequence.name, sequence.dataset
        self.lidar, self.imu_noise, self.imu_T_lidar = sequence.lidar, sequence.imu_noise, sequence.imu_T_lidar
        self.directory = Path(directory) / "scans" / sequence.scans_digest()

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        count = self.scan_count() if limit is None else min(limit, self.scan_count())
        for k in range(count):
            yield self.scan(k)

    def scan(self, k: int) -> Scan:
        path = self.directory / f"{k:06d}.npz"
        try:
            with np.load(path) as z:
                return Scan(int(z["stamp_ns"]), z["points"], z["t"], z["row"], z["col"], z["intensity"])
        except (FileNotFoundError, ValueError, OSError, KeyError):
            pass  # absent, or left corrupt by a crash mid-write on a filesystem without atomic rename
        scan = self.inner.render(k)
        self.directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{k:06d}.", suffix=".npz", dir=self.directory)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, stamp_ns=np.int64(scan.stamp_ns), points=scan.points, t=scan.t,
                         row=scan.row, col=scan.col, intensity=scan.intensity)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return scan

    def scan_count(self) -> int:
        return self.inner.scan_count()

    def imu(self) -> ImuMeasurements:
        return self.inner.imu()

    def ground_truth(self) -> Trajectory:
        return self.inner.ground_truth()

    def digest(self) -> str:
        return self.inner.digest()

    def scans_digest(self) -> str:
        return self.inner.scans_digest()

    def source_notes(self) -> dict[str, str]:
        return self.inner.source_notes()
