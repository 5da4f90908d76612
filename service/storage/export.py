"""Map snapshots in and out: networkx node-link JSON (exact, re-importable), GraphML, GeoJSON.

The JSON and GraphML exports are also written piece by piece (:func:`iter_node_link`,
:func:`iter_graphml`), from the state's arrays a batch of rows at a time, so that serving a
large map never builds its whole text, nor a Python object per node and edge, at once.
"""

import re
from array import array
from collections.abc import Iterator
from itertools import repeat
from operator import itemgetter
from typing import Any
from xml.sax.saxutils import escape

import networkx as nx
import numpy as np
import orjson

from service.exceptions import DegreeTooLarge, InvalidSnapshot, NotTwoDimensional, TooManyNodes
from service.storage.models import NAME_MAX_LENGTH, NAME_PATTERN
from service.storage.store import interleave
from tgng.exceptions import InvalidState
from tgng.graph import SensorimotorGraph, directed_edges
from tgng.state import MAX_VALUE, TGNGState, concatenated

FORMAT = "tgng-map"
FORMAT_VERSION = 2  # 1: learner state without stable edge ids (still imported)
EDGES_KEY = "edges"  # node-link key of the edge list: nx.node_link_graph(data, edges="edges")
# Fields of TGNGState.to_json() that the snapshot keeps outside graph.learner: the prototypes
# in the node-link nodes, the parameters and dimensions beside the map's name.
_OUTSIDE_LEARNER = ("nodes", "params", "sensor_dim", "motor_dim")


