"""Metrics against evo where the definitions coincide, and against hand-computed cases."""

from __future__ import annotations

import copy
import time

import numpy as np
import pytest
from evo.core import filters, geometry
from evo.core.metrics import APE, RPE, PoseRelation, StatisticsType, Unit
from evo.core.trajectory import PoseTrajectory3D

from lo_core.metrics import (
    Errors,
    Window,
    align_estimate,
    ate,
    evaluate,
    match_by_stamp,
    parse_window,
    percent_change,
    rte,
    umeyama_alignment,
    window_pairs,
)
from lo_core.se3 import rotation_from_euler_zyx, se3_exp, se3_from_rt
from lo_core.types import Trajectory

STEP_NS = 100_000_000  # 10 Hz
EVO_STATISTICS = {"rmse": StatisticsType.rmse, "mean": StatisticsType.mean, "median": StatisticsType.median}


def chain(steps: np.ndarray) -> np.ndarray:
    poses = np.empty((len(steps) + 1, 4, 4))
    poses[0] = np.eye(4)
    for k, step in enumerate(steps):
        poses[k + 1] = poses[k] @ step
    return poses


def drive(count: int, seed: int) -> tuple[Trajectory, Trajectory]:
    """A wandering ground truth and an estimate with drifting, noisy odometry."""
    rng = np.random.default_rng(seed)
    forward = np.column_stack([1.0 + 0.2 * rng.normal(size=count - 1), 0.1 * rng.normal(size=(count - 1, 2))])
    true_twists = np.column_stack([forward, 0.05 * rng.normal(size=(count - 1, 3))])
    noise_twists = np.column_stack([0.02 * rng.normal(size=(count - 1, 3)), 0.005 * rng.normal(size=(count - 1, 3))])
    true_steps = np.array([se3_exp(xi) for xi in true_twists])
    noise = np.array([se3_exp(xi) for xi in noise_twists])
    start = se3_exp(rng.normal(size=6))
    stamps = np.arange(count) * STEP_NS
    ground_truth = Trajectory(stamps, start @ chain(true_steps))
    estimate = Trajectory(stamps, se3_exp(rng.normal(size=6)) @ chain(true_steps @ noise))
    return estimate, ground_truth


def evo_pair(estimate: Trajectory, ground_truth: Trajectory):
    def to_evo(trajectory):
        return PoseTrajectory3D(poses_se3=list(trajectory.poses), timestamps=trajectory.stamps_s)

    return to_evo(estimate), to_evo(ground_truth)


def evo_errors(metric, reference, estimate) -> np.ndarray:
    metric.process_data((reference, estimate))
    return metric.error


def assert_matches_evo(ours: Errors, evo_trans, evo_rot) -> None:
    np.testing.assert_allclose(ours.trans, evo_trans.error, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.rot, evo_rot.error, rtol=0, atol=1e-9)
    for kind, statistic in EVO_STATISTICS.items():
        trans, rot = ours.summary(kind)
        assert trans == pytest.approx(evo_trans.get_statistic(statistic), abs=1e-9)
        assert rot == pytest.approx(evo_rot.get_statistic(statistic), abs=1e-9)


# -------------------------------------------------------------- against evo


@pytest.mark.parametrize("align", ["first", "umeyama", "none"])
def test_ate_matches_evo_ape(align):
    estimate, ground_truth = drive(300, seed=1)
    evo_estimate, evo_reference = evo_pair(estimate, ground_truth)
    if align == "first":
        evo_estimate.align_origin(evo_reference)
    elif align == "umeyama":
        evo_estimate.align(evo_reference, correct_scale=False)

    evo_trans = APE(PoseRelation.translation_part)
    evo_trans.process_data((evo_reference, evo_estimate))
    evo_rot = APE(PoseRelation.rotation_angle_deg)
    evo_rot.process_data((evo_reference, evo_estimate))
    assert_matches_evo(ate(estimate, ground_truth, align), evo_trans, evo_rot)


