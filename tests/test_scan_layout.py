"""Raw point arrays to a Scan: point-time units, ring and column recovery, assembly.

Simulated scans carry the true row, column and firing time of every point,
so recovered fields are checked against the truth; each numba kernel is
checked against a slow obvious numpy version.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import rendered

from lo_core.sources.scan_layout import (
    ELEVATION_BINS,
    ScanLayoutError,
    assemble_scan,
    azimuth_times,
    beam_lookup,
    beam_origin_step,
    elevation_histogram,
    elevation_sines,
    point_times_seconds,
    recover_rings,
    ring_elevation_sums,
    rings_from_lookup,
    row_major_order,
    valid_returns,
)
from lo_core.types import LidarParams

OS1_64 = "synthetic_short/campus_handheld_os1_64"
XT32 = "synthetic_short/indoor_handheld_xt32"
VLP16 = "synthetic_short/forest_trail_atv_vlp16"
SEQUENCES = [OS1_64, XT32, VLP16]
STAMP_NS = 1_600_000_000_123_456_789


def moving_scan(name):
    """The second scan: the sensor is moving (every column fires from its own pose)."""
    seq = rendered(name, 2)
    return seq, list(seq.scans())[1]


def shuffled(scan, seed=0):
    return np.random.default_rng(seed).permutation(len(scan))


# ------------------------------------------------------------------ rings


@pytest.mark.parametrize("name", SEQUENCES)
def test_rings_recovered_from_elevation_match_the_true_rows(name):
    # Points are in the LiDAR frame at their own firing instant, so the sensor's
    # motion does not touch their elevation: a moving scan is as easy as a still one.
    seq, scan = moving_scan(name)
    order = shuffled(scan)
    ring = recover_rings(scan.points[order], seq.lidar.rows)
    assert ring.dtype == np.int32
    exact = np.mean(ring == scan.row[order])
    print(f"{name}: ring exact {exact:.5f} of {len(scan)} points")
    assert exact >= 0.995


# Hesai Pandar64: 0.167 deg apart around the horizon, up to 6 deg apart at the bottom.
PANDAR64_DEG = np.concatenate([
    [14.882, 11.032, 8.059, 5.057, 3.04, 2.028],
    np.linspace(1.86, -6.061, 48),
    [-7.063, -8.059, -9.047, -10.041, -11.033, -12.018, -13.006, -14.0, -19.0, -25.0],
])


def beam_cloud(elevations_deg, columns, rng, *, min_range=2.0, max_range=60.0, beam_radius=0.0, sparse_rows=(),
               keep_in_sparse=3):
    """A sweep from a beam table: returns at random ranges, 10% dropped.

    ``beam_radius`` puts each beam's origin that far off the axis along its
    azimuth (Ouster's is 15.8 mm), which smears near points' elevations.
    Rows in ``sparse_rows`` keep only about ``keep_in_sparse`` points (sky).
    """
    rows = len(elevations_deg)
    e = np.deg2rad(np.repeat(elevations_deg, columns))
    az = np.tile(-2 * np.pi * np.arange(columns) / columns, rows)
    r = rng.uniform(min_range, max_range, e.size)
    direction = np.stack([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e)], axis=1)
    points = direction * r[:, None] + beam_radius * np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1)
    row = np.repeat(np.arange(rows, dtype=np.int32), columns)
    keep = rng.uniform(size=e.size) > 0.1
    sparse = np.isin(row, sparse_rows)
    keep &= ~sparse | (rng.uniform(size=e.size) < keep_in_sparse / columns)
    keep[np.flatnonzero(sparse)[:: columns]] = True  # at least one point in each sparse row
    return points[keep], row[keep]


TABLES = pytest.mark.parametrize(
    "table, columns",
    [(PANDAR64_DEG, 1800), (np.linspace(16.6, -16.6, 64), 1024), (np.linspace(22.5, -22.5, 128), 1024)],
    ids=["pandar64", "os1_64", "os1_128"],
)


@TABLES
@pytest.mark.parametrize("sensor_frame", [False, True], ids=["lidar-frame", "os_sensor-frame"])
def test_rings_from_non_uniform_tables_sparse_beams_and_offset_beam_origins(table, columns, sensor_frame):
    # Beam origins 15.8 mm off the axis (Ouster), and in Ouster's os_sensor frame also
    # 36 mm above the frame origin: near points' elevations smear across several beams
    # unless the origin is fitted. Indoor ranges, down to 0.5 m.
    rng = np.random.default_rng(7)
    sparse = (0, 1, 2, 3, len(table) - 1)  # the top beams see sky; the bottom one is half blocked
    points, row = beam_cloud(table, columns, rng, min_range=0.5, max_range=12.0, beam_radius=0.0158,
                             sparse_rows=sparse)
    if sensor_frame:
        points[:, 2] += 0.036
    assert np.bincount(row)[list(sparse)].max() < 12
    exact = np.mean(recover_rings(points, len(table)) == row)
    print(f"{len(table)} beams, sparse beams, offset beam origins ({'os_sensor' if sensor_frame else 'lidar'} frame): "
          f"ring exact {exact:.5f}")
    assert exact >= 0.995


@TABLES
def test_an_empty_beam_is_skipped_not_made_up(table, columns):
    # With no point at all, nothing tells where a beam was: the beams present are
    # numbered from the top, but no beam is split or merged to make up the count.
    rng = np.random.default_rng(8)
    points, row = beam_cloud(table, columns, rng, beam_radius=0.0158)
    present = row != 10
    ring = recover_rings(points[present], len(table))
    np.testing.assert_array_equal(ring, row[present] - (row[present] > 10))


def test_rings_of_a_single_beam_and_no_points():
    assert recover_rings(np.zeros((0, 3)), 16).shape == (0,)
    flat = np.c_[np.cos(np.arange(100.0)), np.sin(np.arange(100.0)), np.zeros(100)] * 10
    assert np.all(recover_rings(flat, 16) == 0)


# ------------------------------------------------------------------ azimuth


@pytest.mark.parametrize("name", SEQUENCES)
def test_azimuth_times_and_columns_match_the_simulator(name):
    seq, scan = moving_scan(name)
    lidar = seq.lidar
    t, col = azimuth_times(scan.points, lidar.sweep_seconds, lidar.columns)
    assert col.dtype == np.int32 and t.dtype == np.float64
    column_period = lidar.sweep_seconds / lidar.columns
    exact, off_by_one = np.mean(col == scan.col), np.mean(np.abs(col - scan.col) == 1)
    error = np.abs(t - scan.t).max()
    print(f"{name}: cols exact {exact:.5f}, off by one {off_by_one:.5f}; "
          f"time error at most {error / column_period:.3f} column periods")
    assert exact >= 0.999
    # firing times differ from the column's only by the row's delay inside the column (Hesai, VLP-16)
    assert error < column_period
    assert np.all((t >= 0) & (t < lidar.sweep_seconds))


def test_azimuth_columns_wrap_at_the_sweep_start():
    columns = 1000
    angle = -2 * np.pi * np.array([0.0, 0.4, 0.6, 999.4, 999.6, 500.0]) / columns
    points = np.c_[np.cos(angle), np.sin(angle), np.zeros(6)]
    t, col = azimuth_times(points, 0.1, columns)
    np.testing.assert_array_equal(col, [0, 0, 1, 999, 0, 500])
    np.testing.assert_allclose(t, col * 1e-4)


# ------------------------------------------------------------------ point times

SWEEP_S = 0.1
TRUE_T = np.random.default_rng(3).uniform(0.0, 0.0999, 3000)
TRUE_T[:2] = 0.0, 0.0999


def _encoded(unit_ns, dtype, absolute):
    """TRUE_T in a driver's encoding: ``unit_ns`` per tick, relative or absolute."""
    if np.dtype(dtype).kind in "ui":
        ticks = np.round(TRUE_T * 1e9 / unit_ns).astype(np.int64)
        if absolute:
            ticks += STAMP_NS // unit_ns
            return ticks.astype(dtype), (STAMP_NS % unit_ns) / 1e9
        return ticks.astype(dtype), 0.0
    value = TRUE_T * 1e9 / unit_ns
    if absolute:
        value = value + STAMP_NS / unit_ns
    return value.astype(dtype), 0.0


ENCODINGS = [
    # (unit, ticks in ns, dtype, absolute)
    ("ns", 1, np.uint32, False), ("ns", 1, np.int64, False), ("ns", 1, np.float64, False), ("ns", 1, np.float32, False),
    ("ns", 1, np.int64, True), ("ns", 1, np.uint64, True), ("ns", 1, np.float64, True),
    ("us", 1_000, np.uint32, False), ("us", 1_000, np.float32, False), ("us", 1_000, np.int64, True),
    ("us", 1_000, np.float64, True),
    ("s", 1_000_000_000, np.float32, False), ("s", 1_000_000_000, np.float64, False),
    ("s", 1_000_000_000, np.float64, True),
]


@pytest.mark.parametrize("unit, unit_ns, dtype, absolute", ENCODINGS)
def test_point_times_in_any_unit_dtype_and_convention_give_the_same_seconds(unit, unit_ns, dtype, absolute):
    raw, rounding = _encoded(unit_ns, dtype, absolute)
    t, description = point_times_seconds(raw, STAMP_NS, SWEEP_S, field="time")
    convention = "absolute" if absolute else "relative to the scan stamp"
    assert description.startswith(f"field 'time': {np.dtype(dtype).name} {unit} {convention}")
    assert t.dtype == np.float64
    # what the encoding can hold: whole ticks, float32's 24 bits, float64's 53 bits at epoch magnitude
    resolution = max(unit_ns / 1e9, 1e-7 if np.dtype(dtype) == np.float32 else 0.0,
                      3e-7 if absolute and np.dtype(dtype).kind == "f" else 0.0)
    np.testing.assert_allclose(t, TRUE_T - rounding, atol=resolution, rtol=0)


def test_point_times_stamped_at_the_end_of_the_sweep_stay_negative():
    t, description = point_times_seconds(TRUE_T - SWEEP_S, STAMP_NS, SWEEP_S)
    assert "s relative" in description
    np.testing.assert_allclose(t, TRUE_T - SWEEP_S)


def test_point_times_of_a_few_points_need_no_minimum_span():
    t, _ = point_times_seconds(np.array([1000, 1000, 1500], dtype=np.uint32), STAMP_NS, SWEEP_S)
    np.testing.assert_allclose(t, [1e-3, 1e-3, 1.5e-3])  # the largest unit that fits: us


@pytest.mark.parametrize(
    "raw, message",
    [
        (np.array([0.01, np.nan, 0.02] * 400), "1200 values are NaN"),
        (TRUE_T * 5e12, "far longer than a 0.1 s sweep"),
        (np.zeros(3000, dtype=np.uint32), "carries no per-point time"),
        (TRUE_T + 5.0, "lie 5.0999 s from the scan stamp"),
        ((TRUE_T + STAMP_NS / 1e9).astype(np.float32), "too coarse"),
        (np.array(["a", "b"]), "is not a number"),
    ],
    ids=["nan", "too-long", "all-zero", "other-clock", "float32-epoch", "text"],
)
def test_bad_point_times_raise_naming_the_field(raw, message):
    with pytest.raises(ScanLayoutError, match=r"^field 'timestamp': .*" + message):
        point_times_seconds(raw, STAMP_NS, SWEEP_S, field="timestamp")


# ------------------------------------------------------------------ assembly


def assert_same_scan(got, want, t_atol=0.0):
    assert got.stamp_ns == want.stamp_ns
    np.testing.assert_array_equal(got.points, want.points)
    np.testing.assert_array_equal(got.row, want.row)
    np.testing.assert_array_equal(got.col, want.col)
    np.testing.assert_array_equal(got.intensity, want.intensity)
    np.testing.assert_allclose(got.t, want.t, atol=t_atol, rtol=0)
    assert got.row.dtype == np.int32 and got.col.dtype == np.int32
    assert got.t.dtype == np.float64 and got.intensity.dtype == np.float32 and got.points.dtype == np.float64


@pytest.mark.parametrize("name", SEQUENCES)
def test_assemble_given_fields_restores_the_scan_exactly(name):
    seq, scan = moving_scan(name)
    o = shuffled(scan)
    got, notes = assemble_scan(scan.stamp_ns, scan.points[o], seq.lidar, t=scan.t[o], ring=scan.row[o],
                               col=scan.col[o], intensity=scan.intensity[o])
    assert notes == {}
    assert_same_scan(got, scan)


@pytest.mark.parametrize("name", SEQUENCES)
def test_assemble_derives_rings_columns_and_times(name):
    seq, scan = moving_scan(name)
    o = shuffled(scan, seed=1)
    got, notes = assemble_scan(scan.stamp_ns, scan.points[o].astype(np.float32).astype(np.float64), seq.lidar,
                               intensity=scan.intensity[o])
    assert notes == {
        "ring": f"recovered from elevation angles ({seq.lidar.rows} beams)",
        "col": "from azimuth",
        "point_time": "from azimuth",
    }
    want = replace(scan, points=scan.points.astype(np.float32).astype(np.float64))
    assert_same_scan(got, want, t_atol=seq.lidar.sweep_seconds / seq.lidar.columns)


def test_assemble_with_columns_but_no_times_uses_the_column_index():
    seq, scan = moving_scan(VLP16)
    got, notes = assemble_scan(scan.stamp_ns, scan.points, seq.lidar, ring=scan.row, col=scan.col)
    assert notes == {"point_time": "from column index", "intensity": "missing: zeros"}
    np.testing.assert_allclose(got.t, scan.col * seq.lidar.sweep_seconds / seq.lidar.columns)
    assert not got.intensity.any()


def test_assemble_drops_missing_returns():
    seq, scan = moving_scan(VLP16)
    holes = np.zeros((50, 3))
    holes[10:20] = np.nan
    holes[20:30, 1] = np.inf
    points = np.concatenate([scan.points, holes])
    extra = lambda a, fill: np.concatenate([a, np.full(50, fill, dtype=a.dtype)])  # noqa: E731
    o = np.random.default_rng(2).permutation(len(points))
    got, _ = assemble_scan(scan.stamp_ns, points[o], seq.lidar, t=extra(scan.t, np.nan)[o], ring=extra(scan.row, 3)[o],
                           col=extra(scan.col, 7)[o], intensity=extra(scan.intensity, 1.0)[o])
    assert_same_scan(got, scan)


@pytest.mark.parametrize("derived_time", [False, True])
def test_assemble_stamped_at_the_end_moves_the_stamp_to_the_start(derived_time):
    seq, scan = moving_scan(OS1_64)
    sweep_ns = int(round(seq.lidar.sweep_seconds * 1e9))
    t = None if derived_time else scan.t - seq.lidar.sweep_seconds  # times since the end stamp
    got, notes = assemble_scan(scan.stamp_ns + sweep_ns, scan.points, seq.lidar, t=t, ring=scan.row,
                               col=scan.col, intensity=scan.intensity, stamp_at="end")
    assert got.stamp_ns == scan.stamp_ns
    np.testing.assert_allclose(got.t, scan.t, atol=1e-12)
    assert got.t.min() >= 0.0
    assert "stamp" in notes and ("point_time" in notes) == derived_time


def test_stamp_at_auto_tells_end_stamped_times_and_start_refuses_them():
    seq, scan = moving_scan(OS1_64)
    sweep_ns = int(round(seq.lidar.sweep_seconds * 1e9))
    fields = dict(ring=scan.row, col=scan.col, intensity=scan.intensity)
    got, notes = assemble_scan(scan.stamp_ns + sweep_ns, scan.points, seq.lidar, t=scan.t - seq.lidar.sweep_seconds,
                               stamp_at="auto", **fields)
    assert got.stamp_ns == scan.stamp_ns and "stamp" in notes
    np.testing.assert_allclose(got.t, scan.t, atol=1e-12)
    got, notes = assemble_scan(scan.stamp_ns, scan.points, seq.lidar, t=scan.t, stamp_at="auto", **fields)
    assert got.stamp_ns == scan.stamp_ns and notes == {}
    with pytest.raises(ScanLayoutError, match=r"^t: point times run from -0\.1 to .* mostly before the stamp"):
        assemble_scan(scan.stamp_ns, scan.points, seq.lidar, t=scan.t - seq.lidar.sweep_seconds, **fields)


def test_ring_labels_counted_from_the_bottom_or_by_laser_id_are_put_in_row_order():
    seq, scan = moving_scan(VLP16)
    from_bottom = seq.lidar.rows - 1 - scan.row
    got, notes = assemble_scan(scan.stamp_ns, scan.points, seq.lidar, t=scan.t, ring=from_bottom,
                               col=scan.col, intensity=scan.intensity)
    assert notes == {"ring": "flipped: ring 0 is the lowest beam in the data"}
    assert_same_scan(got, scan)

    laser_id = seq.source.model.row_delays_s  # VLP-16 fires by laser id, 2.304 us apart
    id_of_row = np.round(np.asarray(laser_id) / 2.304e-6).astype(np.int32)
    got, notes = assemble_scan(scan.stamp_ns, scan.points, seq.lidar, t=scan.t, ring=id_of_row[scan.row],
                               col=scan.col, intensity=scan.intensity)
    assert notes["ring"].startswith("reordered by beam elevation")
    assert_same_scan(got, scan)

    one_beam = scan.row == 3
    got, notes = assemble_scan(scan.stamp_ns, scan.points[one_beam], seq.lidar, t=scan.t[one_beam],
                               ring=scan.row[one_beam], col=scan.col[one_beam], intensity=scan.intensity[one_beam])
    assert notes == {} and np.all(got.row == 3)


def test_assemble_rejects_bad_arrays_naming_them():
    lidar = LidarParams(rows=16, columns=100, min_range=0.1, max_range=100.0, rate_hz=10.0)
    points = np.random.default_rng(0).normal(size=(20, 3))
    with pytest.raises(ScanLayoutError, match=r"^points: must be \(N, 3\)"):
        assemble_scan(STAMP_NS, points[:, :2], lidar)
    with pytest.raises(ScanLayoutError, match=r"^ring: shape \(19,\) for 20 points"):
        assemble_scan(STAMP_NS, points, lidar, ring=np.zeros(19, dtype=np.int32))
    with pytest.raises(ScanLayoutError, match=r"^ring: values 0\.\.16 outside 0\.\.15 \(16 rows\)"):
        assemble_scan(STAMP_NS, points, lidar, ring=np.arange(20) % 17)
    with pytest.raises(ScanLayoutError, match=r"^col: values -1\.\.5 outside 0\.\.99"):
        assemble_scan(STAMP_NS, points, lidar, col=np.arange(20) % 7 - 1)
    with pytest.raises(ScanLayoutError, match=r"^col: dtype float64 values are not whole numbers"):
        assemble_scan(STAMP_NS, points, lidar, col=np.full(20, 0.5))
    with pytest.raises(ScanLayoutError, match=r"^t: 1 of 20 valid points have a non-finite time"):
        assemble_scan(STAMP_NS, points, lidar, t=np.r_[np.zeros(19), np.nan])
    with pytest.raises(ScanLayoutError, match=r"^stamp_at: must be 'start', 'end' or 'auto'"):
        assemble_scan(STAMP_NS, points, lidar, stamp_at="middle")


def test_a_64x1024_cloud_assembles_to_the_same_scan_from_derived_or_given_layout():
    # How long this takes is a benchmark (bench/read.py, "assemble" in docs/benchmarks.md), not a test:
    # a CPU-time bound here failed at 10.3 ms against 10 on a loaded machine.
    seq, scan = moving_scan(OS1_64)
    o = shuffled(scan)
    points, intensity = np.ascontiguousarray(scan.points[o]), scan.intensity[o]
    given = dict(t=scan.t[o], ring=scan.row[o], col=scan.col[o], intensity=intensity)
    derived, _ = assemble_scan(scan.stamp_ns, points, seq.lidar, intensity=intensity)
    from_given, _ = assemble_scan(scan.stamp_ns, points, seq.lidar, **given)
    np.testing.assert_array_equal(from_given.points, scan.points)
    np.testing.assert_array_equal(derived.points, from_given.points)
    np.testing.assert_array_equal(derived.row, from_given.row)


# ------------------------------------------------------------------ kernels vs numpy


def random_points(rng, n):
    points = rng.normal(size=(n, 3)) * [10.0, 10.0, 2.0]
    points[:5] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 3, 0], [0, 0, 0]]  # poles, the horizon, the origin
    return points


