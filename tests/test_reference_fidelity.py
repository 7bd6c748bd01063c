"""lo_core's reference preset against the paper's own LOAM, compiled (evalio's ``loam``), on the same scans.

The evalio extra is a test dependency, so these run in CI; without it they skip and say why.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import rendered
from lo_core.config import PipelineConfig
from lo_core.evalio_pipeline import dense_grid
from lo_core.pipeline import LidarOdometry
from lo_core.presets import load_preset

CV_FROM_ESTIMATE = {"initialization.method": "constant_velocity", "initialization.velocity_source": "estimate"}
#: evalio loam as the paper ran it (bench/reference_crosscheck.py explains each value)
PAPER_LOAM = {
    "num_local_map_scans": 1, "neighbor_points": 4, "max_edge_feats_per_sector": 10, "edge_feat_threshold": 50.0,
    "occlusion_thresh": 0.9, "parallel_thresh": 0.01, "rotation_convergence_thresh": 1e-3,
    "position_convergence_thresh": 1e-2, "max_edge_neighbor_dist": 1.0, "min_line_condition_number": 10.0,
    "max_plane_neighbor_dist": 2.0, "max_avg_point_plane_dist": 0.1,
}


def test_dense_grid_puts_each_point_at_row_times_columns_plus_column():
    seq = rendered("synthetic_short/forest_trail_atv_vlp16", 2)
    scan = seq._scans[0]
    grid = dense_grid(scan, seq.lidar.rows, seq.lidar.columns)
    assert grid.shape == (seq.lidar.rows * seq.lidar.columns,)
    xyz = np.stack([grid["x"], grid["y"], grid["z"]], axis=1)
    for k in (0, len(scan.points) // 2, len(scan.points) - 1):
        at = scan.row[k] * seq.lidar.columns + scan.col[k]
        np.testing.assert_array_equal(xyz[at], scan.points[k])
        assert grid["t"][at] == scan.t[k] and grid["ring"][at] == scan.row[k]
    assert (np.abs(xyz).sum(axis=1) > 0).sum() == len(scan.points)  # the rest are the zeros of no return
    assert (grid["ring"] == np.repeat(np.arange(seq.lidar.rows), seq.lidar.columns)).all()


def test_evalio_receives_the_scan_as_given():
    """What evalio reads out of the buffer: each point's position, time since the stamp and row, in order."""
    seq = rendered("synthetic_short/forest_trail_atv_vlp16", 2)
    scan = seq._scans[0]
    measurement = _evalio_loam(seq, {}).measurement(scan)
    points = measurement.points
    assert len(points) == seq.lidar.rows * seq.lidar.columns
    for k in (0, len(scan.points) // 2, len(scan.points) - 1):
        p = points[int(scan.row[k]) * seq.lidar.columns + int(scan.col[k])]
        np.testing.assert_allclose([p.x, p.y, p.z], scan.points[k], atol=0)
        assert abs(p.t.to_sec() - scan.t[k]) < 1e-9 and p.row == scan.row[k] and p.col == scan.col[k]
    assert measurement.stamp.to_nsec() == scan.stamp_ns


def _evalio_loam(seq, params):
    pytest.importorskip("evalio.pipelines", reason="the compiled reference needs the evalio extra (pip install 'lo-bench[evalio]')")
    from lo_core.evalio_pipeline import EvalioPipeline, evalio_kit

    return EvalioPipeline("loam", params, *evalio_kit(seq))


def test_an_unknown_evalio_parameter_is_refused_by_name():
    seq = rendered("synthetic_short/forest_trail_atv_vlp16", 2)
    with pytest.raises(ValueError, match="evalio/loam: unknown parameter.*not_a_param.*num_local_map_scans"):
        _evalio_loam(seq, {"not_a_param": 1})


def _shared(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of the points of ``a`` that are also in ``b``."""
    return float(np.mean(cKDTree(b).query(a)[0] < 1e-6))


@pytest.mark.parametrize("name", ["synthetic_short/campus_handheld_os1_64", "synthetic_short/forest_trail_atv_vlp16"])
def test_the_preset_extracts_the_features_the_reference_extracts(name):
    seq = rendered(name, 2)
    loam = _evalio_loam(seq, PAPER_LOAM)
    from evalio._cpp.types import VisOption  # evalio's Python types do not re-export it

    loam._pipeline.set_visualizing({VisOption.FEATURES})
    preset = LidarOdometry(PipelineConfig.from_overrides(load_preset("reference_loam")), seq)
    default = LidarOdometry(PipelineConfig(), seq)
    for scan in seq.scans():
        loam.process(scan)
        theirs = loam._pipeline.saved_features()[-1][1]
        ours, plain = preset.features(scan, scan.points), default.features(scan, scan.points)
        for kind in ("planar", "edge"):
            ref = np.array([[p.x, p.y, p.z] for p in theirs[kind]])
            assert _shared(ours.raw[kind], ref) > 0.95 and _shared(ref, ours.raw[kind]) > 0.95, kind
            assert _shared(ref, plain.raw[kind]) < 0.9, kind  # lo_core's own defaults differ: the preset matters


def test_set_to_evalios_loam_lo_core_follows_its_trajectory():
    """The implementation check: the preset with evalio's upstream LOAM's planes (least-squares
    planes, no scan-line guard; the paper ran a fork that differs there) and constant velocity
    from its own estimate, scan-to-scan, on the same 50 scans as the compiled code (RTE over 2 s: 30 windows)."""
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory

    seq = rendered("synthetic_short/forest_trail_atv_vlp16", 50)
    loam = _evalio_loam(seq, PAPER_LOAM)
    config = PipelineConfig.from_overrides(load_preset("reference_loam"), {
        **CV_FROM_ESTIMATE, "registration.plane_anchor": "fit", "registration.plane_min_lines": 1})
    runs = {name: estimate_trajectory(seq, pipeline) for name, pipeline in
            (("loam", loam), ("lo_core", LidarOdometry(config, seq)))}
    steps = {name: np.linalg.inv(r.trajectory.poses[:-1]) @ r.trajectory.poses[1:] for name, r in runs.items()}
    gap = np.linalg.norm((np.linalg.inv(steps["loam"]) @ steps["lo_core"])[:, :3, 3], axis=1)
    assert np.median(gap) < 0.005, np.median(gap)  # against steps of ~0.35 m
    rte = {name: evaluate(r.trajectory, seq.ground_truth(), window="2s")["rte_trans_m"] for name, r in runs.items()}
    assert abs(rte["lo_core"] / rte["loam"] - 1.0) < 0.15, rte
