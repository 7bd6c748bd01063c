"""lo_core's one k-nearest search: a grid of square x-y columns giving exactly the table a cKDTree query
gives, for the features' own points (:func:`self_k_nearest`: the neighbours a plane or a line is fitted
to), for any points (:func:`k_nearest_in_columns`: registration's moved source points, fitted around),
and among other scan lines only (LOAM's plane through a point of the next line). The single nearest
neighbour of each source, registration's hot loop, is the voxel hash's (:mod:`lo_core.neighbours`)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree


@njit(cache=True, inline="always")
def insert_k_best(best_sq, best_id, found, d_sq, pid):
    """Insert (``d_sq``, ``pid``) into the sorted k-best lists holding ``found`` entries, dropping
    the last when they are full; (distance, id) order breaks ties. The caller has checked that it
    belongs there. Returns the new count."""
    k = best_sq.shape[0]
    j = found if found < k else k - 1
    while j > 0 and (best_sq[j - 1] > d_sq or (best_sq[j - 1] == d_sq and best_id[j - 1] > pid)):
        best_sq[j] = best_sq[j - 1]
        best_id[j] = best_id[j - 1]
        j -= 1
    best_sq[j] = d_sq
    best_id[j] = pid
    return found + 1 if found < k else found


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
    # an eighth of the radius: on a 128-beam scan's 17,000 planar features 25% faster than a quarter, the
    # same on 32- and 16-beam scans (the columns' points are read whole; narrower ones hold fewer)
    cell = 0.125 * radius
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
def _query_column(qx, qy, x_lo, y_lo, cell, nx, ny):
    """The column a query falls in, or the nearest one for a query outside the grid (whose stopping
    distances, measured from that column, then only underestimate: the search stays exact)."""
    cx = min(max(np.floor((qx - x_lo) / cell), 0.0), nx - 1.0)
    cy = min(max(np.floor((qy - y_lo) / cell), 0.0), ny - 1.0)
    return np.int64(cx), np.int64(cy)


@njit(cache=True)
def _column_k_nearest(q, queries, radius, x_lo, y_lo, cell, nx, ny, cx, cy, starts, sorted_xyz, sorted_id,
                      sorted_line, skip_line, out):
    """Fill ``out[q]`` with the nearest points in the column grid to ``queries[q]`` (in column ``cx, cy``),
    leaving out those whose ``sorted_line`` equals ``skip_line``."""
    k = out.shape[1]
    best_sq = np.empty(k)
    best_id = np.empty(k, dtype=np.int64)
    qx, qy, qz = queries[q, 0], queries[q, 1], queries[q, 2]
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

    The search runs on a dense grid of square x-y columns, about an eighth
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
            _column_k_nearest(q, cloud, radius, x_lo, y_lo, cell, nx, ny, col_x[q], col_y[q], starts, sorted_xyz,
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
            _column_k_nearest(q, cloud, radius, x_lo, y_lo, cell, nx, ny, col_x[q], col_y[q], starts, sorted_xyz,
                              sorted_id, sorted_line, line[q], out)
    return out


def column_grid(cloud: np.ndarray, radius: float) -> tuple:
    """A cloud indexed for :func:`k_nearest_in_columns` (searches within ``radius`` of it), built once."""
    return _column_grid(np.ascontiguousarray(cloud, dtype=np.float64), float(radius))


@njit(cache=True, parallel=True)
def k_nearest_in_columns(grid, queries, k, radius):
    """``cKDTree(cloud).query(queries, k, distance_upper_bound=radius)[1]`` as a (Q, k) int64 table,
    ``grid`` being :func:`column_grid` of ``cloud`` for this ``radius``: the search
    :func:`self_k_nearest` makes, from any points (registration's moved source points). Rows are sorted
    by distance, ties by index; the cloud's size pads missing neighbours; a query that is not finite
    has none."""
    finite, x_lo, y_lo, cell, nx, ny, col_x, col_y, starts, sorted_xyz, sorted_id = grid
    n = finite.shape[0]
    out = np.full((queries.shape[0], k), n, dtype=np.int64)
    if k <= 0 or n == 0:
        return out
    for q in prange(queries.shape[0]):
        qx, qy = queries[q, 0], queries[q, 1]
        if np.isfinite(qx) and np.isfinite(qy) and np.isfinite(queries[q, 2]):
            cx, cy = _query_column(qx, qy, x_lo, y_lo, cell, nx, ny)
            _column_k_nearest(q, queries, radius, x_lo, y_lo, cell, nx, ny, cx, cy, starts, sorted_xyz, sorted_id,
                              sorted_id, -1, out)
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
