"""The local map's growing arrays against concatenating its scans afresh."""

from __future__ import annotations

import numpy as np

from lo_core.local_map import LocalMap
from lo_core.matching import FeatureCloud

KINDS = ("planar", "edge", "point")


def random_cloud(rng, lines: int) -> FeatureCloud:
    sizes = {kind: int(rng.integers(0, 40)) for kind in KINDS}
    raw_sizes = {kind: int(rng.integers(0, 60)) for kind in KINDS}
    return FeatureCloud(
        points={k: rng.normal(size=(n, 3)) for k, n in sizes.items()},
        vectors={k: rng.normal(size=(n, 3)) for k, n in sizes.items()},
        anchors={k: rng.normal(size=(n, 3)) for k, n in sizes.items()},
        raw={k: rng.normal(size=(n, 3)) for k, n in raw_sizes.items()},
        raw_normals=rng.normal(size=(raw_sizes["planar"], 3)),
        raw_rows={k: rng.integers(0, lines, n) for k, n in raw_sizes.items()},
        voxel={k: 0.5 for k in KINDS}, wide_voxel={k: 1.0 for k in KINDS},
    )


def test_the_map_is_its_last_scans_concatenated_and_old_targets_stay_as_they_were():
    rng = np.random.default_rng(3)
    size = 4
    local_map = LocalMap(size)
    added, handed_out = [], []
    for scan in range(23):
        cloud = random_cloud(rng, lines=int(rng.integers(1, 33)))
        added.append(cloud)
        local_map.add(cloud)
        target = local_map.target()
        handed_out.append((target, {k: v.copy() for k, v in target.points.items()}))
        last = added[-size:]
        assert len(local_map) == len(last)
        for field in ("points", "vectors", "anchors", "raw"):
            for kind in KINDS:
                np.testing.assert_array_equal(getattr(target, field)[kind],
                                              np.concatenate([getattr(c, field)[kind] for c in last]))
        np.testing.assert_array_equal(target.raw_normals, np.concatenate([c.raw_normals for c in last]))
        # each scan's lines are new lines: equal rows exactly where the same scan and the same line
        scan_of = {k: np.concatenate([np.full(len(c.raw_rows[k]), i) for i, c in enumerate(last)]) for k in KINDS}
        line_of = {k: np.concatenate([c.raw_rows[k] for c in last]) for k in KINDS}
        for kind in KINDS:
            rows = target.raw_rows[kind]
            same = rows[:, None] == rows[None, :]
            want = (scan_of[kind][:, None] == scan_of[kind][None, :]) & (line_of[kind][:, None] == line_of[kind][None, :])
            np.testing.assert_array_equal(same, want)
        if scan == 11:
            local_map.clear()
            added.clear()
    for target, points in handed_out:  # later scans never wrote into an earlier target's arrays
        for kind in KINDS:
            np.testing.assert_array_equal(target.points[kind], points[kind])
