"""Builds the FastAPI app: settings, database (migrated on start), caches, routes, errors."""

import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute

import service
from service.api.docs import install_docs
from service.api.middleware import BodySizeLimit
from service.api.routes import health, maps, navigation, observations, render, snapshots, web
from service.api.security import Authenticate, LoadShed
from service.config import Settings, get_settings
from service.domain.auth import Authenticator, RateLimiter, required_scope
from service.domain.learning import LearnerCache, warm_up
from service.domain.views import ViewCache
from service.errors import PROBLEM_JSON, install_error_handlers
from service.storage import db, keys

DESCRIPTION = (
    "Persisted TGNG sensorimotor maps: learn from sensor streams, locate, plan and act. "
    "Errors are RFC 9457 application/problem+json with a stable `code`."
)


def operation_id(route: APIRoute) -> str:
    """Stable operationIds: the route function's name."""
    return route.name


def _openapi(app: FastAPI) -> dict[str, Any]:
    """The spec, with the hand-parsed observation bodies' schemas added to the components."""
    if app.openapi_schema is None:
        spec = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        schemas = spec.setdefault("components", {}).setdefault("schemas", {})
        for model in (*observations.OPENAPI_MODELS, *navigation.OPENAPI_MODELS):
            schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
            schemas.update(schema.pop("$defs", {}))
            schemas[model.__name__] = schema
        _declare_security(spec)
        _declare_problems(spec)
        app.openapi_schema = spec
    return app.openapi_schema


SECURITY_SCHEME = "HTTPBearer"
_AUTH_RESPONSES = {
    "401": {"description": "No API key, or an unknown or revoked one (WWW-Authenticate: Bearer)"},
    "403": {"description": "The API key's scope does not include the one this call needs"},
    "429": {"description": "This key's request rate in this worker is exceeded (Retry-After)"},
}


def _declare_security(spec: dict[str, Any]) -> None:
    """The bearer scheme, and each operation's requirement: the scope
    :func:`service.domain.auth.required_scope` gives it (OpenAPI 3.1 lets a non-OAuth scheme
    list roles), or none for the public ones."""
    spec["components"]["securitySchemes"] = {
        SECURITY_SCHEME: {
            "type": "http",
            "scheme": "bearer",
            "description": "An API key made by `tgng keys create`, sent as "
            "`Authorization: Bearer <token>`. Scopes nest: admin includes write, write "
            "includes read. While no key exists, loopback requests need none.",
        }
    }
    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            needed = required_scope(method.upper(), path)
            if needed is None:
                operation["security"] = []
                continue
            operation["security"] = [{SECURITY_SCHEME: [needed]}]
            responses = operation.setdefault("responses", {})
            for code, response in _AUTH_RESPONSES.items():
                responses.setdefault(code, response)


PROBLEM_SCHEMA: dict[str, Any] = {
    "title": "Problem",
    "description": "RFC 9457 problem details; clients switch on the stable `code`. Some "
    "problems carry more members (service.errors.PROBLEMS), such as `errors` (422 "
    "invalid_request), `line` (an observation) or `retry_after`.",
    "type": "object",
    "required": ["type", "title", "status", "detail", "code"],
    "properties": {
        "type": {"type": "string"},
        "title": {"type": "string"},
        "status": {"type": "integer"},
        "detail": {"type": "string"},
        "code": {"type": "string"},
    },
}
_PROBLEM_CONTENT = {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}


def _declare_problems(spec: dict[str, Any]) -> None:
    """Every error answer as it is sent, application/problem+json (FastAPI's default declares
    its 422 as application/json), the 404 of every route on one map and the 400 of every
    route that takes a body."""
    spec["components"]["schemas"]["Problem"] = PROBLEM_SCHEMA
    for path, operations in spec["paths"].items():
        for operation in operations.values():
            responses = operation.setdefault("responses", {})
            if "{map_id}" in path:
                responses.setdefault("404", {"description": "No map has this id (map_not_found)"})
            if "requestBody" in operation:
                responses.setdefault("400", {"description": "The body is not strict JSON "
                                             "(malformed_json)"})
            for code, response in list(responses.items()):
                if code.isdigit() and int(code) >= 400:
                    responses[code] = {**response, "content": _PROBLEM_CONTENT}


def create_app(settings: Settings | None = None) -> FastAPI:
    """The map service; the database is opened and migrated when the app starts."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = db.make_engine(settings)
        db.prepare_schema(engine, settings)
        factory = db.make_sessionmaker(engine)
        reader = db.make_reader(engine, settings)
        app.state.engine = engine
        app.state.reader = reader
        app.state.sessionmaker = factory
        app.state.views = ViewCache(reader, factory, settings.plan_cache_size)
        app.state.learners = LearnerCache()
        app.state.auth = Authenticator(
            lambda token: keys.verify(reader, token),
            lambda: keys.any_key(reader),
            settings.auth_cache_ttl_s,
        )
        app.state.rate_limiter = RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst)
        warm_up()
        # Long-lived startup objects leave the collector's generations: an ingest allocates
        # ~10^5 small objects, and full collections over the whole heap made its time erratic.
        gc.freeze()
        try:
            yield
        finally:
            app.state.views.versions.close()
            reader.dispose()
            engine.dispose()

    app = FastAPI(
        title="TGNG map service",
        version=service.__version__,
        description=DESCRIPTION,
        generate_unique_id_function=operation_id,
        lifespan=lifespan,
        docs_url=None,  # FastAPI's pages load their scripts from a CDN: install_docs serves them
        redoc_url=None,
    )
    app.state.settings = settings
    install_error_handlers(app)
    app.add_middleware(
        BodySizeLimit,
        max_bytes=settings.max_body_bytes,
        timeout_s=settings.body_timeout_s,
        max_inflated_bytes=settings.max_inflated_body_bytes,
        inflated_paths=frozenset({"/v1/maps/import"}),  # a snapshot: the one large body
    )
    # Outermost last: CORS (so that preflights need no key), load shedding, then API keys.
    app.add_middleware(Authenticate, insecure=settings.insecure)
    if settings.max_in_flight > 0:
        app.add_middleware(LoadShed, limit=settings.max_in_flight)
    origins = [o.strip() for o in settings.cors_origins.split(",") if o.strip()]
    if origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type"],
            expose_headers=["Location", "Retry-After", "WWW-Authenticate"],
            max_age=600,
        )
    # The read path first: FastAPI matches an included router's routes one by one, so the
    # routes an agent calls at every step are tried before all others.
    for module in (navigation, health, maps, snapshots, observations, render, web):
        app.include_router(module.router)
    install_docs(app)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app
