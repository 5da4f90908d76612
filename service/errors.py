"""RFC 9457 problem details: the one table of how each exception is answered, and handlers."""

import logging
from typing import Any, NamedTuple

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.exceptions import (
    BodyInflatesTooLarge,
    BodyTooLarge,
    DatabaseBusy,
    DatabaseUnavailable,
    DegreeTooLarge,
    DimensionMismatch,
    Forbidden,
    InvalidConstraints,
    InvalidContentEncoding,
    InvalidContentLength,
    InvalidObservation,
    InvalidParams,
    InvalidRequest,
    InvalidSnapshot,
    MalformedJson,
    MapEmpty,
    MapNotFound,
    NotTwoDimensional,
    Overloaded,
    RateLimited,
    ReachableTooLarge,
    RenderTooLarge,
    StepsMismatch,
    TableTooLarge,
    TooManyNodes,
    TooManyObservations,
    Unauthorized,
    UnknownLayout,
    UnknownNode,
    UnsupportedContentEncoding,
    UnsupportedMediaType,
)
from tgng.exceptions import NoPath

logger = logging.getLogger(__name__)

PROBLEM_JSON = "application/problem+json"

_CODES_BY_STATUS = {
    status.HTTP_400_BAD_REQUEST: "bad_request",
    status.HTTP_404_NOT_FOUND: "not_found",
    status.HTTP_405_METHOD_NOT_ALLOWED: "method_not_allowed",
    status.HTTP_408_REQUEST_TIMEOUT: "request_timeout",
    status.HTTP_406_NOT_ACCEPTABLE: "not_acceptable",
    status.HTTP_409_CONFLICT: "conflict",
    status.HTTP_413_CONTENT_TOO_LARGE: "too_large",
    status.HTTP_415_UNSUPPORTED_MEDIA_TYPE: "unsupported_media_type",
    status.HTTP_422_UNPROCESSABLE_CONTENT: "invalid_request",
    status.HTTP_503_SERVICE_UNAVAILABLE: "unavailable",
}


class Problem(NamedTuple):
    """How an exception is answered: status, stable ``code``, title, extra members and headers
    (pairs of a header name and the attribute that gives its value)."""

    status: int
    code: str
    title: str
    members: tuple[str, ...] = ()
    headers: tuple[tuple[str, str], ...] = ()


# Every exception answered as a problem, with its status, code, title, the attributes that
# become extra members (in this order; a member that is None is left out) and the headers taken
# from attributes. A subclass of a listed class is answered as that class.
PROBLEMS: dict[type[Exception], Problem] = {
    MalformedJson: Problem(400, "malformed_json", "Malformed json", ("line", "index")),
    InvalidContentLength: Problem(400, "bad_request", "Bad request"),
    InvalidContentEncoding: Problem(400, "invalid_content_encoding", "Invalid content encoding"),
    Unauthorized: Problem(
        401, "unauthorized", "Unauthorized", (), (("WWW-Authenticate", "www_authenticate"),)
    ),
    Forbidden: Problem(403, "forbidden", "Forbidden", ("scope", "required_scope")),
    MapNotFound: Problem(404, "map_not_found", "Map not found", ("map_id",)),
    StepsMismatch: Problem(409, "steps_mismatch", "Steps mismatch", ("current_steps", "version")),
    MapEmpty: Problem(409, "map_empty", "Map empty", ("version",)),
    BodyTooLarge: Problem(413, "body_too_large", "Body too large", ("limit",)),
    BodyInflatesTooLarge: Problem(413, "body_too_large", "Body too large", ("limit",)),
    TooManyObservations: Problem(
        413, "too_many_observations", "Too many observations", ("limit",)
    ),
    TooManyNodes: Problem(413, "too_many_nodes", "Too many nodes", ("limit",)),
    TableTooLarge: Problem(413, "table_too_large", "Table too large", ("cells", "limit")),
    ReachableTooLarge: Problem(
        413, "reachable_too_large", "Reachable too large", ("candidates", "limit")
    ),
    RenderTooLarge: Problem(413, "render_too_large", "Render too large", ("nodes", "limit")),
    DegreeTooLarge: Problem(
        422, "degree_too_large", "Degree too large", ("node", "degree", "limit")
    ),
    UnsupportedMediaType: Problem(415, "unsupported_media_type", "Unsupported media type"),
    UnsupportedContentEncoding: Problem(
        415,
        "unsupported_content_encoding",
        "Unsupported content encoding",
        (),
        (("Accept-Encoding", "accept_encoding"),),
    ),
    InvalidRequest: Problem(422, "invalid_request", "Invalid request"),
    InvalidObservation: Problem(
        422, "invalid_observation", "Invalid observation", ("line", "index")
    ),
    InvalidParams: Problem(422, "invalid_params", "Invalid params"),
    InvalidSnapshot: Problem(422, "invalid_snapshot", "Invalid snapshot"),
    UnknownNode: Problem(422, "unknown_node", "Unknown node", ("node",)),
    DimensionMismatch: Problem(422, "dimension_mismatch", "Dimension mismatch"),
    InvalidConstraints: Problem(422, "invalid_constraints", "Invalid constraints"),
    NoPath: Problem(422, "unreachable", "Unreachable", ("reason",)),
    NotTwoDimensional: Problem(422, "not_two_dimensional", "Not two dimensional"),
    UnknownLayout: Problem(422, "unknown_layout", "Unknown layout"),
    RateLimited: Problem(
        429,
        "rate_limited",
        "Rate limited",
        ("retry_after",),
        (("Retry-After", "retry_after"),),
    ),
    DatabaseUnavailable: Problem(503, "database_unavailable", "Database unavailable"),
    Overloaded: Problem(
        503, "overloaded", "Overloaded", ("retry_after",), (("Retry-After", "retry_after"),)
    ),
    DatabaseBusy: Problem(
        503,
        "database_busy",
        "Database busy",
        ("retry_after",),
        (("Retry-After", "retry_after"),),
    ),
}


