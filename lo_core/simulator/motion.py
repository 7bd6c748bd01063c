"""Smooth analytic motion, so velocity, acceleration and angular rate are exact.

A motion is eight channels, each a sum of sinusoids ``A sin(W t + P)`` (a
constant is ``W = 0, P = pi/2``): x, y, a z offset, a yaw offset, pitch, roll,
and an x/y sway. The body's z follows the terrain at a fixed height plus the z
channel; its yaw follows the direction of the path (x, y) plus the yaw channel.
The sway (a walker's side-to-side step) moves the body but does not turn it:
a walker faces where they are going, not along each step's few centimetres of
sideways motion, which at walking speed would swing the heading at tens of
degrees per second. The body frame is the IMU frame (x forward, z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from lo_core.se3 import rotation_from_euler_zyx
from lo_core.simulator.terrain import terrain_derivatives

CH_X, CH_Y, CH_Z, CH_YAW, CH_PITCH, CH_ROLL, CH_SWAY_X, CH_SWAY_Y = range(8)
GRAVITY = 9.81


@njit(cache=True)
def _channel(ch, t):
    """Value, first and second derivative of one sinusoid channel (K, 3)."""
    v = 0.0
    dv = 0.0
    ddv = 0.0
    for k in range(ch.shape[0]):
        a, w, p = ch[k, 0], ch[k, 1], ch[k, 2]
        s = np.sin(w * t + p)
        c = np.cos(w * t + p)
        v += a * s
        dv += a * w * c
        ddv -= a * w * w * s
    return v, dv, ddv


@njit(cache=True)
def path_heading(dx, dy, ddx, ddy):
    """Heading of the path (x, y) with these first and second derivatives, and its rate."""
    return np.arctan2(dy, dx), (dx * ddy - dy * ddx) / (dx * dx + dy * dy)


@njit(cache=True)
def motion_state(t, channels, height, plane, hills, rough):
    """Exact state at time ``t`` (seconds from the start).

    Returns (position, velocity, acceleration) in the world frame, the rotation
    world_R_body and the angular rate in the body frame.
    """
    path_x, path_dx, path_ddx = _channel(channels[CH_X], t)
    path_y, path_dy, path_ddy = _channel(channels[CH_Y], t)
    sway_x, sway_dx, sway_ddx = _channel(channels[CH_SWAY_X], t)
    sway_y, sway_dy, sway_ddy = _channel(channels[CH_SWAY_Y], t)
    x, dx, ddx = path_x + sway_x, path_dx + sway_dx, path_ddx + sway_ddx
    y, dy, ddy = path_y + sway_y, path_dy + sway_dy, path_ddy + sway_ddy
    zo, dzo, ddzo = _channel(channels[CH_Z], t)
    h, hx, hy, hxx, hxy, hyy = terrain_derivatives(plane, hills, rough, x, y)
    z = h + height + zo
    dz = hx * dx + hy * dy + dzo
    ddz = hxx * dx * dx + 2.0 * hxy * dx * dy + hyy * dy * dy + hx * ddx + hy * ddy + ddzo

    yo, dyo, _ = _channel(channels[CH_YAW], t)
    heading, heading_rate = path_heading(path_dx, path_dy, path_ddx, path_ddy)
    yaw = heading + yo
    dyaw = heading_rate + dyo
    pitch, dpitch, _ = _channel(channels[CH_PITCH], t)
    roll, droll, _ = _channel(channels[CH_ROLL], t)

    R = rotation_from_euler_zyx(yaw, pitch, roll)
    # Body rates of Z-Y-X Euler angles.
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    w = np.empty(3)
    w[0] = droll - sp * dyaw
    w[1] = cr * dpitch + sr * cp * dyaw
    w[2] = -sr * dpitch + cr * cp * dyaw
    p = np.empty(3)
    v = np.empty(3)
    a = np.empty(3)
    p[0], p[1], p[2] = x, y, z
    v[0], v[1], v[2] = dx, dy, dz
    a[0], a[1], a[2] = ddx, ddy, ddz
    return p, v, a, R, w


@njit(cache=True)
def body_poses(times, channels, height, plane, hills, rough):
    """world_T_body at each time, (N, 4, 4)."""
    out = np.zeros((times.shape[0], 4, 4))
    for i in range(times.shape[0]):
        p, _v, _a, R, _w = motion_state(times[i], channels, height, plane, hills, rough)
        out[i, :3, :3] = R
        out[i, :3, 3] = p
        out[i, 3, 3] = 1.0
    return out


@njit(cache=True)
def imu_ideal(times, channels, height, plane, hills, rough):
    """Noise-free gyro (rad/s) and specific force (m/s^2) in the body frame."""
    n = times.shape[0]
    gyro = np.empty((n, 3))
    accel = np.empty((n, 3))
    for i in range(n):
        _p, _v, a, R, w = motion_state(times[i], channels, height, plane, hills, rough)
        gyro[i] = w
        f = a.copy()
        f[2] += GRAVITY
        accel[i] = R.T @ f
    return gyro, accel


# ----------------------------------------------------------------------------- profiles


@dataclass(frozen=True)
class MotionStyle:
    """Parameters of a family of motions; ``channels()`` draws one deterministically."""

    kind: str  # vehicle | handheld
    speed: float  # mean speed along the loop, m/s
    loop_radius: float  # metres
    height: float  # body height above the terrain
    yaw_sway: float = 0.0  # amplitude, rad
    yaw_sway_hz: float = 0.0
    tilt: float = 0.0  # pitch/roll amplitude, rad
    tilt_hz: float = 0.0
    bob: float = 0.0  # vertical bob amplitude, m
    bob_hz: float = 0.0

    def channels(self, rng: np.random.Generator) -> np.ndarray:
        """The (8, K, 3) channel table of one motion of this style."""
        K = 4
        ch = np.zeros((8, K, 3))
        w = self.speed / self.loop_radius
        phase = rng.uniform(0, 2 * np.pi)
        ecc = rng.uniform(0.75, 1.0)
        # A loop with a second harmonic, so curvature and speed vary along it.
        ch[CH_X, 0] = [self.loop_radius, w, phase + np.pi / 2]
        ch[CH_Y, 0] = [self.loop_radius * ecc, w, phase]
        wobble = 0.12 * self.loop_radius
        ch[CH_X, 1] = [wobble, 3 * w, rng.uniform(0, 2 * np.pi)]
        ch[CH_Y, 1] = [wobble, 3 * w, rng.uniform(0, 2 * np.pi)]
        if self.kind == "handheld":
            # sideways sway at the step rate: it moves the body, the heading follows the path
            step_hz = 0.9
            ch[CH_SWAY_X, 0] = [0.03, 2 * np.pi * step_hz, rng.uniform(0, 2 * np.pi)]
            ch[CH_SWAY_Y, 0] = [0.03, 2 * np.pi * step_hz, rng.uniform(0, 2 * np.pi)]
        if self.bob:
            ch[CH_Z, 0] = [self.bob, 2 * np.pi * self.bob_hz, rng.uniform(0, 2 * np.pi)]
        if self.yaw_sway:
            ch[CH_YAW, 0] = [self.yaw_sway, 2 * np.pi * self.yaw_sway_hz, rng.uniform(0, 2 * np.pi)]
            ch[CH_YAW, 1] = [0.3 * self.yaw_sway, 2 * np.pi * self.yaw_sway_hz * 2.3, rng.uniform(0, 2 * np.pi)]
        if self.tilt:
            for c, f in ((CH_PITCH, 1.0), (CH_ROLL, 1.37)):
                ch[c, 0] = [self.tilt, 2 * np.pi * self.tilt_hz * f, rng.uniform(0, 2 * np.pi)]
                ch[c, 1] = [0.4 * self.tilt, 2 * np.pi * self.tilt_hz * f * 2.1, rng.uniform(0, 2 * np.pi)]
        return ch


def path_samples(channels: np.ndarray, duration_s: float, samples: int = 4000) -> np.ndarray:
    """x/y samples along the path over ``duration_s``, for placing the world around it."""
    t = np.linspace(0.0, duration_s, samples)
    x = sum(a * np.sin(w * t + p) for a, w, p in channels[CH_X])
    y = sum(a * np.sin(w * t + p) for a, w, p in channels[CH_Y])
    return np.column_stack([x, y])
