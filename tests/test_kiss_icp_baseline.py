"""The kiss-icp wrapper's time conventions, on sweeps of a box room cast analytically.

kiss-icp 1.x normalises each sweep's point times to [0, 1] itself and deskews with its last step to
the sweep's *end* (``exp((s - 1) log(delta))``), so with deskew on its pose refers to the end of the
sweep; the wrapper passes the raw per-point times and stamps the pose ``sweep_seconds`` after the scan
stamp (``pose_offset_s``). On a constant-velocity motion, where that deskew is exact, the poses must
match the truth at the instant the wrapper stamps, and not at the scan stamp. (issue 14: a wrong
normalisation or a pose off by a sweep would make deskewing hurt on any data.)
"""

from __future__ import annotations

import numpy as np

from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline
from lo_core.se3 import rotation_from_euler_zyx
from lo_core.types import LidarParams, Scan

HALF = np.array([20.0, 15.0, 4.0])  # the room: |x| < 20, |y| < 15, |z| < 4 metres, the sensor inside
# pillars and crates in it (lower and upper corners): a bare box lets point-to-point ICP slide, as its
# beam pattern on the walls matches itself
_rng = np.random.default_rng(14)
_centres = np.column_stack([_rng.uniform(-19, 19, 120), _rng.uniform(-14, 14, 120), _rng.uniform(-4, 4, 120)])
_sizes = _rng.uniform(0.2, 1.0, (120, 3))
_clear = np.any(np.abs(_centres[:, :2] - [-5.0, -3.0]) > _sizes[:, :2] + 2.5, axis=1)  # none on the path
BOX_LO, BOX_HI = (_centres - _sizes)[_clear], (_centres + _sizes)[_clear]
ROWS, COLS, RATE = 32, 720, 10.0
YAW_RATE, SPEED, TAU = 0.5, 1.0, 0.4  # rad/s, m/s, and the seconds in which both rise from rest


def ramp(t: float) -> float:
    """Integral of ``1 - exp(-t / TAU)``: a rate that starts at 0 and approaches 1 smoothly."""
    return t - TAU * (1.0 - np.exp(-t / TAU))


def truth(t: float) -> np.ndarray:
    """world_T_lidar at ``t`` seconds: from rest, turning up to YAW_RATE and moving along x up to SPEED.
    A constant twist would not do: relative poses would then be the same at every time offset."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_euler_zyx(YAW_RATE * ramp(t), 0.0, 0.0)
    T[:3, 3] = [SPEED * ramp(t) - 5.0, -3.0, 0.3]
    return T


def sweep(k: int) -> Scan:
    """Scan ``k``: column ``c`` fires at ``k / RATE + c / (RATE * COLS)`` from the pose at that time."""
    elevations = np.radians(np.linspace(15.0, -15.0, ROWS))
    t_col = np.arange(COLS) / (RATE * COLS)
    points, times, rows, cols = [], [], [], []
    for c in range(COLS):
        T = truth(k / RATE + t_col[c])
        az = -2.0 * np.pi * c / COLS
        d = np.column_stack([np.cos(elevations) * np.cos(az), np.cos(elevations) * np.sin(az), np.sin(elevations)])
        dw = d @ T[:3, :3].T
        o = T[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            hit = np.where(dw > 0, (HALF - o) / dw, (-HALF - o) / dw)  # each axis' wall ahead of the ray
        r = np.where(np.isfinite(hit), hit, np.inf).min(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):  # the slab test, every ray against every box
            a, b = (BOX_LO[None] - o) / dw[:, None], (BOX_HI[None] - o) / dw[:, None]
        near = np.nanmax(np.minimum(a, b), axis=2)
        far = np.nanmin(np.maximum(a, b), axis=2)
        near = np.where((near > 0) & (near <= far), near, np.inf).min(axis=1)
        r = np.minimum(r, near)
        points.append(d * r[:, None])
        times.append(np.full(ROWS, t_col[c]))
        rows.append(np.arange(ROWS, dtype=np.int32))
        cols.append(np.full(ROWS, c, dtype=np.int32))
    return Scan(int(round(k / RATE * 1e9)), np.concatenate(points), np.concatenate(times), np.concatenate(rows),
                np.concatenate(cols), np.zeros(ROWS * COLS, dtype=np.float32))


def relative_errors(poses: list[np.ndarray], offset_s: float, scans: int) -> tuple[float, float]:
    """Largest translation (m) and rotation (deg) error of the poses relative to the first, against the
    truth ``offset_s`` after each scan stamp."""
    ref0 = truth(offset_s)
    worst_t, worst_r = 0.0, 0.0
    for k in range(1, scans):
        est = np.linalg.inv(poses[0]) @ poses[k]
        ref = np.linalg.inv(ref0) @ truth(k / RATE + offset_s)
        err = np.linalg.inv(ref) @ est
        worst_t = max(worst_t, float(np.linalg.norm(err[:3, 3])))
        worst_r = max(worst_r, float(np.degrees(np.arccos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)))))
    return worst_t, worst_r


def test_with_deskew_the_pose_is_the_sweeps_end_and_deskewing_helps():
    lidar = LidarParams(rows=ROWS, columns=COLS, min_range=0.5, max_range=60.0, rate_hz=RATE)
    scans = 12
    data = [sweep(k) for k in range(scans)]
    results = {}
    for deskew in (False, True):
        pipeline = KissIcpPipeline(lidar, KissIcpConfig(deskew=deskew, voxel_size=0.5), threads=1)
        poses = [pipeline.process(scan)[0] for scan in data]
        results[deskew] = (pipeline.pose_offset_s, poses)
    offset, poses = results[True]
    assert offset == lidar.sweep_seconds and results[False][0] == 0.0
    at_end, at_stamp = relative_errors(poses, offset, scans), relative_errors(poses, 0.0, scans)
    # the rotation, where a sweep's timing shows (the turn reaches 2.9 deg a sweep), is the truth at the
    # instant the wrapper stamps, and not at the scan stamp
    assert at_end[1] < 0.75 and at_stamp[1] > 1.5, (at_end, at_stamp)
    # deskewing helps: against the poses without it, taken at mid-sweep, where a bent sweep's pose lies
    # (kiss-icp's point-to-point ICP underestimates translation in this small room either way)
    off = relative_errors(results[False][1], 0.5 / RATE, scans)
    assert at_end[0] < off[0] and at_end[1] < off[1], (at_end, off)
