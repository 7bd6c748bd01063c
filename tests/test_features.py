"""Feature extraction: every kernel against a slow numpy version, then on simulated scans."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from numba import njit
from scipy.spatial import cKDTree

from lo_core import features as F
from lo_core.features import column_grid, eigen, fits, preprocess, scan_lines, selection
from lo_core.features import curvature as curvature_kernels
from lo_core.catalogue import open_sequence
from lo_core.simulator.terrain import terrain_derivatives
from lo_core.simulator.world import KIND_BOX, KIND_CYLINDER, KIND_TERRAIN
from lo_core.types import Scan

N = 4  # reference neighbour points each side


# --------------------------------------------------------------------------- inputs


def toy_scan(rng: np.random.Generator, rows: int = 6, columns: int = 120, dropout: float = 0.05):
    """A small row-major scan: a wavy wall, an object in front of it, a grazing stretch, out-of-range returns."""
    az = np.linspace(0.0, 2.0 * np.pi, columns, endpoint=False)
    el = np.linspace(0.2, -0.2, rows)
    ranges = 6.0 + 0.3 * np.sin(3.0 * az)[None, :] + rng.normal(0.0, 0.02, (rows, columns))
    ranges[:, 30:45] -= 2.5  # an object in front: two occlusion jumps per line
    ranges[:, 80:83] += np.linspace(0.0, 0.6, 3)  # a grazing stretch
    ranges[rng.uniform(size=ranges.shape) < 0.01] = 80.0  # out-of-range returns
    r = ranges.ravel()
    e = np.repeat(el, columns)
    a = np.tile(az, rows)
    pts = np.column_stack([r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e)])
    row = np.repeat(np.arange(rows, dtype=np.int32), columns)
    col = np.tile(np.arange(columns, dtype=np.int32), rows)
    keep = rng.uniform(size=r.size) >= dropout
    return pts[keep], row[keep], col[keep]


def segments(row, col, max_col_gap=2):
    return scan_lines.segment_of_each_point(*scan_lines.line_segments(row, col, max_col_gap))


@lru_cache(maxsize=None)
def simulated(name: str):
    """(sequence, scan, hits, lidar pose in world) of an undistorted first scan."""
    seq = open_sequence(f"synthetic_short/{name}")
    scan, hits = seq.render(0, static=True, with_hits=True)
    world_T_lidar = seq.ground_truth().poses[0] @ seq.imu_T_lidar
    return seq, scan, hits, world_T_lidar


@lru_cache(maxsize=None)
def features_of(name: str, curvature: str = "loam"):
    seq, scan, _, _ = simulated(name)
    settings = F.FeatureSettings(curvature, min_range=seq.lidar.min_range, max_range=seq.lidar.max_range)
    return F.extract_features(scan, settings, F.default_fit())


# --------------------------------------------------------------------------- slow references


def slow_line_segments(row, col, max_col_gap):
    breaks = np.flatnonzero((np.diff(row) != 0) | (np.diff(col) > max_col_gap)) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [len(row)]])
    return starts, ends


def slow_reject_unreliable(points, seg_lo, seg_hi, n, min_range, max_range, occlusion, parallel, near_side):
    count = len(points)
    idx = np.arange(count)
    r = np.linalg.norm(points, axis=1)
    valid = (idx - seg_lo >= n) & (seg_hi - 1 - idx >= n)

    def spread(marks, offsets):
        """Points at ``i + o`` (same segment) for every marked i and offset o."""
        hit = np.zeros(count, dtype=bool)
        for o in offsets:
            src = idx[marks]
            dst = src + o
            ok = (dst >= seg_lo[src]) & (dst < seg_hi[src])
            hit[dst[ok]] = True
        return hit

    valid &= ~spread((r < min_range) | (r > max_range), range(-n, n + 1))
    same = np.zeros(count, dtype=bool)
    same[:-1] = idx[:-1] + 1 < seg_hi[:-1]
    jump = np.zeros(count)
    jump[:-1] = r[1:] - r[:-1]
    farther_next = same & (jump > occlusion)  # i+1 is the far side
    farther_here = same & (-jump > occlusion)  # i is the far side
    valid &= ~spread(farther_next, range(1, n + 1))
    valid &= ~spread(farther_here, range(-n + 1, 1))
    if near_side:
        valid &= ~spread(farther_next, range(-n + 1, 1))
        valid &= ~spread(farther_here, range(1, n + 1))
    inner = (idx - seg_lo >= 1) & (seg_hi - 1 - idx >= 1)
    prev_diff = np.abs(r - np.roll(r, 1))
    next_diff = np.abs(r - np.roll(r, -1))
    valid &= ~(inner & (prev_diff > parallel * r) & (next_diff > parallel * r))
    return valid


def windows(points, seg_lo, seg_hi, n):
    """Indices of points with a full window and their (M, 2n+1) window indices."""
    idx = np.arange(len(points))
    full = idx[(idx - seg_lo >= n) & (seg_hi - 1 - idx >= n)]
    return full, full[:, None] + np.arange(-n, n + 1)[None, :]


def slow_loam_curvature(points, seg_lo, seg_hi, n):
    out = np.full(len(points), np.nan)
    full, win = windows(points, seg_lo, seg_hi, n)
    diff = points[win].sum(axis=1) - (2 * n + 1) * points[full]
    out[full] = np.sum(diff**2, axis=1)
    return out


def scatter_about_self(points, centre_idx, member_idx):
    d = points[member_idx] - points[centre_idx][:, None, :]
    return np.einsum("mki,mkj->mij", d, d) / (member_idx.shape[1] - 1)


def slow_scanline_eigen(points, seg_lo, seg_hi, n):
    out = np.full(len(points), np.nan)
    full, win = windows(points, seg_lo, seg_hi, n)
    out[full] = np.linalg.eigvalsh(scatter_about_self(points, full, win))[:, 1]
    return out


def slow_nn_eigen(points, row, idx, min_lines):
    out = np.full(len(points), np.nan)
    for i in range(len(points)):
        if np.any(idx[i] >= len(points)) or len(set(row[idx[i]])) < min_lines:
            continue
        d = points[idx[i]] - points[i]
        out[i] = np.linalg.eigvalsh(d.T @ d / (len(idx[i]) - 1))[0]
    return out


def slow_select(scores, valid, starts, ends, sectors, n, max_edge, max_planar, max_point, edge_thr, planar_thr):
    available = valid & np.isfinite(scores)
    edges, planars, points = set(), set(), set()
    for s0, s1 in zip(starts, ends):
        for s in range(sectors):
            a, b = s0 + (s1 - s0) * s // sectors, s0 + (s1 - s0) * (s + 1) // sectors
            members = [i for i in range(a, b) if np.isfinite(scores[i])]
            for pool, ranked, accept, cap in (
                # equal scores: the higher index first among edges (LOAM walks a stable sort backwards)
                (edges, sorted(members, key=lambda i: (-scores[i], -i)), lambda v: v > edge_thr, max_edge),
                (planars, sorted(members, key=lambda i: scores[i]), lambda v: v < planar_thr, max_planar),
            ):
                picked = 0
                for i in ranked:
                    if picked == cap or not accept(scores[i]):
                        break
                    if available[i]:
                        pool.add(i)
                        picked += 1
                        available[max(s0, i - n) : min(s1, i + n + 1)] = False
            union = sorted(i for i in range(a, b) if i in edges or i in planars)
            keep = min(len(union), max_point)
            points.update(union[m * len(union) // keep] for m in range(keep))
    return [np.array(sorted(x), dtype=np.int64) for x in (edges, planars, points)]


def slow_k_nearest(cloud, queries, k, radius):
    """Brute force: per query, the k smallest (squared distance, index) strictly within ``radius``
    among the finite points of ``cloud``, padded with ``len(cloud)``; nothing for a query not finite."""
    out = np.full((len(queries), k), len(cloud), dtype=np.int64)
    finite = np.flatnonzero(np.isfinite(cloud).all(axis=1))
    for q in np.flatnonzero(np.isfinite(queries).all(axis=1)):
        d = cloud[finite] - queries[q]
        d_sq = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        inside = d_sq < radius * radius
        ranked = np.lexsort((finite[inside], d_sq[inside]))[:k]
        out[q, : len(ranked)] = finite[inside][ranked]
    return out


def slow_self_k_nearest(cloud, k, radius):
    """Brute force: per point, the k smallest (squared distance, index) strictly
    within ``radius`` among the finite points, padded with ``len(cloud)``."""
    return slow_k_nearest(cloud, cloud, k, radius)


def ckdtree_neighbours(cloud, k, radius):
    """The neighbour table extract_features used to get from scipy."""
    _, idx = cKDTree(cloud).query(cloud, k=k, distance_upper_bound=radius)
    return np.asarray(idx, dtype=np.int64).reshape(len(cloud), -1)


def reference_extract_features(scan, curvature, min_range, max_range):
    """extract_features at its defaults the straightforward way: the slow
    selection and cKDTree neighbour tables, as before the fast paths."""
    n = N
    edge_thr, planar_thr = F.DEFAULT_THRESHOLDS[curvature]
    points, row, col = np.asarray(scan.points, dtype=np.float64), scan.row, scan.col
    starts, ends = slow_line_segments(row, col, scan_lines.NO_GAP_LIMIT)
    lo, hi = scan_lines.segment_of_each_point(*slow_line_segments(row, col, 2))
    valid = preprocess.reject_unreliable(points, lo, hi, n, min_range, max_range, 0.9, 0.01, curvature == "nn_eigen")
    score = curvature_kernels.curvature_scores(points, row, lo, hi, curvature, n, n)
    edge_idx, planar_idx, point_idx = slow_select(score, valid, starts, ends, 6, n, 10, 50, 50, edge_thr, planar_thr)
    planar = points[planar_idx]
    normals, centroids, plane_ok = fits.fit_plane_normals(
        planar, row[planar_idx], ckdtree_neighbours(planar, min(5, len(planar)), 2.0), 5, 2, 0.1
    )
    edges = points[edge_idx]
    directions, edge_centroids, edge_ok = fits.fit_edge_directions(
        edges, ckdtree_neighbours(edges, min(5, len(edges)), 1.0), 3, 3.0
    )
    return dict(
        valid=valid, score=score, edge_idx=edge_idx, planar_idx=planar_idx, point_idx=point_idx,
        planar_normals=normals, planar_centroids=centroids, planar_fit_ok=plane_ok,
        edge_directions=directions, edge_centroids=edge_centroids, edge_fit_ok=edge_ok,
    )


def slow_plane_fit(cloud, cloud_row, idx, min_points, min_lines, max_mean):
    normals, ok = np.zeros((len(idx), 3)), np.zeros(len(idx), dtype=bool)
    for q, nb in enumerate(idx):
        nb = nb[nb < len(cloud)]
        if len(nb) < min_points or len(set(cloud_row[nb])) < min_lines:
            continue
        x = cloud[nb] - cloud[nb].mean(axis=0)
        normal = np.linalg.svd(x)[2][-1]
        if np.mean(np.abs(x @ normal)) > max_mean:
            continue
        normals[q] = -normal if normal @ cloud[nb].mean(axis=0) > 0 else normal
        ok[q] = True
    return normals, ok


def slow_line_fit(cloud, idx, min_points, min_linearity):
    directions, ok = np.zeros((len(idx), 3)), np.zeros(len(idx), dtype=bool)
    for q, nb in enumerate(idx):
        nb = nb[nb < len(cloud)]
        if len(nb) < min_points:
            continue
        x = cloud[nb] - cloud[nb].mean(axis=0)
        _, sv, vt = np.linalg.svd(x, full_matrices=False)
        sv = np.concatenate([sv, np.zeros(3 - len(sv))])
        if not sv[0] ** 2 > min_linearity * sv[1] ** 2:
            continue
        d = vt[0]
        directions[q] = d if d[np.argmax(np.abs(d))] > 0 else -d
        ok[q] = True
    return directions, ok


# --------------------------------------------------------------------------- kernels vs slow


def test_closed_form_3x3_eigen_matches_lapack():
    rng = np.random.default_rng(0)
    mats = []
    for spread in ([1, 1, 1], [1, 1e-2, 1e-4], [1, 1e-3, 0], [1, 0, 0], [2, 2, 1e-3], [1e-8, 1e-9, 1e-12]):
        x = rng.normal(size=(9, 3)) * np.sqrt(spread) @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        mats.append(x.T @ x / 9)
    mats += [np.eye(3) * 2.5, np.diag([3.0, 1.0, 2.0]), np.zeros((3, 3))]
    for a in mats:
        values, vectors = np.linalg.eigh(a)
        got_values, got_vectors = eigen.symmetric_eigen_3x3(a)
        scale = max(np.abs(values).max(), 1e-300)
        np.testing.assert_allclose(got_values, values, rtol=0, atol=1e-14 * scale)
        np.testing.assert_allclose(got_vectors.T @ got_vectors, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(got_vectors @ np.diag(got_values) @ got_vectors.T, a, atol=1e-14 * scale)
        gaps = np.diff(values)
        for k, gap in ((0, gaps[0]), (2, gaps[1])):  # the plane normal and the line direction
            if gap > 1e-6 * scale:
                assert abs(got_vectors[:, k] @ vectors[:, k]) > 1 - 1e-9


def tough_symmetric_matrices(rng):
    """Scatters of every shape: random, rank-deficient, rounded (exact zeros and repeated values),
    diagonal, flat patches round and long, lines, and the degenerate ones."""
    mats = []
    for trial in range(400):
        x = rng.normal(size=(int(rng.integers(2, 9)), 3)) * rng.lognormal(0.0, 3.0, 3)
        if trial % 3 == 0:
            x[:, trial % 3] = 0.0  # rank-deficient
        if trial % 5 == 0:
            x = np.round(x)  # exact zeros and repeated values
        a = x.T @ x
        a = (a + a.T) / 2
        mats.append(np.diag(np.diag(a)) if trial % 7 == 0 else a)
    for shape in ([1, 1, 1e-4], [1, 0.3, 1e-3], [1, 1e-2, 1e-6], [1, 1e-9, 1e-9], [1, 1e-5, 0.0]):
        rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        x = rng.normal(size=(7, 3)) * np.sqrt(shape) @ rotation.T + rng.normal(0.0, 30.0, 3)
        x = x - x.mean(axis=0)
        mats.append(x.T @ x / 7)
    return mats + [np.zeros((3, 3)), np.eye(3), np.diag([1e-300, 1.0, 1e300])]


def test_jacobi_is_eigh():
    """The Jacobi rotations against LAPACK's eigh (the slow, obvious version)."""
    for a in tough_symmetric_matrices(np.random.default_rng(15)):
        m, vectors = a.copy(), np.empty((3, 3))
        eigen.jacobi_symmetric_3x3(m, vectors)
        scale = max(np.abs(a).max(), 1e-300)
        np.testing.assert_allclose(np.sort(np.diag(m)), np.linalg.eigvalsh(a), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(vectors @ np.diag(np.diag(m)) @ vectors.T, a, rtol=0, atol=1e-12 * scale)


def test_the_closed_form_normal_is_eighs_smallest_eigenvector_where_it_stands_apart():
    """Where the smallest eigenvalue stands apart from the middle one (a plane's scatter), the closed
    form gives eigh's smallest eigenvector, unit; where it does not (a line, the identity, zero) it says
    so, and the plane fit asks the Jacobi rotations."""
    rng = np.random.default_rng(16)
    mats = tough_symmetric_matrices(rng)
    answered = declined = 0
    for a in mats:
        n0, n1, n2, ok = eigen.smallest_eigenvector_3x3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2])
        values, vectors = np.linalg.eigh(a)
        spread = values[2] - values[0]
        if not ok:
            declined += 1
            assert not values[1] - values[0] > 1e-3 * spread, (values, a)
            continue
        answered += 1
        normal = np.array([n0, n1, n2])
        assert abs(np.linalg.norm(normal) - 1.0) < 1e-12
        assert abs(normal @ vectors[:, 0]) > 1 - 1e-9, (values, a)
    assert answered > 300 and declined >= 3
    for degenerate in (np.zeros((3, 3)), np.eye(3), np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])):
        a = degenerate
        assert not eigen.smallest_eigenvector_3x3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2])[3]


