"""The first step: where to start registering when there is no estimated motion yet.

A recording that starts at speed gives the first registration a guess of identity, metres
off. In a scene that looks alike along the motion (a road between guard rails and noise
barriers, the ground's rings that move with the sensor) the registration then settles near
zero motion, and constant velocity (or an IMU, which cannot tell constant velocity from
standing still) repeats that step. So the first step is found by a correlative search, as
Cartographer's real-time correlative scan matcher does before its local solve (Olson, "Real-time
correlative scan matching", ICRA 2009): of motions on a grid (translations within ``reach`` along the
LiDAR's x and y, turns within ``yaw_reach`` about its z), the one that puts most of this scan's
occupied voxels on the previous scan's.
Points below ``min_height`` in the LiDAR frame are left out: the ground looks the same after
any shift along it, and its rings, fixed to the sensor, favour zero motion.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.neighbours import build_voxel_index, hash_lookup, voxel_coordinate, voxel_key
from lo_core.se3 import rotation_from_euler_zyx, se3_from_rt

VOXEL = 0.5  # m: coarse enough that a grid point near the true shift overlaps, fine enough to tell shifts apart
RESOLUTION = 0.25  # m between candidate translations: half a voxel
YAW_RESOLUTION = np.radians(1.0)  # rad: turns a point 15 m away by half a voxel
MAX_SOURCE_POINTS = 2000  # the overlap is a count: a couple of thousand voxels tell the motions apart


@njit(cache=True)
def voxel_overlap_counts(source, table_keys, table_voxels, voxel_size, candidates):
    """For each candidate motion ``(x, y, z, yaw)``: how many ``source`` points, rotated by ``yaw``
    about z and then translated, fall in a voxel the table holds (built by ``build_voxel_index``
    with the same ``voxel_size``). The points are finite and within a LiDAR's range, so every
    coordinate is a valid key."""
    counts = np.zeros(candidates.shape[0], dtype=np.int64)
    for j in range(candidates.shape[0]):
        c, s = np.cos(candidates[j, 3]), np.sin(candidates[j, 3])
        n = 0
        for i in range(source.shape[0]):
            x, y = source[i, 0], source[i, 1]
            ix = voxel_coordinate(c * x - s * y + candidates[j, 0], voxel_size)
            iy = voxel_coordinate(s * x + c * y + candidates[j, 1], voxel_size)
            iz = voxel_coordinate(source[i, 2] + candidates[j, 2], voxel_size)
            if hash_lookup(table_keys, table_voxels, voxel_key(ix, iy, iz)) >= 0:
                n += 1
        counts[j] = n
    return counts


def candidate_motions(reach: float, yaw_reach: float, resolution: float = RESOLUTION,
                      yaw_resolution: float = YAW_RESOLUTION) -> np.ndarray:
    """``(x, y, z, yaw)`` on a grid: x and y within ``reach`` (m), yaw within ``yaw_reach`` (rad),
    z zero; nearest to no motion first, so that among equal overlaps the smallest motion wins."""
    half = int(np.floor(reach / resolution + 1e-9))
    yaw_half = int(np.floor(yaw_reach / yaw_resolution + 1e-9))
    x, y, yaw = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1),
                            np.arange(-yaw_half, yaw_half + 1), indexing="ij")
    steps = np.column_stack([x.ravel(), y.ravel(), yaw.ravel()])
    order = np.argsort(np.linalg.norm(steps, axis=1), kind="stable")
    steps = steps[order].astype(np.float64)
    return np.column_stack([steps[:, 0] * resolution, steps[:, 1] * resolution, np.zeros(len(steps)),
                            steps[:, 2] * yaw_resolution])


def _above(points: np.ndarray, min_height: float) -> np.ndarray:
    """The finite points at or above ``min_height``."""
    keep = np.isfinite(points).all(axis=1) & (points[:, 2] >= min_height)
    return np.ascontiguousarray(points[keep], dtype=np.float64)


def correlative_first_step(points: np.ndarray, previous_points: np.ndarray, reach: float, yaw_reach: float,
                           min_height: float) -> np.ndarray:
    """The guess ``previous_lidar_T_lidar`` (a yaw and a translation) that best overlaps the scans."""
    source, target = _above(points, min_height), _above(previous_points, min_height)
    if len(source) == 0 or len(target) == 0:
        return np.eye(4)
    _, _, starts, sorted_points, _ = build_voxel_index(source, VOXEL)
    occupied = sorted_points[starts[:-1]]  # one point per occupied voxel
    stride = max(1, -(-len(occupied) // MAX_SOURCE_POINTS))  # evenly, at most MAX_SOURCE_POINTS
    occupied = np.ascontiguousarray(occupied[::stride])
    table_keys, table_voxels, _, _, _ = build_voxel_index(target, VOXEL)
    candidates = candidate_motions(reach, yaw_reach)
    counts = voxel_overlap_counts(occupied, table_keys, table_voxels, VOXEL, candidates)
    x, y, z, yaw = candidates[int(np.argmax(counts))]  # argmax takes the first, i.e. smallest, of equals
    return se3_from_rt(rotation_from_euler_zyx(yaw, 0.0, 0.0), np.array([x, y, z]))