@pytest.mark.parametrize("frames", [1, 7, 100])
def test_rte_in_scans_matches_evo_rpe_in_frames(frames):
    estimate, ground_truth = drive(300, seed=2)
    evo_estimate, evo_reference = evo_pair(estimate, ground_truth)
    metrics = []
    for relation in (PoseRelation.translation_part, PoseRelation.rotation_angle_deg):
        metric = RPE(relation, delta=frames, delta_unit=Unit.frames, all_pairs=True)
        metric.process_data((evo_reference, evo_estimate))
        metrics.append(metric)
    ours = rte(estimate, ground_truth, Window("scans", frames))
    assert len(ours) == 300 - frames
    assert_matches_evo(ours, *metrics)


@pytest.mark.parametrize("metres", [5.0, 30.0])
def test_rte_in_metres_matches_evo_rpe_in_meters(metres):
    # evo's path pairing coincides with ours ("first j whose path from i reaches d")
    # only in its consecutive mode, which starts each window where the last ended;
    # its all-pairs mode instead takes the j whose path is *nearest* d, within a
    # tolerance, which may fall short of d. evo also measures path on the estimate
    # unless pairs_from_reference is set. So compare on evo's consecutive starts.
    estimate, ground_truth = drive(300, seed=3)
    evo_estimate, evo_reference = evo_pair(estimate, ground_truth)
    evo_pairs = filters.filter_pairs_by_path(evo_reference.poses_se3, metres)
    assert len(evo_pairs) > 5

    start, end = window_pairs(ground_truth, Window("metres", metres))
    end_of = dict(zip(start.tolist(), end.tolist()))
    assert all(end_of[i] == j for i, j in evo_pairs)

    ours = rte(estimate, ground_truth, Window("metres", metres))
    chosen = np.searchsorted(start, [i for i, _ in evo_pairs])
    ours_on_evo_starts = Errors(ours.trans[chosen], ours.rot[chosen])
    metrics = []
    for relation in (PoseRelation.translation_part, PoseRelation.rotation_angle_deg):
        metric = RPE(relation, delta=metres, delta_unit=Unit.meters, pairs_from_reference=True)
        metric.process_data((evo_reference, evo_estimate))
        metrics.append(metric)
    assert_matches_evo(ours_on_evo_starts, *metrics)


# ------------------------------------------------------------ hand-computed


def straight_line(count: int, step_m: float) -> Trajectory:
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, 0, 3] = step_m * np.arange(count)
    return Trajectory(np.arange(count) * STEP_NS, poses)


def test_constant_scale_drift_gives_known_rte():
    ground_truth = straight_line(301, 1.0)
    estimate = straight_line(301, 1.01)
    # 10 s at 10 Hz is exactly 100 steps; float seconds would miss that
    # boundary on some starts and take 101.
    start, end = window_pairs(ground_truth, "10s")
    np.testing.assert_array_equal(end - start, 100)
    errors = rte(estimate, ground_truth, "10s")
    assert len(errors) == 201
    np.testing.assert_allclose(errors.trans, 1.0, atol=1e-9)
    np.testing.assert_allclose(errors.rot, 0.0, atol=1e-12)

    metres = rte(estimate, ground_truth, "30m")
    assert len(metres) == 301 - 30
    np.testing.assert_allclose(metres.trans, 0.3, atol=1e-9)

    per_step = rte(estimate, ground_truth, "1")
    np.testing.assert_allclose(per_step.trans, 0.01, atol=1e-12)


def test_constant_yaw_drift_gives_known_rotation_error():
    count, yaw_step_deg = 201, 0.1
    stamps = np.arange(count) * STEP_NS
    ground_truth = Trajectory(stamps, np.tile(np.eye(4), (count, 1, 1)))
    yaws = np.radians(yaw_step_deg) * np.arange(count)
    estimate = Trajectory(
        stamps,
        np.array([se3_from_rt(rotation_from_euler_zyx(yaw, 0.0, 0.0), np.zeros(3)) for yaw in yaws]),
    )
    errors = rte(estimate, ground_truth, "10s")
    np.testing.assert_allclose(errors.rot, 10.0, atol=1e-9)
    np.testing.assert_allclose(errors.trans, 0.0, atol=1e-12)

    absolute = ate(estimate, ground_truth)
    expected = yaw_step_deg * np.arange(count)
    np.testing.assert_allclose(absolute.rot, expected, atol=1e-9)
    assert absolute.summary("rmse")[1] == pytest.approx(np.sqrt(np.mean(expected**2)), abs=1e-9)
    assert absolute.summary("median")[1] == pytest.approx(10.0, abs=1e-9)


