"""The paper's seven public datasets: definitions, data roots, ground-truth files, readers, CLI, evalio."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import rendered
from lo_core.catalogue import open_sequence, sequence_names
from lo_core.cli import app
from lo_core.datasets import (
    DATASETS,
    DatasetFilesMissing,
    DatasetFormatError,
    availability,
    check,
    helipr,
    lookup,
    open_public,
    public_sequence_names,
)
from lo_core.datasets.base import read_pose_columns
from lo_core.datasets.evalio_adapter import evalio_sequence_names, evalio_status, open_evalio
from lo_core.se3 import poses_to_tq, quat_from_rotation, se3_exp
from lo_core.sources.bag_files import IMU, POINTCLOUD2
from lo_core.sources.bag_writer import _BagWriter, imu_message, ouster_cloud, pointcloud2_message, write_bag
from lo_core.trajectory_files import TrajectoryFileError
from lo_core.types import NS_PER_S, Trajectory

runner = CliRunner()

# facts.md, "The seven datasets of Table I": (model, rows, columns, min range, max range)
TABLE_I = {
    "newer_college_2020": ("OS1-64", 64, 1024, 0.1, 120.0),
    "newer_college_2021": ("OS0-128", 128, 1024, 0.1, 50.0),
    "hilti_2022": ("PandarXT-32", 32, 2000, 0.5, 120.0),
    "oxford_spires": ("QT64", 64, 1200, 1.0, 60.0),
    "multi_campus": ("OS1-128", None, None, 0.1, 120.0),  # rows x cols "—": two rigs
    "helipr": ("OS2-128", 128, 1025, 1.0, 200.0),
    "botanic_garden": ("VLP-16", 16, 1825, 0.1, 100.0),
}
END_STAMPED = {"multi_campus", "botanic_garden"}  # facts.md: stamped at the end of the sweep
# rpl-cmu/lidar-evaluations experiments/env.py ALL_TRAJ: 47 trajectories
PAPER_COUNTS = {"newer_college_2020": 2, "newer_college_2021": 8, "hilti_2022": 6, "oxford_spires": 9,
                "multi_campus": 9, "helipr": 6, "botanic_garden": 7}


def assert_proper_se3(T, what):
    assert T.shape == (4, 4), what
    assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]), what
    R = T[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12, what
    assert abs(np.linalg.det(R) - 1.0) < 1e-12, what
    assert np.isfinite(T).all() and np.linalg.norm(T[:3, 3]) < 1.0, f"{what}: extrinsic over a metre"


@pytest.fixture
def roots(tmp_path, monkeypatch):
    lobench, evalio = tmp_path / "lobench", tmp_path / "evalio"
    lobench.mkdir()
    evalio.mkdir()
    monkeypatch.setenv("LOBENCH_DATA", str(lobench))
    monkeypatch.setenv("EVALIO_DATA", str(evalio))
    return lobench, evalio


# ------------------------------------------------------------------ definitions


def test_the_paper_sequences_are_all_registered():
    assert {name: len(d.sequences) for name, d in DATASETS.items()} == PAPER_COUNTS
    names = public_sequence_names()
    assert len(names) == 47 == len(set(names))
    assert set(names) <= set(sequence_names())
    assert "newer_college_2021/park" not in names and "multi_campus/ntu_night_04" not in names


@pytest.mark.parametrize("dataset", list(TABLE_I))
def test_definition_is_complete_and_matches_table_i(dataset):
    d = DATASETS[dataset]
    model, rows, columns, min_range, max_range = TABLE_I[dataset]
    assert d.name == dataset and d.title and d.url.startswith("https://") and d.how_to_obtain
    assert d.stamp_at == ("end" if dataset in END_STAMPED else "start")
    for sequence, files in d.sequences.items():
        assert files.name == sequence and files.ground_truth and files.required
        setup = d.setup_for(sequence)
        lidar = setup.lidar
        assert setup.lidar_topic and setup.imu_topic and setup.imu_model
        if d.source == "bag":
            assert setup.lidar_topic.startswith("/") and setup.imu_topic.startswith("/")
            assert files.bags and all(b == "." or b.endswith(".bag") for b in files.bags)
        assert (lidar.min_range, lidar.max_range, lidar.rate_hz) == (min_range, max_range, 10.0)
        if rows is not None:
            assert (lidar.model, lidar.rows, lidar.columns) == (model, rows, columns)
        noise = setup.imu_noise
        assert min(noise.gyro_noise, noise.accel_noise, noise.gyro_bias_walk, noise.accel_bias_walk) > 0
        assert noise.rate_hz in (100.0, 400.0) and noise.grade in ("consumer", "tactical")
        assert_proper_se3(setup.imu_T_lidar, f"{dataset}/{sequence} imu_T_lidar")
        assert_proper_se3(setup.imu_T_gt, f"{dataset}/{sequence} imu_T_gt")


def test_multi_campus_has_two_rigs():
    d = DATASETS["multi_campus"]
    ntu, kth = d.setup_for("ntu_day_01"), d.setup_for("kth_day_06")
    assert (ntu.lidar.model, ntu.lidar.rows, ntu.imu_topic) == ("OS1-128", 128, "/vn100/imu")
    assert (kth.lidar.model, kth.lidar.rows, kth.imu_topic) == ("OS1-64", 64, "/vn200/imu")
    assert d.sequences["tuhh_day_04"].bags == ("tuhh_day_04_vn200.bag", "tuhh_day_04_os1_64.bag")


def _same_pose(ours, theirs):
    """evalio keeps its quaternions as printed, a hair off unit norm: compare unit quaternions (either sign)."""
    q = np.array([theirs.rot.qx, theirs.rot.qy, theirs.rot.qz, theirs.rot.qw])
    q /= np.linalg.norm(q)
    mine = quat_from_rotation(np.ascontiguousarray(ours[:3, :3]))
    same_rotation = min(np.abs(mine - q).max(), np.abs(mine + q).max()) < 1e-9
    return same_rotation and np.abs(ours[:3, 3] - theirs.trans).max() < 1e-12


def test_definitions_agree_with_evalio():
    """Topics aside (evalio only names them when it opens a bag), every value is evalio's."""
    import evalio.datasets as ed

    for name in public_sequence_names():
        d, sequence = lookup(name)
        theirs = ed.get_sequence(name)
        setup = d.setup_for(sequence)
        assert set(d.sequences[sequence].required) == {str(f) for f in theirs.files()}, name
        assert _same_pose(setup.imu_T_lidar, theirs.imu_T_lidar()), name
        assert _same_pose(setup.imu_T_gt, theirs.imu_T_gt()), name
        lp, ip = theirs.lidar_params(), theirs.imu_params()
        assert (setup.lidar.rows, setup.lidar.columns, setup.lidar.min_range, setup.lidar.max_range) == (
            lp.num_rows, lp.num_columns, lp.min_range, lp.max_range), name
        noise = setup.imu_noise
        assert np.allclose([noise.gyro_noise, noise.accel_noise, noise.gyro_bias_walk, noise.accel_bias_walk,
                            noise.rate_hz], [ip.gyro, ip.accel, ip.gyro_bias, ip.accel_bias, ip.rate],
                           rtol=1e-9), name


