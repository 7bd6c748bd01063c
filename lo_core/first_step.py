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

Those finer turns make many more motions to score (on an OS2-128 seeing to 200 m, 229 turns of
0.07 deg times 21 x 21 translations: about 101,000), so every one is scored, exhaustively, by a
kernel that shares the work between them (``overlap_counts_on_grid``): for each turn and point the
rotation is computed once, then its voxel coordinate along x for each translation in x and along y
for each in y, and each of the grid's translations is one bit read from the previous scan's voxels
held as a bit table (``_occupancy_bits``: a box holding every voxel a moved point can reach) instead
of a hash lookup; translations half a voxel apart mostly fall in one voxel row, read once for them. The arithmetic is ``voxel_overlap_counts``' own, so every count is its count, and
the best is ``np.argmax`` over the candidates in their order: the exhaustive search's answer, to the
tie (among equal overlaps the smallest motion wins). This replaced Olson's two-level search (an upper
bound per block of 4 x 4 translations from max-pooled voxels), whose bounds rarely pruned there
(docs/benchmarks.md, "The first step made robust", "The search made faster").
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.neighbours import build_voxel_index, hash_lookup, voxel_coordinate, voxel_key
from lo_core.se3 import rotation_from_euler_zyx, se3_from_rt

VOXEL = 0.5  # m: coarse enough that a grid point near the true shift overlaps, fine enough to tell shifts apart
RESOLUTION = 0.25  # m between candidate translations: half a voxel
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


@njit(cache=True)
def overlap_counts_on_grid(source, occupied_bits, low_cell, xs, ys, turns, voxel_size):
    """``counts[t, i, j]``: how many ``source`` points, rotated by ``turns[t]`` about z and then
    translated by ``(xs[i], ys[j], 0)``, fall in an occupied voxel, the very arithmetic of
    ``voxel_overlap_counts`` (so the same counts). Voxel ``low_cell + (a, b, c)`` is occupied if bit
    ``b % 64`` of ``occupied_bits[c, a, b // 64]`` is set; voxels outside the table are empty."""
    nz, nx, nw = occupied_bits.shape
    ny = nw * 64
    counts = np.zeros((turns.shape[0], xs.shape[0], ys.shape[0]), dtype=np.int64)
    cx = np.empty(xs.shape[0], dtype=np.int64)
    cy = np.empty(ys.shape[0], dtype=np.int64)
    hits = np.empty(ys.shape[0], dtype=np.int64)
    for t in range(turns.shape[0]):
        c, s = np.cos(turns[t]), np.sin(turns[t])
        for p in range(source.shape[0]):
            x, y = source[p, 0], source[p, 1]
            iz = voxel_coordinate(source[p, 2] + 0.0, voxel_size) - low_cell[2]
            if iz < 0 or iz >= nz:
                continue
            rx = c * x - s * y
            ry = s * x + c * y
            for i in range(xs.shape[0]):
                cx[i] = voxel_coordinate(rx + xs[i], voxel_size) - low_cell[0]
            for j in range(ys.shape[0]):
                cy[j] = voxel_coordinate(ry + ys[j], voxel_size) - low_cell[1]
            row = -1  # the voxel row whose hits are in hits (translations half a voxel apart share rows)
            for i in range(xs.shape[0]):
                a = cx[i]
                if a < 0 or a >= nx:
                    continue
                if a != row:
                    row = a
                    for j in range(ys.shape[0]):
                        b = cy[j]
                        hit = 0
                        if b >= 0 and b < ny:
                            hit = np.int64((occupied_bits[iz, a, b >> 6] >> np.uint64(b & 63)) & np.uint64(1))
                        hits[j] = hit
                for j in range(ys.shape[0]):
                    counts[t, i, j] += hits[j]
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


def _occupancy_bits(cells: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The voxels ``cells`` (integer coordinates) within ``low`` to ``high`` (inclusive) as the bit
    table of ``overlap_counts_on_grid``: voxel ``low + (a, b, c)`` is bit ``b % 64`` of ``[c, a, b // 64]``."""
    size = high - low + 1
    inside = cells[((cells >= low) & (cells <= high)).all(axis=1)] - low
    bits = np.zeros((size[2], size[0], -(-size[1] // 64)), dtype=np.uint64)
    np.bitwise_or.at(bits, (inside[:, 2], inside[:, 0], inside[:, 1] // 64),
                     np.left_shift(np.uint64(1), (inside[:, 1] % 64).astype(np.uint64)))
    return bits


def best_overlap(source: np.ndarray, target: np.ndarray, candidates: np.ndarray,
                 resolution: float = RESOLUTION) -> int:
    """The index of the candidate (translations on a grid of ``resolution``, z zero) that puts most
    ``source`` points in ``target``'s voxels, the first of equals: ``np.argmax`` of
    ``voxel_overlap_counts`` over all candidates, every one scored on the grid (the module's docstring)."""
    steps = np.rint(candidates[:, :2] / resolution).astype(np.int64)
    if not np.array_equal(steps * resolution, candidates[:, :2]) or candidates[:, 2].any():
        raise ValueError("candidates must be translations on the grid of resolution, z zero")
    cells = np.floor(target / VOXEL).astype(np.int64)
    if len(source) == 0 or len(cells) == 0:
        return 0  # every count is zero
    turns, turn = np.unique(candidates[:, 3], return_inverse=True)
    low, high = steps.min(axis=0), steps.max(axis=0)
    xs = np.arange(low[0], high[0] + 1) * resolution  # the candidates' own values (checked above)
    ys = np.arange(low[1], high[1] + 1) * resolution
    # Every voxel a moved point can fall in: within its horizontal range of the sensor plus the
    # translations (a voxel spare for rounding) and at its own height; outside, the table is empty.
    reach = float(np.hypot(source[:, 0], source[:, 1]).max())
    heights = np.floor((source[:, 2] + 0.0) / VOXEL).astype(np.int64)
    box_low = np.array([np.floor((xs[0] - reach) / VOXEL) - 1, np.floor((ys[0] - reach) / VOXEL) - 1,
                        heights.min()]).astype(np.int64)
    box_high = np.array([np.floor((xs[-1] + reach) / VOXEL) + 1, np.floor((ys[-1] + reach) / VOXEL) + 1,
                         heights.max()]).astype(np.int64)
    counts = overlap_counts_on_grid(np.ascontiguousarray(source, dtype=np.float64),
                                    _occupancy_bits(cells, box_low, box_high), box_low, xs, ys, turns, VOXEL)
    return int(np.argmax(counts[turn, steps[:, 0] - low[0], steps[:, 1] - low[1]]))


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
