"""SE(3) and SO(3) utilities on plain arrays.

Every function is ``@njit`` and takes/returns numpy arrays, so the same code
serves Python callers and other kernels. Conventions:

* a pose is a 4x4 homogeneous matrix ``T = [R t; 0 1]``;
* a twist is ``xi = (rho, phi)``: translation part first, rotation part last;
* quaternions are ``(qx, qy, qz, qw)``, the order of evalio, TUM and ROS.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_SMALL_ANGLE = 1e-8


@njit(cache=True)
def hat(w):
    """Skew-symmetric matrix of a 3-vector: ``hat(w) @ v == cross(w, v)``."""
    out = np.zeros((3, 3))
    out[0, 1] = -w[2]
    out[0, 2] = w[1]
    out[1, 0] = w[2]
    out[1, 2] = -w[0]
    out[2, 0] = -w[1]
    out[2, 1] = w[0]
    return out


@njit(cache=True)
def so3_exp(phi):
    """Rodrigues' formula: rotation matrix of the rotation vector ``phi``."""
    theta = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = hat(phi)
    if theta < _SMALL_ANGLE:
        # Second-order Taylor keeps orthogonality to ~1e-16 for tiny angles.
        return np.eye(3) + K + 0.5 * (K @ K)
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / (theta * theta)
    return np.eye(3) + a * K + b * (K @ K)


@njit(cache=True)
def so3_log(R):
    """Rotation vector of a rotation matrix, stable near 0 and near pi."""
    w = np.empty(3)
    w[0] = R[2, 1] - R[1, 2]
    w[1] = R[0, 2] - R[2, 0]
    w[2] = R[1, 0] - R[0, 1]
    cos_theta = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    sin_theta = 0.5 * np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    # atan2 keeps full precision at both ends, where arccos(cos) loses digits.
    theta = np.arctan2(sin_theta, cos_theta)
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta < 1e-2:
        # Near pi the antisymmetric part vanishes; read the axis off the
        # symmetric part, (R + R^T) / 2 = cos I + (1 - cos) a a^T, which holds
        # no sin term that would tilt the axis.
        B = (0.5 * (R + R.T) - cos_theta * np.eye(3)) / (1.0 - cos_theta)
        k = 0
        if B[1, 1] > B[k, k]:
            k = 1
        if B[2, 2] > B[k, k]:
            k = 2
        axis = B[:, k] / np.sqrt(B[k, k])
        # Choose the sign consistent with the (tiny) antisymmetric part.
        if axis[0] * w[0] + axis[1] * w[1] + axis[2] * w[2] < 0.0:
            axis = -axis
        n = np.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        return theta * axis / n
    return (0.5 * theta / sin_theta) * w


@njit(cache=True)
def so3_left_jacobian(phi):
    """Left Jacobian of SO(3), the V matrix of the SE(3) exponential."""
    theta = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = hat(phi)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * K + (K @ K) / 6.0
    t2 = theta * theta
    half_sin = np.sin(0.5 * theta)
    # 2 sin^2(theta/2) equals 1 - cos(theta) without its cancellation for small theta.
    return (
        np.eye(3)
        + (2.0 * half_sin * half_sin / t2) * K
        + ((theta - np.sin(theta)) / (t2 * theta)) * (K @ K)
    )


@njit(cache=True)
def so3_left_jacobian_inv(phi):
    theta = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = hat(phi)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * K + (K @ K) / 12.0
    half = 0.5 * theta
    coef = (1.0 - half * np.cos(half) / np.sin(half)) / (theta * theta)
    return np.eye(3) - 0.5 * K + coef * (K @ K)


@njit(cache=True)
def se3_exp(xi):
    """Pose of the twist ``xi = (rho, phi)``."""
    T = np.eye(4)
    phi = xi[3:6].copy()
    T[:3, :3] = so3_exp(phi)
    T[:3, 3] = so3_left_jacobian(phi) @ xi[0:3].copy()
    return T


@njit(cache=True)
def se3_log(T):
    """Twist ``(rho, phi)`` of a pose; inverse of :func:`se3_exp`."""
    phi = so3_log(T[:3, :3].copy())
    out = np.empty(6)
    out[0:3] = so3_left_jacobian_inv(phi) @ T[:3, 3].copy()
    out[3:6] = phi
    return out


@njit(cache=True)
def se3_inverse(T):
    out = np.eye(4)
    Rt = T[:3, :3].T.copy()
    out[:3, :3] = Rt
    out[:3, 3] = -(Rt @ T[:3, 3].copy())
    return out


