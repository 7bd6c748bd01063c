"""The first step's correlative search (lo_core/first_step.py): its kernels against numpy, its search
on the grid against the exhaustive argmax (ties included), and the motions it finds on a real scan, on a scene whose ground
rings favour zero motion and on a curved road whose true turn falls between 1-degree steps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lo_core.first_step import (
    RESOLUTION, VOXEL, _occupancy_bits, best_overlap, candidate_motions, correlative_first_step, overlap_counts_on_grid,
    voxel_overlap_counts, yaw_resolution_for,
)
from lo_core.neighbours import build_voxel_index
from lo_core.se3 import rotation_from_euler_zyx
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
    candidates = candidate_motions(1.0, np.radians(2.0), np.radians(1.0))
    assert len(candidates) == 9 * 9 * 5
    np.testing.assert_array_equal(candidates[0], 0.0)
    assert np.abs(candidates[:, :2]).max() == pytest.approx(1.0) and np.abs(candidates[:, 3]).max() == pytest.approx(
        np.radians(2.0))
    sizes = np.hypot(np.hypot(candidates[:, 0] / RESOLUTION, candidates[:, 1] / RESOLUTION),
                     candidates[:, 3] / np.radians(1.0))
    assert (np.diff(sizes) >= -1e-9).all()


def real_scan() -> np.ndarray:
    fields = read_cloud(DATA / "target.ply").fields
    return np.column_stack([fields["x"], fields["y"], fields["z"]]).astype(np.float64)


@pytest.mark.parametrize("x, y, yaw_deg", [(0.0, -1.75, 0.0), (0.75, -1.5, 4.0), (-2.0, 0.5, -6.0)])
def test_a_real_scan_moved_on_the_grid_is_found(x, y, yaw_deg):
    previous = real_scan()
    current = moved_by(previous, x, y, np.radians(yaw_deg))
    guess = correlative_first_step(current, previous, 2.5, np.radians(8.0), min_height=-100.0)
    np.testing.assert_allclose(guess[:3, 3], [x, y, 0.0], atol=1e-9)  # translations on the grid: exactly
    # the turn to within the grid's own step (the farthest point moved by a translation step)
    step = yaw_resolution_for(current)
    assert abs(np.arctan2(guess[1, 0], guess[0, 0]) - np.radians(yaw_deg)) <= step / 2 + 1e-12


def test_the_turn_step_moves_the_farthest_point_by_one_translation_step():
    points = np.array([[3.0, 4.0, 0.0], [-30.0, 40.0, 7.0], [1.0, 0.0, -2.0]])
    step = yaw_resolution_for(points)
    assert 2 * 50.0 * np.sin(step / 2) == pytest.approx(RESOLUTION)  # the chord at 50 m
    near = yaw_resolution_for(np.array([[0.1, 0.0, 0.0]]))  # no closer than three steps, as Cartographer
    assert 2 * 3 * RESOLUTION * np.sin(near / 2) == pytest.approx(RESOLUTION)


def test_occupancy_bits_match_numpy():
    rng = np.random.default_rng(5)
    cells = np.unique(rng.integers(-80, 80, (300, 3)), axis=0)
    low, high = np.array([-70, -75, -60]), np.array([60, 71, 50])
    bits = _occupancy_bits(cells, low, high)
    assert bits.shape == (111, 131, 3)
    every_bit = (bits[..., None] >> np.arange(64, dtype=np.uint64)) & np.uint64(1)  # [c, a, word, bit]
    c, a, b = np.nonzero(every_bit.reshape(bits.shape[0], bits.shape[1], -1))  # b = word * 64 + bit
    held = set(zip(a + low[0], b + low[1], c + low[2]))
    assert held == {tuple(c) for c in cells if (c >= low).all() and (c <= high).all()}


def test_overlap_counts_on_grid_match_numpy():
    """Every grid motion's count is the one the slow, obvious count gives, and the one of
    voxel_overlap_counts, point for point (integer-grid clouds: many points on voxel borders)."""
    rng = np.random.default_rng(11)
    target = rng.integers(-6, 6, (200, 3)).astype(np.float64) / 2
    source = np.ascontiguousarray(target[:80] + rng.integers(-2, 3, (80, 3)) * 0.25)
    xs, ys = np.arange(-3, 4) * RESOLUTION, np.arange(-2, 5) * RESOLUTION
    turns = np.array([-0.2, 0.0, 0.05, np.pi / 2])
    cells = np.floor(target / VOXEL).astype(np.int64)
    low, high = cells.min(axis=0) - 1, cells.max(axis=0) + 1  # larger than any moved point needs here: 0 outside
    got = overlap_counts_on_grid(source, _occupancy_bits(cells, low, high), low, xs, ys, turns, VOXEL)
    t, i, j = np.meshgrid(np.arange(len(turns)), np.arange(len(xs)), np.arange(len(ys)), indexing="ij")
    motions = np.column_stack([xs[i.ravel()], ys[j.ravel()], np.zeros(t.size), turns[t.ravel()]])
    np.testing.assert_array_equal(got.ravel(), overlap_counts_numpy(source, target, VOXEL, motions))
    table_keys, table_voxels, *_ = build_voxel_index(target, VOXEL)
    np.testing.assert_array_equal(got.ravel(), voxel_overlap_counts(source, table_keys, table_voxels, VOXEL, motions))


@pytest.mark.parametrize("seed", range(4))
def test_the_search_finds_the_exhaustive_best_and_its_tie(seed):
    """The same candidate as np.argmax over every count, the smallest motion among equals (coarse
    random clouds make many ties)."""
    rng = np.random.default_rng(seed)
    target = rng.uniform(-8, 8, (300, 3)).round(0 if seed % 2 else 1)
    source = np.ascontiguousarray(target[rng.permutation(300)[:120]] + rng.normal(0, 0.3, (120, 3)))
    candidates = candidate_motions(2.0, np.radians(6.0), np.radians(1.5))
    table_keys, table_voxels, *_ = build_voxel_index(target, VOXEL)
    counts = voxel_overlap_counts(source, table_keys, table_voxels, VOXEL, candidates)
    assert best_overlap(source, target, candidates) == int(np.argmax(counts))


def test_the_search_finds_the_exhaustive_best_on_a_real_scan():
    previous = real_scan()
    current = np.ascontiguousarray(moved_by(previous, 0.3, -1.2, np.radians(2.3))[::7])
    candidates = candidate_motions(2.5, np.radians(8.0), yaw_resolution_for(current))
    table_keys, table_voxels, *_ = build_voxel_index(previous, VOXEL)
    counts = voxel_overlap_counts(current, table_keys, table_voxels, VOXEL, candidates)
    assert best_overlap(current, previous, candidates) == int(np.argmax(counts))


@pytest.mark.parametrize("seed", range(8))
def test_the_search_is_the_exhaustive_argmax_on_random_clouds(seed):
    """Random clouds, on an integer grid half the time (many equal counts, so the first of equals
    decides), small and large reaches, far points (fine turns) and near ones: the index is np.argmax of
    voxel_overlap_counts over every candidate, and so is the answer for the candidates shuffled (a
    search that broke ties by anything but the candidates' order would fail here)."""
    rng = np.random.default_rng(100 + seed)
    scale = [4.0, 12.0, 40.0, 120.0][seed % 4]
    target = rng.uniform(-scale, scale, (400, 3)) * [1.0, 1.0, 0.1]
    if seed % 2 == 0:
        target = target.round()
    n = int(rng.integers(30, 200))
    source = target[rng.permutation(len(target))[:n]] + rng.normal(0.0, 0.3, (n, 3))
    if seed % 2 == 0:
        source = source.round()
    source = np.ascontiguousarray(source)
    reach = [0.5, 1.0, 2.5, 4.0][(seed // 2) % 4]
    candidates = candidate_motions(reach, np.radians(rng.uniform(1.0, 10.0)),
                                   max(yaw_resolution_for(source), np.radians(0.5)))
    table_keys, table_voxels, *_ = build_voxel_index(target, VOXEL)
    counts = voxel_overlap_counts(source, table_keys, table_voxels, VOXEL, candidates)
    assert (counts == counts.max()).sum() > 1 or seed % 2  # the integer clouds do tie at the best
    assert best_overlap(source, target, candidates) == int(np.argmax(counts))
    shuffled = rng.permutation(len(candidates))
    assert best_overlap(source, target, candidates[shuffled]) == int(np.argmax(counts[shuffled]))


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


def curved_road_scan(arc: float, radius: float = 150.0) -> np.ndarray:
    """A LiDAR ``arc`` metres along a road that curves left with ``radius``: walls 6 m either side that
    look the same after any move along the curve (sampled densely, so what they show is their shape,
    not a sensor's pattern), and thin posts every 4 m along them, in that LiDAR's frame (x right,
    y ahead). From one scan to the next, the true motion is the arc: a turn of arc / radius."""
    centre = np.array([-radius, 0.0])
    heights = np.arange(-1.0, 1.01, 0.25)
    walls = []
    for offset in (-6.0, 6.0):
        r = radius + offset
        angles = np.arange(-70.0, 70.0, 0.1) / r
        xy = centre + r * np.column_stack([np.cos(angles), np.sin(angles)])
        walls.append(np.column_stack([np.repeat(xy, len(heights), axis=0), np.tile(heights, len(xy))]))
    posts = []
    for r in (radius - 5.9, radius + 5.9):
        for a in np.arange(-66.0, 67.0, 4.0) / r:
            xy = centre + r * np.array([np.cos(a), np.sin(a)])
            posts.append(np.column_stack([np.full((len(heights), 2), xy), heights]))
    world = np.vstack(walls + posts)
    theta = arc / radius  # the LiDAR turned about the centre of the curve
    position = centre + radius * np.array([np.cos(theta), np.sin(theta)])
    local = (world[:, :2] - position) @ rotation_from_euler_zyx(theta, 0.0, 0.0)[:2, :2]
    return np.column_stack([local, world[:, 2]])


def test_a_turn_between_one_degree_steps_does_not_make_zero_motion_win():
    """Zero motion maps the walls exactly onto themselves; a grid of 1-degree turns misplaces them
    at the true 0.57-degree step by up to 0.3 m, 40 m away, and zero motion won there (as on the
    version-5 motorway, docs/benchmarks.md "The first step made robust"). Turns fine enough for the
    farthest point find the true step."""
    previous, current = curved_road_scan(0.0), curved_road_scan(1.5)
    theta = 1.5 / 150.0  # where the second LiDAR is, seen from the first
    expected = np.array([-150.0 * (1 - np.cos(theta)), 150.0 * np.sin(theta)])
    one_degree = candidate_motions(2.5, np.radians(8.0), np.radians(1.0))
    table_keys, table_voxels, *_ = build_voxel_index(previous, VOXEL)
    counts = voxel_overlap_counts(np.ascontiguousarray(current), table_keys, table_voxels, VOXEL, one_degree)
    # the 1-degree grid's best over every point is zero motion (main's search, over every other
    # voxel, guessed 0.25 m: still 1.25 m short)
    np.testing.assert_array_equal(one_degree[int(np.argmax(counts))], 0.0)
    guess = correlative_first_step(current, previous, 2.5, np.radians(8.0), min_height=-100.0)
    assert np.hypot(*(guess[:2, 3] - expected)) < RESOLUTION
    assert abs(np.arctan2(guess[1, 0], guess[0, 0]) - theta) < np.radians(0.2)