@pytest.mark.parametrize("gap", [1, 2, scan_lines.NO_GAP_LIMIT])
def test_line_segments_match_slow(gap):
    _, row, col = toy_scan(np.random.default_rng(1), dropout=0.2)
    for got, want in zip(scan_lines.line_segments(row, col, gap), slow_line_segments(row, col, gap)):
        np.testing.assert_array_equal(got, want)
    if gap == scan_lines.NO_GAP_LIMIT:
        starts, ends = scan_lines.line_segments(row, col, gap)
        assert len(starts) == len(np.unique(row))
        assert all(np.all(row[s:e] == row[s]) for s, e in zip(starts, ends))


@pytest.mark.parametrize("near_side", [False, True])
def test_reject_unreliable_matches_slow(near_side):
    pts, row, col = toy_scan(np.random.default_rng(2))
    lo, hi = segments(row, col)
    args = (pts, lo, hi, N, 1.0, 50.0, 0.9, 0.01, near_side)
    got = preprocess.reject_unreliable(*args)
    np.testing.assert_array_equal(got, slow_reject_unreliable(*args))
    assert 0.3 < got.mean() < 0.95  # every rule fires but most points survive


def test_occlusion_masks_the_far_side_and_keeps_the_corner():
    # one straight line at 10 m, a box at 5 m over columns 20..29
    x = np.arange(50) * 0.05
    depth = np.where((np.arange(50) >= 20) & (np.arange(50) < 30), 5.0, 10.0)
    pts = np.column_stack([x, depth, np.zeros(50)])
    row, col = np.zeros(50, np.int32), np.arange(50, dtype=np.int32)
    lo, hi = segments(row, col)
    loam = preprocess.reject_unreliable(pts, lo, hi, N, 0.0, 100.0, 0.9, 0.01, False)
    nn = preprocess.reject_unreliable(pts, lo, hi, N, 0.0, 100.0, 0.9, 0.01, True)
    assert not loam[16:20].any() and not loam[30:34].any()  # far side of both jumps
    assert loam[20] and loam[29]  # the box's own corners stay edge candidates
    assert not nn[20:24].any() and not nn[26:30].any()
    assert loam[10] and nn[10]


