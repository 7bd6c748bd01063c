"""``lobench report``: figures, page and summary from stored results (filled in, not computed)."""

from __future__ import annotations

import base64
import re
import xml.etree.ElementTree as ET

import matplotlib.image
import numpy as np
import pytest
from typer.testing import CliRunner

from service import crud
from service.ablation import expand, parse_spec
from service.cli import app
from service.core.db import session_factory, upgrade
from service.models import Metric, Run, RunState
from service.palette import DATASET_COLOURS, OTHER_COLOUR, dataset_colour, dataset_group
from service.report import ReportError, collect_from, write_report

runner = CliRunner()
SVG = "{http://www.w3.org/2000/svg}"
SEQS = ["synthetic_short/campus_handheld_os1_64", "synthetic_short/urban_road_car_os2_128",
        "synthetic_short/forest_trail_atv_vlp16"]
SPEC = {"name": "dewarping", "sequences": SEQS, "scans": 5, "metrics": ["rte_trans_m@10s"],
        "grid": {"dewarp.method": ["none", "constant_velocity", "imu"]}, "baseline": {"dewarp.method": "none"}}
#: invented RTE@10s per (dewarp, sequence); IMU on the forest twin is 4x worse (+300 %, the log part of the axis)
VALUES = {"none": [1.0, 2.0, 0.5], "constant_velocity": [0.8, 2.2, 0.45], "imu": [0.5, 1.0, 2.0]}
WINDOWS_S = (1, 2, 5, 10, 20)


def store(url: str, fail: tuple[str, str] | None = None) -> int:
    """The spec submitted and its runs done with the invented values, RTE at several windows;
    ``fail`` = (dewarp, sequence) of a run that failed instead."""
    upgrade(url)
    spec = parse_spec(SPEC)
    with session_factory(url)() as s:
        sub = crud.submit_experiment(s, spec, expand(spec, 100))
        for run in s.query(Run).all():
            method = run.params["dewarp"]["method"]
            if (method, run.sequence) == fail:
                run.state, run.error = RunState.failed, "scan 3: too few correspondences"
                continue
            value = VALUES[method][SEQS.index(run.sequence)]
            run.state = RunState.done
            for w in WINDOWS_S:
                s.add(Metric(run_id=run.id, name=f"rte_trans_m@{w}s", value=value * w / 10))
            s.add(Metric(run_id=run.id, name="ate_trans_m", value=value))
        s.commit()
        return sub.experiment.id


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    url = f"sqlite:///{tmp_path_factory.mktemp('report') / 'lobench.db'}"
    return url, store(url)


@pytest.fixture(scope="module")
def report_dir(stored, tmp_path_factory):
    url, experiment_id = stored
    out = tmp_path_factory.mktemp("reports") / "dewarping"
    result = runner.invoke(app, ["report", str(experiment_id), "--out", str(out), "--database", url])
    assert result.exit_code == 0, result.output
    return out


def percent(a, b):
    return 100 * (a - b) / b


def test_palette_is_the_papers_and_twins_take_their_datasets_colour():
    # Table I: HeLiPR is color5, Botanic Garden color6, Newer College 2020 color0
    assert DATASET_COLOURS["helipr"] == "#ca9161" and DATASET_COLOURS["botanic_garden"] == "#fbafe4"
    assert dataset_colour("synthetic/urban_road_car_os2_128", "synthetic") == "#ca9161"
    assert dataset_colour("synthetic_short/campus_handheld_os1_64", "synthetic_short") == "#0173b2"
    assert dataset_colour("hilti_2022/basement_2", "hilti_2022") == DATASET_COLOURS["hilti_2022"]
    assert dataset_colour("folder/x", "folder") == OTHER_COLOUR not in DATASET_COLOURS.values()
    assert dataset_group("synthetic/urban_road_car_os2_128", "synthetic") == "helipr twin"
    assert dataset_group("helipr/roundabout01", "helipr") == "helipr"


def test_files_are_valid_images_of_real_size(report_dir):
    names = sorted(p.name for p in report_dir.iterdir())
    assert names == ["ablation.png", "ablation.svg", "medians.png", "medians.svg", "report.html", "summary.md",
                     "window.png", "window.svg"]
    for stem in ("ablation", "medians", "window"):
        png = report_dir / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        pixels = matplotlib.image.imread(png)
        assert pixels.shape[0] > 300 and pixels.shape[1] > 300
        rgb = (pixels[..., :3].reshape(-1, 3) * 255).astype(np.uint32)
        assert len(np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2])) > 20  # drawn, not blank
        root = ET.parse(report_dir / f"{stem}.svg").getroot()
        assert root.tag == f"{SVG}svg" and len(list(root.iter(f"{SVG}path"))) > 20


def points_of(svg_root, column):
    """The fill colours of a column's dots (one SVG group per dataset group in each column)."""
    groups = [g for g in svg_root.iter(f"{SVG}g") if (g.get("id") or "").startswith(f"points-{column}-")]
    return [re.search(r"fill: (#[0-9a-f]{6})", u.get("style")).group(1) for g in groups for u in g.iter(f"{SVG}use")]


def test_ablation_figure_has_one_dot_per_sequence_per_variant_in_dataset_colours(report_dir):
    root = ET.parse(report_dir / "ablation.svg").getroot()
    expected = sorted(dataset_colour(s, "synthetic_short") for s in SEQS)
    # columns: the two variants compared with no dewarping, in the spec's order
    assert sorted(points_of(root, 0)) == expected
    assert sorted(points_of(root, 1)) == expected
    assert points_of(root, 2) == []


