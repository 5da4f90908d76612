"""A picture of a map: GET /v1/maps/{map_id}/render.svg, drawn by tgng.render.

Start, goal and constraints are read as /plan reads them (a node id or a sensor reading each)
and planned by the same functions (:mod:`service.domain.planning`), on the same cached view.
"""

import math
import re
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Query, Response
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from service.api.deps import MapId, SettingsDep, ViewsDep
from service.config import Settings
from service.domain import planning
from service.domain.schemas import PlanRequest, ReachableRequest
from service.domain.views import MapView
from service.exceptions import InvalidRequest, RenderTooLarge, UnknownLayout
from tgng.render import draw, embed, to_svg
from tgng.world import LAYOUTS, Maze
from tgng.world.maze import GENERATED_PREFIX

router = APIRouter(prefix="/v1/maps", tags=["render"])

SVG = "image/svg+xml"
# Generated layouts up to this many blocks a side (a layout is made per request).
MAX_LAYOUT_SIZE = 41
# A node id: ASCII digits only, and few enough that int() takes them (a longer one is refused).
_NODE = re.compile(r"^[0-9]{1,18}$")
_DIGITS = re.compile(r"^[0-9]+$")
# The drawing of each map version's nodes for maps without 2-D prototypes, in the view's cache.
_EMBEDDING_KEY = ("render", "embedding")

_ERRORS: dict[int | str, dict[str, Any]] = {
    200: {"content": {SVG: {}}, "description": "The map as SVG (X-Map-Version: its version)."},
    409: {"description": "A start or goal on a map without nodes (map_empty)"},
    413: {
        "description": "A map of more nodes than the service draws (render_too_large), or a "
        "reachable set past the service's limit (reachable_too_large)"
    },
    422: {
        "description": "A bad parameter (invalid_request, unknown_node, dimension_mismatch, "
        "invalid_constraints), an unknown layout (unknown_layout), or no path (unreachable)"
    },
}


def _check_layout(name: str) -> None:
    """UnknownLayout unless ``name`` is shipped, or generated and at most MAX_LAYOUT_SIZE."""
    if name not in LAYOUTS and not name.startswith(GENERATED_PREFIX):
        raise UnknownLayout(
            f"no layout {name!r}: one of {', '.join(LAYOUTS)} or "
            f"'{GENERATED_PREFIX}STYLE:SEED[:SIZE]'"
        )
    parts = name.split(":")
    size = parts[3].lstrip("0") if len(parts) == 4 and _DIGITS.match(parts[3]) else ""
    if len(size) > 3 or (size and int(size) > MAX_LAYOUT_SIZE):
        raise UnknownLayout(f"layout {name!r}: at most {MAX_LAYOUT_SIZE} blocks a side")


def _maze(name: str) -> Maze:
    """A shipped or generated layout by name (never a file), or UnknownLayout."""
    _check_layout(name)
    try:
        return Maze.load(name)
    except (OSError, ValueError) as exc:
        raise UnknownLayout(str(exc)) from exc


def _place(text: str, what: str) -> dict[str, Any]:
    """A Place from a query value: an integer is a node id, numbers joined by commas a reading."""
    text = text.strip()
    if _NODE.match(text):
        return {"node": int(text)}
    if _DIGITS.match(text):
        raise InvalidRequest(f"{what}: node id {text[:20]}... has too many digits")
    try:
        reading = [float(v) for v in text.split(",")]
    except ValueError:
        raise InvalidRequest(
            f"{what}: a node id or a sensor reading as numbers joined by commas, got {text!r}"
        ) from None
    return {"sensor": reading}


def _penalties(items: list[str]) -> dict[str, Any]:
    """DIR=P pairs; a leading space is a '+' sent unencoded (a query reads '+' as a space)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if key.startswith(" "):
            key = "+" + key[1:]
        try:
            out[key] = float(value) if sep else math.nan
        except ValueError:
            out[key] = math.nan
        if not sep or math.isnan(out[key]):
            raise InvalidRequest(
                f"penalty: expected DIRECTION=PENALTY, e.g. %2Bx=0.5, got {item!r}"
            )
    return out


def _regions(items: list[str]) -> list[dict[str, Any]]:
    """Avoided regions from 'c1,...,ck,radius' values."""
    regions = []
    for item in items:
        try:
            numbers = [float(v) for v in item.split(",")]
        except ValueError:
            numbers = []
        if len(numbers) < 2:
            raise InvalidRequest(f"avoid_region: expected centre values and a radius, got {item!r}")
        regions.append({"center": numbers[:-1], "radius": numbers[-1]})
    return regions


def _validated(model: Any, data: dict[str, Any]) -> Any:
    """``model`` from query values, its errors as a request's (422 invalid_request)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = [{**err, "loc": ("query", *err["loc"])} for err in exc.errors()]
        raise RequestValidationError(errors) from None


