"""Request dependencies as ``Annotated`` aliases: settings, a session, the map, its view.

Every object a route takes from the app comes from one of these, so a test can replace it with
``app.dependency_overrides``. The read path's routes (navigation, health) take theirs through
:func:`resolve`, which honours the overrides without FastAPI's dependency injection.
"""

import inspect
from collections.abc import Callable, Iterator
from typing import Annotated, Any

from fastapi import Depends, Path, Request
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.domain.learning import LearnerCache
from service.domain.views import ViewCache
from service.storage import store
from service.storage.models import Map

# Dependencies that do no I/O are async, so FastAPI calls them without a thread hop.


async def get_app_settings(request: Request) -> Settings:
    """The settings the app was built with."""
    settings: Settings = request.app.state.settings
    return settings


async def get_sessionmaker(request: Request) -> sessionmaker[Session]:
    """The factory of the app's database sessions."""
    factory: sessionmaker[Session] = request.app.state.sessionmaker
    return factory


async def get_reader(request: Request) -> Engine:
    """The engine for one-statement reads (version checks, pings)."""
    reader: Engine = request.app.state.reader
    return reader


SessionmakerDep = Annotated[sessionmaker[Session], Depends(get_sessionmaker)]


def get_session(factory: SessionmakerDep) -> Iterator[Session]:
    """A session for this request, closed (rolled back if uncommitted) afterwards."""
    with factory() as session:
        yield session


async def get_views(request: Request) -> ViewCache:
    """The process's cache of map views."""
    views: ViewCache = request.app.state.views
    return views


async def get_learners(request: Request) -> LearnerCache:
    """The process's cache of learners."""
    learners: LearnerCache = request.app.state.learners
    return learners


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
ViewsDep = Annotated[ViewCache, Depends(get_views)]
LearnersDep = Annotated[LearnerCache, Depends(get_learners)]
MapId = Annotated[int, Path(ge=1, le=2**31 - 1, description="The map's id.")]


def get_map_row(session: SessionDep, map_id: MapId) -> Map:
    """The map named in the path, or 404."""
    return store.get_map(session, map_id)


MapDep = Annotated[Map, Depends(get_map_row)]


# For the routes an agent calls at every step, where resolving a ``Depends`` cost more than a
# cached answer (~65 us): without an override this is one dict lookup and a call. An override is
# called with the request if it takes a parameter, else with none (its own parameters are not
# injected).
async def resolve(request: Request, dependency: Callable[[Request], Any]) -> Any:
    """``dependency``'s value, or its override's, without FastAPI's dependency injection."""
    override = request.app.dependency_overrides.get(dependency)
    if override is None:
        value = dependency(request)
    else:
        value = override(request) if inspect.signature(override).parameters else override()
    return await value if inspect.isawaitable(value) else value
