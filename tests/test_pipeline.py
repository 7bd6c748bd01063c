"""lo_core's LO pipeline end to end, each block switchable, and its failure handling."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import rendered
from lo_core.catalogue import open_sequence
from lo_core.config import PipelineConfig
from lo_core.metrics import evaluate
from lo_core.odometry import estimate_trajectory
from lo_core.pipeline import LidarOdometry
from lo_core.se3 import rotation_angle, se3_inverse

INDOOR = "synthetic_short/indoor_handheld_xt32"


def step_error(trajectory, seq) -> float:
    """RMSE of the scan-to-scan translation error, metres."""
    return evaluate(trajectory, seq.ground_truth(), window="1")["rte_trans_m"]


def config(**overrides) -> PipelineConfig:
    return PipelineConfig.from_overrides(overrides={k.replace("__", "."): v for k, v in overrides.items()})


def run(seq, limit=None, **overrides):
    return estimate_trajectory(seq, LidarOdometry(config(**overrides), seq), limit=limit)


def test_structured_sequence_end_to_end_drifts_under_one_percent():
    seq = rendered(INDOOR, 110)
    result = run(seq, dewarp__method="imu")
    metrics = evaluate(result.trajectory, seq.ground_truth(), window="10s")
    gt = seq.ground_truth()
    travelled = np.median([gt.path_length()[i + 100] - gt.path_length()[i] for i in range(10)])
    assert metrics["rte_windows"] >= 5
    assert metrics["rte_trans_m"] < 0.01 * travelled
    assert result.failed_scans == 0
    # and the estimate's stamps are the scan stamps, in the IMU (ground-truth body) frame
    np.testing.assert_array_equal(result.trajectory.stamps_ns, gt.stamps_ns[:110])
    np.testing.assert_allclose(result.trajectory.poses[0], gt.poses[0], atol=1e-9)


def test_imu_dewarping_beats_no_dewarping_on_handheld_motion():
    seq = rendered(INDOOR, 110)
    with_imu = step_error(run(seq, limit=40, dewarp__method="imu").trajectory, seq)
    without = step_error(run(seq, limit=40).trajectory, seq)
    assert with_imu < 0.5 * without


@pytest.mark.parametrize(
    "residual, features",
    [("point_to_plane", ["planar"]), ("plane_to_plane", ["planar"]), ("pseudo_point_to_plane", ["planar"]),
     ("pseudo_plane_to_plane", ["planar"]), ("point_to_plane", ["planar", "edge"])],
)
def test_planar_residuals_recover_a_known_relative_pose(residual, features):
    """Two undistorted scans of a campus, matched from identity to tight convergence
    (the default stopping rule, 1e-3 rad, is itself ~0.06 deg)."""
    seq = open_sequence("synthetic_short/campus_handheld_os1_64")
    lo = LidarOdometry(config(registration__planar_residual=residual, registration__epsilon=0.0, features__types=features,
                              registration__max_iterations=60, registration__convergence_rotation=1e-6,
                              registration__convergence_translation=1e-5), seq)
    gt = seq.ground_truth_lidar().poses
    a, b = seq.render(20, static=True), seq.render(22, static=True)
    truth = se3_inverse(gt[20]) @ gt[22]
    result = lo.registration.register(np.eye(4), lo.features(b, b.points), lo.features(a, a.points))
    err = se3_inverse(truth) @ result.pose
    assert np.linalg.norm(truth[:3, 3]) > 0.15  # there was something to recover
    assert np.linalg.norm(err[:3, 3]) < 0.01
    assert np.degrees(rotation_angle(err[:3, :3].copy())) < 0.1


@pytest.mark.parametrize("inner", [1, 4])
@pytest.mark.parametrize("robust, scale", [("cauchy", 0.05), ("huber", 1.0)])
def test_levenberg_marquardt_through_the_matching_loop_reaches_gauss_newtons_pose(robust, scale, inner):
    """LM end to end: from a guess 0.4 m and 3 deg off, the rounds of re-association and
    damped steps must reach the pose Gauss-Newton reaches, not stop where a step was rejected."""
    seq = open_sequence("synthetic_short/campus_handheld_os1_64")
    gt = seq.ground_truth_lidar().poses
    a, b = seq.render(20, static=True), seq.render(22, static=True)
    truth = se3_inverse(gt[20]) @ gt[22]
    from lo_core.se3 import se3_exp

    guess = truth @ se3_exp(np.r_[0.3, -0.25, 0.1, 0.02, -0.03, 0.04])
    poses = {}
    for solver in ("gauss_newton", "levenberg_marquardt"):
        lo = LidarOdometry(config(registration__solver=solver, registration__robust=robust,
                                  registration__robust_scale=scale, registration__max_iterations=60,
                                  registration__inner_iterations=inner), seq)
        result = lo.registration.register(guess, lo.features(b, b.points), lo.features(a, a.points))
        assert result.status == 0, solver  # converged
        poses[solver] = result.pose
    err = se3_inverse(truth) @ poses["levenberg_marquardt"]
    assert np.linalg.norm(err[:3, 3]) < 0.02
    between = se3_inverse(poses["gauss_newton"]) @ poses["levenberg_marquardt"]
    assert np.linalg.norm(between[:3, 3]) < 0.01


def test_constant_velocity_dewarping_from_the_estimate_does_not_feed_back():
    """Dewarping each scan with the previous estimated step made the steps alternate and grow
    (scan-to-scan, the target carries the older error: a mode that never decays); dewarping again
    with the scan's own estimate damps it. Without the refinement the steps were ~10x off."""
    seq = rendered(INDOOR, 110)
    common = dict(features__types=["planar"], registration__planar_residual="plane_to_plane",
                  initialization__method="constant_velocity", initialization__velocity_source="estimate")
    none = step_error(run(seq, 20, **common).trajectory, seq)
    cv = dict(common, dewarp__method="constant_velocity", dewarp__velocity_source="estimate")
    fed_back = step_error(run(seq, 20, **cv, dewarp__refinements=0).trajectory, seq)
    refined = step_error(run(seq, 20, **cv).trajectory, seq)
    assert fed_back > 3 * none  # the failure this guards against, still there without the refinement
    assert refined < 1.2 * none


