"""Matching: correspondences between a scan's features and a target's (the previous scan, or
a local map of the last few), re-found at every iteration, and the solve that aligns them.

The target (previous scan) offers planar features as fitted planes (centroid
and normal), edge features as fitted lines (centroid and direction) and point
features as points; each source feature is matched to the nearest target
feature of its kind within that kind's radius. A planar residual measures from
the fit's centroid or, as the reference LOAM does, from that nearest target
point (``registration.plane_anchor``); with the fit's normal the two differ only
by the nearest point's own offset from the plane, and for the pseudo residuals'
in-plane directions the anchor is the whole difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numba import njit

from lo_core.config import RegistrationConfig
from lo_core.features import ScanFeatures
from lo_core.features.fits import fit_edge_directions, fit_plane_normals, fit_planes_algebraic
from lo_core.features.column_grid import column_grid, k_nearest_in_columns
from lo_core.neighbours import build_voxel_index, nearest_neighbour_remembered
from lo_core.registration import (
    LM_INITIAL_DAMPING,
    PLANE_TO_PLANE,
    POINT_TO_LINE,
    POINT_TO_PLANE,
    POINT_TO_POINT,
    PSEUDO_PLANE_TO_PLANE,
    PSEUDO_POINT_TO_PLANE,
    STATUS_CONVERGED,
    STATUS_DIVERGED,
    STATUS_MAX_ITERATIONS,
    STATUS_TOO_FEW_ASSOCIATIONS,
    SolverSettings,
    registration_codes,
    solve_pose_damped,
    solver_settings,
)
from lo_core.se3 import rotation_angle, transform_points

#: When more than this share of a kind's sources found no match within the radius in a round, the next
#: round searches the target's wide voxels: a source without a match reads every voxel within the
#: radius, fewer when they are wide (the matches are exact either way)
WIDE_VOXELS_MISS_FRACTION = 0.1


#: How far beyond a source's match (or the radius) a search reaches, so that what it learns about the
#: other target points still decides the next rounds, which move sources by millimetres (m); the
#: matches are exact for any value
SEARCH_MARGIN = 0.05


class SearchMemory(NamedTuple):
    """What a search learnt about each source (``nearest_neighbour_remembered``'s memory): where it
    was, its nearest target anchor (-1: none, -2: not searched) and how near any other can be; true
    only of the anchors it searched, which it keeps to be told apart from another target's."""

    match: np.ndarray  # (S,) int64
    at: np.ndarray  # (S, 3)
    bound: np.ndarray  # (S,)
    anchors: np.ndarray  # (A, 3) the target anchors searched


@dataclass
class FeatureCloud:
    """One scan's features as matching needs them. Their voxel indexes are built when first searched:
    most clouds are only ever sources, and a wide index is searched only where many sources miss."""

    points: dict[str, np.ndarray]  # kind -> (K, 3) a point on the target plane / line / the point
    vectors: dict[str, np.ndarray]  # kind -> (K, 3) normals / directions (zeros for points)
    anchors: dict[str, np.ndarray]  # kind -> (K, 3) where each target feature was measured (what is indexed)
    raw: dict[str, np.ndarray]  # kind -> (K, 3) the feature points themselves (used as sources)
    raw_normals: np.ndarray  # (P, 3) normals of raw planar points, NaN where the fit failed
    raw_rows: dict[str, np.ndarray]  # kind -> scan line of each raw feature point
    voxel: dict[str, float]  # kind -> voxel size of the indexes
    wide_voxel: dict[str, float]  # kind -> voxel size of the wide index of ``anchors`` (the match radius)
    #: what is worked out from the features when first needed: voxel indexes, a registration's sources
    derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def anchor_index(self, kind: str, wide: bool = False) -> tuple[tuple, float]:
        """The voxel index of ``anchors[kind]`` and its voxel size."""
        voxel = self.wide_voxel[kind] if wide else self.voxel[kind]
        return self._index(("anchors", kind, wide), self.anchors[kind], voxel), voxel

    def raw_columns(self, kind: str, radius: float) -> tuple:
        """``raw[kind]`` indexed for the k nearest within ``radius`` of any point (fits around source points)."""
        key = ("raw columns", kind, radius)
        if key not in self.derived:
            self.derived[key] = column_grid(self.raw[kind], radius)
        return self.derived[key]

    def _index(self, key: tuple, points: np.ndarray, voxel: float) -> tuple:
        if key not in self.derived:
            self.derived[key] = build_voxel_index(points, voxel)
        return self.derived[key]


def feature_cloud(points: np.ndarray, f: ScanFeatures, radius: dict[str, float], rows: np.ndarray) -> FeatureCloud:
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
    raw = {
        "planar": np.ascontiguousarray(points[f.planar_idx], dtype=np.float64),
        "edge": np.ascontiguousarray(points[f.edge_idx], dtype=np.float64),
        "point": np.ascontiguousarray(points[f.point_idx], dtype=np.float64),
    }
    rows = np.asarray(rows)
    # The search is exact for any voxel size. Half the radius (at most 1 m) is fastest where most
    # sources find a match (2 m voxels cost 1.4x more on an OS0-128 walk); where many find none
    # within the radius, each of those reads every voxel around it, and voxels as wide as the radius
    # are 2x faster (a 32-beam parking lot, half its planar sources unmatched): registration picks.
    voxel = {kind: min(max(0.5 * radius[kind], 0.25), 1.0) for kind in anchors}
    wide_voxel = {kind: max(radius[kind], voxel[kind]) for kind in anchors}
    return FeatureCloud(
        points={k: np.ascontiguousarray(v[0], dtype=np.float64) for k, v in targets.items()},
        vectors={k: np.ascontiguousarray(v[1], dtype=np.float64) for k, v in targets.items()},
        anchors={k: np.ascontiguousarray(v, dtype=np.float64) for k, v in anchors.items()},
        raw=raw,
        raw_normals=np.ascontiguousarray(raw_normals, dtype=np.float64),
        raw_rows={"planar": rows[f.planar_idx], "edge": rows[f.edge_idx], "point": rows[f.point_idx]},
        voxel=voxel,
        wide_voxel=wide_voxel,
    )


def moved_cloud(cloud: FeatureCloud, T: np.ndarray, target_only: bool = False) -> FeatureCloud:
    """A scan's features moved by ``T``: points moved, normals and directions rotated. With
    ``target_only`` the raw feature points, which only a source or a target fitted around each source
    point reads, are left out (empty): a local map's scans are only ever targets."""
    R = T[:3, :3]

    def moved(arrays: dict) -> dict:
        return {kind: transform_points(T, a) for kind, a in arrays.items()}

    if target_only:
        raw = {kind: np.zeros((0, 3)) for kind in cloud.raw}
        raw_normals, raw_rows = np.zeros((0, 3)), {kind: r[:0] for kind, r in cloud.raw_rows.items()}
    else:
        raw, raw_normals, raw_rows = moved(cloud.raw), np.ascontiguousarray(cloud.raw_normals @ R.T), cloud.raw_rows
    return FeatureCloud(
        points=moved(cloud.points), vectors={kind: np.ascontiguousarray(v @ R.T) for kind, v in cloud.vectors.items()},
        anchors=moved(cloud.anchors), raw=raw, raw_normals=raw_normals,
        raw_rows=raw_rows, voxel=cloud.voxel, wide_voxel=cloud.wide_voxel,
    )


@dataclass
class MatchResult:
    pose: np.ndarray
    status: int
    iterations: int
    cost: float
    condition: float
    correspondences: dict[str, int]
    wide: frozenset[str] = frozenset()  # the kinds the last round would search on wide voxels next
    #: kind -> what the last round's search learnt about each source, for the next search
    memory: dict[str, SearchMemory] = field(default_factory=dict)


@njit(cache=True)
def gather_correspondences(match, raw, normals, codes, on_target, vectors, src, tgt, vec, nrm, types, start):
    """Append the matched sources of one kind to the solver's arrays from row ``start``: for each
    source ``i`` with ``match[i] >= 0``, its point ``raw[i]``, normal ``normals[i]`` and residual code
    ``codes[i]``, and its match's target point ``on_target[match[i]]`` and vector
    ``vectors[match[i]]``, in source order. Returns the row after the last one written."""
    k = start
    for i in range(match.shape[0]):
        j = match[i]
        if j < 0:
            continue
        for d in range(3):
            src[k, d] = raw[i, d]
            tgt[k, d] = on_target[j, d]
            vec[k, d] = vectors[j, d]
            nrm[k, d] = normals[i, d]
        types[k] = codes[i]
        k += 1
    return k


@dataclass(frozen=True)
class Registration:
    """Registration as configured (paper Sec. III-D), built once by :func:`get_registration`.

    :meth:`register` is the reference's loop: up to ``max_iterations`` rounds,
    each re-associating every feature at the current estimate and then taking
    at most ``inner_iterations`` solver steps; it stops when a round moves the
    pose less than the tolerances or too few associations are left. The
    Levenberg-Marquardt damping is carried from round to round, so a rejected
    step damps the next round harder instead of reading as convergence.
    """

    planar_residual: int  # a registration residual code
    epsilon: float
    robust_code: int
    robust_scale: float
    solver_code: int
    max_iterations: int
    inner_iterations: int
    rotation_tolerance: float
    translation_tolerance: float
    min_associations: int
    radius: dict[str, float]  # per kind: how far a match may be
    use: tuple[str, ...]  # which kinds take part
    anchor_at_nearest_point: bool  # planar residuals measured from the nearest target point, not the fit
    keep_unfitted_sources: bool  # plane-to-plane keeps sources without a plane, as point-to-plane
    fit_at_source_point: bool  # target planes and lines fitted around each moved source point, every round
    algebraic_planes: bool  # those planes fitted as the reference fits them (fit_planes_algebraic)
    plane_fit: tuple[int, int, int, float]  # neighbours, min points, min scan lines, max mean distance
    line_fit: tuple[int, int, float]  # neighbours, min points, min linearity

    @cached_property
    def solver(self) -> SolverSettings:
        """One round's solve: at most ``inner_iterations`` steps; a cost 1000x the start's diverged
        (worked out once: every round of every scan passes it)."""
        return solver_settings(self.epsilon, self.robust_code, self.robust_scale, self.solver_code,
                               self.inner_iterations, self.rotation_tolerance, self.translation_tolerance,
                               self.min_associations, 1e3)

    @property
    def needs_source_normals(self) -> bool:
        return self.planar_residual in (PLANE_TO_PLANE, PSEUDO_PLANE_TO_PLANE)

    @property
    def needs_scan_fits(self) -> bool:
        """Whether registration reads the planes and lines fitted in each scan: the target's, unless they
        are fitted around each source point; the source's normals, for plane-to-plane residuals."""
        return not self.fit_at_source_point or self.needs_source_normals

    def register(self, initial: np.ndarray, source: FeatureCloud, target: FeatureCloud,
                 wide: frozenset[str] = frozenset(), memory: dict[str, SearchMemory] | None = None) -> MatchResult:
        """``target_T_source``, starting from ``initial``; the kinds in ``wide`` start on the target's
        wide voxels, and ``memory`` is what an earlier search learnt (a registration again on the same
        target, of the same features, passes the last one's ``wide`` and ``memory``)."""
        pose = initial.copy()
        damping = LM_INITIAL_DAMPING
        status, cost, condition, counts = STATUS_MAX_ITERATIONS, np.nan, np.nan, {}
        memory = {} if memory is None else memory
        for iteration in range(1, self.max_iterations + 1):
            src, tgt, vec, nrm, types, counts, memory = self.associate(pose, source, target, wide, memory)
            wide = frozenset(kind for kind, hits in counts.items()
                             if hits < (1.0 - WIDE_VOXELS_MISS_FRACTION) * len(source.raw[kind]))
            new_pose, round_status, _, cost, condition, damping, accepted = solve_pose_damped(
                pose, src, tgt, vec, nrm, types, self.solver, damping)
            if round_status in (STATUS_TOO_FEW_ASSOCIATIONS, STATUS_DIVERGED):
                return MatchResult(pose, round_status, iteration, cost, condition, counts, wide, memory)
            if accepted == 0:
                if round_status == STATUS_CONVERGED:  # no downhill step at any damping: a minimum
                    status = STATUS_CONVERGED
                    break
                continue  # every step rejected: the same associations again, damped harder
            step = np.linalg.inv(pose) @ new_pose
            pose = new_pose
            if (rotation_angle(step[:3, :3].copy()) < self.rotation_tolerance
                    and np.linalg.norm(step[:3, 3]) < self.translation_tolerance):
                status = STATUS_CONVERGED
                break
        return MatchResult(pose, status, iteration, cost, condition, counts, wide, memory)

    def associate(self, pose, source: FeatureCloud, target: FeatureCloud, wide: frozenset[str] = frozenset(),
                  memory: dict[str, SearchMemory] | None = None):
        """Correspondence arrays for the solver at the current pose estimate, and each kind's search
        memory (for the next round's); the kinds in ``wide`` are searched on the target's wide voxels
        where ``memory`` has no match."""
        counts, memories, found = {}, {}, []
        memory = {} if memory is None else memory
        for kind in self.use:
            raw, normals, codes = self.sources(source, kind)
            fit_around = self.fit_at_source_point and kind != "point"
            if len(raw) == 0 or len(target.raw[kind] if fit_around else target.points[kind]) == 0:
                counts[kind] = 0
                continue
            moved = transform_points(pose, raw)
            if fit_around:
                ok, on_target, vectors = self._fit_around(kind, moved, target)
                match = np.where(ok, np.arange(len(ok)), -1)  # each source's own fit
            else:
                match, memories[kind] = self._nearest(kind, moved, target, kind in wide, memory.get(kind))
                anchors = target.anchors if (kind == "planar" and self.anchor_at_nearest_point) else target.points
                on_target, vectors = anchors[kind], target.vectors[kind]
            counts[kind] = int(np.count_nonzero(match >= 0))
            found.append((match, raw, normals, codes, on_target, vectors))
        total = sum(counts.values())
        src, tgt, vec, nrm = (np.empty((total, 3)) for _ in range(4))
        types = np.empty(total, dtype=np.int64)
        start = 0
        for match, raw, normals, codes, on_target, vectors in found:
            start = gather_correspondences(match, raw, normals, codes, on_target, vectors, src, tgt, vec, nrm, types,
                                           start)
        return src, tgt, vec, nrm, types, counts, memories

    def _nearest(self, kind: str, moved: np.ndarray, target: FeatureCloud, wide: bool,
                 memory: SearchMemory | None) -> tuple[np.ndarray, SearchMemory]:
        """Each moved source point's nearest target anchor within the kind's radius (-1: none), and
        what the search learnt, for the next round. Rounds move the pose by millimetres, so most
        sources are decided by the last round's ``memory`` without a search, and most others are
        searched only as far as their last match, on the fine voxels; those without one are searched
        across the radius, on the wide voxels if ``wide``."""
        radius = self.radius[kind]
        points = target.anchors[kind]
        if memory is None or memory.anchors is not points or len(memory.match) != len(moved):
            memory = SearchMemory(np.full(len(moved), -2, dtype=np.int64), np.zeros((len(moved), 3)),
                                  np.zeros(len(moved)), points)
        index, voxel = target.anchor_index(kind)
        idx, match, at, bound = nearest_neighbour_remembered(*index, voxel, moved, radius, points, *memory[:3],
                                                             SEARCH_MARGIN, not wide)
        rest = np.flatnonzero(idx == -2)
        if len(rest):
            index, voxel = target.anchor_index(kind, wide=True)
            idx[rest], match[rest], at[rest], bound[rest] = nearest_neighbour_remembered(
                *index, voxel, moved[rest], radius, points, match[rest], at[rest], bound[rest], SEARCH_MARGIN, True)
        return idx, SearchMemory(match, at, bound, points)

    def sources(self, source: FeatureCloud, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A kind's source points, their normals (zero where none) and residual codes; the same in
        every round of a registration, so worked out once per source cloud."""
        key = ("sources", kind, self.planar_residual, self.keep_unfitted_sources)
        if key not in source.derived:
            raw = source.raw[kind]
            normals = source.raw_normals if kind == "planar" else np.zeros_like(raw)
            codes = np.full(len(raw), {"planar": self.planar_residual, "edge": POINT_TO_LINE,
                                       "point": POINT_TO_POINT}[kind], dtype=np.int64)
            if kind == "planar" and self.needs_source_normals:
                fitted = np.isfinite(normals[:, 0])
                if self.keep_unfitted_sources:
                    fallback = PSEUDO_POINT_TO_PLANE if self.planar_residual == PSEUDO_PLANE_TO_PLANE else POINT_TO_PLANE
                    codes[~fitted] = fallback
                else:
                    raw, normals, codes = raw[fitted], normals[fitted], codes[fitted]
            source.derived[key] = (raw, np.nan_to_num(normals), codes)
        return source.derived[key]

    def _fit_around(self, kind: str, moved: np.ndarray, target: FeatureCloud):
        """The reference's association: a plane (line) through the target's nearest planar (edge)
        points of each moved source point. Returns (which sources matched, and for each source its
        target point and normal or direction, read where it matched)."""
        cloud = target.raw[kind]
        k = self.plane_fit[0] if kind == "planar" else self.line_fit[0]
        radius = self.radius[kind]
        table = k_nearest_in_columns(target.raw_columns(kind, radius), moved, k, radius)  # cKDTree's padding
        if kind == "planar":
            _, min_points, min_lines, max_mean = self.plane_fit
            nearest = cloud[np.where(table[:, 0] < len(cloud), table[:, 0], 0)]
            if self.algebraic_planes:
                vectors, points, ok = fit_planes_algebraic(cloud, target.raw_rows[kind], table, min_points, min_lines,
                                                           max_mean, self.anchor_at_nearest_point)
            else:
                vectors, centroids, ok = fit_plane_normals(cloud, target.raw_rows[kind], table, min_points, min_lines,
                                                           max_mean)
                points = nearest if self.anchor_at_nearest_point else centroids
        else:
            _, min_points, min_linearity = self.line_fit
            vectors, points, ok = fit_edge_directions(cloud, table, min_points, min_linearity)
        return ok, points, vectors


def get_registration(config: RegistrationConfig, use: tuple[str, ...]) -> Registration:
    """The registration stage of a configuration, for the feature kinds in ``use``."""
    planar, robust, solver = registration_codes(config.planar_residual, config.robust, config.solver)
    return Registration(
        planar_residual=planar, epsilon=config.epsilon, robust_code=robust, robust_scale=config.robust_scale,
        solver_code=solver, max_iterations=config.max_iterations, inner_iterations=config.inner_iterations,
        rotation_tolerance=config.convergence_rotation, translation_tolerance=config.convergence_translation,
        min_associations=config.min_associations,
        radius={"planar": config.plane_radius, "edge": config.edge_radius, "point": config.max_correspondence_distance},
        use=tuple(use),
        anchor_at_nearest_point=config.plane_anchor == "nearest_point",
        keep_unfitted_sources=config.unfitted_source == "point_to_plane",
        fit_at_source_point=config.fit_at == "source_point",
        algebraic_planes=config.plane_fit == "algebraic",
        plane_fit=(config.plane_neighbours, config.plane_min_points, config.plane_min_lines,
                   config.plane_max_mean_distance),
        line_fit=(config.edge_neighbours, config.edge_min_points, config.edge_min_linearity),
    )
