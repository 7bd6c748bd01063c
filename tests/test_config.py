"""The pipeline configuration: defaults, canonical form, hashing, rejection."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from lo_core.config import PipelineConfig


def test_defaults_are_the_papers_base_case():
    c = PipelineConfig()
    assert c.dewarp.method == "none"
    assert c.initialization.method == "ground_truth"
    assert c.features.types == ("planar", "edge")
    assert c.registration.planar_residual == "point_to_plane"
    assert (c.features.neighbours, c.features.sectors, c.features.max_edge, c.features.max_planar) == (4, 6, 10, 50)
    assert (c.registration.max_iterations, c.registration.min_associations) == (20, 100)


def test_canonical_json_is_stable_and_order_free():
    a = PipelineConfig.from_overrides({"registration": {"epsilon": 0.1, "planar_residual": "pseudo_point_to_plane"}})
    b = PipelineConfig.from_overrides(overrides={"registration.planar_residual": "pseudo_point_to_plane", "registration.epsilon": 0.1})
    assert a == b
    assert a.canonical_json() == b.canonical_json()
    assert a.canonical_json() != PipelineConfig().canonical_json()
    assert PipelineConfig.model_validate(json.loads(a.canonical_json())) == a
    # feature order does not change the configuration
    c = PipelineConfig.from_overrides(overrides={"features.types": ["edge", "planar"]})
    assert c.canonical_json() == PipelineConfig().canonical_json()


def test_the_canonical_json_does_not_drift():
    # Run identities in the database depend on this (service.ablation.run_key): change it only on purpose.
    assert PipelineConfig().canonical_json().startswith('{"dewarp":{"imu_integration":"exact","imu_states":"ground_truth_graph","method":"none"')


@pytest.mark.parametrize(
    "overrides, path",
    [
        ({"registration.epsilon": 1.5}, ("registration", "epsilon")),
        ({"registration.bogus": 1}, ("registration", "bogus")),
        ({"nonsense": 1}, ("nonsense",)),
        ({"dewarp.method": "magic"}, ("dewarp", "method")),
        ({"features.types": []}, ("features", "types")),
        ({"features.neighbours": 0}, ("features", "neighbours")),
    ],
)
def test_bad_values_are_rejected_with_their_path(overrides, path):
    with pytest.raises(ValidationError) as err:
        PipelineConfig.from_overrides(overrides=overrides)
    assert tuple(err.value.errors()[0]["loc"]) == path
