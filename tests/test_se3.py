"""Identities of the SE(3)/SO(3) kernels, checked on random inputs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from lo_core.se3 import (
    hat,
    quat_from_rotation,
    rotation_angle,
    rotation_from_quat,
    se3_exp,
    se3_interpolate,
    se3_inverse,
    se3_log,
    so3_exp,
    so3_log,
)

# Numba compiles on first call, which would trip hypothesis' per-example deadline.
settings.register_profile("se3", deadline=None, max_examples=150)
settings.load_profile("se3")

units = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array).filter(
    lambda v: np.linalg.norm(v) > 1e-3
).map(lambda v: v / np.linalg.norm(v))
# Mixes tiny angles (Taylor branches), ordinary ones and ones just short of pi.
angles = st.one_of(
    st.floats(0.0, 1e-5),
    st.floats(0.0, np.pi),
    st.floats(1e-12, 1e-2).map(lambda gap: np.pi - gap),
)
translations = st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3).map(np.array)


@st.composite
def rotation_vectors(draw, max_angle=np.pi):
    return draw(units) * min(draw(angles), max_angle)


@st.composite
def twists(draw, max_angle=np.pi):
    return np.concatenate([draw(translations), draw(rotation_vectors(max_angle))])


poses = twists().map(se3_exp)


def twist_matrix(xi):
    out = np.zeros((4, 4))
    out[:3, :3] = hat(xi[3:])
    out[:3, 3] = xi[:3]
    return out


@given(twists())
def test_se3_exp_matches_matrix_exponential(xi):
    assert np.allclose(se3_exp(xi), scipy.linalg.expm(twist_matrix(xi)), rtol=0, atol=1e-12)


@given(rotation_vectors())
def test_so3_exp_matches_scipy_rotvec(phi):
    assert np.allclose(so3_exp(phi), Rotation.from_rotvec(phi).as_matrix(), rtol=0, atol=1e-14)


@given(poses)
def test_exp_of_log_is_identity(T):
    assert np.allclose(se3_exp(se3_log(T)), T, rtol=0, atol=1e-12)


@given(twists(max_angle=np.pi - 1e-3))
def test_log_of_exp_is_identity(xi):
    assert np.allclose(se3_log(se3_exp(xi)), xi, rtol=0, atol=1e-9)


@given(poses)
def test_inverse(T):
    assert np.allclose(se3_inverse(T) @ T, np.eye(4), rtol=0, atol=1e-12)
    assert np.allclose(se3_inverse(T), np.linalg.inv(T), rtol=0, atol=1e-12)


@given(rotation_vectors())
def test_quaternion_round_trip_and_sign(phi):
    R = so3_exp(phi)
    q = quat_from_rotation(R)
    assert q[3] >= 0.0
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
    assert np.allclose(rotation_from_quat(q), R, rtol=0, atol=1e-14)
    reference = Rotation.from_matrix(R).as_quat()  # (x, y, z, w), like ours
    assert np.allclose(q, reference, atol=1e-12) or np.allclose(q, -reference, atol=1e-12)


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).map(np.array))
def test_rotation_from_quaternion_normalises(q):
    if np.linalg.norm(q) < 1e-3:
        return
    R = rotation_from_quat(q)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-13)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)
    assert np.allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-13)


@given(poses, poses)
def test_interpolation_endpoints(A, B):
    assert np.allclose(se3_interpolate(A, B, 0.0), A, atol=1e-12)
    assert np.allclose(se3_interpolate(A, B, 1.0), B, atol=1e-9)


@given(poses, twists(max_angle=np.pi - 1e-3))
def test_interpolation_midpoint_applied_twice_reaches_the_end(A, xi):
    B = A @ se3_exp(xi)
    half_step = se3_inverse(A) @ se3_interpolate(A, B, 0.5)
    assert np.allclose(A @ half_step @ half_step, B, atol=1e-9)


@given(units, st.floats(1e-12, 1e-2))
def test_log_near_pi_recovers_angle_and_axis(axis, gap):
    theta = np.pi - gap
    R = Rotation.from_rotvec(axis * theta).as_matrix()
    phi = so3_log(R)
    assert np.linalg.norm(phi) == pytest.approx(theta, abs=1e-12)
    assert np.allclose(so3_exp(phi), R, rtol=0, atol=1e-13)


@pytest.mark.parametrize("axis", [np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])])
def test_log_at_exactly_pi(axis):
    R = 2.0 * np.outer(axis, axis) - np.eye(3)  # rotation by pi about axis
    phi = so3_log(R)
    assert np.allclose(np.abs(phi), np.pi * axis, atol=1e-15)
    assert np.allclose(so3_exp(phi), R, atol=1e-15)


@given(rotation_vectors())
def test_rotation_angle_is_norm_of_log(phi):
    angle = rotation_angle(so3_exp(phi))
    # Relative check: tiny angles must stay resolved, not collapse to 0.
    assert angle == pytest.approx(np.linalg.norm(phi), rel=1e-9, abs=1e-15)


def test_orthonormalized_pose_is_the_nearest_rotation_and_leaves_rotations_alone():
    from scipy.linalg import polar

    from lo_core.se3 import se3_orthonormalized

    rng = np.random.default_rng(3)
    T = se3_exp(rng.normal(size=6))
    assert np.allclose(se3_orthonormalized(T), T, atol=1e-12)
    skewed = T.copy()
    skewed[:3, :3] = T[:3, :3] + 1e-3 * rng.normal(size=(3, 3))
    fixed = se3_orthonormalized(skewed)
    nearest, _ = polar(skewed[:3, :3])  # the orthogonal factor of the polar decomposition
    assert np.allclose(fixed[:3, :3], nearest, atol=1e-12)
    assert np.linalg.det(fixed[:3, :3]) > 0 and np.array_equal(fixed[:3, 3], skewed[:3, 3])
