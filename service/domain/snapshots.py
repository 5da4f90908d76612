"""Reading the JSON snapshot of an import: the body, parsed and checked into a learner state."""

from service.domain.ingest import load_json, loads_strict
from service.exceptions import ServiceError
from service.storage import export
from tgng.state import TGNGState


def parse_snapshot(body: bytes, *, max_nodes: int, max_degree: int) -> tuple[str, TGNGState]:
    """(name, validated learner state) of a JSON snapshot body: :func:`export.from_node_link`
    of the parsed body, or its refusal (or :class:`MalformedJson`).

    A compact snapshot ends with its node-link edge list, three fifths of a large map's
    snapshot that says nothing the learner state does not (it is there for networkx, which
    reads the graph from it). Such a body is read in two parts: the body before
    :data:`export.EDGES_MEMBER`, closed, is parsed as an object of its own, and gives the
    state; the rest is then the edge list. If its bytes are the list the export writes for
    that state (:func:`export.iter_edge_list`), as in the service's own export, it is not
    decoded at all; if not, it is decoded on its own and compared. Either way a snapshot so
    accepted is the whole body's: an object closed where its last member begins is the
    whole object without that member, equal bytes are an equal list, and a rest that is one
    JSON value is that member's value. Any other body (spaces between the members, a member
    after the edge list, anything refused) is parsed whole and checked, so a refusal is the
    same as it always was (refusing one so costs the parse of its head twice).
    """
    read = _read_in_two_parts(body, max_nodes=max_nodes, max_degree=max_degree)
    if read is not None:
        return read
    data = load_json(body, "the snapshot")
    return export.from_node_link(data, max_nodes=max_nodes, max_degree=max_degree)


def _read_in_two_parts(
    body: bytes, *, max_nodes: int, max_degree: int
) -> tuple[str, TGNGState] | None:
    """:func:`parse_snapshot`'s result for a body that is an object followed by
    :data:`export.EDGES_MEMBER`, one JSON value and the closing brace; None for another."""
    cut = body.rfind(export.EDGES_MEMBER)
    if cut < 0 or not body.endswith(b"}"):
        return None
    try:
        head = loads_strict(body[:cut] + b"}")
        name, state = export.learner_state(head, max_nodes=max_nodes, max_degree=max_degree)
    except (ValueError, ServiceError):  # the whole body is parsed, and gives the answer
        return None
    del head
    start = cut + len(export.EDGES_MEMBER)
    if _is_edge_list_of(body, start, len(body) - 1, state):
        return name, state
    try:
        edges = loads_strict(memoryview(body)[start:-1])
        export.check_edge_list(edges, state)
    except (ValueError, ServiceError):  # not one value, or refused: the whole body decides
        # (a refusal too: alone the list is one level less deep than in the body, so a list
        # at orjson's depth limit parses alone and is malformed JSON in the body)
        return None
    return name, state


def _is_edge_list_of(body: bytes, start: int, end: int, state: TGNGState) -> bool:
    """Whether ``body[start:end]`` is, byte for byte, the edge list the export writes for
    ``state`` (compared piece by piece in place: no copy, no slice)."""
    at = start
    for piece in export.iter_edge_list(state):
        if not body.startswith(piece, at):
            return False
        at += len(piece)
    return at == end
