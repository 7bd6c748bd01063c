"""/sequences and /config-schema: what can be asked for."""

from __future__ import annotations

from fastapi import APIRouter

from lo_core.catalogue import sequence_names
from lo_core.config import PipelineConfig
from lo_core.metrics import ATE_METRICS, RTE_METRICS, STANDARD_WINDOWS
from service.ablation import AblationSpec
from service.api.deps import ReadAccess

router = APIRouter(tags=["catalogue"], dependencies=[ReadAccess])


@router.get("/sequences")
def list_sequences() -> list[dict]:
    return [{"name": name, "dataset": name.split("/", 1)[0]} for name in sequence_names()]


@router.get("/config-schema")
def config_schema() -> dict:
    """JSON schemas of a lo_core configuration and of an ablation spec, and the metric names."""
    return {
        "pipeline_config": PipelineConfig.model_json_schema(),
        "ablation_spec": AblationSpec.model_json_schema(),
        "metrics": [*ATE_METRICS, *(f"{m}@{w}" for m in RTE_METRICS for w in STANDARD_WINDOWS)],
    }
