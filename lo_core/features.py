"""LiDAR feature extraction: curvature scores, LOAM preprocessing, sector selection.

Follows Section III-C of the paper. Every scan line is a contiguous slice of
the scan (points are stored row-major, valid returns only), so "neighbours
along the line" are simply neighbouring indices -- unless a run of dropped
returns opens a column gap, which is treated as a discontinuity: the line is
cut into gap-free *segments* and a point only has a scan-line neighbourhood
if its whole window lies inside its segment.

Three scores rate how curved the surface is at a point (small = planar,
large = edge):

* ``loam``: ``|| sum_{j=1..n} (p_{i-j} + p_{i+j}) - 2n p_i ||^2``, unnormalised,
  as in LOAM's published code;
* ``scanline_eigen``: middle eigenvalue of the paper's scan-line scatter
  ``1/(2n) sum_j (p_{i+j} - p_i)(p_{i+j} - p_i)^T``;
* ``nn_eigen``: smallest eigenvalue of the same scatter over the ``2k+1``
  nearest neighbours in the whole scan (within 1 m, from at least 2 scan
  lines). The neighbour search runs in scipy's cKDTree outside Numba; the
  kernel only does the eigen part.

Scores are NaN where a point has no complete neighbourhood; NaN points are
never selected. The eigen scores are in m^2 like LOAM's but on a different
scale, so each method has its own default thresholds (``DEFAULT_THRESHOLDS``);
the LOAM ones are the paper's reference values. The methods fail where the
paper says they do, on purpose: at a range jump the scan-line scatter is
two collinear clusters, so ``scanline_eigen`` sees the near-side corner as
flat, not as an edge; and ``nn_eigen`` scores nothing where the nearest
neighbours all sit on one scan line (sparse-beam sensors, or many more
columns than rows -- raise ``nn_neighbours`` there).

Numba kernels take and return plain arrays; :func:`extract_features` wires
them together for a :class:`~lo_core.types.Scan`. The plane and line fits
find each feature's neighbours among the features with
:func:`self_k_nearest`, a grid search giving exactly the table a cKDTree
query gave, several times faster on feature clouds.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from lo_core.neighbours import insert_k_best
from lo_core.types import Scan

CURVATURES = ("loam", "scanline_eigen", "nn_eigen")

#: (edge_threshold, planar_threshold) per curvature method. LOAM's are the
#: reference defaults; the eigen ones were tuned on the synthetic twins so that
#: each method emits a similar number of planar features (tests check this).
DEFAULT_THRESHOLDS: dict[str, tuple[float, float]] = {
    "loam": (50.0, 1.0),
    "scanline_eigen": (0.1, 0.01),
    "nn_eigen": (5e-3, 3e-3),
}

#: Sentinel for "no column gap limit" when asking for whole scan lines.
NO_GAP_LIMIT = np.iinfo(np.int32).max


# --------------------------------------------------------------------------- structure


@njit(cache=True)
def line_segments(row, col, max_col_gap):
    """[start, end) of every run of points on one scan line without a column gap
    larger than ``max_col_gap``. With ``max_col_gap=NO_GAP_LIMIT`` these are the
    scan lines themselves."""
    n = row.shape[0]
    starts = np.empty(n, dtype=np.int64)
    ends = np.empty(n, dtype=np.int64)
    count = 0
    if n == 0:
        return starts[:0].copy(), ends[:0].copy()
    starts[0] = 0
    for i in range(1, n):
        if row[i] != row[i - 1] or col[i] - col[i - 1] > max_col_gap:
            ends[count] = i
            count += 1
            starts[count] = i
    ends[count] = n
    count += 1
    return starts[:count].copy(), ends[:count].copy()


def segment_of_each_point(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the [lo, hi) bounds of the segment holding it."""
    lengths = ends - starts
    return np.repeat(starts, lengths), np.repeat(ends, lengths)


# --------------------------------------------------------------------------- preprocessing


@njit(cache=True)
def reject_unreliable(
    points, seg_lo, seg_hi, n, min_range, max_range, occlusion_threshold, parallel_threshold, mask_near_side,
    parallel_at_jumps=True,
):
    """LOAM's mask of points that may become features.

    Rejected: points without ``n`` neighbours each side in their gap-free
    segment (scan-line ends, dropout gaps); points out of range together with
    the neighbours whose window contains them; the ``n`` points on the far
    side of a range jump larger than ``occlusion_threshold`` metres (they may
    be occluded, and their window straddles the jump) -- and, with
    ``mask_near_side``, the ``n`` points on the near side too, which
    nearest-neighbour scores would wrongly call planar; points whose range
    differs from *both* line neighbours by more than ``parallel_threshold``
    times their range (a surface nearly parallel to the beam). Without
    ``parallel_at_jumps`` that last test skips a point whose next neighbour is
    across a range jump, as the reference LOAM's loop does (it moves on once a
    point is at an occlusion), so the near-side corner stays an edge candidate.
    """
    count = points.shape[0]
    ranges = np.sqrt(points[:, 0] ** 2 + points[:, 1] ** 2 + points[:, 2] ** 2)
    valid = np.ones(count, dtype=np.bool_)
    for i in range(count):
        if i - n < seg_lo[i] or i + n >= seg_hi[i]:
            valid[i] = False
    for i in range(count):
        if ranges[i] < min_range or ranges[i] > max_range:
            for j in range(max(seg_lo[i], i - n), min(seg_hi[i], i + n + 1)):
                valid[j] = False
    for i in range(count - 1):
        if i + 1 >= seg_hi[i]:
            continue  # i+1 is across a gap or on another line
        jump = ranges[i + 1] - ranges[i]
        if jump > occlusion_threshold:
            far_lo, far_hi, near_lo, near_hi = i + 1, i + 1 + n, i + 1 - n, i + 1
        elif -jump > occlusion_threshold:
            far_lo, far_hi, near_lo, near_hi = i + 1 - n, i + 1, i + 1, i + 1 + n
        else:
            continue
        for j in range(max(seg_lo[i], far_lo), min(seg_hi[i], far_hi)):
            valid[j] = False
        if mask_near_side:
            for j in range(max(seg_lo[i], near_lo), min(seg_hi[i], near_hi)):
                valid[j] = False
    for i in range(count):
        if i - 1 < seg_lo[i] or i + 1 >= seg_hi[i]:
            continue
        if not parallel_at_jumps and abs(ranges[i + 1] - ranges[i]) > occlusion_threshold:
            continue
        limit = parallel_threshold * ranges[i]
        if abs(ranges[i - 1] - ranges[i]) > limit and abs(ranges[i + 1] - ranges[i]) > limit:
            valid[i] = False
    return valid


