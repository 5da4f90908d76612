"""Reading the map: locate a reading, plan a path, take one control step."""

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, status
from starlette.concurrency import run_in_threadpool

from service import planning
from service.api.deps import SettingsDep, ViewDep
from service.schemas import (
    ActPublic,
    ActRequest,
    LocateRequest,
    LocateResult,
    PlanPublic,
    PlanRequest,
)
from service.snapshots import SnapshotView

router = APIRouter(prefix="/v1/maps", tags=["navigation"])

_ERRORS = {
    status.HTTP_409_CONFLICT: {"description": "The map has no nodes yet"},
    status.HTTP_422_UNPROCESSABLE_CONTENT: {
        "description": "Invalid request, unknown node, or (code 'unreachable') no path"
    },
}


# Answers whose goal activation is cached take microseconds and run on the event loop; the
# others (a Dijkstra over the map) run in the threadpool.


async def _answer(fn: Callable[[planning.Query], Any], view: SnapshotView, body: Any) -> Any:
    query = planning.prepare(view, body)
    if query.is_cached:
        return fn(query)
    return await run_in_threadpool(fn, query)


@router.post("/{map_id}/locate", response_model=LocateResult, responses=_ERRORS)
async def locate(body: LocateRequest, view: ViewDep, settings: SettingsDep) -> LocateResult:
    """The k nearest nodes to a sensor reading (KD-tree over the current version)."""
    return planning.locate(view, body, settings.max_k)


@router.post("/{map_id}/plan", response_model=PlanPublic, responses=_ERRORS)
async def plan(body: PlanRequest, view: ViewDep) -> PlanPublic:
    """A path from start to goal under the constraints, with its motor vectors."""
    return await _answer(planning.plan_route, view, body)


@router.post("/{map_id}/act", response_model=ActPublic, responses=_ERRORS)
async def act(body: ActRequest, view: ViewDep) -> ActPublic:
    """The motor vector to execute next from where the sensor says the agent is."""
    return await _answer(planning.act, view, body)
