"""JSON request and response bodies handled as bytes, for the routes where FastAPI's generic
handling costs more than the work: the read path (locate, plan, act), which an agent calls at
every step.

A FastAPI body parameter parses the content type with ``email``, the JSON with the stdlib, and
then validates Python objects; a response model is validated again before it is serialised.
Here the bytes are validated by pydantic-core in one pass and the answer is serialised once.
Errors are the same problems as FastAPI's (``RequestValidationError``), and
:func:`openapi_body` keeps the request schema in the spec.
"""

from typing import Any, TypeVar

from fastapi import Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from starlette.concurrency import run_in_threadpool

from service.exceptions import UnsupportedMediaType

Model = TypeVar("Model", bound=BaseModel)
# Bodies up to this size are validated on the event loop (tens of microseconds); larger ones,
# up to the body limit, in the threadpool.
INLINE_BODY_BYTES = 64 * 1024


def media_type(request: Request) -> str:
    """The request's media type, lowercased, without parameters."""
    return request.headers.get("content-type", "").split(";", 1)[0].strip().lower()


def require_json(request: Request, what: str) -> None:
    """415 unless the body is declared ``application/json`` (or a ``+json`` type)."""
    media = media_type(request)
    if media != "application/json" and not (
        media.startswith("application/") and media.endswith("+json")
    ):
        raise UnsupportedMediaType(f"send {what} as application/json")


async def read_model(request: Request, model: type[Model], what: str = "the body") -> Model:
    """The body validated as ``model``: 415 for another content type, then the problems of a
    FastAPI body parameter (400 ``malformed_json``, 422 ``invalid_request``)."""
    require_json(request, what)
    body = await request.body()
    try:
        if len(body) <= INLINE_BODY_BYTES:
            return model.model_validate_json(body)
        return await run_in_threadpool(model.model_validate_json, body)
    except ValidationError as exc:
        errors = [{**err, "loc": ("body", *err["loc"])} for err in exc.errors()]
        raise RequestValidationError(errors) from None


def openapi_body(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` declaring a required JSON body of ``model`` (list the model in its
    router module's ``OPENAPI_MODELS``, which ``service.main`` adds to the spec's components)."""
    ref = {"$ref": f"#/components/schemas/{model.__name__}"}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": ref}}}}


def respond(body: BaseModel, status_code: int = status.HTTP_200_OK) -> Response:
    """``body`` serialised once by pydantic-core, as the route's ``response_model`` documents."""
    return Response(body.model_dump_json(), status_code=status_code, media_type="application/json")
