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
them together for a :class:`~lo_core.types.Scan`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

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
    points, seg_lo, seg_hi, n, min_range, max_range, occlusion_threshold, parallel_threshold, mask_near_side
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
    times their range (a surface nearly parallel to the beam).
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
    v = np.eye(3)
    for _ in range(32):
        off = m[0, 1] ** 2 + m[0, 2] ** 2 + m[1, 2] ** 2
        diag = m[0, 0] ** 2 + m[1, 1] ** 2 + m[2, 2] ** 2
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = m[p, q]
            if apq == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta
            else:
                t = np.sign(theta) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta == 0.0:
                    t = 1.0
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            m[p, p] -= t * apq
            m[q, q] += t * apq
            m[p, q] = 0.0
            m[q, p] = 0.0
            r = 3 - p - q
            mrp, mrq = m[r, p], m[r, q]
            m[r, p] = m[p, r] = c * mrp - s * mrq
            m[r, q] = m[q, r] = s * mrp + c * mrq
            for k in range(3):
                vkp, vkq = v[k, p], v[k, q]
                v[k, p] = c * vkp - s * vkq
                v[k, q] = s * vkp + c * vkq
    values = np.array([m[0, 0], m[1, 1], m[2, 2]])
    order = np.argsort(values)
    return values[order], v[:, order]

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
    seen = np.empty(count, dtype=row.dtype)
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


@njit(cache=True)
def select_features(
    scores, valid, line_starts, line_ends, n_sectors, n, max_edge, max_planar, max_point,
    edge_threshold, planar_threshold,
):
    """Edge, planar and point feature indices (sorted), chosen sector by sector.

    Each scan line is cut into ``n_sectors`` sectors of (nearly) equal point
    count. In each, the highest scores above ``edge_threshold`` become edges
    (at most ``max_edge``), then the lowest below ``planar_threshold`` become
    planar (at most ``max_planar``). Picking a feature makes its ``n`` line
    neighbours each side unavailable (LOAM's non-maximum suppression), so
    edges are never planar and features spread out. Point features are the
    sector's edge and planar locations, thinned evenly to ``max_point``.
    """
    count = scores.shape[0]
    available = valid.copy()
    for i in range(count):
        if not np.isfinite(scores[i]):
            available[i] = False
    is_edge = np.zeros(count, dtype=np.bool_)
    is_planar = np.zeros(count, dtype=np.bool_)
    is_point = np.zeros(count, dtype=np.bool_)
    picked = np.empty(count, dtype=np.int64)
    for line in range(line_starts.shape[0]):
        s0 = line_starts[line]
        s1 = line_ends[line]
        for sector in range(n_sectors):
            a = s0 + ((s1 - s0) * sector) // n_sectors
            b = s0 + ((s1 - s0) * (sector + 1)) // n_sectors
            if b <= a:
                continue
            order = np.argsort(scores[a:b], kind="mergesort") + a  # NaNs last
            taken = 0
            for k in range(b - a - 1, -1, -1):
                if taken >= max_edge:
                    break
                i = order[k]
                if np.isnan(scores[i]):
                    continue
                if scores[i] <= edge_threshold:
                    break
                if available[i]:
                    is_edge[i] = True
                    taken += 1
                    for j in range(max(s0, i - n), min(s1, i + n + 1)):
                        available[j] = False
            taken = 0
            for k in range(b - a):
                if taken >= max_planar:
                    break
                i = order[k]
                if not scores[i] < planar_threshold:  # also stops at the NaNs
                    break
                if available[i]:
                    is_planar[i] = True
                    taken += 1
                    for j in range(max(s0, i - n), min(s1, i + n + 1)):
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
    for q in range(q_count):
        found = _found_neighbours(neighbour_idx[q], m_count, members)
        if found < min_points or _distinct_rows(cloud_row, members, found) < min_lines:
            continue
        centroid, scatter = _mean_and_scatter(cloud, members, found)
        normal = symmetric_eigen_3x3(scatter)[1][:, 0].copy()
        spread = 0.0
        for m in range(found):
            spread += abs(np.dot(normal, cloud[members[m]] - centroid))
        if spread / found > max_mean_distance:
            continue
        if normal[0] * centroid[0] + normal[1] * centroid[1] + normal[2] * centroid[2] > 0.0:
            normal = -normal
        normals[q] = normal
        centroids[q] = centroid
        valid[q] = True
    return normals, centroids, valid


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
    for q in range(q_count):
        found = _found_neighbours(neighbour_idx[q], m_count, members)
        if found < min_points:
            continue
        centroid, scatter = _mean_and_scatter(cloud, members, found)
        values, vectors = symmetric_eigen_3x3(scatter)
        if not values[2] > min_linearity * values[1]:
            continue
        direction = vectors[:, 2].copy()
        if direction[np.argmax(np.abs(direction))] < 0.0:
            direction = -direction
        directions[q] = direction
        centroids[q] = centroid
        valid[q] = True
    return directions, centroids, valid


