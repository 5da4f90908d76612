"""The service's domain errors: plain exceptions (no HTTP), answered by service.errors.

Every one derives from :class:`ServiceError`, itself a :class:`tgng.exceptions.TGNGError`, so
one ``except TGNGError`` tells a domain error from a bug. The message is the problem's
``detail``; the attributes that :data:`service.errors.PROBLEMS` names are its extra members.
The domain and storage raise these; only :mod:`service.errors` knows their status codes.
"""

from tgng.exceptions import TGNGError


class ServiceError(TGNGError):
    """Base class of every error the service raises on purpose."""


def _at(line: int | None, detail: str) -> str:
    """``detail`` prefixed with the line it is about, if any."""
    return detail if line is None else f"line {line}: {detail}"


class MapNotFound(ServiceError):
    """No map has this id."""

    def __init__(self, map_id: int) -> None:
        super().__init__(f"no map with id {map_id}")
        self.map_id = map_id


class StepsMismatch(ServiceError):
    """``expected_steps`` differs from the map's step count."""

    def __init__(self, expected: int, current_steps: int, version: int) -> None:
        super().__init__(
            f"expected_steps is {expected} but the map has learned {current_steps} steps"
        )
        self.expected = expected
        self.current_steps = current_steps
        self.version = version


class InvalidRequest(ServiceError):
    """A request the schema alone cannot reject (a shape, a limit, two fields that disagree)."""


class InvalidObservation(ServiceError):
    """A bad observation, at ``line`` (an NDJSON line or a 1-based array position), ``index``."""

    def __init__(self, detail: str, line: int | None = None, index: int | None = None) -> None:
        super().__init__(_at(line, detail))
        self.line = line
        self.index = index


class MalformedJson(ServiceError):
    """A body (or an NDJSON line, then ``line`` and ``index``) that is not strict JSON."""

    def __init__(self, detail: str, line: int | None = None, index: int | None = None) -> None:
        super().__init__(_at(line, detail))
        self.line = line
        self.index = index


class TooManyObservations(ServiceError):
    """More observations in one request than ``limit`` (at least ``count``, if counted)."""

    def __init__(self, count: int | None, limit: int) -> None:
        got = (
            "the body holds more values than that many can"
            if count is None
            else f"got at least {count}"
        )
        super().__init__(f"at most {limit} observations per request ({got}); split the stream")
        self.count = count
        self.limit = limit


class UnsupportedMediaType(ServiceError):
    """A body of a media type the call does not take."""


class InvalidSnapshot(ServiceError):
    """An imported snapshot that is not a consistent map."""


class TooManyNodes(ServiceError):
    """An imported snapshot with more nodes than ``limit``."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"at most {limit} nodes per imported map")
        self.limit = limit


class TableTooLarge(ServiceError):
    """A /table of more than ``limit`` cells, or (``distinct`` given) distinct targets."""

    def __init__(
        self, sources: int, targets: int, limit: int, *, distinct: int | None = None
    ) -> None:
        if distinct is None:
            message = (
                f"{sources} sources x {targets} targets is {sources * targets} cells; at most "
                f"{limit} are accepted per request"
            )
        else:
            message = (
                f"the targets name {distinct} distinct nodes (each a goal field of its own); "
                f"at most {limit} are accepted per request"
            )
        super().__init__(message)
        self.cells = sources * targets
        self.limit = limit


class ReachableTooLarge(ServiceError):
    """A /reachable bound that takes in more than ``limit`` candidate nodes, each of which
    needs a goal field of its own."""

    def __init__(self, candidates: int, limit: int) -> None:
        super().__init__(
            f"the bound takes in {candidates} candidate nodes; at most {limit} are accepted "
            "per request (lower the bound)"
        )
        self.candidates = candidates
        self.limit = limit


class RenderTooLarge(ServiceError):
    """A /render.svg of a map of more than ``limit`` nodes."""

    def __init__(self, nodes: int, limit: int) -> None:
        super().__init__(
            f"the map has {nodes} nodes; at most {limit} are drawn per request "
            "(use the snapshot instead)"
        )
        self.nodes = nodes
        self.limit = limit


class DegreeTooLarge(ServiceError):
    """A map (imported, or as an ingest would leave it) with a node of more than ``limit``
    neighbours: the learner keeps a dense row of that width for every node."""

    def __init__(self, node: int, degree: int, limit: int) -> None:
        super().__init__(
            f"node {node} has {degree} neighbours; at most {limit} are accepted per node"
        )
        self.node = node
        self.degree = degree
        self.limit = limit


class MapEmpty(ServiceError):
    """Locate, plan or act on a map (at ``version``) without nodes."""

    def __init__(self, version: int) -> None:
        super().__init__("the map has no nodes yet; post observations first")
        self.version = version


class UnknownNode(ServiceError):
    """A node id that is not in the map."""

    def __init__(self, detail: str, node: int) -> None:
        super().__init__(detail)
        self.node = node


class DimensionMismatch(ServiceError):
    """A vector whose length is not the map's dimension."""


