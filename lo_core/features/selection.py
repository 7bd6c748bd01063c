"""Feature selection: per scan line and sector, the most curved points as edges and the flattest as
planar points, with LOAM's neighbour suppression."""

from __future__ import annotations

import numpy as np
from numba import njit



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
