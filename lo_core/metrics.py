"""Trajectory error metrics: stamp matching, ATE, windowed RTE and summaries.

Conventions follow the paper's reference code and evalio: poses are matched
by nearest stamp without interpolation; ATE aligns the first poses; RTE
compares relative motions ``inv(E_i) E_j`` with ``inv(G_i) G_j`` over a
window; translation errors are in metres, rotation errors in degrees, and
the default summary is the RMSE.

``ate`` and ``rte`` take trajectories that are already matched pose for
pose (same length, pose k of one belongs with pose k of the other);
:func:`evaluate` matches raw trajectories first.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numba import njit

from lo_core.se3 import rotation_angle, se3_inverse
from lo_core.types import NS_PER_S, Trajectory

ALIGNMENTS = ("first", "umeyama", "none")
SUMMARIES = ("rmse", "mean", "median")
WINDOW_KINDS = ("seconds", "metres", "scans")
#: the longest window of each kind: a day, 1000 km, ten million scans (longer ones describe no recording,
#: and an unbounded one overflows or prints as "inf")
MAX_WINDOW = {"seconds": 86_400.0, "metres": 1_000_000.0, "scans": 10_000_000}

_WINDOW_PATTERN = re.compile(r"^\s*(?P<number>[0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*(?P<unit>[sm]?)\s*$")


# ----------------------------------------------------------------- matching


@dataclass(frozen=True)
class Matches:
    """Index pairs of matched poses and how many poses of each side went unmatched."""

    estimate_index: np.ndarray  # (K,) int64, strictly increasing
    ground_truth_index: np.ndarray  # (K,) int64, strictly increasing
    unmatched_estimate: int
    unmatched_ground_truth: int

    def __len__(self) -> int:
        return self.estimate_index.shape[0]


def match_by_stamp(
    estimate: Trajectory, ground_truth: Trajectory, tolerance_s: float = 0.05
) -> Matches:
    """Pair each estimate pose with the ground-truth pose of nearest stamp.

    Pairs further apart than ``tolerance_s`` are dropped. When several
    estimate poses share a nearest ground-truth pose only the closest keeps
    it, so every pose is used at most once.
    """
    if tolerance_s < 0:
        raise ValueError(f"tolerance must be non-negative, got {tolerance_s}")
    est_stamps = estimate.stamps_ns
    gt_stamps = ground_truth.stamps_ns
    if len(est_stamps) == 0 or len(gt_stamps) == 0:
        return Matches(
            np.empty(0, np.int64), np.empty(0, np.int64), len(est_stamps), len(gt_stamps)
        )
    insertion = np.searchsorted(gt_stamps, est_stamps, side="left")
    after = np.minimum(insertion, len(gt_stamps) - 1)
    before = np.maximum(insertion - 1, 0)
    gap_before = np.abs(est_stamps - gt_stamps[before])
    gap_after = np.abs(gt_stamps[after] - est_stamps)
    nearest = np.where(gap_after < gap_before, after, before)
    gap = np.minimum(gap_before, gap_after)

    tolerance_ns = int(round(tolerance_s * NS_PER_S))
    est_index = np.flatnonzero(gap <= tolerance_ns)
    gt_index = nearest[est_index]
    gap = gap[est_index]
    # nearest is non-decreasing, so equal gt indices are adjacent: keep the closest of each run.
    order = np.lexsort((gap, gt_index))
    first_of_run = np.ones(len(order), dtype=bool)
    first_of_run[1:] = gt_index[order][1:] != gt_index[order][:-1]
    keep = np.sort(order[first_of_run])
    est_index = est_index[keep].astype(np.int64)
    gt_index = gt_index[keep].astype(np.int64)
    return Matches(
        est_index, gt_index, len(est_stamps) - len(est_index), len(gt_stamps) - len(gt_index)
    )


# ------------------------------------------------------------------- errors


@dataclass(frozen=True)
class Errors:
    """Per-item translation (m) and rotation (deg) errors."""

    trans: np.ndarray
    rot: np.ndarray

    def __len__(self) -> int:
        return self.trans.shape[0]

    def summary(self, kind: str = "rmse") -> tuple[float, float]:
        """``(trans, rot)`` summarised by rmse, mean or median; NaN when empty."""
        if kind not in SUMMARIES:
            raise ValueError(f"summary must be one of {SUMMARIES}, got {kind!r}")
        if len(self) == 0:
            return float("nan"), float("nan")
        if kind == "rmse":
            return _rmse(self.trans), _rmse(self.rot)
        if kind == "mean":
            return float(np.mean(self.trans)), float(np.mean(self.rot))
        return float(np.median(self.trans)), float(np.median(self.rot))


def _rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values * values)))


@njit(cache=True)
def _pose_errors(reference, poses):
    """Translation norm and rotation angle (deg) of ``inv(reference_k) poses_k``."""
    n = reference.shape[0]
    trans = np.empty(n)
    rot = np.empty(n)
    for k in range(n):
        error = se3_inverse(reference[k]) @ poses[k]
        trans[k] = np.sqrt(error[0, 3] ** 2 + error[1, 3] ** 2 + error[2, 3] ** 2)
        rot[k] = np.degrees(rotation_angle(error[:3, :3].copy()))
    return trans, rot


@njit(cache=True)
def _relative_poses(poses, start, end):
    """``inv(poses[start_k]) poses[end_k]`` for every pair k."""
    out = np.empty((start.shape[0], 4, 4))
    for k in range(start.shape[0]):
        out[k] = se3_inverse(poses[start[k]]) @ poses[end[k]]
    return out


def _check_matched(estimate: Trajectory, ground_truth: Trajectory) -> None:
    if len(estimate) != len(ground_truth):
        raise ValueError(
            f"trajectories must be matched pose for pose: {len(estimate)} estimate poses, "
            f"{len(ground_truth)} ground-truth poses (use match_by_stamp first)"
        )
    if len(estimate) == 0:
        raise ValueError("cannot compute errors of empty trajectories")


# ---------------------------------------------------------------------- ATE


def align_estimate(estimate: Trajectory, ground_truth: Trajectory, align: str = "first") -> np.ndarray:
    """The world correction ``A`` applied as ``A @ E_i`` before comparing to ``G_i``.

    ``first`` maps the first estimate pose onto the first ground-truth pose;
    ``umeyama`` is the least-squares rigid fit of all positions (no scale);
    ``none`` is the identity.
    """
    _check_matched(estimate, ground_truth)
    if align == "first":
        return ground_truth.poses[0] @ se3_inverse(estimate.poses[0])
    if align == "umeyama":
        return umeyama_alignment(estimate.positions, ground_truth.positions)
    if align == "none":
        return np.eye(4)
    raise ValueError(f"align must be one of {ALIGNMENTS}, got {align!r}")


def umeyama_alignment(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rigid transform ``T`` minimising ``sum ||target_k - T source_k||^2`` (Umeyama 1991, no scale)."""
    if source.shape[0] < 3:
        raise ValueError(f"Umeyama alignment needs at least 3 positions, got {source.shape[0]}")
    source_mean = source.mean(axis=0)
    target_mean = target.mean(axis=0)
    covariance = (target - target_mean).T @ (source - source_mean) / source.shape[0]
    u, _, vt = np.linalg.svd(covariance)
    # Flip the weakest axis if needed so the result is a rotation, not a reflection.
    reflection = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt))])
    rotation = u @ reflection @ vt
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = target_mean - rotation @ source_mean
    return transform


