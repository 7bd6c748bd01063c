"""/experiments: submit an ablation spec, follow it, cancel it, read its ablation table."""

from __future__ import annotations

from fastapi import APIRouter, BackgroundTasks, Depends, Query, Request, Response

from service import crud, queue
from service.ablation import AblationSpec, SpecError, parse_spec, prepare_grid
from service.analysis import ablation
from service.api.deps import (
    PageLimit,
    PageOffset,
    ReadAccess,
    RowId,
    SessionDep,
    SettingsDep,
    WriteToken,
    get_or_404,
    metric_parameter,
)
from service.models import Experiment
from service.spec_text import YAML_MEDIA_TYPES, SpecTextError, load_json, load_yaml
from service.schemas import (
    CancelOut,
    ErrorBody,
    ExperimentDetail,
    ExperimentPage,
    ExperimentRunOut,
    SubmissionOut,
)

router = APIRouter(prefix="/experiments", tags=["experiments"])
NOT_FOUND = {404: {"model": ErrorBody, "description": "no such experiment"}}
#: runs listed per answer of GET /experiments/{id} (runs_limit's default and bound)
MAX_RUNS_PAGE = 10_000
#: the body's schema is the spec's own, so /docs and clients see its fields; parse_spec still does the
#: validating, for its errors name the field. YAML is read as `lobench run` reads a spec file.
_SPEC_SCHEMA = AblationSpec.model_json_schema()
SPEC_BODY = {"requestBody": {"required": True, "content": {
    "application/json": {
        "schema": _SPEC_SCHEMA,
        "example": {"name": "dewarping", "sequences": ["synthetic_short/campus_handheld_os1_64"], "scans": 10,
                    "grid": {"dewarp.method": ["none", "imu"]}, "baseline": {"dewarp.method": "none"}}},
    "application/yaml": {"schema": _SPEC_SCHEMA}}}}


async def _raw_body(request: Request) -> bytes:
    return await request.body()


def _experiment_or_404(session, experiment_id: RowId) -> Experiment:
    return get_or_404(session, Experiment, experiment_id, "experiment")


def _summary(session, experiment: Experiment) -> dict:
    return {"id": experiment.id, "name": experiment.name, "created_at": experiment.created_at,
            "cancelled": experiment.cancelled, "state": experiment.state.value, "error": experiment.error,
            "progress": crud.progress_counts(session, experiment.id)}


@router.post("", response_model=SubmissionOut, status_code=201, openapi_extra=SPEC_BODY,
             responses={202: {"model": SubmissionOut, "description": "checked and accepted: the scheduler stores "
                              "its runs (above LOBENCH_STORE_INLINE_RUNS runs)"},
                        413: {"model": ErrorBody, "description": "body above LOBENCH_MAX_REQUEST_BYTES"}})
def submit(request: Request, response: Response, session: SessionDep, settings: SettingsDep, _token: WriteToken,
           background: BackgroundTasks, body: bytes = Depends(_raw_body)):
    """Validate, expand and deduplicate the spec (JSON, or YAML with a YAML content type); its new runs
    are put on the queue by the scheduler (one message to it after the answer is sent). A spec above
    ``LOBENCH_STORE_INLINE_RUNS`` runs is answered (202) once every grid point is checked, and the
    scheduler stores its runs too."""
    media_type = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    try:
        data = load_yaml(body) if media_type in YAML_MEDIA_TYPES else load_json(body)
    except SpecTextError as e:
        raise SpecError("body", str(e)) from None
    parsed = parse_spec(data)
    grid = prepare_grid(parsed, settings.max_runs)
    if grid.run_count <= settings.store_inline_runs:
        # the runs are stored as the grid is expanded (a grid point's error rolls the submission back)
        submission = crud.submit_experiment(session, parsed, grid.runs(), grid.runs_digest)
    else:
        grid.check()  # every error expanding would meet, now: the scheduler's store cannot refuse the spec
        submission = crud.accept_experiment(session, grid)
        response.status_code = 202
        if not submission.repeat:
            background.add_task(queue.store_later, [submission.experiment.id])
    # one message however many runs: the scheduler publishes them; the reconciler resends anything missed
    background.add_task(queue.publish_later, submission.enqueue_ranges)
    background.add_task(queue.enqueue_metrics, submission.missing_metrics)
    return SubmissionOut(id=submission.experiment.id, runs=submission.runs, already_known=submission.already_known,
                         repeat=submission.repeat, stored=submission.stored)


@router.get("", response_model=ExperimentPage, dependencies=[ReadAccess])
def list_experiments(session: SessionDep, limit: PageLimit = 50, offset: PageOffset = 0):
    total, rows = crud.experiments_page(session, limit, offset)
    return {"total": total, "items": [_summary(session, e) for e in rows]}


@router.get("/{experiment_id}", response_model=ExperimentDetail, dependencies=[ReadAccess], responses=NOT_FOUND)
def get_experiment(session: SessionDep, experiment_id: RowId,
                   runs_limit: int = Query(MAX_RUNS_PAGE, ge=1, le=MAX_RUNS_PAGE,
                                           description="runs listed, by variant and sequence"),
                   runs_offset: PageOffset = 0):
    """The experiment, its progress (``progress.total``: all its runs) and a page of its runs: listing
    100,000 took 12 s an answer."""
    experiment = _experiment_or_404(session, experiment_id)
    rows = crud.experiment_members(session, experiment_id, runs_limit, runs_offset)
    runs = [ExperimentRunOut(run_id=r.id, variant=v, sequence=s, state=r.state.value, scans_done=r.scans_done,
                             scans=r.scans, attempts=r.attempts, error=r.error) for v, s, r in rows]
    return {**_summary(session, experiment), "spec": experiment.spec, "runs": runs}


@router.post("/{experiment_id}/cancel", response_model=CancelOut, responses=NOT_FOUND)
def cancel(session: SessionDep, experiment_id: RowId, _token: WriteToken):
    """Queued runs never start; running ones stop before their next scan. Runs another
    experiment still needs go on."""
    experiment = _experiment_or_404(session, experiment_id)
    return CancelOut(id=experiment_id, cancelled_runs=crud.cancel_experiment(session, experiment))


@router.get("/{experiment_id}/ablation", dependencies=[ReadAccess], responses=NOT_FOUND)
def get_ablation(session: SessionDep, experiment_id: RowId,
                 metric: str | None = Query(None, description="e.g. rte_trans_m@10s; default: the spec's first")):
    """Per sequence and variant: the metric and its percent change against the baseline; per dataset:
    the median change with a bootstrap 95% interval and how many sequences improved or worsened."""
    experiment = _experiment_or_404(session, experiment_id)
    return ablation(session, experiment, None if metric is None else metric_parameter(metric))
