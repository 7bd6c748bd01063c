"""Nearest-neighbour search on a voxel hash, callable from Numba kernels.

The index is the tuple of five plain arrays returned by
:func:`build_voxel_index`, so any ``@njit`` kernel can hold and query it:

* ``table_keys`` (T,) int64, an open-addressing (linear probing) hash table of
  occupied voxel keys, -1 marking empty slots; T is a power of two;
* ``table_voxels`` (T,) int64, the voxel number stored in each slot;
* ``voxel_starts`` (M+1,) int64, CSR offsets: voxel ``v`` owns the points
  ``voxel_starts[v]:voxel_starts[v+1]`` of the two arrays below;
* ``sorted_points`` (P,3) float64, the indexed points grouped by voxel, so a
  voxel's points are contiguous in memory;
* ``point_ids`` (P,) int64, the index of each grouped point in the input cloud.

The build is a counting sort keyed by the hash table, O(N) with no comparison
sort (an argsort of 65k keys alone costs more than the whole build).

A voxel's integer coordinates ``floor(p / voxel_size)`` are packed into one
non-negative int64 key, 21 bits per axis. Points that are not finite or whose
voxel coordinates fall outside about +-2^20 (+-105 km at 0.1 m voxels) are
left out of the index; queries there find nothing.

Queries visit voxels in rings of growing Chebyshev distance around the
query's voxel, skip voxels farther than the best match so far, and stop once no
unseen voxel can hold a closer point, so results are exact for any voxel size
and any ``max_distance`` (inclusive). A voxel near the typical neighbour
spacing is fastest; with ``voxel_size >= max_distance`` at most the 27
surrounding voxels are read.
``max_distance`` must be finite: a query with nothing nearby reads up to
``(2 max_distance / voxel_size + 1)^3`` voxels. Distance ties go to the lower input index.

:func:`nearest_neighbour_remembered` answers the same for queries that move a little between
calls (registration's rounds): each search also bounds how near any point other than the nearest
can be, so that a query that moved less than the gap is answered without a search, and the others
are searched only as far as their last nearest, in a few voxels of a fine index.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
# One voxel of margin so the neighbours of an indexable voxel never wrap.
_COORD_LIMIT = _KEY_OFFSET - 2
_OUT_OF_RANGE = _COORD_LIMIT + 1
_EMPTY = -1
_FIBONACCI = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True)
def voxel_key(ix, iy, iz):
    """Pack integer voxel coordinates into one non-negative int64."""
    return (
        (np.int64(ix + _KEY_OFFSET) << (2 * _KEY_BITS))
        | (np.int64(iy + _KEY_OFFSET) << _KEY_BITS)
        | np.int64(iz + _KEY_OFFSET)
    )


@njit(cache=True)
def voxel_coordinate(x, voxel_size):
    """``floor(x / voxel_size)``, or a value beyond the key range for NaN/inf/huge x."""
    c = np.floor(x / voxel_size)
    if not (abs(c) <= _COORD_LIMIT):  # written so that NaN also lands here
        return np.int64(_OUT_OF_RANGE)
    return np.int64(c)


@njit(cache=True)
def _slot_of(key, table_size):
    # Fibonacci hashing: the multiply mixes the packed axes into the top bits.
    h = np.uint64(key) * _FIBONACCI
    return np.int64(h >> np.uint64(32)) & (table_size - 1)


@njit(cache=True)
def hash_lookup(table_keys, table_voxels, key):
    """Voxel number of ``key`` in the open-addressing table, -1 if absent."""
    size = table_keys.shape[0]
    slot = _slot_of(key, size)
    while True:
        stored = table_keys[slot]
        if stored == key:
            return table_voxels[slot]
        if stored == _EMPTY:
            return -1
        slot = (slot + 1) & (size - 1)


@njit(cache=True)
def build_voxel_index(points, voxel_size):
    """Index an (N,3) cloud.

    Returns ``(table_keys, table_voxels, voxel_starts, sorted_points, point_ids)``.
    """
    n = points.shape[0]
    table_size = 16
    while table_size < 2 * n:  # load factor <= 1/2 keeps probe chains short
        table_size *= 2
    table_keys = np.full(table_size, _EMPTY, dtype=np.int64)
    table_voxels = np.full(table_size, -1, dtype=np.int64)
    point_voxel = np.full(n, -1, dtype=np.int64)
    counts = np.zeros(n + 1, dtype=np.int64)
    n_voxels = 0
    for i in range(n):
        ix = voxel_coordinate(points[i, 0], voxel_size)
        iy = voxel_coordinate(points[i, 1], voxel_size)
        iz = voxel_coordinate(points[i, 2], voxel_size)
        if ix == _OUT_OF_RANGE or iy == _OUT_OF_RANGE or iz == _OUT_OF_RANGE:
            continue
        key = voxel_key(ix, iy, iz)
        slot = _slot_of(key, table_size)
        while table_keys[slot] != key and table_keys[slot] != _EMPTY:
            slot = (slot + 1) & (table_size - 1)
        if table_keys[slot] == _EMPTY:
            table_keys[slot] = key
            table_voxels[slot] = n_voxels
            n_voxels += 1
        v = table_voxels[slot]
        point_voxel[i] = v
        counts[v + 1] += 1

    voxel_starts = np.cumsum(counts[: n_voxels + 1])
    n_kept = voxel_starts[n_voxels]
    cursor = voxel_starts[:n_voxels].copy()
    sorted_points = np.empty((n_kept, 3))
    point_ids = np.empty(n_kept, dtype=np.int64)
    for i in range(n):  # input order, so each voxel's points stay in input order
        v = point_voxel[i]
        if v < 0:
            continue
        s = cursor[v]
        cursor[v] += 1
        sorted_points[s, 0] = points[i, 0]
        sorted_points[s, 1] = points[i, 1]
        sorted_points[s, 2] = points[i, 2]
        point_ids[s] = i
    return table_keys, table_voxels, voxel_starts, sorted_points, point_ids


@njit(cache=True)
def _cell_distance_sq(ix, iy, iz, qx, qy, qz, voxel_size):
    """Squared distance from the query to the closest point of voxel (ix, iy, iz)."""
    total = 0.0
    for c, x in ((ix, qx), (iy, qy), (iz, qz)):
        lo = c * voxel_size
        hi = lo + voxel_size
        if x < lo:
            total += (lo - x) ** 2
        elif x > hi:
            total += (x - hi) ** 2
    return total


@njit(cache=True)
def _own_cell_margin(cx, cy, cz, qx, qy, qz, voxel_size):
    """Distance from the query to the nearest face of its own voxel.

    Every point outside the rings 0..r is at least ``margin + r * voxel_size``
    away, which is what lets the ring search stop early.
    """
    margin = np.inf
    for c, x in ((cx, qx), (cy, qy), (cz, qz)):
        lo = c * voxel_size
        margin = min(margin, x - lo, lo + voxel_size - x)
    return max(margin, 0.0)


@njit(cache=True)
def _voxel_nearest(voxel_starts, sorted_points, point_ids, v, qx, qy, qz, best_sq, best_id, second_sq, with_second):
    """Fold voxel ``v`` into the running nearest (squared distance, input id) and, ``with_second``,
    the running squared distance of the nearest other point (``second_sq``; ignored without)."""
    for s in range(voxel_starts[v], voxel_starts[v + 1]):
        dx = sorted_points[s, 0] - qx
        dy = sorted_points[s, 1] - qy
        dz = sorted_points[s, 2] - qz
        d_sq = dx * dx + dy * dy + dz * dz
        if d_sq < best_sq or (d_sq == best_sq and (best_id == -1 or point_ids[s] < best_id)):
            if with_second and best_id >= 0:
                second_sq = min(second_sq, best_sq)  # the one it replaces is now the nearest other
            best_sq = d_sq
            best_id = point_ids[s]
        elif with_second and d_sq < second_sq and point_ids[s] != best_id:
            second_sq = d_sq
    return best_sq, best_id, second_sq


@njit(cache=True)
def _box_in_range(qx, qy, qz, reach, voxel_size):
    """Whether every voxel within ``reach`` of the query has a key (and the query is finite)."""
    for x in (qx - reach, qx + reach, qy - reach, qy + reach, qz - reach, qz + reach):
        if voxel_coordinate(x, voxel_size) == _OUT_OF_RANGE:
            return False
    return True


@njit(cache=True)
def _nearest_in_rings(table_keys, table_voxels, voxel_starts, sorted_points, point_ids, voxel_size,
                      qx, qy, qz, reach_limit, best_sq, best_id, second_sq, with_second):
    """Fold every indexed point within ``reach_limit`` of the query that is nearer than ``best_sq``
    (or as near, with a lower id) into the running ``(best_sq, best_id)``, and return it with
    ``second_sq``. ``with_second``, also every point nearer than ``second_sq`` into that: the
    squared distance of the nearest point other than the best (the search then reads the voxels
    nearer than ``second_sq``, not only those nearer than ``best_sq``)."""
    cx = voxel_coordinate(qx, voxel_size)
    cy = voxel_coordinate(qy, voxel_size)
    cz = voxel_coordinate(qz, voxel_size)
    x0 = voxel_coordinate(qx - reach_limit, voxel_size)
    x1 = voxel_coordinate(qx + reach_limit, voxel_size)
    y0 = voxel_coordinate(qy - reach_limit, voxel_size)
    y1 = voxel_coordinate(qy + reach_limit, voxel_size)
    z0 = voxel_coordinate(qz - reach_limit, voxel_size)
    z1 = voxel_coordinate(qz + reach_limit, voxel_size)
    if max(abs(x0), abs(x1), abs(y0), abs(y1), abs(z0), abs(z1)) >= _OUT_OF_RANGE:
        return best_sq, best_id, second_sq  # (also where a coordinate is not finite)
    margin = _own_cell_margin(cx, cy, cz, qx, qy, qz, voxel_size)
    last_ring = max(cx - x0, x1 - cx, cy - y0, y1 - cy, cz - z0, z1 - cz)
    # Rings of voxels at Chebyshev distance r around the query's own voxel,
    # nearest first, so dense clouds stop after ring 0 or 1.
    for r in range(last_ring + 1):
        # Nothing unseen is closer than reach; strict and slightly shrunk so
        # that exact ties and rounding still get looked at.
        reach = (margin + (r - 1) * voxel_size) * (1.0 - 1e-12)
        limit_sq = second_sq if with_second else best_sq
        if r > 0 and (best_id >= 0 or with_second) and limit_sq < reach * reach:
            break
        for dx in range(-r, r + 1):
            ix = cx + dx
            if ix < x0 or ix > x1:
                continue
            for dy in range(-r, r + 1):
                iy = cy + dy
                if iy < y0 or iy > y1:
                    continue
                # Inside the ring's x/y faces only the two z caps belong to it.
                on_side = abs(dx) == r or abs(dy) == r
                dz = -r
                while dz <= r:
                    iz = cz + dz
                    gap_sq = _cell_distance_sq(ix, iy, iz, qx, qy, qz, voxel_size)
                    if z0 <= iz <= z1 and gap_sq <= (second_sq if with_second else best_sq):
                        v = hash_lookup(table_keys, table_voxels, voxel_key(ix, iy, iz))
                        if v >= 0:
                            best_sq, best_id, second_sq = _voxel_nearest(
                                voxel_starts, sorted_points, point_ids, v, qx, qy, qz,
                                best_sq, best_id, second_sq, with_second,
                            )
                    dz += 1 if on_side else 2 * r
    return best_sq, best_id, second_sq


@njit(cache=True, parallel=True)
def nearest_neighbour(
    table_keys,
    table_voxels,
    voxel_starts,
    sorted_points,
    point_ids,
    voxel_size,
    queries,
    max_distance,
):
    """Closest indexed point to each of the (Q,3) queries within ``max_distance``.

    Returns ``(idx, dist)``: input-cloud index (-1 if none) and distance (inf if none).
    """
    n_queries = queries.shape[0]
    idx = np.full(n_queries, -1, dtype=np.int64)
    dist = np.full(n_queries, np.inf)
    max_sq = max_distance * max_distance
    for q in prange(n_queries):  # queries are independent: each writes only its own row
        best_sq, best_id, _ = _nearest_in_rings(
            table_keys, table_voxels, voxel_starts, sorted_points, point_ids, voxel_size,
            queries[q, 0], queries[q, 1], queries[q, 2], max_distance, max_sq, -1, np.inf, False,
        )
        if best_id >= 0:
            idx[q] = best_id
            dist[q] = np.sqrt(best_sq)
    return idx, dist


@njit(cache=True, inline="always")
def _distance(ax, ay, az, bx, by, bz):
    dx = bx - ax
    dy = by - ay
    dz = bz - az
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, parallel=True)
def nearest_neighbour_remembered(
    table_keys,
    table_voxels,
    voxel_starts,
    sorted_points,
    point_ids,
    voxel_size,
    queries,
    max_distance,
    points,
    memory_match,
    memory_at,
    memory_bound,
    margin,
    search_unremembered,
):
    """:func:`nearest_neighbour`'s answer for queries that move a little between calls (a
    registration's rounds), deciding most of them from what the last search learnt, without a search.

    ``points`` is the indexed (input) cloud. A query's memory is where it was last searched
    (``memory_at``), the nearest indexed point within ``memory_bound`` of there (``memory_match``,
    -1: none) and a lower bound on the distance from there to every other indexed point
    (``memory_bound``); -2 is no memory. A query that moved by ``d`` since then has no other point
    nearer than ``memory_bound - d``: where its remembered match is nearer than that, that match is
    its nearest, and where it has none and ``memory_bound - d`` exceeds ``max_distance``, nothing is
    within reach. Other queries with a match are searched as far as that match (and ``margin``
    beyond, so the new bound clears it); those without (also a remembered none that moved too far)
    across ``max_distance + margin`` if ``search_unremembered``, else left with idx -2.

    Returns ``(idx, match, at, bound)``: each query's answer (idx as :func:`nearest_neighbour`'s) and
    its memory for the next call. Exact for any true memory (one this kernel returned, on this cloud).
    """
    n_queries = queries.shape[0]
    idx = np.full(n_queries, -2, dtype=np.int64)
    match = memory_match.copy()
    at = memory_at.copy()
    bound = memory_bound.copy()
    max_sq = max_distance * max_distance
    for q in prange(n_queries):
        qx = queries[q, 0]
        qy = queries[q, 1]
        qz = queries[q, 2]
        if not _box_in_range(qx, qy, qz, max_distance, voxel_size):
            idx[q] = -1  # nearest_neighbour finds nothing there
            match[q] = -2
            continue
        m = memory_match[q]
        if m >= points.shape[0]:  # not a point of this cloud: no memory (never read out of bounds)
            m = -2
        moved = np.inf
        if m >= -1:
            moved = _distance(memory_at[q, 0], memory_at[q, 1], memory_at[q, 2], qx, qy, qz)
        # a few ulps of the distances' rounding, so that a decision holds for the rounded distances too
        slack = 1e-9 * (1.0 + memory_bound[q] + moved)
        match_sq = np.inf
        if m >= 0:
            dx = points[m, 0] - qx
            dy = points[m, 1] - qy
            dz = points[m, 2] - qz
            match_sq = dx * dx + dy * dy + dz * dz  # as _voxel_nearest measures it
            if np.sqrt(match_sq) + moved + slack < memory_bound[q]:
                idx[q] = m if match_sq <= max_sq else -1  # m is the nearest: within reach or nothing is
                continue
        elif m == -1 and memory_bound[q] - moved - slack > max_distance:
            idx[q] = -1
            continue
        if m < 0 and not search_unremembered:
            continue
        reach = (min(np.sqrt(match_sq), max_distance) if m >= 0 else max_distance) + margin
        if not _box_in_range(qx, qy, qz, reach, voxel_size):  # the plain search, and no memory
            best_sq, best_id, _ = _nearest_in_rings(
                table_keys, table_voxels, voxel_starts, sorted_points, point_ids, voxel_size,
                qx, qy, qz, max_distance, max_sq, -1, np.inf, False,
            )
            idx[q] = best_id
            match[q] = -2
            continue
        reach_sq = reach * reach
        best_sq, best_id = (match_sq, m) if match_sq <= reach_sq else (reach_sq, np.int64(-1))
        # the box slightly widened, so that rounding never leaves out a point as near as the reach
        best_sq, best_id, second_sq = _nearest_in_rings(
            table_keys, table_voxels, voxel_starts, sorted_points, point_ids, voxel_size,
            qx, qy, qz, reach * (1.0 + 1e-9) + 1e-12, best_sq, best_id, reach_sq, True,
        )
        idx[q] = best_id if best_id >= 0 and best_sq <= max_sq else -1
        match[q] = best_id
        at[q, 0] = qx
        at[q, 1] = qy
        at[q, 2] = qz
        # no point but the best is nearer than the second (or, none found, than the reach)
        bound[q] = np.sqrt(second_sq)
    return idx, match, at, bound