def test_loam_curvature_matches_slow():
    pts, row, col = toy_scan(np.random.default_rng(3))
    lo, hi = segments(row, col)
    np.testing.assert_allclose(curvature_kernels.loam_curvature(pts, lo, hi, N), slow_loam_curvature(pts, lo, hi, N), rtol=1e-9)


def test_scanline_eigen_matches_slow_and_is_zero_on_a_straight_line():
    pts, row, col = toy_scan(np.random.default_rng(4))
    lo, hi = segments(row, col)
    got = curvature_kernels.scanline_eigen_score(pts, lo, hi, N)
    np.testing.assert_allclose(got, slow_scanline_eigen(pts, lo, hi, N), rtol=1e-7, atol=1e-12)
    line = np.column_stack([np.arange(20.0), np.full(20, 3.0), np.zeros(20)])
    lo, hi = np.zeros(20, np.int64), np.full(20, 20, np.int64)
    assert np.nanmax(curvature_kernels.scanline_eigen_score(line, lo, hi, N)) < 1e-12


def test_nn_eigen_matches_slow_and_needs_two_lines():
    pts, row, _ = toy_scan(np.random.default_rng(5))
    _, idx = cKDTree(pts).query(pts, k=2 * N + 1, distance_upper_bound=1.0)
    got = curvature_kernels.nn_eigen_score(pts, row, idx.astype(np.int64), 2)
    np.testing.assert_allclose(got, slow_nn_eigen(pts, row, idx, 2), rtol=1e-7, atol=1e-12)
    assert np.isfinite(got).mean() > 0.5
    one_line = np.zeros_like(row)
    assert np.isnan(curvature_kernels.nn_eigen_score(pts, one_line, idx.astype(np.int64), 2)).all()


