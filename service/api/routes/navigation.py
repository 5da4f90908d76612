"""Reading the map: locate a reading, plan a path, take one control step; whole-map tables and
reachable sets.

This is the hot path (an agent asks at every step), so its routes read and answer bytes with
:mod:`service.api.bodies` and take the map views and settings by :func:`service.api.deps.resolve`
(which honours ``app.dependency_overrides``) rather than through ``Depends``: FastAPI's generic
handling of bodies and dependencies cost more than a cached plan itself.
"""

from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import APIRouter, Request, Response, status
from starlette.concurrency import run_in_threadpool

from service.api.bodies import openapi_body, read_model, respond
from service.api.deps import MapId, get_app_settings, get_views, resolve
from service.domain import planning
from service.domain.schemas import (
    ActPublic,
    ActRequest,
    LocateRequest,
    LocateResult,
    PlanPublic,
    PlanRequest,
    ReachablePublic,
    ReachableRequest,
    TablePublic,
    TableRequest,
)
from service.domain.views import MapView

Body = TypeVar("Body", LocateRequest, PlanRequest, ActRequest, TableRequest, ReachableRequest)

router = APIRouter(prefix="/v1/maps", tags=["navigation"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    status.HTTP_409_CONFLICT: {"description": "The map has no nodes yet"},
    status.HTTP_415_UNSUPPORTED_MEDIA_TYPE: {"description": "The body is not application/json"},
    status.HTTP_422_UNPROCESSABLE_CONTENT: {
        "description": "Invalid request, unknown node, or (code 'unreachable') no path"
    },
}

# The bodies are parsed by service.api.bodies; these keep their schemas in the spec.
OPENAPI_MODELS = (LocateRequest, PlanRequest, ActRequest, TableRequest, ReachableRequest)


async def _read(request: Request, map_id: int, model: type[Body]) -> tuple[MapView, Body]:
    """The view of the map's newest committed version (or 404), then the body as ``model``."""
    views = await resolve(request, get_views)
    view = await views.get(map_id)
    return view, await read_model(request, model)


# Answers that take microseconds (quick localisation and constraints, a cached goal activation)
# run on the event loop; the others (KD-tree ball queries, many avoided nodes, a Dijkstra over
# the map) in the threadpool, so that no request holds up the others.


async def _answer(fn: Callable[[planning.Resolved], Any], view: MapView, body: Any) -> Any:
    if not planning.quick_to_prepare(view, body):
        return await run_in_threadpool(lambda: fn(planning.prepare(view, body)))
    resolved = planning.prepare(view, body)
    if resolved.is_cached:
        return fn(resolved)
    return await run_in_threadpool(fn, resolved)


@router.post(
    "/{map_id}/locate",
    response_model=LocateResult,
    responses=_ERRORS,
    openapi_extra=openapi_body(LocateRequest),
)
async def locate(map_id: MapId, request: Request) -> Response:
    """The k nearest nodes to a sensor reading (KD-tree over the current version)."""
    view, body = await _read(request, map_id, LocateRequest)
    settings = await resolve(request, get_app_settings)
    if planning.quick_to_locate(view, body):
        return respond(planning.locate(view, body, settings.max_k))
    return respond(await run_in_threadpool(planning.locate, view, body, settings.max_k))


@router.post(
    "/{map_id}/plan",
    response_model=PlanPublic,
    responses=_ERRORS,
    openapi_extra=openapi_body(PlanRequest),
)
async def plan(map_id: MapId, request: Request) -> Response:
    """A path from start to goal under the constraints, with its motor vectors."""
    view, body = await _read(request, map_id, PlanRequest)
    return respond(await _answer(planning.plan_route, view, body))


@router.post(
    "/{map_id}/act",
    response_model=ActPublic,
    responses=_ERRORS,
    openapi_extra=openapi_body(ActRequest),
)
async def act(map_id: MapId, request: Request) -> Response:
    """The motor vector to execute next from where the sensor says the agent is."""
    view, body = await _read(request, map_id, ActRequest)
    return respond(await _answer(planning.act, view, body))


_WHOLE_MAP_ERRORS: dict[int | str, dict[str, Any]] = {
    **_ERRORS,
    status.HTTP_413_CONTENT_TOO_LARGE: {
        "description": "More cells (table_too_large) or candidate nodes (reachable_too_large) "
        "than the settings allow"
    },
    status.HTTP_422_UNPROCESSABLE_CONTENT: {"description": "Invalid request or unknown node"},
}


@router.post(
    "/{map_id}/table",
    response_model=TablePublic,
    responses=_WHOLE_MAP_ERRORS,
    openapi_extra=openapi_body(TableRequest),
)
async def table(map_id: MapId, request: Request) -> Response:
    """/plan's cost, length and hops from every source to every target (null: no path)."""
    view, body = await _read(request, map_id, TableRequest)
    settings = await resolve(request, get_app_settings)
    cells, targets = settings.max_table_cells, settings.max_table_targets
    return respond(await run_in_threadpool(planning.table, view, body, cells, targets))


@router.post(
    "/{map_id}/reachable",
    response_model=ReachablePublic,
    responses=_WHOLE_MAP_ERRORS,
    openapi_extra=openapi_body(ReachableRequest),
)
async def reachable(map_id: MapId, request: Request) -> Response:
    """Every node whose /plan from the start costs (or is long) at most the bound."""
    view, body = await _read(request, map_id, ReachableRequest)
    settings = await resolve(request, get_app_settings)
    limit, effort_limit = settings.max_reachable_nodes, settings.max_reachable_effort_nodes
    return respond(await run_in_threadpool(planning.reachable, view, body, limit, effort_limit))
