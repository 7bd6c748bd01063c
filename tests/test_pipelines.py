"""The pipeline registry: lo_core, kiss_icp and evalio's compiled pipelines behind one name each,
and compiled code run in a process of its own, so its crash or hang fails the run and nothing else.

evalio is a test dependency, so its tests run in CI; without it they skip and say why.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import rendered
from lo_core.cli import app
from lo_core.isolated import IsolatedPipeline, PipelineCrashed, PipelineTimedOut
from lo_core.registry import UnknownPipelineError, get_pipeline, pipeline_names
from lo_core.run import RunSpec, compute_run
from lo_core.trajectory_files import read_trajectory

SHORT = "synthetic_short/forest_trail_atv_vlp16"
TESTS = Path(__file__).parent
runner = CliRunner()


def evalio_names() -> list[str]:
    try:
        import evalio.pipelines as pipelines
    except ImportError:
        return []
    return [f"evalio/{n}" for n in sorted(pipelines.all_pipelines())]


needs_evalio = pytest.mark.skipif(not evalio_names(), reason="evalio's pipelines need the evalio extra "
                                  "(pip install 'lo-bench[evalio]'), a test dependency")


def test_lo_core_and_kiss_icp_are_ordinary_entries():
    assert pipeline_names()[:2] == ["lo_core", "kiss_icp"]
    kiss = get_pipeline("kiss_icp")
    assert kiss.default_params()["deskew"] is False and kiss.default_params()["max_points_per_voxel"] == 20
    assert kiss.describe({"deskew": True, "voxel_size": 0.5}) == "kiss_icp deskew=true, voxel_size=0.5"
    assert get_pipeline("lo_core").describe({}) == "lo_core (paper base case)"
    assert "reference_loam" in get_pipeline("lo_core").preset_names() and kiss.preset_names() == []
    with pytest.raises(UnknownPipelineError, match="unknown pipeline 'kiss'.*did you mean kiss_icp or evalio/kiss"):
        get_pipeline("kiss")


def test_pipelines_list_prints_every_entry_with_its_parameters():
    listed = json.loads(runner.invoke(app, ["pipelines", "list", "--json"]).output)
    rows = {r["name"]: r for r in listed["pipelines"]}
    assert set(rows) == set(pipeline_names()) and {"lo_core", "kiss_icp", *evalio_names()} <= set(rows)
    assert rows["kiss_icp"]["params"] == get_pipeline("kiss_icp").default_params()
    assert rows["kiss_icp"]["schema"]["properties"]["deskew"]["type"] == "boolean"
    table = runner.invoke(app, ["pipelines", "list"], env={"COLUMNS": "80"}).output
    assert "kiss_icp" in table and max(len(line) for line in table.splitlines()) <= 80
    shown = runner.invoke(app, ["pipelines", "show", "kiss_icp"]).output
    assert "  deskew = false" in shown and "  max_points_per_voxel = 20" in shown
    unknown = runner.invoke(app, ["pipelines", "show", "nope"])
    assert unknown.exit_code == 2 and "unknown pipeline 'nope'" in unknown.output


@needs_evalio
def test_evalio_entries_are_typed_by_evalios_own_defaults():
    import evalio.pipelines as pipelines

    for name in evalio_names():
        entry = get_pipeline(name)
        assert entry.default_params() == dict(pipelines.get_pipeline(name.removeprefix("evalio/")).default_params())
    genz = get_pipeline("evalio/genz")
    assert genz.config(overrides={"voxel_size": 1}).voxel_size == 1.0
    with pytest.raises(ValueError, match="voxel_size"):
        genz.config(overrides={"voxel_size": "coarse"})
    with pytest.raises(ValueError, match="extra"):
        genz.config(overrides={"not_a_param": 1})


@needs_evalio
@pytest.mark.parametrize("name", evalio_names() or ["evalio/none"])
def test_each_evalio_pipeline_runs_through_the_cli(name, tmp_path):
    out = tmp_path / "traj.csv"
    setting = ["--set", "voxel_size=0.5"] if name == "evalio/genz" else []  # a field of its own, by name
    result = runner.invoke(app, ["odometry", SHORT, "--pipeline", name, "--scans", "6", "--out", str(out), "--json",
                                 *setting])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output.strip().splitlines()[-1])
    trajectory = read_trajectory(out)
    assert len(trajectory) == 6 and np.isfinite(trajectory.poses).all()
    header = trajectory.metadata
    assert header["pipeline"] == name and header["pipeline_version"] == get_pipeline(name).version()
    assert header["pipeline_params"]["lobench"]["params_as_run"] == {
        k: v for k, v in header["pipeline_params"].items() if k != "lobench"}
    if setting:
        assert header["pipeline_params"]["voxel_size"] == 0.5
    assert summary["matched_poses"] == 6 and summary["scan_median_ms"] > 0


@needs_evalio
def test_evalio_kiss_with_kiss_icps_parameters_gives_kiss_icps_trajectory():
    """Both wrap the same library: equal poses check the conventions (frames, stamps, extrinsics)."""
    seq = rendered(SHORT, 20)
    kiss = RunSpec("kiss_icp", get_pipeline("kiss_icp").config({"voxel_size": 1.0, "max_range": seq.lidar.max_range}))
    compiled = RunSpec("evalio/kiss", get_pipeline("evalio/kiss").config({"voxel_size": 1.0, "max_num_threads": 1}))
    a, _ = compute_run(seq, kiss)
    b, _ = compute_run(seq, compiled)
    np.testing.assert_array_equal(a.trajectory.stamps_ns, b.trajectory.stamps_ns)
    np.testing.assert_allclose(a.trajectory.poses, b.trajectory.poses, atol=1e-9)
    assert np.linalg.norm(a.trajectory.poses[-1, :3, 3] - a.trajectory.poses[0, :3, 3]) > 1.0  # it moved


def _faulty(how: str, at: int = 2, timeout: float = 20.0) -> IsolatedPipeline:
    return IsolatedPipeline("faulty", "faulty_pipelines:Faulty", (how, at), scan_timeout_s=timeout)


@pytest.fixture
def importable_faults(monkeypatch):
    """The child process imports the faulty pipelines from this directory."""
    monkeypatch.setenv("PYTHONPATH", str(TESTS))


@pytest.mark.parametrize("how, error, words", [
    ("segfault", PipelineCrashed, r"faulty crashed on scan 3 \(stamp [\d.]+ s\) \(signal SIGSEGV\); its last words: faulty pipeline: going to segfault"),
    ("abort", PipelineCrashed, r"(?s)signal SIGABRT.*terminate called after throwing"),
    ("raise", RuntimeError, r"faulty failed on scan 3 \(stamp [\d.]+ s\): ValueError: no features in this scan"),
])
def test_a_pipeline_that_dies_fails_with_its_message(importable_faults, how, error, words):
    seq = rendered(SHORT, 4)
    pipeline = _faulty(how)
    scans = list(seq.scans(4))
    for scan in scans[:2]:
        pose, report = pipeline.process(scan)
        np.testing.assert_array_equal(pose, np.eye(4))
        assert report.seconds > 0  # timed inside its own process
    with pytest.raises(error, match=words):
        pipeline.process(scans[2])
    pipeline.close()


def test_a_pipeline_that_hangs_is_stopped_at_its_timeout(importable_faults):
    import time

    seq = rendered(SHORT, 4)
    pipeline = _faulty("hang", at=0, timeout=1.5)
    started = time.monotonic()
    with pytest.raises(PipelineTimedOut, match=r"faulty took more than 1.5 s on scan 1 \(stamp [\d.]+ s\) and was stopped"):
        pipeline.process(next(iter(seq.scans(1))))
    assert time.monotonic() - started < 10
    assert pipeline._child.poll() is not None  # killed, not left behind
    pipeline.close()


def test_a_pipeline_that_cannot_start_says_why(importable_faults):
    with pytest.raises(RuntimeError, match="faulty failed while starting: RuntimeError: no licence"):
        IsolatedPipeline("faulty", "faulty_pipelines:failing_to_start", ("no licence",), scan_timeout_s=20)


def test_a_run_whose_pipeline_crashes_fails_and_writes_no_trajectory(importable_faults, tmp_path, monkeypatch):
    """Through the run function the CLI and the workers call, with an entry registered the way any is."""
    from pydantic import BaseModel

    from lo_core import registry

    class FaultyConfig(BaseModel):
        how: str = "segfault"
        at: int = 2

    entry = registry.PipelineEntry(
        "test_faulty", "crashes on its third scan", FaultyConfig,
        lambda config, sequence, threads, timeout: IsolatedPipeline(
            "test_faulty", "faulty_pipelines:Faulty", (config.how, config.at), scan_timeout_s=timeout),
        lambda: "0")
    monkeypatch.setitem(registry._ENTRIES, "test_faulty", entry)
    seq = rendered(SHORT, 4)
    out = tmp_path / "traj.csv"
    with pytest.raises(PipelineCrashed, match=r"test_faulty crashed on scan 3 .*signal SIGSEGV"):
        compute_run(seq, RunSpec("test_faulty"), out)
    assert not out.exists()
    finished, _ = compute_run(seq, RunSpec("test_faulty", FaultyConfig(at=10)), out)  # the next run is unaffected
    assert len(finished.reports) == 4 and out.exists()


def test_the_baselines_spec_runs_every_registered_pipeline():
    import yaml

    from service.ablation import expand, parse_spec

    spec = parse_spec(yaml.safe_load((TESTS.parent / "examples" / "baselines.yaml").read_text()))
    planned = expand(spec, 10_000)
    assert {p.definition.pipeline for p in planned} == set(pipeline_names())
    assert not any(get_pipeline(p.definition.pipeline).oracle_fields(
        get_pipeline(p.definition.pipeline).config_model.model_validate(p.definition.params)) for p in planned)