def test_elevation_sines_kernel_matches_numpy():
    points = np.delete(random_points(np.random.default_rng(0), 1000), 4, axis=0)  # the origin has no elevation
    for origin_z, origin_radius in [(0.0, 0.0), (0.036, 0.0158)]:
        sine, distance = elevation_sines(points, origin_z, origin_radius)
        horizontal = np.hypot(points[:, 0], points[:, 1]) - origin_radius
        up = points[:, 2] - origin_z
        np.testing.assert_allclose(sine, np.sin(np.arctan2(up, horizontal)), atol=1e-15)
        np.testing.assert_allclose(distance, np.hypot(horizontal, up), rtol=1e-15)


def test_beam_origin_step_kernel_matches_a_numpy_least_squares_fit():
    rng = np.random.default_rng(5)
    beams, n = 12, 4000
    elevation = np.deg2rad(np.linspace(10, -10, beams))
    ring = rng.integers(0, beams, n).astype(np.int32)
    distance = rng.uniform(0.5, 20.0, n)
    sine = np.sin(elevation[ring] + (0.03 * np.cos(elevation[ring]) - 0.01 * np.sin(elevation[ring])) / distance)
    sine += rng.normal(0, 1e-5, n)
    use = rng.uniform(size=n) < 0.8
    dz, dr = beam_origin_step(sine, distance, ring, use, beams, 1)
    # the same model by brute force: one intercept per beam plus the two shared slopes
    s, d, k = sine[use], distance[use], ring[use]
    every_third = np.zeros(n, dtype=bool)
    every_third[::3] = True
    assert beam_origin_step(sine, distance, ring, use, beams, 3) == beam_origin_step(
        sine, distance, ring, use & every_third, beams, 1)
    mean_s = np.array([s[k == b].mean() for b in range(beams)])
    cos_e = np.sqrt(1 - mean_s**2)
    design = np.zeros((len(s), beams + 2))
    design[np.arange(len(s)), k] = 1.0
    design[:, beams] = cos_e[k] ** 2 / d
    design[:, beams + 1] = -cos_e[k] * mean_s[k] / d
    solution = np.linalg.lstsq(design, s, rcond=None)[0]
    np.testing.assert_allclose([dz, dr], solution[beams:], rtol=1e-6)
    assert abs(dz - 0.03) < 2e-3 and abs(dr - 0.01) < 2e-3  # and it finds the offset it was given
    assert beam_origin_step(sine, np.full(n, 5.0), ring, use, beams, 1) == (0.0, 0.0)  # one distance: no fit


