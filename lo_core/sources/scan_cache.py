"""A disk cache of rendered scans, so a simulated sequence is rendered once per machine.

Rendering costs about as much as registering, and an ablation grid runs the
same sequence dozens of times. Each scan is one ``.npz`` under
``<cache>/scans/<digest>/``, written and read as :mod:`lo_core.cache_files` does
(durably; a damaged file is rendered again), so concurrent workers share the
cache with no lock.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from lo_core.cache_files import read_arrays, write_arrays
from lo_core.sequence import Sequence
from lo_core.types import ImuMeasurements, Scan, Trajectory


SCAN_FIELDS = ("stamp_ns", "points", "t", "row", "col", "intensity")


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
        z = read_arrays(path, SCAN_FIELDS)
        if z is not None:
            return Scan(int(z["stamp_ns"]), z["points"], z["t"], z["row"], z["col"], z["intensity"])
        scan = self.inner.render(k)  # absent, or damaged: rendered again, and the file replaced
        write_arrays(path, stamp_ns=np.int64(scan.stamp_ns), points=scan.points, t=scan.t, row=scan.row,
                     col=scan.col, intensity=scan.intensity)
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