def ate(estimate: Trajectory, ground_truth: Trajectory, align: str = "first") -> Errors:
    """Absolute trajectory error per pose: ``inv(G_i) A E_i`` after alignment ``A``."""
    correction = align_estimate(estimate, ground_truth, align)
    trans, rot = _pose_errors(
        np.ascontiguousarray(ground_truth.poses), np.ascontiguousarray(correction @ estimate.poses)
    )
    return Errors(trans, rot)


# ---------------------------------------------------------------------- RTE


@dataclass(frozen=True)
class Window:
    """An RTE window: ``seconds`` of time, ``metres`` of ground-truth path, or ``scans`` (poses)."""

    kind: str
    value: float | int

    def __post_init__(self) -> None:
        if self.kind not in WINDOW_KINDS:
            raise ValueError(f"window kind must be one of {WINDOW_KINDS}, got {self.kind!r}")
        if not self.value > 0:
            raise ValueError(f"window must be positive, got {self.value}")
        if not self.value <= MAX_WINDOW[self.kind]:  # also refuses inf and nan
            raise ValueError(f"a window of {self.kind} is at most {MAX_WINDOW[self.kind]:g}, got {self.value:g}")
        if self.kind == "scans" and int(self.value) != self.value:
            raise ValueError(f"a scan window must be a whole number, got {self.value}")

    @property
    def label(self) -> str:
        if self.kind == "scans":
            return str(int(self.value))
        return f"{self.value:g}{'s' if self.kind == 'seconds' else 'm'}"


