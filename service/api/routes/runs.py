"""/runs: one run, its trajectory (evalio CSV or TUM) and its per-scan diagnostics."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import PlainTextResponse, Response

from lo_core.trajectory_files import write_trajectory
from service.api.deps import ReadAccess, RowId, SessionDep, get_or_404, holds_token
from service.jobs import stored_trajectory, unpack_arrays
from service.models import Run, RunArtifacts
from service.schemas import ErrorBody, RunOut

router = APIRouter(prefix="/runs", tags=["runs"], dependencies=[ReadAccess],
                   responses={404: {"model": ErrorBody, "description": "no such run, or no results yet"}})


def _run_or_404(session, run_id: int) -> Run:
    return get_or_404(session, Run, run_id, "run")


def _artifacts_or_404(session, run_id: int) -> RunArtifacts:
    run = _run_or_404(session, run_id)
    artifacts = session.get(RunArtifacts, run_id)
    if artifacts is None:
        raise HTTPException(404, f"run {run_id} has no results yet (state {run.state.value})")
    return artifacts


@router.get("/{run_id}", response_model=RunOut)
def get_run(request: Request, session: SessionDep, run_id: RowId):
    """One run. A failed run's traceback and the worker's host and process are shown only to a
    request with a token: they name server paths and machines; its error message is for everyone."""
    run = _run_or_404(session, run_id)
    shown = {c.name: getattr(run, c.name) for c in Run.__table__.columns}
    if not holds_token(request, session):
        shown.update(traceback=None, worker=None)
    return {**shown, "state": run.state.value, "metrics": {m.name: m.value for m in run.metrics}}


#: a Response class without a media type keeps the error answers (declared application/json) apart from this
TRAJECTORY_FILES = {200: {"description": "evalio CSV (text/csv) or TUM (text/plain)",
                          "content": {"text/csv": {"schema": {"type": "string"}},
                                      "text/plain": {"schema": {"type": "string"}}}}}


@router.get("/{run_id}/trajectory", response_class=Response, responses=TRAJECTORY_FILES)
def get_trajectory(session: SessionDep, run_id: RowId,
                   format: str = Query("evalio", pattern="^(evalio|tum)$", description="evalio CSV or TUM")):
    """The estimated trajectory (world_T_imu at scan stamps), as evalio and evo read it."""
    trajectory = stored_trajectory(_artifacts_or_404(session, run_id))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"run-{run_id}.{'csv' if format == 'evalio' else 'txt'}"
        write_trajectory(trajectory, path, format=format)
        text = path.read_text()
    return PlainTextResponse(text, media_type="text/csv" if format == "evalio" else "text/plain",
                             headers={"Content-Disposition": f'attachment; filename="{path.name}"'})


@router.get("/{run_id}/scans")
def get_scans(session: SessionDep, run_id: RowId):
    """Per-scan diagnostics as columns: stamp_ns, ok, iterations, condition, ms, correspondences_<kind>."""
    columns = unpack_arrays(_artifacts_or_404(session, run_id).scans)
    return {name: [None if isinstance(v, float) and not np.isfinite(v) else v for v in values.tolist()]
            for name, values in columns.items()}