@pytest.mark.parametrize("caps", [(10, 50, 50), (2, 3, 4), (0, 5, 1)])
def test_select_features_matches_slow(caps):
    rng = np.random.default_rng(6)
    count = 700
    scores = rng.lognormal(0.0, 2.0, count)
    scores[rng.uniform(size=count) < 0.05] = np.nan
    valid = rng.uniform(size=count) > 0.1
    starts, ends = np.array([0, 250, 251, 700]), np.array([250, 251, 700, 700])  # incl. tiny/empty lines
    args = (scores, valid, starts, ends, 6, N, *caps, 5.0, 0.5)
    for got, want in zip(selection.select_features(*args), slow_select(*args)):
        np.testing.assert_array_equal(got, want)


def test_select_features_breaks_ties_by_index():
    rng = np.random.default_rng(16)
    count = 900
    scores = np.round(rng.lognormal(0.0, 2.0, count))  # many equal scores, zeros among them
    scores[rng.uniform(size=count) < 0.05] = np.nan
    scores[rng.uniform(size=count) < 0.01] = np.inf
    valid = rng.uniform(size=count) > 0.1
    starts, ends = np.array([0, 300, 301, 900]), np.array([300, 301, 900, 900])
    assert len(np.unique(scores[np.isfinite(scores)])) < 0.1 * count
    for caps in ((10, 50, 50), (3, 4, 5)):
        args = (scores, valid, starts, ends, 6, N, *caps, 5.0, 2.0)
        for got, want in zip(selection.select_features(*args), slow_select(*args)):
            np.testing.assert_array_equal(got, want)


def test_select_features_in_order_takes_any_tie_order():
    rng = np.random.default_rng(17)
    count = 500
    scores = np.round(rng.lognormal(0.0, 1.5, count))
    valid = rng.uniform(size=count) > 0.1
    starts, ends = np.array([0, 200]), np.array([200, 500])
    args = (scores, valid, starts, ends, 4, N, 5, 20, 10, 5.0, 2.0)
    want = selection.select_features(*args)
    for _ in range(5):
        shuffled = rng.permutation(count)
        order = shuffled[np.argsort(scores[shuffled], kind="stable")]  # ties in random order
        for got, w in zip(selection.select_features_in_order(order, *args), want):
            np.testing.assert_array_equal(got, w)


@njit
def _numba_argsort(values):
    return np.argsort(values)


def test_diagonal_order_is_numbas_argsort():
    rng = np.random.default_rng(18)
    order = np.empty(3, dtype=np.int64)
    for trial in range(500):
        m = np.diag(rng.integers(0, 3, 3).astype(float))  # ties
        if trial % 5 == 0:
            m[trial % 3, trial % 3] = np.nan
        if trial % 7 == 0:
            m[(trial + 1) % 3, (trial + 1) % 3] = np.nan
        eigen.diagonal_order(m, order)
        np.testing.assert_array_equal(order, _numba_argsort(np.diag(m).copy()))


def neighbour_test_cloud(rng):
    """Clusters, a wall, isolated points, duplicates, exact-radius pairs, non-finite points."""
    cluster = rng.normal(0.0, 0.3, (300, 3))
    wall = np.column_stack([rng.uniform(-3, 3, 200), np.full(200, 4.0), rng.uniform(-1, 4, 200)])
    far = rng.uniform(-40, 40, (30, 3))
    grid = np.round(rng.uniform(-2, 2, (60, 3)) * 4) / 4  # many exact duplicates and distance ties
    pair = np.array([[10.0, 10.0, 0.0], [12.0, 10.0, 0.0], [10.0, 10.0, 2.0]])  # exactly 2 m apart
    bad = np.array([[np.nan, 0.0, 0.0], [np.inf, 1.0, 1.0], [0.0, -np.inf, 0.0]])
    cloud = np.vstack([cluster, wall, far, grid, pair, bad])
    return cloud[rng.permutation(len(cloud))]