def _graph_header(name: str, outside: dict[str, Any]) -> dict[str, Any]:
    """The node-link ``graph`` keys before ``learner``, in the order both writers emit them."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": name,
        "sensor_dim": outside["sensor_dim"],
        "motor_dim": outside["motor_dim"],
        "params": outside["params"],
    }


def to_node_link(name: str, state: TGNGState) -> dict[str, Any]:
    """networkx node-link data of the traversable graph, with parameters and learner state in
    ``graph``; the edge list is under the key ``"edges"``."""
    graph = SensorimotorGraph.from_state(state).to_networkx()
    data = nx.node_link_data(graph, edges=EDGES_KEY)
    learner = state.to_json()
    outside = {key: learner.pop(key) for key in _OUTSIDE_LEARNER}
    data["graph"] = {**_graph_header(name, outside), "learner": learner}
    return data


_NAME = re.compile(NAME_PATTERN)


def check_degree(state: TGNGState, limit: int) -> None:
    """Raise :class:`DegreeTooLarge` if a node of ``state`` has more than ``limit`` neighbours
    (the learner restored from it would keep a dense row of that width for every node)."""
    if len(state.edges):
        degree = np.bincount(state.edges.ravel(), minlength=state.n_nodes)
        node = int(degree.argmax())
        if degree[node] > limit:
            raise DegreeTooLarge(node, int(degree[node]), limit)


def from_node_link(data: Any, *, max_nodes: int, max_degree: int) -> tuple[str, TGNGState]:
    """(name, validated learner state) from a JSON snapshot (format version 1 or 2), checked
    whole: :func:`learner_state`, and the node-link edge list must be exactly what that state
    gives."""
    name, state = learner_state(data, max_nodes=max_nodes, max_degree=max_degree)
    check_edge_list(data.get(EDGES_KEY), state)
    return name, state


def check_edge_list(given: Any, state: TGNGState) -> None:
    """Raise :class:`InvalidSnapshot` unless ``given`` (a snapshot's parsed node-link edge
    list) equals the one :func:`to_node_link` makes of ``state``."""
    if not _edges_agree(given, state):
        raise InvalidSnapshot(f"'{EDGES_KEY}' disagree with the learner state in graph.learner")


def learner_state(data: Any, *, max_nodes: int, max_degree: int) -> tuple[str, TGNGState]:
    """(name, validated learner state) from a JSON snapshot's ``graph`` and ``nodes`` (its
    edge list is not read): the nodes must be the learner's, in order, and no node may have
    more than ``max_degree`` neighbours."""
    if not isinstance(data, dict) or not isinstance(data.get("graph"), dict):
        raise InvalidSnapshot("a snapshot is node-link JSON with a 'graph' object")
    g = data["graph"]
    if g.get("format") != FORMAT or g.get("format_version") not in (1, FORMAT_VERSION):
        raise InvalidSnapshot(f"graph.format must be {FORMAT!r} version 1 or {FORMAT_VERSION}")
    name, d, m = g.get("name"), g.get("sensor_dim"), g.get("motor_dim")
    if not isinstance(name, str) or not 1 <= len(name) <= NAME_MAX_LENGTH:
        raise InvalidSnapshot(
            f"graph.name must be a string of 1 to {NAME_MAX_LENGTH} characters"
        )
    if not _NAME.fullmatch(name):
        raise InvalidSnapshot("graph.name must not hold control characters")
    if type(d) is not int or type(m) is not int or not (1 <= d <= 4096 and 1 <= m <= 64):
        raise InvalidSnapshot("graph.sensor_dim and graph.motor_dim must be positive integers")
    learner = g.get("learner")
    if not isinstance(learner, dict):
        raise InvalidSnapshot("graph.learner must be an object")
    nodes = data.get("nodes")
    if not isinstance(nodes, list):
        raise InvalidSnapshot("nodes must be a list")
    if len(nodes) > max_nodes:
        raise TooManyNodes(max_nodes)
    # By C-level passes (no Python code per node): every node a dict (or a subclass, as
    # isinstance allows), its "id" equal to its position by ==.
    if not all(map(isinstance, nodes, repeat(dict))) or list(
        map(dict.get, nodes, repeat("id"))
    ) != list(range(len(nodes))):
        raise InvalidSnapshot("nodes must be objects with ids 0, 1, ... in order")
    prototypes = list(map(dict.get, nodes, repeat("prototype")))
    outside = {"nodes": prototypes, "params": g.get("params"), "sensor_dim": d, "motor_dim": m}
    try:
        state = TGNGState.from_json(learner | outside)
    except InvalidState as exc:
        raise InvalidSnapshot(f"graph.learner: {exc}") from None
    # A reading, bounded as readings are (TGNGState.validate checks only that it is finite):
    # beyond, the input change behind theta="auto" overflows and every later ingest fails.
    prev = state.previous_input
    if prev is not None and np.abs(prev).max() > MAX_VALUE:
        raise InvalidSnapshot(
            f"graph.learner: previous_input holds a value beyond {MAX_VALUE:g} in magnitude"
        )
    check_degree(state, max_degree)
    return name, state


_EDGE_ITEM_KEYS = ("source", "target", "motor", "experience")


def _out_edges(state: TGNGState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Source, target, experience and motor of each traversable directed edge of ``state``, in
    the order :meth:`SensorimotorGraph.from_state` lists them (by source, then target): the
    columns of :func:`to_node_link`'s edge list, without the rest of the graph (its CSR index,
    its confidence factors)."""
    min_share = float(state.learner_params()["min_share"])
    src, dst, exp, motor, _ = directed_edges(state.n_nodes, state.edges, state.experience,
                                             state.motors, min_share)
    return src, dst, exp, motor


#: Largest magnitude below which every integer converts to a float64 exactly.
_EXACT_INTEGERS = 2.0**53


def _column_equal(given: list[Any], expected: np.ndarray) -> bool:
    """Whether ``given == expected.tolist()`` (``expected`` 1-D, finite, of one length with
    ``given``), without a Python object per expected value in the usual case. The values are
    read by the stdlib's ``array`` (C-level, strict: integers and bools only for int64, also
    floats for float64; anything else is a TypeError, where numpy would parse a string or
    truncate a float), then compared in numpy, which is ``==``'s answer exactly as long as
    every integer converted to a float exactly. Anything else (a float or a string where an
    integer belongs, a magnitude from 2**53 up) is compared as Python lists."""
    code = "q" if expected.dtype.kind == "i" else "d"
    try:
        values = np.frombuffer(array(code, given), dtype=expected.dtype)
    except (TypeError, OverflowError):
        return bool(given == expected.tolist())
    if code == "d" and len(values) and not np.abs(values).max() < _EXACT_INTEGERS:
        return bool(given == expected.tolist())
    return bool(np.array_equal(values, expected))


