"""The first step's correlative search (lo_core/first_step.py): its kernel against numpy, and the
motions it finds on a real scan and on a scene whose ground rings favour zero motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lo_core.first_step import (
    RESOLUTION, VOXEL, YAW_RESOLUTION, candidate_motions, correlative_first_step, voxel_overlap_counts,
)
from lo_core.neighbours import build_voxel_index
from lo_core.se3 import rotation_from_euler_zyx, se3_from_rt
from lo_core.sources.cloud_files import read_cloud

DATA = Path(__file__).parent / "data" / "small_gicp"


def overlap_counts_numpy(source, target, voxel, candidates):
    occupied = {tuple(k) for k in np.floor(target / voxel).astype(np.int64)}
    out = []
    for x, y, z, yaw in candidates:
        moved = source @ rotation_from_euler_zyx(yaw, 0.0, 0.0).T + [x, y, z]
        out.append(sum(tuple(k) in occupied for k in np.floor(moved / voxel).astype(np.int64)))
    return np.array(out)


def moved_by(points: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """The points seen from a LiDAR at (x, y) turned by yaw: previous_T_current maps them back."""
    return (points - [x, y, 0.0]) @ rotation_from_euler_zyx(yaw, 0.0, 0.0)


def test_overlap_counts_match_numpy():
    rng = np.random.default_rng(3)
    target = rng.uniform(-10, 10, (400, 3))
    source = target[:150] + rng.normal(0, 0.2, (150, 3))
    candidates = np.array([[0, 0, 0, 0], [0.5, -0.25, 0, 0.03], [-1.0, 2.0, 0.1, -0.1], [3.3, 0, 0, 0.5]])
    table_keys, table_voxels, *_ = build_voxel_index(target, VOXEL)
    got = voxel_overlap_counts(source, table_keys, table_voxels, VOXEL, candidates)
    np.testing.assert_array_equal(got, overlap_counts_numpy(source, target, VOXEL, candidates))


def test_candidates_cover_the_reach_nearest_to_no_motion_first():
    candidates = candidate_motions(1.0, np.radians(2.0))
    assert len(candidates) == 9 * 9 * 5
    np.testing.assert_array_equal(candidates[0], 0.0)
    assert np.abs(candidates[:, :2]).max() == pytest.approx(1.0) and np.abs(candidates[:, 3]).max() == pytest.approx(
        np.radians(2.0))
    sizes = np.hypot(np.hypot(candidates[:, 0] / RESOLUTION, candidates[:, 1] / RESOLUTION),
                     candidates[:, 3] / YAW_RESOLUTION)
    assert (np.diff(sizes) >= -1e-9).all()


@pytest.mark.parametrize("x, y, yaw_deg", [(0.0, -1.75, 0.0), (0.75, -1.5, 4.0), (-2.0, 0.5, -6.0)])
def test_a_real_scan_moved_on_the_grid_is_found_exactly(x, y, yaw_deg):
    fields = read_cloud(DATA / "target.ply").fields
    previous = np.column_stack([fields["x"], fields["y"], fields["z"]]).astype(np.float64)
    current = moved_by(previous, x, y, np.radians(yaw_deg))
    guess = correlative_first_step(current, previous, 2.5, np.radians(8.0), min_height=-100.0)
    expected = se3_from_rt(rotation_from_euler_zyx(np.radians(yaw_deg), 0.0, 0.0), np.array([x, y, 0.0]))
    np.testing.assert_allclose(guess, expected, atol=1e-9)


def road_scan(offset: float) -> np.ndarray:
    """A LiDAR 1.8 m above a flat road: ground rings fixed to the sensor, rails along y that look
    the same after any shift along them, and posts every 4 m, ``offset`` back along y."""
    angles = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rings = [np.column_stack([r * np.cos(angles), r * np.sin(angles), np.full(720, -1.8)])
             for r in np.geomspace(3.0, 40.0, 40)]
    along = np.arange(-30.0, 30.0, 0.1)
    rails = [np.column_stack([np.full(len(along), side), along, np.full(len(along), -1.0)]) for side in (-6.0, 6.0)]
    heights = np.arange(-1.8, 0.5, 0.1)
    posts = [np.column_stack([np.full(len(heights), side), np.full(len(heights), y - offset), heights])
             for side in (-6.0, 6.0) for y in np.arange(-28.0, 29.0, 4.0)]
    return np.vstack(rings + rails + posts)


def test_ground_rings_that_favour_zero_motion_are_left_out():
    previous, current = road_scan(0.0), road_scan(1.5)  # moved 1.5 m along y
    with_ground = correlative_first_step(current, previous, 2.5, np.radians(8.0), min_height=-100.0)
    assert np.allclose(with_ground, np.eye(4))
    guess = correlative_first_step(current, previous, 2.5, np.radians(8.0), min_height=-1.0)
    np.testing.assert_allclose(guess[:3, 3], [0.0, 1.5, 0.0], atol=1e-9)
    np.testing.assert_allclose(guess[:3, :3], np.eye(3), atol=1e-9)
