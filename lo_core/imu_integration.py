"""Strapdown integration of IMU samples into poses (Numba).

Used by IMU initialization and IMU dewarping, and by the simulator's tests.
:func:`integrate_imu` uses the mean rate over each interval for rotation and
treats the world-frame acceleration as linear over the interval for position
and velocity, which is exact for piecewise-linear acceleration and
second-order accurate otherwise. :func:`integrate_imu_reference` is the
paper's reference code (``NavState.update`` in rpl-cmu/lidar-evaluations'
``wrappers.py``), kept so its results can be reproduced: each sample acts over
the interval *ending* at it, rotated by the orientation at the interval's
start, and position takes the already updated velocity plus ``a dt^2 / 2``.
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


@njit(cache=True)
def integrate_imu_reference(R0, p0, v0, times_s, gyro, accel, gyro_bias, accel_bias, gravity):
    """Poses world_T_imu at every sample time as the reference integrates them.

    Same arguments and returns as :func:`integrate_imu`; row 0 is the start
    state (its sample is not used), and sample k acts over ``(t[k-1], t[k]]``.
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
    for k in range(1, m):
        dt = times_s[k] - times_s[k - 1]
        a = R @ (accel[k] - accel_bias) + gravity
        R = R @ so3_exp((gyro[k] - gyro_bias) * dt)
        v = v + a * dt
        p = p + v * dt + 0.5 * a * dt * dt
        poses[k, :3, :3] = R
        poses[k, :3, 3] = p
        poses[k, 3, 3] = 1.0
        vels[k] = v
    return poses, vels
