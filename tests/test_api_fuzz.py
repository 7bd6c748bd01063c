"""Property-based fuzzing of the whole HTTP API from its own OpenAPI document (schemathesis).

The app runs in-process on a fresh, migrated PostgreSQL database with a real token, so the
authorised write paths are reached too. Whatever is sent: never a 5xx, every answer as the
document declares it (status, content type, schema), writes refused without the token, and
every 4xx a JSON body with a ``message``.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode

from lo_core.config import PipelineConfig
from tests.inprocess_api import api_app

SHORT = "synthetic_short/campus_handheld_os1_64"


def config_fields(model=PipelineConfig, prefix: str = "") -> list[str]:
    """Every dotted field of a lo_core configuration, e.g. ``registration.epsilon``."""
    out = []
    for name, field in model.model_fields.items():
        nested = field.annotation if isinstance(field.annotation, type) and hasattr(field.annotation, "model_fields") else None
        out += config_fields(nested, f"{prefix}{name}.") if nested else [f"{prefix}{name}"]
    return out


FIELDS = config_fields()


def with_catalogue_names(_context, case):
    """The case as generated, or, for a schema-valid body, its free-text fields (name, description) with a
    real sequence, and real configuration fields as its grid's axes: random strings almost never name
    either, so without this hardly a spec would get past validation to the database."""
    body = case.body
    if not isinstance(body, dict) or case.meta is None or case.meta.generation.mode == GenerationMode.NEGATIVE:
        return st.just(case)
    grid = body.get("grid")
    axes = st.just(grid)
    if isinstance(grid, dict) and grid:
        axes = st.lists(st.sampled_from(FIELDS), min_size=len(grid), max_size=len(grid), unique=True).map(
            lambda names: dict(zip(names, grid.values())))
    text = {k: body[k] for k in ("name", "description") if k in body}

    def with_body(grid_axes):
        case.body = {**text, "sequences": [SHORT], "scans": 5, **({} if grid_axes is None else {"grid": grid_axes})}
        return case

    return st.one_of(st.just(case), axes.map(with_body))


@pytest.fixture
def api_schema(postgres_url, redis_url):
    # a few runs per spec at most: the fuzzer submits many, and each is written to the database
    with api_app(postgres_url, max_runs="20") as (app, token):
        config = schemathesis.Config.from_dict({
            "seed": 7,
            "auth": {"openapi": {"token": {"bearer": token}}},
            "phases": {"coverage": {"enabled": False}, "stateful": {"enabled": False}},
            # a schema-valid spec can still name a sequence the catalogue lacks: a 422 there is right
            "checks": {"positive_data_acceptance": {"enabled": False}},
        })
        schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", app, config=config)
        schema.hook("flatmap_case")(with_catalogue_names)
        yield schema


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error_and_every_client_error_is_json_with_a_message(case):
    response = case.call_and_validate()
    if response.status_code >= 400:
        assert response.headers.get("content-type", [""])[0].startswith("application/json"), response.text[:300]
        body = response.json()
        assert isinstance(body, dict) and isinstance(body.get("message"), str) and body["message"], body
