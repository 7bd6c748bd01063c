"""``lobench evaluate``, in process via CliRunner and through the installed console script."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from typer.testing import CliRunner

from lo_core.cli import app
from lo_core.metrics import evaluate
from lo_core.trajectory_files import ground_truth_header, write_trajectory
from lo_core.types import Trajectory

REQUIRED_KEYS = {
    "ate_trans_m",
    "ate_rot_deg",
    "rte_trans_m",
    "rte_rot_deg",
    "window",
    "matched_poses",
    "unmatched_estimate",
    "unmatched_ground_truth",
    "summary",
}

runner = CliRunner()


def line_trajectory(count: int, step_m: float, metadata: dict | None = None) -> Trajectory:
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, 0, 3] = step_m * np.arange(count)
    poses[:, 1, 3] = 0.01 * np.sin(np.arange(count))
    return Trajectory(np.arange(count) * 100_000_000, poses, metadata or {})


@pytest.fixture()
def files(tmp_path):
    gt = tmp_path / "gt.csv"
    estimate = tmp_path / "estimate.tum"
    write_trajectory(line_trajectory(301, 1.0, ground_truth_header("synthetic/line")), gt)
    write_trajectory(line_trajectory(301, 1.01), estimate)
    return estimate, gt


def run_json(*args: str) -> dict:
    result = runner.invoke(app, ["evaluate", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_json_has_the_required_keys_and_values(files):
    estimate, gt = files
    printed = run_json(str(estimate), "--gt", str(gt))
    assert REQUIRED_KEYS <= printed.keys()
    assert printed["window"] == "10s"
    assert printed["summary"] == "rmse"
    assert printed["matched_poses"] == 301
    assert printed["rte_trans_m"] == pytest.approx(1.0, abs=1e-9)
    expected = evaluate(line_trajectory(301, 1.01), line_trajectory(301, 1.0))
    for key in REQUIRED_KEYS:
        assert printed[key] == pytest.approx(expected[key])


def test_options_reach_the_metrics(files):
    estimate, gt = files
    printed = run_json(
        str(estimate), "--gt", str(gt), "--window", "30m", "--align", "umeyama",
        "--summary", "median", "--tolerance", "0.01", "--format", "tum", "--gt-format", "evalio",
    )
    expected = evaluate(
        line_trajectory(301, 1.01), line_trajectory(301, 1.0), "30m", 0.01, "umeyama", "median"
    )
    assert printed == pytest.approx(expected)


def test_window_longer_than_the_run_prints_null(files):
    estimate, gt = files
    printed = run_json(str(estimate), "--gt", str(gt), "--window", "1000s")
    assert printed["rte_trans_m"] is None and printed["rte_windows"] == 0


def test_table_output(files):
    estimate, gt = files
    result = runner.invoke(app, ["evaluate", str(estimate), "--gt", str(gt), "--window", "100"])
    assert result.exit_code == 0, result.output
    assert "ATE" in result.stdout and "RTE (100 scans, 201 windows)" in result.stdout
    assert "1.0000" in result.stdout  # 100 scans of 1 % scale drift


def test_bad_file_names_file_and_line(files, tmp_path):
    _, gt = files
    bad = tmp_path / "bad.tum"
    bad.write_text("0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n0.2 0 0 oops 0 0 0 1\n")
    result = runner.invoke(app, ["evaluate", str(bad), "--gt", str(gt), "--json"])
    assert result.exit_code == 2
    assert f"{bad}:3:" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--window", "10x"], "cannot parse window"), (["--tolerance", "-1"], "tolerance")],
)
def test_bad_options_fail_cleanly(files, args, message):
    estimate, gt = files
    result = runner.invoke(app, ["evaluate", str(estimate), "--gt", str(gt), *args])
    assert result.exit_code == 2
    assert message in result.stderr


def test_gt_may_name_a_catalogue_sequence(tmp_path):
    from lo_core.catalogue import open_sequence

    name = "synthetic_short/forest_trail_atv_vlp16"
    truth = open_sequence(name).ground_truth()
    estimate = tmp_path / "est.csv"
    write_trajectory(Trajectory(truth.stamps_ns[:50], truth.poses[:50]), estimate, format="evalio")
    result = runner.invoke(app, ["evaluate", str(estimate), "--gt", name, "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["ate_trans_m"] < 1e-9 and json.loads(result.stdout)["matched_poses"] == 50
    unknown = runner.invoke(app, ["evaluate", str(estimate), "--gt", "nowhere/x"])
    assert unknown.exit_code == 2 and "no such file, and no catalogue sequence of that name" in unknown.stderr


def test_missing_file(files, tmp_path):
    estimate, _ = files
    missing = tmp_path / "missing.csv"
    result = runner.invoke(app, ["evaluate", str(estimate), "--gt", str(missing)])
    assert result.exit_code == 2
    assert str(missing) in result.stderr


def test_help():
    result = runner.invoke(app, ["evaluate", "--help"])
    assert result.exit_code == 0
    assert "--window" in result.stdout and "--gt" in result.stdout


def test_installed_console_script(files, tmp_path):
    estimate, gt = files
    completed = subprocess.run(
        ["lobench", "evaluate", str(estimate), "--gt", str(gt), "--json"],
        capture_output=True, text=True, timeout=120,
    )
    assert completed.returncode == 0, completed.stderr
    assert REQUIRED_KEYS <= json.loads(completed.stdout).keys()

    bad = tmp_path / "bad.csv"
    bad.write_text("# timestamp, x, y, z, qx, qy, qz, qw\n1.000000000,0,0,0,0,0,0,1\n0.5,0,0,0,0,0,0,1\n")
    completed = subprocess.run(
        ["lobench", "evaluate", str(bad), "--gt", str(gt)], capture_output=True, text=True, timeout=120
    )
    assert completed.returncode != 0
    assert f"{bad}:3:" in completed.stderr
