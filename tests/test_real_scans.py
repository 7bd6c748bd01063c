"""Real scans (tests/data/small_gicp): lo_core registers a real pair, and ring-free clouds open."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lo_core.config import PipelineConfig
from lo_core.pipeline import LidarOdometry
from lo_core.se3 import se3_log
from lo_core.source_resolver import SourceError, open_source
from lo_core.sources.scan_folder import ScanFolderSequence
from lo_core.sources.scan_folder_files import ScanFolderError

DATA = Path(__file__).parent / "data" / "small_gicp"


def registered_pose(sequence, curvature: str) -> np.ndarray:
    config = PipelineConfig.from_overrides({"initialization": {"method": "identity"}},
                                           {"features.curvature": curvature})
    odometry = LidarOdometry(config, sequence)
    target, source = sequence.scans()
    odometry.process(target)
    pose, report = odometry.process(source)
    assert report.ok, report.reason
    return pose


@pytest.mark.parametrize("curvature, max_mm, max_deg", [("loam", 40.0, 0.5), ("nn_eigen", 50.0, 1.5)])
def test_a_real_pair_registers_to_its_reference_transform_from_identity(pair_folder, curvature, max_mm, max_deg):
    # kiss-icp 1.3.0 on the same pair: 58 mm, 0.14 deg (docs/benchmarks.md, "Real scans")
    reference = np.loadtxt(DATA / "T_target_source.txt")
    assert np.linalg.norm(reference[:3, 3]) > 0.45  # identity is half a metre off
    error = se3_log(np.linalg.inv(reference) @ registered_pose(ScanFolderSequence(pair_folder), curvature))
    assert np.linalg.norm(error[:3]) * 1000 < max_mm
    assert np.degrees(np.linalg.norm(error[3:])) < max_deg


def test_rings_of_a_real_cloud_without_a_ring_field_come_from_its_elevations(pair_folder):
    inferred = ScanFolderSequence(pair_folder)
    assert inferred.lidar.rows == 32 and "32 rows from the beams seen" in inferred.source_notes()["lidar_params"]
    given = open_source(pair_folder, lidar_rows=32)
    assert "32 rows given" in given.source_notes()["lidar_params"]
    assert np.array_equal(next(inferred.scans()).row, next(given.scans()).row)
    from_preset = open_source(pair_folder, sensor="os1_64")
    assert from_preset.lidar.rows == 64 and from_preset.source_notes()["lidar_params"] == "given"


def test_a_cloud_without_distinct_beams_asks_for_the_beam_count_and_runs_with_it(tmp_path):
    # a non-repetitive scanner's sweep: elevations fill the field of view, no beams to find
    rng = np.random.default_rng(0)
    azimuth, elevation = rng.uniform(-np.pi, np.pi, 20000), rng.uniform(-0.3, 0.3, 20000)
    distance = rng.uniform(5.0, 30.0, 20000)
    xyz = np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                           np.sin(elevation)]) * distance[:, None]
    for k in range(2):
        np.column_stack([xyz, np.zeros(len(xyz))]).astype(np.float32).tofile(tmp_path / f"{k:06d}.bin")
    (tmp_path / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(ScanFolderError, match=r"no distinct beams .* \(--lidar-rows N\) or the sensor \(--sensor NAME\)"):
        open_source(tmp_path)
    sequence = open_source(tmp_path, lidar_rows=16)
    assert sequence.lidar.rows == 16
    assert len(np.unique(next(sequence.scans()).row)) == 16
    with pytest.raises(SourceError, match="not both"):
        open_source(tmp_path, lidar_rows=16, sensor="vlp16")
    with pytest.raises(SourceError, match="not a sensor preset; presets: os0_128"):
        open_source(tmp_path, sensor="hdl64")


def test_lobench_odometry_on_real_scans_without_ground_truth(pair_folder, tmp_path):
    from typer.testing import CliRunner

    from lo_core.cli import app
    from lo_core.trajectory_files import read_trajectory

    out = tmp_path / "traj.csv"
    # the pair is not a recording (0.5 m apart, already deskewed): no dewarping
    result = CliRunner().invoke(app, ["odometry", str(pair_folder), "--out", str(out), "--preset", "odometry",
                                      "--set", "dewarp.method=none"])
    assert result.exit_code == 0, result.output
    assert "no ground truth: metrics skipped" in result.output
    poses = read_trajectory(out).poses  # world_T_imu; imu_T_lidar is the identity for a folder
    error = se3_log(np.linalg.inv(np.loadtxt(DATA / "T_target_source.txt")) @ poses[1])
    assert np.linalg.norm(error[:3]) < 0.05