@pytest.mark.parametrize("k, radius", [(1, 2.0), (5, 2.0), (5, 0.5), (9, 1.0), (5, 100.0), (700, 3.0)])
def test_self_k_nearest_matches_slow(k, radius):
    cloud = neighbour_test_cloud(np.random.default_rng(19))
    got = column_grid.self_k_nearest(cloud, k, radius)
    np.testing.assert_array_equal(got, slow_self_k_nearest(cloud, k, radius))
    if radius == 2.0:
        pair = np.flatnonzero((cloud == [10.0, 10.0, 0.0]).all(axis=1))[0]
        assert got[pair, 0] == pair and set(got[pair]) <= {pair, len(cloud)}  # 2 m is not within 2 m


def test_self_k_nearest_matches_ckdtree_without_ties():
    rng = np.random.default_rng(20)
    cloud = np.vstack([rng.normal(0.0, 1.0, (500, 3)), rng.uniform(-50, 50, (300, 3))])
    for k, radius in ((5, 2.0), (5, 1.0), (3, 0.2)):
        np.testing.assert_array_equal(column_grid.self_k_nearest(cloud, k, radius), ckdtree_neighbours(cloud, k, radius))
    # a huge footprint for few points coarsens the grid instead of allocating it
    spread = np.vstack([cloud[:20], [[1e6, -1e6, 3.0], [-1e6, 1e6, -3.0]]])
    np.testing.assert_array_equal(column_grid.self_k_nearest(spread, 4, 1.5), ckdtree_neighbours(spread, 4, 1.5))


@pytest.mark.parametrize("k, radius", [(1, 2.0), (5, 2.0), (5, 0.5), (9, 1.0), (5, 100.0)])
def test_k_nearest_in_columns_matches_slow_from_any_query(k, radius):
    """Registration's search: the cloud's own points moved, points outside the cloud's footprint (the
    nearest column then stands in for the query's), exact ties, and queries that are not finite."""
    rng = np.random.default_rng(21)
    cloud = neighbour_test_cloud(rng)
    finite = cloud[np.isfinite(cloud).all(axis=1)]
    queries = np.vstack([finite + rng.normal(0.0, 0.3, finite.shape),
                         rng.uniform(-60, 60, (200, 3)),  # many outside the footprint, some far beyond the radius
                         [[10.0, 12.0, 0.0], [11.0, 10.0, 0.0]],  # exactly 2 m from, and equidistant to, points
                         [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]]])
    grid = column_grid.column_grid(cloud, radius)
    got = column_grid.k_nearest_in_columns(grid, queries, k, radius)
    np.testing.assert_array_equal(got, slow_k_nearest(cloud, queries, k, radius))
    low, high = finite[:, :2].min(axis=0), finite[:, :2].max(axis=0)
    outside = ((queries[:, :2] < low) | (queries[:, :2] > high)).any(axis=1) & np.isfinite(queries).all(axis=1)
    assert outside.sum() > 50
    if radius == 100.0:
        assert (got[outside, 0] < len(cloud)).all()  # found from outside the footprint
    # the cloud's own points as queries: the self search
    np.testing.assert_array_equal(column_grid.k_nearest_in_columns(grid, cloud, k, radius),
                                  column_grid.self_k_nearest(cloud, k, radius))


def slow_self_k_nearest_other_lines(cloud, line, k, radius, queries):
    """Brute force, as slow_self_k_nearest among the finite points on other lines than the query's."""
    n = len(cloud)
    out = np.full((n, k), n, dtype=np.int64)
    finite = np.isfinite(cloud).all(axis=1)
    for q in np.flatnonzero(finite & queries):
        pool = np.flatnonzero(finite & (line != line[q]))
        d = cloud[pool] - cloud[q]
        d_sq = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        inside = d_sq < radius * radius
        ranked = np.lexsort((pool[inside], d_sq[inside]))[:k]
        out[q, : len(ranked)] = pool[inside][ranked]
    return out


@pytest.mark.parametrize("k, radius", [(1, 2.0), (2, 0.5), (3, 100.0)])
def test_self_k_nearest_other_lines_matches_slow(k, radius):
    cloud = neighbour_test_cloud(np.random.default_rng(22))
    line = np.random.default_rng(23).integers(0, 4, len(cloud)).astype(np.int64)
    queries = np.random.default_rng(25).random(len(cloud)) < 0.7
    got = column_grid.self_k_nearest_other_lines(cloud, line, k, radius, queries)
    np.testing.assert_array_equal(got, slow_self_k_nearest_other_lines(cloud, line, k, radius, queries))
    found = got < len(cloud)
    assert found.any() and not (line[np.where(found, got, 0)] == line[:, None])[found].any()
    assert not found[~queries].any()


def test_lacking_other_lines_counts_the_neighbours_off_the_querys_line():
    line = np.array([0, 0, 1, 1, 2])
    nearest = np.array([[0, 1, 2, 5], [1, 0, 5, 5], [2, 3, 0, 4], [3, 2, 5, 5], [4, 5, 5, 5]])
    np.testing.assert_array_equal(column_grid.lacking_other_lines(nearest, line, 1, 5), [False, True, False, True, True])
    np.testing.assert_array_equal(column_grid.lacking_other_lines(nearest, line, 2, 5), [True, True, False, True, True])


def slow_neighbours_across_lines(nearest, other_lines, missing):
    out = np.full_like(nearest, missing)
    for q, (near, other) in enumerate(zip(nearest, other_lines)):
        other = [o for o in other if o != missing]
        keep = [c for c in near if c != missing and c not in other][: nearest.shape[1] - len(other)]
        merged = (keep + other)[: nearest.shape[1]]
        out[q, : len(merged)] = merged
    return out


