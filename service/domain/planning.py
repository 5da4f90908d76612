"""Answering locate, plan and act on a map view with tgng.planner and tgng.controller:
requests are localised, constraints translated, and goal activations cached per version.

Answers are built with ``model_construct``: their values come from the map's own arrays, so
validating them again would only cost time on the hot path (the tests validate them)."""

import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from service.domain.schemas import (
    ActPublic,
    ActRequest,
    ConstraintsIn,
    LocateRequest,
    LocateResult,
    NodeMatch,
    Place,
    PlanPublic,
    PlanRequest,
    ReachablePublic,
    ReachableRequest,
    TablePublic,
    TableRequest,
)
from service.domain.views import MapView
from service.exceptions import (
    DimensionMismatch,
    InvalidConstraints,
    InvalidRequest,
    MapEmpty,
    ReachableTooLarge,
    TableTooLarge,
    UnknownNode,
)
from tgng.controller import control_motor
from tgng.planner import (
    SLACK,
    Constraints,
    GoalField,
    field_paths,
    goal_field,
    goal_fields,
    no_path,
    parse_direction,
    plan,
    plan_lower_bounds,
    reachable_within,
)

# Avoided nodes that a request may list and still be resolved on the event loop.
QUICK_AVOID_NODES = 256
# Nearest nodes that /locate may return and still be answered on the event loop.
QUICK_K = 64
# Up to this many nodes a /plan toward a goal whose field is not cached computes the goal field
# (a fraction of a millisecond) and caches it for the next /plan or /act toward that goal.
# Beyond, the first /plan toward a goal searches from it only until the start's activation is
# final (tgng.planner.plan without a field: 3.6 instead of 18 ms at 96,000 nodes), and a second
# /plan toward it, within the view's last cache_size new goals, computes and caches the field.
WHOLE_FIELD_MAX_NODES = 4096


def quick_to_prepare(view: MapView, body: PlanRequest | ActRequest) -> bool:
    """Whether :func:`prepare` takes microseconds (so it may run on the event loop): quick
    localisations, no regions (each a KD-tree ball query) and few avoided nodes."""
    constraints = body.constraints
    return (
        view.quick_to_locate
        and not constraints.avoid_regions
        and len(constraints.avoid_nodes) <= QUICK_AVOID_NODES
    )


def quick_to_locate(view: MapView, body: LocateRequest) -> bool:
    """Whether :func:`locate` takes microseconds (a quick localisation, a small k)."""
    return view.quick_to_locate and body.k <= QUICK_K


def _require_nodes(view: MapView) -> cKDTree:
    """The view's KD-tree, or MapEmpty if the map has no nodes (it then has no tree)."""
    if view.tree is None:
        raise MapEmpty(view.version)
    return view.tree


def _check_dim(view: MapView, sensor: list[float], what: str) -> None:
    if len(sensor) != view.sensor_dim:
        raise DimensionMismatch(
            f"{what} has {len(sensor)} values, the map's sensors have {view.sensor_dim}"
        )


def _check_sensor(view: MapView, sensor: list[float], what: str) -> np.ndarray:
    _check_dim(view, sensor, what)
    return np.asarray(sensor, dtype=np.float64)


def resolve(view: MapView, places: list[tuple[Place | list[float], str]]) -> list[int]:
    """Node ids of places, each a ``Place`` or a bare reading, named ``what`` in errors."""
    _require_nodes(view)
    ids: list[int] = []
    readings: list[list[float]] = []
    slots: list[int] = []
    for place, what in places:
        if isinstance(place, Place) and place.node is not None:
            if place.node >= view.n_nodes:
                raise UnknownNode(
                    f"{what} node {place.node} is not in the map (0..{view.n_nodes - 1})",
                    place.node,
                )
            ids.append(place.node)
            continue
        if isinstance(place, Place):
            assert place.sensor is not None, "a Place has a sensor or a node (Place._exactly_one)"
            reading, what = place.sensor, f"{what}.sensor"
        else:
            reading = place
        _check_dim(view, reading, what)
        slots.append(len(ids))
        ids.append(-1)
        readings.append(reading)
    # All readings in one call: a KD-tree query's fixed cost is paid once.
    for slot, node in zip(slots, view.nearest(readings) if readings else (), strict=True):
        ids[slot] = node
    return ids


