"""``lobench reproduce``: the claim rules on hand-made ablation tables, and a tiny real reproduction."""

from __future__ import annotations

import re

import pytest
import yaml
from typer.testing import CliRunner

from lo_core.metrics import percent_change
from service.cli import app
from service.reproduce import (
    HELD,
    INCONCLUSIVE,
    NOT_HELD,
    PAPER_SPECS,
    claim_curvature,
    claim_dewarp,
    claim_edges,
    claim_epsilon,
    claim_initialization,
    claim_plane_to_plane,
    claim_point_features,
    judge,
    less,
    within,
)

runner = CliRunner()
HANDHELD = ["synthetic/campus_handheld_os1_64", "synthetic/campus_aggressive_os0_128"]
VEHICLE = ["synthetic/campus_atv_os1_128", "synthetic/urban_road_car_os2_128"]
STRUCTURED = ["synthetic/campus_handheld_os1_64", "synthetic/indoor_handheld_xt32"]
UNSTRUCTURED = ["synthetic/forest_trail_atv_vlp16", "synthetic/urban_road_car_os2_128"]


def table(values: dict[tuple[tuple[str, str], ...], dict[str, float]], baseline: dict[str, str]) -> dict:
    """An ablation table as analysis.ablation returns it, from point -> {sequence: value}."""
    entries = []
    for point, per_sequence in values.items():
        point = dict(point)
        base_point = tuple({**point, **baseline}.items())
        for sequence, value in per_sequence.items():
            base_value = values.get(base_point, {}).get(sequence)
            is_baseline = dict(base_point) == point
            entries.append({
                "sequence": sequence, "dataset": sequence.split("/")[0], "point": point, "value": value,
                "is_baseline": is_baseline, "variant": ",".join(f"{a}={v}" for a, v in point.items()),
                "percent_change": None if is_baseline or base_value is None else percent_change(value, base_value),
            })
    return {"entries": entries}


def axis(name, **variants):
    """{((name, label),): {sequence: value}} for each label."""
    return {((name, label),): seqs for label, seqs in variants.items()}


def same(sequences, value):
    return dict.fromkeys(sequences, value)


def test_comparisons_have_a_tie_band():
    assert less(1.0, 5.0) is True and less(5.0, 1.0) is False
    assert less(1.0, 1.5) is None and less(None, 1.0) is None and less(float("nan"), 1.0) is None
    assert within(3.0, -5.0) is True and within(30.0, 0.0) is False and within(None, 0.0) is None


def test_dewarp_held_failed_inconclusive():
    seqs = VEHICLE + HANDHELD
    held = table(axis("dewarp.method", none=same(seqs, 1.0), constant_velocity=same(seqs, 0.9),
                      imu=same(seqs, 0.7)), {"dewarp.method": "none"})
    finding = claim_dewarp(held)
    assert finding.verdict == HELD and "CV -10.0%" in finding.measured and "IMU -30.0%" in finding.measured
    imu_worse = table(axis("dewarp.method", none=same(seqs, 1.0), constant_velocity=same(seqs, 0.7),
                           imu=same(seqs, 0.9)), {"dewarp.method": "none"})
    assert claim_dewarp(imu_worse).verdict == NOT_HELD
    no_imu = table(axis("dewarp.method", none=same(seqs, 1.0), constant_velocity=same(seqs, 0.9)),
                   {"dewarp.method": "none"})
    assert claim_dewarp(no_imu).verdict == INCONCLUSIVE
    tie = table(axis("dewarp.method", none=same(seqs, 1.0), constant_velocity=same(seqs, 0.9),
                     imu=same(seqs, 0.895)), {"dewarp.method": "none"})
    assert claim_dewarp(tie).verdict == INCONCLUSIVE


