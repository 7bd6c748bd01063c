"""Strapdown integration of IMU samples into poses (Numba).

Used by IMU initialization and IMU dewarping, and by the simulator's tests.
Rotation uses the mean rate over each interval; position and velocity treat
the world-frame acceleration as linear over the interval, which is exact for
piecewise-linear acceleration and second-order accurate otherwise.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.se3 import so3_exp

GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])


@njit(cache=True)
def integrate_imu(R0, p0, v0, times_s, gyro, accel, gyro_bias, accel_bias, gravity):
    """Poses world_T_imu at every sample time, starting from (R0, p0, v0) at times_s[0].

    gyro/accel are (M, 3) body-frame samples at times_s (M,); biases are
    subtracted. Returns (poses (M, 4, 4), velocities (M, 3)).
    """
    m = times_s.shape[0]
    poses = np.zeros((m, 4, 4))
    vels = np.zeros((m, 3))
    R = R0.copy()
    p = p0.copy()
    v = v0.copy()
    poses[0, :3, :3] = R
    poses[0, :3, 3] = p
    poses[0, 3, 3] = 1.0
    vels[0] = v
    a_prev = R @ (accel[0] - accel_bias) + gravity
    for k in range(m - 1):
        dt = times_s[k + 1] - times_s[k]
        w = 0.5 * (gyro[k] + gyro[k + 1]) - gyro_bias
        R_next = R @ so3_exp(w * dt)
        a_next = R_next @ (accel[k + 1] - accel_bias) + gravity
        p = p + v * dt + (dt * dt / 6.0) * (2.0 * a_prev + a_next)
        v = v + 0.5 * dt * (a_prev + a_next)
        R = R_next
        a_prev = a_next
        poses[k + 1, :3, :3] = R
        poses[k + 1, :3, 3] = p
        poses[k + 1, 3, 3] = 1.0
        vels[k + 1] = v
    return poses, vels
