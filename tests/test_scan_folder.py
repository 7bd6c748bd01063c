"""Folders of scans: PCD/PLY/BIN round trips, stamps, poses, natural order and bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from pypcd4 import Encoding, PointCloud
from typer.testing import CliRunner

from conftest import rendered
from lo_core.cli import app
from lo_core.sources.cloud_files import read_cloud
from lo_core.sources.scan_folder import ScanFolderSequence, summarise_folder
from lo_core.sources.scan_folder_files import ScanFolderError, is_scan_folder, sort_scan_files, stamps_from_names
from lo_core.sources.scan_folder_writer import write_scan_folder
from lo_core.sources.scan_layout import count_beams
from lo_core.trajectory_files import read_trajectory, write_trajectory
from lo_core.types import NS_PER_S, Trajectory

NAME = "synthetic_short/forest_trail_atv_vlp16"  # 16 x 1825: the cheapest sensor to render
COUNT = 3
runner = CliRunner()


@pytest.fixture(scope="module")
def source():
    return rendered(NAME, COUNT)


@pytest.fixture(scope="module")
def folders(source, tmp_path_factory):
    """One exported folder per format, written once; tests copy before changing one."""
    root = tmp_path_factory.mktemp("scan-folders")
    made = {}
    for label, fmt, encoding in [("pcd_ascii", "pcd", "ascii"), ("pcd_binary", "pcd", "binary"),
                                 ("pcd_binary_compressed", "pcd", "binary_compressed"), ("ply", "ply", "binary"),
                                 ("bin", "bin", "binary")]:
        made[label] = write_scan_folder(source, root / label, format=fmt, pcd_encoding=encoding)
    return made


def copy_of(folder: Path, tmp_path: Path) -> Path:
    target = tmp_path / folder.name
    shutil.copytree(folder, target)
    return target


def column_period(lidar) -> float:
    return lidar.sweep_seconds / lidar.columns


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("label", ["pcd_ascii", "pcd_binary", "pcd_binary_compressed", "ply"])
def test_pcd_and_ply_folders_round_trip_points_times_and_rings(source, folders, label):
    seq = ScanFolderSequence(folders[label], imu_T_lidar=source.imu_T_lidar)
    assert seq.scan_count() == COUNT and seq.format == label[:3]
    # ascii PCD stores 10 decimals: values are what the text says, within half its last digit
    atol = 5e-11 if label == "pcd_ascii" else 0.0
    # seconds pass through point_times_seconds' unit conversion (x * 1e9 / 1e9): one rounding
    t_atol = max(atol, 2e-17)
    for original, read in zip(source.scans(), seq.scans(), strict=True):
        assert read.stamp_ns == original.stamp_ns
        np.testing.assert_allclose(read.points, original.points.astype(np.float32), rtol=0, atol=atol)
        np.testing.assert_allclose(read.t, original.t, rtol=0, atol=t_atol)
        np.testing.assert_array_equal(read.row, original.row)
        np.testing.assert_array_equal(read.col, original.col)  # derived from azimuth: the simulator's columns
        np.testing.assert_allclose(read.intensity, original.intensity, rtol=0, atol=atol)
    notes = seq.source_notes()
    assert notes["point_time"] == "field 't': float64 s relative to the scan stamp"
    assert notes["ring"] == "from field 'ring'"
    assert notes["col"] == "from azimuth"
    assert notes["imu"].startswith("none") and len(seq.imu()) == 0
    assert (seq.lidar.rows, seq.lidar.columns, seq.lidar.rate_hz) == (16, 1825, 10.0)
    assert notes["lidar_params"].startswith("inferred from the first scan")
    truth = source.ground_truth().slice(0, COUNT)
    np.testing.assert_array_equal(seq.ground_truth().stamps_ns, truth.stamps_ns)
    np.testing.assert_allclose(seq.ground_truth().poses, truth.poses, atol=1e-12)


def test_bin_folder_gets_rings_from_elevation_and_times_from_azimuth(source, folders):
    seq = ScanFolderSequence(folders["bin"], imu_T_lidar=source.imu_T_lidar)
    for original, read in zip(source.scans(), seq.scans(), strict=True):
        np.testing.assert_array_equal(read.points, original.points.astype(np.float32))
        np.testing.assert_array_equal(read.row, original.row)  # recovered rings are the true ones
        np.testing.assert_array_equal(read.col, original.col)
        # the simulator fires a column at col * period plus a per-beam delay (VLP-16: up to 35 us)
        assert np.abs(read.t - original.t).max() < column_period(source.lidar)
        np.testing.assert_array_equal(read.intensity, original.intensity)
    notes = seq.source_notes()
    assert notes["ring"] == "recovered from elevation angles (16 beams)"
    assert notes["point_time"] == "from azimuth"
    assert "16 rows from the beams seen in the elevation angles" in notes["lidar_params"]
    assert "1825 columns from the azimuth step" in notes["lidar_params"]


def test_given_lidar_params_are_used_as_they_are(source, folders):
    seq = ScanFolderSequence(folders["bin"], lidar=source.lidar)
    assert seq.lidar == source.lidar and seq.source_notes()["lidar_params"] == "given"


def test_beam_count_of_simulated_sensors():
    for name in ("synthetic_short/indoor_handheld_xt32", NAME):  # Hesai with per-beam delays, Velodyne
        seq = rendered(name, 1)
        scan = next(seq.scans())
        assert count_beams(scan.points) == seq.lidar.rows
        assert count_beams(scan.points.astype(np.float32)) == seq.lidar.rows
    cloud = np.random.default_rng(0).normal(size=(20000, 3)) * 10
    assert count_beams(cloud) == 0  # no beams: the sensor must be described


def test_ouster_style_pcd_uint32_nanoseconds_and_organised_layout(source, tmp_path):
    """An organised Ouster-like PCD: rows from the layout, t as uint32 ns, missing returns as NaN."""
    scan = next(source.scans())
    rows, columns = source.lidar.rows, source.lidar.columns
    grid = np.full((rows * columns, 3), np.nan, dtype=np.float32)
    cell = scan.row * columns + scan.col
    grid[cell] = scan.points
    t_ns = np.zeros(rows * columns, dtype=np.uint32)
    t_ns[cell] = np.round(scan.t * 1e9).astype(np.uint32)
    cloud = PointCloud.from_points([grid[:, 0], grid[:, 1], grid[:, 2], t_ns], ("x", "y", "z", "t"),
                                   (np.float32, np.float32, np.float32, np.uint32))
    cloud.metadata = cloud.metadata.derive(width=columns, height=rows)
    (tmp_path / "scans").mkdir()
    cloud.save(tmp_path / "scans" / "000000.pcd", encoding=Encoding.BINARY)
    (tmp_path / "times.txt").write_text(f"{scan.stamp_ns / NS_PER_S:.9f}\n")
    seq = ScanFolderSequence(tmp_path)
    assert (seq.lidar.rows, seq.lidar.columns) == (rows, columns)
    read = next(seq.scans())
    np.testing.assert_array_equal(read.row, scan.row)
    np.testing.assert_array_equal(read.col, scan.col)
    np.testing.assert_array_equal(read.points, scan.points.astype(np.float32))
    np.testing.assert_allclose(read.t, scan.t, rtol=0, atol=0.5e-9)
    notes = seq.source_notes()
    assert notes["point_time"] == "field 't': uint32 ns relative to the scan stamp"
    assert notes["ring"] == "from row of the organised cloud"
    assert notes["col"] == "from the organised cloud's column"
    assert notes["intensity"] == "missing: zeros"


def test_stamp_at_end_moves_stamps_back_one_sweep(folders):
    start = ScanFolderSequence(folders["pcd_binary"])
    end = ScanFolderSequence(folders["pcd_binary"], stamp_at="end")
    a, b = next(start.scans()), next(end.scans())
    assert b.stamp_ns == a.stamp_ns - NS_PER_S // 10
    np.testing.assert_allclose(b.t, a.t + 0.1, atol=1e-12)
    assert end.digest() != start.digest()


# ------------------------------------------------------------------ stamps and poses


def _gt_lidar(source, count=COUNT) -> Trajectory:
    return source.ground_truth_lidar().slice(0, count)


@pytest.mark.parametrize("fmt, file_name", [("tum", "poses.txt"), ("evalio", "ground_truth.csv"),
                                            ("kitti", "poses.txt")])
def test_poses_files_are_found_parsed_and_aligned_to_the_scans(source, folders, tmp_path, fmt, file_name):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "poses.txt").unlink()
    write_trajectory(_gt_lidar(source), folder / file_name, format=fmt)
    seq = ScanFolderSequence(folder, imu_T_lidar=source.imu_T_lidar)
    truth = source.ground_truth().slice(0, COUNT)
    np.testing.assert_array_equal(seq.ground_truth().stamps_ns, truth.stamps_ns)
    np.testing.assert_allclose(seq.ground_truth().poses, truth.poses, atol=1e-9)
    np.testing.assert_allclose(seq.ground_truth_lidar().poses, _gt_lidar(source).poses, atol=1e-9)
    assert seq.source_notes()["ground_truth"] == f"{folder / file_name} ({fmt}, world_T_lidar)"


def test_stamped_poses_give_the_stamps_when_there_is_no_times_file(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "times.txt").unlink()
    seq = ScanFolderSequence(folder)
    assert [s.stamp_ns for s in seq.scans()] == [s.stamp_ns for s in source.scans()]
    assert seq.source_notes()["stamps"].startswith("from the poses file")


def test_poses_at_another_rate_need_only_overlap_the_scans(source, folders, tmp_path):
    """evalio-style ground truth: more poses than scans, stamps from times.txt."""
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "poses.txt").unlink()
    full = source.ground_truth_lidar().slice(0, 20)
    write_trajectory(full, folder / "poses.csv", format="evalio")
    seq = ScanFolderSequence(folder, poses_frame="imu")
    np.testing.assert_allclose(seq.ground_truth().poses, full.poses)
    assert "ground_truth_span" not in seq.source_notes()


def test_poses_in_another_folder_and_named_times(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    poses, times = tmp_path / "00.txt", tmp_path / "my_times.txt"
    shutil.move(folder / "poses.txt", poses)
    shutil.move(folder / "times.txt", times)
    seq = ScanFolderSequence(folder, poses=poses, times=times)
    assert seq.times_path == times and seq.poses_path == poses
    np.testing.assert_array_equal(seq.stamps_ns, [s.stamp_ns for s in source.scans()])


@pytest.mark.parametrize("layout", ["kitti_relative", "index_stamp", "kitti_raw_datetime", "integer_ns"])
def test_times_file_layouts(source, folders, tmp_path, layout):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "poses.txt").unlink()
    stamps = np.array([s.stamp_ns for s in source.scans()])
    if layout == "kitti_relative":
        text = "".join(f"{(s - stamps[0]) / NS_PER_S:e}\n" for s in stamps)
        expected = stamps - stamps[0]
    elif layout == "index_stamp":
        # in file order, shuffled: the index is what places a line
        lines = [f"{k} {s // NS_PER_S}.{s % NS_PER_S:09d}\n" for k, s in enumerate(stamps)]
        text = "# index stamp\n" + "".join(lines[::-1])
        expected = stamps
    elif layout == "kitti_raw_datetime":
        from datetime import datetime, timezone

        def iso(s):
            return datetime.fromtimestamp(s // NS_PER_S, timezone.utc).strftime("%Y-%m-%d %H:%M:%S") + f".{s % NS_PER_S:09d}"

        text = "".join(iso(s) + "\n" for s in stamps)
        expected = stamps
    else:
        text = "".join(f"{s}\n" for s in stamps)
        expected = stamps
    (folder / "times.txt").write_text(text)
    seq = ScanFolderSequence(folder)
    np.testing.assert_array_equal(seq.stamps_ns, expected)


def test_stamps_from_file_names(tmp_path):
    names = ["1600000000100000000.bin", "1600000000200000000.bin"]
    assert stamps_from_names([Path(n) for n in names])[0].tolist() == [1600000000100000000, 1600000000200000000]
    seconds = [Path("1600000000.1.pcd"), Path("1600000000.25.pcd")]
    assert stamps_from_names(seconds)[0].tolist() == [1600000000100000000, 1600000000250000000]
    assert stamps_from_names([Path("000000.bin"), Path("000001.bin")]) is None  # indices, not stamps
    assert stamps_from_names([Path("scan_1600000000.pcd")]) is None


def test_folder_with_stamp_names_needs_no_times_file(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "times.txt").unlink()
    (folder / "poses.txt").unlink()
    stamps = [s.stamp_ns for s in source.scans()]
    for k, stamp in enumerate(stamps):
        (folder / "scans" / f"{k:06d}.bin").rename(folder / "scans" / f"{stamp}.bin")
    seq = ScanFolderSequence(folder)
    assert [s.stamp_ns for s in seq.scans()] == stamps
    assert seq.source_notes()["stamps"] == "from the file names (ns since the epoch)"
    assert not seq.has_ground_truth
    with pytest.raises(ScanFolderError, match="no ground truth"):
        seq.ground_truth()


def test_natural_order_of_file_names(tmp_path):
    def order(names):
        return [f.name for f in sort_scan_files([Path(n) for n in names])]

    assert order(["000010.bin", "000001.bin", "000002.bin"]) == ["000001.bin", "000002.bin", "000010.bin"]
    assert order(["scan_10.pcd", "scan_2.pcd", "scan_1.pcd"]) == ["scan_1.pcd", "scan_2.pcd", "scan_10.pcd"]
    assert order(["10.ply", "9.ply", "100.ply"]) == ["9.ply", "10.ply", "100.ply"]
    # stamp names by value: .5 comes after .123
    assert order(["1600000000.5.pcd", "1600000000.123.pcd"]) == ["1600000000.123.pcd", "1600000000.5.pcd"]


def test_sequence_reads_scans_in_natural_order(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    for k, new in enumerate(["scan_2.bin", "scan_10.bin", "scan_100.bin"]):
        (folder / "scans" / f"{k:06d}.bin").rename(folder / "scans" / new)
    seq = ScanFolderSequence(folder)
    assert [f.name for f in seq.files] == ["scan_2.bin", "scan_10.bin", "scan_100.bin"]
    for original, read in zip(source.scans(), seq.scans(), strict=True):
        np.testing.assert_array_equal(np.sort(read.points[:, 0]), np.sort(original.points[:, 0].astype(np.float32)))


def test_is_scan_folder(folders, tmp_path):
    assert is_scan_folder(folders["pcd_binary"])  # scans/ subfolder
    assert is_scan_folder(folders["pcd_binary"] / "scans")  # files directly
    velodyne = tmp_path / "kitti" / "velodyne"
    velodyne.mkdir(parents=True)
    shutil.copy(folders["bin"] / "scans" / "000000.bin", velodyne)
    assert is_scan_folder(tmp_path / "kitti")
    (tmp_path / "empty").mkdir()
    assert not is_scan_folder(tmp_path / "empty")
    assert not is_scan_folder(folders["bin"] / "times.txt")
    lobench = copy_of(folders["pcd_binary"], tmp_path)
    (lobench / "sequence.yaml").write_text(yaml.safe_dump({"format": "lobench-folder/1"}))
    assert not is_scan_folder(lobench)


def test_digest_follows_the_files(folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    before = ScanFolderSequence(folder).digest()
    assert ScanFolderSequence(folder).digest() == before
    data = bytearray((folder / "scans" / "000001.bin").read_bytes())
    data[0] ^= 1
    (folder / "scans" / "000001.bin").write_bytes(bytes(data))
    assert ScanFolderSequence(folder).digest() != before


def test_summary_for_inspect(folders):
    summary = summarise_folder(folders["pcd_binary"])
    assert summary["scans"] == COUNT and summary["formats"] == ["pcd"]
    assert summary["fields"] == {"x": "float32", "y": "float32", "z": "float32", "intensity": "float32",
                                 "t": "float64", "ring": "uint16"}
    points = summary["points_per_scan"]
    assert points["min"] <= points["median"] <= points["max"] and points["min"] > 20000
    assert summary["rings"] == {"from": "field 'ring'", "count": 16}
    low, high = summary["point_time"]["range_s"]
    assert 0 <= low < 1e-4 and 0.099 < high < 0.1
    assert summary["rate_hz"] == 10.0 and summary["duration_s"] == pytest.approx(0.2)
    assert summary["poses"].endswith("poses.txt (tum, world_T_lidar)")
    bare = summarise_folder(folders["bin"])
    assert bare["point_time"] == "none (derived from azimuth)"
    assert bare["rings"] == {"from": "elevation angles", "count": 16}


# ------------------------------------------------------------------ writing


def test_writer_refuses_a_non_empty_target_and_leaves_nothing_on_failure(source, folders, tmp_path):
    with pytest.raises(FileExistsError):
        write_scan_folder(source, folders["bin"], format="bin")

    class Failing(type(source)):
        def scans(self, limit=None):
            yield from source.scans(1)
            raise RuntimeError("disk full")

    broken = Failing.__new__(Failing)
    broken.__dict__.update(source.__dict__)
    with pytest.raises(RuntimeError, match="disk full"):
        write_scan_folder(broken, tmp_path / "out", format="pcd")
    assert list(tmp_path.iterdir()) == []


def test_writer_replaces_an_existing_folder(source, folders, tmp_path):
    out = copy_of(folders["bin"], tmp_path)
    write_scan_folder(source, out, format="ply", limit=2, replace=True)
    assert sorted(p.name for p in (out / "scans").iterdir()) == ["000000.ply", "000001.ply"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


# ------------------------------------------------------------------ bad input


def test_empty_folder_is_named(tmp_path):
    with pytest.raises(ScanFolderError, match=f"^{tmp_path}: no scan files"):
        ScanFolderSequence(tmp_path)


def test_kitti_poses_with_the_wrong_row_count(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    write_trajectory(_gt_lidar(source, 2), folder / "poses.txt", format="kitti")
    with pytest.raises(ScanFolderError) as error:
        ScanFolderSequence(folder)
    message = str(error.value)
    assert message.startswith(f"{folder / 'poses.txt'}: 2 KITTI poses for 3 scan files in {folder / 'scans'}")


def test_stamped_poses_with_the_wrong_count_and_no_times(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "times.txt").unlink()
    write_trajectory(_gt_lidar(source, 2), folder / "poses.txt", format="tum")
    with pytest.raises(ScanFolderError, match=r"poses.txt: 2 poses for 3 scan files in .*scans.*--times"):
        ScanFolderSequence(folder)


def test_poses_that_miss_the_scans_in_time(source, folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    late = _gt_lidar(source)
    write_trajectory(Trajectory(late.stamps_ns + 3600 * NS_PER_S, late.poses), folder / "poses.txt", format="tum")
    with pytest.raises(ScanFolderError, match=r"poses.txt: poses span .* but the 3 scans in .* no overlap"):
        ScanFolderSequence(folder)


def test_times_file_with_the_wrong_count(folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(ScanFolderError, match=r"times.txt: 2 times for 3 scan files"):
        ScanFolderSequence(folder)


def test_no_stamps_anywhere_asks_for_a_times_file(folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "times.txt").unlink()
    (folder / "poses.txt").unlink()
    with pytest.raises(ScanFolderError, match=r"no scan stamps.*give a times file \(--times\)"):
        ScanFolderSequence(folder)


def test_mixed_formats_are_refused(folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    shutil.copy(folders["ply"] / "scans" / "000000.ply", folder / "scans")
    with pytest.raises(ScanFolderError, match=r"mixes .bin and .ply"):
        ScanFolderSequence(folder)


def _corrupt(folder: Path, how: str) -> Path:
    target = folder / "scans" / "000001.pcd"
    data = target.read_bytes()
    if how == "truncated":
        target.write_bytes(data[:-100])
    elif how == "garbage":
        target.write_bytes(b"this is not a point cloud\n")
    else:  # no x/y/z
        ones = np.ones(5, dtype=np.float32)
        PointCloud.from_points([ones, ones], ("a", "b"), (np.float32, np.float32)).save(target)
    return target


@pytest.mark.parametrize("how, problem", [("truncated", "truncated"), ("garbage", "not a PCD header"),
                                          ("no_xyz", "no x/y/z field; fields present: a, b")])
def test_bad_pcd_names_the_file(folders, tmp_path, how, problem):
    folder = copy_of(folders["pcd_binary"], tmp_path)
    target = _corrupt(folder, how)
    seq = ScanFolderSequence(folder)  # only the first scan is read up front
    with pytest.raises(ScanFolderError) as error:
        list(seq.scans())
    assert str(error.value).startswith(f"{target}: ") and problem in str(error.value)


def test_bad_bin_and_ply_name_the_file(folders, tmp_path):
    folder = copy_of(folders["bin"], tmp_path)
    (folder / "scans" / "000002.bin").write_bytes(b"\0" * 20)
    with pytest.raises(ScanFolderError, match=r"000002.bin: 20 bytes is not a whole number of KITTI points"):
        list(ScanFolderSequence(folder).scans())
    ply = folders["ply"] / "scans" / "000000.ply"
    broken = tmp_path / "broken.ply"
    broken.write_bytes(ply.read_bytes()[:-50])
    with pytest.raises(ScanFolderError, match=r"broken.ply: not a readable PLY file"):
        read_cloud(broken)
    for suffix in (".bin", ".pcd", ".ply"):  # an empty file was "no valid points to infer the sensor from"
        empty = tmp_path / f"empty{suffix}"
        empty.write_bytes(b"")
        with pytest.raises(ScanFolderError, match=rf"empty\{suffix}: the file is empty \(0 bytes\)"):
            read_cloud(empty)


def test_cli_odometry_on_a_bad_folder_exits_non_zero(folders, tmp_path):
    folder = copy_of(folders["pcd_binary"], tmp_path)
    target = _corrupt(folder, "truncated")
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(folder), "--out", str(out), "--scans", "3"])
    assert result.exit_code != 0
    assert str(target) in result.output and "truncated" in result.output
    assert not out.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["odometry", str(empty), "--out", str(out)])
    assert result.exit_code != 0 and not out.exists()


def test_cli_odometry_runs_on_a_kitti_style_folder_and_records_what_was_derived(source, folders, tmp_path):
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", str(folders["bin"]), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    trajectory = read_trajectory(out)
    np.testing.assert_array_equal(trajectory.stamps_ns, [s.stamp_ns for s in source.scans()])
    notes = trajectory.metadata["pipeline_params"]["lobench"]["source_notes"]
    assert notes["point_time"] == "from azimuth" and notes["ring"].startswith("recovered from elevation")
    assert notes["imu"].startswith("none")