def test_initialization_compares_cv_with_imu_by_motion():
    def init(cv_vehicle, cv_handheld):
        return table(axis("initialization.guess",
                          identity=same(VEHICLE + HANDHELD, 10.0),
                          constant_velocity={**same(VEHICLE, cv_vehicle), **same(HANDHELD, cv_handheld)},
                          imu=same(VEHICLE + HANDHELD, 1.0)), {"initialization.guess": "identity"})

    held = claim_initialization(init(0.5, 2.0))
    assert held.verdict == HELD
    assert "vehicle twins -50.0%" in held.measured and "handheld twins +100.0%" in held.measured
    assert claim_initialization(init(2.0, 2.0)).verdict == NOT_HELD
    only_vehicles = table(axis("initialization.guess", identity=same(VEHICLE, 10.0),
                               constant_velocity=same(VEHICLE, 0.5), imu=same(VEHICLE, 1.0)),
                          {"initialization.guess": "identity"})
    assert claim_initialization(only_vehicles).verdict == INCONCLUSIVE


def test_curvature_similar_within_the_band():
    seqs = VEHICLE
    assert claim_curvature(table(axis("features.curvature", loam=same(seqs, 1.0), scanline_eigen=same(seqs, 1.05),
                                      nn_eigen=same(seqs, 0.97)), {"features.curvature": "loam"})).verdict == HELD
    assert claim_curvature(table(axis("features.curvature", loam=same(seqs, 1.0), scanline_eigen=same(seqs, 1.05),
                                      nn_eigen=same(seqs, 1.6)), {"features.curvature": "loam"})).verdict == NOT_HELD
    assert claim_curvature(table(axis("features.curvature", loam=same(seqs, 1.0)),
                                 {"features.curvature": "loam"})).verdict == INCONCLUSIVE


def epsilon_table(values: dict[tuple[str, str], float]) -> dict:
    seqs = VEHICLE
    return table({(("registration.epsilon", e), ("initialization.method", m)): same(seqs, v)
                  for (e, m), v in values.items()}, {"registration.epsilon": "0.0"})


def test_epsilon_worse_than_zero_and_point_to_point_most_sensitive():
    held = {("0.0", "ground_truth"): 1.0, ("0.0", "constant_velocity"): 1.02,
            ("0.1", "ground_truth"): 1.2, ("0.1", "constant_velocity"): 1.3,
            ("1.0", "ground_truth"): 1.5, ("1.0", "constant_velocity"): 3.0}
    finding = claim_epsilon(epsilon_table(held))
    assert finding.verdict == HELD, finding.conditions
    assert finding.details["init_sensitivity_percent"]["1.0"] == pytest.approx(100.0)
    helps = {**held, ("0.1", "ground_truth"): 0.8}
    assert claim_epsilon(epsilon_table(helps)).verdict == NOT_HELD
    not_most_sensitive = {**held, ("0.1", "constant_velocity"): 5.0}
    assert claim_epsilon(epsilon_table(not_most_sensitive)).verdict == NOT_HELD


def test_plane_to_plane():
    seqs = VEHICLE
    base = {"registration.planar_residual": "point_to_plane"}
    assert claim_plane_to_plane(table(axis("registration.planar_residual", point_to_plane=same(seqs, 1.0),
                                           plane_to_plane=same(seqs, 0.8)), base)).verdict == HELD
    assert claim_plane_to_plane(table(axis("registration.planar_residual", point_to_plane=same(seqs, 1.0),
                                           plane_to_plane=same(seqs, 1.005)), base)).verdict == INCONCLUSIVE


def test_point_features_far_more_sensitive():
    seqs = VEHICLE

    def features(point_identity):
        values = {}
        for feature, gt, cv, identity in (("planar", 1.0, 1.05, 1.2), ("point", 1.0, 2.0, point_identity)):
            for method, v in (("ground_truth", gt), ("constant_velocity", cv), ("identity", identity)):
                values[(("features.types", feature), ("initialization.method", method))] = same(seqs, v)
        return table(values, {"initialization.method": "ground_truth"})

    assert claim_point_features(features(10.0)).verdict == HELD
    assert claim_point_features(features(1.3)).verdict == NOT_HELD


