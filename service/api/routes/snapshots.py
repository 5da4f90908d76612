"""Whole-map snapshots: export in three formats, and import of the exact JSON form."""

import traceback
import zlib
from collections.abc import Iterable, Iterator
from enum import StrEnum
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response, status
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from service.api.bodies import require_json
from service.api.deps import MapId, SessionmakerDep, SettingsDep
from service.api.routes.maps import to_public
from service.domain.params import TGNGParams
from service.domain.schemas import MapPublic
from service.domain.snapshots import parse_snapshot
from service.exceptions import InvalidSnapshot
from service.storage import collector, export, store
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


# zlib level 1: a third of level 6's CPU for a snapshot, and most of its saving on JSON and
# GraphML (see docs/service.md, Limits).
GZIP_LEVEL = 1
GZIP_PIECE = 256 * 1024  # compressed bytes gathered before a piece is sent


def accepts_gzip(accept_encoding: str | None) -> bool:
    """Whether an Accept-Encoding header admits gzip (named, or by ``*``, with q > 0)."""
    if not accept_encoding:
        return False
    weights: dict[str, float] = {}
    for item in accept_encoding.split(","):
        coding, _, params = item.partition(";")
        q = 1.0
        for param in params.split(";"):
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        weights[coding.strip().lower()] = q
    q = weights.get("gzip", weights.get("x-gzip", weights.get("*", 0.0)))
    return q > 0


def gzipped(pieces: Iterable[bytes]) -> Iterator[bytes]:
    """``pieces`` as one gzip stream, compressed as they come, in pieces of about
    :data:`GZIP_PIECE` bytes."""
    deflate = zlib.compressobj(GZIP_LEVEL, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    out: list[bytes] = []
    size = 0
    for piece in pieces:
        chunk = deflate.compress(piece)
        if chunk:
            out.append(chunk)
            size += len(chunk)
            if size >= GZIP_PIECE:
                yield b"".join(out)
                out, size = [], 0
    out.append(deflate.flush())
    yield b"".join(out)


@router.get(
    "/{map_id}/snapshot",
    response_class=Response,
    responses={
        status.HTTP_200_OK: {
            "description": "json: networkx node-link data (edge list under 'edges', "
            "parameters and learner state under 'graph'); graphml; geojson (2-D maps). "
            "The X-Map-Version header gives the version. Sent as it is written (chunked); "
            "gzip-encoded (Content-Encoding: gzip) when Accept-Encoding admits gzip.",
            "content": {media: {} for media in _MEDIA.values()},
        }
    },
)
def read_snapshot(
    map_id: MapId,
    factory: SessionmakerDep,
    format: Annotated[SnapshotFormat, Query(description="Encoding.")] = SnapshotFormat.json,
    accept_encoding: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> Response:
    """The whole map at its newest version."""
    row, state = store.read_map_state(factory, map_id)
    headers = {"X-Map-Version": str(row.version), "Vary": "Accept-Encoding"}
    pieces: Iterable[bytes]
    if format is SnapshotFormat.graphml:
        pieces = export.iter_graphml(row.name, state)
    elif format is SnapshotFormat.geojson:
        pieces = [export.dumps(export.to_geojson(row.name, state))]
    else:
        pieces = export.iter_node_link(row.name, state)
    if accepts_gzip(accept_encoding):
        headers["Content-Encoding"] = "gzip"
        pieces = gzipped(pieces)
    # A sync iterator: Starlette runs each step in the threadpool, off the event loop.
    return StreamingResponse(iter(pieces), media_type=_MEDIA[format], headers=headers)


def _drop_locals(exc: BaseException | None) -> None:
    """Clear the finished frames of an exception's traceback, and of those it was raised
    from, so that the objects their locals refer to can be freed now."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        traceback.clear_frames(exc.__traceback__)
        exc = exc.__cause__ or exc.__context__


@router.post(
    "/import",
    response_model=MapPublic,
    status_code=status.HTTP_201_CREATED,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"type": "object"}}},
            "description": "A JSON snapshot from GET /v1/maps/{map_id}/snapshot; it may be "
            "sent with Content-Encoding: gzip (inflated as it arrives, within "
            "TGNG_MAX_INFLATED_BODY_BYTES).",
        }
    },
    responses={
        400: {"description": "Not JSON, or a corrupt gzip body (code 'invalid_content_encoding')"},
        413: {"description": "Too many nodes, or too large a body (sent, or once inflated)"},
        415: {"description": "Not application/json, or a Content-Encoding other than gzip"},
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

    def parse_and_create() -> MapPublic:
        # The collector stays paused from the parse until the parsed snapshot is freed: its
        # millions of lists and dicts were made with it paused, so the first collection after
        # a resume would walk them all (0.2 s for a 95 MB snapshot) and find nothing to free.
        with collector.paused:
            try:
                name, state = parse_snapshot(
                    body,
                    max_nodes=settings.max_nodes_import,
                    max_degree=settings.max_degree_import,
                )
                try:  # the parameters as the API takes them (strict types, no unknown names)
                    TGNGParams.model_validate(state.params)
                except ValueError as exc:
                    raise InvalidSnapshot(str(exc)) from exc
                with write_session(factory) as session:
                    row = store.create_map(session, name=name, state=state)
                    session.commit()
                    return to_public(row)
            except Exception as exc:
                _drop_locals(exc)  # a refused snapshot's frames hold the parsed document
                raise

    public = await run_in_threadpool(parse_and_create)
    return JSONResponse(
        public.model_dump(mode="json"),
        status_code=status.HTTP_201_CREATED,
        headers={"Location": f"/v1/maps/{public.id}"},
    )
