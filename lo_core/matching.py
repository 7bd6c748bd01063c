"""Scan-to-scan matching: correspondences between two scans' features, re-found
at every iteration, and the solve that aligns them.

The target (previous scan) offers planar features as fitted planes (centroid
and normal), edge features as fitted lines (centroid and direction) and point
features as points; each source feature is matched to the nearest target
feature of its kind within that kind's radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lo_core.features import ScanFeatures
from lo_core.neighbours import build_voxel_index, nearest_neighbour
from lo_core.registration import (
    PLANE_TO_PLANE,
    POINT_TO_LINE,
    POINT_TO_POINT,
    PSEUDO_PLANE_TO_PLANE,
    STATUS_CONVERGED,
    STATUS_DIVERGED,
    STATUS_MAX_ITERATIONS,
    STATUS_TOO_FEW_ASSOCIATIONS,
    solve_pose,
)
from lo_core.se3 import rotation_angle, transform_points

@dataclass
class MatchSettings:
    planar_residual: int  # a registration residual code
    epsilon: float
    robust_code: int
    robust_scale: float
    solver_code: int
    max_iterations: int
    rotation_tolerance: float
    translation_tolerance: float
    min_associations: int
    radius: dict[str, float]  # per kind: how far a match may be
    use: tuple[str, ...]  # which kinds take part

    @property
    def needs_source_normals(self) -> bool:
        return self.planar_residual in (PLANE_TO_PLANE, PSEUDO_PLANE_TO_PLANE)


@dataclass
class FeatureCloud:
    """One scan's features as matching needs them, with a voxel index per kind."""

    points: dict[str, np.ndarray]  # kind -> (K, 3) a point on the target plane / line / the point
    vectors: dict[str, np.ndarray]  # kind -> (K, 3) normals / directions (zeros for points)
    anchors: dict[str, np.ndarray]  # kind -> (K, 3) where each target feature was measured (what is indexed)
    raw: dict[str, np.ndarray]  # kind -> (K, 3) the feature points themselves (used as sources)
    raw_normals: np.ndarray  # (P, 3) normals of raw planar points, NaN where the fit failed
    index: dict[str, tuple]
    voxel: dict[str, float]


def feature_cloud(points: np.ndarray, f: ScanFeatures, radius: dict[str, float]) -> FeatureCloud:
    planar_ok = f.planar_fit_ok
    edge_ok = f.edge_fit_ok
    targets = {
        "planar": (f.planar_centroids[planar_ok], f.planar_normals[planar_ok]),
        "edge": (f.edge_centroids[edge_ok], f.edge_directions[edge_ok]),
        "point": (points[f.point_idx], np.zeros((len(f.point_idx), 3))),
    }
    # A source point is matched to the nearest target *feature*, then uses the plane or
    # line fitted there: nearer to the query than the fit's centroid, so less often the wrong surface.
    anchors = {
        "planar": points[f.planar_idx[planar_ok]],
        "edge": points[f.edge_idx[edge_ok]],
        "point": points[f.point_idx],
    }
    raw_normals = np.where(planar_ok[:, None], f.planar_normals, np.nan)
    index, voxel = {}, {}
    for kind, locations in anchors.items():
        # The search is exact for any voxel size; half the radius (at most 1 m) visits
        # the fewest points on these clouds (measured: 2 m voxels cost 1.7x more).
        voxel[kind] = min(max(0.5 * radius[kind], 0.25), 1.0)
        index[kind] = build_voxel_index(np.ascontiguousarray(locations, dtype=np.float64), voxel[kind])
    return FeatureCloud(
        points={k: np.ascontiguousarray(v[0], dtype=np.float64) for k, v in targets.items()},
        vectors={k: np.ascontiguousarray(v[1], dtype=np.float64) for k, v in targets.items()},
        anchors={k: np.ascontiguousarray(v, dtype=np.float64) for k, v in anchors.items()},
        raw={
            "planar": np.ascontiguousarray(points[f.planar_idx], dtype=np.float64),
            "edge": np.ascontiguousarray(points[f.edge_idx], dtype=np.float64),
            "point": np.ascontiguousarray(points[f.point_idx], dtype=np.float64),
        },
        raw_normals=np.ascontiguousarray(raw_normals, dtype=np.float64),
        index=index,
        voxel=voxel,
    )


@dataclass
class MatchResult:
    pose: np.ndarray
    status: int
    iterations: int
    cost: float
    condition: float
    correspondences: dict[str, int]


def _associate(pose, source: FeatureCloud, target: FeatureCloud, s: MatchSettings):
    """Correspondence arrays for solve_pose at the current pose estimate."""
    src, tgt, vec, nrm, types, counts = [], [], [], [], [], {}
    for kind in s.use:
        raw = source.raw[kind]
        normals = source.raw_normals if kind == "planar" else np.zeros_like(raw)
        if kind == "planar" and s.needs_source_normals:
            keep = np.isfinite(normals[:, 0])
            raw, normals = raw[keep], normals[keep]
        if len(raw) == 0 or len(target.points[kind]) == 0:
            counts[kind] = 0
            continue
        moved = transform_points(pose, raw)
        idx, _ = nearest_neighbour(*target.index[kind], target.voxel[kind], moved, s.radius[kind])
        hit = idx >= 0
        counts[kind] = int(hit.sum())
        src.append(raw[hit])
        tgt.append(target.points[kind][idx[hit]])
        vec.append(target.vectors[kind][idx[hit]])
        nrm.append(np.nan_to_num(normals[hit]))
        code = {"planar": s.planar_residual, "edge": POINT_TO_LINE, "point": POINT_TO_POINT}[kind]
        types.append(np.full(int(hit.sum()), code, dtype=np.int64))
    if not src:
        empty = np.zeros((0, 3))
        return empty, empty, empty, empty, np.zeros(0, dtype=np.int64), counts
    return (np.concatenate(src), np.concatenate(tgt), np.concatenate(vec), np.concatenate(nrm),
            np.concatenate(types), counts)


def match_scans(initial: np.ndarray, source: FeatureCloud, target: FeatureCloud, s: MatchSettings) -> MatchResult:
    """``target_T_source`` by re-associating and taking one solver step per iteration."""
    pose = initial.copy()
    status, cost, condition, counts = STATUS_MAX_ITERATIONS, np.nan, np.nan, {}
    for iteration in range(1, s.max_iterations + 1):
        src, tgt, vec, nrm, types, counts = _associate(pose, source, target, s)
        new_pose, step_status, _, cost, condition = solve_pose(
            pose, src, tgt, vec, nrm, types, s.epsilon, s.robust_code, s.robust_scale, s.solver_code,
            1, s.rotation_tolerance, s.translation_tolerance, s.min_associations, 1e3,
        )
        if step_status in (STATUS_TOO_FEW_ASSOCIATIONS, STATUS_DIVERGED):
            return MatchResult(pose, step_status, iteration, cost, condition, counts)
        step = np.linalg.inv(pose) @ new_pose
        pose = new_pose
        if rotation_angle(step[:3, :3].copy()) < s.rotation_tolerance and np.linalg.norm(step[:3, 3]) < s.translation_tolerance:
            status = STATUS_CONVERGED
            break
    return MatchResult(pose, status, iteration, cost, condition, counts)
