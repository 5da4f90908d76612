"""Map snapshots in and out: networkx node-link JSON (exact, re-importable), GraphML, GeoJSON."""

import io
import re
from typing import Any

import networkx as nx
import numpy as np

from service.exceptions import DegreeTooLarge, InvalidSnapshot, NotTwoDimensional, TooManyNodes
from service.storage.models import NAME_MAX_LENGTH, NAME_PATTERN
from tgng.exceptions import InvalidState
from tgng.graph import SensorimotorGraph
from tgng.state import MAX_VALUE, TGNGState

FORMAT = "tgng-map"
FORMAT_VERSION = 2  # 1: learner state without stable edge ids (still imported)
EDGES_KEY = "edges"  # node-link key of the edge list: nx.node_link_graph(data, edges="edges")
# Fields of TGNGState.to_json() that the snapshot keeps outside graph.learner: the prototypes
# in the node-link nodes, the parameters and dimensions beside the map's name.
_OUTSIDE_LEARNER = ("nodes", "params", "sensor_dim", "motor_dim")


def to_node_link(name: str, state: TGNGState) -> dict[str, Any]:
    """networkx node-link data of the traversable graph, with parameters and learner state in
    ``graph``; the edge list is under the key ``"edges"``."""
    graph = SensorimotorGraph.from_state(state).to_networkx()
    data = nx.node_link_data(graph, edges=EDGES_KEY)
    learner = state.to_json()
    outside = {key: learner.pop(key) for key in _OUTSIDE_LEARNER}
    data["graph"] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": name,
        "sensor_dim": outside["sensor_dim"],
        "motor_dim": outside["motor_dim"],
        "params": outside["params"],
        "learner": learner,
    }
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
    whole: the node-link part must be exactly what the learner state gives, and no node may
    have more than ``max_degree`` neighbours."""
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
    if any(not isinstance(n, dict) or n.get("id") != i for i, n in enumerate(nodes)):
        raise InvalidSnapshot("nodes must be objects with ids 0, 1, ... in order")
    outside = {"nodes": [n.get("prototype") for n in nodes], "params": g.get("params"),
               "sensor_dim": d, "motor_dim": m}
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
    if data.get(EDGES_KEY) != to_node_link(name, state)[EDGES_KEY]:
        raise InvalidSnapshot(f"'{EDGES_KEY}' disagree with the learner state in graph.learner")
    return name, state


def to_graphml(name: str, state: TGNGState) -> bytes:
    """GraphML of the traversable graph (scalar attributes only: p0.. x y, experience, m0..)."""
    sg = SensorimotorGraph.from_state(state)
    g: nx.DiGraph[int] = nx.DiGraph(name=name)
    for i, w in enumerate(sg.nodes):
        attrs = {f"p{k}": float(v) for k, v in enumerate(w)}
        if len(w) >= 2:
            attrs |= {"x": float(w[0]), "y": float(w[1])}
        g.add_node(i, **attrs)
    for s, t, mv, ex in zip(sg.sources, sg.indices, sg.motor, sg.experience, strict=True):
        g.add_edge(
            int(s), int(t), experience=float(ex), **{f"m{k}": float(v) for k, v in enumerate(mv)}
        )
    buf = io.BytesIO()
    nx.write_graphml(g, buf)
    return buf.getvalue()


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
