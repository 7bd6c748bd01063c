"""lo_core's scan-to-scan LiDAR odometry, the paper's Fig. 1 in a few lines:

    guess   = initialization (identity | constant velocity | IMU | ground truth)
    points  = dewarp(scan)  (none | constant velocity | IMU)
    feats   = features(points)  (planar / edge / point, by one of three curvatures)
    pose    = registration(feats -> previous feats (or a local map of the last few), from guess)

Every choice comes from one :class:`~lo_core.config.PipelineConfig`.
"""

from __future__ import annotations

import time
from collections import deque
from contextlib import contextmanager
from dataclasses import replace
from functools import partial

import numpy as np

from lo_core import __version__
from lo_core.config import PipelineConfig
from lo_core.dewarp import dewarp_constant_velocity, dewarp_with_poses, imu_lidar_motion, twist_of_step
from lo_core.features import (
    FeatureSettings, GeometryFit, ScanFeatures, extract_features, feature_points, fit_geometry,
)
from lo_core.first_step import correlative_first_step
from lo_core.imu_graph import ImuStates, imu_states_for
from lo_core.imu_window import ImuWindow
from lo_core.initialization import constant_velocity_guess, ground_truth_guess, identity_guess, imu_guess
from lo_core.local_map import LocalMap
from lo_core.matching import FeatureCloud, feature_cloud, get_registration, moved_cloud
from lo_core.odometry import ScanReport
from lo_core.registration import STATUS_NAMES
from lo_core.sequence import Sequence
from lo_core.types import NS_PER_S, Scan

MIN_POINTS = 100


@contextmanager
def timed(stage_seconds: dict[str, float], stage: str):
    """Add the time the block takes to ``stage_seconds[stage]`` (a stage may run more than once a scan)."""
    start = time.perf_counter()
    try:
        yield
    finally:
        stage_seconds[stage] = stage_seconds.get(stage, 0.0) + time.perf_counter() - start


