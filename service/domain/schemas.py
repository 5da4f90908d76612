"""Request and response bodies of API version 1 (pydantic), apart from the ORM models."""

from datetime import datetime
from typing import Annotated, Any, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidatorFunctionWrapHandler,
    WrapValidator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from service.domain.params import TGNGParams
from service.storage.models import NAME_MAX_LENGTH, NAME_PATTERN
from tgng.state import MAX_VALUE


def _short_bound(errors: tuple[str, ...], message: str) -> WrapValidator:
    """The native checks, but a broken bound of ``MAX_VALUE`` (one of the error types
    ``errors``) said as ``1e+150`` in ``message``, not in the 151 digits pydantic writes."""

    def check(value: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        try:
            return handler(value)
        except ValidationError as exc:
            if not any(e["type"] in errors for e in exc.errors()):
                raise
            raise PydanticCustomError(
                "magnitude_too_large", message, {"bound": f"{MAX_VALUE:g}"}
            ) from None

    return WrapValidator(check)


# JSON numbers only (no strings, no booleans), and never NaN or infinity.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
# A value of a reading (or a region's centre, or its radius): at most tgng.state.MAX_VALUE in
# magnitude, the bound of the learner's readings, so that the squared distance of any two is
# finite (beyond it a reading could be nearest to no node).
Bounded = Annotated[Finite, Field(ge=-MAX_VALUE, le=MAX_VALUE)]
Vector = Annotated[
    list[Bounded],
    Field(min_length=1, max_length=4096),
    _short_bound(
        ("less_than_equal", "greater_than_equal"), "values must be at most {bound} in magnitude"
    ),
]
Distance = Annotated[
    Finite,
    Field(ge=0, le=MAX_VALUE),
    _short_bound(("less_than_equal",), "Input should be at most {bound}"),
]
NodeId = Annotated[int, Field(ge=0, strict=True)]
DIRECTION_KEY = r"^[+-]([xy]|[0-9]+)$"
# Per request: an avoided node costs a set entry, a region a KD-tree ball query over the map.
MAX_AVOID_NODES = 10_000
MAX_AVOID_REGIONS = 100


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MapCreate(_Body):
    """A new, empty map."""

    name: str = Field(
        min_length=1,
        max_length=NAME_MAX_LENGTH,
        pattern=NAME_PATTERN,
        description="1 to 200 characters, no control characters.",
    )
    sensor_dim: int = Field(ge=1, le=4096, strict=True)
    motor_dim: int = Field(2, ge=1, le=64, strict=True)
    params: TGNGParams = Field(default_factory=TGNGParams)


class MapPublic(BaseModel):
    """A map's description: dimensions, parameters, size and version."""

    id: int
    name: str
    sensor_dim: int
    motor_dim: int
    params: dict[str, Any] = Field(
        description="Every learner parameter as the map learns with it; one a map stored "
        "before the parameter existed has the value of its time (tgng.state.ABSENT_PARAMS)."
    )
    version: int = Field(description="Rises by one with every committed change.")
    nodes: int
    edges: int = Field(description="Edges with experience in at least one direction.")
    steps: int = Field(description="Observations learned so far.")
    created_at: datetime
    updated_at: datetime


class MapsPublic(BaseModel):
    """All maps."""

    data: list[MapPublic]
    count: int


class Observation(_Body):
    """One sensor reading and the motor vector executed to arrive at it."""

    sensor: Vector
    motor: Vector | None = Field(
        None, description="Motor executed to arrive at this reading; null at a reset."
    )
    reset: bool = Field(
        False, description="Start a new episode: no edge from the previous reading."
    )
    failed: bool = Field(
        False,
        description="The motor failed, in full or in part (a bumper, a slide along a wall): a "
        "failed move however the reading changed, which no edge learns from and which "
        "weakens the edges the motor contradicts (the learner's stall rule). Ignored at a "
        "reset, with a zero motor, or where the map's stall is 0.",
    )


class ObservationBatch(_Body):
    """A sensor stream, learned as one transaction (also accepted as application/x-ndjson)."""

    observations: list[Observation]
    expected_steps: int | None = Field(
        None, ge=0, description="If given, must equal the map's step count (else 409)."
    )


class IngestResult(BaseModel):
    """What an ingest committed."""

    map_id: int
    version: int
    accepted: int
    nodes: int
    edges: int
    steps: int


class LocateRequest(_Body):
    """A sensor reading to find on the map."""

    sensor: Vector
    k: int = Field(1, ge=1, strict=True)
    radius: Distance | None = Field(None, description="Only nodes within this distance.")


class NodeMatch(BaseModel):
    """A node near the reading."""

    node: int
    distance: float
    prototype: list[float]


class LocateResult(BaseModel):
    """The nearest nodes, closest first."""

    version: int
    matches: list[NodeMatch]


class Place(_Body):
    """A place on the map: a sensor reading (localised to its nearest node) or a node id."""

    sensor: Vector | None = None
    node: NodeId | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Self:
        if (self.sensor is None) == (self.node is None):
            raise ValueError("give exactly one of 'sensor' or 'node'")
        return self


class Region(_Body):
    """A ball in sensor space whose nodes the path must avoid."""

    center: Vector
    radius: Distance


class ConstraintsIn(_Body):
    """Preferences and prohibitions for planning."""

    direction_penalties: dict[
        Annotated[str, Field(pattern=DIRECTION_KEY)], Annotated[Finite, Field(ge=0, le=1)]
    ] = Field(
        default_factory=dict,
        description="Penalty in [0, 1] per motor direction: +x -x +y -y (first two motor "
        "dimensions) or +0 -0 +1 -1 ... for any.",
    )
    avoid_nodes: list[NodeId] = Field(default_factory=list, max_length=MAX_AVOID_NODES)
    avoid_regions: list[Region] = Field(default_factory=list, max_length=MAX_AVOID_REGIONS)
    effort: Finite = Field(
        0.0,
        ge=0,
        description="Cost per unit of motor-vector norm: traversing an edge with motor "
        "vector mv costs effort * |mv| (Euclidean norm) of the goal activation.",
    )


Gamma = Annotated[Finite, Field(gt=0, lt=1, description="Discount of the goal activation.")]


class PlanRequest(_Body):
    """A start, a goal, and how to get there."""

    start: Place
    goal: Place
    constraints: ConstraintsIn = Field(default_factory=ConstraintsIn)
    gamma: Gamma = 0.9


class PlanPublic(BaseModel):
    """A path from start to goal with the motors that walk it."""

    version: int
    start_node: int
    goal_node: int
    nodes: list[int]
    motors: list[list[float]] = Field(description="One motor vector per hop.")
    prototypes: list[list[float]]
    cost: float = Field(description="-log of the start's activation.")
    activation: float
    length: float = Field(description="Sum of the motor vectors' norms.")
    hops: int


class TableRequest(_Body):
    """Plans from every source to every target, summarised (a many-to-many cost table)."""

    sources: list[Place] = Field(min_length=1)
    targets: list[Place] = Field(min_length=1)
    constraints: ConstraintsIn = Field(default_factory=ConstraintsIn)
    gamma: Gamma = 0.9


class TablePublic(BaseModel):
    """Row i, column j: /plan's answer from source i to target j; null where it has no path."""

    version: int
    source_nodes: list[int]
    target_nodes: list[int]
    cost: list[list[float | None]] = Field(description="/plan's cost, -log of the activation.")
    length: list[list[float | None]] = Field(description="/plan's length.")
    hops: list[list[int | None]] = Field(description="/plan's hops.")


Bound = Annotated[Finite, Field(ge=0)]


class ReachableRequest(_Body):
    """A start and a bound on the plans' cost or length (exactly one)."""

    start: Place
    max_cost: Bound | None = Field(
        None, description="Nodes whose plan from the start has at most this cost."
    )
    max_length: Bound | None = Field(
        None,
        description="Nodes whose plan from the start is at most this long (the planned "
        "path's length; it is the cheapest path, not always the shortest).",
    )
    constraints: ConstraintsIn = Field(default_factory=ConstraintsIn)
    gamma: Gamma = 0.9

    @model_validator(mode="after")
    def _exactly_one(self) -> Self:
        if (self.max_cost is None) == (self.max_length is None):
            raise ValueError("give exactly one of 'max_cost' or 'max_length'")
        return self


class ReachablePublic(BaseModel):
    """The nodes within the bound, cheapest first: element i of each list is about node i."""

    version: int
    start_node: int
    nodes: list[int]
    cost: list[float] = Field(description="/plan's cost from the start to the node.")
    length: list[float] = Field(description="/plan's length from the start to the node.")
    hops: list[int] = Field(description="/plan's hops from the start to the node.")
    prototypes: list[list[float]] = Field(description="The nodes' prototypes.")


class ActRequest(_Body):
    """One closed-loop control step: where am I, which way to the goal."""

    sensor: Vector
    goal: Place
    constraints: ConstraintsIn = Field(default_factory=ConstraintsIn)
    mode: Literal["weighted", "best", "plan"] = Field(
        "weighted",
        description="weighted: the activity-weighted average of the edges uphill (the "
        "paper's); best: the edge to the most active neighbour; plan: the edge /plan takes "
        "at the active node.",
    )
    gamma: Gamma = 0.9


class ActPublic(BaseModel):
    """The motor vector to execute next."""

    version: int
    node: int = Field(description="The active node (nearest to the sensor reading).")
    goal_node: int
    motor: list[float]
    activation: float
    at_goal: bool


class HealthPublic(BaseModel):
    """Liveness with a database round trip."""

    status: Literal["ok"]
    database: Literal["ok"]


class StatusPublic(BaseModel):
    """What is running and what it serves."""

    version: str
    api_version: str
    maps: int
    database: str
    schema_revision: str | None
    build: dict[str, str]