def problem_of(exc: Exception) -> Problem | None:
    """The entry of :data:`PROBLEMS` for ``exc`` (its nearest listed class), if any."""
    for cls in type(exc).__mro__:
        problem = PROBLEMS.get(cls)
        if problem is not None:
            return problem
    return None


def render(exc: Exception) -> JSONResponse:
    """The problem+json answer to an exception listed in :data:`PROBLEMS`."""
    problem = problem_of(exc)
    if problem is None:
        raise TypeError(f"{type(exc).__name__} is not in service.errors.PROBLEMS")
    extra = {m: v for m in problem.members if (v := getattr(exc, m, None)) is not None}
    response = problem_response(
        problem.status, problem.code, str(exc), title=problem.title, **extra
    )
    for header, attribute in problem.headers:
        response.headers[header] = str(getattr(exc, attribute))
    return response


def problem_response(
    status_code: int, code: str, detail: str, *, title: str | None = None, **extra: Any
) -> JSONResponse:
    """A problem+json response with the stable ``code`` members clients switch on."""
    body = {
        "type": f"urn:tgng:problem:{code}",
        "title": title or code.replace("_", " ").capitalize(),
        "status": status_code,
        "detail": detail,
        "code": code,
        **extra,
    }
    return JSONResponse(body, status_code=status_code, media_type=PROBLEM_JSON)


def _jsonable_errors(errors: Any) -> list[dict[str, Any]]:
    """Pydantic errors without the parts that need not be JSON (ctx exceptions, raw input)."""
    out = []
    for err in errors:
        item = {
            "loc": list(err.get("loc", ())),
            "msg": str(err.get("msg", "")),
            "type": err.get("type"),
        }
        out.append(item)
    return out


async def _problem_handler(_request: Request, exc: Exception) -> JSONResponse:
    return render(exc)


async def _validation_handler(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = _jsonable_errors(exc.errors())
    if any(e["type"] == "json_invalid" for e in errors):
        return problem_response(
            status.HTTP_400_BAD_REQUEST,
            "malformed_json",
            "the request body is not valid JSON",
            errors=errors,
        )
    first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
    where = ".".join(str(p) for p in first["loc"])
    return problem_response(
        status.HTTP_422_UNPROCESSABLE_CONTENT,
        "invalid_request",
        f"{where}: {first['msg']}",
        errors=errors,
    )


async def _http_handler(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    # Raised from a listed exception (as the body middleware does, because FastAPI passes an
    # HTTPException from a body's receive on and turns any other into a 400): answer that one.
    if isinstance(exc.__cause__, Exception) and problem_of(exc.__cause__) is not None:
        return render(exc.__cause__)
    code = _CODES_BY_STATUS.get(exc.status_code, "http_error")
    return problem_response(exc.status_code, code, str(exc.detail))


async def _pool_timeout_handler(_request: Request, exc: Exception) -> JSONResponse:
    """Every pooled connection stayed in use for TGNG_POOL_TIMEOUT_S: busy, not broken."""
    return render(DatabaseBusy("no database connection of this worker's pool came free in time"))


async def _unexpected_handler(_request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error", exc_info=exc)
    return problem_response(
        status.HTTP_500_INTERNAL_SERVER_ERROR, "internal_error", "an unexpected error occurred"
    )


def install_error_handlers(app: FastAPI) -> None:
    """Answer every error, expected or not, as problem+json."""
    for cls in PROBLEMS:
        app.add_exception_handler(cls, _problem_handler)
    app.add_exception_handler(RequestValidationError, _validation_handler)
    app.add_exception_handler(StarletteHTTPException, _http_handler)
    app.add_exception_handler(PoolTimeout, _pool_timeout_handler)
    app.add_exception_handler(Exception, _unexpected_handler)
