"""Ablation specs: validation with field paths, cartesian expansion, named variants, run keys."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from lo_core.kiss_icp_baseline import KissIcpConfig

from service.ablation import SpecError, baseline_point, expand, parse_spec, variant_label

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SHORT = "synthetic_short/campus_handheld_os1_64"


def spec(**fields):
    return parse_spec({"name": "t", "sequences": [SHORT], **fields})


def test_grid_is_the_cartesian_product_over_sequences():
    s = spec(sequences=["synthetic_short/*"], grid={"dewarp.method": ["none", "imu"],
                                                     "registration.epsilon": [0.0, 0.1, 0.5]})
    planned = expand(s, max_runs=10_000)
    assert len(planned) == 21 * 2 * 3
    assert len({p.key for p in planned}) == 126
    assert {p.variant for p in planned} == {f"dewarp.method={d},registration.epsilon={e}"
                                            for d in ("none", "imu") for e in ("0.0", "0.1", "0.5")}
    run = next(p for p in planned if p.point == {"dewarp.method": "imu", "registration.epsilon": "0.5"})
    assert run.definition.params["dewarp"]["method"] == "imu"
    assert run.definition.params["registration"]["epsilon"] == 0.5


def test_empty_grid_is_one_run_per_sequence_of_the_base():
    planned = expand(spec(base={"features": {"curvature": "nn_eigen"}}), 100)
    assert len(planned) == 1 and planned[0].variant == "base"
    assert planned[0].definition.params["features"]["curvature"] == "nn_eigen"


def test_named_variants_of_a_field_and_of_a_non_field_axis():
    s = spec(grid={
        "features.types": {"planar": ["planar"], "planar_edge": ["planar", "edge"]},
        "residual": {"p2plane": {"registration.planar_residual": "point_to_plane"},
                     "pseudo_0.1": {"registration.planar_residual": "pseudo_point_to_plane",
                                    "registration.epsilon": 0.1}},
    })
    planned = {p.variant: p for p in expand(s, 100)}
    assert set(planned) == {f"features.types={f},residual={r}" for f in ("planar", "planar_edge")
                            for r in ("p2plane", "pseudo_0.1")}
    p = planned["features.types=planar,residual=pseudo_0.1"].definition.params
    assert p["features"]["types"] == ["planar"]
    assert p["registration"]["planar_residual"] == "pseudo_point_to_plane" and p["registration"]["epsilon"] == 0.1


def test_a_preset_sets_the_base_and_the_base_overrides_it_field_by_field():
    from lo_core.presets import load_preset

    preset = load_preset("reference_loam")
    plain = expand(spec(), 10)[0].definition.params
    reference = expand(spec(preset="reference_loam"), 10)[0].definition.params
    for section, fields in preset.items():
        for name, value in fields.items():
            assert reference[section][name] == value, f"{section}.{name}"
    assert plain["registration"]["robust"] == "cauchy" != reference["registration"]["robust"]
    tuned = expand(spec(preset="reference_loam", base={"registration": {"robust_scale": 0.5}},
                        grid={"registration.inner_iterations": [1, 4]}), 10)
    assert {p.definition.params["registration"]["inner_iterations"] for p in tuned} == {1, 4}
    for p in tuned:
        assert p.definition.params["registration"]["robust_scale"] == 0.5
        assert p.definition.params["registration"]["robust"] == "huber"
    with pytest.raises(SpecError) as e:
        spec(preset="no_such_preset")
    assert e.value.field == "preset" and "reference_loam" in e.value.message


def test_identical_runs_share_a_key_and_kiss_icp_ignores_lo_core_axes():
    s = spec(grid={"pipeline": ["lo_core", "kiss_icp"], "dewarp.method": ["none", "imu"]})
    planned = expand(s, 100)
    kiss = [p for p in planned if p.definition.pipeline == "kiss_icp"]
    assert len(kiss) == 2 and len({p.key for p in kiss}) == 1  # one computation, two grid points
    again = expand(spec(grid={"dewarp.method": ["imu", "none"]}), 100)
    assert {p.key for p in planned if p.definition.pipeline == "lo_core"} == {p.key for p in again}


def test_every_pipeline_is_configured_by_its_own_fields_in_one_grid():
    """Fields without a prefix are the spec's pipeline's; another pipeline's carry its name, in the grid,
    in base, and relative to a named variant of the pipeline axis."""
    s = spec(base={"registration": {"epsilon": 0.2}, "kiss_icp": {"max_points_per_voxel": 10}},
             grid={"pipeline": {"ours": "lo_core", "kiss": "kiss_icp",
                                "kiss_deskew": {"pipeline": "kiss_icp", "deskew": True, "voxel_size": 0.5}},
                   "kiss_icp.initial_threshold": [1.0, 2.0]})
    runs = {(p.point["pipeline"], p.point["kiss_icp.initial_threshold"]): p.definition for p in expand(s, 100)}
    assert runs[("ours", "1.0")].params["registration"]["epsilon"] == 0.2
    assert runs[("ours", "1.0")].config_key == runs[("ours", "2.0")].config_key  # lo_core ignores kiss's axis
    kiss, deskew = runs[("kiss", "1.0")].params, runs[("kiss_deskew", "2.0")].params
    assert kiss == {**KissIcpConfig().model_dump(), "max_points_per_voxel": 10, "initial_threshold": 1.0}
    assert deskew == {**kiss, "deskew": True, "voxel_size": 0.5, "initial_threshold": 2.0}


def test_a_spec_of_another_pipeline_takes_its_fields_unprefixed():
    s = spec(pipeline="kiss_icp", base={"deskew": True}, grid={"voxel_size": [0.5, 1.0]})
    planned = expand(s, 10)
    assert [p.definition.params["voxel_size"] for p in planned] == [0.5, 1.0]
    assert all(p.definition.pipeline == "kiss_icp" and p.definition.params["deskew"] for p in planned)


def test_the_run_key_holds_the_pipelines_version(monkeypatch):
    from lo_core import registry

    before = expand(spec(pipeline="kiss_icp"), 10)[0].key
    entry = registry.get_pipeline("kiss_icp")
    monkeypatch.setitem(registry._ENTRIES, "kiss_icp", replace(entry, version=lambda: "99.0"))
    assert expand(spec(pipeline="kiss_icp"), 10)[0].key != before


def test_run_key_changes_with_scans_and_sequence():
    a = expand(spec(scans=10), 10)[0].key
    assert a != expand(spec(scans=11), 10)[0].key
    assert a != expand(spec(scans=10, sequences=["synthetic_short/campus_atv_os1_128"]), 10)[0].key
    assert a == expand(spec(scans=10), 10)[0].key


def test_scans_are_capped_by_the_sequence_length():
    assert expand(spec(scans=10**6), 10)[0].scans == expand(spec(), 10)[0].scans == 150


def test_baseline_point_replaces_only_the_baseline_axes():
    s = spec(grid={"features.types": {"planar": ["planar"], "point": ["point"]},
                   "initialization.method": ["identity", "constant_velocity"]},
             baseline={"initialization.method": "identity"})
    point = {"features.types": "point", "initialization.method": "constant_velocity"}
    assert variant_label(baseline_point(s, point)) == "features.types=point,initialization.method=identity"


@pytest.mark.parametrize("fields, field, words", [
    ({"grid": {"registration.epsilon": [2.0]}}, "registration.epsilon", "less than or equal to 1"),
    ({"grid": {"registration.nonsense": [1]}}, "grid.registration.nonsense", "not a configuration field"),
    ({"grid": {"dewarp.method": []}}, "grid.dewarp.method", "zero runs"),
    ({"grid": {"dewarp.method": ["sideways"]}}, "dewarp.method", "none"),
    ({"base": {"features": {"sectors": "many"}}}, "base.features.sectors", "integer"),
    ({"baseline": {"dewarp.method": "none"}}, "baseline.dewarp.method", "not a grid axis"),
    ({"grid": {"dewarp.method": ["none"]}, "baseline": {"dewarp.method": "imu"}}, "baseline.dewarp.method", "not one of"),
    ({"metrics": ["rte_trans_m"]}, "metrics", "needs a window"),
    ({"metrics": ["speed"]}, "metrics", "unknown metric"),
    ({"metrics": ["rte_trans_m@1e400s"]}, "metrics", "at most 86400, got inf"),
    ({"metrics": ["rte_trans_m@" + "9" * 60]}, "metrics", "a window of scans is at most"),
    ({"sequences": ["nowhere/*"]}, "sequences.0", "matches no catalogue sequence"),
    ({"sequences": ["nowhere/x"]}, "sequences.0", "unknown sequence"),
    ({"pipeline": "loam"}, "pipeline", "unknown pipeline 'loam' (did you mean evalio/loam?); registered: lo_core, kiss_icp"),
    ({"colour": "red"}, "colour", "Extra inputs"),
    ({"scans": 0}, "scans", "greater than or equal to 1"),
    ({"scans": True}, "scans", "valid integer"),
    ({"grid": {"dewarp.method": 3}}, "grid.dewarp.method", "valid list"),
    ({"base": {"registration": {"robust_scale": float("inf")}}}, "base.registration.robust_scale", "finite number"),
    ({"description": "a\x00b"}, "description", "NUL characters"),  # from any entry point, not only HTTP
    ({"grid": {"kiss_icp.voxel": [1], "pipeline": ["kiss_icp"]}}, "grid.kiss_icp.voxel",
     "not a configuration field of kiss_icp (its fields: deskew, max_range"),
    ({"grid": {"pipeline": {"k": {"pipeline": "kiss_icp", "voxel": 1}}}}, "grid.pipeline.k.voxel",
     "not a configuration field of kiss_icp"),
    ({"grid": {"pipeline": {"k": {"deskew": True}}}}, "grid.pipeline.k", "names its pipeline"),
    ({"grid": {"pipeline": ["lo_core", "kiss"]}}, "grid.pipeline", "unknown pipeline 'kiss'"),
    ({"grid": {"kiss_icp.deskew": ["yes please"]}, "pipeline": "kiss_icp"}, "deskew", "valid boolean"),
    ({"preset": "reference_loam", "pipeline": "kiss_icp"}, "preset", "kiss_icp's presets are none"),
])
def test_bad_specs_name_the_field(fields, field, words):
    with pytest.raises(SpecError) as err:
        expand(spec(**fields), 10_000)
    assert err.value.field == field
    assert words in err.value.message


def test_spec_past_the_run_limit_is_refused_with_the_count():
    s = spec(sequences=["synthetic_short/*"], grid={"registration.max_iterations": list(range(1, 101)),
                                                     "features.sectors": list(range(1, 16))})
    with pytest.raises(SpecError, match="31500 runs, more than the limit of 10000"):
        expand(s, 10_000)


def test_not_a_mapping():
    with pytest.raises(SpecError, match="must be a mapping"):
        parse_spec(["a", "list"])


CONFIGS = EXAMPLES / "configs"


@pytest.mark.parametrize("path", sorted(p for p in EXAMPLES.rglob("*.yaml") if CONFIGS not in p.parents),
                         ids=lambda p: p.name)
def test_every_example_spec_expands(path):
    planned = expand(parse_spec(yaml.safe_load(path.read_text())), 10_000)
    assert planned


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_every_example_config_is_a_configuration_that_changes_something(path):
    from lo_core.cli.odometry import load_config
    from lo_core.config import PipelineConfig
    from lo_core.registry import get_pipeline

    config = load_config(get_pipeline("lo_core"), path, [])  # what lobench odometry --config does
    assert config != PipelineConfig()


def _documented_specs():
    """Every YAML block of the README and docs/ that is a spec (it names sequences)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for block in re.findall(r"```yaml\n(.*?)```", path.read_text(), re.S):
            data = yaml.safe_load(block)
            if isinstance(data, dict) and "sequences" in data:
                yield path.name, data