def _edges_agree(given: Any, state: TGNGState) -> bool:
    """Whether a snapshot's edge list equals (by ``==``) the one :func:`to_node_link` makes of
    ``state``, compared column by column rather than by building the networkx graph or a tuple
    per edge (a large map's edge list is millions of values)."""
    source, target, experience, motors = _out_edges(state)
    if not isinstance(given, list) or len(given) != len(source):
        return False
    # Only objects have these keys; with all four, a length of 4 means no other key.
    if not set(map(type, given)) <= {dict} or not set(map(len, given)) <= {len(_EDGE_ITEM_KEYS)}:
        return False
    try:
        columns = [list(map(itemgetter(key), given)) for key in _EDGE_ITEM_KEYS]
    except KeyError:
        return False
    given_source, given_target, motor, given_experience = columns
    # A motor equals its expected list only if it is a list of as many values, each equal.
    if not set(map(type, motor)) <= {list} or not set(map(len, motor)) <= {motors.shape[1]}:
        return False
    return (
        _column_equal(given_source, source)
        and _column_equal(given_target, target)
        and _column_equal(given_experience, experience)
        and _column_equal(concatenated(motor), motors.ravel())
    )


#: Rows (nodes or edges) serialised per piece of a streamed export.
BATCH_ROWS = 2048
_NUMPY = orjson.OPT_SERIALIZE_NUMPY
#: How :func:`iter_node_link` writes the last member of the snapshot, before its edge list.
EDGES_MEMBER = b',"edges":'
# An edge of the node-link list, around its four values (the key order of networkx's data).
_EDGE_PARTS = (b'{"motor":[', b'],"experience":', b',"source":', b',"target":', b"}")


def dumps(value: Any) -> bytes:
    """Compact JSON as orjson writes it (floats exact, in their shortest round-trip form; numpy
    arrays as lists) of a value with no NaN or infinity (orjson would write null)."""
    return orjson.dumps(value, option=_NUMPY)


