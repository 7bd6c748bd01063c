"""Kernels that turn sensor motion into rays and ray ranges into a scan."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from lo_core.simulator.motion import motion_state


@njit(cache=True, parallel=True)
def column_rays(col_times, frozen, channels, height, plane, hills, rough, imu_T_lidar, elevations, azimuths, row_delays):
    """World-frame ray origins and directions, row-major (row, column).

    Each column fires from the LiDAR pose at its own time; a row fired
    ``delay`` later is moved to first order with the sensor's velocity and
    angular rate (the delay is microseconds, so the error is ~1e-9 m).
    ``frozen`` fires everything from the first column's pose, with no motion.
    Also returns the unit directions in the LiDAR frame.
    """
    rows = elevations.shape[0]
    cols = azimuths.shape[0]
    origins = np.empty((rows * cols, 3))
    dirs = np.empty((rows * cols, 3))
    local = np.empty((rows * cols, 3))
    R_il = imu_T_lidar[:3, :3].copy()
    t_il = imu_T_lidar[:3, 3].copy()
    for c in prange(cols):  # columns are independent: each fills only its own rays
        t = col_times[0] if frozen else col_times[c]
        p, v, _a, R, w = motion_state(t, channels, height, plane, hills, rough)
        R_l = R @ R_il
        p_l = p + R @ t_il
        v_l = v + R @ np.cross(w, t_il)
        w_l = R_il.T @ w  # angular rate in the LiDAR frame
        if frozen:
            v_l[:] = 0.0
            w_l[:] = 0.0
        ca = np.cos(azimuths[c])
        sa = np.sin(azimuths[c])
        for r in range(rows):
            ce = np.cos(elevations[r])
            d = np.array([ce * ca, ce * sa, np.sin(elevations[r])])
            dt = row_delays[r]
            # R_l (I + hat(w_l) dt) d: rotate by the small extra turn during the delay
            dd = d + np.cross(w_l, d) * dt
            i = r * cols + c
            local[i] = d
            dw = R_l @ dd
            dirs[i] = dw / np.sqrt(dw[0] ** 2 + dw[1] ** 2 + dw[2] ** 2)
            origins[i] = p_l + v_l * dt
    return origins, dirs, local


@njit(cache=True)
def ranges_to_points(local_dirs, ranges, cos_incidence, reflectivity):
    """LiDAR-frame points and an intensity that falls with range and incidence."""
    n = ranges.shape[0]
    points = np.zeros((n, 3))
    intensity = np.zeros(n)
    for i in range(n):
        r = ranges[i]
        if not np.isfinite(r):
            continue
        points[i] = local_dirs[i] * r
        intensity[i] = 255.0 * reflectivity[i] * (0.2 + 0.8 * cos_incidence[i]) / (1.0 + (r / 60.0) ** 2)
    return points, intensity