def test_every_spec_the_documentation_shows_expands():
    documented = list(_documented_specs())
    assert any(name == "README.md" for name, _ in documented)
    for name, data in documented:
        planned = expand(parse_spec(data), max_runs=100_000)
        assert planned, name


def test_the_readme_spec_runs_each_named_variant_of_a_section_axis():
    (readme,) = [data for name, data in _documented_specs() if name == "README.md"]
    planned = expand(parse_spec(readme), max_runs=100_000)
    types = {p.point["features"]: p.definition.params["features"]["types"] for p in planned}
    assert types == {"planar": ["planar"], "planar_edge": ["planar", "edge"]}


def test_base_takes_dotted_fields_as_the_grid_does():
    nested = spec(base={"dewarp": {"method": "imu"}, "features": {"types": ["planar"]}})
    dotted = spec(base={"dewarp.method": "imu", "features": {"types": ["planar"]}})
    mixed = spec(base={"dewarp.method": "imu", "features.types": ["planar"]})
    keys = {expand(s, 10)[0].key for s in (nested, dotted, mixed)}
    assert len(keys) == 1
    with pytest.raises(SpecError, match="Extra inputs"):
        expand(spec(base={"dewarp.nope": 1}), 10)


def test_an_axis_named_after_a_section_takes_its_fields_dotted_or_relative():
    s = spec(grid={"features": {"a": {"features.curvature": "nn_eigen"}, "b": {"curvature": "scanline_eigen"}}})
    by_label = {p.point["features"]: p.definition.params["features"]["curvature"] for p in expand(s, 10)}
    assert by_label == {"a": "nn_eigen", "b": "scanline_eigen"}
    with pytest.raises(SpecError) as err:
        expand(spec(grid={"features": {"a": {"colour": "red"}}}), 10)
    assert err.value.field == "grid.features.a.colour"


def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path):
    """Nine levels of nine aliases: a 1 KB file, 387 million values once expanded ("billion laughs")."""
    import time

    from typer.testing import CliRunner

    from service.cli import app

    lines = ["name: bomb", f"sequences: [{SHORT}]", 'l0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"l{i}: &l{i} [{','.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 9)]
    lines.append("description: [*l8]")
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    started = time.monotonic()
    with pytest.raises(SpecError, match="more than 100000 values"):
        parse_spec(yaml.safe_load(path.read_text()))
    result = CliRunner().invoke(app, ["run", str(path), "--database", f"sqlite:///{tmp_path / 'db.sqlite'}"])
    assert result.exit_code == 2 and "holds more than 100000 values" in result.output
    assert time.monotonic() - started < 10 and not (tmp_path / "db.sqlite").exists()