def to_constraints(view: MapView, body: ConstraintsIn) -> Constraints:
    """The planner's constraints: regions become avoided nodes, every key and id is checked."""
    for key in body.direction_penalties:
        try:
            parse_direction(key, view.motor_dim)
        except ValueError as exc:
            raise InvalidConstraints(str(exc)) from exc
    for node in body.avoid_nodes:
        if node >= view.n_nodes:
            raise UnknownNode(f"avoid_nodes: node {node} is not in the map", node)
    avoid = frozenset(body.avoid_nodes)
    if body.avoid_regions:
        # One region at a time into a mask: a ball may hold every node of the map.
        inside = np.zeros(view.n_nodes, dtype=bool)
        tree = _require_nodes(view)
        for region in body.avoid_regions:
            center = _check_sensor(view, region.center, "avoid_regions.center")
            inside[tree.query_ball_point(center, r=region.radius)] = True
        avoid = avoid.union(np.flatnonzero(inside).tolist())
    return Constraints(
        direction_penalties=dict(body.direction_penalties),
        avoid_nodes=avoid,
        effort=body.effort,
    )


# A goal activation's cache key: goal, sorted direction penalties, sorted avoided nodes, effort,
# gamma.
ActivationKey = tuple[int, tuple[tuple[str, float], ...], tuple[int, ...], float, float]


def _activation_key(goal: int, constraints: Constraints, gamma: float) -> ActivationKey:
    return (
        goal,
        tuple(sorted(constraints.direction_penalties.items())),
        tuple(sorted(constraints.avoid_nodes)),
        constraints.effort,
        gamma,
    )


@dataclass(frozen=True)
class Resolved:
    """A plan or act request resolved on one view: where from, where to, under what."""

    view: MapView
    body: PlanRequest | ActRequest
    start: int
    goal: int
    constraints: Constraints
    key: ActivationKey

    @property
    def is_cached(self) -> bool:
        """Whether the goal activation is computed already (the answer then takes microseconds)."""
        return self.view.has(self.key)


def prepare(view: MapView, body: PlanRequest | ActRequest) -> Resolved:
    """Resolve a request's start (the plan's start or the act's active node), goal and
    constraints on the view, checking every id and dimension."""
    here = (body.start, "start") if isinstance(body, PlanRequest) else (body.sensor, "sensor")
    start, goal = resolve(view, [here, (body.goal, "goal")])
    constraints = to_constraints(view, body.constraints)
    return Resolved(
        view, body, start, goal, constraints, _activation_key(goal, constraints, body.gamma)
    )


def field(q: Resolved) -> GoalField:
    """The goal activation (eq. 3) and best edges, once per version, goal, constraints, gamma."""
    computed: GoalField = q.view.cached(
        q.key, lambda: goal_field(q.view.graph, q.goal, q.constraints, gamma=q.body.gamma)
    )
    return computed


def locate(view: MapView, body: LocateRequest, max_k: int) -> LocateResult:
    """The k nearest nodes to a reading (within ``radius`` if given), closest first."""
    tree = _require_nodes(view)
    if body.k > max_k:
        raise InvalidRequest(f"k may be at most {max_k}")
    x = _check_sensor(view, body.sensor, "sensor")
    k = min(body.k, view.n_nodes)
    bound = math.inf if body.radius is None else body.radius
    dist, idx = tree.query(x, k=k, distance_upper_bound=bound)
    dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
    nodes = view.graph.nodes
    matches = [
        NodeMatch.model_construct(node=int(i), distance=float(d), prototype=nodes[i].tolist())
        for d, i in zip(dist, idx, strict=True)
        if i < view.n_nodes
    ]
    return LocateResult.model_construct(version=view.version, matches=matches)


def plan_route(q: Resolved) -> PlanPublic:
    """The library's plan from start to goal under the constraints (or its ``NoPath``)."""
    view, start, goal = q.view, q.start, q.goal
    if view.n_nodes <= WHOLE_FIELD_MAX_NODES or view.has(q.key) or view.seen(q.key):
        p = plan(view.graph, start, goal, q.constraints, gamma=q.body.gamma, field=field(q))
    else:  # the same plan, from a search that stops at the start
        p = plan(view.graph, start, goal, q.constraints, gamma=q.body.gamma)
    return PlanPublic.model_construct(
        version=view.version,
        start_node=start,
        goal_node=goal,
        nodes=p.nodes,
        motors=p.motors.tolist(),
        prototypes=view.graph.nodes[p.nodes].tolist(),
        cost=p.cost,
        activation=p.activation,
        length=p.length,
        hops=p.hops,
    )


def _or_none(matrix: np.ndarray, missing: float) -> list[list[Any]]:
    """``matrix`` as lists, with every ``missing`` value (inf, or -1 hops) as None."""
    cells = matrix.astype(object)
    cells[matrix == missing] = None
    rows: list[list[Any]] = cells.tolist()
    return rows


# Goal fields computed in one batch by /table: the memory of a batch is this many fields.
TABLE_FIELD_CHUNK = 16