def test_first_pose_alignment_removes_a_rigid_offset():
    estimate, ground_truth = drive(50, seed=4)
    offset = se3_exp(np.array([3.0, -2.0, 1.0, 0.3, -0.2, 1.0]))
    moved = Trajectory(estimate.stamps_ns, offset @ estimate.poses)
    np.testing.assert_allclose(ate(moved, ground_truth).trans, ate(estimate, ground_truth).trans, atol=1e-9)
    assert ate(moved, ground_truth, "none").summary()[0] > 1.0


def test_umeyama_recovers_a_known_rigid_transform():
    _, ground_truth = drive(50, seed=5)
    world_offset = se3_exp(np.array([10.0, -4.0, 2.0, 0.5, 0.1, -2.0]))
    estimate = Trajectory(ground_truth.stamps_ns, np.linalg.inv(world_offset) @ ground_truth.poses)
    np.testing.assert_allclose(align_estimate(estimate, ground_truth, "umeyama"), world_offset, atol=1e-9)
    trans, rot = ate(estimate, ground_truth, "umeyama").summary()
    assert trans < 1e-9 and rot < 1e-6


def test_umeyama_never_returns_a_reflection():
    # Mirrored positions are fitted best by a reflection; a proper rotation must come out,
    # the same one evo's Umeyama gives.
    rng = np.random.default_rng(8)
    source = rng.normal(size=(40, 3)) * [10.0, 5.0, 1.0]
    target = source * [1.0, 1.0, -1.0]
    ours = umeyama_alignment(source, target)
    assert np.linalg.det(ours[:3, :3]) == pytest.approx(1.0)
    rotation, translation, _ = geometry.umeyama_alignment(source.T, target.T, False)
    np.testing.assert_allclose(ours[:3, :3], rotation, atol=1e-9)
    np.testing.assert_allclose(ours[:3, 3], translation, atol=1e-9)


# ------------------------------------------------------------------ matching


def test_matching_drops_pairs_beyond_tolerance():
    stamps = np.arange(20) * 1_000_000_000
    ground_truth = Trajectory(stamps, np.tile(np.eye(4), (20, 1, 1)))
    offsets = np.where(np.arange(20) < 10, 10_000_000, 200_000_000)  # 0.01 s, then 0.2 s late
    estimate = Trajectory(stamps + offsets, np.tile(np.eye(4), (20, 1, 1)))
    matches = match_by_stamp(estimate, ground_truth, tolerance_s=0.05)
    np.testing.assert_array_equal(matches.estimate_index, np.arange(10))
    np.testing.assert_array_equal(matches.ground_truth_index, np.arange(10))
    assert (matches.unmatched_estimate, matches.unmatched_ground_truth) == (10, 10)
    assert len(match_by_stamp(estimate, ground_truth, tolerance_s=0.2)) == 20


def test_matching_picks_nearest_and_uses_each_pose_once():
    ground_truth = Trajectory(np.arange(10) * STEP_NS, np.tile(np.eye(4), (10, 1, 1)))
    # A 100 Hz estimate offset by 3 ms: the closest to each 10 Hz stamp is 3 ms early.
    estimate_stamps = np.arange(-3_000_000, 10 * STEP_NS, 10_000_000)
    estimate = Trajectory(estimate_stamps, np.tile(np.eye(4), (len(estimate_stamps), 1, 1)))
    matches = match_by_stamp(estimate, ground_truth)
    np.testing.assert_array_equal(matches.ground_truth_index, np.arange(10))
    matched_stamps = estimate_stamps[matches.estimate_index]
    np.testing.assert_array_equal(matched_stamps, np.arange(10) * STEP_NS - 3_000_000)
    assert matches.unmatched_estimate == len(estimate_stamps) - 10
    assert matches.unmatched_ground_truth == 0


