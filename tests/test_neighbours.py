"""The voxel-hash neighbour search against scipy's cKDTree and brute force."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from lo_core.features.column_grid import column_grid, k_nearest_in_columns
from lo_core.neighbours import (
    build_voxel_index,
    hash_lookup,
    nearest_neighbour,
    nearest_neighbour_remembered,
    voxel_key,
)


def kdtree_nearest(points, queries, k, max_distance):
    """cKDTree answers in this module's conventions: -1 / inf where nothing is in range."""
    dist, idx = cKDTree(points).query(queries, k=k, distance_upper_bound=max_distance)
    idx = np.where(np.isinf(dist), -1, idx)
    return idx, dist


def lidar_like_cloud(rng, n):
    """A ground ring plus a wall and a cluster: uneven density, as in real scans."""
    n_ground = n // 2
    r = rng.uniform(1.0, 30.0, n_ground)
    a = rng.uniform(0.0, 2.0 * np.pi, n_ground)
    ground = np.c_[r * np.cos(a), r * np.sin(a), rng.normal(-1.5, 0.02, n_ground)]
    n_wall = n // 4
    wall = np.c_[np.full(n_wall, 8.0), rng.uniform(-10, 10, n_wall), rng.uniform(-1.5, 3, n_wall)]
    cluster = rng.normal([3.0, -4.0, 0.0], 0.3, (n - n_ground - n_wall, 3))
    return np.concatenate([ground, wall, cluster])


@pytest.mark.parametrize(
    ("voxel_size", "max_distance"),
    [(1.0, 1.0), (2.0, 0.7), (0.5, 0.5), (0.3, 1.0), (0.05, 0.4)],
)
@pytest.mark.parametrize("cloud", ["uniform", "lidar_like"])
def test_nearest_matches_kdtree(voxel_size, max_distance, cloud):
    rng = np.random.default_rng(7)
    if cloud == "uniform":
        points = rng.uniform(-10.0, 10.0, (4000, 3))
    else:
        points = lidar_like_cloud(rng, 4000)
    # Half near the cloud, half anywhere, so both hits and misses occur.
    queries = np.concatenate(
        [
            points[rng.integers(0, len(points), 1000)] + rng.normal(0.0, 0.3, (1000, 3)),
            rng.uniform(-35.0, 35.0, (1000, 3)),
        ]
    )
    index = build_voxel_index(points, voxel_size)

    idx, dist = nearest_neighbour(*index, voxel_size, queries, max_distance)
    ref_idx, ref_dist = kdtree_nearest(points, queries, 1, max_distance)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-12)
    assert (idx == -1).any() and (idx >= 0).any()
    assert_memory_changes_nothing(rng, points, index, voxel_size, queries, max_distance, idx)


def no_memory(n):
    return np.full(n, -2, dtype=np.int64), np.zeros((n, 3)), np.zeros(n)


def assert_memory_changes_nothing(rng, points, index, voxel_size, queries, max_distance, idx):
    """Searched from nothing, then again and again as the queries move (by nothing, by millimetres,
    by centimetres, some by metres), each time from the last call's memory: always the plain search's
    answer, and most moves of a millimetre decided without a search (their memory kept)."""
    first, *memory = nearest_neighbour_remembered(*index, voxel_size, queries, max_distance, points,
                                                  *no_memory(len(queries)), 0.05, True)
    np.testing.assert_array_equal(first, idx)
    moved = queries
    for step in (0.0, 0.001, 0.001, 0.02, 0.3):
        moved = moved + rng.normal(0.0, step, moved.shape)
        moved[rng.random(len(moved)) < 0.02] += rng.normal(0.0, 3.0, 3)  # a few jump far
        plain, _ = nearest_neighbour(*index, voxel_size, moved, max_distance)
        got, *next_memory = nearest_neighbour_remembered(*index, voxel_size, moved, max_distance, points,
                                                         *memory, 0.05, True)
        np.testing.assert_array_equal(got, plain)
        decided = np.all(next_memory[1] == memory[1], axis=1)
        if step == 0.001:
            assert decided.mean() > 0.5 and not decided.all()
        # without searching the unremembered: those left -2, every other answer the same
        partial, *_ = nearest_neighbour_remembered(*index, voxel_size, moved, max_distance, points,
                                                   *memory, 0.05, False)
        left = partial == -2
        np.testing.assert_array_equal(partial[~left], plain[~left])
        assert (memory[0][left] < 0).all()
        memory = next_memory
    # a match that is no point of the cloud is no memory: the plain answer, never a read out of bounds
    foreign = memory[0].copy()
    foreign[::2] = len(points) + 7
    got, *_ = nearest_neighbour_remembered(*index, voxel_size, moved, max_distance, points, foreign, *memory[1:],
                                           0.05, True)
    np.testing.assert_array_equal(got, nearest_neighbour(*index, voxel_size, moved, max_distance)[0])