def table(
    view: MapView, body: TableRequest, max_cells: int, max_targets: int | None = None
) -> TablePublic:
    """/plan's cost, length and hops from every source to every target: one goal field per
    target (cached as /plan caches it), walked from every source."""
    cells = len(body.sources) * len(body.targets)
    if cells > max_cells:
        raise TableTooLarge(len(body.sources), len(body.targets), max_cells)
    places: list[tuple[Place | list[float], str]] = [
        (p, f"sources[{i}]") for i, p in enumerate(body.sources)
    ]
    places += [(p, f"targets[{i}]") for i, p in enumerate(body.targets)]
    nodes = resolve(view, places)
    sources, targets = nodes[: len(body.sources)], nodes[len(body.sources) :]
    constraints = to_constraints(view, body.constraints)
    keys = {t: _activation_key(t, constraints, body.gamma) for t in targets}
    if max_targets is not None and len(keys) > max_targets:
        raise TableTooLarge(len(sources), len(targets), max_targets, distinct=len(keys))
    missing = sorted(t for t, key in keys.items() if not view.has(key))
    fresh: dict[int, GoalField] = {}

    def compute(target: int) -> GoalField:
        found = fresh.pop(target, None)
        return found or goal_field(view.graph, target, constraints, gamma=body.gamma)

    # The fields not cached yet in batches of TABLE_FIELD_CHUNK; cached() keeps one per key
    # however many ask (and computes one afresh if it was evicted since has() was asked).
    fields: dict[int, GoalField] = {}
    for i in range(0, len(missing), TABLE_FIELD_CHUNK):
        chunk = missing[i : i + TABLE_FIELD_CHUNK]
        batch = goal_fields(view.graph, chunk, constraints, gamma=body.gamma)
        fresh.update(zip(chunk, batch, strict=True))
        for t in chunk:
            fields[t] = view.cached(keys[t], partial(compute, t))
        fresh.clear()
    for t, key in keys.items():
        if t not in fields:
            fields[t] = view.cached(key, partial(compute, t))
    starts = np.array(sources, dtype=np.int64)
    columns = [field_paths(view.graph, fields[t], starts, constraints) for t in targets]
    cost = np.column_stack([c.cost for c in columns])
    length = np.column_stack([c.length for c in columns])
    hops = np.column_stack([c.hops for c in columns])
    return TablePublic.model_construct(
        version=view.version,
        source_nodes=sources,
        target_nodes=targets,
        cost=_or_none(cost, math.inf),
        length=_or_none(length, math.inf),
        hops=_or_none(hops, -1),
    )


def reachable(
    view: MapView, body: ReachableRequest, max_nodes: int, max_effort_nodes: int | None = None
) -> ReachablePublic:
    """Every node whose /plan from the start costs (or is long) at most the bound."""
    (start,) = resolve(view, [(body.start, "start")])
    constraints = to_constraints(view, body.constraints)
    if constraints.effort > 0 and max_effort_nodes is not None:
        max_nodes = min(max_nodes, max_effort_nodes)  # each candidate is then a full search
    graph = view.graph
    bounds = plan_lower_bounds(graph, start, constraints, gamma=body.gamma)
    if body.max_cost is not None:
        lower, bound = bounds[0], body.max_cost
    else:
        assert body.max_length is not None, "exactly one bound (ReachableRequest._exactly_one)"
        lower, bound = bounds[1], body.max_length
    candidates = int(np.count_nonzero(np.isfinite(bounds[0]) & (lower <= bound * (1 + SLACK))))
    if candidates > max_nodes:
        raise ReachableTooLarge(candidates, max_nodes)
    r = reachable_within(
        graph,
        start,
        constraints,
        gamma=body.gamma,
        max_cost=body.max_cost,
        max_length=body.max_length,
        bounds=bounds,
    )
    return ReachablePublic.model_construct(
        version=view.version,
        start_node=start,
        nodes=r.nodes.tolist(),
        cost=r.cost.tolist(),
        length=r.length.tolist(),
        hops=r.hops.tolist(),
        prototypes=graph.nodes[r.nodes].tolist(),
    )


def act(q: Resolved) -> ActPublic:
    """One control step: the active node and the motor vector to execute toward the goal."""
    view, node, goal, constraints = q.view, q.start, q.goal, q.constraints
    assert isinstance(q.body, ActRequest), "act answers an act request (prepare keeps the body)"
    f = field(q)
    a = f.activation
    if node == goal:
        motor = np.zeros(view.motor_dim)
    elif not a[node] > 0:
        raise no_path(view.graph, node, goal, constraints, gamma=q.body.gamma)
    else:
        motor = control_motor(view.graph, f, node, mode=q.body.mode)
    return ActPublic.model_construct(
        version=view.version,
        node=node,
        goal_node=goal,
        motor=motor.tolist(),
        activation=float(a[node]),
        at_goal=node == goal,
    )
