"""Request dependencies as ``Annotated`` aliases: settings, a session, the map, its view."""

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session

from service.config import Settings
from service.domain.learning import LearnerCache
from service.domain.views import ViewCache
from service.storage import store
from service.storage.models import Map

# Dependencies that do no I/O are async, so FastAPI calls them without a thread hop.


async def get_app_settings(request: Request) -> Settings:
    """The settings the app was built with."""
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """A session for this request, closed (rolled back if uncommitted) afterwards."""
    with request.app.state.sessionmaker() as session:
        yield session


async def get_views(request: Request) -> ViewCache:
    """The process's cache of map views."""
    return request.app.state.views


async def get_learners(request: Request) -> LearnerCache:
    """The process's cache of learners."""
    return request.app.state.learners


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
ViewsDep = Annotated[ViewCache, Depends(get_views)]
LearnersDep = Annotated[LearnerCache, Depends(get_learners)]
MapId = Annotated[int, Path(ge=1, le=2**31 - 1, description="The map's id.")]


def get_map_row(session: SessionDep, map_id: MapId) -> Map:
    """The map named in the path, or 404."""
    return store.get_map(session, map_id)


MapDep = Annotated[Map, Depends(get_map_row)]
