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

The grid's turns are fine enough for the farthest point scored: a turn of one step moves it by at
most one translation step (Hess, Kohler, Rapp and Andor, "Real-time loop closure in 2D LIDAR SLAM",
ICRA 2016, Sec. V-A; Cartographer's ``SearchParameters``). Zero motion is always on the grid, and it
maps everything that looks alike along the road (rails, barriers) exactly onto itself; a true
motion that turns between grid steps misplaces far points by up to half a step times their range.
With 1-degree steps, the version-5 motorway's true 1.57 m, 0.38-degree step lost a fifth of its
overlap to that (455 voxels at the nearest grid motion, 571 at the exact one) and zero motion won
with 523 (docs/benchmarks.md, "The first step made robust").

Those finer turns make many more motions to score, so the best is found by Olson's two-level search:
an upper bound for each block of ``BLOCK`` x ``BLOCK`` translations at one turn (the count against the
previous scan's voxels max-pooled over every voxel the block's translations reach), then the exact
counts in blocks in order of their bound, until no bound left can reach the best count. The result
is the exhaustive search's, to the tie: among equal overlaps the smallest motion wins.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.neighbours import build_voxel_index, hash_lookup, voxel_coordinate, voxel_key
from lo_core.se3 import rotation_from_euler_zyx, se3_from_rt

VOXEL = 0.5  # m: coarse enough that a grid point near the true shift overlaps, fine enough to tell shifts apart
RESOLUTION = 0.25  # m between candidate translations: half a voxel
MAX_SOURCE_POINTS = 2000  # the overlap is a count: a couple of thousand voxels tell the motions apart
BLOCK = 4  # translations per side of a block bounded at once (1 m): large enough to prune, small enough to bound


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


def yaw_resolution_for(source: np.ndarray, resolution: float = RESOLUTION) -> float:
    """rad: the turn that moves the farthest of ``source`` (horizontally) by ``resolution``
    (Hess et al. 2016, Sec. V-A; at least three steps away, as Cartographer has it)."""
    farthest = max(float(np.hypot(source[:, 0], source[:, 1]).max(initial=0.0)), 3.0 * resolution)
    return float(np.arccos(1.0 - resolution ** 2 / (2.0 * farthest ** 2)))


def candidate_motions(reach: float, yaw_reach: float, yaw_resolution: float,
                      resolution: float = RESOLUTION) -> np.ndarray:
    """``(x, y, z, yaw)`` on a grid: x and y within ``reach`` (m) every ``resolution``, yaw within
    ``yaw_reach`` (rad) every ``yaw_resolution``, z zero; nearest to no motion first, so that among
    equal overlaps the smallest motion wins."""
    half = int(np.floor(reach / resolution + 1e-9))
    yaw_half = int(np.floor(yaw_reach / yaw_resolution + 1e-9))
    x, y, yaw = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1),
                            np.arange(-yaw_half, yaw_half + 1), indexing="ij")
    steps = np.column_stack([x.ravel(), y.ravel(), yaw.ravel()])
    order = np.argsort(np.linalg.norm(steps, axis=1), kind="stable")
    steps = steps[order].astype(np.float64)
    return np.column_stack([steps[:, 0] * resolution, steps[:, 1] * resolution, np.zeros(len(steps)),
                            steps[:, 2] * yaw_resolution])


def _voxel_table(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hash table of integer voxel coordinates ``cells`` (each voxel's centre indexed)."""
    keys, voxels, *_ = build_voxel_index(np.ascontiguousarray((cells + 0.5) * VOXEL), VOXEL)
    return keys, voxels


def _max_pooled(cells: np.ndarray, width: int) -> np.ndarray:
    """The voxels ``(a, b, c)`` with one of ``cells`` in ``[a, a + width) x [b, b + width) x {c}``."""
    cells = np.unique(np.vstack([cells - [i, 0, 0] for i in range(width)]), axis=0)
    return np.unique(np.vstack([cells - [0, j, 0] for j in range(width)]), axis=0)


def best_overlap(source: np.ndarray, target: np.ndarray, candidates: np.ndarray,
                 resolution: float = RESOLUTION, block: int = BLOCK) -> int:
    """The index of the candidate (translations on a grid of ``resolution``, z zero) that puts most
    ``source`` points in ``target``'s voxels, the first of equals: ``np.argmax`` of
    ``voxel_overlap_counts`` over all candidates, by Olson's two-level search (the module's docstring)."""
    cells = np.unique(np.floor(target / VOXEL).astype(np.int64), axis=0)
    keys, voxels = _voxel_table(cells)
    steps = np.rint(candidates[:, :2] / resolution).astype(np.int64)
    if not np.array_equal(steps * resolution, candidates[:, :2]) or candidates[:, 2].any():
        raise ValueError("candidates must be translations on the grid of resolution, z zero")
    turns, turn = np.unique(candidates[:, 3], return_inverse=True)
    low = steps.min(axis=0)
    place = (steps - low) // block
    blocks, member_of = np.unique(np.column_stack([place, turn]), axis=0, return_inverse=True)
    members = np.argsort(member_of, kind="stable")  # each block's candidates, in candidate order
    ends = np.cumsum(np.bincount(member_of, minlength=len(blocks)))
    begins = ends - np.bincount(member_of, minlength=len(blocks))
    # From a block's corner, a point reaches at most ceil((block - 1) * resolution / VOXEL) voxels
    # further along x and y: the corner's count against those voxels max-pooled bounds the block's.
    width = int(np.ceil((block - 1) * resolution / VOXEL)) + 1
    corners = np.column_stack([(low + block * blocks[:, :2]) * resolution, np.zeros(len(blocks)),
                               turns[blocks[:, 2]]])
    bounds = voxel_overlap_counts(source, *_voxel_table(_max_pooled(cells, width)), VOXEL, corners)
    best, best_index = -1, len(candidates)
    for b in np.argsort(-bounds, kind="stable"):
        if bounds[b] < best:  # (equal bounds are searched: a smaller motion may tie)
            break
        inside = members[begins[b]:ends[b]]
        counts = voxel_overlap_counts(source, keys, voxels, VOXEL, candidates[inside])
        k = int(np.argmax(counts))  # the first, i.e. smallest motion, of the block's equals
        if counts[k] > best or (counts[k] == best and inside[k] < best_index):
            best, best_index = int(counts[k]), int(inside[k])
    return best_index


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
    candidates = candidate_motions(reach, yaw_reach, yaw_resolution_for(occupied))
    x, y, z, yaw = candidates[best_overlap(occupied, target, candidates)]
    return se3_from_rt(rotation_from_euler_zyx(yaw, 0.0, 0.0), np.array([x, y, z]))
