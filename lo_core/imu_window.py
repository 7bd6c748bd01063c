"""IMU velocity and biases from the odometry's own poses: a sliding-window gtsam graph.

The paper removes poor velocity and bias estimates as a variable by fitting
them to ground truth (:mod:`lo_core.imu_graph`). A real pipeline has no ground
truth: here the last ``window`` odometry poses are the priors, consecutive
poses are joined by ``CombinedImuFactor``, and Levenberg-Marquardt solves for
the velocities and biases after every scan. Gravity is estimated in the
odometry's frame (the first IMU frame) from the same poses, as
:func:`~lo_core.imu_graph.estimate_gravity` does from ground truth, over the
first ``gravity_seconds``; then it is kept. Nothing is answered before the poses
span ``MIN_SECONDS``: the pipeline uses constant velocity until then.

:meth:`ImuWindow.states_until` gives an :class:`~lo_core.imu_graph.ImuStates`
with the newest solved state and that state predicted to a later stamp: what
IMU initialization (from the last scan) and IMU dewarping (from this scan's
stamp) read.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from lo_core.imu_graph import ImuStates, estimate_gravity, preintegration_params, zero_order_hold_segments
from lo_core.types import ImuMeasurements, ImuNoise, Trajectory

#: odometry poses are good to about this much relative to each other within a window
POSE_SIGMA_ROT = 2e-3  # rad
POSE_SIGMA_TRANS = 2e-2  # m
#: gravity from less than this span of poses is off by degrees (the velocity change over the span
#: comes from differenced poses), so the window answers nothing before it
MIN_SECONDS = 1.0


class ImuWindow:
    """Velocity and biases at the newest odometry pose, from the last ``window`` poses and the IMU."""

    def __init__(self, imu: ImuMeasurements, noise: ImuNoise, window: int = 20, gravity_seconds: float = 5.0):
        import gtsam

        self.imu = imu
        self.noise = noise
        self.gravity_seconds = gravity_seconds
        self._stamps: deque[int] = deque(maxlen=window)
        # preintegrated IMU between consecutive window poses, kept while gravity stays the same
        self._factors: deque = deque(maxlen=window - 1)
        self._poses: deque[np.ndarray] = deque(maxlen=window)
        self._history: list[tuple[int, np.ndarray]] = []  # every pose of the gravity span
        self._gravity: np.ndarray | None = None
        self._params = None  # gtsam preintegration parameters under that gravity
        self._gravity_final = False
        self._bias = gtsam.imuBias.ConstantBias()
        self._latest = None  # (stamp, gtsam.NavState) of the newest solved pose

    def _preintegrate(self, start_ns: int, end_ns: int):
        import gtsam

        pim = gtsam.PreintegratedCombinedMeasurements(self._params, self._bias)
        for k, dt in zero_order_hold_segments(self.imu, start_ns, end_ns):
            pim.integrateMeasurement(self.imu.accel[k], self.imu.gyro[k], dt)
        return pim

    def _update_gravity(self) -> None:
        if self._gravity_final:
            return
        stamps = np.array([s for s, _ in self._history], dtype=np.int64)
        poses = np.array([p for _, p in self._history])
        self._gravity = estimate_gravity(Trajectory(stamps, poses), self.imu, seconds=self.gravity_seconds)
        self._params = preintegration_params(self.noise, self._gravity)
        self._factors.clear()
        if (stamps[-1] - stamps[0]) / 1e9 >= self.gravity_seconds:
            self._gravity_final = True
            self._history.clear()

    def add(self, stamp_ns: int, world_T_imu: np.ndarray) -> None:
        """A new odometry pose: solve the window for the velocity and biases at it."""
        import gtsam
        from gtsam.symbol_shorthand import B, V, X

        if self._stamps and self._gravity is not None:
            self._factors.append(self._preintegrate(self._stamps[-1], int(stamp_ns)))
        self._stamps.append(int(stamp_ns))
        self._poses.append(np.asarray(world_T_imu, dtype=np.float64))
        if not self._gravity_final:
            self._history.append((int(stamp_ns), self._poses[-1]))
        n = len(self._poses)
        if self._gravity is None and (stamp_ns - self._history[0][0]) / 1e9 < MIN_SECONDS:
            return
        self._update_gravity()
        stamps, poses = list(self._stamps), list(self._poses)
        seconds = (np.array(stamps) - stamps[0]) / 1e9
        velocity_guess = np.gradient(np.array([p[:3, 3] for p in poses]), seconds, axis=0)

        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, POSE_SIGMA_ROT), np.full(3, POSE_SIGMA_TRANS)])
        # the previous window's bias, loosely: it carries what older poses taught
        graph.add(gtsam.PriorFactorConstantBias(
            B(0), self._bias, gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 0.1), np.full(3, 0.01)])))
        for i in range(n):
            pose = gtsam.Pose3(poses[i])
            graph.add(gtsam.PriorFactorPose3(X(i), pose, pose_noise))
            values.insert(X(i), pose)
            values.insert(V(i), velocity_guess[i])
            values.insert(B(i), self._bias)
        while len(self._factors) < n - 1:  # after a gravity update: preintegrate the window again
            i = n - 2 - len(self._factors)
            self._factors.appendleft(self._preintegrate(stamps[i], stamps[i + 1]))
        for i, pim in enumerate(self._factors):
            graph.add(gtsam.CombinedImuFactor(X(i), V(i), X(i + 1), V(i + 1), B(i), B(i + 1), pim))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()

        last = n - 1
        self._bias = result.atConstantBias(B(last))
        pose = result.atPose3(X(last))
        self._latest = (stamps[last], gtsam.NavState(pose.rotation(), pose.translation(), result.atVector(V(last))))

    def states_until(self, stamp_ns: int) -> ImuStates | None:
        """The newest solved state and its IMU prediction at ``stamp_ns``; None until enough poses."""
        if self._latest is None:
            return None
        start_ns, state = self._latest
        predicted = self._preintegrate(start_ns, int(stamp_ns)).predict(state, self._bias)
        return ImuStates(
            stamps_ns=np.array([start_ns, max(int(stamp_ns), start_ns)], dtype=np.int64),
            velocities=np.array([state.velocity(), predicted.velocity()]),
            gyro_bias=np.tile(self._bias.gyroscope(), (2, 1)),
            accel_bias=np.tile(self._bias.accelerometer(), (2, 1)),
            gravity=np.asarray(self._gravity, dtype=np.float64).copy(),
        )
