"""The offline gtsam IMU graph recovers velocity and bias; its result is cached."""

from __future__ import annotations

import numpy as np
import pytest

from lo_core.catalogue import open_sequence
from lo_core.imu_graph import estimate_gravity, imu_states_for, solve_imu_graph, zero_order_hold_segments
from lo_core.types import ImuMeasurements


@pytest.mark.parametrize("name", ["synthetic_short/campus_aggressive_os0_128", "synthetic_short/urban_road_car_os2_128"])
def test_graph_recovers_velocity_and_gyro_bias(name):
    seq = open_sequence(name)
    gt, imu = seq.ground_truth(), seq.imu()
    states = solve_imu_graph(gt, imu, seq.imu_noise)
    seconds = (gt.stamps_ns - gt.stamps_ns[0]) / 1e9
    true_velocity = np.array([seq.motion_state(t)[1] for t in seconds])
    assert np.abs(states.velocities - true_velocity).max() < 0.02
    gyro_bias, _ = seq.true_biases()
    k = np.searchsorted(imu.stamps_ns, gt.stamps_ns)
    err = np.abs(states.gyro_bias - gyro_bias[k]).max()
    assert err < 0.15 * np.abs(gyro_bias).max()  # the bias is found, not just bounded


def test_gravity_is_found_even_when_the_platform_starts_moving():
    seq = open_sequence("synthetic_short/urban_road_car_os2_128")
    g = estimate_gravity(seq.ground_truth(), seq.imu())
    angle = np.arccos(-g[2] / np.linalg.norm(g))
    assert angle < 3e-3  # rad


def test_zero_order_hold_covers_the_interval_exactly():
    imu = ImuMeasurements(np.array([0, 10, 20, 30], dtype=np.int64), np.zeros((4, 3)), np.zeros((4, 3)))
    segments = zero_order_hold_segments(imu, 5, 25)
    assert [k for k, _ in segments] == [0, 1, 2]
    assert sum(dt for _, dt in segments) == pytest.approx(20e-9)
    assert segments[0][1] == pytest.approx(5e-9) and segments[-1][1] == pytest.approx(5e-9)


def test_states_are_cached_by_sequence_content(tmp_path):
    seq = open_sequence("synthetic_short/forest_trail_atv_vlp16")
    first = imu_states_for(seq, tmp_path)
    files = list(tmp_path.glob("imu_graph-*.npz"))
    assert len(files) == 1
    mtime = files[0].stat().st_mtime_ns
    second = imu_states_for(open_sequence("synthetic_short/forest_trail_atv_vlp16"), tmp_path)
    assert files[0].stat().st_mtime_ns == mtime  # read, not recomputed
    np.testing.assert_array_equal(first.velocities, second.velocities)
    np.testing.assert_array_equal(first.gyro_bias, second.gyro_bias)
    imu_states_for(open_sequence("synthetic_short/campus_handheld_os1_64"), tmp_path)
    assert len(list(tmp_path.glob("imu_graph-*.npz"))) == 2
