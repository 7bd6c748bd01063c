"""LOAM's preprocessing: the points no feature may come from (too near or far, occluded, on a
surface parallel to the beam)."""

from __future__ import annotations

import numpy as np
from numba import njit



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
