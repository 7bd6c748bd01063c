"""``lobench odometry``: both pipelines, the trajectory header, and bad input."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import rendered
from lo_core.cli import app
from lo_core.config import PipelineConfig
from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline
from lo_core.metrics import evaluate
from lo_core.odometry import estimate_trajectory
from lo_core.pipeline import LidarOdometry
from lo_core.trajectory_files import read_trajectory

runner = CliRunner()
SHORT = "synthetic_short/indoor_handheld_xt32"


def test_cli_writes_the_same_trajectory_as_the_library(tmp_path):
    out = tmp_path / "run" / "traj.csv"
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(out), "--scans", "6", "--set", "dewarp.method=imu",
                                 "--set", "features.types=[planar]"])
    assert result.exit_code == 0, result.output
    assert "no RTE: the run is shorter than a 10 s window" in result.output and "nan" not in result.output
    traj = read_trajectory(out)
    seq = rendered(SHORT, 110)
    cfg = PipelineConfig.from_overrides(overrides={"dewarp.method": "imu", "features.types": ["planar"]})
    direct = estimate_trajectory(seq, LidarOdometry(cfg, seq), limit=6).trajectory
    np.testing.assert_array_equal(traj.stamps_ns, direct.stamps_ns)
    np.testing.assert_allclose(traj.poses, direct.poses, atol=1e-9)
    header = traj.metadata
    assert header["type"] == "experiment" and header["status"] == "complete"
    assert header["pipeline"] == "lo_core" and header["sequence_length"] == 6
    params = header["pipeline_params"]
    assert params["dewarp"]["method"] == "imu" and params["features"]["types"] == ["planar"]
    lobench = params["lobench"]
    assert {"version", "scan_median_ms", "scan_p95_ms", "failed_scans", "sequence_digest"} <= set(lobench)
    assert header["total_elapsed"] > 0 and 0 < lobench["scan_median_ms"] <= lobench["scan_p95_ms"]


def test_kiss_icp_baseline_runs_on_the_same_sequence(tmp_path):
    seq = rendered(SHORT, 110)
    run = estimate_trajectory(seq, KissIcpPipeline(seq.lidar, KissIcpConfig(), threads=1), limit=20)
    assert run.failed_scans == 0 and len(run.trajectory) == 20
    metrics = evaluate(run.trajectory, seq.ground_truth(), window="1")
    assert metrics["matched_poses"] == 20
    assert metrics["rte_trans_m"] < 0.2  # it tracks (scan-to-map, 12 cm steps)
    deskewed = KissIcpPipeline(seq.lidar, KissIcpConfig(deskew=True), threads=1)
    assert deskewed.pose_offset_s == pytest.approx(seq.lidar.sweep_seconds)


def test_console_script_runs_kiss_icp_and_prints_json(tmp_path):
    out = tmp_path / "kiss.csv"
    done = subprocess.run(["lobench", "odometry", SHORT, "--pipeline", "kiss_icp", "--scans", "5", "--out", str(out),
                           "--json"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["failed_scans"] == 0 and summary["matched_poses"] == 5
    assert read_trajectory(out).metadata["pipeline"] == "kiss_icp"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "registration.epsilon=2"], "registration.epsilon"),
        (["--set", "registration.nope=1"], "registration.nope"),
        (["--set", "nonsense"], "expected key=value"),
        (["--pipeline", "loam"], "unknown pipeline 'loam' (did you mean evalio/loam?); registered: lo_core"),
            (["--pipeline", "kiss_icp", "--set", "deskew=maybe"], "kiss_icp configuration field deskew"),
            (["--pipeline", "kiss_icp", "--preset", "reference_loam"], "kiss_icp's presets are none"),
    ],
)
def test_bad_options_name_the_field_and_write_nothing(tmp_path, args, message):
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(out), "--scans", "2", *args])
    assert result.exit_code == 2
    assert message in result.output
    assert not out.exists()


def test_unknown_sequence_lists_known_ones(tmp_path):
    result = runner.invoke(app, ["odometry", "synthetic/nope", "--out", str(tmp_path / "t.csv")])
    assert result.exit_code == 2 and "synthetic/campus_handheld_os1_64" in result.output


def test_config_file_is_read(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("registration:\n  planar_residual: plane_to_plane\nfeatures:\n  types: [planar]\n")
    out = tmp_path / "t.csv"
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(out), "--scans", "3", "--config", str(cfg)])
    assert result.exit_code == 0, result.output
    assert read_trajectory(out).metadata["pipeline_params"]["registration"]["planar_residual"] == "plane_to_plane"
    cfg.write_text("registration: [1, 2]\n")
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(tmp_path / "u.csv"), "--config", str(cfg)])
    assert result.exit_code == 2 and "registration" in result.output


# ------------------------------------------------------------------ other sources: bags


BAG_SOURCE = "synthetic_short/campus_handheld_os1_64"  # its ranges are the bag reader's defaults


def _quantised_like_the_bag(seq):
    """``seq`` with float32 points and whole-nanosecond times, as the Ouster layout stores them."""
    from dataclasses import replace

    class Quantised(type(seq)):
        def __init__(self):
            self.__dict__.update(seq.__dict__)
            self._scans = [replace(s, points=s.points.astype(np.float32).astype(np.float64),
                                   t=np.round(s.t * 1e9) / 1e9) for s in seq._scans]

    return Quantised()


def test_odometry_on_a_simulated_bag_matches_the_in_memory_sequence(tmp_path):
    from lo_core.sources.bag_writer import write_bag
    from lo_core.sources.rosbag import RosbagSequence

    seq = rendered(BAG_SOURCE, 20)
    bag = write_bag(seq, tmp_path / "bag", storage="mcap")
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(bag), "--out", str(out)])
    assert result.exit_code == 0, result.output
    traj = read_trajectory(out)
    direct = estimate_trajectory(seq, LidarOdometry(PipelineConfig(), seq)).trajectory
    np.testing.assert_array_equal(traj.stamps_ns, direct.stamps_ns)
    np.testing.assert_allclose(traj.poses, direct.poses, atol=1e-3)  # float32 points move poses by ~1e-4 m
    quantised = _quantised_like_the_bag(seq)
    same_data = estimate_trajectory(quantised, LidarOdometry(PipelineConfig(), quantised)).trajectory
    np.testing.assert_allclose(traj.poses, same_data.poses, atol=1e-8)  # nothing else is lost
    lobench = traj.metadata["pipeline_params"]["lobench"]
    assert lobench["sequence_digest"] == RosbagSequence(bag).digest()
    assert lobench["source_notes"]["extrinsic"] == "from /tf_static (os_imu -> os_lidar)"


def _bad_bag(tmp_path, problem):
    """A small VLP-16 bag with one problem, and a ground-truth file for it."""
    from test_rosbag import RawBag, packed, xyz

    from lo_core.trajectory_files import write_trajectory

    source = rendered("synthetic_short/forest_trail_atv_vlp16", 2)
    scans = list(source.scans())
    gt = tmp_path / "gt.csv"
    write_trajectory(source.source.ground_truth(), gt, format="evalio")
    stamps = [0, 100, 200, 300, 400, 500, 450, 600] if problem == "backwards" else [0, 100, 200]
    with RawBag(tmp_path / "bag", "sqlite3") as bag:
        for k, ms in enumerate(stamps):
            scan = scans[k % 2]
            fields = xyz(scan)[:2] if problem == "no_z" else xyz(scan)
            ring = [] if problem == "no_ring" else [("ring", "u2", scan.row)]
            cloud = packed(scan, [*fields, *ring, ("t", "u4", np.round(scan.t * 1e9))])
            start = scans[0].stamp_ns
            bag.cloud("/points", start + ms * 1_000_000, cloud, 1, len(cloud), record_ns=start + k * 100_000_000)
    return bag.path, gt


@pytest.mark.parametrize(
    "problem, args, message",
    [
        ("backwards", [], r"bag: topic /points, message 6: stamp \d+ ns is not after the previous"),
        ("no_z", [], "bag: topic /points, message 0: PointCloud2 has no z field; fields present: x, y, ring, t"),
        ("none", ["--lidar-topic", "/os/points"], "no topic '/os/points'; topics present: /points "
                                                  r"\(sensor_msgs/msg/PointCloud2, 3 messages\)"),
        ("none", ["--imu-T-lidar", "1,2,3"], "expected 16 numbers"),
        ("none", ["--imu-T-lidar", "0,0,0,0,0,0,2"], "quaternion qx,qy,qz,qw has norm 2"),
        ("none", ["--stamp-at", "middle"], "--stamp-at must be 'start' or 'end'"),
        ("no_ring", [], r"unorganised cloud without a ring field .*; give the number of beams \(--lidar-rows N\)"),
        ("no_ring", ["--sensor", "vlp-16"], "--sensor 'vlp-16': not a sensor preset; presets: os0_128"),
        ("no_gt", [], "bag has no ground truth, but the configuration reads it: initialization.method = ground_truth"),
        ("no_gt", ["--preset", "odometry", "--set", "dewarp.method=imu"],
         "reads it: dewarp.imu_states = ground_truth_graph"),
    ],
)
def test_bad_bags_fail_with_one_clear_error_and_write_nothing(tmp_path, problem, args, message):
    import re

    bag, gt = _bad_bag(tmp_path, problem)
    out = tmp_path / "run" / "traj.csv"
    gt_args = [] if problem == "no_gt" else ["--gt", str(gt)]
    result = runner.invoke(app, ["odometry", str(bag), "--out", str(out), *gt_args, *args])
    assert result.exit_code == 2, result.output
    assert re.search(message, result.output), result.output
    assert result.output.count("error:") == 1
    assert not out.exists()


@pytest.mark.parametrize("flag", [["--lidar-rows", "16"], ["--sensor", "vlp16"]])
def test_a_bag_without_rings_runs_once_told_the_sensor(tmp_path, flag):
    bag, gt = _bad_bag(tmp_path, "no_ring")
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(bag), "--out", str(out), "--gt", str(gt), *flag, "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["failed_scans"] == 0


def test_a_bag_without_ground_truth_runs_without_oracles_and_skips_the_metrics(tmp_path):
    from lo_core.sources.bag_writer import write_bag
    from lo_core.trajectory_files import read_trajectory

    bag = write_bag(rendered(BAG_SOURCE, 20), tmp_path / "bag", storage="ros1", limit=12)
    (bag / "ground_truth.csv").unlink()
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(bag), "--out", str(out), "--preset", "odometry"])
    assert result.exit_code == 0, result.output
    assert "no ground truth: metrics skipped" in result.output
    trajectory = read_trajectory(out)
    assert len(trajectory) == 12
    assert "first_imu_T_imu" in trajectory.metadata["pipeline_params"]["lobench"]["pose_frame"]
    assert np.allclose(trajectory.poses[0], np.eye(4))  # the world is the first scan's IMU frame
    assert np.linalg.norm(trajectory.poses[-1][:3, 3]) > 0.1  # and it moved


def test_truncated_bag_names_the_file(tmp_path):
    from lo_core.sources.bag_writer import write_bag

    bag = write_bag(rendered(BAG_SOURCE, 20), tmp_path / "bag", storage="ros1", limit=2)
    data = bag / "recording.bag"
    with open(data, "r+b") as f:
        f.truncate(data.stat().st_size - 1000)
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(bag), "--out", str(out)])
    assert result.exit_code == 2 and f"error: {data}: cannot read the bag" in result.output
    assert not out.exists()


def test_options_that_do_not_apply_to_a_catalogue_name(tmp_path):
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(tmp_path / "t.csv"), "--lidar-topic", "/points"])
    assert result.exit_code == 2 and "--lidar-topic do(es) not apply to a catalogue sequence" in result.output
    result = runner.invoke(app, ["odometry", str(tmp_path / "missing.bag"), "--out", str(tmp_path / "t.csv")])
    assert result.exit_code == 2 and "missing.bag: no such file or directory" in result.output


@pytest.mark.parametrize("kind", ["lobench folder", "folder of scans"])
def test_odometry_on_folders(tmp_path, kind):
    from lo_core.sources.lobench_folder import write_folder
    from lo_core.sources.scan_folder_writer import write_scan_folder

    seq = rendered(BAG_SOURCE, 20)
    folder = (write_folder(seq, tmp_path / "f", limit=3) if kind == "lobench folder"
              else write_scan_folder(seq, tmp_path / "f", format="pcd", limit=3))
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    traj = read_trajectory(out)
    np.testing.assert_array_equal(traj.stamps_ns, seq.ground_truth().stamps_ns[:3])
    if kind == "folder of scans":
        result = runner.invoke(app, ["odometry", str(folder), "--out", str(out), "--lidar-topic", "/x"])
        assert result.exit_code == 2 and "--lidar-topic do(es) not apply to a folder of scans" in result.output


def test_scans_out_of_time_order_fail_before_the_scan_is_computed(tmp_path):
    """They were noticed only when the trajectory was written, after every scan, as a traceback."""
    from lo_core.odometry import ScanOrderError
    from lo_core.sources.lobench_folder import FolderSequence, write_folder

    folder = write_folder(rendered(BAG_SOURCE, 20), tmp_path / "f", limit=5)
    scan_file = sorted((folder / "scans").glob("*.npz"))[3]
    arrays = dict(np.load(scan_file))
    arrays["stamp_ns"] = np.int64(arrays["stamp_ns"] - 250_000_000)  # 50 ms before scan 3
    np.savez(scan_file, **arrays)
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(folder), "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert "scan 4 is stamped" in result.output and "not after scan 3" in result.output
    assert "Traceback" not in result.output and not out.exists()
    sequence = FolderSequence(folder)
    computed = []
    with pytest.raises(ScanOrderError):
        estimate_trajectory(sequence, LidarOdometry(PipelineConfig(), sequence), progress=lambda k, n: computed.append(k))
    assert computed == [1, 2, 3]
