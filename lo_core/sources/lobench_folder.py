"""lo-bench's own folder format, written by ``lobench simulate``.

Layout (``FORMAT`` in ``sequence.yaml`` names the version)::

    DIR/sequence.yaml      name, dataset, sensor and IMU parameters, imu_T_lidar, digest
    DIR/scans/NNNNNN.npz   one scan: stamp_ns, points (N,3) float32 [m, LiDAR frame],
                           t (N,) float32 [s since stamp], row, col (N,) uint16,
                           intensity (N,) float32
    DIR/imu.csv            stamp_ns, gx, gy, gz [rad/s], ax, ay, az [m/s^2]
    DIR/ground_truth.csv   world_T_imu at scan stamps, evalio trajectory CSV

The folder is written to a temporary sibling and renamed into place at the
end, so a failed or interrupted export leaves nothing behind.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from dataclasses import asdict
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml

from lo_core.atomic import staged_directory
from lo_core.sequence import Sequence
from lo_core.trajectory_files import read_trajectory, write_trajectory
from lo_core.types import ImuMeasurements, ImuNoise, LidarParams, Scan, Trajectory

FORMAT = "lobench-folder/1"
IMU_HEADER = "stamp_ns,gx,gy,gz,ax,ay,az"


class FolderFormatError(ValueError):
    pass


def write_folder(
    seq: Sequence,
    out_dir: Path,
    limit: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    replace: bool = False,
) -> Path:
    """Export ``seq`` (its first ``limit`` scans and the IMU/ground truth they span).

    An existing non-empty ``out_dir`` is refused unless ``replace``; it is then
    swapped out only once the new folder is complete.
    """
    out_dir = Path(out_dir)
    count = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    with staged_directory(out_dir, replace) as tmp:
        (tmp / "scans").mkdir()
        last_stamp = None
        for k, scan in enumerate(seq.scans(count)):
            np.savez(
                tmp / "scans" / f"{k:06d}.npz",
                stamp_ns=np.int64(scan.stamp_ns),
                points=scan.points.astype(np.float32),
                t=scan.t.astype(np.float32),
                row=scan.row.astype(np.uint16),
                col=scan.col.astype(np.uint16),
                intensity=scan.intensity.astype(np.float32),
            )
            last_stamp = scan.stamp_ns
            if progress:
                progress(k + 1, count)
        end_ns = (last_stamp or 0) + int(round(1e9 / seq.lidar.rate_hz))
        imu = seq.imu()
        keep = imu.stamps_ns <= end_ns
        with open(tmp / "imu.csv", "w") as f:
            f.write(IMU_HEADER + "\n")
            for stamp, g, a in zip(imu.stamps_ns[keep], imu.gyro[keep], imu.accel[keep]):
                # %.17g round-trips a float64 exactly
                f.write("%d,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n" % (stamp, *g, *a))
        gt = seq.ground_truth()
        gt = gt.slice(0, int(np.searchsorted(gt.stamps_ns, end_ns, side="left")))
        gt.metadata = {"type": "ground_truth", "sequence": seq.name}
        write_trajectory(gt, tmp / "ground_truth.csv", format="evalio")
        meta = {
            "format": FORMAT,
            "name": seq.name,
            "dataset": seq.dataset,
            "source_digest": seq.digest(),
            "scan_count": count,
            "lidar": asdict(seq.lidar),
            "imu_noise": asdict(seq.imu_noise),
            "imu_T_lidar": np.asarray(seq.imu_T_lidar).tolist(),
        }
        (tmp / "sequence.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return out_dir


class FolderSequence(Sequence):
    """A folder written by :func:`write_folder`, read back as a sequence."""

    def __init__(self, path: Path):
        self.path = Path(path)
        meta_path = self.path / "sequence.yaml"
        if not meta_path.is_file():
            raise FolderFormatError(f"{meta_path}: missing (not a lo-bench folder)")
        meta = yaml.safe_load(meta_path.read_text())
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise FolderFormatError(f"{meta_path}: field 'format' must be {FORMAT!r}")
        self.meta = meta
        self.name = meta["name"]
        self.dataset = meta["dataset"]
        self.lidar = LidarParams(**meta["lidar"])
        self.imu_noise = ImuNoise(**meta["imu_noise"])
        self.imu_T_lidar = np.array(meta["imu_T_lidar"], dtype=np.float64)
        self._scan_files = sorted((self.path / "scans").glob("*.npz"))
        if len(self._scan_files) != meta["scan_count"]:
            raise FolderFormatError(
                f"{self.path / 'scans'}: {len(self._scan_files)} scan files, sequence.yaml says {meta['scan_count']}"
            )

    def scan_count(self) -> int:
        return len(self._scan_files)

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        for f in self._scan_files[:limit]:
            with np.load(f) as z:
                yield Scan(
                    stamp_ns=int(z["stamp_ns"]),
                    points=z["points"].astype(np.float64),
                    t=z["t"].astype(np.float64),
                    row=z["row"].astype(np.int32),
                    col=z["col"].astype(np.int32),
                    intensity=z["intensity"],
                )

    # Read once: a run asks for the IMU, ground truth and digest several times
    # (IMU graph, pipeline, evaluation, trajectory header), and the digest reads every file.
    @cached_property
    def _imu(self) -> ImuMeasurements:
        # one pass, stamps kept as int64: float64 would round 1.6e18 ns stamps to ~256 ns
        columns = IMU_HEADER.split(",")
        rows = np.loadtxt(
            self.path / "imu.csv", delimiter=",", skiprows=1, ndmin=1,
            dtype={"names": columns, "formats": ["i8"] + ["f8"] * 6},
        )
        return ImuMeasurements(
            rows["stamp_ns"].copy(),
            np.column_stack([rows[c] for c in columns[1:4]]),
            np.column_stack([rows[c] for c in columns[4:7]]),
        )

    @cached_property
    def _ground_truth(self) -> Trajectory:
        return read_trajectory(self.path / "ground_truth.csv")

    @cached_property
    def _digest(self) -> str:
        h = hashlib.sha256()
        for f in [self.path / "sequence.yaml", self.path / "imu.csv", self.path / "ground_truth.csv", *self._scan_files]:
            h.update(f.read_bytes())
        return h.hexdigest()

    def imu(self) -> ImuMeasurements:
        return self._imu

    def ground_truth(self) -> Trajectory:
        return self._ground_truth

    def digest(self) -> str:
        return self._digest
