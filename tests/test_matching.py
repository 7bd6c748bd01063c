"""Matching on a real pair (tests/data/small_gicp): the target's two voxel indexes find the same matches."""

from __future__ import annotations

import numpy as np
import pytest

from lo_core.config import PipelineConfig
from lo_core.matching import SearchMemory, gather_correspondences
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
    for kind in fine[6]:  # and learn the same: each source's nearest, and how near any other is
        for a, b in zip(fine[6][kind], wide[6][kind]):
            np.testing.assert_array_equal(a, b)
    if shift_m == 6.0:  # lifted 6 m, most sources now find nothing within the radius: what switches to wide voxels
        assert fine[5]["planar"] < 0.9 * len(source.raw["planar"])


def test_a_registration_started_on_wide_voxels_ends_where_one_started_on_fine_ones(clouds):
    registration, source, target = clouds
    plain = registration.register(np.eye(4), source, target)
    started_wide = registration.register(np.eye(4), source, target, frozenset({"planar", "edge", "point"}))
    np.testing.assert_array_equal(plain.pose, started_wide.pose)
    assert plain.iterations == started_wide.iterations and plain.correspondences == started_wide.correspondences


@pytest.mark.parametrize("shift_m", [0.0, 0.002, 0.05, 0.5, 6.0])
def test_the_last_rounds_memory_finds_the_same_matches(clouds, shift_m):
    """A round's search starts from what the last round's learnt (at another pose): the same matches
    as searching from nothing, whether the pose moved by nothing, millimetres, centimetres, or so far
    that most sources find nothing; a memory of the wrong length, or of another target, is ignored."""
    registration, source, target = clouds
    last = registration.associate(np.eye(4), source, target)
    pose = se3_from_rt(np.eye(3), np.array([shift_m, 0.0, shift_m]))
    plain = registration.associate(pose, source, target)
    remembered = registration.associate(pose, source, target, frozenset(), last[6])
    wrong_length = registration.associate(pose, source, target, frozenset(),
                                          {kind: SearchMemory(*(a[:-1] for a in m[:3]), m.anchors)
                                           for kind, m in last[6].items()})
    # a memory of another target (here: the source's own features as a target) is not read
    other_target = registration.associate(np.eye(4), source, source)[6]
    of_another = registration.associate(pose, source, target, frozenset(), other_target)
    assert set(last[6]) == {"planar", "edge"} and all((m.match >= 0).any() for m in last[6].values())
    for other in (remembered, wrong_length, of_another):
        for a, b in zip(plain[:5], other[:5]):
            assert np.array_equal(a, b)
        assert plain[5] == other[5]
    if shift_m <= 0.002:  # most sources decided without a search: they keep where they were last searched
        kept = np.all(remembered[6]["planar"].at == last[6]["planar"].at, axis=1)
        assert kept.mean() > 0.5


def test_gather_correspondences_is_boolean_masking_in_source_order():
    rng = np.random.default_rng(5)
    n, m = 300, 80
    match = np.where(rng.random(n) < 0.7, rng.integers(0, m, n), -1)
    raw, normals = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    codes = rng.integers(0, 6, n)
    on_target, vectors = rng.normal(size=(m, 3)), rng.normal(size=(m, 3))
    hit = match >= 0
    start = 7  # after another kind's rows
    total = start + int(hit.sum())
    out = [np.full((total, 3), np.nan) for _ in range(4)] + [np.full(total, -9, dtype=np.int64)]
    end = gather_correspondences(match, raw, normals, codes, on_target, vectors, *out, start)
    assert end == total
    expected = (raw[hit], on_target[match[hit]], vectors[match[hit]], normals[hit], codes[hit])
    for got, want in zip(out, expected):
        np.testing.assert_array_equal(got[start:], want)
        assert (got[:start] == -9).all() if got.ndim == 1 else np.isnan(got[:start]).all()
