"""The grid's fast configurations (``service.configurations``) against validating each one whole."""

from __future__ import annotations

import itertools
import random

import pytest
from pydantic import ValidationError

from lo_core.config import PipelineConfig, config_from_overrides
from lo_core.kiss_icp_baseline import KissIcpConfig
from service.configurations import Configurations, ConfiguredPipeline

#: values of fields in every section, some of which fail checks alone or together
CHOICES = {
    "registration.epsilon": [0.0, -0.0, 0.3, 1.0, -1.0],  # -0.0 equals 0.0 but is written "-0.0"
    "registration.plane_fit": ["eigen", "algebraic"],
    "registration.fit_at": ["target_feature", "source_point"],
    "registration.plane_other_lines": [0, 1, 9],
    "features.max_planar": [10, 50, 10.0, True],  # equal in Python to 10 and 1, not in a configuration
    "features.types": [["planar"], ["edge", "planar"], ["point"]],
    "dewarp.method": ["none", "constant_velocity", "imu"],
    "dewarp.imu_states": ["ground_truth_graph", "odometry_window"],
    "dewarp.velocity_source": ["ground_truth", "estimate"],
    "initialization.method": ["ground_truth", "constant_velocity", "identity"],
    "preprocess.occlusion_threshold": [0.5, 0.9],
}


def whole(base: dict, settings: dict) -> str | tuple:
    """What validating the whole configuration gives: its JSON, or its first error (location, message)."""
    try:
        return config_from_overrides(PipelineConfig, base, settings).model_dump_json()
    except ValidationError as e:
        first = e.errors()[0]
        return tuple(first["loc"]), first["msg"]


def fast(builder: Configurations, settings: dict) -> str | tuple:
    try:
        return builder.build(settings).params_json
    except ValueError as e:
        first = e.errors()[0]
        return tuple(first["loc"]), first["msg"]


@pytest.mark.parametrize("base", [{}, {"registration": {"plane_fit": "algebraic", "fit_at": "source_point",
                                                         "plane_other_lines": 0}},
                                  {"registration": {"plane_fit": "algebraic"}}])  # valid only with fit_at set
def test_fast_configurations_equal_validating_each_whole(base):
    rng = random.Random(7)
    builder = Configurations("lo_core", base)
    outcomes = set()
    for _ in range(400):
        axes = rng.sample(sorted(CHOICES), rng.randint(0, 5))
        settings = {axis: rng.choice(CHOICES[axis]) for axis in axes}
        got, want = fast(builder, settings), whole(base, settings)
        assert got == want, settings
        outcomes.add(isinstance(want, str))
    assert outcomes == {True, False}  # both valid and invalid configurations were met
    assert builder.fast  # and the fast path stayed on


def test_sections_are_validated_once_per_distinct_setting():
    builder = Configurations("lo_core", {})
    grid = list(itertools.product([0.0, 0.1, 0.2], [10, 20, 30], ["none", "imu"]))
    built = [builder.build({"registration.epsilon": e, "features.max_planar": m, "dewarp.method": d})
             for e, m, d in grid]
    assert len({c.params_json for c in built}) == len(grid)
    # registration 3 + features 3 + dewarp 2 settings, plus the untouched sections once each
    assert len(builder._sections) == 3 + 3 + 2 + 2


def test_a_configuration_without_sections_is_validated_whole():
    builder = Configurations("kiss_icp", {"deskew": True})
    assert not builder.fast
    got = builder.build({"voxel_size": 0.5})
    assert got.params_json == KissIcpConfig(deskew=True, voxel_size=0.5).model_dump_json()
    with pytest.raises(ValidationError):
        builder.build({"voxel_size": -1.0})


def test_a_stored_configuration_keeps_its_key():
    built = Configurations("lo_core", {}).build({"registration.epsilon": 0.1})
    again = ConfiguredPipeline.of("lo_core", built.params)
    assert again == built and again.config_key == built.config_key
    assert again.run_spec(scans=5).config == PipelineConfig.from_overrides(overrides={"registration.epsilon": 0.1})


def test_values_equal_in_python_but_written_apart_are_not_one_section():
    """-0.0 == 0.0 and 10.0 == 10 in Python; a cache keyed on equality would give the second the first's JSON."""
    builder = Configurations("lo_core", {})
    for first, second in (({"registration.epsilon": 0.0}, {"registration.epsilon": -0.0}),
                          ({"features.max_planar": 10}, {"features.max_planar": 10.0})):
        assert fast(builder, first) == whole({}, first)
        assert fast(builder, second) == whole({}, second)
    assert fast(builder, {"registration.epsilon": -0.0}) != fast(builder, {"registration.epsilon": 0.0})


