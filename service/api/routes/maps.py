"""Creating, listing, reading and deleting maps."""

from datetime import UTC, datetime
from typing import Any

from fastapi import APIRouter, Response, status

from service.api.deps import LearnersDep, MapDep, MapId, SessionDep, SessionmakerDep, ViewsDep
from service.domain.params import check_params, learned_with
from service.domain.schemas import MapCreate, MapPublic, MapsPublic
from service.exceptions import InvalidParams
from service.storage import store
from service.storage.db import write_session
from service.storage.models import Map
from tgng.state import TGNGState

router = APIRouter(prefix="/v1/maps", tags=["maps"])


def _utc(moment: datetime) -> datetime:
    """SQLite returns stored UTC times without their zone; PostgreSQL with it."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=UTC)


def to_public(row: Map) -> MapPublic:
    """The API view of a map row."""
    return MapPublic(
        id=row.id,
        name=row.name,
        sensor_dim=row.sensor_dim,
        motor_dim=row.motor_dim,
        params=learned_with(row.params),
        version=row.version,
        nodes=row.n_nodes,
        edges=row.n_edges,
        steps=row.n_steps,
        created_at=_utc(row.created_at),
        updated_at=_utc(row.updated_at),
    )


_BUSY: dict[int | str, dict[str, Any]] = {
    status.HTTP_503_SERVICE_UNAVAILABLE: {
        "description": "The database's write lock was not granted in time (Retry-After)"
    }
}


@router.post(
    "", response_model=MapPublic, status_code=status.HTTP_201_CREATED, responses=_BUSY
)
def create_map(body: MapCreate, factory: SessionmakerDep, response: Response) -> MapPublic:
    """Create an empty map with the given dimensions and TGNG parameters."""
    params = body.params.model_dump()
    try:
        check_params(params, body.sensor_dim, body.motor_dim)
    except ValueError as exc:
        raise InvalidParams(str(exc)) from exc
    state = TGNGState.empty(body.sensor_dim, body.motor_dim, params)
    with write_session(factory) as session:
        row = store.create_map(session, name=body.name, state=state)
        session.commit()
    response.headers["Location"] = f"/v1/maps/{row.id}"
    return to_public(row)


@router.get("", response_model=MapsPublic)
def list_maps(session: SessionDep) -> MapsPublic:
    """All maps, oldest first."""
    rows = store.list_maps(session)
    return MapsPublic(data=[to_public(r) for r in rows], count=len(rows))


@router.get("/{map_id}", response_model=MapPublic)
def read_map(row: MapDep) -> MapPublic:
    """One map's dimensions, parameters, size, version and timestamps."""
    return to_public(row)


@router.delete(
    "/{map_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    response_class=Response,
    responses=_BUSY,
)
def delete_map(
    map_id: MapId, factory: SessionmakerDep, views: ViewsDep, learners: LearnersDep
) -> Response:
    """Delete a map with its nodes and edges."""
    # The write lock, as an ingest takes it: concurrent deletes and ingests queue for it.
    with write_session(factory) as session:
        store.delete_map(session, map_id)
        session.commit()
    views.evict(map_id)
    learners.drop(map_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