# --------------------------------------------------------------------------- 3x3 eigen


@njit(cache=True)
def symmetric_eigen_3x3(a):
    """Ascending eigenvalues and unit eigenvectors (columns) of a symmetric 3x3 matrix.

    Cyclic Jacobi rotations: several times faster than a LAPACK call on
    matrices this small, and -- unlike the closed-form cubic -- accurate for
    the nearly repeated small eigenvalues of points on a line or a plane.
    """
    m = a.copy()
    v = np.empty((3, 3))
    _jacobi_symmetric_3x3(m, v)
    values = np.array([m[0, 0], m[1, 1], m[2, 2]])
    order = np.argsort(values)
    return values[order], v[:, order]


@njit(cache=True, inline="always")
def _jacobi_rotation(app, aqq, apq, arp, arq):
    """The rotation zeroing ``m[p, q]`` (``r`` is the third index): the new
    ``m[p,p], m[q,q], m[r,p], m[r,q]`` and (c, s)."""
    theta = (aqq - app) / (2.0 * apq)
    if abs(theta) > 1e150:
        t = 0.5 / theta
    else:
        t = np.sign(theta) / (abs(theta) + np.sqrt(theta * theta + 1.0))
        if theta == 0.0:
            t = 1.0
    c = 1.0 / np.sqrt(t * t + 1.0)
    s = t * c
    return app - t * apq, aqq + t * apq, c * arp - s * arq, s * arp + c * arq, c, s


@njit(cache=True, inline="always")
def _jacobi_converged(a00, a01, a02, a11, a12, a22):
    off = a01**2 + a02**2 + a12**2
    diag = a00**2 + a11**2 + a22**2
    return off <= 1e-36 * diag or off == 0.0


@njit(cache=True, inline="always")
def _jacobi_sweep(a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22):
    """One cyclic sweep, pairs (0, 1), (0, 2), (1, 2), on the upper triangle ``a`` and the rotations'
    product ``v`` (row-major), all held as scalars (registers): returns the 15 updated values."""
    if a01 != 0.0:  # (p, q, r) = (0, 1, 2)
        a00, a11, a02, a12, c, s = _jacobi_rotation(a00, a11, a01, a02, a12)
        a01 = 0.0
        v00, v01 = c * v00 - s * v01, s * v00 + c * v01
        v10, v11 = c * v10 - s * v11, s * v10 + c * v11
        v20, v21 = c * v20 - s * v21, s * v20 + c * v21
    if a02 != 0.0:  # (0, 2, 1)
        a00, a22, a01, a12, c, s = _jacobi_rotation(a00, a22, a02, a01, a12)
        a02 = 0.0
        v00, v02 = c * v00 - s * v02, s * v00 + c * v02
        v10, v12 = c * v10 - s * v12, s * v10 + c * v12
        v20, v22 = c * v20 - s * v22, s * v20 + c * v22
    if a12 != 0.0:  # (1, 2, 0)
        a11, a22, a01, a02, c, s = _jacobi_rotation(a11, a22, a12, a01, a02)
        a12 = 0.0
        v01, v02 = c * v01 - s * v02, s * v01 + c * v02
        v11, v12 = c * v11 - s * v12, s * v11 + c * v12
        v21, v22 = c * v21 - s * v22, s * v21 + c * v22
    return a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22


@njit(cache=True)
def _jacobi_symmetric_3x3(m, v):
    """In place: diagonalise the symmetric ``m`` (its upper triangle is read) by Jacobi sweeps, and store
    the rotations' product (the eigenvectors, columns in the order of ``m``'s diagonal) in ``v``.
    Allocation-free, for per-point kernels."""
    a00, a01, a02, a11, a12, a22 = m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2]
    v00, v01, v02 = 1.0, 0.0, 0.0
    v10, v11, v12 = 0.0, 1.0, 0.0
    v20, v21, v22 = 0.0, 0.0, 1.0
    for _ in range(32):
        if _jacobi_converged(a00, a01, a02, a11, a12, a22):
            break
        a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22 = _jacobi_sweep(
            a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22)
    m[0, 0], m[1, 1], m[2, 2] = a00, a11, a22
    m[0, 1] = m[1, 0] = a01
    m[0, 2] = m[2, 0] = a02
    m[1, 2] = m[2, 1] = a12
    v[0, 0], v[0, 1], v[0, 2] = v00, v01, v02
    v[1, 0], v[1, 1], v[1, 2] = v10, v11, v12
    v[2, 0], v[2, 1], v[2, 2] = v20, v21, v22


@njit(cache=True)
def _jacobi_symmetric_batch(upper, vectors, count):
    """:func:`_jacobi_symmetric_3x3` on ``count`` matrices at once, bit for
    bit: ``upper`` (B, 6) holds ``m00, m01, m02, m11, m12, m22`` per matrix and
    is diagonalised in place; ``vectors`` (B, 9) receives the eigenvectors,
    row-major. Each sweep runs over all unconverged matrices, so the long
    division/square-root chains of different matrices overlap in the CPU
    instead of running one after another."""
    active = np.arange(count)
    for b in range(count):
        for e in range(9):
            vectors[b, e] = 1.0 if e % 4 == 0 else 0.0
    n_active = count
    for _ in range(32):
        kept = 0
        for t in range(n_active):
            b = active[t]
            a00, a01, a02 = upper[b, 0], upper[b, 1], upper[b, 2]
            a11, a12, a22 = upper[b, 3], upper[b, 4], upper[b, 5]
            if _jacobi_converged(a00, a01, a02, a11, a12, a22):
                continue
            a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22 = _jacobi_sweep(
                a00, a01, a02, a11, a12, a22, vectors[b, 0], vectors[b, 1], vectors[b, 2],
                vectors[b, 3], vectors[b, 4], vectors[b, 5], vectors[b, 6], vectors[b, 7], vectors[b, 8])
            upper[b, 0], upper[b, 1], upper[b, 2] = a00, a01, a02
            upper[b, 3], upper[b, 4], upper[b, 5] = a11, a12, a22
            vectors[b, 0], vectors[b, 1], vectors[b, 2] = v00, v01, v02
            vectors[b, 3], vectors[b, 4], vectors[b, 5] = v10, v11, v12
            vectors[b, 6], vectors[b, 7], vectors[b, 8] = v20, v21, v22
            active[kept] = b
            kept += 1
        n_active = kept
        if n_active == 0:
            break