def _finite(array: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """``array``, C-contiguous; a ValueError if it holds NaN or an infinity (which orjson would
    write as null, as json.dumps(allow_nan=False) refuses to)."""
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise ValueError("a snapshot holds only finite numbers")
    return np.ascontiguousarray(array)


def _texts(array: np.ndarray[Any, Any]) -> list[bytes]:
    """The JSON text of each item of a 1-D array, or of each row of a 2-D one without its
    brackets, as :func:`dumps` writes them: numbers hold no bracket or comma, so splitting the
    array's text at its separators cuts it exactly between items."""
    if not len(array):
        return []
    text = dumps(_finite(array))
    return text[2:-2].split(b"],[") if array.ndim == 2 else text[1:-1].split(b",")


def _objects(parts: tuple[bytes, ...], columns: list[list[bytes]]) -> bytes:
    """JSON objects, one per row of ``columns`` (texts of values), each ``parts[0]``, the row's
    first value, ``parts[1]``, ... ``parts[-1]``, joined by commas."""
    n, width = len(columns[0]), 2 * len(parts) - 1  # a row: its parts and values, alternating
    pieces: list[bytes] = [b""] * width * n
    for k, part in enumerate(parts):
        pieces[2 * k :: width] = [part + b"," if k == len(parts) - 1 else part] * n
        if k < len(columns):
            pieces[2 * k + 1 :: width] = columns[k]
    return b"".join(pieces)[:-1]


def _array_pieces(rows: Iterator[bytes]) -> Iterator[bytes]:
    """A JSON array written from pieces of its items (each a comma-separated run)."""
    yield b"["
    first = True
    for piece in rows:
        if piece:
            yield piece if first else b"," + piece
            first = False
    yield b"]"


def _array_batches(array: np.ndarray[Any, Any]) -> Iterator[bytes]:
    """The items of an array as JSON, a batch of rows at a time."""
    for lo in range(0, len(array), BATCH_ROWS):
        yield dumps(_finite(array[lo : lo + BATCH_ROWS]))[1:-1]


def iter_edge_list(state: TGNGState) -> Iterator[bytes]:
    """The node-link edge list of ``state`` (:func:`to_node_link`'s ``"edges"``) as JSON, in
    pieces of at most :data:`BATCH_ROWS` edges: what an export writes after
    :data:`EDGES_MEMBER`, and what an import compares its own export's edge list with."""
    source, target, experience, motor = _out_edges(state)

    def batches() -> Iterator[bytes]:
        for lo in range(0, len(source), BATCH_ROWS):
            hi = lo + BATCH_ROWS
            columns = [motor[lo:hi], experience[lo:hi], source[lo:hi], target[lo:hi]]
            yield _objects(_EDGE_PARTS, [_texts(c) for c in columns])

    return _array_pieces(batches())


def iter_node_link(name: str, state: TGNGState) -> Iterator[bytes]:
    """:func:`to_node_link` as compact JSON (floats exact, no NaN), byte for byte what
    ``orjson.dumps(to_node_link(name, state))`` gives, in pieces of at most
    :data:`BATCH_ROWS` rows; the edge list, last, is :func:`iter_edge_list`."""
    scalars = state.scalars()
    outside = {key: scalars.pop(key) for key in _OUTSIDE_LEARNER if key in scalars}
    graph = _graph_header(name, outside)
    head = dumps({"directed": True, "multigraph": False, "graph": graph})
    yield head[:-2] + b',"learner":' + dumps(scalars)[:-1]
    for field in (*state.NODE_FIELDS, *state.EDGE_FIELDS):
        if field not in _OUTSIDE_LEARNER:
            yield b"," + dumps(field) + b":"
            yield from _array_pieces(_array_batches(getattr(state, field)))
    yield b'}},"nodes":'

    def nodes() -> Iterator[bytes]:
        for lo in range(0, state.n_nodes, BATCH_ROWS):
            rows = state.nodes[lo : lo + BATCH_ROWS]
            ids = np.arange(lo, lo + len(rows))
            yield _objects((b'{"prototype":[', b'],"id":', b"}"), [_texts(rows), _texts(ids)])

    yield from _array_pieces(nodes())
    yield EDGES_MEMBER
    yield from iter_edge_list(state)
    yield b"}"


_GRAPHML_HEAD = (
    "<?xml version='1.0' encoding='utf-8'?>\n"
    '<graphml xmlns="http://graphml.graphdrawing.org/xmlns" '
    'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
    'xsi:schemaLocation="http://graphml.graphdrawing.org/xmlns '
    'http://graphml.graphdrawing.org/xmlns/1.0/graphml.xsd">\n'
)


def _row_template(head: str, keys: list[str], tail: str) -> str:
    """A ``%``-format of one GraphML node or edge: ``head``, a ``<data>`` line per key (its
    value a string: see :func:`_reprs`), ``tail``."""
    return head + "".join(f'      <data key="{k}">%s</data>\n' for k in keys) + tail


def _reprs(values: np.ndarray[Any, Any]) -> list[str]:
    """``repr`` of each float of a 1-D array (as networkx writes a float), each distinct value
    (bit for bit: -0.0 is not 0.0) formatted once: the experience of an edge takes a few dozen
    values, and formatting a float is most of the time of a GraphML export."""
    bits, inverse = np.unique(np.ascontiguousarray(values).view(np.int64), return_inverse=True)
    texts = np.array(list(map(repr, bits.view(np.float64).tolist())), dtype=object)
    return list(texts[inverse].tolist())


def _filled(template: str, columns: list[list[Any]]) -> str:
    """``template`` once per row of ``columns`` (one list of values per field), by one ``%``
    of the whole batch: no Python code runs per row or per value."""
    return (template * len(columns[0])) % tuple(interleave(columns))


def iter_graphml(name: str, state: TGNGState) -> Iterator[bytes]:
    """GraphML of the traversable graph (scalar attributes only: p0.. x y, experience, m0..),
    byte for byte what ``networkx.write_graphml`` writes for it, in pieces of at most
    :data:`BATCH_ROWS` nodes or edges."""
    sg = SensorimotorGraph.from_state(state)
    n, d = sg.nodes.shape
    m = sg.motor.shape[1]
    # networkx numbers the keys in the order it meets them (the graph's name, then the first
    # node's attributes, then the first edge's) and lists them last one first.
    keys = [("graph", "name", "string")]
    if n:
        keys += [("node", f"p{k}", "double") for k in range(d)]
        keys += [("node", a, "double") for a in ("x", "y")] if d >= 2 else []
    if len(sg.sources):
        keys += [("edge", a, "double") for a in ("experience", *(f"m{k}" for k in range(m)))]
    ids = {(scope, attr): f"d{i}" for i, (scope, attr, _) in enumerate(keys)}
    lines = [
        f'  <key id="d{i}" for="{scope}" attr.name="{attr}" attr.type="{kind}" />\n'
        for i, (scope, attr, kind) in reversed(list(enumerate(keys)))
    ]
    yield (_GRAPHML_HEAD + "".join(lines) + '  <graph edgedefault="directed">\n').encode()
    node_keys = [ids["node", f"p{k}"] for k in range(d)] if n else []
    if n and d >= 2:
        node_keys += [ids["node", "x"], ids["node", "y"]]
    node = _row_template('    <node id="%d">\n', node_keys, "    </node>\n")
    for lo in range(0, n, BATCH_ROWS):
        w = sg.nodes[lo : lo + BATCH_ROWS]
        p = [_reprs(w[:, k]) for k in range(d)]
        yield _filled(node, [list(range(lo, lo + len(w))), *p, *(p[:2] if d >= 2 else [])]).encode()
    if len(sg.sources):
        edge_keys = [ids["edge", "experience"], *(ids["edge", f"m{k}"] for k in range(m))]
        edge = _row_template('    <edge source="%d" target="%d">\n', edge_keys, "    </edge>\n")
    for lo in range(0, len(sg.sources), BATCH_ROWS):
        hi = lo + BATCH_ROWS
        motor = sg.motor[lo:hi]
        columns = [
            sg.sources[lo:hi].tolist(),
            sg.indices[lo:hi].tolist(),
            _reprs(sg.experience[lo:hi]),
            *(_reprs(motor[:, k]) for k in range(m)),
        ]
        yield _filled(edge, columns).encode()
    tail = f'    <data key="d0">{escape(name)}</data>\n  </graph>\n</graphml>\n'
    yield tail.encode("utf-8", "xmlcharrefreplace")


def to_graphml(name: str, state: TGNGState) -> bytes:
    """:func:`iter_graphml` joined."""
    return b"".join(iter_graphml(name, state))


def to_geojson(name: str, state: TGNGState) -> dict[str, Any]:
    """GeoJSON of a map with 2-D prototypes: nodes as points, traversable edges as lines."""
    sg = SensorimotorGraph.from_state(state)
    if sg.nodes.shape[1] != 2:
        raise NotTwoDimensional(int(sg.nodes.shape[1]))
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "id": f"node/{i}",
            "geometry": {"type": "Point", "coordinates": w.tolist()},
            "properties": {"kind": "node", "node": i},
        }
        for i, w in enumerate(sg.nodes)
    ]
    for s, t, mv, ex in zip(sg.sources, sg.indices, sg.motor, sg.experience, strict=True):
        features.append(
            {
                "type": "Feature",
                "id": f"edge/{s}/{t}",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [sg.nodes[s].tolist(), sg.nodes[t].tolist()],
                },
                "properties": {
                    "kind": "edge",
                    "source": int(s),
                    "target": int(t),
                    "experience": float(ex),
                    "motor": mv.tolist(),
                },
            }
        )
    return {"type": "FeatureCollection", "name": name, "features": features}
