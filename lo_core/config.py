"""The one typed configuration of the LO pipeline: every field is an ablation axis.

Defaults are the paper's base case (no dewarping, ground-truth initialization,
planar + edge features, point-to-plane) with the reference implementation's
parameters (rpl-cmu/lidar-evaluations and its LOAM fork; ``docs/reference-fidelity.md``
says where each comes from). A configuration serialises to canonical JSON
(:meth:`PipelineConfig.canonical_json`); runs are keyed by the service from it
and everything else a result depends on (``service.ablation.run_key``).
"""

from __future__ import annotations

import json
import math
from enum import Enum
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


M = TypeVar("M", bound=BaseModel)


class _Strict(BaseModel):
    # no NaN or infinity: JSON has neither, so two configurations would share one run key
    model_config = ConfigDict(extra="forbid", frozen=True, use_enum_values=True, validate_default=True,
                              allow_inf_nan=False)


class Motion(str, Enum):
    """Where a constant-velocity model takes its velocity from."""

    estimate = "estimate"  # the previous estimated step: what a real pipeline does
    ground_truth = "ground_truth"  # the paper's oracle: the previous ground-truth step


class DewarpMethod(str, Enum):
    none = "none"
    constant_velocity = "constant_velocity"
    imu = "imu"


class FirstStep(str, Enum):
    """The guess before any step has been estimated (lo_core/first_step.py)."""

    identity = "identity"
    correlative_search = "correlative_search"


class InitMethod(str, Enum):
    identity = "identity"
    constant_velocity = "constant_velocity"
    imu = "imu"
    ground_truth = "ground_truth"
    none = "none"  # report the initial guess of `guess` with no optimization


class Curvature(str, Enum):
    loam = "loam"
    scanline_eigen = "scanline_eigen"
    nn_eigen = "nn_eigen"


class FeatureType(str, Enum):
    planar = "planar"
    edge = "edge"
    point = "point"


_FEATURE_ORDER = {t: i for i, t in enumerate(FeatureType)}


class PlanarResidual(str, Enum):
    point_to_plane = "point_to_plane"
    pseudo_point_to_plane = "pseudo_point_to_plane"
    plane_to_plane = "plane_to_plane"
    pseudo_plane_to_plane = "pseudo_plane_to_plane"


class RobustKernel(str, Enum):
    none = "none"
    huber = "huber"
    cauchy = "cauchy"
    geman_mcclure = "geman_mcclure"


class Solver(str, Enum):
    gauss_newton = "gauss_newton"
    levenberg_marquardt = "levenberg_marquardt"


class PlaneAnchor(str, Enum):
    """Where a planar residual measures from on the target plane."""

    fit = "fit"  # the plane fitted to the target's neighbourhood (its centroid): lo_core's default
    nearest_point = "nearest_point"  # the nearest target planar point, with the fit's normal: the reference


class UnfittedSource(str, Enum):
    """What plane-to-plane does with a source point whose own plane fit failed."""

    skip = "skip"  # drop the point: the reference
    point_to_plane = "point_to_plane"  # keep it with the target normal alone


class FitAt(str, Enum):
    """Where the target plane or line of a match is fitted."""

    target_feature = "target_feature"  # once per target feature, around it: lo_core's default, faster
    source_point = "source_point"  # every round, around the moved source point: the reference


class PlaneFit(str, Enum):
    """How a plane is fitted to neighbouring planar points."""

    pca = "pca"  # total least squares: smallest-eigenvalue direction, guard on the mean |distance|
    # the reference's fitPlane: least squares of p . a = 1, guard on the signed mean offset from the
    # plane (only with fit_at: source_point); plane_anchor nearest_point moves it through the nearest point
    algebraic = "algebraic"


class Target(str, Enum):
    """What a scan is registered to."""

    previous_scan = "previous_scan"  # scan-to-scan: the paper's experiments
    local_map = "local_map"  # the features of the last ``local_map_scans`` registered scans


