"""The API router: one module per resource under /api/v1."""

from fastapi import APIRouter

from service.api.routes import experiments, health, leaderboard, runs, sequences

api_router = APIRouter()
for module in (experiments, runs, leaderboard, sequences, health):
    api_router.include_router(module.router)