def test_axis_is_symmetric_log_past_100_percent(stored):
    from service.report import ablation_figure, window_figure

    data = collect_from(*stored)
    ax = ablation_figure(data).axes[0]
    assert ax.get_yscale() == "symlog" and ax.yaxis.get_transform().linthresh == 100
    assert ax.get_ylim()[1] > percent(2.0, 0.5)  # the +300 % dot is inside the axis
    lines = window_figure(data).axes[0].lines
    assert len(lines) == len(SEQS)
    assert list(lines[0].get_xdata()) == list(WINDOWS_S)


def test_html_is_self_contained(report_dir):
    page = (report_dir / "report.html").read_text()
    assert not re.search(r"https?://", page)
    assert "<script" not in page and "<link" not in page
    sources = re.findall(r"src='([^']*)'", page)
    assert len(sources) == 3 and all(s.startswith("data:image/svg+xml;base64,") for s in sources)
    ET.fromstring(base64.b64decode(sources[0].split(",", 1)[1]))
    for sequence in SEQS:
        assert sequence in page


def test_summary_has_one_row_per_dataset_and_variant(report_dir):
    rows = [line.split(" | ") for line in (report_dir / "summary.md").read_text().splitlines()
            if line.startswith("| ") and not line.startswith("| dataset")]
    cells = {(r[0].lstrip("| "), r[1]): r for r in rows}
    groups = ["newer_college_2020 twin", "helipr twin", "botanic_garden twin", "all"]
    variants = ["dewarp.method=constant_velocity", "dewarp.method=imu"]
    assert sorted(cells) == sorted((g, v) for g in groups for v in variants) and len(rows) == len(cells)
    imu_all = cells[("all", "dewarp.method=imu")]
    changes = [percent(VALUES["imu"][i], VALUES["none"][i]) for i in range(3)]
    assert float(imu_all[3]) == pytest.approx(np.median(changes), abs=0.05)
    assert (imu_all[2], imu_all[5], imu_all[6].rstrip(" |")) == ("3", "2", "1")


def test_other_metric_and_no_window_figure_for_ate(stored, tmp_path):
    url, experiment_id = stored
    out = tmp_path / "ate"
    result = runner.invoke(app, ["report", str(experiment_id), "--out", str(out), "--database", url,
                                 "--metric", "ate_trans_m"])
    assert result.exit_code == 0, result.output
    assert not (out / "window.png").exists() and (out / "ablation.png").exists()
    assert "`ate_trans_m`" in (out / "summary.md").read_text()


def test_unknown_experiment_fails_clearly_and_writes_nothing(stored, tmp_path):
    url, _ = stored
    out = tmp_path / "out"
    result = runner.invoke(app, ["report", "999", "--out", str(out), "--database", url])
    assert result.exit_code != 0 and "experiment 999: no such experiment" in result.output
    assert not out.exists()
    missing = tmp_path / "nowhere.db"
    result = runner.invoke(app, ["report", "1", "--out", str(out), "--database", f"sqlite:///{missing}"])
    assert result.exit_code != 0 and "no such database" in result.output
    assert not missing.exists() and not out.exists()
    result = runner.invoke(app, ["report", "not-a-spec.yaml", "--out", str(out), "--database", url])
    assert result.exit_code != 0 and "neither an experiment id nor a spec file" in result.output
    assert list(tmp_path.iterdir()) == []


def test_an_existing_report_is_kept_unless_forced(stored, report_dir):
    url, experiment_id = stored
    before = (report_dir / "summary.md").read_text()
    result = runner.invoke(app, ["report", str(experiment_id), "--out", str(report_dir), "--database", url])
    assert result.exit_code != 0 and "--force" in result.output
    assert (report_dir / "summary.md").read_text() == before


def test_a_failure_while_writing_leaves_nothing(stored, tmp_path):
    data = collect_from(*stored)
    data.metric = "not a metric"  # the window figure, drawn after the others, cannot name its metric
    with pytest.raises(ValueError):
        write_report(data, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_nothing_to_report_yet_is_an_error(tmp_path):
    url = f"sqlite:///{tmp_path / 'empty.db'}"
    upgrade(url)
    spec = parse_spec(SPEC)
    with session_factory(url)() as s:
        experiment_id = crud.submit_experiment(s, spec, expand(spec, 100)).experiment.id
    with pytest.raises(ReportError, match=r"no run has a value of rte_trans_m@10s yet \(0 of 9 runs done\)"):
        collect_from(url, experiment_id)


def test_failed_runs_are_named_and_left_out(tmp_path):
    url = f"sqlite:///{tmp_path / 'lobench.db'}"
    experiment_id = store(url, fail=("imu", SEQS[2]))
    out = tmp_path / "out"
    write_report(collect_from(url, experiment_id), out)
    summary = (out / "summary.md").read_text()
    assert "8 done, 0 running, 0 queued, 1 failed" in summary
    assert f"- {SEQS[2]} (dewarp.method=imu): scan 3: too few correspondences" in summary
    assert "| all | dewarp.method=imu | 2 | -50.0 |" in summary
    assert "too few correspondences" in (out / "report.html").read_text()
    root = ET.parse(out / "ablation.svg").getroot()
    assert len(points_of(root, 1)) == 2
