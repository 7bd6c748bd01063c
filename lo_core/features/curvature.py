"""The three curvature scores of Section III-C (small = planar, large = edge); NaN where a point has no
complete neighbourhood. ``curvature_scores`` picks one by name."""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from lo_core.features.eigen import symmetric_eigen_3x3
from lo_core.features.scan_lines import distinct_rows

CURVATURES = ("loam", "scanline_eigen", "nn_eigen")


@njit(cache=True)
def loam_curvature(points, seg_lo, seg_hi, n):
    """``|| sum_{j=1..n} (p_{i-j} + p_{i+j}) - 2n p_i ||^2`` (NaN without a full window)."""
    count = points.shape[0]
    out = np.full(count, np.nan)
    for i in range(count):
        if i - n < seg_lo[i] or i + n >= seg_hi[i]:
            continue
        dx = -2.0 * n * points[i, 0]
        dy = -2.0 * n * points[i, 1]
        dz = -2.0 * n * points[i, 2]
        for j in range(1, n + 1):
            dx += points[i - j, 0] + points[i + j, 0]
            dy += points[i - j, 1] + points[i + j, 1]
            dz += points[i - j, 2] + points[i + j, 2]
        out[i] = dx * dx + dy * dy + dz * dz
    return out


@njit(cache=True)
def _scatter_about(points, centre, members, count):
    """``1/(count-1) sum (p - centre)(p - centre)^T`` over ``points[members[:count]]``;
    ``count - 1`` because ``centre`` is one of the members and adds nothing."""
    s = np.zeros((3, 3))
    for m in range(count):
        d0 = points[members[m], 0] - centre[0]
        d1 = points[members[m], 1] - centre[1]
        d2 = points[members[m], 2] - centre[2]
        s[0, 0] += d0 * d0
        s[0, 1] += d0 * d1
        s[0, 2] += d0 * d2
        s[1, 1] += d1 * d1
        s[1, 2] += d1 * d2
        s[2, 2] += d2 * d2
    s[1, 0] = s[0, 1]
    s[2, 0] = s[0, 2]
    s[2, 1] = s[1, 2]
    return s / (count - 1)


@njit(cache=True)
def scanline_eigen_score(points, seg_lo, seg_hi, n):
    """Middle eigenvalue of ``1/(2n) sum_{|j|<=n} (p_{i+j} - p_i)(p_{i+j} - p_i)^T``.

    A straight stretch of scan line spreads along one direction only; a bend
    (edge) adds a second one.
    """
    count = points.shape[0]
    out = np.full(count, np.nan)
    members = np.empty(2 * n + 1, dtype=np.int64)
    for i in range(count):
        if i - n < seg_lo[i] or i + n >= seg_hi[i]:
            continue
        for j in range(2 * n + 1):
            members[j] = i - n + j
        out[i] = symmetric_eigen_3x3(_scatter_about(points, points[i], members, 2 * n + 1))[0][1]
    return out


@njit(cache=True)
def nn_eigen_score(points, row, neighbour_idx, min_lines):
    """Smallest eigenvalue of the scatter of each point's nearest neighbours about it.

    ``neighbour_idx`` is (N, K), cKDTree style: ``N`` marks a neighbour not
    found within the search radius. Points missing any of the K neighbours, or
    whose neighbours lie on fewer than ``min_lines`` scan lines (one line is
    always nearly collinear, hence falsely flat), score NaN.
    """
    count = points.shape[0]
    k = neighbour_idx.shape[1]
    out = np.full(count, np.nan)
    for i in range(count):
        complete = True
        for m in range(k):
            if neighbour_idx[i, m] >= count:
                complete = False
                break
        if not complete or distinct_rows(row, neighbour_idx[i], k) < min_lines:
            continue
        out[i] = symmetric_eigen_3x3(_scatter_about(points, points[i], neighbour_idx[i], k))[0][0]
    return out


def curvature_scores(
    points: np.ndarray,
    row: np.ndarray,
    seg_lo: np.ndarray,
    seg_hi: np.ndarray,
    curvature: str = "loam",
    neighbours: int = 4,
    nn_neighbours: int = 4,
    nn_radius: float = 1.0,
    nn_min_lines: int = 2,
) -> np.ndarray:
    """One of the three curvature scores for every point (NaN = no neighbourhood)."""
    if curvature == "loam":
        return loam_curvature(points, seg_lo, seg_hi, neighbours)
    if curvature == "scanline_eigen":
        return scanline_eigen_score(points, seg_lo, seg_hi, neighbours)
    if curvature == "nn_eigen":
        if len(points) == 0:
            return np.zeros(0)
        tree = cKDTree(points)
        _, idx = tree.query(points, k=2 * nn_neighbours + 1, distance_upper_bound=nn_radius, workers=-1)
        return nn_eigen_score(points, row, np.asarray(idx, dtype=np.int64), nn_min_lines)
    raise ValueError(f"unknown curvature {curvature!r}; expected one of {CURVATURES}")