# ------------------------------------------------------------------ ground-truth files


def _tq(traj):
    return poses_to_tq(np.ascontiguousarray(traj.poses))


def _sec(stamp_ns):
    return f"{stamp_ns // NS_PER_S}.{stamp_ns % NS_PER_S:09d}"


def write_native(dataset: str, path, traj: Trajectory) -> None:
    """``traj`` (poses of the ground-truth frame) in the dataset's published format."""
    rows = [(s, " ".join(map(repr, r)), ",".join(map(repr, r)))
            for s, r in zip(traj.stamps_ns.tolist(), _tq(traj).tolist())]
    if dataset in ("newer_college_2020", "newer_college_2021"):
        lines = ["#sec,nsec,x,y,z,qx,qy,qz,qw"] + [f"{s // NS_PER_S},{s % NS_PER_S},{c}" for s, _, c in rows]
    elif dataset == "multi_campus":
        lines = ["num,t,x,y,z,qx,qy,qz,qw"] + [f"{k + 11},{_sec(s)},{c}" for k, (s, _, c) in enumerate(rows)]
    elif dataset == "helipr":
        lines = [f"{s} {w}" for s, w, _ in rows]
    else:  # TUM: Hilti, Oxford Spires, Botanic Garden
        lines = [f"{_sec(s)} {w}" for s, w, _ in rows]
    path.write_text("\n".join(lines) + "\n")