def test_elevation_histogram_kernel_matches_numpy():
    rng = np.random.default_rng(1)
    sine = rng.uniform(-0.3, 0.5, 5000)
    use = rng.uniform(size=5000) < 0.7
    lo, hi = sine.min(), sine.max()
    counts = elevation_histogram(sine, use, lo, hi, 977)
    index = ((sine[use] - lo) * ((977 - 1) / (hi - lo))).astype(np.int64)
    np.testing.assert_array_equal(counts, np.bincount(index, minlength=977))


def slow_beam_lookup(counts, rows, min_gap_ratio):
    """Ring of each bin: how many of the rows - 1 widest empty runs, those of at least min_gap_ratio
    times their median width, have their middle at or below the bin's centre, counted down from the top."""
    occupied = np.flatnonzero(counts)
    if len(occupied) < 2:
        return np.zeros(len(counts), dtype=np.int32)
    gaps = np.diff(occupied) - 1
    chosen = np.argsort(-gaps, kind="stable")[: rows - 1]
    if len(chosen):
        chosen = chosen[gaps[chosen] >= min_gap_ratio * np.median(gaps[chosen])]
    middles = (occupied[chosen] + occupied[chosen + 1] + 1) / 2.0
    centres = np.arange(len(counts)) + 0.5
    return (len(chosen) - (middles[None, :] <= centres[:, None]).sum(axis=1)).astype(np.int32)