@settings(deadline=None, max_examples=60)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_points=st.integers(0, 60),
    voxel_size=st.sampled_from([0.25, 0.5, 1.0, 3.0]),
    max_distance=st.sampled_from([0.5, 1.0, 2.5]),
    k=st.integers(1, 8),
)
def test_integer_grid_ties_resolve_to_lowest_index(seed, n_points, voxel_size, max_distance, k):
    """Points on an integer grid make many exact ties and points on voxel and column faces: the voxel
    hash's nearest (within ``max_distance``, inclusive) and the column grid's k nearest (strictly within,
    as cKDTree) against brute force."""
    rng = np.random.default_rng(seed)
    points = rng.integers(-3, 4, (n_points, 3)).astype(float)
    queries = rng.integers(-4, 5, (25, 3)).astype(float) * 0.5
    index = build_voxel_index(points, voxel_size)
    idx, dist = nearest_neighbour(*index, voxel_size, queries, max_distance)
    k_idx = k_nearest_in_columns(column_grid(points, max_distance), queries, k, max_distance)
    # remembered from every other query's position (ties abound): each answer as the plain search's
    memory = nearest_neighbour_remembered(*index, voxel_size, queries, max_distance, points,
                                          *no_memory(len(queries)), 0.5, True)[1:]
    for shift in range(len(queries)):
        shifted = np.roll(queries, shift, axis=0)
        plain, _ = nearest_neighbour(*index, voxel_size, shifted, max_distance)
        got, *_ = nearest_neighbour_remembered(*index, voxel_size, shifted, max_distance, points, *memory, 0.5, True)
        np.testing.assert_array_equal(got, plain)

    # Brute force on squared distances, as the kernels compare them (the square
    # roots of two different squares can round to the same value).
    all_sq = ((queries[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    for q in range(len(queries)):
        order = np.lexsort((np.arange(n_points), all_sq[q]))
        within = [j for j in order if all_sq[q, j] <= max_distance**2]
        assert idx[q] == (within[0] if within else -1)
        assert dist[q] == (np.sqrt(all_sq[q, within[0]]) if within else np.inf)
        strictly = [j for j in order if all_sq[q, j] < max_distance**2][:k]
        expected = np.full(k, n_points)
        expected[: len(strictly)] = strictly
        np.testing.assert_array_equal(k_idx[q], expected)


def test_index_groups_every_finite_point_once_by_voxel():
    rng = np.random.default_rng(3)
    points = rng.uniform(-5.0, 5.0, (3000, 3))
    points[::97] = np.nan
    points[5] = [np.inf, 0.0, 0.0]
    points[6] = [1e12, 0.0, 0.0]  # beyond the key range
    voxel_size = 0.7
    table_keys, table_voxels, voxel_starts, sorted_points, point_ids = build_voxel_index(
        points, voxel_size
    )
    keep = np.all(np.abs(points) < 1e6, axis=1)  # also False for NaN rows
    assert sorted(point_ids) == list(np.flatnonzero(keep))
    np.testing.assert_array_equal(sorted_points, points[point_ids])

    cells = np.floor(points[keep] / voxel_size).astype(np.int64)
    unique_cells = np.unique(cells, axis=0)
    assert len(voxel_starts) == len(unique_cells) + 1
    for cell in unique_cells:
        v = hash_lookup(table_keys, table_voxels, voxel_key(cell[0], cell[1], cell[2]))
        assert v >= 0
        members = point_ids[voxel_starts[v] : voxel_starts[v + 1]]
        expected = np.flatnonzero(keep)[np.all(cells == cell, axis=1)]
        # Input order within a voxel: the build is a stable counting sort.
        np.testing.assert_array_equal(members, expected)
    assert hash_lookup(table_keys, table_voxels, voxel_key(100, 100, 100)) == -1


def test_degenerate_inputs():
    empty = build_voxel_index(np.empty((0, 3)), 1.0)
    idx, dist = nearest_neighbour(*empty, 1.0, np.zeros((3, 3)), 2.0)
    assert (idx == -1).all() and np.isinf(dist).all()

    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    index = build_voxel_index(points, 1.0)
    queries = np.array([[np.nan, 0.0, 0.0], [0.1, 0.0, 0.0], [1e15, 0.0, 0.0]])
    idx, dist = nearest_neighbour(*index, 1.0, queries, 2.0)
    np.testing.assert_array_equal(idx, [-1, 0, -1])


def test_scan_sized_build_and_queries_are_fast():
    """A smoke check with a generous bound; ~2 ms build and ~3 ms queries when idle."""
    rng = np.random.default_rng(0)
    points = lidar_like_cloud(rng, 65536)
    queries = points[rng.integers(0, len(points), 10000)] + rng.normal(0.0, 0.05, (10000, 3))
    index = build_voxel_index(points, 1.0)
    nearest_neighbour(*index, 1.0, queries, 1.0)  # compile outside the timing
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        index = build_voxel_index(points, 1.0)
        nearest_neighbour(*index, 1.0, queries, 1.0)
        best = min(best, time.perf_counter() - start)
    assert best < 0.1
