"""Whole-map snapshots: export in three formats, and import of the exact JSON form."""

import json
from enum import StrEnum
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from service.api.bodies import require_json
from service.api.deps import MapId, SessionmakerDep, SettingsDep
from service.api.routes.maps import to_public
from service.domain.ingest import load_json
from service.domain.params import TGNGParams
from service.domain.schemas import MapPublic
from service.exceptions import InvalidSnapshot
from service.storage import export, store
from service.storage.db import write_session

router = APIRouter(prefix="/v1/maps", tags=["snapshots"])


class SnapshotFormat(StrEnum):
    """Snapshot encodings."""

    json = "json"
    graphml = "graphml"
    geojson = "geojson"


_MEDIA = {
    SnapshotFormat.json: "application/json",
    SnapshotFormat.graphml: "application/graphml+xml",
    SnapshotFormat.geojson: "application/geo+json",
}


def _dumps(data: Any) -> bytes:
    """Compact JSON whose floats round-trip exactly."""
    return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()


@router.get(
    "/{map_id}/snapshot",
    response_class=Response,
    responses={
        status.HTTP_200_OK: {
            "description": "json: networkx node-link data (edge list under 'edges', "
            "parameters and learner state under 'graph'); graphml; geojson (2-D maps). "
            "The X-Map-Version header gives the version.",
            "content": {media: {} for media in _MEDIA.values()},
        }
    },
)
def read_snapshot(
    map_id: MapId,
    factory: SessionmakerDep,
    format: Annotated[SnapshotFormat, Query(description="Encoding.")] = SnapshotFormat.json,
) -> Response:
    """The whole map at its newest version."""
    row, state = store.read_map_state(factory, map_id)
    headers = {"X-Map-Version": str(row.version)}
    if format is SnapshotFormat.graphml:
        content = export.to_graphml(row.name, state)
    elif format is SnapshotFormat.geojson:
        content = _dumps(export.to_geojson(row.name, state))
    else:
        content = _dumps(export.to_node_link(row.name, state))
    return Response(content, media_type=_MEDIA[format], headers=headers)


@router.post(
    "/import",
    response_model=MapPublic,
    status_code=status.HTTP_201_CREATED,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"type": "object"}}},
            "description": "A JSON snapshot from GET /v1/maps/{map_id}/snapshot.",
        }
    },
    responses={
        413: {"description": "Too many nodes, or too large a body"},
        422: {"description": "Not a valid snapshot, or a node with too many neighbours"},
        503: {"description": "The database's write lock was not granted in time (Retry-After)"},
    },
)
async def import_map(
    request: Request, factory: SessionmakerDep, settings: SettingsDep
) -> JSONResponse:
    """Create a map from a JSON snapshot; learning on it continues exactly as on the original."""
    require_json(request, "the snapshot")
    body = await request.body()

    def create() -> MapPublic:
        data = load_json(body, "the snapshot")
        name, state = export.from_node_link(
            data, max_nodes=settings.max_nodes_import, max_degree=settings.max_degree_import
        )
        try:  # the parameters as the API takes them (strict types, no unknown names)
            TGNGParams.model_validate(state.params)
        except ValueError as exc:
            raise InvalidSnapshot(str(exc)) from exc
        with write_session(factory) as session:
            row = store.create_map(session, name=name, state=state)
            session.commit()
            return to_public(row)

    public = await run_in_threadpool(create)
    return JSONResponse(
        public.model_dump(mode="json"),
        status_code=status.HTTP_201_CREATED,
        headers={"Location": f"/v1/maps/{public.id}"},
    )
