"""Reading the map: locate a reading, plan a path, take one control step."""

from fastapi import APIRouter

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

router = APIRouter(prefix="/v1/maps", tags=["navigation"])

_ERRORS = {
    409: {"description": "The map has no nodes yet"},
    422: {"description": "Invalid request, unknown node, or (code 'unreachable') no path"},
}


@router.post("/{map_id}/locate", response_model=LocateResult, responses=_ERRORS)
def locate(body: LocateRequest, view: ViewDep, settings: SettingsDep) -> LocateResult:
    """The k nearest nodes to a sensor reading (KD-tree over the current version)."""
    return planning.locate(view, body, settings.max_k)


@router.post("/{map_id}/plan", response_model=PlanPublic, responses=_ERRORS)
def plan(body: PlanRequest, view: ViewDep) -> PlanPublic:
    """A path from start to goal under the constraints, with its motor vectors."""
    return planning.plan_route(view, body)


@router.post("/{map_id}/act", response_model=ActPublic, responses=_ERRORS)
def act(body: ActRequest, view: ViewDep) -> ActPublic:
    """The motor vector to execute next from where the sensor says the agent is."""
    return planning.act(view, body)
