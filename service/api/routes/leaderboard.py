"""/leaderboard: configurations and kiss-icp ranked per dataset and overall."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query

from lo_core.metrics import metric_name, parse_metric
from service.analysis import leaderboard
from service.api.deps import PageLimit, PageOffset, ReadAccess, SessionDep

router = APIRouter(prefix="/leaderboard", tags=["leaderboard"], dependencies=[ReadAccess])


@router.get("")
def get_leaderboard(session: SessionDep, metric: str = Query("rte_trans_m@10s"),
                    dataset: str | None = Query(None, max_length=200), limit: PageLimit = 50,
                    offset: PageOffset = 0):
    try:
        metric = metric_name(*parse_metric(metric))
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    return leaderboard(session, metric, dataset=dataset, limit=limit, offset=offset)
