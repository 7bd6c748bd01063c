"""``lobench simulate`` / ``lobench datasets`` and the folder format they write."""

from __future__ import annotations

import json
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from lo_core.catalogue import open_sequence
from lo_core.cli import app
from lo_core.simulator.source import SimulatedSequence
from lo_core.sources.lobench_folder import FolderFormatError, FolderSequence, write_folder

runner = CliRunner()
SHORT = "synthetic_short/forest_trail_atv_vlp16"


def test_folder_round_trip_equals_the_source(tmp_path):
    seq = open_sequence(SHORT)
    out = write_folder(seq, tmp_path / "seq", limit=5)
    back = FolderSequence(out)
    assert back.scan_count() == 5 and back.name == seq.name
    for a, b in zip(seq.scans(5), back.scans()):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_allclose(b.points, a.points, atol=1e-4)  # stored as float32
        np.testing.assert_allclose(b.t, a.t, atol=1e-7)
        np.testing.assert_array_equal(b.row, a.row)
        np.testing.assert_array_equal(b.col, a.col)
    gt, gt_back = seq.ground_truth(), back.ground_truth()
    np.testing.assert_array_equal(gt_back.stamps_ns, gt.stamps_ns[:5])
    np.testing.assert_allclose(gt_back.poses, gt.poses[:5], atol=1e-9)
    imu, imu_back = seq.imu(), back.imu()
    n = len(imu_back)
    assert imu_back.stamps_ns[-1] <= gt.stamps_ns[5]  # IMU up to the end of the last sweep
    np.testing.assert_array_equal(imu_back.stamps_ns, imu.stamps_ns[:n])
    np.testing.assert_array_equal(imu_back.gyro, imu.gyro[:n])
    np.testing.assert_allclose(back.imu_T_lidar, seq.imu_T_lidar)


def test_failed_export_leaves_nothing_behind(tmp_path):
    class Exploding(SimulatedSequence):
        def scans(self, limit=None):
            yield from super().scans(2)
            raise RuntimeError("disk on fire")

    seq = Exploding(replace(open_sequence(SHORT).spec, duration_s=1.0))
    with pytest.raises(RuntimeError):
        write_folder(seq, tmp_path / "seq")
    assert list(tmp_path.iterdir()) == []


def test_refuses_a_non_empty_folder_unless_forced(tmp_path):
    out = tmp_path / "seq"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    result = runner.invoke(app, ["simulate", SHORT, "--out", str(out), "--seconds", "0.2"])
    assert result.exit_code != 0
    assert (out / "precious.txt").read_text() == "keep me"
    result = runner.invoke(app, ["simulate", SHORT, "--out", str(out), "--seconds", "0.2", "--force"])
    assert result.exit_code == 0, result.output
    assert FolderSequence(out).scan_count() == 2
    assert not (out / "precious.txt").exists()


def test_simulate_unknown_name_lists_known_ones(tmp_path):
    result = runner.invoke(app, ["simulate", "synthetic/nope", "--out", str(tmp_path / "x")])
    assert result.exit_code == 2
    assert "synthetic/campus_handheld_os1_64" in result.output
    assert not (tmp_path / "x").exists()


def test_folder_with_missing_scans_is_refused(tmp_path):
    out = write_folder(open_sequence(SHORT), tmp_path / "seq", limit=3)
    (out / "scans" / "000001.npz").unlink()
    with pytest.raises(FolderFormatError, match="2 scan files, sequence.yaml says 3"):
        FolderSequence(out)


def test_console_script_simulates_and_lists(tmp_path):
    out = tmp_path / "seq"
    done = subprocess.run(["lobench", "simulate", SHORT, "--out", str(out), "--seconds", "0.3"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert FolderSequence(out).scan_count() == 3
    listed = subprocess.run(["lobench", "datasets", "list", "--json"], capture_output=True, text=True, timeout=300)
    rows = json.loads(listed.stdout)
    names = {r["name"] for r in rows}
    assert SHORT in names and "synthetic/urban_road_car_os2_128" in names
    twin = next(r for r in rows if r["name"] == "synthetic/urban_road_car_os2_128")
    assert (twin["rows"], twin["columns"], twin["twin_of"]) == (128, 1025, "helipr")


@pytest.mark.parametrize("args", [["--help"], ["simulate", "--help"], ["datasets", "--help"], ["datasets", "list", "--help"],
                                  ["evaluate", "--help"], ["inspect", "--help"], ["odometry", "--help"]])
def test_every_command_has_help(args):
    result = runner.invoke(app, args)
    assert result.exit_code == 0
    assert "Usage" in result.output


@pytest.mark.parametrize("storage", ["mcap", "ros1"])
def test_simulate_to_a_bag(tmp_path, storage):
    from lo_core.sources.rosbag import RosbagSequence

    out = tmp_path / "bag"
    result = runner.invoke(app, ["simulate", SHORT, "--out", str(out), "--seconds", "0.2", "--format", "bag",
                                 "--storage", storage])
    assert result.exit_code == 0, result.output
    assert "as a " + ("ROS 1 bag" if storage == "ros1" else "ROS 2 (mcap) bag") in result.output
    seq = RosbagSequence(out)
    assert seq.scan_count() == 2 and (out / "ground_truth.csv").is_file()
    source = open_sequence(SHORT)
    assert (seq.lidar.rows, seq.lidar.columns) == (source.lidar.rows, source.lidar.columns)
    np.testing.assert_allclose(seq.imu_T_lidar, source.imu_T_lidar, atol=1e-12)


@pytest.mark.parametrize("args, message", [(["--format", "csv"], "--format must be 'folder' or 'bag'"),
                                           (["--format", "bag", "--storage", "zip"], "--storage must be one of")])
def test_simulate_bad_format_writes_nothing(tmp_path, args, message):
    result = runner.invoke(app, ["simulate", SHORT, "--out", str(tmp_path / "x"), "--seconds", "0.2", *args])
    assert result.exit_code == 2 and message in result.output
    assert list(tmp_path.iterdir()) == []