@njit(cache=True)
def _float_less(a, b):
    """Numba's (and NumPy's) sort order for floats: NaN last."""
    return a < b or (np.isnan(b) and not np.isnan(a))


@njit(cache=True)
def _diagonal_order(m, order):
    """``order`` := ``np.argsort([m[0,0], m[1,1], m[2,2]])`` (a stable
    insertion sort, which is what ``np.argsort`` runs on three values)."""
    order[0] = 0
    order[1] = 1
    order[2] = 2
    for i in range(1, 3):
        k = order[i]
        value = m[k, k]
        j = i
        while j > 0 and _float_less(value, m[order[j - 1], order[j - 1]]):
            order[j] = order[j - 1]
            j -= 1
        order[j] = k


# --------------------------------------------------------------------------- scores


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
        if not complete or _distinct_rows(row, neighbour_idx[i], k) < min_lines:
            continue
        out[i] = symmetric_eigen_3x3(_scatter_about(points, points[i], neighbour_idx[i], k))[0][0]
    return out


@njit(cache=True)
def _distinct_rows(row, members, count):
    return _count_distinct_rows(row, members, count, np.empty(count, dtype=row.dtype))


@njit(cache=True)
def _count_distinct_rows(row, members, count, seen):
    """Distinct ``row`` values among ``members[:count]``; ``seen`` is scratch of length >= count."""
    distinct = 0
    for m in range(count):
        r = row[members[m]]
        new = True
        for s in range(distinct):
            if seen[s] == r:
                new = False
                break
        if new:
            seen[distinct] = r
            distinct += 1
    return distinct


# --------------------------------------------------------------------------- selection


def select_features(
    scores, valid, line_starts, line_ends, n_sectors, n, max_edge, max_planar, max_point,
    edge_threshold, planar_threshold, suppress=None,
):
    """Edge, planar and point feature indices (sorted), chosen sector by sector.

    Each scan line is cut into ``n_sectors`` sectors of (nearly) equal point
    count. In each, the highest scores above ``edge_threshold`` become edges
    (at most ``max_edge``), then the lowest below ``planar_threshold`` become
    planar (at most ``max_planar``). Picking a feature makes its ``n`` line
    neighbours each side unavailable (LOAM's non-maximum suppression), so
    edges are never planar and features spread out; ``suppress`` sets another
    count (the reference LOAM's loop makes ``n - 1`` unavailable). Point features are the
    sector's edge and planar locations, thinned evenly to ``max_point``.
    Equal scores rank by index (lower first among planar candidates, higher
    first among edge candidates, as a stable sort would). Lines must not
    overlap (scan lines and their segments never do).

    The ranking is one NumPy argsort (vectorised, several times faster than
    sorting each sector in Numba) of the scores that can be picked at all
    -- finite, valid, and beyond a threshold -- which also keeps out the
    NaNs that would drop NumPy onto a ten times slower path.
    """
    scores = np.ascontiguousarray(scores, dtype=np.float64)
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    # what the edge and planar loops accept, as they test it (a NaN threshold accepts all)
    pickable = ~(scores <= edge_threshold) | (scores < planar_threshold)
    candidates = np.flatnonzero(valid & np.isfinite(scores) & pickable)
    order = candidates[np.argsort(scores[candidates])]
    return select_features_in_order(
        order, scores, valid,
        np.ascontiguousarray(line_starts, dtype=np.int64), np.ascontiguousarray(line_ends, dtype=np.int64),
        n_sectors, n, max_edge, max_planar, max_point, edge_threshold, planar_threshold,
        n if suppress is None else suppress,
    )


