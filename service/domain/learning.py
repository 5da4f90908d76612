"""Learning a stream into a map in one transaction: lock, check, partial_fit, write, commit."""

import threading

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.domain.ingest import ParsedStream
from service.domain.schemas import IngestResult
from service.domain.views import ViewCache
from service.exceptions import InvalidObservation, StepsMismatch
from service.storage import store
from service.storage.db import write_session
from service.storage.export import check_degree
from tgng.exceptions import InvalidInput, InvalidState
from tgng.learner import TGNG


class LearnerCache:
    """The last learner this process committed for each map, reusable while the database still
    holds that version (so an ingest need not reload the map's rows)."""

    def __init__(self) -> None:
        self._items: dict[int, tuple[int, TGNG]] = {}
        self._lock = threading.Lock()

    def take(self, map_id: int, version: int) -> TGNG | None:
        """Remove and return the learner of ``version``, if held; a stale one is dropped."""
        with self._lock:
            item = self._items.pop(map_id, None)
        if item is None or item[0] != version:
            return None
        return item[1]

    def put(self, map_id: int, version: int, model: TGNG) -> None:
        """Hold the learner of a committed version."""
        with self._lock:
            held = self._items.get(map_id)
            if held is None or held[0] < version:
                self._items[map_id] = (version, model)

    def drop(self, map_id: int) -> None:
        """Forget a map."""
        with self._lock:
            self._items.pop(map_id, None)


def warm_up() -> None:
    """Load the learner's compiled kernels now, so the first ingest does not pay for it."""
    TGNG().partial_fit(np.zeros((2, 2)), np.zeros((2, 2)))


def learn(
    factory: sessionmaker[Session],
    learners: LearnerCache,
    views: ViewCache,
    map_id: int,
    stream: ParsedStream,
    expected_steps: int | None,
    max_degree: int,
) -> IngestResult:
    """Learn the whole stream and commit it as one new version, or change nothing.

    The new state is validated (:meth:`tgng.state.TGNGState.validate`) and its largest node
    degree checked against ``max_degree`` (the import limit, so that every stored map can be
    imported again) before anything is written, and only the rows the learner reports changed
    are written.
    """
    with write_session(factory) as session:
        row = store.lock_map(session, map_id)
        if expected_steps is not None and expected_steps != row.n_steps:
            raise StepsMismatch(expected_steps, row.n_steps, row.version)
        if len(stream) == 0:
            return IngestResult(
                map_id=map_id,
                version=row.version,
                accepted=0,
                nodes=row.n_nodes,
                edges=row.n_edges,
                steps=row.n_steps,
            )
        if stream.motor_missing[0] and not stream.resets[0] and row.n_nodes:
            raise InvalidObservation(
                "motor is required unless reset is true (the map has a previous reading)",
                stream.lines[0],
                0,
            )
        model = learners.take(map_id, row.version)
        if model is None:
            model = TGNG.from_state(store.load_state(session, row))
        try:
            model.partial_fit(stream.sensors, stream.motors, resets=stream.resets,
                              failed=stream.failed)
            state = model.get_state().validate()
        except (InvalidInput, InvalidState) as exc:
            raise InvalidObservation(str(exc)) from exc
        check_degree(state, max_degree)
        store.write_changes(session, row, state, model.take_changes())
        session.commit()
        result = IngestResult(
            map_id=map_id,
            version=row.version,
            accepted=len(stream),
            nodes=row.n_nodes,
            edges=row.n_edges,
            steps=row.n_steps,
        )
    learners.put(map_id, result.version, model)
    views.publish(map_id, result.version, state)
    return result
