"""Where observations enter: a sensor stream learned into a map as one transaction."""

from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from starlette.concurrency import run_in_threadpool

from service.api.bodies import media_type
from service.api.deps import LearnersDep, MapId, SessionmakerDep, SettingsDep, ViewsDep
from service.domain.ingest import parse_stream
from service.domain.learning import learn
from service.domain.schemas import IngestResult, Observation, ObservationBatch
from service.exceptions import InvalidRequest
from service.storage import store

router = APIRouter(prefix="/v1/maps", tags=["observations"])

_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {"$ref": "#/components/schemas/ObservationBatch"},
            },
            "application/x-ndjson": {
                "schema": {"$ref": "#/components/schemas/Observation"},
                "description": "One Observation object per line (expected_steps as a query "
                "parameter).",
            },
        },
        "description": "Either media type may be sent with Content-Encoding: gzip.",
    }
}


@router.post(
    "/{map_id}/observations",
    response_model=IngestResult,
    openapi_extra=_BODY,
    responses={
        status.HTTP_409_CONFLICT: {
            "description": "expected_steps differs from the map's step count"
        },
        status.HTTP_400_BAD_REQUEST: {
            "description": "Not JSON (code 'malformed_json'), or a corrupt gzip body (code "
            "'invalid_content_encoding')"
        },
        status.HTTP_413_CONTENT_TOO_LARGE: {
            "description": "Too many observations or too large a body (sent, or once a gzip "
            "body is inflated)"
        },
        status.HTTP_415_UNSUPPORTED_MEDIA_TYPE: {
            "description": "Neither application/json nor application/x-ndjson, or a "
            "Content-Encoding other than gzip (code 'unsupported_content_encoding')"
        },
        status.HTTP_422_UNPROCESSABLE_CONTENT: {
            "description": "A bad observation (the problem names its line), or a node that "
            "would have too many neighbours (code 'degree_too_large')"
        },
        status.HTTP_503_SERVICE_UNAVAILABLE: {
            "description": "The database's write lock was not granted in time (Retry-After)"
        },
    },
)
async def ingest_observations(
    map_id: MapId,
    request: Request,
    settings: SettingsDep,
    factory: SessionmakerDep,
    learners: LearnersDep,
    views: ViewsDep,
    expected_steps: Annotated[
        int | None, Query(ge=0, description="Same as the body's expected_steps (for NDJSON).")
    ] = None,
) -> IngestResult:
    """Learn a sensor stream: all of it as one new version, or nothing."""

    def dims() -> tuple[int, int]:
        with factory() as session:
            row = store.get_map(session, map_id)
            return row.sensor_dim, row.motor_dim

    sensor_dim, motor_dim = await run_in_threadpool(dims)
    body = await request.body()
    stream = await run_in_threadpool(
        parse_stream,
        body,
        media_type(request),
        sensor_dim=sensor_dim,
        motor_dim=motor_dim,
        max_observations=settings.max_observations,
    )
    if (
        expected_steps is not None
        and stream.expected_steps is not None
        and expected_steps != stream.expected_steps
    ):
        raise InvalidRequest("expected_steps in the query and in the body differ")
    expected = stream.expected_steps if stream.expected_steps is not None else expected_steps
    return await run_in_threadpool(
        learn, factory, learners, views, map_id, stream, expected, settings.max_degree_import
    )


# The body is parsed by hand (for line numbers and NDJSON); these keep its schemas in the spec.
OPENAPI_MODELS = (Observation, ObservationBatch)