class InvalidConstraints(ServiceError):
    """Constraints the planner cannot take (a direction beyond the motor dimensions)."""


class InvalidParams(ServiceError):
    """TGNG parameters the learner rejects."""


class NotTwoDimensional(ServiceError):
    """GeoJSON of a map whose prototypes are not 2-D."""

    def __init__(self, dims: int) -> None:
        super().__init__(f"geojson needs 2-D prototypes; this map's are {dims}-D")
        self.dims = dims


class UnknownLayout(ServiceError):
    """A maze layout name that is neither shipped nor a valid generated one (or too large)."""


class DatabaseUnavailable(ServiceError):
    """The database does not answer."""


class DatabaseBusy(ServiceError):
    """The write lock was not granted in time (another writer holds it): retry after
    ``retry_after`` seconds."""

    def __init__(self, detail: str, retry_after: int = 1) -> None:
        super().__init__(detail)
        self.retry_after = retry_after


class BodyTooLarge(ServiceError):
    """A request whose Content-Length is above ``limit`` bytes."""

    def __init__(self, size: int, limit: int) -> None:
        super().__init__(f"the body has {size} bytes; at most {limit} are accepted")
        self.size = size
        self.limit = limit


class BodyInflatesTooLarge(ServiceError):
    """A Content-Encoding: gzip body that inflates past ``limit`` bytes (refused while
    inflating, so no more than the limit is ever held)."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"the body inflates past {limit} bytes, the most accepted once inflated")
        self.limit = limit


class InvalidContentEncoding(ServiceError):
    """A body that is not the content coding it declares (a corrupt or truncated gzip stream)."""


class UnsupportedContentEncoding(ServiceError):
    """A body in a content coding the service does not decode; ``accept_encoding`` lists the
    ones it does."""

    def __init__(self, detail: str, accept_encoding: str = "gzip") -> None:
        super().__init__(detail)
        self.accept_encoding = accept_encoding


class InvalidContentLength(ServiceError):
    """A Content-Length header that is not a non-negative integer."""

    def __init__(self) -> None:
        super().__init__("invalid Content-Length")


class Unauthorized(ServiceError):
    """No API key, or one that is unknown or revoked (``invalid``)."""

    def __init__(self, detail: str, invalid: bool = False) -> None:
        super().__init__(detail)
        self.www_authenticate = 'Bearer error="invalid_token"' if invalid else "Bearer"


class Forbidden(ServiceError):
    """A valid key whose ``scope`` does not include ``required_scope``."""

    def __init__(self, detail: str, scope: str, required_scope: str) -> None:
        super().__init__(detail)
        self.scope = scope
        self.required_scope = required_scope


class RateLimited(ServiceError):
    """A key past its request rate (in this worker): retry after ``retry_after`` seconds."""

    def __init__(self, detail: str, retry_after: int = 1) -> None:
        super().__init__(detail)
        self.retry_after = max(1, retry_after)


class Overloaded(ServiceError):
    """More requests in flight in this worker than it takes: retry after ``retry_after``."""

    def __init__(self, detail: str, retry_after: int = 1) -> None:
        super().__init__(detail)
        self.retry_after = retry_after
