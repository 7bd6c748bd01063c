"""A scan's lines as index ranges: every scan line is a contiguous slice of the scan (row-major,
valid returns only), cut into gap-free *segments* where a run of dropped returns opens a column gap."""

from __future__ import annotations

import numpy as np
from numba import njit

#: Sentinel for "no column gap limit" when asking for whole scan lines.
NO_GAP_LIMIT = np.iinfo(np.int32).max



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


@njit(cache=True)
def distinct_rows(row, members, count):
    return count_distinct_rows(row, members, count, np.empty(count, dtype=row.dtype))


@njit(cache=True)
def count_distinct_rows(row, members, count, seen):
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
