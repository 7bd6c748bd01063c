"""How well a sequence's planes hold a scan-to-scan registration: structure as a measured quantity.

For scans spread over a sequence, the planes lo_core fits among a scan's planar features (the
``odometry`` preset's extraction, the scan as recorded) give a point-to-plane information matrix per
plane, ``J^T J`` with ``J = [n, q x n]`` (normal ``n`` through ``q``). Averaged over the planes:

* ``along_track``: ``d^T H_tt d`` for the direction of travel ``d`` (from ground truth), the mean of
  ``(n . d)^2``: how much the planes hold the motion itself; small in corridors and on open roads,
  where the planes are ground and walls parallel to the travel;
* ``min_eig``: the smallest eigenvalue of the translation block ``H_tt``: the worst-held direction;
* ``up``: the block along the sensor's up axis, what holds height and (with lever arms) pitch and roll;
* ``planes`` and ``planar``: how many planes fitted, of how many planar features.

Each is the median over the scans. A world's name says what it was built as; this says what a
planar method sees in it (the forest twin's smooth tree crowns give planes anywhere: docs/simulator.md).
"""

from __future__ import annotations

import numpy as np

from lo_core.sequence import Sequence

#: slower than this between scans, the direction of travel is left undefined
MIN_STEP_M = 0.02
STRUCTURE_KEYS = ("along_track", "min_eig", "up", "planes", "planar")


def plane_information(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Mean over the planes of ``J^T J`` with ``J = [n, q x n]``: (6, 6), translation block first."""
    jacobian = np.hstack([normals, np.cross(points, normals)])
    return jacobian.T @ jacobian / max(len(normals), 1)


def scan_structure(normals: np.ndarray, points: np.ndarray, travel: np.ndarray) -> dict[str, float]:
    """One scan's numbers from its fitted planes and its motion to the next scan (in its own frame)."""
    H = plane_information(normals, points)[:3, :3]
    row = {"min_eig": float(np.linalg.eigvalsh(H)[0]), "up": float(H[2, 2]), "along_track": float("nan")}
    if np.linalg.norm(travel) > MIN_STEP_M:
        d = travel / np.linalg.norm(travel)
        row["along_track"] = float(d @ H @ d)
    return row


def sequence_structure(sequence: Sequence, samples: int = 6, limit: int | None = None) -> dict[str, float]:
    """The median of each of ``STRUCTURE_KEYS`` over ``samples`` scans spread over the first ``limit`` scans
    (all by default; NaN where no scan has ten planes). Needs ground truth, for the direction of travel."""
    from lo_core.config import PipelineConfig
    from lo_core.pipeline import LidarOdometry
    from lo_core.presets import load_preset

    odometry = LidarOdometry(PipelineConfig.model_validate(load_preset("odometry")), sequence)
    truth = sequence.ground_truth_lidar().interpolate
    count = sequence.scan_count() if limit is None else min(limit, sequence.scan_count())
    chosen = set(np.unique(np.linspace(0, max(count - 2, 0), samples).astype(int)).tolist())
    rows, previous = [], None
    for k, scan in enumerate(sequence.scans(count)):
        if previous is not None:  # the motion from the chosen scan to this one, in the chosen scan's frame
            start, end = truth(np.array([previous[0].stamp_ns, scan.stamp_ns]))
            rows.append({**scan_structure(previous[1], previous[2], (np.linalg.inv(start) @ end)[:3, 3]),
                         "planes": len(previous[1]), "planar": previous[3]})
            previous = None
        if k in chosen:
            cloud = odometry.features(scan, scan.points)
            if len(cloud.vectors["planar"]) >= 10:
                previous = (scan, cloud.vectors["planar"], cloud.points["planar"], len(cloud.raw["planar"]))
    out = {}
    for key in STRUCTURE_KEYS:
        values = np.array([r[key] for r in rows], dtype=float)
        values = values[np.isfinite(values)]
        out[key] = float(np.median(values)) if len(values) else float("nan")
    return out