def test_edges_help_where_unstructured():
    def edges(unstructured, structured):
        planar = same(UNSTRUCTURED + STRUCTURED, 1.0)
        with_edges = {**same(UNSTRUCTURED, unstructured), **same(STRUCTURED, structured)}
        return table(axis("features.types", planar=planar, planar_edge=with_edges), {"features.types": "planar"})

    assert claim_edges(edges(0.6, 0.98)).verdict == HELD
    assert claim_edges(edges(0.98, 0.6)).verdict == NOT_HELD
    assert claim_edges(edges(0.6, 0.7)).verdict == NOT_HELD  # edges matter a lot in structured worlds too


def test_no_data_makes_every_claim_inconclusive():
    findings = judge({})
    assert [f.number for f in findings] == [1, 2, 3, 4, 5, 6, 7]
    assert {f.verdict for f in findings} == {INCONCLUSIVE}


TINY = ["--sequences", "synthetic_short/forest_trail_atv_vlp16", "--scans", "6", "--metric", "rte_trans_m@2",
        "--workers", "2", "--quiet"]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    home = tmp_path_factory.mktemp("reproduce")
    url = f"sqlite:///{home / 'lobench.db'}"
    out = home / "docs" / "reproduction.md"
    result = runner.invoke(app, ["reproduce", *TINY, "--database", url, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return home, url, out


def test_reproduce_writes_one_row_per_conclusion(reproduced):
    _, _, out = reproduced
    text = out.read_text()
    assert "lobench reproduce --sequences synthetic_short/forest_trail_atv_vlp16 --scans 6" in text.split("\n\n")[1]
    rows = [line for line in text.splitlines() if re.match(r"\| \d \|", line)]
    assert [int(r.split("|")[1]) for r in rows] == [1, 2, 3, 4, 5, 6, 7]
    verdicts = [r.rsplit("|", 2)[1].strip().strip("*") for r in rows]
    assert set(verdicts) <= {HELD, NOT_HELD, INCONCLUSIVE}
    # one forest twin only: nothing to compare it with on the structured side, nor handheld motion
    assert verdicts[6] != HELD and verdicts[1] != HELD
    assert re.search(r"median vs none: CV [+-]\d+\.\d%", rows[0])
    assert "; 6 scans per run;" in text and "A reduced run" in text
    assert re.search(r"minutes in all \(\d+\.\d CPU-minutes: about \d+ minutes on 2 idle cores\)", text)
    assert "### Time per experiment" in text and "8_window" in text


def test_reproduce_draws_each_experiment_beside_the_findings(reproduced):
    _, _, out = reproduced
    text = out.read_text()
    stems = [f"{n}_{name}" for n, name in enumerate(["initialization", "dewarp", "curvature", "pseudo_epsilon",
                                                     "plane_to_plane", "features_init", "edges"], start=1)]
    linked = re.findall(r"!\[[^\]]*\]\((reproduction/[^)]+)\)", text)
    assert sorted(linked) == [f"reproduction/{s}.png" for s in stems]  # 6 scans: no RTE-window figure
    for link in linked:
        png = (out.parent / link).read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000


def test_report_from_a_spec_file_runs_it_locally(reproduced):
    home, url, _ = reproduced
    spec = yaml.safe_load((PAPER_SPECS / "7_edges.yaml").read_text())
    spec.update(sequences=["synthetic_short/forest_trail_atv_vlp16"], scans=6)
    spec_file = home / "edges.yaml"
    spec_file.write_text(yaml.safe_dump(spec))
    out = home / "edges-report"
    # the runs are the reproduction's, already in the database: nothing is computed again
    result = runner.invoke(app, ["report", str(spec_file), "--out", str(out), "--database", url,
                                 "--metric", "rte_trans_m@2"])
    assert result.exit_code == 0, result.output
    assert (out / "ablation.svg").exists()
    assert "| botanic_garden twin | features.types=planar_edge | 1 |" in (out / "summary.md").read_text()


def test_bad_option_fails_before_running(tmp_path):
    url = f"sqlite:///{tmp_path / 'lobench.db'}"
    result = runner.invoke(app, ["reproduce", "--sequences", "nothing/*", "--database", url,
                                 "--out", str(tmp_path / "r.md")])
    assert result.exit_code != 0 and "--sequences: 'nothing/*' matches no catalogue sequence" in result.output
    assert list(tmp_path.iterdir()) == []