def _svg(view: MapView, query: dict[str, Any], settings: Settings) -> str:
    """The picture of one view (run in the threadpool: it is all CPU)."""
    graph = view.graph
    if graph.n_nodes > settings.max_render_nodes:
        raise RenderTooLarge(graph.n_nodes, settings.max_render_nodes)
    if query["layout"] is not None:
        _check_layout(query["layout"])
    start, goal = query["start"], query["goal"]
    if start is not None and goal is None and query["max_cost"] is None:
        raise InvalidRequest("start needs a goal (or use max_cost for a reachable set)")
    if query["value"] and goal is None:
        raise InvalidRequest("value=activation needs a goal")
    constraints = {
        "direction_penalties": _penalties(query["penalty"]),
        "avoid_nodes": query["avoid_nodes"],
        "avoid_regions": _regions(query["avoid_region"]),
        "effort": query["effort"],
    }
    options: dict[str, Any] = {}
    title = None
    if goal is not None:
        body = _validated(
            PlanRequest,
            {
                "start": _place(start if start is not None else goal, "start"),
                "goal": _place(goal, "goal"),
                "constraints": constraints,
                "gamma": query["gamma"],
            },
        )
        resolved = planning.prepare(view, body)
        if query["value"]:
            options |= {
                "values": planning.field(resolved).activation,
                "value_label": "goal activation",
                "value_scale": "log",
                "goal": resolved.goal,
            }
        if start is not None:
            p = planning.plan_route(resolved)
            options["plan"] = p.nodes
            title = f"plan: cost {p.cost:.3f}, length {p.length:.2f}, {p.hops} hops"
        else:
            options["goal"] = resolved.goal
    if query["max_cost"] is not None:
        if start is None:
            raise InvalidRequest("max_cost needs a start")
        body = _validated(
            ReachableRequest,
            {
                "start": _place(start, "start"),
                "max_cost": query["max_cost"],
                "constraints": constraints,
                "gamma": query["gamma"],
            },
        )
        limits = settings.max_reachable_nodes, settings.max_reachable_effort_nodes
        found = planning.reachable(view, body, *limits)
        options["reachable"] = np.asarray(found.nodes, dtype=np.int64)
    maze = None if query["layout"] is None else _maze(query["layout"])
    embedding = (
        None if graph.nodes.shape[1] == 2 else view.cached(_EMBEDDING_KEY, lambda: embed(graph))
    )
    heading = f"map {view.map_id} version {view.version}: {graph.n_nodes:,} nodes"
    return to_svg(
        draw(
            graph,
            maze=maze,
            embedding=embedding,
            title=heading + (f"; {title}" if title else ""),
            size=query["size"],
            **options,
        )
    )


@router.get("/{map_id}/render.svg", response_class=Response, responses=_ERRORS)
async def render_map(
    map_id: MapId,
    views: ViewsDep,
    settings: SettingsDep,
    layout: Annotated[
        str | None,
        Query(
            description="A maze to draw under a map of 2-D prototypes: empty, maze, teleport "
            "or generated:STYLE:SEED[:SIZE] (by name only, never a file)."
        ),
    ] = None,
    start: Annotated[
        str | None,
        Query(description="The plan's start: a node id (12) or a sensor reading (3.5,10.5)."),
    ] = None,
    goal: Annotated[
        str | None, Query(description="The plan's goal, as start; alone it marks the goal.")
    ] = None,
    penalty: Annotated[
        list[str],
        Query(
            description="A direction penalty DIR=P as /plan's direction_penalties, e.g. "
            "%2Bx=0.5 (repeatable; an unencoded + arrives as a space and is read as +)."
        ),
    ] = [],  # noqa: B006 - FastAPI copies a query list's default
    avoid_nodes: Annotated[
        list[int], Query(description="Nodes the plan may not enter (repeatable).")
    ] = [],  # noqa: B006
    avoid_region: Annotated[
        list[str],
        Query(description="A ball to avoid, 'c1,...,ck,radius' (repeatable)."),
    ] = [],  # noqa: B006
    effort: Annotated[float, Query(ge=0, description="As /plan's constraints.effort.")] = 0.0,
    gamma: Annotated[float, Query(gt=0, lt=1, description="As /plan's gamma.")] = 0.9,
    value: Annotated[
        Literal["activation"] | None,
        Query(description="Colour the nodes by the goal activation (eq. 3; needs a goal)."),
    ] = None,
    max_cost: Annotated[
        float | None,
        Query(
            ge=0,
            description="Highlight the nodes within this cost of the start (as POST /reachable).",
        ),
    ] = None,
    size: Annotated[
        int, Query(ge=100, le=4000, description="Pixels of the map's longer side.")
    ] = 640,
) -> Response:
    """The map drawn as SVG: nodes, edges (arrows one way, width by experience), optionally
    a layout's walls, a plan, a reachable set or the goal activation."""
    view = await views.get(map_id)
    query = {
        "layout": layout,
        "start": start,
        "goal": goal,
        "penalty": penalty,
        "avoid_nodes": avoid_nodes,
        "avoid_region": avoid_region,
        "effort": effort,
        "gamma": gamma,
        "value": value,
        "max_cost": max_cost,
        "size": size,
    }
    svg = await run_in_threadpool(_svg, view, query, settings)
    return Response(svg, media_type=SVG, headers={"X-Map-Version": str(view.version)})
