"""lo_core.structure: how well a scan's planes hold its motion."""

from __future__ import annotations

import numpy as np

from conftest import rendered
from lo_core.structure import plane_information, scan_structure, sequence_structure


def test_plane_information_is_the_mean_of_each_planes_jtj():
    rng = np.random.default_rng(5)
    normals = rng.normal(size=(20, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = rng.uniform(-10, 10, (20, 3))
    slow = np.mean([np.outer(j, j) for j in (np.concatenate([n, np.cross(q, n)]) for n, q in zip(normals, points))],
                   axis=0)
    np.testing.assert_allclose(plane_information(normals, points), slow, atol=1e-12)


def test_ground_alone_does_not_hold_travel_along_it():
    points = np.random.default_rng(1).uniform(-20, 20, (200, 3))
    ground = np.tile([0.0, 0.0, 1.0], (200, 1))
    wall_across = np.tile([1.0, 0.0, 0.0], (200, 1))
    forward = np.array([0.6, 0.0, 0.0])
    on_ground = scan_structure(ground, points, forward)
    assert on_ground["along_track"] == 0.0 and on_ground["up"] == 1.0 and on_ground["min_eig"] == 0.0
    assert scan_structure(wall_across, points, forward)["along_track"] == 1.0
    assert np.isnan(scan_structure(ground, points, np.array([0.001, 0.0, 0.0]))["along_track"])  # standing still


def test_a_sequences_structure_is_measured_on_its_own_scans():
    seq = rendered("synthetic_short/indoor_handheld_xt32", 40)
    s = sequence_structure(seq, samples=3, limit=40)
    assert 0.0 < s["along_track"] < 1.0 and 0.0 <= s["min_eig"] <= s["up"] + 1e-9
    assert 0 < s["planes"] <= s["planar"]