@njit(cache=True)
def _found_neighbours(neighbours, missing, members):
    found = 0
    for m in range(neighbours.shape[0]):
        if neighbours[m] < missing:
            members[found] = neighbours[m]
            found += 1
    return found


@njit(cache=True)
def _mean_and_scatter(cloud, members, count):
    centroid = np.zeros(3)
    for m in range(count):
        centroid += cloud[members[m]]
    centroid /= count
    scatter = np.zeros((3, 3))
    for m in range(count):
        d = cloud[members[m]] - centroid
        scatter += np.outer(d, d)
    return centroid, scatter / count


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
    nn_neighbours: int | None = None,
    nn_radius: float = 1.0,
    nn_min_lines: int = 2,
    fit_geometry: bool = True,
    plane_neighbours: int = 5,
    plane_radius: float = 2.0,
    plane_min_lines: int = 2,
    plane_max_mean_distance: float = 0.1,
    edge_neighbours: int = 5,
    edge_radius: float = 1.0,
    edge_min_points: int = 3,
    edge_min_linearity: float = 3.0,
) -> ScanFeatures:
    """Edge, planar and point features of a scan, with plane normals and edge lines.

    Thresholds left at ``None`` take ``DEFAULT_THRESHOLDS[curvature]``. Pass
    the sensor's ``min_range``/``max_range``. A column gap of more than
    ``max_col_gap`` columns (dropped returns) breaks a scan line.
    ``nn_neighbours`` is the k of ``nn_eigen`` (2k+1 neighbours), by default
    ``neighbours``; sensors with many more columns than rows need a larger k
    to reach the next scan line.

    Planes and lines are fitted among the scan's own planar and edge features,
    as registration fits them in a target scan: the nearest *raw* points of
    a point are almost all on its own scan line (columns are denser than
    rows), so a plane through them fails the two-lines test and a line
    through them traces the scan line rather than the edge.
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
        curvature == "nn_eigen",
    )
    score = curvature_scores(
        points, row, seg_lo, seg_hi, curvature, neighbours,
        neighbours if nn_neighbours is None else nn_neighbours, nn_radius, nn_min_lines,
    )
    edge_idx, planar_idx, point_idx = select_features(
        score, valid, line_starts, line_ends, sectors, neighbours, max_edge, max_planar, max_point,
        edge_threshold, planar_threshold,
    )

    normals = np.zeros((len(planar_idx), 3))
    plane_centroids = np.zeros((len(planar_idx), 3))
    plane_ok = np.zeros(len(planar_idx), dtype=bool)
    directions = np.zeros((len(edge_idx), 3))
    edge_centroids = np.zeros((len(edge_idx), 3))
    edge_ok = np.zeros(len(edge_idx), dtype=bool)
    if fit_geometry and len(planar_idx):
        planar_points = points[planar_idx]
        k = min(plane_neighbours, len(planar_idx))
        _, idx = cKDTree(planar_points).query(planar_points, k=k, distance_upper_bound=plane_radius)
        normals, plane_centroids, plane_ok = fit_plane_normals(
            planar_points, row[planar_idx], _as_neighbour_table(idx), plane_neighbours, plane_min_lines,
            plane_max_mean_distance,
        )
    if fit_geometry and len(edge_idx):
        edge_points = points[edge_idx]
        k = min(edge_neighbours, len(edge_idx))
        _, idx = cKDTree(edge_points).query(edge_points, k=k, distance_upper_bound=edge_radius)
        directions, edge_centroids, edge_ok = fit_edge_directions(
            edge_points, _as_neighbour_table(idx), edge_min_points, edge_min_linearity
        )
    return ScanFeatures(
        valid, score, edge_idx, planar_idx, point_idx, normals, plane_centroids, plane_ok,
        directions, edge_centroids, edge_ok,
    )


def _as_neighbour_table(idx: np.ndarray) -> np.ndarray:
    """cKDTree returns a 1-D array when k == 1; kernels want (Q, K) int64."""
    idx = np.asarray(idx, dtype=np.int64)
    return idx.reshape(len(idx), -1)
