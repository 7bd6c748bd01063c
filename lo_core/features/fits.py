"""Planes and lines fitted through a feature's neighbours: the eigen fit, the reference's algebraic
plane fit (with its inline 3x3 LU solve) and the edge-line fit."""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.features.scan_lines import count_distinct_rows
from lo_core.features.eigen import diagonal_order, jacobi_symmetric_3x3, smallest_eigenvector_3x3


@njit(cache=True)
def fit_plane_normals(cloud, cloud_row, neighbour_idx, min_points, min_lines, max_mean_distance):
    """Plane through each query's neighbours in ``cloud``: (normals, centroids, valid).

    ``neighbour_idx`` is (Q, K) cKDTree style (``len(cloud)`` = not found; the
    search radius is the tree query's). A plane needs ``min_points``
    neighbours on at least ``min_lines`` scan lines and a mean point-to-plane
    distance of at most ``max_mean_distance``. Normals face the cloud's origin
    (the sensor, for a scan). The normal is the scatter's smallest eigenvector in closed form, or
    the Jacobi rotations' where that is not well defined (neighbours on a line).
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
    vectors = np.empty((3, 3))
    order = np.empty(3, dtype=np.int64)
    for q in range(q_count):
        found = _found_neighbours(neighbour_idx[q], m_count, members)
        if found < min_points or count_distinct_rows(cloud_row, members, found, seen) < min_lines:
            continue
        _mean_and_scatter_into(cloud, members, found, centroid, scatter)
        n0, n1, n2, ok = smallest_eigenvector_3x3(scatter[0, 0], scatter[0, 1], scatter[0, 2],
                                                  scatter[1, 1], scatter[1, 2], scatter[2, 2])
        if not ok:
            jacobi_symmetric_3x3(scatter, vectors)
            diagonal_order(scatter, order)
            n0, n1, n2 = vectors[0, order[0]], vectors[1, order[0]], vectors[2, order[0]]
        c0, c1, c2 = centroid[0], centroid[1], centroid[2]
        spread = 0.0
        for m in range(found):
            p = members[m]
            spread += abs(n0 * (cloud[p, 0] - c0) + n1 * (cloud[p, 1] - c1) + n2 * (cloud[p, 2] - c2))
        if spread / found > max_mean_distance:
            continue
        if n0 * c0 + n1 * c1 + n2 * c2 > 0.0:
            n0, n1, n2 = -n0, -n1, -n2
        _store_plane(normals, centroids, valid, q, n0, n1, n2, c0, c1, c2)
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
        if found < min_points or count_distinct_rows(cloud_row, members, found, seen) < min_lines:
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
        _store_plane(normals, origins, valid, q, n0, n1, n2, o0, o1, o2)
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
        jacobi_symmetric_3x3(scatter, vectors)
        diagonal_order(scatter, order)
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


@njit(cache=True, inline="always")
def _store_plane(normals, points, valid, q, n0, n1, n2, p0, p1, p2):
    """Row ``q`` of a fit's outputs: the plane's normal, a point on it, and that it was fitted."""
    normals[q, 0] = n0
    normals[q, 1] = n1
    normals[q, 2] = n2
    points[q, 0] = p0
    points[q, 1] = p1
    points[q, 2] = p2
    valid[q] = True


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