class LidarOdometry:
    name = "lo_core"
    version = __version__
    pose_offset_s = 0.0  # poses refer to the scan stamp (start of sweep)

    def __init__(self, config: PipelineConfig, sequence: Sequence):
        self.config = config
        self.lidar = sequence.lidar
        self.imu_T_lidar = sequence.imu_T_lidar
        self.lidar_T_imu = sequence.lidar_T_imu
        init, dewarp = config.initialization, config.dewarp
        imu_users = [s for s, method in ((init, init.effective_method), (dewarp, dewarp.method)) if method == "imu"]
        # ground truth is read only by the paper's oracles (config.oracle_fields())
        self._gt_lidar = sequence.ground_truth_lidar() if config.oracle_fields() else None
        self._imu = sequence.imu() if imu_users else None
        self._states: ImuStates | None = (
            imu_states_for(sequence) if any(s.imu_states == "ground_truth_graph" for s in imu_users) else None
        )
        self._window: ImuWindow | None = (
            ImuWindow(self._imu, sequence.imu_noise) if any(s.imu_states == "odometry_window" for s in imu_users)
            else None
        )
        self._feature_settings = FeatureSettings.of(config.features, config.preprocess, self.lidar)
        self.registration = get_registration(config.registration, tuple(config.features.types))
        reg = config.registration
        # the fits' settings are registration's, under the same names; none where registration never
        # reads a scan's own planes and lines (fitted around each source point, no source normals)
        self._fit = GeometryFit.of(reg) if self.registration.needs_scan_fits else None
        self._map_scans = reg.local_map_scans if reg.target == "local_map" else 1
        # state carried from the previous scan
        self._pose: np.ndarray | None = None  # first_lidar_T_lidar
        self._stamp_ns: int | None = None
        self._step: np.ndarray | None = None  # last estimated step
        self._step_dt = 0.0
        self._first_points: np.ndarray | None = None  # the first scan's, until a step is estimated
        self._target: FeatureCloud | None = None  # what the next scan registers to, in the frame of ...
        self._target_pose: np.ndarray | None = None  # ... whose pose this is (the last registered scan, or the map frame)
        self._registered: deque[tuple[np.ndarray, FeatureCloud]] = deque(maxlen=self._map_scans)  # (pose, features)
        # with a local map: its frame's pose, the registered scans' features moved there, and how many
        # scans ago the frame was set
        self._map_frame: np.ndarray | None = None
        self._map = LocalMap(self._map_scans)
        self._since_map_frame = 0
        # world_T_lidar of the first scan: from ground truth where the ground-truth graph's gravity
        # needs its world frame, else the first scan's own frame (the window estimates gravity there)
        self._anchor: np.ndarray | None = None

    def params(self) -> dict:
        return self.config.model_dump(mode="json")

    def close(self) -> None:
        pass

    # ------------------------------------------------------------------ stages

    def _gt_at(self, stamp_ns: int) -> np.ndarray:
        return self._gt_lidar.interpolate(np.array([stamp_ns]))[0]

    def _gt_step(self, end_ns: int, seconds: float) -> np.ndarray:
        """The ground-truth LiDAR motion over the ``seconds`` ending at ``end_ns`` (the paper's CV oracle)."""
        return ground_truth_guess(self._gt_at(end_ns - int(round(seconds * NS_PER_S))), self._gt_at(end_ns))

    def _imu_start(self, section, lidar_pose_first: np.ndarray, stamp_ns: int):
        """Where IMU integration from ``stamp_ns`` starts (ground truth or the estimate) and the
        velocity and biases it takes (the ground-truth graph's, or the window's predicted to the
        stamp); None while the window has too few poses."""
        if section.imu_states == "odometry_window":
            states = self._window.states_until(stamp_ns)
            if states is None:
                return None
            return lidar_pose_first @ self.lidar_T_imu, states
        if section.velocity_source == "ground_truth":
            return self._gt_at(stamp_ns) @ self.lidar_T_imu, self._states
        return self._anchor @ lidar_pose_first @ self.lidar_T_imu, self._states

    def initialization(self, scan: Scan, method: str) -> np.ndarray:
        init = self.config.initialization
        if self._pose is None or method == "identity":
            return identity_guess()
        dt = (scan.stamp_ns - self._stamp_ns) / NS_PER_S
        if method == "ground_truth":
            return ground_truth_guess(self._gt_at(self._stamp_ns), self._gt_at(scan.stamp_ns))
        if method == "constant_velocity":
            if init.velocity_source == "ground_truth":
                return self._gt_step(self._stamp_ns, dt)
            return self._own_motion_guess(scan, dt)
        if method == "imu":
            start = self._imu_start(init, self._pose, self._stamp_ns)
            if start is None:  # the window is not solved yet: what a pipeline without IMU would do
                return self._own_motion_guess(scan, dt)
            world_T_imu, states = start
            return imu_guess(world_T_imu, self._stamp_ns, scan.stamp_ns, self._imu, states, self.imu_T_lidar,
                             init.imu_integration)
        raise ValueError(f"unknown initialization {method!r}")

    def _own_motion_guess(self, scan: Scan, dt: float) -> np.ndarray:
        """Constant velocity from the estimated step; before there is one, identity or the search."""
        init = self.config.initialization
        if self._step is not None:
            return constant_velocity_guess(self._step, self._step_dt, dt)
        if init.first_step == "correlative_search" and self._first_points is not None:
            return correlative_first_step(scan.points, self._first_points, init.first_step_reach,
                                          np.radians(init.first_step_yaw_reach), init.first_step_min_height)
        return identity_guess()

    def dewarp(self, scan: Scan, guess_pose: np.ndarray) -> tuple[np.ndarray, bool]:
        """The dewarped points, and whether they were dewarped with the odometry's own last step
        (then a refinement may dewarp them again with this scan's own step)."""
        d = self.config.dewarp
        if d.method == "none":
            return scan.points, False
        sweep = self.lidar.sweep_seconds
        start = self._imu_start(d, guess_pose, scan.stamp_ns) if d.method == "imu" else None
        if d.method == "constant_velocity" or (d.method == "imu" and start is None):
            # (an IMU window not solved yet falls back on the estimated step, as initialization does)
            if d.velocity_source == "ground_truth":
                step, dt = self._gt_step(scan.stamp_ns, sweep), sweep
                return dewarp_constant_velocity(scan.points, scan.t, twist_of_step(step, dt), sweep), False
            if self._step is None:
                return scan.points, True
            twist = twist_of_step(self._step, self._step_dt)
            return dewarp_constant_velocity(scan.points, scan.t, twist, sweep), True
        end_ns = scan.stamp_ns + int(round(sweep * NS_PER_S))
        times, relative = imu_lidar_motion(start[0], scan.stamp_ns, end_ns, self._imu, start[1], self.imu_T_lidar,
                                           d.imu_integration)
        return dewarp_with_poses(scan.points, scan.t, times, relative, sweep), False

    def features(self, scan: Scan, points: np.ndarray) -> FeatureCloud:
        """The scan's features at ``points`` (the scan dewarped), as registration matches them."""
        return self.feature_cloud(scan, points, self.scan_features(scan, points))

    def scan_features(self, scan: Scan, points: np.ndarray) -> ScanFeatures:
        feats = extract_features(replace(scan, points=points), self._feature_settings, self._fit)
        if self.config.features.all_points:
            feats = replace(feats, point_idx=np.flatnonzero(feats.valid))
        return feats

    def feature_cloud(self, scan: Scan, points: np.ndarray, feats: ScanFeatures) -> FeatureCloud:
        return feature_cloud(points, feats, self.registration.radius, scan.row)

    # ------------------------------------------------------------------ one scan

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        """The paper's Fig. 1 for one scan: guess, dewarp, features, register (and refine)."""
        report = ScanReport(stamp_ns=scan.stamp_ns)
        stage = partial(timed, report.stage_seconds)
        with stage("initialization"):
            guess_pose = self._guess_pose(scan)
        if self.config.initialization.method == "none":
            return self._advance(scan, guess_pose, None), report
        scan, too_few = self._finite_points(scan)
        if too_few:
            return self._fail(scan, guess_pose, report, too_few)
        with stage("dewarp"):
            points, with_own_step = self.dewarp(scan, guess_pose)
        with stage("features"):
            feats = self.scan_features(scan, points)
            cloud = self.feature_cloud(scan, points, feats)
        if self._target is None:  # the first scan anchors the trajectory
            self._first_points = scan.points
            return self._advance(scan, guess_pose, cloud), report
        with stage("registration"):
            result = self.registration.register(np.linalg.inv(self._target_pose) @ guess_pose, cloud, self._target)
        report.iterations, report.cost, report.condition = result.iterations, result.cost, result.condition
        report.correspondences = result.correspondences
        if result.status not in (0, 1):  # converged or out of iterations: both give a usable pose
            return self._fail(scan, guess_pose, report, STATUS_NAMES[result.status])
        if with_own_step:
            result, cloud = self._refined_with_own_motion(scan, result, feats, cloud, stage)
        return self._advance(scan, self._target_pose @ result.pose, cloud), report

    def _guess_pose(self, scan: Scan) -> np.ndarray:
        """Where the scan is expected: the previous pose moved by the initialization's guess."""
        if self._anchor is None:
            self._anchor = self._gt_at(scan.stamp_ns) if self._states is not None else np.eye(4)
        guess = self.initialization(scan, self.config.initialization.effective_method)
        if not np.isfinite(guess).all():  # e.g. IMU integrated from a diverged estimate: do not spread NaN
            guess = identity_guess()
        return (np.eye(4) if self._pose is None else self._pose) @ guess

    @staticmethod
    def _finite_points(scan: Scan) -> tuple[Scan, str | None]:
        """The scan without its non-finite points, or why too few are left."""
        finite = np.isfinite(scan.points).all(axis=1)
        count = int(np.count_nonzero(finite))
        if count < MIN_POINTS:
            return scan, f"only {count} finite points"
        if count == len(finite):
            return scan, None
        return replace(scan, points=scan.points[finite], t=scan.t[finite], row=scan.row[finite],
                       col=scan.col[finite], intensity=scan.intensity[finite]), None

    def _refined_with_own_motion(self, scan: Scan, result, feats: ScanFeatures, cloud: FeatureCloud, stage):
        """Up to ``dewarp.refinements`` times: dewarp again with the step just estimated for this scan,
        refit its features there, and register again from it; a failed refinement keeps the last estimate."""
        dt = (scan.stamp_ns - self._stamp_ns) / NS_PER_S
        used = feature_points(feats, len(scan.points))
        for _ in range(self.config.dewarp.refinements):
            with stage("dewarp"):
                own_step = np.linalg.inv(self._pose) @ self._target_pose @ result.pose
                # only the features' points are read from here on (a sixth of a 32-beam scan's)
                points = scan.points.copy()
                points[used] = dewarp_constant_velocity(scan.points[used], scan.t[used], twist_of_step(own_step, dt),
                                                        self.lidar.sweep_seconds)
            with stage("features"):
                # The points moved by centimetres: the same features, fitted again on the same neighbours
                # (choosing features and their neighbours is most of what features cost)
                if self._fit is not None:
                    feats = fit_geometry(points, scan.row, feats, self._fit, same_neighbours=True)
                refined_cloud = self.feature_cloud(scan, points, feats)
            with stage("registration"):
                refined = self.registration.register(result.pose, refined_cloud, self._target, result.wide,
                                                     result.memory)
            if refined.status not in (0, 1):
                break
            result, cloud = refined, refined_cloud
        return result, cloud

    def _fail(self, scan: Scan, guess_pose: np.ndarray, report: ScanReport, reason: str):
        """Keep going from the motion model; the next scan matches against the last good one."""
        report.ok, report.reason = False, reason
        return self._advance(scan, guess_pose, None), report

    def _advance(self, scan: Scan, pose: np.ndarray, cloud: FeatureCloud | None) -> np.ndarray:
        """Record this scan's pose; with ``cloud``, it becomes the target of the next scan."""
        if self._pose is not None:
            self._step = np.linalg.inv(self._pose) @ pose
            self._step_dt = (scan.stamp_ns - self._stamp_ns) / NS_PER_S
            self._first_points = None
        self._pose, self._stamp_ns = pose, scan.stamp_ns
        if self._window is not None and cloud is not None:
            self._window.add(scan.stamp_ns, pose @ self.lidar_T_imu)
        if cloud is not None:
            self._registered.append((pose, cloud))
            if len(self._registered) == 1:  # scan to scan, or a map's first scan
                self._target, self._target_pose = cloud, pose
            else:
                self._target, self._target_pose = self._local_map(pose, cloud)
        return pose

    def _local_map(self, pose: np.ndarray, cloud: FeatureCloud) -> tuple[FeatureCloud, np.ndarray]:
        """The registered scans' features as one target, and the pose of its frame. Each scan is moved
        into the map's frame once; the frame moves to the newest scan every ``local_map_scans`` scans,
        so it stays within a map's length of the scans (moving every scan into the newest scan's frame
        cost 8% of a 10-scan map's time)."""
        target_only = not self.registration.fit_at_source_point  # then a map's raw points are never read
        if self._map_frame is None or self._since_map_frame >= self._map_scans:
            self._map_frame, self._since_map_frame = pose, 0
            inverse = np.linalg.inv(pose)
            self._map.clear()
            for p, c in self._registered:
                self._map.add(moved_cloud(c, inverse @ p, target_only))
        else:
            self._map.add(moved_cloud(cloud, np.linalg.inv(self._map_frame) @ pose, target_only))
        self._since_map_frame += 1
        return self._map.target(), self._map_frame