class ImuIntegration(str, Enum):
    """How IMU samples are integrated between two instants."""

    exact = "exact"  # the whole span, samples interpolated at its ends (trapezoidal)
    # the reference's integrate_along_lidarscans: each sample held back to the previous one, up to
    # the last sample before the end, so the last IMU period of every span is never integrated
    reference = "reference"


class ImuStatesSource(str, Enum):
    """Where IMU integration takes its velocity and biases from."""

    # the paper's oracle: a gtsam graph of IMU factors with every ground-truth pose as a prior
    ground_truth_graph = "ground_truth_graph"
    # no oracle: a sliding-window gtsam graph of IMU factors with the odometry's own poses as priors
    odometry_window = "odometry_window"


class PreprocessConfig(_Strict):
    min_range: float | None = Field(None, ge=0.0, description="metres; None uses the sensor's")
    max_range: float | None = Field(None, gt=0.0, description="metres; None uses the sensor's")
    parallel_threshold: float = Field(0.01, ge=0.0, description="LOAM: reject beams nearly parallel to the surface")
    occlusion_threshold: float = Field(0.9, ge=0.0, description="LOAM: reject points at occlusion boundaries")
    parallel_at_jumps: bool = Field(True, description="apply the parallel test at a range jump too (reference: no)")


class FeatureConfig(_Strict):
    types: tuple[FeatureType, ...] = (FeatureType.planar, FeatureType.edge)
    all_points: bool = Field(False, description="point features from every valid point, not feature locations")
    curvature: Curvature = Curvature.loam
    neighbours: int = Field(4, ge=1, le=20, description="points each side on the scan line")
    suppression: int | None = Field(None, ge=0, le=20, description="points each side a pick makes unavailable; "
                                    "None: neighbours (reference: neighbours - 1)")
    max_column_gap: int = Field(2, ge=1, le=1_000_000, description="missing columns a scan line bridges; 1 bridges "
                                "none, so a missing return rejects its neighbours (the reference)")
    sectors: int = Field(6, ge=1, le=64)
    max_edge: int = Field(10, ge=0)
    max_planar: int = Field(50, ge=0)
    max_point: int = Field(50, ge=0)
    #: None: the curvature method's default (LOAM: 50 and 1.0, the reference values)
    edge_threshold: float | None = Field(None, ge=0.0)
    planar_threshold: float | None = Field(None, ge=0.0)

    @field_validator("types")
    @classmethod
    def _non_empty_unique(cls, v):
        if not v:
            raise ValueError("at least one feature type is required")
        if len(set(v)) != len(v):
            raise ValueError("feature types must be unique")
        return tuple(sorted(v, key=lambda t: _FEATURE_ORDER[FeatureType(t)]))


