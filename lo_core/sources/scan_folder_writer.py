""":func:`write_scan_folder`: any sequence as a folder of scans (``.bin``, ``.pcd`` or ``.ply``, with
times and poses files), atomically.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from lo_core.atomic import staged_directory
from lo_core.sequence import Sequence
from lo_core.trajectory_files import format_stamp, write_trajectory
from lo_core.types import Scan, Trajectory


def write_scan_folder(
    seq: Sequence,
    out: Path | str,
    *,
    format: str = "bin",
    limit: int | None = None,
    replace: bool = False,
    pcd_encoding: str = "binary",
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Export ``seq`` as a folder of scans: ``scans/NNNNNN.<format>``, ``times.txt``, ``poses.txt``.

    * ``bin``: KITTI float32 x, y, z, intensity (no time, no ring).
    * ``pcd`` (``pcd_encoding`` ascii, binary or binary_compressed) and ``ply``
      (binary little-endian): x, y, z, intensity float32, ``t`` float64
      seconds since the scan stamp, ``ring`` uint16 (0 = highest beam).
    * ``times.txt``: the scan stamps (start of sweep), epoch seconds.
    * ``poses.txt``: TUM, the ground truth of the LiDAR frame (``world_T_lidar``)
      at the scan stamps, so read back with the sequence's ``imu_T_lidar`` it
      gives the same ``world_T_imu``; left out if ``seq`` has no ground truth.

    Written to a temporary sibling and renamed into place; an existing
    non-empty ``out`` is refused unless ``replace``.
    """
    if format not in ("bin", "pcd", "ply"):
        raise ValueError(f"format must be bin, pcd or ply, not {format!r}")
    if pcd_encoding not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"pcd_encoding must be ascii, binary or binary_compressed, not {pcd_encoding!r}")
    out = Path(out)
    count = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    with staged_directory(out, replace) as tmp:
        (tmp / "scans").mkdir()
        stamps = []
        for k, scan in enumerate(seq.scans(count)):
            _write_scan(scan, tmp / "scans" / f"{k:06d}.{format}", format, pcd_encoding)
            stamps.append(scan.stamp_ns)
            if progress:
                progress(k + 1, count)
        (tmp / "times.txt").write_text("".join(format_stamp(s) + "\n" for s in stamps))
        if stamps and seq.has_ground_truth:
            stamps_ns = np.array(stamps, dtype=np.int64)
            poses = seq.ground_truth_lidar().interpolate(stamps_ns)
            write_trajectory(Trajectory(stamps_ns, poses), tmp / "poses.txt", format="tum")
    return out


def _write_scan(scan: Scan, path: Path, format: str, pcd_encoding: str) -> None:
    points = scan.points.astype(np.float32)
    if format == "bin":
        np.column_stack([points, scan.intensity.astype(np.float32)]).astype(np.float32).tofile(path)
        return
    columns = [points[:, 0], points[:, 1], points[:, 2], scan.intensity.astype(np.float32),
               scan.t.astype(np.float64), scan.row.astype(np.uint16)]
    names = ("x", "y", "z", "intensity", "t", "ring")
    types = (np.float32, np.float32, np.float32, np.float32, np.float64, np.uint16)
    if format == "pcd":
        from pypcd4 import Encoding, PointCloud

        PointCloud.from_points(columns, names, types).save(path, encoding=Encoding(pcd_encoding))
        return
    from plyfile import PlyData, PlyElement

    vertices = np.empty(len(scan), dtype=list(zip(names, types)))
    for name, values in zip(names, columns):
        vertices[name] = values
    PlyData([PlyElement.describe(vertices, "vertex")]).write(str(path))