def parse_window(text: str) -> Window:
    """``"10s"`` -> 10 seconds, ``"30m"`` -> 30 metres, ``"100"`` -> 100 scans."""
    found = _WINDOW_PATTERN.match(text)
    if found is None:
        raise ValueError(
            f"cannot parse window {text!r}: use e.g. 10s (seconds), 30m (metres) or 100 (scans)"
        )
    number, unit = found["number"], found["unit"]
    if unit == "s":
        return Window("seconds", float(number))
    if unit == "m":
        return Window("metres", float(number))
    if not number.isdigit():
        raise ValueError(f"cannot parse window {text!r}: a scan count must be a whole number")
    return Window("scans", int(number))


@njit(cache=True)
def _first_reaching(values, window):
    """For each i the first j with ``values[j] - values[i] >= window``, or -1.

    ``values`` is non-decreasing, so that j never moves back as i grows.
    """
    n = values.shape[0]
    end = np.full(n, -1, dtype=np.int64)
    j = 0
    for i in range(n):
        if j < i:
            j = i
        while j < n and values[j] - values[i] < window:
            j += 1
        if j == n:
            break
        end[i] = j
    return end


def window_pairs(ground_truth: Trajectory, window: Window | str) -> tuple[np.ndarray, np.ndarray]:
    """Start and end indices of every RTE window, judged on the ground truth.

    The end of the window starting at i is the first j with
    ``t_j - t_i >= window`` (seconds), ``path_j - path_i >= window``
    (metres of ground-truth path) or ``j = i + n`` (scans); starts without
    such a j are dropped.
    """
    if isinstance(window, str):
        window = parse_window(window)
    n = len(ground_truth)
    if window.kind == "scans":
        start = np.arange(max(n - int(window.value), 0), dtype=np.int64)
        return start, start + int(window.value)
    if window.kind == "seconds":
        # Integer nanoseconds keep the comparison exact at window boundaries.
        end = _first_reaching(ground_truth.stamps_ns, np.int64(round(window.value * NS_PER_S)))
    else:
        end = _first_reaching(ground_truth.path_length(), float(window.value))
    start = np.flatnonzero(end >= 0).astype(np.int64)
    return start, end[start]


def rte(estimate: Trajectory, ground_truth: Trajectory, window: Window | str = "10s") -> Errors:
    """Windowed relative trajectory error: ``inv(dG) dE`` for every window pair."""
    _check_matched(estimate, ground_truth)
    start, end = window_pairs(ground_truth, window)
    estimate_steps = _relative_poses(np.ascontiguousarray(estimate.poses), start, end)
    ground_truth_steps = _relative_poses(np.ascontiguousarray(ground_truth.poses), start, end)
    trans, rot = _pose_errors(ground_truth_steps, estimate_steps)
    return Errors(trans, rot)


# ---------------------------------------------------------------- summaries


def percent_change(a: float, b: float) -> float:
    """``100 (a - b) / b``: how much ``a`` differs from the baseline ``b``, in percent."""
    if b == 0:
        raise ValueError("percent change from a baseline of 0 is undefined")
    return 100.0 * (a - b) / b