def grid_outcomes(builder: Configurations, axes: list[list[dict]]) -> list[str | tuple]:
    """Every point's JSON, in order, up to the first error (location, message) if one is met."""
    out = []
    try:
        for built in builder.build_grid(axes):
            out.append(built.params_json)
    except ValueError as e:
        first = e.errors()[0]
        out.append((tuple(first["loc"]), first["msg"]))
    return out


def test_a_grid_built_at_once_equals_each_point_validated_whole():
    """Random grids: axes of one field, axes whose variants set fields of several sections, two axes setting
    the same field (the later wins), and invalid points (the first one's error, as validating whole)."""
    rng = random.Random(11)
    fields = sorted(CHOICES)
    kinds = set()
    for _ in range(60):
        axes = []
        for _ in range(rng.randint(0, 4)):
            variants = []
            for _ in range(rng.randint(1, 3)):
                chosen = rng.sample(fields, rng.randint(1, 3))
                variants.append({f: rng.choice(CHOICES[f]) for f in chosen})
            axes.append(variants)
        want = []
        for combo in itertools.product(*axes):
            outcome = whole({}, {k: v for settings in combo for k, v in settings.items()})
            want.append(outcome)
            if not isinstance(outcome, str):
                break
        assert grid_outcomes(Configurations("lo_core", {}), axes) == want, axes
        kinds.add(isinstance(want[-1], str))
    assert kinds == {True, False}


def test_a_grid_validates_each_section_once_per_choice_of_the_axes_setting_it():
    builder = Configurations("lo_core", {})
    axes = [[{"registration.epsilon": e} for e in (0.0, 0.1, 0.2)],
            [{"features.max_planar": m} for m in (10, 20, 30, 40)],
            [{"dewarp.method": d} for d in ("none", "imu")]]
    built = list(builder.build_grid(axes))
    assert len({c.params_json for c in built}) == 3 * 4 * 2
    assert len(builder._sections) == 3 + 4 + 2 + 2  # and the untouched sections once each


def test_a_grid_of_a_configuration_without_sections_is_built_point_by_point():
    builder = Configurations("kiss_icp", {})
    built = list(builder.build_grid([[{"voxel_size": 0.5}, {"voxel_size": 1.0}], [{"deskew": True}]]))
    assert [c.params_json for c in built] == [KissIcpConfig(voxel_size=v, deskew=True).model_dump_json()
                                              for v in (0.5, 1.0)]


def test_checking_a_grid_by_its_sections_agrees_with_building_every_point():
    """``check_grid`` says True exactly when every point builds (random grids, as above); False for an
    invalid one, and for grids it cannot judge by sections (then the caller builds the points)."""
    rng = random.Random(13)
    fields = sorted(CHOICES)
    answers = set()
    for _ in range(60):
        axes = [[{f: rng.choice(CHOICES[f]) for f in rng.sample(fields, rng.randint(1, 3))}
                 for _ in range(rng.randint(1, 3))] for _ in range(rng.randint(0, 4))]
        every_point_builds = all(isinstance(o, str) for o in grid_outcomes(Configurations("lo_core", {}), axes))
        assert Configurations("lo_core", {}).check_grid(axes) == every_point_builds, axes
        answers.add(every_point_builds)
    assert answers == {True, False}
    # a failing section among valid ones: the same answer however many points share it
    axes = [[{"registration.plane_fit": "algebraic"}, {"registration.plane_fit": "eigen"}],
            [{"registration.fit_at": "source_point"}, {"registration.fit_at": "target_feature"}]]
    assert not Configurations("lo_core", {}).check_grid(axes)
    assert not Configurations("kiss_icp", {}).check_grid([[{"voxel_size": 0.5}]])  # no sections: cannot judge


def test_checking_a_grid_validates_each_section_once_per_choice_and_builds_no_point():
    builder = Configurations("lo_core", {})
    axes = [[{"registration.epsilon": e} for e in (0.0, 0.1, 0.2)],
            [{"registration.max_iterations": m} for m in (5, 10)],
            [{"features.max_planar": m} for m in (10, 20, 30, 40)]]
    assert builder.check_grid(axes)
    assert len(builder._sections) == 3 * 2 + 4 + 3  # registration's pairs, features', the other sections once