class RegistrationConfig(_Strict):
    planar_residual: PlanarResidual = PlanarResidual.point_to_plane
    epsilon: float = Field(0.0, ge=0.0, le=1.0, description="weight of the pseudo residuals' extra directions")
    # Cauchy(0.05 m), not the reference's Huber(1.0): on the synthetic twins a 1 m
    # Huber scale lets wrong-surface matches bias each step (indoor drift ~10%),
    # and a redescending kernel fails from identity initialization; see docs/benchmarks.md.
    robust: RobustKernel = RobustKernel.cauchy
    robust_scale: float = Field(0.05, gt=0.0, description="m")
    solver: Solver = Solver.gauss_newton
    max_iterations: int = Field(20, ge=1, le=1000, description="association rounds")
    inner_iterations: int = Field(1, ge=1, le=100, description="solver steps per association round (reference: 4)")
    convergence_rotation: float = Field(1e-3, gt=0.0, description="rad")
    convergence_translation: float = Field(1e-2, gt=0.0, description="m")
    min_associations: int = Field(100, ge=6)
    max_correspondence_distance: float = Field(2.0, gt=0.0, description="m, for point matches")
    plane_radius: float = Field(2.0, gt=0.0, description="m, for planar matches and plane fits")
    edge_radius: float = Field(1.0, gt=0.0, description="m, for edge matches and line fits")
    plane_anchor: PlaneAnchor = PlaneAnchor.fit
    unfitted_source: UnfittedSource = UnfittedSource.skip
    target: Target = Target.previous_scan
    local_map_scans: int = Field(3, ge=1, le=100, description="scans in the local map (target: local_map)")
    fit_at: FitAt = FitAt.target_feature
    plane_fit: PlaneFit = PlaneFit.pca
    plane_neighbours: int = Field(5, ge=3, le=50, description="nearest planar points a plane is fitted to")
    plane_min_points: int = Field(5, ge=3, le=50, description="of those, found within plane_radius (reference: 4)")
    plane_min_lines: int = Field(2, ge=1, le=10, description="scan lines a plane's points must span")
    # A sparse LiDAR's far ground ring: a point's nearest planar points all lie on its own line, so
    # its plane fails the lines test and nothing holds z and pitch (docs/benchmarks.md, the 32-beam
    # parking lot). Zhang and Singh's LOAM takes a plane's third point from the next scan line.
    plane_other_lines: int = Field(0, ge=0, le=10, description="of the plane_neighbours, at least this many "
                                   "are the nearest planar points on other scan lines than the feature's "
                                   "(0: the nearest only, as the reference)")
    plane_max_mean_distance: float = Field(0.1, gt=0.0, description="m, mean point-to-plane distance of a fit")
    edge_neighbours: int = Field(5, ge=2, le=50, description="nearest edge points a line is fitted to")
    edge_min_points: int = Field(3, ge=2, le=50, description="of those, found within edge_radius")
    edge_min_linearity: float = Field(3.0, ge=0.0, description="largest / middle eigenvalue of a line fit "
                                      "(reference: 0, its condition-number guard never rejects)")

    @model_validator(mode="after")
    def _algebraic_fits_at_source_points(self) -> RegistrationConfig:
        if self.plane_fit == "algebraic" and self.fit_at != "source_point":
            raise ValueError("plane_fit 'algebraic' fits around source points: set fit_at to 'source_point'")
        return self

    @model_validator(mode="after")
    def _other_lines_among_the_neighbours(self) -> RegistrationConfig:
        if self.plane_other_lines >= self.plane_neighbours:
            raise ValueError(f"plane_other_lines ({self.plane_other_lines}) must be below plane_neighbours "
                             f"({self.plane_neighbours}): the feature itself is the nearest")
        if self.plane_other_lines and self.fit_at == "source_point":
            raise ValueError("plane_other_lines applies to planes fitted at target features: set fit_at to "
                             "'target_feature' or plane_other_lines to 0")
        if self.plane_other_lines and not math.isfinite(self.plane_radius):
            raise ValueError("plane_other_lines needs a finite plane_radius")
        return self


def _window_needs_own_poses(section: M) -> M:
    """A dewarping or initialization section's check (each reads only its own fields, so a grid validates
    it once per distinct section: ``service.configurations``)."""
    if section.imu_states == "odometry_window" and section.velocity_source != "estimate":
        raise ValueError("imu_states 'odometry_window' integrates from the odometry's own poses: "
                         "set velocity_source to 'estimate'")
    return section


class DewarpConfig(_Strict):
    method: DewarpMethod = DewarpMethod.none
    velocity_source: Motion = Motion.ground_truth
    imu_integration: ImuIntegration = ImuIntegration.exact
    imu_states: ImuStatesSource = Field(ImuStatesSource.ground_truth_graph, description="IMU dewarping: velocity and "
                                        "biases from the graph fitted to ground truth, or from the odometry's own poses")
    # Scan-to-scan, dewarping with the previous estimated step feeds each step's error into the
    # next two with opposite signs (the target was dewarped with the older error): a mode that
    # alternates and never decays. Dewarping again with the scan's own estimated step and
    # registering again damps it (docs/benchmarks.md, "Constant-velocity dewarping").
    refinements: int = Field(1, ge=0, le=5, description="with constant velocity from the estimate (and while an "
                             "IMU window is not solved yet): dewarp again with this scan's own estimated step, and "
                             "register again, this many times")

    _own_poses = model_validator(mode="after")(_window_needs_own_poses)


