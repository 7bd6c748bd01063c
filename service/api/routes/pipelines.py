"""/pipelines: the odometry pipelines a spec may name, with their parameters and defaults."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from lo_core.registry import UnknownPipelineError, evalio_missing, get_pipeline, pipeline_names
from service.api.deps import ReadAccess
from service.schemas import ErrorBody

router = APIRouter(tags=["catalogue"], dependencies=[ReadAccess])


@router.get("/pipelines")
def list_pipelines() -> dict:
    """Every registered pipeline: name, version, parameters with defaults, JSON schema; and whether
    evalio's compiled pipelines are installed on the server."""
    return {"pipelines": [get_pipeline(n).listing() for n in pipeline_names()],
            "evalio": evalio_missing() or "installed"}


@router.get("/pipelines/{name:path}", responses={404: {"model": ErrorBody, "description": "no such pipeline"}})
def show_pipeline(name: str) -> dict:
    """One pipeline, e.g. ``/pipelines/evalio/genz``."""
    try:
        return get_pipeline(name).listing()
    except UnknownPipelineError as e:
        raise HTTPException(404, str(e)) from None