def test_neighbours_across_lines_gives_way_to_other_lines_only_where_they_are_missing():
    m = 9
    nearest = np.array([[0, 1, 2, 3, 4], [5, 1, 6, 7, m], [2, 3, 4, 1, 0], [8, m, m, m, m]])
    other = np.array([[7, 8], [6, m], [1, 0], [m, m]])
    got = column_grid.neighbours_across_lines(nearest, other, m)
    np.testing.assert_array_equal(got, [[0, 1, 2, 7, 8], [5, 1, 7, 6, m], [2, 3, 4, 1, 0], [8, m, m, m, m]])
    rng = np.random.default_rng(24)

    def table(width):  # distinct neighbours, then the padding, as the searches return them
        rows = [rng.choice(40, width, replace=False) for _ in range(200)]
        return np.array([np.where(np.arange(width) < rng.integers(0, width + 1), r, 40) for r in rows])

    nearest, other = table(6), table(2)
    np.testing.assert_array_equal(column_grid.neighbours_across_lines(nearest, other, 40),
                                  slow_neighbours_across_lines(nearest, other, 40))


def test_planes_of_a_sparse_ground_need_points_from_the_next_ring():
    """Far rings of a flat ground 1.3 m apart, points 0.2 m apart along each: the five nearest of a
    point lie on its own ring, so no plane passes the two-lines test unless one comes from the next."""
    rings = [np.column_stack([np.arange(-3, 3, 0.2), np.full(30, y), np.zeros(30)]) for y in (10.0, 11.3, 12.6)]
    cloud = np.vstack(rings)
    line = np.repeat(np.arange(3), 30).astype(np.int64)
    nearest = column_grid.self_k_nearest(cloud, 5, 2.0)
    lacking = column_grid.lacking_other_lines(nearest, line, 1, len(cloud))
    assert lacking.all()
    other = column_grid.self_k_nearest_other_lines(cloud, line, 1, 2.0, lacking)
    _, _, ok_nearest = fits.fit_plane_normals(cloud, line, nearest, 5, 2, 0.1)
    normals, _, ok = fits.fit_plane_normals(cloud, line, column_grid.neighbours_across_lines(nearest, other, len(cloud)), 5, 2, 0.1)
    assert not ok_nearest.any()
    assert ok.all() and np.allclose(np.abs(normals[:, 2]), 1.0)