def _some_poses(count=5, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.array([se3_exp(np.concatenate([rng.normal(0, 20, 3), rng.normal(0, 1.5, 3)])) for _ in range(count)])
    stamps = 1_700_000_000 * NS_PER_S + np.arange(count, dtype=np.int64) * 100_000_123
    return Trajectory(stamps, poses)


@pytest.mark.parametrize("dataset", list(TABLE_I))
def test_ground_truth_is_moved_onto_the_imu(dataset, tmp_path):
    d = DATASETS[dataset]
    sequence = next(iter(d.sequences))
    world_T_imu = _some_poses()
    write_native(dataset, tmp_path / d.sequences[sequence].ground_truth,
                 world_T_imu.right_multiplied(d.setup_for(sequence).imu_T_gt))
    read = d.ground_truth(sequence, tmp_path)
    assert np.array_equal(read.stamps_ns, world_T_imu.stamps_ns)
    assert np.abs(read.poses - world_T_imu.poses).max() < 1e-9
    assert read.metadata == {"type": "ground_truth", "sequence": f"{dataset}/{sequence}"}


def test_native_ground_truth_lines(tmp_path):
    nc = tmp_path / "registered_poses.csv"
    nc.write_text("#sec,nsec,x,y,z,qx,qy,qz,qw\n1583836591,182590976,1.5,-2,3,0,0,0,1\n"
                  "1583836591,282590976,1.6,-2,3,0,0,0.7071067811865476,0.7071067811865476\n")
    raw = DATASETS["newer_college_2020"].read_ground_truth(nc)
    assert raw.stamps_ns.tolist() == [1583836591182590976, 1583836591282590976]
    assert np.allclose(raw.poses[0][:3, 3], [1.5, -2, 3]) and np.allclose(raw.poses[1][:2, :2], [[0, -1], [1, 0]])

    mcd = tmp_path / "pose_inW.csv"
    mcd.write_text("num,t,x,y,z,qx,qy,qz,qw\n11,1644823132.49211,49.26,107.37,7.63,0,0,0,1\n"
                   "12,1644823132.59211,49.36,107.37,7.63,0,0,0,1\n")
    raw = DATASETS["multi_campus"].read_ground_truth(mcd)
    assert raw.stamps_ns.tolist() == [1644823132492110000, 1644823132592110000]

    bg = tmp_path / "1005_00_GT_output.txt"
    bg.write_text("1.664954557e+09 1 2 3 0 0 0 1\n1.6649545571e+09 1 2 3 0 0 0 1\n")
    assert DATASETS["botanic_garden"].read_ground_truth(bg).stamps_ns.tolist() == [
        1664954557000000000, 1664954557100000000]

    hp = tmp_path / "Ouster_gt.txt"
    hp.write_text("1692595724123456789 1 2 3 0 0 0 1\n")
    assert DATASETS["helipr"].read_ground_truth(hp).stamps_ns.tolist() == [1692595724123456789]

    # Oxford Spires repeats poses a few ms apart: those are dropped, the rest kept
    spires = tmp_path / "gt-tum.txt"
    spires.write_text("1710406700.000 0 0 0 0 0 0 1\n1710406700.003 0 0 0 0 0 0 1\n1710406700.100 1 0 0 0 0 0 1\n")
    assert DATASETS["oxford_spires"].read_ground_truth(spires).stamps_ns.tolist() == [
        1710406700000000000, 1710406700100000000]


def test_bad_ground_truth_lines_name_file_and_line(tmp_path):
    path = tmp_path / "gt.csv"
    columns = ("sec", "nsec", "x", "y", "z", "qx", "qy", "qz", "qw")
    path.write_text("#sec,nsec,...\n10,0,1,2,3,0,0,0,1\n10,5,1,2,3,0,0,1\n")
    with pytest.raises(TrajectoryFileError, match=r"gt.csv:3: expected 9 columns, found 8"):
        read_pose_columns(path, columns, delimiter=",")
    path.write_text("10,0,1,2,3,0,0,0,1\n9,0,1,2,3,0,0,0,1\n")
    with pytest.raises(TrajectoryFileError, match=r"gt.csv:2: stamp .* is not after the stamp on line 1"):
        read_pose_columns(path, columns, delimiter=",")
    path.write_text("10,0,1,2,3,0,0,0,2\n")
    with pytest.raises(TrajectoryFileError, match=r"gt.csv:1: quaternion norm"):
        read_pose_columns(path, columns, delimiter=",")
    path.write_text("10,2000000000,1,2,3,0,0,0,1\n")
    with pytest.raises(TrajectoryFileError, match=r"gt.csv:1: nsec 2000000000 is not in"):
        read_pose_columns(path, columns, delimiter=",")


# ------------------------------------------------------------------ data roots


def _touch(folder, files):
    for f in files:
        (folder / f).parent.mkdir(parents=True, exist_ok=True)
        (folder / f).write_text("")


def test_missing_sequence_reports_where_it_looked(roots):
    lobench, evalio = roots
    report = availability("hilti_2022/basement_2")
    assert report["status"] == "missing" and report["root"] == "LOBENCH_DATA"
    assert report["path"] == str(lobench / "hilti_2022" / "basement_2")
    assert report["looked_at"] == [str(lobench / "hilti_2022/basement_2"), str(evalio / "hilti_2022/basement_2")]
    assert report["missing"] == ["exp14_basement_2.bag", "exp14_basement_2_imu.txt"]
    with pytest.raises(DatasetFilesMissing) as error:
        open_sequence("hilti_2022/basement_2")
    message = str(error.value)
    assert isinstance(error.value, FileNotFoundError)
    assert message.startswith(f"{lobench / 'hilti_2022' / 'basement_2'}: sequence hilti_2022/basement_2 is missing")
    assert str(evalio / "hilti_2022" / "basement_2") in message and "hilti-challenge.com" in message


def test_files_are_found_in_either_root_lobench_first(roots):
    lobench, evalio = roots
    name = "multi_campus/kth_day_06"
    files = lookup(name)[0].sequences["kth_day_06"].required
    _touch(evalio / name, files)
    assert availability(name)["status"] == "present" and availability(name)["root"] == "EVALIO_DATA"
    _touch(lobench / name, files[:1])  # a partial copy does not shadow a complete one
    assert availability(name)["path"] == str(evalio / name)
    _touch(lobench / name, files)
    assert availability(name)["path"] == str(lobench / name) and availability(name)["root"] == "LOBENCH_DATA"


def test_partial_copy_lists_what_is_missing(roots):
    lobench, _ = roots
    _touch(lobench / "oxford_spires/keble_college_02", ["gt-tum.txt", "metadata.yaml"])
    report = availability("oxford_spires/keble_college_02")
    assert report["status"] == "missing" and report["path"] == str(lobench / "oxford_spires/keble_college_02")
    assert report["missing"] == ["1710255615_2024-03-12-15-00-16_0_blurred_filtered_compressed.db3"]


def test_default_root_is_home_lobench_data(tmp_path, monkeypatch):
    monkeypatch.delenv("LOBENCH_DATA", raising=False)
    monkeypatch.delenv("EVALIO_DATA", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    report = availability("helipr/kaist_05")
    assert report["path"] == str(tmp_path / "lobench-data" / "helipr" / "kaist_05")
    assert report["looked_at"] == [report["path"]]


# ------------------------------------------------------------------ CLI without data


def test_datasets_list_shows_missing_with_paths(roots):
    lobench, _ = roots
    result = runner.invoke(app, ["datasets", "list", "--json"])
    assert result.exit_code == 0, result.stderr
    rows = {r["name"]: r for r in json.loads(result.stdout)}
    assert set(rows) == set(sequence_names())
    for name in public_sequence_names():
        assert rows[name]["status"] == "missing" and rows[name]["available"] is False
        assert rows[name]["path"] == str(lobench / name) and rows[name]["missing"]
    synthetic = rows["synthetic/campus_handheld_os1_64"]
    assert synthetic["status"] == "present" and synthetic["twin_of"] == "newer_college_2020"

    only = runner.invoke(app, ["datasets", "list", "--json", "--dataset", "botanic_garden"])
    assert [r["name"] for r in json.loads(only.stdout)] == sorted(
        f"botanic_garden/{s}" for s in DATASETS["botanic_garden"].sequences)
    table = runner.invoke(app, ["datasets", "list", "--dataset", "helipr"], env={"COLUMNS": "200"})
    assert table.exit_code == 0 and table.stdout.count("missing 3 of 3 files") == 6
    assert str(lobench / "helipr" / "dcc_05") in table.stdout
    # at 80 columns: what can run first, the twins leading; the missing public datasets one line each
    everything = runner.invoke(app, ["datasets", "list"], env={"COLUMNS": "80"}).stdout.splitlines()
    assert max(len(line) for line in everything) <= 80
    assert everything[0].startswith(f"lo-bench sequences: {len(sequence_names()) - len(public_sequence_names())} "
                                    f"ready to run, {len(public_sequence_names())} not on this machine")
    names = [line.split()[0] for line in everything if line.strip()]
    assert names.index("synthetic_short/campus_aggressive_os0_128") < names.index("heldout/highway_car_os2_128")
    assert "helipr/dcc_05" not in names and names.count("helipr") == 1
    assert len(everything) < len(sequence_names()) + 25
    unknown = runner.invoke(app, ["datasets", "list", "--dataset", "kitti"])
    assert unknown.exit_code == 2 and "no sequences of dataset 'kitti'" in unknown.stderr


def test_datasets_check_fails_clearly_on_a_missing_sequence(roots):
    lobench, _ = roots
    result = runner.invoke(app, ["datasets", "check", "botanic_garden/b1008_03"])
    assert result.exit_code == 2 and result.stdout == ""
    assert f"{lobench / 'botanic_garden' / 'b1008_03'}: sequence botanic_garden/b1008_03 is missing " \
           "1008_03.bag, 1008_03_gt_output.txt" in result.stderr
    unknown = runner.invoke(app, ["datasets", "check", "hilti_2022/exp99"])
    assert unknown.exit_code == 2 and "unknown sequence 'hilti_2022/exp99'" in unknown.stderr


def test_evalio_lists_its_datasets_as_not_downloaded(roots):
    status = {row["name"]: row for row in evalio_status()}
    assert {f"evalio/{n}" for n in public_sequence_names()} <= set(status)
    assert not any(row["downloaded"] for row in status.values())
    assert evalio_sequence_names() == []
    assert not [n for n in sequence_names() if n.startswith("evalio/")]
    with pytest.raises(FileNotFoundError, match=r"evalio sequence hilti_2022/basement_2 is not downloaded"):
        open_evalio("evalio/hilti_2022/basement_2")


# ------------------------------------------------------------------ fake sequences


def _assert_scans_equal(got, expected, *, same_cols=True):
    assert got.stamp_ns == expected.stamp_ns
    assert np.array_equal(got.row, expected.row)
    if same_cols:
        assert np.array_equal(got.col, expected.col)
    assert np.array_equal(got.points, expected.points.astype(np.float32).astype(np.float64))
    assert np.abs(got.t - expected.t).max() < 1e-9


@pytest.fixture(scope="module")
def newer_college_2021_fake(tmp_path_factory):
    """newer_college_2021/quad_easy laid out as evalio stores it: 3 simulated OS0-128 sweeps."""
    sim = rendered("synthetic_short/campus_aggressive_os0_128", 3)
    work = tmp_path_factory.mktemp("nc21")
    exported = write_bag(sim, work / "export", limit=3, storage="ros1")
    folder = work / "evalio" / "newer_college_2021" / "quad_easy"
    folder.mkdir(parents=True)
    (exported / "recording.bag").rename(folder / "2021-07-01-10-37-38-quad-easy.bag")
    imu_T_gt = DATASETS["newer_college_2021"].setup.imu_T_gt
    write_native("newer_college_2021", folder / "gt-nc-quad-easy.csv", sim.ground_truth().right_multiplied(imu_T_gt))
    return work / "evalio", sim


def test_fake_newer_college_sequence_opens_from_evalio_data(newer_college_2021_fake, roots, monkeypatch):
    evalio_root, sim = newer_college_2021_fake
    monkeypatch.setenv("EVALIO_DATA", str(evalio_root))
    assert availability("newer_college_2021/quad_easy")["root"] == "EVALIO_DATA"
    seq = open_sequence("newer_college_2021/quad_easy")
    assert (seq.name, seq.dataset, seq.scan_count()) == ("newer_college_2021/quad_easy", "newer_college_2021", 3)
    assert np.array_equal(seq.imu_T_lidar, DATASETS["newer_college_2021"].setup.imu_T_lidar)
    assert seq.source_notes()["extrinsic"] == "newer_college_2021 dataset definition"
    for got, expected in zip(seq.scans(), sim.scans(), strict=True):
        _assert_scans_equal(got, expected)
    assert np.array_equal(seq.ground_truth().stamps_ns, sim.ground_truth().stamps_ns)
    assert np.abs(seq.ground_truth().poses - sim.ground_truth().poses).max() < 1e-9
    assert len(seq.imu()) > 0 and np.allclose(seq.imu().gyro, sim.imu().gyro[: len(seq.imu())])

    result = runner.invoke(app, ["datasets", "check", "newer_college_2021/quad_easy"])
    assert result.exit_code == 0, result.stderr
    assert "/os_cloud_node/points: 3 messages" in result.stdout and "ground truth: 150 poses" in result.stdout
    listed = json.loads(runner.invoke(app, ["datasets", "list", "--json", "--dataset", "newer_college_2021"]).stdout)
    states = {r["name"]: r["status"] for r in listed}
    assert states["newer_college_2021/quad_easy"] == "present" and states["newer_college_2021/stairs"] == "missing"
    assert states["evalio/newer_college_2021/quad_easy"] == "present"


def test_evalio_adapter_reads_the_fake_sequence(newer_college_2021_fake, roots, monkeypatch):
    evalio_root, sim = newer_college_2021_fake
    monkeypatch.setenv("EVALIO_DATA", str(evalio_root))
    assert evalio_sequence_names() == ["evalio/newer_college_2021/quad_easy"]
    seq = open_sequence("evalio/newer_college_2021/quad_easy")
    assert (seq.lidar.rows, seq.lidar.columns, seq.scan_count()) == (128, 1024, 1991)  # evalio's quick_len
    for got, expected in zip(seq.scans(), sim.scans(), strict=True):
        _assert_scans_equal(got, expected)
    gt = seq.ground_truth()
    assert np.array_equal(gt.stamps_ns, sim.ground_truth().stamps_ns)
    # evalio rotates by the calibration's quaternion as printed (norm 1 - 2e-6): ~1e-7 m off in position
    assert np.abs(gt.poses[:, :3, :3] - sim.ground_truth().poses[:, :3, :3]).max() < 1e-9
    assert np.abs(gt.positions - sim.ground_truth().positions).max() < 1e-6
    assert np.abs(seq.imu_T_lidar - DATASETS["newer_college_2021"].setup.imu_T_lidar).max() < 1e-9


def test_check_names_missing_topics_and_bad_ground_truth(newer_college_2021_fake, roots):
    evalio_root, _ = newer_college_2021_fake
    lobench, _ = roots
    source = evalio_root / "newer_college_2021" / "quad_easy"
    folder = lobench / "hilti_2022" / "basement_2"
    folder.mkdir(parents=True)
    shutil.copy(source / "2021-07-01-10-37-38-quad-easy.bag", folder / "exp14_basement_2.bag")
    (folder / "exp14_basement_2_imu.txt").write_text("1600000000.0 0 0 0 0 0 0 1\n1600000000.1 0 0 0 0 0\n")
    with pytest.raises(TrajectoryFileError, match=r"exp14_basement_2_imu.txt:2: expected 8 columns, found 6"):
        check("hilti_2022/basement_2")
    (folder / "exp14_basement_2_imu.txt").write_text("1600000000.0 0 0 0 0 0 0 1\n")
    result = runner.invoke(app, ["datasets", "check", "hilti_2022/basement_2"])
    assert result.exit_code == 2
    assert "topic /hesai/pandar is not in the bag; topics present: /os_cloud_node/imu (" in result.stderr
    assert "/os_cloud_node/points (3)" in result.stderr


@pytest.fixture(scope="module")
def multi_campus_fake(tmp_path_factory):
    """multi_campus/ntu_day_01: an IMU bag and a LiDAR bag, clouds stamped at the END of the sweep."""
    sim = rendered("synthetic_short/campus_atv_os1_128", 2)
    folder = tmp_path_factory.mktemp("mcd") / "multi_campus" / "ntu_day_01"
    folder.mkdir(parents=True)
    scans = list(sim.scans())
    sweep_ns = NS_PER_S // 10
    with _BagWriter(folder / "ntu_day_01_os1_128.bag", "ros1") as bag:
        connection = bag.connection("/os_cloud_node/points", POINTCLOUD2)
        for scan in scans:
            cloud = ouster_cloud(scan, sim.lidar.rows, sim.lidar.columns)
            bag.write(connection, scan.stamp_ns + sweep_ns, pointcloud2_message(
                bag, scan.stamp_ns + sweep_ns, "os_sensor", cloud, sim.lidar.rows, sim.lidar.columns))
    imu = sim.imu()
    keep = imu.stamps_ns <= scans[-1].stamp_ns + sweep_ns
    with _BagWriter(folder / "ntu_day_01_vn100.bag", "ros1") as bag:
        connection = bag.connection("/vn100/imu", IMU)
        for stamp, gyro, accel in zip(imu.stamps_ns[keep], imu.gyro[keep], imu.accel[keep]):
            bag.write(connection, int(stamp), imu_message(bag, int(stamp), gyro, accel, sim.imu_noise))
    write_native("multi_campus", folder / "pose_inW.csv", sim.ground_truth())  # already of the IMU
    return folder.parent.parent, sim, int(keep.sum())


def test_end_stamped_multi_campus_sequence_reads_as_start_stamped(multi_campus_fake, roots, monkeypatch):
    root, sim, imu_count = multi_campus_fake
    monkeypatch.setenv("LOBENCH_DATA", str(root))
    seq = open_sequence("multi_campus/ntu_day_01")
    for got, expected in zip(seq.scans(), sim.scans(), strict=True):
        _assert_scans_equal(got, expected)
    assert len(seq.imu()) == imu_count
    assert np.abs(seq.ground_truth().poses - sim.ground_truth().poses).max() < 1e-9
    report = check("multi_campus/ntu_day_01")
    assert report["topics"] == {"/os_cloud_node/points": 2, "/vn100/imu": imu_count}
    assert report["first_scan"]["stamp_s"] == sim.scans().__next__().stamp_s

    # evalio applies the same convention to the same files
    monkeypatch.setenv("EVALIO_DATA", str(root))
    theirs = open_evalio("evalio/multi_campus/ntu_day_01")
    for got, expected in zip(theirs.scans(), sim.scans(), strict=True):
        _assert_scans_equal(got, expected)


@pytest.fixture(scope="module")
def helipr_fake(tmp_path_factory):
    """helipr/kaist_05 as evalio stores it: Ouster/<ns>.bin sweeps, xsens_imu.csv, Ouster_gt.txt."""
    sim = rendered("synthetic_short/urban_road_car_os2_128", 2)
    folder = tmp_path_factory.mktemp("helipr") / "helipr" / "kaist_05"
    (folder / "Ouster").mkdir(parents=True)
    for scan in sim.scans():
        points = np.zeros(len(scan), dtype=helipr.OUSTER_POINT)
        for axis, key in enumerate("xyz"):
            points[key] = scan.points[:, axis]
        points["intensity"], points["ring"] = scan.intensity, scan.row
        points["t"] = np.round(scan.t * NS_PER_S).astype(np.uint32)
        points.tofile(folder / "Ouster" / f"{scan.stamp_ns}.bin")
    imu = sim.imu()
    filler = ",".join(["0"] * 10)
    with open(folder / "xsens_imu.csv", "w") as f:
        for stamp, gyro, accel in zip(imu.stamps_ns.tolist(), imu.gyro, imu.accel):
            f.write(f"{stamp},{filler},{','.join(map(repr, accel.tolist()))},{','.join(map(repr, gyro.tolist()))}\n")
    write_native("helipr", folder / "Ouster_gt.txt", sim.ground_truth().right_multiplied(helipr.IMU_T_LIDAR))
    return folder.parent.parent, sim


def test_helipr_folder_reads_like_evalio_reads_it(helipr_fake, roots, monkeypatch):
    root, sim = helipr_fake
    monkeypatch.setenv("LOBENCH_DATA", str(root))
    seq = open_sequence("helipr/kaist_05")
    ours = list(seq.scans())
    for got, expected in zip(ours, sim.scans(), strict=True):
        _assert_scans_equal(got, expected, same_cols=False)
        for row in np.unique(got.row):  # missing returns left out: col is the place along the ring
            assert np.array_equal(got.col[got.row == row], np.arange((got.row == row).sum()))
    assert np.array_equal(seq.imu().stamps_ns, sim.imu().stamps_ns)
    assert np.array_equal(seq.imu().gyro, sim.imu().gyro) and np.array_equal(seq.imu().accel, sim.imu().accel)
    assert np.abs(seq.ground_truth().poses - sim.ground_truth().poses).max() < 1e-9
    report = check("helipr/kaist_05")
    assert report["topics"] == {"Ouster/*.bin": 2, "xsens_imu.csv": len(sim.imu())}
    assert len(seq.digest()) == 64 and seq.digest() == open_public("helipr/kaist_05").digest()

    monkeypatch.setenv("EVALIO_DATA", str(root))
    theirs = list(open_evalio("evalio/helipr/kaist_05").scans())
    for got, expected in zip(theirs, ours, strict=True):
        _assert_scans_equal(got, expected)


def test_truncated_helipr_sweep_is_named(helipr_fake, tmp_path):
    root, _ = helipr_fake
    source = sorted((root / "helipr" / "kaist_05" / "Ouster").glob("*.bin"))[0]
    broken = tmp_path / source.name
    broken.write_bytes(source.read_bytes()[:-7])
    with pytest.raises(DatasetFormatError, match=rf"{broken}: .* not a whole number of 26-byte Ouster points"):
        helipr.read_ouster_bin(broken, int(source.stem))


@pytest.fixture(scope="module")
def botanic_garden_fake(tmp_path_factory):
    """botanic_garden/b1005_00: Velodyne clouds stamped at the END, point times negative from that stamp."""
    sim = rendered("synthetic_short/forest_trail_atv_vlp16", 2)
    folder = tmp_path_factory.mktemp("bg") / "botanic_garden" / "b1005_00"
    folder.mkdir(parents=True)
    # the velodyne driver's point: rings counted from the lowest beam, time in float32 seconds
    velodyne = np.dtype({"names": ["x", "y", "z", "intensity", "ring", "time"],
                         "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
                         "offsets": [0, 4, 8, 16, 20, 24], "itemsize": 32})
    sweep_ns = NS_PER_S // 10
    imu = sim.imu()
    with _BagWriter(folder / "1005_00.bag", "ros1") as bag:
        clouds, imus = bag.connection("/velodyne_points", POINTCLOUD2), bag.connection("/imu/data", IMU)
        for stamp, gyro, accel in zip(imu.stamps_ns.tolist(), imu.gyro, imu.accel):
            if stamp <= sim.scans().__next__().stamp_ns + 2 * sweep_ns:
                bag.write(imus, stamp, imu_message(bag, stamp, gyro, accel, sim.imu_noise))
        for scan in sim.scans():
            cloud = np.zeros(len(scan), dtype=velodyne)
            for axis, key in enumerate("xyz"):
                cloud[key] = scan.points[:, axis]
            cloud["intensity"], cloud["ring"] = scan.intensity, sim.lidar.rows - 1 - scan.row
            cloud["time"] = scan.t - 0.1
            end = scan.stamp_ns + sweep_ns
            bag.write(clouds, end, pointcloud2_message(bag, end, "velodyne", cloud, 1, len(scan)))
    imu_T_lidar = DATASETS["botanic_garden"].setup.imu_T_lidar
    write_native("botanic_garden", folder / "1005_00_GT_output.txt", sim.ground_truth().right_multiplied(imu_T_lidar))
    return folder.parent.parent, sim


def test_end_stamped_botanic_garden_sequence_reads_as_start_stamped(botanic_garden_fake, roots, monkeypatch):
    root, sim = botanic_garden_fake
    monkeypatch.setenv("LOBENCH_DATA", str(root))
    seq = open_sequence("botanic_garden/b1005_00")
    for got, expected in zip(seq.scans(), sim.scans(), strict=True):
        assert got.stamp_ns == expected.stamp_ns and np.array_equal(got.row, expected.row)
        assert np.array_equal(got.points, expected.points.astype(np.float32).astype(np.float64))
        assert np.abs(got.t - expected.t).max() < 1e-7  # float32 seconds
    assert "point_time" in seq.source_notes() and "sweep start though" not in seq.source_notes()["point_time"]
    assert np.abs(seq.ground_truth().poses - sim.ground_truth().poses).max() < 1e-9
    assert check("botanic_garden/b1005_00")["topics"]["/velodyne_points"] == 2
