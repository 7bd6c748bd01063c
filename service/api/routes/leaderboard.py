"""/leaderboard: configurations of every pipeline ranked per dataset and overall."""

from __future__ import annotations

from fastapi import APIRouter, Query

from service.analysis import leaderboard
from service.api.deps import PageLimit, PageOffset, ReadAccess, SessionDep, metric_parameter

router = APIRouter(prefix="/leaderboard", tags=["leaderboard"], dependencies=[ReadAccess])


@router.get("")
def get_leaderboard(session: SessionDep, metric: str = Query("rte_trans_m@10s"),
                    dataset: str | None = Query(None, max_length=200), limit: PageLimit = 50,
                    offset: PageOffset = 0):
    return leaderboard(session, metric_parameter(metric), dataset=dataset, limit=limit, offset=offset)