@njit(cache=True)
def se3_orthonormalized(T):
    """``T`` with its rotation replaced by the nearest rotation matrix (SVD).

    Products of many poses leave SO(3) by rounding; where a pose's inverse is
    taken as its transpose, that error is multiplied, not just carried.
    """
    U, _, Vt = np.linalg.svd(T[:3, :3].copy())
    R = U @ Vt
    if np.linalg.det(R) < 0.0:
        U[:, 2] = -U[:, 2]
        R = U @ Vt
    out = T.copy()
    out[:3, :3] = R
    return out


@njit(cache=True)
def se3_compose(A, B):
    return A @ B


@njit(cache=True)
def se3_from_rt(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


@njit(cache=True)
def se3_interpolate(A, B, alpha):
    """Geodesic interpolation ``A exp(alpha log(A^-1 B))``; alpha 0 -> A, 1 -> B."""
    delta = se3_log(se3_inverse(A) @ B)
    return A @ se3_exp(alpha * delta)


@njit(cache=True)
def transform_points(T, points):
    """Apply pose ``T`` to an (N, 3) array of points."""
    n = points.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        for r in range(3):
            out[i, r] = (
                T[r, 0] * points[i, 0] + T[r, 1] * points[i, 1] + T[r, 2] * points[i, 2] + T[r, 3]
            )
    return out


@njit(cache=True)
def rotation_angle(R):
    """Angle in radians of a rotation matrix, in [0, pi]."""
    cos_theta = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    wx = R[2, 1] - R[1, 2]
    wy = R[0, 2] - R[2, 0]
    wz = R[1, 0] - R[0, 1]
    # atan2 rather than arccos: arccos(1 - eps) cannot resolve small angles.
    return np.arctan2(0.5 * np.sqrt(wx * wx + wy * wy + wz * wz), cos_theta)


@njit(cache=True)
def quat_from_rotation(R):
    """Unit quaternion ``(qx, qy, qz, qw)`` with ``qw >= 0`` (Shepperd's method)."""
    q = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q[3] = 0.25 * s
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = (R[0, 2] - R[2, 0]) / s
        q[2] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[3] = (R[2, 1] - R[1, 2]) / s
        q[0] = 0.25 * s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[3] = (R[0, 2] - R[2, 0]) / s
        q[0] = (R[0, 1] + R[1, 0]) / s
        q[1] = 0.25 * s
        q[2] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[3] = (R[1, 0] - R[0, 1]) / s
        q[0] = (R[0, 2] + R[2, 0]) / s
        q[1] = (R[1, 2] + R[2, 1]) / s
        q[2] = 0.25 * s
    if q[3] < 0.0:
        q = -q
    return q / np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)


@njit(cache=True)
def rotation_from_quat(q):
    """Rotation matrix of a quaternion ``(qx, qy, qz, qw)``; normalises first."""
    n = np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    x = q[0] / n
    y = q[1] / n
    z = q[2] / n
    w = q[3] / n
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - z * w)
    R[0, 2] = 2.0 * (x * z + y * w)
    R[1, 0] = 2.0 * (x * y + z * w)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - x * w)
    R[2, 0] = 2.0 * (x * z - y * w)
    R[2, 1] = 2.0 * (y * z + x * w)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


@njit(cache=True)
def pose_from_tq(t, q):
    """Pose from translation ``(x, y, z)`` and quaternion ``(qx, qy, qz, qw)``."""
    return se3_from_rt(rotation_from_quat(q), t)


@njit(cache=True)
def poses_to_tq(poses):
    """(N, 4, 4) poses -> (N, 7) rows ``x y z qx qy qz qw``."""
    n = poses.shape[0]
    out = np.empty((n, 7))
    for i in range(n):
        out[i, 0:3] = poses[i, :3, 3]
        out[i, 3:7] = quat_from_rotation(poses[i, :3, :3].copy())
    return out


@njit(cache=True)
def poses_from_tq(rows):
    """(N, 7) rows ``x y z qx qy qz qw`` -> (N, 4, 4) poses."""
    n = rows.shape[0]
    out = np.empty((n, 4, 4))
    for i in range(n):
        out[i] = pose_from_tq(rows[i, 0:3].copy(), rows[i, 3:7].copy())
    return out


@njit(cache=True)
def rotation_from_euler_zyx(yaw, pitch, roll):
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)``, the aerospace convention."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty((3, 3))
    R[0, 0] = cy * cp
    R[0, 1] = cy * sp * sr - sy * cr
    R[0, 2] = cy * sp * cr + sy * sr
    R[1, 0] = sy * cp
    R[1, 1] = sy * sp * sr + cy * cr
    R[1, 2] = sy * sp * cr - cy * sr
    R[2, 0] = -sp
    R[2, 1] = cp * sr
    R[2, 2] = cp * cr
    return R
