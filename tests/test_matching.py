"""Matching on a real pair (tests/data/small_gicp): the target's two voxel indexes find the same matches."""

from __future__ import annotations

import numpy as np
import pytest

from lo_core.config import PipelineConfig
from lo_core.pipeline import LidarOdometry
from lo_core.se3 import se3_from_rt
from lo_core.sources.scan_folder import ScanFolderSequence


@pytest.fixture(scope="module")
def clouds(pair_folder):
    sequence = ScanFolderSequence(pair_folder)
    odometry = LidarOdometry(PipelineConfig.from_overrides({"initialization": {"method": "identity"}}, {}), sequence)
    target, source = (odometry.features(scan, scan.points) for scan in sequence.scans())
    return odometry.registration, source, target


@pytest.mark.parametrize("shift_m", [0.0, 0.5, 6.0])
def test_wide_voxels_find_the_same_matches_as_the_fine_ones(clouds, shift_m):
    registration, source, target = clouds
    assert all(target.wide_voxel[k] > target.voxel[k] for k in ("planar", "point"))
    pose = se3_from_rt(np.eye(3), np.array([0.0, 0.0, shift_m]))
    fine = registration.associate(pose, source, target)
    wide = registration.associate(pose, source, target, {"planar", "edge", "point"})
    for a, b in zip(fine[:5], wide[:5]):
        assert np.array_equal(a, b)
    assert fine[5] == wide[5]
    if shift_m == 6.0:  # lifted 6 m, most sources now find nothing within the radius: what switches to wide voxels
        assert fine[5]["planar"] < 0.9 * len(source.raw["planar"])


def test_a_registration_started_on_wide_voxels_ends_where_one_started_on_fine_ones(clouds):
    registration, source, target = clouds
    plain = registration.register(np.eye(4), source, target)
    started_wide = registration.register(np.eye(4), source, target, frozenset({"planar", "edge", "point"}))
    np.testing.assert_array_equal(plain.pose, started_wide.pose)
    assert plain.iterations == started_wide.iterations and plain.correspondences == started_wide.correspondences