@pytest.mark.parametrize("seed", range(5))
def test_beam_lookup_kernel_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    counts = np.where(rng.uniform(size=400) < 0.15, rng.integers(1, 50, 400), 0)
    counts[rng.integers(0, 400, 3)] = 0
    for rows in (1, 4, 16, 200):
        for ratio in (0.0, 0.25, 0.8):
            np.testing.assert_array_equal(beam_lookup(counts, rows, ratio), slow_beam_lookup(counts, rows, ratio))
    assert not beam_lookup(np.zeros(10, dtype=np.int64), 4, 0.25).any()


def test_rings_from_lookup_kernel_matches_numpy():
    rng = np.random.default_rng(2)
    sine = rng.uniform(-0.5, 0.5, 3000)
    lut = np.sort(rng.integers(0, 32, ELEVATION_BINS))[::-1].astype(np.int32)
    lo, hi = sine.min(), sine.max()
    index = ((sine - lo) * ((ELEVATION_BINS - 1) / (hi - lo))).astype(np.int64)
    np.testing.assert_array_equal(rings_from_lookup(sine, lo, hi, lut), lut[index])


def test_row_major_order_kernel_matches_lexsort():
    rng = np.random.default_rng(3)
    n = 5000
    row = rng.integers(0, 8, n).astype(np.int32)
    col = rng.integers(0, 40, n).astype(np.int32)  # ~16 points per cell: multiple returns, ties
    t = np.round(rng.uniform(0, 0.1, n), 2)  # equal times inside a cell: the order must stay stable
    np.testing.assert_array_equal(row_major_order(row, col, t, 8, 40), np.lexsort((t, col, row)))


def test_valid_returns_kernel_matches_numpy():
    points = random_points(np.random.default_rng(4), 200)
    points[10:20, 0] = np.nan
    points[20:25, 2] = -np.inf
    points[30:35] = 0.0
    points[40:45, :2] = 0.0  # on the axis, not missing
    np.testing.assert_array_equal(valid_returns(points), np.isfinite(points).all(axis=1) & (points != 0).any(axis=1))


def test_ring_elevation_sums_kernel_matches_numpy():
    rng = np.random.default_rng(6)
    points = random_points(rng, 3000)
    ring = rng.integers(0, 20, 3000).astype(np.int32)
    counts, sums = ring_elevation_sums(points, ring, 24)
    distance = np.linalg.norm(points, axis=1)
    seen = distance > 0  # the origin has no elevation
    np.testing.assert_array_equal(counts, np.bincount(ring[seen], minlength=24))
    np.testing.assert_allclose(sums, np.bincount(ring[seen], weights=points[seen, 2] / distance[seen], minlength=24),
                               rtol=1e-12, atol=1e-12)
