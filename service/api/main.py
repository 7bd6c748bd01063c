"""The API router: one module per resource under /api/v1."""

from fastapi import APIRouter

from service.api.routes import experiments, health, leaderboard, pipelines, runs, sequences

api_router = APIRouter()
for module in (experiments, runs, leaderboard, sequences, pipelines, health):
    api_router.include_router(module.router)