def test_a_recording_that_starts_at_speed_is_tracked_from_its_first_step():
    """The motorway at 16-20 m/s: from identity the second scan settled near zero motion (the
    ground rings and rails look alike after any shift along the road) and constant velocity
    repeated it (0.8 m travelled of 11 m in 8 scans); the correlative first step finds the motion."""
    from lo_core.presets import load_preset
    from lo_core.simulator.catalogue import HELDOUT_GROUPS, HELDOUT_SPECS
    from lo_core.simulator.source import SimulatedSequence

    motorway = next(s for s in HELDOUT_SPECS if s.name.startswith("highway"))
    spec = replace(motorway, lidar="os1_64", seed=motorway.seed + HELDOUT_GROUPS["heldout_dev"], duration_s=0.65)
    seq = SimulatedSequence(spec, "test")
    config = PipelineConfig.model_validate(load_preset("odometry"))
    assert config.initialization.first_step == "correlative_search"
    trajectory = estimate_trajectory(seq, LidarOdometry(config, seq)).trajectory
    poses, truth = trajectory.poses, seq.ground_truth_lidar().interpolate(trajectory.stamps_ns)
    steps = [np.linalg.norm((se3_inverse(a) @ b)[:3, 3]) for a, b in zip(poses, poses[1:])]
    true_steps = [np.linalg.norm((se3_inverse(a) @ b)[:3, 3]) for a, b in zip(truth, truth[1:])]
    assert min(true_steps) > 1.5
    # the registration from the search's guess still slides back part of the way (0.8 m of 1.6 m
    # here) and the next steps catch up; from identity every step stayed near 0.1 m
    assert steps[0] > 0.4 * true_steps[0]
    assert steps[-1] == pytest.approx(true_steps[-1], rel=0.1)


def test_a_local_map_of_one_scan_is_scan_to_scan_and_a_larger_one_tracks():
    # whether a map helps is a benchmark question (docs/benchmarks.md), not a property of 15 scans
    seq = rendered(INDOOR, 110)
    common = dict(initialization__method="constant_velocity", initialization__velocity_source="estimate")
    s2s = run(seq, 15, **common)
    one = run(seq, 15, **common, registration__target="local_map", registration__local_map_scans=1)
    np.testing.assert_array_equal(one.trajectory.poses, s2s.trajectory.poses)
    five = run(seq, 15, **common, registration__target="local_map", registration__local_map_scans=5)
    assert five.failed_scans == 0
    assert step_error(five.trajectory, seq) < 1.5 * step_error(s2s.trajectory, seq)