def matched_pairs(estimate: Trajectory, ground_truth: Trajectory, tolerance_s: float):
    """The stamp matches, and the estimate and ground truth cut to the matched poses, pair by pair."""
    matches = match_by_stamp(estimate, ground_truth, tolerance_s)
    if len(matches) == 0:
        raise ValueError(f"no estimate pose lies within {tolerance_s} s of a ground-truth pose")
    return (matches,
            Trajectory(estimate.stamps_ns[matches.estimate_index], estimate.poses[matches.estimate_index]),
            Trajectory(ground_truth.stamps_ns[matches.ground_truth_index],
                       ground_truth.poses[matches.ground_truth_index]))


def evaluate(
    estimate: Trajectory,
    ground_truth: Trajectory,
    window: Window | str = "10s",
    tolerance_s: float = 0.05,
    align: str = "first",
    summary: str = "rmse",
) -> dict[str, float | int | str]:
    """Match by stamp, then summarise ATE and windowed RTE into one flat dict.

    RTE values are NaN when the matched trajectory is shorter than a window.
    """
    if isinstance(window, str):
        window = parse_window(window)
    if summary not in SUMMARIES:
        raise ValueError(f"summary must be one of {SUMMARIES}, got {summary!r}")
    matches, matched_estimate, matched_ground_truth = matched_pairs(estimate, ground_truth, tolerance_s)
    ate_trans, ate_rot = ate(matched_estimate, matched_ground_truth, align).summary(summary)
    rte_errors = rte(matched_estimate, matched_ground_truth, window)
    rte_trans, rte_rot = rte_errors.summary(summary)
    return {
        "ate_trans_m": ate_trans,
        "ate_rot_deg": ate_rot,
        "rte_trans_m": rte_trans,
        "rte_rot_deg": rte_rot,
        "window": window.label,
        "rte_windows": len(rte_errors),
        "align": align,
        "summary": summary,
        "tolerance_s": tolerance_s,
        "matched_poses": len(matches),
        "unmatched_estimate": matches.unmatched_estimate,
        "unmatched_ground_truth": matches.unmatched_ground_truth,
    }


#: windows every stored run is evaluated at: the paper's window figure spans 1 s to 2 min
STANDARD_WINDOWS = ("1s", "2s", "5s", "10s", "20s", "30s", "60s", "120s", "10m", "30m", "100m", "100")
ATE_METRICS = ("ate_trans_m", "ate_rot_deg")
RTE_METRICS = ("rte_trans_m", "rte_rot_deg")


def parse_metric(name: str) -> tuple[str, str | None]:
    """``"rte_trans_m@10s"`` -> ``("rte_trans_m", "10s")``; ``"ate_trans_m"`` -> ``("ate_trans_m", None)``.

    The window is normalised (``"10.0s"`` -> ``"10s"``) so equal windows give equal names.
    """
    base, sep, window = name.partition("@")
    if base in ATE_METRICS and not sep:
        return base, None
    if base in RTE_METRICS:
        if not sep:
            raise ValueError(f"metric {name!r}: RTE needs a window, e.g. {base}@10s")
        return base, parse_window(window).label
    known = ", ".join([*ATE_METRICS, *(f"{m}@WINDOW" for m in RTE_METRICS)])
    raise ValueError(f"unknown metric {name!r}; known: {known}")


def metric_name(base: str, window: str | None) -> str:
    return base if window is None else f"{base}@{window}"


def evaluate_metrics(
    estimate: Trajectory, ground_truth: Trajectory, windows: tuple[str, ...] | list[str] = STANDARD_WINDOWS,
    tolerance_s: float = 0.05,
) -> dict[str, float]:
    """ATE and RTE at every window, named as :func:`parse_metric` reads them (RMSE; NaN when too short)."""
    _, est, ref = matched_pairs(estimate, ground_truth, tolerance_s)
    out = dict(zip(ATE_METRICS, ate(est, ref).summary("rmse")))
    for text in windows:
        window = parse_window(text)
        values = rte(est, ref, window).summary("rmse")
        for base, value in zip(RTE_METRICS, values):
            out[metric_name(base, window.label)] = value
    return out