def test_matching_tolerance_is_inclusive():
    ground_truth = Trajectory([0, 1_000_000_000], np.tile(np.eye(4), (2, 1, 1)))
    estimate = Trajectory([50_000_000, 1_050_000_001], np.tile(np.eye(4), (2, 1, 1)))
    matches = match_by_stamp(estimate, ground_truth, tolerance_s=0.05)
    np.testing.assert_array_equal(matches.estimate_index, [0])


def test_evaluate_reports_matching_and_windows():
    ground_truth = straight_line(301, 1.0)
    estimate = straight_line(301, 1.01)
    late = Trajectory(estimate.stamps_ns + 1_000_000, estimate.poses)
    shortened = late.slice(0, 290)
    result = evaluate(shortened, ground_truth, window="10s")
    assert result["matched_poses"] == 290
    assert result["unmatched_estimate"] == 0
    assert result["unmatched_ground_truth"] == 11
    assert result["window"] == "10s"
    assert result["summary"] == "rmse"
    assert result["rte_trans_m"] == pytest.approx(1.0, abs=1e-9)
    assert result["rte_rot_deg"] == pytest.approx(0.0, abs=1e-9)
    expected_ate = 0.01 * np.arange(290)
    assert result["ate_trans_m"] == pytest.approx(np.sqrt(np.mean(expected_ate**2)), abs=1e-9)


def test_evaluate_without_matches_raises():
    ground_truth = straight_line(10, 1.0)
    estimate = Trajectory(ground_truth.stamps_ns + 10 * STEP_NS, ground_truth.poses)
    with pytest.raises(ValueError, match="within"):
        evaluate(estimate, ground_truth)


def test_rte_requires_matched_trajectories():
    with pytest.raises(ValueError, match="matched"):
        rte(straight_line(10, 1.0), straight_line(11, 1.0), "1")


def test_window_longer_than_trajectory_gives_nan_summary():
    result = evaluate(straight_line(20, 1.0), straight_line(20, 1.0), window="10s")
    assert np.isnan(result["rte_trans_m"]) and result["rte_windows"] == 0


def test_evaluate_30k_poses_is_fast():
    estimate, ground_truth = drive(30_000, seed=6)
    evaluate(estimate.slice(0, 100), ground_truth.slice(0, 100))  # compile outside the timing
    for window in ("10s", "30m", "100"):
        started = time.perf_counter()
        evaluate(estimate, ground_truth, window=window, align="umeyama")
        assert time.perf_counter() - started < 1.0


# ----------------------------------------------------------- small helpers


@pytest.mark.parametrize(
    ("text", "kind", "value", "label"),
    [("10s", "seconds", 10.0, "10s"), ("2.5s", "seconds", 2.5, "2.5s"), ("30m", "metres", 30.0, "30m"),
     ("100", "scans", 100, "100"), ("1", "scans", 1, "1")],
)
def test_parse_window(text, kind, value, label):
    window = parse_window(text)
    assert (window.kind, window.value, window.label) == (kind, value, label)


@pytest.mark.parametrize("text", ["", "abc", "10x", "-5s", "0s", "0", "1.5", "m"])
def test_parse_window_rejects(text):
    with pytest.raises(ValueError):
        parse_window(text)


def test_summaries():
    errors = Errors(np.array([3.0, 4.0, 10.0]), np.array([1.0, 2.0, 2.0]))
    assert errors.summary() == pytest.approx((np.sqrt(125 / 3), np.sqrt(3.0)))
    assert errors.summary("mean") == pytest.approx((17 / 3, 5 / 3))
    assert errors.summary("median") == pytest.approx((4.0, 2.0))
    with pytest.raises(ValueError):
        errors.summary("max")


def test_percent_change():
    assert percent_change(110.0, 100.0) == pytest.approx(10.0)
    assert percent_change(75.0, 100.0) == pytest.approx(-25.0)
    with pytest.raises(ValueError):
        percent_change(1.0, 0.0)


def test_inputs_are_not_modified():
    estimate, ground_truth = drive(30, seed=7)
    before = copy.deepcopy((estimate.poses, ground_truth.poses))
    evaluate(estimate, ground_truth, window="1", align="umeyama")
    np.testing.assert_array_equal(estimate.poses, before[0])
    np.testing.assert_array_equal(ground_truth.poses, before[1])
