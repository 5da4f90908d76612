"""Liveness and status."""

import platform
from importlib import metadata

from fastapi import APIRouter, Request
from sqlalchemy import Engine

import service
from service.api.deps import SessionDep, get_reader, get_views, resolve
from service.domain.schemas import HealthPublic, StatusPublic
from service.exceptions import DatabaseUnavailable
from service.storage import db, store

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthPublic)
async def health(request: Request) -> HealthPublic:
    """Answer 200 when the database answers, else 503."""
    # Not through Depends, as the navigation routes: this is the benchmark's baseline request.
    views, reader = await resolve(request, get_views), await resolve(request, get_reader)
    try:
        await views.io(store.ping, reader)
    except Exception as exc:  # any failure to reach the database (driver errors included)
        raise DatabaseUnavailable(
            f"the database is not reachable: {type(exc).__name__}"
        ) from exc
    return HealthPublic(status="ok", database="ok")


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


@router.get("/v1/status", response_model=StatusPublic)
def read_status(session: SessionDep) -> StatusPublic:
    """Service and API versions, how many maps, and what it runs on."""
    bind = session.get_bind()
    engine = bind if isinstance(bind, Engine) else bind.engine
    return StatusPublic(
        version=service.__version__,
        api_version="1",
        maps=store.count_maps(session),
        database=bind.dialect.name,
        schema_revision=db.current_revision(engine),
        build={
            "tgng": _version("tgng"),
            "python": platform.python_version(),
            "numpy": _version("numpy"),
            "scipy": _version("scipy"),
            "fastapi": _version("fastapi"),
            "sqlalchemy": _version("sqlalchemy"),
        },
    )
