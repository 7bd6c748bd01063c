"""Trajectory file round trips, interoperability with evalio and evo, and error reporting."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from evalio.types import SE3, Experiment, GroundTruth, Stamp
from evalio.types import Trajectory as EvalioTrajectory
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface as evo_files

from lo_core import trajectory_files as tf
from lo_core.se3 import se3_exp
from lo_core.trajectory_files import (
    TrajectoryFileError,
    experiment_header,
    ground_truth_header,
    read_trajectory,
    write_trajectory,
)
from lo_core.types import Trajectory


def random_trajectory(count: int = 40, seed: int = 0, metadata: dict | None = None) -> Trajectory:
    rng = np.random.default_rng(seed)
    # Epoch-sized stamps with odd nanoseconds: float seconds could not hold them exactly.
    stamps = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(1, 200_000_000, count))
    twists = np.column_stack([rng.normal(scale=30.0, size=(count, 3)), rng.normal(size=(count, 3))])
    poses = np.array([se3_exp(xi) for xi in twists])
    return Trajectory(stamps, poses, metadata or {})


def sample_experiment_header() -> dict:
    return experiment_header(
        name="kiss-ablation",
        sequence="newer_college_2020/short_experiment",
        sequence_length=3000,
        pipeline="kiss_icp",
        pipeline_version="1.0.0",
        params={"voxel_size": 0.5, "deskew": True, "initial": "cv"},
        status="complete",
        total_elapsed=12.5,
        max_elapsed=np.float64(0.04),
        extras={"median_ms": np.float64(20.1), "p95_ms": 31.0, "failed_scans": 2},
    )


def assert_same_trajectory(read: Trajectory, written: Trajectory) -> None:
    np.testing.assert_array_equal(read.stamps_ns, written.stamps_ns)
    np.testing.assert_allclose(read.poses, written.poses, rtol=0, atol=1e-12)


def tmp_files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


# ------------------------------------------------------------- round trips


@pytest.mark.parametrize("suffix", [".csv", ".tum", ".txt"])
def test_stamped_round_trip_is_exact(tmp_path, suffix):
    trajectory = random_trajectory()
    path = tmp_path / f"trajectory{suffix}"
    write_trajectory(trajectory, path)
    assert_same_trajectory(read_trajectory(path), trajectory)


def test_evalio_csv_round_trip_keeps_metadata(tmp_path):
    trajectory = random_trajectory(metadata=sample_experiment_header())
    path = tmp_path / "run.csv"
    write_trajectory(trajectory, path)
    read = read_trajectory(path)
    assert read.metadata == sample_experiment_header()
    assert read.metadata["pipeline_params"]["lobench"]["median_ms"] == 20.1
    assert_same_trajectory(read, trajectory)


def test_evalio_csv_layout(tmp_path):
    trajectory = Trajectory(
        [5_000_000_001, 6_123_456_789], np.stack([np.eye(4), np.eye(4)]), ground_truth_header("seq")
    )
    path = tmp_path / "gt.csv"
    write_trajectory(trajectory, path)
    lines = path.read_text().splitlines()
    assert lines[:3] == ["# type: ground_truth", "# sequence: seq", "# timestamp, x, y, z, qx, qy, qz, qw"]
    assert lines[3].split(",")[0] == "5.000000001"
    assert lines[4].split(",")[0] == "6.123456789"
    assert len(lines[4].split(",")) == 8


def test_kitti_round_trip_with_and_without_times(tmp_path):
    trajectory = random_trajectory()
    write_trajectory(trajectory, tmp_path / "poses.kitti")
    without_times = read_trajectory(tmp_path / "poses.kitti")
    np.testing.assert_array_equal(without_times.poses, trajectory.poses)
    np.testing.assert_array_equal(without_times.stamps_ns, np.arange(len(trajectory)) * 100_000_000)

    tf.write_kitti(trajectory, tmp_path / "poses.txt", times_path=tmp_path / "times.txt")
    with_times = read_trajectory(tmp_path / "poses.txt", times_path=tmp_path / "times.txt")
    assert_same_trajectory(with_times, trajectory)


@pytest.mark.parametrize(
    ("suffix", "expected"), [(".csv", "evalio"), (".tum", "tum"), (".txt", "tum"), (".kitti", "kitti")]
)
def test_format_detection_by_suffix_and_content(tmp_path, suffix, expected):
    path = tmp_path / f"trajectory{suffix}"
    write_trajectory(random_trajectory(), path)
    assert tf.detect_format(path) == expected
    # Content decides when reading, whatever the name says.
    renamed = path.rename(tmp_path / "renamed.dat")
    assert tf.detect_format(renamed) == expected


def test_writing_unknown_suffix_needs_a_format(tmp_path):
    with pytest.raises(ValueError, match="suffix"):
        write_trajectory(random_trajectory(), tmp_path / "trajectory.dat")
    write_trajectory(random_trajectory(), tmp_path / "trajectory.dat", format="tum")
    assert tf.detect_format(tmp_path / "trajectory.dat") == "tum"


def test_slightly_unnormalised_quaternion_is_normalised(tmp_path):
    path = tmp_path / "t.tum"
    q = np.array([0.1, 0.2, 0.3, 0.9])
    q *= 1.0005 / np.linalg.norm(q)
    path.write_text("1.0 0 0 0 " + " ".join(map(repr, q.tolist())) + "\n")
    R = read_trajectory(path).poses[0, :3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)


def test_rounded_kitti_rotations_are_projected_onto_rotations(tmp_path):
    trajectory = random_trajectory()
    rows = trajectory.poses[:, :3, :].reshape(-1, 12)
    path = tmp_path / "rounded.kitti"
    path.write_text("".join(" ".join(f"{x:.6f}" for x in row) + "\n" for row in rows))
    R = read_trajectory(path).poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-14)
    np.testing.assert_allclose(R, trajectory.poses[:, :3, :3], atol=1e-5)


# ------------------------------------------------------------------- evalio


def test_evalio_loader_reads_our_experiment_csv(tmp_path):
    trajectory = random_trajectory(metadata=sample_experiment_header())
    path = tmp_path / "run.csv"
    write_trajectory(trajectory, path)

    loaded = EvalioTrajectory.from_file(path)
    assert isinstance(loaded, EvalioTrajectory), loaded
    metadata = loaded.metadata
    assert isinstance(metadata, Experiment)
    assert metadata.name == "kiss-ablation"
    assert metadata.sequence == "newer_college_2020/short_experiment"
    assert metadata.sequence_length == 3000
    assert metadata.pipeline == "kiss_icp"
    assert metadata.pipeline_version == "1.0.0"
    assert metadata.status.value == "complete"
    assert metadata.total_elapsed == 12.5
    assert metadata.max_elapsed == 0.04
    assert metadata.pipeline_params["voxel_size"] == 0.5
    assert metadata.pipeline_params["lobench"]["failed_scans"] == 2
    assert metadata.pipeline_params["lobench"]["p95_ms"] == 31.0

    assert [s.to_nsec() for s in loaded.stamps] == trajectory.stamps_ns.tolist()
    np.testing.assert_allclose(
        np.array([p.to_mat() for p in loaded.poses]), trajectory.poses, rtol=0, atol=1e-12
    )


def test_evalio_loader_reads_our_ground_truth_csv(tmp_path):
    path = tmp_path / "gt.csv"
    write_trajectory(random_trajectory(metadata=ground_truth_header("hilti_2022/exp09")), path)
    loaded = EvalioTrajectory.from_file(path)
    assert isinstance(loaded.metadata, GroundTruth)
    assert loaded.metadata.sequence == "hilti_2022/exp09"


def test_we_read_csv_written_by_evalio(tmp_path):
    trajectory = random_trajectory()
    stamps = [Stamp.from_nsec(int(s)) for s in trajectory.stamps_ns]
    poses = [SE3.from_mat(p) for p in trajectory.poses]
    metadata = Experiment(
        name="evalio-run",
        sequence="oxford_spires/blenheim",
        sequence_length=len(stamps),
        pipeline="kiss",
        pipeline_version="0.1",
        pipeline_params={"voxel": 1.0},
        total_elapsed=3.0,
    )
    path = tmp_path / "evalio.csv"
    EvalioTrajectory(stamps=stamps, poses=poses, metadata=metadata).to_file(path)

    read = read_trajectory(path)
    assert tf.detect_format(path) == "evalio"
    assert_same_trajectory(read, trajectory)
    assert read.metadata["type"] == "experiment"
    assert read.metadata["name"] == "evalio-run"
    assert read.metadata["pipeline_params"] == {"voxel": 1.0}
    assert read.metadata["status"] == "not_run"


# ---------------------------------------------------------------------- evo


def test_evo_reads_our_tum(tmp_path):
    trajectory = random_trajectory()
    path = tmp_path / "t.tum"
    write_trajectory(trajectory, path)
    loaded = evo_files.read_tum_trajectory_file(str(path))
    # evo keeps float seconds: about 0.2 us resolution at epoch magnitudes.
    np.testing.assert_allclose(loaded.timestamps, trajectory.stamps_ns / 1e9, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.array(loaded.poses_se3), trajectory.poses, rtol=0, atol=1e-12)


def test_evo_reads_our_kitti(tmp_path):
    trajectory = random_trajectory()
    path = tmp_path / "t.kitti"
    write_trajectory(trajectory, path)
    loaded = evo_files.read_kitti_poses_file(str(path))
    np.testing.assert_array_equal(np.array(loaded.poses_se3), trajectory.poses)


def test_we_read_evo_tum(tmp_path):
    trajectory = random_trajectory()
    evo_trajectory = PoseTrajectory3D(
        poses_se3=list(trajectory.poses), timestamps=trajectory.stamps_ns / 1e9
    )
    path = tmp_path / "evo.tum"
    evo_files.write_tum_trajectory_file(str(path), evo_trajectory)
    read = read_trajectory(path)
    assert np.abs(read.stamps_ns - trajectory.stamps_ns).max() < 1_000
    np.testing.assert_allclose(read.poses, trajectory.poses, rtol=0, atol=1e-12)


def test_we_read_evo_kitti(tmp_path):
    trajectory = random_trajectory()
    path = tmp_path / "evo.kitti"
    evo_files.write_kitti_poses_file(str(path), PosePath3D(poses_se3=list(trajectory.poses)))
    read = read_trajectory(path)
    np.testing.assert_allclose(read.poses, trajectory.poses, rtol=0, atol=1e-12)


def test_evo_traj_command_accepts_our_tum(tmp_path):
    path = tmp_path / "ours.tum"
    write_trajectory(random_trajectory(), path)
    completed = subprocess.run(
        ["evo_traj", "tum", str(path)],
        cwd=tmp_path,
        env={**os.environ, "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert completed.returncode == 0, completed.stderr
    assert "40 poses" in completed.stdout


# ------------------------------------------------------------ atomic writes


def test_non_finite_pose_is_refused_before_touching_disk(tmp_path):
    trajectory = random_trajectory()
    trajectory.poses[7, 0, 3] = np.nan
    path = tmp_path / "t.csv"
    with pytest.raises(ValueError, match="pose 7"):
        write_trajectory(trajectory, path)
    assert list(tmp_path.iterdir()) == []


def test_unsorted_stamps_are_refused(tmp_path):
    trajectory = random_trajectory()
    trajectory.stamps_ns[5] = trajectory.stamps_ns[4]
    with pytest.raises(ValueError, match="stamp 5"):
        write_trajectory(trajectory, tmp_path / "t.tum")
    assert list(tmp_path.iterdir()) == []


def test_failure_mid_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "t.csv"
    path.write_text("previous content\n")
    calls = 0
    real_format_stamp = tf.format_stamp

    def failing_format_stamp(stamp_ns):
        nonlocal calls
        calls += 1
        if calls == 20:
            raise RuntimeError("disk on fire")
        return real_format_stamp(stamp_ns)

    monkeypatch.setattr(tf, "format_stamp", failing_format_stamp)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_trajectory(random_trajectory(metadata=sample_experiment_header()), path)
    assert calls == 20
    assert path.read_text() == "previous content\n"
    assert tmp_files(tmp_path) == []


def test_failure_mid_write_leaves_no_file(tmp_path, monkeypatch):
    def failing_replace(source, target):
        raise OSError("rename refused")

    monkeypatch.setattr(tf.os, "replace", failing_replace)
    with pytest.raises(OSError, match="rename refused"):
        write_trajectory(random_trajectory(), tmp_path / "t.tum")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------- bad input

GOOD_TUM_ROW = "0 0 0 0 0 0 1"


@pytest.mark.parametrize(
    ("name", "content", "line", "message"),
    [
        ("columns.tum", f"1.0 {GOOD_TUM_ROW}\n2.0 {GOOD_TUM_ROW}\n3.0 0 0 0 0 0 0 1 9\n", 3, "columns"),
        ("number.tum", f"# comment\n1.0 {GOOD_TUM_ROW}\n2.0 0 abc 0 0 0 0 1\n", 3, "'abc'"),
        ("nan.tum", f"1.0 {GOOD_TUM_ROW}\n\n2.0 0 0 nan 0 0 0 1\n", 3, "non-finite"),
        ("inf.tum", f"1.0 {GOOD_TUM_ROW}\n2.0 {GOOD_TUM_ROW}\n3.0 inf 0 0 0 0 0 1\n", 3, "non-finite"),
        ("nanstamp.tum", f"1.0 {GOOD_TUM_ROW}\nnan {GOOD_TUM_ROW}\n", 2, "non-finite stamp"),
        ("badstamp.tum", f"1.0 {GOOD_TUM_ROW}\n1.0.0 {GOOD_TUM_ROW}\n", 2, "stamp"),
        ("farstamp.tum", f"1.0 {GOOD_TUM_ROW}\n1e30 {GOOD_TUM_ROW}\n", 2, "beyond the year 2262"),
        ("hugestamp.tum", f"1e999990 {GOOD_TUM_ROW}\n", 1, "beyond the year 2262"),  # at once, not in minutes
        ("quat.tum", f"1.0 {GOOD_TUM_ROW}\n2.0 0 0 0 0 0 0 2\n", 2, "quaternion norm is 2"),
        ("unsorted.tum", f"1.0 {GOOD_TUM_ROW}\n3.0 {GOOD_TUM_ROW}\n2.0 {GOOD_TUM_ROW}\n", 3,
         "earlier than the stamp on line 2"),
        ("duplicate.tum", f"1.0 {GOOD_TUM_ROW}\n2.0 {GOOD_TUM_ROW}\n2.000000000 {GOOD_TUM_ROW}\n", 3,
         "equal to the stamp on line 2"),
        ("empty.tum", "", 1, "no poses"),
        ("comments.tum", "# only\n# comments\n", 1, "no poses"),
        ("columns.kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", 2, "columns"),
        ("reflection.kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 -1 0\n", 2, "not a rotation"),
        ("sheared.kitti", "1 0.1 0 0 0 1 0 0 0 0 1 0\n", 1, "not a rotation"),
        (
            "columns.csv",
            "# type: ground_truth\n# sequence: s\n# timestamp, x, y, z, qx, qy, qz, qw\n"
            "1.000000000,0,0,0,0,0,0,1\n2.000000000,0,0,0,0,0,1\n",
            5,
            "expected 8 columns, found 7",
        ),
        (
            "yaml.csv",
            "# type: ground_truth\n# sequence: [unclosed\n# timestamp, x, y, z, qx, qy, qz, qw\n"
            "1.000000000,0,0,0,0,0,0,1\n",
            2,
            "YAML",
        ),
    ],
)
def test_bad_input_names_file_and_line(tmp_path, name, content, line, message):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(TrajectoryFileError) as caught:
        read_trajectory(path)
    assert str(caught.value).startswith(f"{path}:{line}: ")
    assert caught.value.line_number == line
    assert message in caught.value.message


def test_times_file_must_match_pose_count(tmp_path):
    poses = tmp_path / "poses.kitti"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3)
    times = tmp_path / "times.txt"
    times.write_text("0.0\n0.1\n")
    with pytest.raises(TrajectoryFileError, match=rf"^{times}:2: times file holds 2 times for 3 poses"):
        read_trajectory(poses, times_path=times)


def test_undetectable_format_names_the_line(tmp_path):
    path = tmp_path / "odd.txt"
    path.write_text("# header\n1 2 3\n")
    with pytest.raises(TrajectoryFileError, match=rf"^{path}:2: cannot tell the format from 3 columns"):
        read_trajectory(path)


def test_experiment_header_rejects_unknown_status_and_reserved_key():
    with pytest.raises(ValueError, match="status"):
        experiment_header("n", "s", 1, "p", "v", {}, status="done")
    with pytest.raises(ValueError, match="lobench"):
        experiment_header("n", "s", 1, "p", "v", {"lobench": 1})