class InitializationConfig(_Strict):
    method: InitMethod = InitMethod.ground_truth
    velocity_source: Motion = Motion.ground_truth
    #: with method "none", the guess that is reported as the estimate
    guess: InitMethod = InitMethod.constant_velocity
    imu_integration: ImuIntegration = ImuIntegration.exact
    imu_states: ImuStatesSource = Field(ImuStatesSource.ground_truth_graph, description="IMU initialization: "
                                        "velocity and biases from the graph fitted to ground truth, or from the "
                                        "odometry's own poses")
    # A recording that starts at speed: from identity the first registration can settle near zero
    # motion in a scene that looks alike along it, and constant velocity repeats that step.
    first_step: FirstStep = Field(FirstStep.identity, description="constant velocity or IMU from the estimate, "
                                  "before a step is estimated: identity, or a correlative search over motions")
    first_step_reach: float = Field(2.5, gt=0.0, le=10.0, description="m, correlative search: translations "
                                    "along x and y up to this (2.5 m: 25 m/s at 10 Hz)")
    first_step_yaw_reach: float = Field(8.0, gt=0.0, le=45.0, description="deg, correlative search: turns "
                                        "about z up to this")
    first_step_min_height: float = Field(-1.0, description="m in the LiDAR frame, correlative search: lower "
                                         "points (the ground, alike after any shift along it) are left out")

    @property
    def effective_method(self) -> str:
        """The motion model that makes the guess (with method ``none``, ``guess``'s)."""
        return self.guess if self.method == "none" else self.method

    _own_poses = model_validator(mode="after")(_window_needs_own_poses)


class PipelineConfig(_Strict):
    preprocess: PreprocessConfig = PreprocessConfig()
    features: FeatureConfig = FeatureConfig()
    registration: RegistrationConfig = RegistrationConfig()
    dewarp: DewarpConfig = DewarpConfig()
    initialization: InitializationConfig = InitializationConfig()

    def oracle_fields(self) -> list[str]:
        """``field = value`` for every choice that reads ground truth while the pipeline runs."""
        out = []
        init, dewarp = self.initialization, self.dewarp
        method = init.effective_method
        if method == "ground_truth":
            out.append(f"initialization.{'guess' if init.method == 'none' else 'method'} = ground_truth")
        if method in ("constant_velocity", "imu") and init.velocity_source == "ground_truth":
            out.append("initialization.velocity_source = ground_truth")
        if method == "imu" and init.imu_states == "ground_truth_graph":
            out.append("initialization.imu_states = ground_truth_graph")
        if dewarp.method != "none" and dewarp.velocity_source == "ground_truth":
            out.append("dewarp.velocity_source = ground_truth")
        if dewarp.method == "imu" and dewarp.imu_states == "ground_truth_graph":
            out.append("dewarp.imu_states = ground_truth_graph")
        return out

    def canonical_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_overrides(cls, base: dict[str, Any] | None = None, overrides: dict[str, Any] | None = None) -> PipelineConfig:
        return config_from_overrides(cls, base, overrides)


def config_from_overrides(model: type[M], base: dict[str, Any] | None = None,
                          overrides: dict[str, Any] | None = None) -> M:
    """A configuration of ``model`` from a (partial, nested) dict plus dotted-key overrides
    such as ``{"registration.epsilon": 0.1}``."""
    data = _nested_copy(base or {})
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                raise ValueError(f"{dotted}: {key!r} is not a section")
            node = child
        node[leaf] = value
    return model.model_validate(data)


def _nested_copy(d: dict) -> dict:
    return {k: _nested_copy(v) if isinstance(v, dict) else v for k, v in d.items()}
