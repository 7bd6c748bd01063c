"""The rendered-scan cache: identical scans, rendered once, shared by processes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lo_core.catalogue import open_sequence
from lo_core.sources.scan_cache import CachedScans

NAME = "synthetic_short/forest_trail_atv_vlp16"


class CountingSequence(type(open_sequence(NAME))):
    renders = 0

    def render(self, k, **kw):
        type(self).renders += 1
        return super().render(k, **kw)


def test_cached_scans_equal_rendered_ones_and_are_rendered_once(tmp_path):
    plain = open_sequence(NAME)
    counting = CountingSequence(plain.spec, plain.dataset)
    first = list(CachedScans(counting, tmp_path).scans(3))
    assert CountingSequence.renders == 3
    again = list(CachedScans(CountingSequence(plain.spec, plain.dataset), tmp_path).scans(4))
    assert CountingSequence.renders == 4  # only the scan not cached yet
    for a, b, c in zip(first, again, plain.scans(3)):
        assert a.stamp_ns == b.stamp_ns == c.stamp_ns
        for field in ("points", "t", "row", "col", "intensity"):
            np.testing.assert_array_equal(getattr(a, field), getattr(c, field))
            np.testing.assert_array_equal(getattr(b, field), getattr(c, field))
    cached = CachedScans(plain, tmp_path)
    assert cached.digest() == plain.digest() and cached.scan_count() == plain.scan_count()


def test_variants_that_differ_only_in_their_imu_share_their_renders(tmp_path):
    ideal = open_sequence("synthetic_ideal_short/forest_trail_atv_vlp16")
    real = open_sequence(NAME)
    assert ideal.digest() != real.digest()  # the IMU differs, so the IMU graph's cache must too
    assert not np.array_equal(ideal.imu().stamps_ns, real.imu().stamps_ns)
    assert CachedScans(ideal, tmp_path).directory == CachedScans(real, tmp_path).directory
    other_seed = CountingSequence(replace(real.spec, seed=real.spec.seed + 1), real.dataset)
    assert CachedScans(other_seed, tmp_path).directory != CachedScans(real, tmp_path).directory
    np.testing.assert_array_equal(ideal.render(0).points, real.render(0).points)


@pytest.mark.parametrize("damage", ["not an npz", "empty", "truncated", "a field missing"])
def test_a_damaged_cache_entry_is_rendered_again_and_replaced(tmp_path, damage):
    plain = open_sequence(NAME)
    cache = CachedScans(plain, tmp_path)
    list(cache.scans(1))
    path = cache.directory / "000000.npz"
    whole = path.read_bytes()
    if damage == "a field missing":
        with np.load(path) as z:
            np.savez(path, **{k: z[k] for k in z.files if k != "intensity"})
    else:
        path.write_bytes({"not an npz": b"not an npz", "empty": b"", "truncated": whole[: len(whole) // 2]}[damage])
    np.testing.assert_array_equal(cache.scan(0).points, next(plain.scans(1)).points)
    assert path.read_bytes() == whole  # written again, whole
    assert not list(cache.directory.glob(".*"))  # no temporary files left behind


@pytest.mark.parametrize("damage", [b"", b"PK\x03\x04 cut short"])
def test_a_damaged_imu_graph_file_is_solved_again(tmp_path, damage):
    from lo_core.imu_graph import imu_states_for

    sequence = open_sequence(NAME)
    first = imu_states_for(sequence, tmp_path)
    (path,) = tmp_path.glob("imu_graph-*.npz")
    path.write_bytes(damage)
    again = imu_states_for(sequence, tmp_path)
    np.testing.assert_array_equal(again.velocities, first.velocities)
    assert path.stat().st_size > 1000