def test_local_map_moves_each_scans_features_into_the_map_frame():
    from lo_core.local_map import merged_clouds
    from lo_core.matching import moved_cloud
    from lo_core.se3 import se3_exp

    seq = rendered(INDOOR, 110)
    lo = LidarOdometry(config(registration__fit_at="source_point"), seq)
    a, b = (lo.features(s, s.points) for s in seq._scans[:2])
    T = se3_exp(np.r_[1.0, -2.0, 0.5, 0.1, 0.2, -0.3])
    merged = merged_clouds([moved_cloud(a, np.eye(4)), moved_cloud(b, T)])
    n = len(a.raw["planar"])
    np.testing.assert_allclose(merged.raw["planar"][:n], a.raw["planar"])
    np.testing.assert_allclose(merged.raw["planar"][n:], b.raw["planar"] @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    k = len(a.vectors["planar"])
    np.testing.assert_allclose(merged.vectors["planar"][k:], b.vectors["planar"] @ T[:3, :3].T, atol=1e-12)
    assert merged.raw_rows["planar"][n:].min() > a.raw_rows["planar"].max()  # the second scan's lines are new lines
    grid = merged.raw_columns("planar", 1.0)  # fits around source points search every scan's raw points
    assert sorted(grid[10]) == list(range(len(merged.raw["planar"])))



def test_a_map_of_target_only_clouds_registers_as_the_full_clouds_do():
    """A local map's scans drop their raw points where registration matches to the target's fits
    (not fitted around each source point): the same registration, to the bit."""
    from lo_core.local_map import merged_clouds
    from lo_core.matching import moved_cloud
    from lo_core.se3 import se3_exp

    seq = rendered(INDOOR, 110)
    lo = LidarOdometry(config(), seq)
    assert not lo.registration.fit_at_source_point
    a, b, c = (lo.features(s, s.points) for s in seq._scans[:3])
    T = se3_exp(np.r_[0.02, -0.01, 0.0, 0.0, 0.0, 0.003])
    full = merged_clouds([moved_cloud(a, np.eye(4)), moved_cloud(b, T)])
    lean = merged_clouds([moved_cloud(a, np.eye(4), target_only=True), moved_cloud(b, T, target_only=True)])
    assert len(lean.raw["planar"]) == 0 and len(full.raw["planar"]) > 0
    plain, slim = (lo.registration.register(np.eye(4), c, target) for target in (full, lean))
    np.testing.assert_array_equal(plain.pose, slim.pose)
    assert plain.correspondences == slim.correspondences and plain.correspondences["planar"] > 100

def test_epsilon_zero_gives_the_point_to_plane_trajectory_exactly():
    # (epsilon = 1 equals point-to-point exactly at the residual level: tests/test_registration.py)
    seq = rendered(INDOOR, 110)
    base = run(seq, limit=6, features__types=["planar"]).trajectory.poses
    pseudo0 = run(seq, limit=6, features__types=["planar"], registration__planar_residual="pseudo_point_to_plane",
                  registration__epsilon=0.0).trajectory.poses
    np.testing.assert_array_equal(base, pseudo0)
    pseudo = run(seq, limit=6, features__types=["planar"], registration__planar_residual="pseudo_point_to_plane",
                 registration__epsilon=0.5).trajectory.poses
    assert not np.array_equal(base, pseudo)


def test_scan_fits_are_skipped_only_where_registration_never_reads_them():
    """Fitted around each source point (the reference's way), a scan's own planes and lines are read only
    for plane-to-plane's source normals; skipping them elsewhere changes no pose."""
    from lo_core.features import default_fit
    from lo_core.presets import load_preset

    seq = rendered(INDOOR, 110)
    reference = PipelineConfig.model_validate(load_preset("reference_loam"))
    skipping = LidarOdometry(reference, seq)
    assert skipping._fit is None
    fitting = LidarOdometry(reference, seq)
    fitting._fit = default_fit()  # what it did before: fit them anyway
    np.testing.assert_array_equal(estimate_trajectory(seq, skipping, limit=6).trajectory.poses,
                                  estimate_trajectory(seq, fitting, limit=6).trajectory.poses)
    plane_to_plane = PipelineConfig.from_overrides(load_preset("reference_loam"),
                                                   {"registration.planar_residual": "plane_to_plane"})
    assert LidarOdometry(plane_to_plane, seq)._fit is not None
    assert LidarOdometry(PipelineConfig(), seq)._fit is not None  # fitted at target features


def test_initialization_none_reports_the_guess_itself():
    seq = rendered(INDOOR, 110)
    oracle = run(seq, limit=20, initialization__method="none", initialization__guess="ground_truth")
    np.testing.assert_allclose(oracle.trajectory.poses, seq.ground_truth().poses[:20], atol=1e-9)
    cv = run(seq, limit=20, initialization__method="none", initialization__guess="constant_velocity")
    assert 0 < step_error(cv.trajectory, seq) < 0.05


@pytest.mark.parametrize("method", ["identity", "constant_velocity", "imu", "ground_truth"])
def test_every_initialization_runs(method):
    seq = rendered(INDOOR, 110)
    result = run(seq, limit=8, initialization__method=method, initialization__velocity_source="estimate")
    assert result.failed_scans == 0
    assert step_error(result.trajectory, seq) < 0.05


@pytest.mark.parametrize("features, all_points", [(["point"], False), (["point"], True), (["planar", "edge", "point"], False)])
def test_point_features_run(features, all_points):
    seq = rendered(INDOOR, 110)
    scans = 4 if all_points else 6  # every valid point as a feature: ~60k neighbour queries per iteration
    result = run(seq, limit=scans, features__types=features, features__all_points=all_points,
                 initialization__method="constant_velocity", initialization__velocity_source="ground_truth")
    assert result.failed_scans == 0
    assert all(r.correspondences["point"] >= 100 for r in result.reports[1:])
    # point-to-point between differently sampled scans is the weakest residual (the paper's
    # finding too); it must still beat standing still
    steps = np.linalg.norm(np.diff(seq.ground_truth().positions[:scans], axis=0), axis=1)
    assert step_error(result.trajectory, seq) < 0.75 * np.sqrt(np.mean(steps**2))


@pytest.mark.parametrize("curvature", ["loam", "scanline_eigen", "nn_eigen"])
def test_every_curvature_runs(curvature):
    seq = rendered(INDOOR, 110)
    result = run(seq, limit=6, features__curvature=curvature, features__types=["planar"])
    assert result.failed_scans == 0
    assert all(r.correspondences["planar"] >= 100 for r in result.reports[1:])


def test_scan_reports_carry_diagnostics():
    seq = rendered(INDOOR, 110)
    reports = run(seq, limit=5).reports
    for r in reports[1:]:
        assert r.ok and r.iterations >= 1 and np.isfinite(r.cost) and r.condition >= 1.0
        assert set(r.correspondences) == {"planar", "edge"}
        assert {"features", "registration", "dewarp"} <= set(r.stage_seconds)


class Corrupted:
    """Wraps a sequence and spoils chosen scans."""

    def __init__(self, seq, spoil):
        self.seq, self.spoil = seq, spoil

    def __getattr__(self, name):
        return getattr(self.seq, name)

    def scans(self, limit=None):
        for k, scan in enumerate(self.seq.scans(limit)):
            yield self.spoil.get(k, lambda s: s)(scan)


def _empty(scan):
    return replace(scan, points=np.zeros((0, 3)), t=np.zeros(0), row=np.zeros(0, np.int32),
                   col=np.zeros(0, np.int32), intensity=np.zeros(0, np.float32))


def _nan(scan):
    points = scan.points.copy()
    points[::50] = np.nan
    points[1::97] = np.inf
    return replace(scan, points=points)


def _garbage(scan):
    """Uniform noise in place of the world: nothing in it matches the previous scan."""
    noise = np.random.default_rng(0).uniform(-30, 30, scan.points.shape)
    return replace(scan, points=noise)


def _few(scan):
    return replace(scan, points=scan.points[:150], t=scan.t[:150], row=scan.row[:150], col=scan.col[:150],
                   intensity=scan.intensity[:150])


def test_bad_scans_are_marked_failed_and_the_run_goes_on():
    seq = rendered(INDOOR, 110)
    bad = Corrupted(seq, {3: _empty, 5: _nan, 7: _few, 9: _garbage})
    result = estimate_trajectory(bad, LidarOdometry(config(initialization__method="constant_velocity",
                                                     initialization__velocity_source="estimate"), bad), limit=12)
    by_index = {k: r for k, r in enumerate(result.reports)}
    assert not by_index[3].ok and "finite points" in by_index[3].reason
    assert by_index[5].ok  # NaN points are dropped, the rest still registers
    assert not by_index[7].ok and by_index[7].reason in ("too_few_associations", "diverged")
    assert not by_index[9].ok
    assert result.failed_scans == 3
    assert np.isfinite(result.trajectory.poses).all() and len(result.trajectory) == 12
    # re-initialised from the motion model: the scans after the failures are registered again
    assert by_index[8].ok and all(r.ok for r in result.reports[10:])
    assert step_error(result.trajectory, seq) < 0.1
