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