@njit(cache=True)
def select_features_in_order(
    order, scores, valid, line_starts, line_ends, n_sectors, n, max_edge, max_planar, max_point,
    edge_threshold, planar_threshold, suppress=-1,
):
    """:func:`select_features`, given ``order``: indices of (at least) every
    point that may be picked -- valid, finite score above ``edge_threshold``
    or below ``planar_threshold`` -- ascending by score, ties in any order.
    Other points in ``order`` are ignored; ``suppress`` -1 means ``n``."""
    count = scores.shape[0]
    if suppress < 0:
        suppress = n
    available = valid.copy()
    for i in range(count):
        if not np.isfinite(scores[i]):
            available[i] = False
    n_lines = line_starts.shape[0]
    sector_of = np.full(count, -1, dtype=np.int64)
    for line in range(n_lines):
        s0 = line_starts[line]
        s1 = line_ends[line]
        for sector in range(n_sectors):
            a = s0 + ((s1 - s0) * sector) // n_sectors
            b = s0 + ((s1 - s0) * (sector + 1)) // n_sectors
            for i in range(a, b):
                sector_of[i] = line * n_sectors + sector

    # Candidates (available points, by score then index) grouped by sector,
    # by a counting sort that keeps the global order within each sector.
    n_total = n_lines * n_sectors
    bounds = np.zeros(n_total + 1, dtype=np.int64)
    for r in range(order.shape[0]):
        i = order[r]
        if available[i] and sector_of[i] >= 0:
            bounds[sector_of[i] + 1] += 1
    for s in range(n_total):
        bounds[s + 1] += bounds[s]
    cursor = bounds[:-1].copy()
    candidates = np.empty(bounds[n_total], dtype=np.int64)
    for r in range(order.shape[0]):
        i = order[r]
        if available[i] and sector_of[i] >= 0:
            candidates[cursor[sector_of[i]]] = i
            cursor[sector_of[i]] += 1
    start = 0
    while start < candidates.shape[0]:  # equal scores (in one sector) -> index order
        stop = start + 1
        while (
            stop < candidates.shape[0]
            and scores[candidates[stop]] == scores[candidates[start]]
            and sector_of[candidates[stop]] == sector_of[candidates[start]]
        ):
            stop += 1
        if stop - start > 1:
            candidates[start:stop] = np.sort(candidates[start:stop])
        start = stop

    is_edge = np.zeros(count, dtype=np.bool_)
    is_planar = np.zeros(count, dtype=np.bool_)
    is_point = np.zeros(count, dtype=np.bool_)
    picked = np.empty(count, dtype=np.int64)
    for line in range(n_lines):
        s0 = line_starts[line]
        s1 = line_ends[line]
        for sector in range(n_sectors):
            a = s0 + ((s1 - s0) * sector) // n_sectors
            b = s0 + ((s1 - s0) * (sector + 1)) // n_sectors
            if b <= a:
                continue
            first = bounds[line * n_sectors + sector]
            last = bounds[line * n_sectors + sector + 1]
            taken = 0
            for k in range(last - 1, first - 1, -1):
                if taken >= max_edge:
                    break
                i = candidates[k]
                if scores[i] <= edge_threshold:
                    break
                if available[i]:
                    is_edge[i] = True
                    taken += 1
                    for j in range(max(s0, i - suppress), min(s1, i + suppress + 1)):
                        available[j] = False
            taken = 0
            for k in range(first, last):
                if taken >= max_planar:
                    break
                i = candidates[k]
                if not scores[i] < planar_threshold:
                    break
                if available[i]:
                    is_planar[i] = True
                    taken += 1
                    for j in range(max(s0, i - suppress), min(s1, i + suppress + 1)):
                        available[j] = False
            found = 0
            for i in range(a, b):
                if is_edge[i] or is_planar[i]:
                    picked[found] = i
                    found += 1
            keep = min(found, max_point)
            for m in range(keep):
                is_point[picked[(m * found) // keep]] = True
    return np.nonzero(is_edge)[0], np.nonzero(is_planar)[0], np.nonzero(is_point)[0]


# --------------------------------------------------------------------------- geometry


@njit(cache=True)
def fit_plane_normals(cloud, cloud_row, neighbour_idx, min_points, min_lines, max_mean_distance):
    """Plane through each query's neighbours in ``cloud``: (normals, centroids, valid).

    ``neighbour_idx`` is (Q, K) cKDTree style (``len(cloud)`` = not found; the
    search radius is the tree query's). A plane needs ``min_points``
    neighbours on at least ``min_lines`` scan lines and a mean point-to-plane
    distance of at most ``max_mean_distance``. Normals face the cloud's origin
    (the sensor, for a scan).
    """
    q_count, k = neighbour_idx.shape
    m_count = cloud.shape[0]
    normals = np.zeros((q_count, 3))
    centroids = np.zeros((q_count, 3))
    valid = np.zeros(q_count, dtype=np.bool_)
    members = np.empty(k, dtype=np.int64)
    seen = np.empty(k, dtype=cloud_row.dtype)
    centroid = np.empty(3)
    scatter = np.empty((3, 3))
    order = np.empty(3, dtype=np.int64)
    # Blocks of queries: scatters first, then their eigen problems in one batch.
    block = 256
    block_query = np.empty(block, dtype=np.int64)
    block_centroid = np.empty((block, 3))
    block_upper = np.empty((block, 6))
    block_vectors = np.empty((block, 9))
    for q0 in range(0, q_count, block):
        queued = 0
        for q in range(q0, min(q0 + block, q_count)):
            found = _found_neighbours(neighbour_idx[q], m_count, members)
            if found < min_points or _count_distinct_rows(cloud_row, members, found, seen) < min_lines:
                continue
            _mean_and_scatter_into(cloud, members, found, centroid, scatter)
            block_query[queued] = q
            for d in range(3):
                block_centroid[queued, d] = centroid[d]
            block_upper[queued, 0] = scatter[0, 0]
            block_upper[queued, 1] = scatter[0, 1]
            block_upper[queued, 2] = scatter[0, 2]
            block_upper[queued, 3] = scatter[1, 1]
            block_upper[queued, 4] = scatter[1, 2]
            block_upper[queued, 5] = scatter[2, 2]
            queued += 1
        _jacobi_symmetric_batch(block_upper, block_vectors, queued)
        for t in range(queued):
            q = block_query[t]
            found = _found_neighbours(neighbour_idx[q], m_count, members)
            scatter[0, 0] = block_upper[t, 0]
            scatter[1, 1] = block_upper[t, 3]
            scatter[2, 2] = block_upper[t, 5]
            _diagonal_order(scatter, order)
            n0 = block_vectors[t, order[0]]
            n1 = block_vectors[t, 3 + order[0]]
            n2 = block_vectors[t, 6 + order[0]]
            c0, c1, c2 = block_centroid[t, 0], block_centroid[t, 1], block_centroid[t, 2]
            spread = 0.0
            for m in range(found):
                p = members[m]
                spread += abs(n0 * (cloud[p, 0] - c0) + n1 * (cloud[p, 1] - c1) + n2 * (cloud[p, 2] - c2))
            if spread / found > max_mean_distance:
                continue
            if n0 * c0 + n1 * c1 + n2 * c2 > 0.0:
                n0, n1, n2 = -n0, -n1, -n2
            normals[q, 0] = n0
            normals[q, 1] = n1
            normals[q, 2] = n2
            centroids[q, 0] = c0
            centroids[q, 1] = c1
            centroids[q, 2] = c2
            valid[q] = True
    return normals, centroids, valid


@njit(cache=True)
def solve_3x3_lu(a, b):
    """``(x, det)`` of ``a x = b`` for a 3x3 ``a``, by LU with partial pivoting in LAPACK's order (getrf:
    the first largest pivot, multipliers scaled by its reciprocal; getrs: forward, then back substitution);
    ``x`` is NaN where a pivot is 0. ``a`` and ``b`` are left as they are."""
    lu = a.copy()
    x = b.copy()
    sign = 1.0
    for k in range(3):
        p = k
        for i in range(k + 1, 3):
            if abs(lu[i, k]) > abs(lu[p, k]):
                p = i
        if p != k:
            sign = -sign
            for j in range(3):
                lu[k, j], lu[p, j] = lu[p, j], lu[k, j]
            x[k], x[p] = x[p], x[k]
        if lu[k, k] == 0.0:
            return np.full(3, np.nan), 0.0
        r = 1.0 / lu[k, k]
        for i in range(k + 1, 3):
            lu[i, k] *= r
            for j in range(k + 1, 3):
                lu[i, j] -= lu[i, k] * lu[k, j]
    det = sign * lu[0, 0] * lu[1, 1] * lu[2, 2]
    for i in range(1, 3):
        for j in range(i):
            x[i] -= lu[i, j] * x[j]
    for i in range(2, -1, -1):
        for j in range(i + 1, 3):
            x[i] -= lu[i, j] * x[j]
        x[i] /= lu[i, i]
    return x, det


@njit(cache=True)
def fit_planes_algebraic(cloud, cloud_row, neighbour_idx, min_points, min_lines, max_offset, through_nearest):
    """The reference LOAM's plane fit (``geometry_internal::fitPlane``): (normals, origins, valid).

    For each query's neighbours ``p_m`` (``neighbour_idx`` sorted nearest first,
    cKDTree style), the least-squares ``a`` of ``p_m . a = 1`` gives the normal
    ``n = a / |a|`` (facing away from the origin) and the plane ``n . p = 1 / |a|``
    through ``origin = a / |a|^2``; with ``through_nearest`` the plane passes
    through the nearest neighbour ``p_0`` instead (the paper's fork of LOAM). The
    guard is the *signed* mean offset ``mean(n . (p_m - origin))``, rejected above
    ``max_offset``: one-sided, and near zero for the least-squares plane, so it
    seldom rejects. Needs ``min_points`` neighbours on ``min_lines`` scan lines.
    """
    q_count, k = neighbour_idx.shape
    m_count = cloud.shape[0]
    normals = np.zeros((q_count, 3))
    origins = np.zeros((q_count, 3))
    valid = np.zeros(q_count, dtype=np.bool_)
    members = np.empty(k, dtype=np.int64)
    seen = np.empty(k, dtype=cloud_row.dtype)
    ata = np.empty((3, 3))
    atb = np.empty(3)
    for q in range(q_count):
        found = _found_neighbours(neighbour_idx[q], m_count, members)
        if found < min_points or _count_distinct_rows(cloud_row, members, found, seen) < min_lines:
            continue
        for a in range(3):
            atb[a] = 0.0
            for b in range(3):
                ata[a, b] = 0.0
        for m in range(found):
            p = members[m]
            for a in range(3):
                atb[a] += cloud[p, a]
                for b in range(3):
                    ata[a, b] += cloud[p, a] * cloud[p, b]
        # np.linalg.det and solve call LAPACK per plane, 1.5 us a plane, half of a 128-beam scan's
        # reference-preset registration: the same LU with partial pivoting, inline (solve_3x3_lu)
        abc, det = solve_3x3_lu(ata, atb)
        if abs(det) < 1e-300:
            continue
        norm_sq = abc[0] ** 2 + abc[1] ** 2 + abc[2] ** 2
        if not norm_sq > 0.0:
            continue
        norm = np.sqrt(norm_sq)
        n0, n1, n2 = abc[0] / norm, abc[1] / norm, abc[2] / norm
        if through_nearest:
            o0, o1, o2 = cloud[members[0], 0], cloud[members[0], 1], cloud[members[0], 2]
        else:
            o0, o1, o2 = abc[0] / norm_sq, abc[1] / norm_sq, abc[2] / norm_sq
        offset = 0.0
        for m in range(found):
            p = members[m]
            offset += n0 * (cloud[p, 0] - o0) + n1 * (cloud[p, 1] - o1) + n2 * (cloud[p, 2] - o2)
        if offset / found > max_offset:
            continue
        normals[q, 0] = n0
        normals[q, 1] = n1
        normals[q, 2] = n2
        origins[q, 0] = o0
        origins[q, 1] = o1
        origins[q, 2] = o2
        valid[q] = True
    return normals, origins, valid


@njit(cache=True)
def fit_edge_directions(cloud, neighbour_idx, min_points, min_linearity):
    """Line through each query's neighbours in ``cloud``: (directions, centroids, valid).

    The direction is the principal eigenvector of the neighbours' covariance;
    the fit is line-like if the largest eigenvalue exceeds ``min_linearity``
    times the middle one (LOAM uses 3). Directions are signed so that their
    largest component is positive.
    """
    q_count, k = neighbour_idx.shape
    m_count = cloud.shape[0]
    directions = np.zeros((q_count, 3))
    centroids = np.zeros((q_count, 3))
    valid = np.zeros(q_count, dtype=np.bool_)
    members = np.empty(k, dtype=np.int64)
    centroid = np.empty(3)
    scatter = np.empty((3, 3))
    vectors = np.empty((3, 3))
    order = np.empty(3, dtype=np.int64)
    for q in range(q_count):
        found = _found_neighbours(neighbour_idx[q], m_count, members)
        if found < min_points:
            continue
        _mean_and_scatter_into(cloud, members, found, centroid, scatter)
        _jacobi_symmetric_3x3(scatter, vectors)
        _diagonal_order(scatter, order)
        if not scatter[order[2], order[2]] > min_linearity * scatter[order[1], order[1]]:
            continue
        c = order[2]
        largest = _argmax_abs3(vectors[0, c], vectors[1, c], vectors[2, c])
        sign = -1.0 if vectors[largest, c] < 0.0 else 1.0
        for d in range(3):
            directions[q, d] = sign * vectors[d, c]
            centroids[q, d] = centroid[d]
        valid[q] = True
    return directions, centroids, valid


@njit(cache=True)
def _argmax_abs3(a, b, c):
    """``np.argmax(np.abs([a, b, c]))``: the first largest, or the first NaN."""
    values = (abs(a), abs(b), abs(c))
    best = 0
    if np.isnan(values[0]):
        return 0
    for i in range(1, 3):
        if np.isnan(values[i]):
            return i
        if values[i] > values[best]:
            best = i
    return best


@njit(cache=True)
def _found_neighbours(neighbours, missing, members):
    found = 0
    for m in range(neighbours.shape[0]):
        if neighbours[m] < missing:
            members[found] = neighbours[m]
            found += 1
    return found


@njit(cache=True)
def _mean_and_scatter_into(cloud, members, count, centroid, scatter):
    """Mean and ``1/count sum (p - mean)(p - mean)^T`` of ``cloud[members[:count]]``,
    written into the (3,) and (3, 3) buffers."""
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    for m in range(count):
        p = members[m]
        c0 += cloud[p, 0]
        c1 += cloud[p, 1]
        c2 += cloud[p, 2]
    c0 /= count
    c1 /= count
    c2 /= count
    s00 = s01 = s02 = s11 = s12 = s22 = 0.0
    for m in range(count):
        p = members[m]
        d0 = cloud[p, 0] - c0
        d1 = cloud[p, 1] - c1
        d2 = cloud[p, 2] - c2
        s00 += d0 * d0
        s01 += d0 * d1
        s02 += d0 * d2
        s11 += d1 * d1
        s12 += d1 * d2
        s22 += d2 * d2
    centroid[0] = c0
    centroid[1] = c1
    centroid[2] = c2
    scatter[0, 0] = s00 / count
    scatter[0, 1] = scatter[1, 0] = s01 / count
    scatter[0, 2] = scatter[2, 0] = s02 / count
    scatter[1, 1] = s11 / count
    scatter[1, 2] = scatter[2, 1] = s12 / count
    scatter[2, 2] = s22 / count


@njit(cache=True)
def _column_grid(cloud, radius):
    """The dense grid of square x-y columns :func:`self_k_nearest` searches: ``(finite, x_lo, y_lo,
    cell, nx, ny, col_x, col_y, starts, sorted_xyz, sorted_id)``, points sorted by column (x-major),
    each column in index order; ``starts`` are the columns' CSR offsets."""
    n = cloud.shape[0]
    finite = np.empty(n, dtype=np.bool_)
    x_lo = y_lo = np.inf
    x_hi = y_hi = -np.inf
    for i in range(n):
        finite[i] = np.isfinite(cloud[i, 0]) and np.isfinite(cloud[i, 1]) and np.isfinite(cloud[i, 2])
        if finite[i]:
            x_lo = min(x_lo, cloud[i, 0])
            x_hi = max(x_hi, cloud[i, 0])
            y_lo = min(y_lo, cloud[i, 1])
            y_hi = max(y_hi, cloud[i, 1])
    if not x_lo <= x_hi:  # no finite point: one empty column
        x_lo = x_hi = y_lo = y_hi = 0.0
    max_cells = 8 * n + 16384
    cell = 0.25 * radius
    area = (x_hi - x_lo + cell) * (y_hi - y_lo + cell)
    if area > max_cells * cell * cell:
        cell = np.sqrt(area / max_cells)
    while (np.floor((x_hi - x_lo) / cell) + 1.0) * (np.floor((y_hi - y_lo) / cell) + 1.0) > max_cells:
        cell *= 1.125
    nx = np.int64(np.floor((x_hi - x_lo) / cell)) + 1
    ny = np.int64(np.floor((y_hi - y_lo) / cell)) + 1

    # Counting sort of the points by column, each column in index order.
    col_x = np.zeros(n, dtype=np.int64)
    col_y = np.zeros(n, dtype=np.int64)
    starts = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        if finite[i]:
            col_x[i] = min(np.int64((cloud[i, 0] - x_lo) / cell), nx - 1)
            col_y[i] = min(np.int64((cloud[i, 1] - y_lo) / cell), ny - 1)
            starts[col_x[i] * ny + col_y[i] + 1] += 1
    for c in range(1, nx * ny + 1):
        starts[c] += starts[c - 1]
    cursor = starts[:-1].copy()
    sorted_xyz = np.empty((starts[nx * ny], 3))
    sorted_id = np.empty(starts[nx * ny], dtype=np.int64)
    for i in range(n):
        if finite[i]:
            c = col_x[i] * ny + col_y[i]
            s = cursor[c]
            cursor[c] += 1
            sorted_xyz[s, 0] = cloud[i, 0]
            sorted_xyz[s, 1] = cloud[i, 1]
            sorted_xyz[s, 2] = cloud[i, 2]
            sorted_id[s] = i
    return finite, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz, sorted_id


@njit(cache=True)
def _column_k_nearest(q, cloud, radius, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz, sorted_id,
                      sorted_line, skip_line, out):
    """Fill ``out[q]`` with the query's nearest points in the column grid, leaving out those whose
    ``sorted_line`` equals ``skip_line``."""
    k = out.shape[1]
    best_sq = np.empty(k)
    best_id = np.empty(k, dtype=np.int64)
    qx, qy, qz = cloud[q, 0], cloud[q, 1], cloud[q, 2]
    cx, cy = col_x[q], col_y[q]
    left = x_lo + cx * cell
    bottom = y_lo + cy * cell
    margin = max(min(qx - left, left + cell - qx, qy - bottom, bottom + cell - qy), 0.0)
    r_sq = radius * radius
    # Columns more than this many away cannot hold a point within the radius
    # (one extra for rounding in the column of a point).
    reach_cols = np.int64(np.ceil(radius / cell)) + 1
    # Shrinks the stopping distance well past any rounding of the column bounds.
    tolerance = 1e-6 * cell
    found = 0
    limit = r_sq  # squared distance a point must be within (strictly) to count
    for r in range(1, reach_cols + 1):
        # Square ring r around the query's column (ring 1 includes the
        # column itself); stop once nothing unseen can be closer.
        if r > 1:
            reach = margin + (r - 1) * cell - tolerance
            if found == k and reach > 0.0 and best_sq[k - 1] < reach * reach:
                break
        for ix in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
            full = r == 1 or ix == cx - r or ix == cx + r
            for part in range(1 if full else 2):
                if full:
                    y0, y1 = max(cy - r, 0), min(cy + r, ny - 1)
                else:
                    y0 = y1 = cy - r if part == 0 else cy + r
                    if y0 < 0 or y0 >= ny:
                        continue
                for s in range(starts[ix * ny + y0], starts[ix * ny + y1 + 1]):
                    dx = sorted_xyz[s, 0] - qx
                    dy = sorted_xyz[s, 1] - qy
                    dz = sorted_xyz[s, 2] - qz
                    d_sq = dx * dx + dy * dy + dz * dz
                    if d_sq > limit or not d_sq < r_sq or sorted_line[s] == skip_line:
                        continue
                    j = sorted_id[s]
                    if found == k and d_sq == best_sq[k - 1] and j > best_id[k - 1]:
                        continue
                    found = insert_k_best(best_sq, best_id, found, d_sq, j)
                    if found == k:
                        limit = best_sq[k - 1]
    for m in range(found):
        out[q, m] = best_id[m]


@njit(cache=True, parallel=True)
def self_k_nearest(cloud, k, radius):
    """For every point of ``cloud``, its ``k`` nearest points of ``cloud``
    (itself included) closer than ``radius``: ``cKDTree(cloud).query(cloud, k,
    distance_upper_bound=radius)[1]`` as a (N, k) int64 table.

    Rows are sorted by distance, ties by index; ``N`` pads missing neighbours.
    Like the tree's, the bound is strict, and points that are not finite are
    nobody's neighbour and have none. Needs a finite ``radius > 0``.

    The search runs on a dense grid of square x-y columns, about a quarter
    of ``radius`` wide (wider if the cloud's footprint would need too many),
    visited in square rings of growing size around the query's column until
    no unseen column can hold a closer point -- feature clouds are dense
    near the sensor, where the k nearest are much closer than the radius.
    Columns are stored x-major, so a run of columns along y is one
    contiguous stretch of points, scanned without branching on columns.
    """
    n = cloud.shape[0]
    out = np.full((n, k), n, dtype=np.int64)
    if k <= 0 or n == 0:
        return out
    finite, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz, sorted_id = _column_grid(cloud, radius)
    for q in prange(n):  # queries are independent: each fills only its own row
        if finite[q]:
            # point ids are never -1: nothing is left out
            _column_k_nearest(q, cloud, radius, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz,
                              sorted_id, sorted_id, -1, out)
    return out


@njit(cache=True, parallel=True)
def self_k_nearest_other_lines(cloud, line, k, radius, queries):
    """:func:`self_k_nearest` for the points where ``queries`` (N,) is true, among the points on
    scan lines other than each query's own (``line`` (N,) int64); other rows are all padding.
    LOAM's original plane fit takes a point from the next scan line, where a point's nearest are
    all on its own line (far ground rings of a sparse LiDAR)."""
    n = cloud.shape[0]
    out = np.full((n, k), n, dtype=np.int64)
    if k <= 0 or n == 0:
        return out
    finite, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz, sorted_id = _column_grid(cloud, radius)
    sorted_line = line[sorted_id]
    for q in prange(n):
        if finite[q] and queries[q]:
            _column_k_nearest(q, cloud, radius, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz,
                              sorted_id, sorted_line, line[q], out)
    return out


@njit(cache=True)
def lacking_other_lines(nearest, line, count, missing):
    """Whether fewer than ``count`` of each row of ``nearest`` (N, K; ``missing`` pads) lie on
    other scan lines than the query's (``line`` (N,))."""
    n, k = nearest.shape
    lacking = np.zeros(n, dtype=np.bool_)
    for q in range(n):
        others = 0
        for j in range(k):
            c = nearest[q, j]
            if c != missing and line[c] != line[q]:
                others += 1
        lacking[q] = others < count
    return lacking


@njit(cache=True)
def neighbours_across_lines(nearest, other_lines, missing):
    """Neighbour tables merged so that other scan lines are represented: each row of ``other_lines``
    (N, M: the M nearest on other lines) joined by the nearest entries of ``nearest`` (N, K) that are
    not among them, K in all; ``missing`` pads both: the farthest same-line points give way. A
    row of ``other_lines`` that is all padding leaves the row of ``nearest`` as it is."""
    n, k = nearest.shape
    m_count = other_lines.shape[1]
    out = np.full((n, k), missing, dtype=np.int64)
    for q in range(n):
        others = 0
        for m in range(m_count):
            if other_lines[q, m] != missing:
                others += 1
        taken = 0
        for j in range(k):
            c = nearest[q, j]
            if taken >= k - others or c == missing:
                break
            is_other = False
            for m in range(m_count):
                if other_lines[q, m] == c:
                    is_other = True
                    break
            if not is_other:
                out[q, taken] = c
                taken += 1
        for m in range(m_count):
            if other_lines[q, m] != missing and taken < k:
                out[q, taken] = other_lines[q, m]
                taken += 1
    return out


# --------------------------------------------------------------------------- wiring


@dataclass
class ScanFeatures:
    """Features of one scan; every ``*_idx`` indexes the scan's points."""

    valid: np.ndarray  # (N,) bool, passed preprocessing
    score: np.ndarray  # (N,) float, curvature score (NaN = no neighbourhood)
    edge_idx: np.ndarray  # (E,) int64
    planar_idx: np.ndarray  # (P,) int64
    point_idx: np.ndarray  # (Q,) int64, a subset of edge_idx | planar_idx
    planar_normals: np.ndarray  # (P, 3), facing the sensor
    planar_centroids: np.ndarray  # (P, 3)
    planar_fit_ok: np.ndarray  # (P,) bool
    edge_directions: np.ndarray  # (E, 3)
    edge_centroids: np.ndarray  # (E, 3)
    edge_fit_ok: np.ndarray  # (E,) bool
    plane_neighbours: np.ndarray | None = None  # (P, K) planar features each plane was fitted on
    edge_neighbours: np.ndarray | None = None  # (E, K) edge features each line was fitted on


@dataclass(frozen=True)
class GeometryFit:
    """How planes and lines are fitted to a scan's planar and edge features: registration's settings of
    the same names (``RegistrationConfig`` holds their defaults, the reference's values)."""

    plane_neighbours: int
    plane_min_points: int | None  # None: all of plane_neighbours
    plane_radius: float
    plane_min_lines: int
    plane_other_lines: int
    plane_max_mean_distance: float
    edge_neighbours: int
    edge_radius: float
    edge_min_points: int
    edge_min_linearity: float

    @classmethod
    def of(cls, registration) -> GeometryFit:
        """The fit a registration configuration (or anything with these fields) describes."""
        return cls(**{f.name: getattr(registration, f.name) for f in fields(cls)})


def default_fit() -> GeometryFit:
    from lo_core.config import RegistrationConfig

    return GeometryFit.of(RegistrationConfig())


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


def extract_features(
    scan: Scan,
    curvature: str = "loam",
    *,
    neighbours: int = 4,
    sectors: int = 6,
    max_edge: int = 10,
    max_planar: int = 50,
    max_point: int = 50,
    edge_threshold: float | None = None,
    planar_threshold: float | None = None,
    occlusion_threshold: float = 0.9,
    parallel_threshold: float = 0.01,
    min_range: float = 0.0,
    max_range: float = np.inf,
    max_col_gap: int = 2,
    suppress: int | None = None,
    parallel_at_jumps: bool = True,
    nn_neighbours: int | None = None,
    nn_radius: float = 1.0,
    nn_min_lines: int = 2,
    fit: GeometryFit | None = None,
) -> ScanFeatures:
    """Edge, planar and point features of a scan, with plane normals and edge lines.

    Thresholds left at ``None`` take ``DEFAULT_THRESHOLDS[curvature]``. Pass
    the sensor's ``min_range``/``max_range``. A column gap of more than
    ``max_col_gap`` columns (dropped returns) breaks a scan line.
    ``nn_neighbours`` is the k of ``nn_eigen`` (2k+1 neighbours), by default
    ``neighbours``; sensors with many more columns than rows need a larger k
    to reach the next scan line.

    Planes and lines are fitted by :func:`fit_geometry` as ``fit`` says (``None``: not fitted).
    """
    if curvature not in CURVATURES:
        raise ValueError(f"unknown curvature {curvature!r}; expected one of {CURVATURES}")
    default_edge, default_planar = DEFAULT_THRESHOLDS[curvature]
    edge_threshold = default_edge if edge_threshold is None else edge_threshold
    planar_threshold = default_planar if planar_threshold is None else planar_threshold

    points = np.ascontiguousarray(scan.points, dtype=np.float64)
    row = np.ascontiguousarray(scan.row)
    col = np.ascontiguousarray(scan.col)
    line_starts, line_ends = line_segments(row, col, NO_GAP_LIMIT)
    seg_lo, seg_hi = segment_of_each_point(*line_segments(row, col, max_col_gap))

    valid = reject_unreliable(
        points, seg_lo, seg_hi, neighbours, min_range, max_range, occlusion_threshold, parallel_threshold,
        curvature == "nn_eigen", parallel_at_jumps,
    )
    score = curvature_scores(
        points, row, seg_lo, seg_hi, curvature, neighbours,
        neighbours if nn_neighbours is None else nn_neighbours, nn_radius, nn_min_lines,
    )
    edge_idx, planar_idx, point_idx = select_features(
        score, valid, line_starts, line_ends, sectors, neighbours, max_edge, max_planar, max_point,
        edge_threshold, planar_threshold, suppress,
    )

    features = ScanFeatures(valid, score, edge_idx, planar_idx, point_idx, *_no_geometry(len(planar_idx), len(edge_idx)))
    return features if fit is None else fit_geometry(points, row, features, fit)


def _no_geometry(planes: int, lines: int) -> tuple:
    """Empty fits (normals, centroids, ok, directions, centroids, ok) and no neighbour tables."""
    return (np.zeros((planes, 3)), np.zeros((planes, 3)), np.zeros(planes, dtype=bool),
            np.zeros((lines, 3)), np.zeros((lines, 3)), np.zeros(lines, dtype=bool), None, None)


def fit_geometry(points: np.ndarray, row: np.ndarray, features: ScanFeatures, fit: GeometryFit,
                 same_neighbours: bool = False) -> ScanFeatures:
    """``features`` with a plane fitted at each planar feature and a line at each edge feature.

    They are fitted among the scan's own planar and edge features, as registration fits them in a
    target scan: the nearest *raw* points of a point are almost all on its own scan line (columns
    are denser than rows), so a plane through them fails the two-lines test and a line through
    them traces the scan line rather than the edge. With ``plane_other_lines`` some of a plane's
    points are the nearest on other lines, as in Zhang and Singh's LOAM
    (:func:`neighbours_across_lines`). With ``same_neighbours`` the fits reuse the neighbour
    tables ``features`` were fitted on: the same scan's points, moved a little (dewarped again).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    planar_idx, edge_idx = features.planar_idx, features.edge_idx
    normals, plane_centroids, plane_ok, directions, edge_centroids, edge_ok, _, _ = _no_geometry(
        len(planar_idx), len(edge_idx))
    plane_table = features.plane_neighbours if same_neighbours else None
    edge_table = features.edge_neighbours if same_neighbours else None
    if len(planar_idx):
        planar_points = points[planar_idx]
        if plane_table is None:
            plane_table = feature_neighbours(planar_points, min(fit.plane_neighbours, len(planar_idx)),
                                             fit.plane_radius)
            if fit.plane_other_lines:
                # only where the nearest do not already span other lines (most, on dense sensors)
                lines = np.ascontiguousarray(row[planar_idx], dtype=np.int64)
                lacking = lacking_other_lines(plane_table, lines, fit.plane_other_lines, len(planar_points))
                other = self_k_nearest_other_lines(planar_points, lines, fit.plane_other_lines,
                                                   float(fit.plane_radius), lacking)
                plane_table = neighbours_across_lines(plane_table, other, len(planar_points))
        min_points = fit.plane_neighbours if fit.plane_min_points is None else fit.plane_min_points
        normals, plane_centroids, plane_ok = fit_plane_normals(
            planar_points, row[planar_idx], plane_table, min_points, fit.plane_min_lines, fit.plane_max_mean_distance)
    if len(edge_idx):
        edge_points = points[edge_idx]
        if edge_table is None:
            edge_table = feature_neighbours(edge_points, min(fit.edge_neighbours, len(edge_idx)), fit.edge_radius)
        directions, edge_centroids, edge_ok = fit_edge_directions(
            edge_points, edge_table, fit.edge_min_points, fit.edge_min_linearity)
    return replace(features, planar_normals=normals, planar_centroids=plane_centroids, planar_fit_ok=plane_ok,
                   edge_directions=directions, edge_centroids=edge_centroids, edge_fit_ok=edge_ok,
                   plane_neighbours=plane_table, edge_neighbours=edge_table)


def feature_neighbours(cloud: np.ndarray, k: int, radius: float) -> np.ndarray:
    """``cKDTree(cloud).query(cloud, k, distance_upper_bound=radius)[1]`` as a
    (N, k) int64 table, by :func:`self_k_nearest` where it applies (the tree
    handles the odd arguments: ``k < 1``, a radius that is not finite and positive)."""
    if k >= 1 and 0.0 < radius < np.inf:
        return self_k_nearest(cloud, k, float(radius))
    _, idx = cKDTree(cloud).query(cloud, k=k, distance_upper_bound=radius)
    return _as_neighbour_table(idx)


def _as_neighbour_table(idx: np.ndarray) -> np.ndarray:
    """cKDTree returns a 1-D array when k == 1; kernels want (Q, K) int64."""
    idx = np.asarray(idx, dtype=np.int64)
    return idx.reshape(len(idx), -1)