def test_refitting_on_the_same_neighbours_moves_the_fits_with_the_points():
    """A refinement dewarps a scan again and refits its features on the tables of the first fit."""
    seq, scan, _, _ = simulated("campus_handheld_os1_64")
    first = features_of("campus_handheld_os1_64")
    assert first.plane_neighbours.shape == (len(first.planar_idx), 5) and first.edge_neighbours.shape[0] == len(first.edge_idx)
    turn = np.array([[np.cos(0.3), -np.sin(0.3), 0.0], [np.sin(0.3), np.cos(0.3), 0.0], [0.0, 0.0, 1.0]])
    moved = scan.points @ turn.T + [0.4, -0.2, 0.1]
    again = F.fit_geometry(moved, scan.row, first, F.default_fit(), same_neighbours=True)
    assert again.plane_neighbours is first.plane_neighbours and again.edge_neighbours is first.edge_neighbours
    np.testing.assert_array_equal(again.planar_fit_ok, first.planar_fit_ok)
    ok = first.planar_fit_ok
    np.testing.assert_allclose(again.planar_centroids[ok], first.planar_centroids[ok] @ turn.T + [0.4, -0.2, 0.1], atol=1e-9)
    # a normal faces the sensor, which moved too: compare up to sign
    dots = np.abs(np.sum(again.planar_normals[ok] * (first.planar_normals[ok] @ turn.T), axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    np.testing.assert_array_equal(again.edge_fit_ok, first.edge_fit_ok)
    # refitted from scratch on the moved points, the same neighbours are found (a rigid motion)
    fresh = F.fit_geometry(moved, scan.row, first, F.default_fit())
    np.testing.assert_array_equal(fresh.plane_neighbours, first.plane_neighbours)


def test_feature_neighbours_falls_back_to_the_tree():
    cloud = neighbour_test_cloud(np.random.default_rng(21))[:200]
    cloud = cloud[np.isfinite(cloud).all(axis=1)]
    for k, radius in ((5, np.inf), (1, np.inf), (3, 0.0)):
        np.testing.assert_array_equal(column_grid.feature_neighbours(cloud, k, radius), ckdtree_neighbours(cloud, k, radius))
    assert column_grid.feature_neighbours(cloud, 5, 2.0).shape == (len(cloud), 5)


def test_fit_plane_normals_matches_slow_and_finds_the_plane():
    rng = np.random.default_rng(7)
    normal = np.array([0.3, -0.2, 0.93])
    normal /= np.linalg.norm(normal)
    basis = np.linalg.svd(normal[None, :])[2][1:]

    def patch(count, offset):
        flat = rng.uniform(-2, 2, (count, 2)) @ basis + rng.normal(0, 0.01, (count, 1)) * normal
        return 5.0 * normal + offset + flat

    plane = patch(200, 0.0)
    single_line = patch(60, np.array([30.0, 0.0, 0.0]))  # flat, but seen by one scan line only
    clutter = rng.uniform(-2, 2, (40, 3)) + np.array([-30.0, 0.0, 0.0])  # not flat
    cloud = np.vstack([plane, single_line, clutter])
    rows = np.concatenate([rng.integers(0, 4, 200), np.zeros(60), rng.integers(0, 4, 40)]).astype(np.int32)
    _, idx = cKDTree(cloud).query(cloud, k=5, distance_upper_bound=2.0)
    idx = idx.astype(np.int64)
    normals, centroids, ok = fits.fit_plane_normals(cloud, rows, idx, 5, 2, 0.1)
    want_normals, want_ok = slow_plane_fit(cloud, rows, idx, 5, 2, 0.1)
    np.testing.assert_array_equal(ok, want_ok)
    np.testing.assert_allclose(normals[ok], want_normals[ok], atol=1e-8)
    assert ok[:200].mean() > 0.9 and not ok[200:260].any() and ok[260:].mean() < 0.2
    facing = normals[:200][ok[:200]] @ normal
    assert np.all(facing < -0.9) and np.median(facing) < -0.995  # faces the origin
    assert np.allclose(np.linalg.norm(normals[ok], axis=1), 1.0)
    assert np.abs(centroids[:200][ok[:200]] @ normal - 5.0).max() < 0.05


def test_fit_edge_directions_matches_slow_and_finds_the_line():
    rng = np.random.default_rng(8)
    direction = np.array([0.1, 0.2, 0.97])
    direction /= np.linalg.norm(direction)
    line = np.array([3.0, 1.0, 0.0]) + rng.uniform(0, 5, (60, 1)) * direction + rng.normal(0, 0.01, (60, 3))
    blob = rng.normal(0, 0.3, (60, 3)) + np.array([-5.0, 0, 0])
    cloud = np.vstack([line, blob])
    _, idx = cKDTree(cloud).query(cloud, k=5, distance_upper_bound=1.0)
    idx = idx.astype(np.int64)
    directions, _, ok = fits.fit_edge_directions(cloud, idx, 3, 3.0)
    want_dirs, want_ok = slow_line_fit(cloud, idx, 3, 3.0)
    np.testing.assert_array_equal(ok, want_ok)
    np.testing.assert_allclose(directions[ok], want_dirs[ok], atol=1e-6)
    assert ok[:60].mean() > 0.9 and ok[60:].mean() < 0.5
    along = directions[:60][ok[:60]] @ direction
    assert np.median(along) > 0.99 and np.mean(along > 0.95) > 0.9


# --------------------------------------------------------------------------- simulated scans


@pytest.mark.parametrize(
    "name, curvature",
    [("campus_handheld_os1_64", c) for c in curvature_kernels.CURVATURES] + [("forest_trail_atv_vlp16", "loam")],
)
def test_extract_features_equals_the_reference_path(name, curvature):
    seq, scan, _, _ = simulated(name)
    got = vars(features_of(name, curvature))
    want = reference_extract_features(scan, curvature, seq.lidar.min_range, seq.lidar.max_range)
    # a real workout; the forest twin's foliage is a volume of leaves (simulator version 5), on which few
    # planes fit (112 of its 1643 planar features in this scan)
    assert len(want["planar_idx"]) > 1000 and want["planar_fit_ok"].sum() > (50 if name.startswith("forest") else 500)
    assert len(want["edge_idx"]) > 100 and want["edge_fit_ok"].sum() > 50
    for key, value in want.items():
        if value.dtype.kind == "f":
            np.testing.assert_allclose(got[key], value, rtol=0, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(got[key], value, err_msg=key)


def test_planar_normals_on_campus_ground_follow_the_terrain():
    seq, scan, hits, world_T_lidar = simulated("campus_handheld_os1_64")
    f = features_of("campus_handheld_os1_64")
    ground = f.planar_fit_ok & (hits["kind"][f.planar_idx] == KIND_TERRAIN)
    assert ground.sum() > 500
    hit_xy = (hits["origins"] + hits["range"][:, None] * hits["directions"])[f.planar_idx[ground], :2]
    w = seq.world
    grads = np.array([terrain_derivatives(w.plane, w.hills, w.rough, x, y)[1:3] for x, y in hit_xy])
    true_normals = np.column_stack([-grads, np.ones(len(grads))])
    true_normals /= np.linalg.norm(true_normals, axis=1, keepdims=True)
    fitted = f.planar_normals[ground] @ world_T_lidar[:3, :3].T
    cos = np.abs(np.sum(fitted * true_normals, axis=1))
    assert np.median(cos) > np.cos(np.deg2rad(3.0))
    assert np.mean(cos > np.cos(np.deg2rad(10.0))) > 0.9


def test_planar_normals_on_indoor_walls_are_horizontal():
    _, _, hits, world_T_lidar = simulated("indoor_handheld_xt32")
    f = features_of("indoor_handheld_xt32")
    walls = f.planar_fit_ok & (hits["kind"][f.planar_idx] == KIND_BOX)
    assert walls.sum() > 1000
    vertical = np.abs((f.planar_normals[walls] @ world_T_lidar[:3, :3].T)[:, 2])
    assert np.mean(vertical < np.sin(np.deg2rad(10.0))) > 0.9


def test_forest_edges_are_mostly_on_trunks():
    _, _, hits, world_T_lidar = simulated("forest_trail_atv_vlp16")
    f = features_of("forest_trail_atv_vlp16")
    kinds = hits["kind"][f.edge_idx]
    trunk_share_of_points = np.mean(hits["kind"] == KIND_CYLINDER)
    assert len(f.edge_idx) > 100
    assert np.mean(kinds == KIND_CYLINDER) > max(0.4, 3 * trunk_share_of_points)
    trunk_lines = f.edge_fit_ok & (kinds == KIND_CYLINDER)
    assert trunk_lines.sum() > 20
    up = np.abs((f.edge_directions[trunk_lines] @ world_T_lidar[:3, :3].T)[:, 2])
    assert np.median(up) > np.cos(np.deg2rad(15.0))


def test_campus_edges_are_on_objects_not_on_the_ground():
    _, _, hits, _ = simulated("campus_handheld_os1_64")
    f = features_of("campus_handheld_os1_64")
    kinds = hits["kind"][f.edge_idx]
    assert len(f.edge_idx) > 200
    assert np.mean(kinds == KIND_TERRAIN) < 0.05 < np.mean(hits["kind"] == KIND_TERRAIN)
    assert np.mean(kinds == KIND_CYLINDER) > 0.15  # poles and trunks


@pytest.mark.parametrize("curvature", curvature_kernels.CURVATURES)
def test_sector_caps_and_suppression_hold_on_a_real_scan(curvature):
    seq, scan, _, _ = simulated("campus_handheld_os1_64")
    caps = dict(max_edge=2, max_planar=4, max_point=3, sectors=6)
    f = F.extract_features(scan, F.FeatureSettings(curvature, **caps), fit=None)
    starts, ends = scan_lines.line_segments(scan.row, scan.col, scan_lines.NO_GAP_LIMIT)
    sector_of = np.empty(len(scan), dtype=np.int64)
    for line, (s0, s1) in enumerate(zip(starts, ends)):
        bounds = ((s1 - s0) * np.arange(7)) // 6  # as select_features cuts them
        sector_of[s0:s1] = line * 6 + np.searchsorted(bounds, np.arange(s1 - s0), side="right") - 1
    for idx, cap in ((f.edge_idx, 2), (f.planar_idx, 4), (f.point_idx, 3)):
        assert np.bincount(sector_of[idx]).max() <= cap
    assert len(f.planar_idx) > len(starts) * 6  # caps bind, sectors are filled
    assert not np.intersect1d(f.edge_idx, f.planar_idx).size
    assert np.isin(f.point_idx, np.union1d(f.edge_idx, f.planar_idx)).all()
    chosen = np.union1d(f.edge_idx, f.planar_idx)
    same_line = scan.row[chosen[1:]] == scan.row[chosen[:-1]]
    assert np.all(np.diff(chosen)[same_line] > N)  # non-maximum suppression
    assert f.valid[chosen].all()


def test_the_three_curvatures_can_be_tuned_to_similar_planar_counts():
    _, scan, _, _ = simulated("campus_handheld_os1_64")
    row, col = scan.row, scan.col
    lo, hi = segments(row, col)
    starts, ends = scan_lines.line_segments(row, col, scan_lines.NO_GAP_LIMIT)
    target = 2000
    counts = {}
    for curvature in curvature_kernels.CURVATURES:
        score = curvature_kernels.curvature_scores(scan.points, row, lo, hi, curvature)
        valid = preprocess.reject_unreliable(scan.points, lo, hi, N, 0.0, np.inf, 0.9, 0.01, curvature == "nn_eigen")
        finite = score[valid & np.isfinite(score)]

        def planar_count(threshold):
            return len(selection.select_features(score, valid, starts, ends, 6, N, 10, 50, 50, np.inf, threshold)[1])

        lo_q, hi_q = 0.0, 1.0  # bisect the threshold, as a quantile of the scores
        for _ in range(30):
            q = 0.5 * (lo_q + hi_q)
            count = planar_count(np.quantile(finite, q))
            lo_q, hi_q = (q, hi_q) if count < target else (lo_q, q)
        counts[curvature] = count
    assert all(abs(c - target) < 0.05 * target for c in counts.values()), counts
    defaults = {c: len(features_of("campus_handheld_os1_64", c).planar_idx) for c in curvature_kernels.CURVATURES}
    assert max(defaults.values()) < 2.0 * min(defaults.values()), defaults


def test_extract_features_handles_edge_cases():
    none = np.zeros(0, np.int32)
    empty = Scan(0, np.zeros((0, 3)), np.zeros(0), none, none, np.zeros(0, np.float32))
    for curvature in curvature_kernels.CURVATURES:
        f = F.extract_features(empty, F.FeatureSettings(curvature))
        assert len(f.edge_idx) == len(f.planar_idx) == len(f.point_idx) == 0
    _, scan, _, _ = simulated("indoor_handheld_xt32")
    with pytest.raises(ValueError, match="unknown curvature"):
        F.FeatureSettings("harris")
    # a larger nn_eigen neighbourhood reaches the next scan line on a 2000-column sensor
    narrow = F.extract_features(scan, F.FeatureSettings("nn_eigen"), fit=None)
    wide = F.extract_features(scan, F.FeatureSettings("nn_eigen", nn_neighbours=8), fit=None)
    assert np.isfinite(wide.score).mean() > np.isfinite(narrow.score).mean()


def test_solve_3x3_lu_matches_numpys_solve_and_det():
    rng = np.random.default_rng(7)
    for _ in range(200):
        a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
        if rng.random() < 0.3:  # ill-conditioned, as the normal equations of a small far patch are
            a = np.outer(a[0], a[0]) * 1e4 + np.diag(rng.uniform(1e-4, 1e-2, 3))
        x, det = fits.solve_3x3_lu(a, b)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-12)
        assert det == pytest.approx(np.linalg.det(a), rel=1e-9)
    x, det = fits.solve_3x3_lu(np.zeros((3, 3)), np.ones(3))
    assert det == 0.0 and np.isnan(x).all()


def slow_algebraic_planes(cloud, rows, idx, min_points, min_lines, max_offset, through_nearest):
    normals, origins, valid = np.zeros((len(idx), 3)), np.zeros((len(idx), 3)), np.zeros(len(idx), bool)
    for q, neighbours in enumerate(idx):
        members = neighbours[neighbours < len(cloud)]
        if len(members) < min_points or len(set(rows[members])) < min_lines:
            continue
        abc = np.linalg.lstsq(cloud[members], np.ones(len(members)), rcond=None)[0]
        n = abc / np.linalg.norm(abc)
        origin = cloud[members[0]] if through_nearest else abc / (abc @ abc)
        if np.mean((cloud[members] - origin) @ n) > max_offset:
            continue
        normals[q], origins[q], valid[q] = n, origin, True
    return normals, origins, valid


@pytest.mark.parametrize("through_nearest", [False, True])
def test_algebraic_plane_fit_matches_least_squares(through_nearest):
    rng = np.random.default_rng(41)
    cloud = rng.uniform(-10, 10, (400, 3))
    cloud[:200, 2] = 0.3 * cloud[:200, 0] + 5.0 + rng.normal(0, 0.02, 200)  # a plane and some clutter
    rows = rng.integers(0, 4, 400)
    _, idx = cKDTree(cloud).query(cloud, k=5, distance_upper_bound=4.0)
    got = fits.fit_planes_algebraic(cloud, rows, idx.astype(np.int64), 4, 2, 0.1, through_nearest)
    want = slow_algebraic_planes(cloud, rows, idx, 4, 2, 0.1, through_nearest)
    np.testing.assert_array_equal(got[2], want[2])
    assert got[2][:200].mean() > 0.5 and 0 < got[2].sum() < 400  # it fits the plane and rejects some
    np.testing.assert_allclose(got[0][got[2]], want[0][want[2]], atol=1e-9)
    np.testing.assert_allclose(got[1][got[2]], want[1][want[2]], atol=1e-9)
