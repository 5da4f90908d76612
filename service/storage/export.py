"""Map snapshots in and out: networkx node-link JSON (exact, re-importable), GraphML, GeoJSON."""

import io
import math
from typing import Any

import networkx as nx
import numpy as np

from service.exceptions import InvalidSnapshot, NotTwoDimensional, TooManyNodes
from tgng.graph import SensorimotorGraph

FORMAT = "tgng-map"
FORMAT_VERSION = 1
EDGES_KEY = "edges"  # node-link key of the edge list: nx.node_link_graph(data, edges="edges")


def _learner_part(state: dict[str, Any]) -> dict[str, Any]:
    """The learner state beyond nodes and parameters, as JSON values (floats exact by repr)."""
    prev = state["previous_input"]
    return {
        "version": int(state.get("version", 1)),
        "edges": np.asarray(state["edges"], dtype=np.int64).tolist(),
        "experience": np.asarray(state["experience"], dtype=np.float64).tolist(),
        "motors": np.asarray(state["motors"], dtype=np.float64).tolist(),
        "age": np.asarray(state["age"], dtype=np.float64).tolist(),
        "error": float(state["error"]),
        "previous_winner": int(state["previous_winner"]),
        "previous_input": None if prev is None else np.asarray(prev, dtype=np.float64).tolist(),
        "n_steps": int(state["n_steps"]),
        "input_change": float(state.get("input_change", 0.0)),
        "n_changes": float(state.get("n_changes", 0.0)),
    }


def to_node_link(
    name: str, sensor_dim: int, motor_dim: int, state: dict[str, Any]
) -> dict[str, Any]:
    """networkx node-link data of the traversable graph, with parameters and learner state in
    ``graph``; the edge list is under the key ``"edges"``."""
    graph = SensorimotorGraph.from_state(state).to_networkx()
    data = nx.node_link_data(graph, edges=EDGES_KEY)
    data["graph"] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": name,
        "sensor_dim": sensor_dim,
        "motor_dim": motor_dim,
        "params": dict(state["params"]),
        "learner": _learner_part(state),
    }
    return data


def _invalid(detail: str) -> InvalidSnapshot:
    return InvalidSnapshot(detail)


def _array(value: Any, shape: tuple[int, ...], what: str, dtype: Any = np.float64) -> np.ndarray:
    """A finite array of exactly ``shape`` from nested JSON lists (numbers only)."""
    message = f"{what} must be an array of finite numbers of shape {list(shape)}"
    if not isinstance(value, list):
        raise _invalid(message)
    try:
        raw = np.array(value, dtype=object)
    except ValueError as exc:
        raise _invalid(message) from exc
    if math.prod(shape) == 0:
        if raw.size:
            raise _invalid(message)
        return np.zeros(shape, dtype=dtype)
    if raw.shape != shape or not all(
        type(x) is int or (type(x) is float and math.isfinite(x)) for x in raw.ravel()
    ):
        raise _invalid(message)
    return np.array(raw.tolist(), dtype=dtype)


def from_node_link(data: Any, *, max_nodes: int) -> tuple[str, int, int, dict[str, Any]]:
    """(name, sensor_dim, motor_dim, learner state) from a JSON snapshot, checked whole."""
    if not isinstance(data, dict) or not isinstance(data.get("graph"), dict):
        raise _invalid("a snapshot is node-link JSON with a 'graph' object")
    g = data["graph"]
    if g.get("format") != FORMAT or g.get("format_version") != FORMAT_VERSION:
        raise _invalid(f"graph.format must be {FORMAT!r} version {FORMAT_VERSION}")
    name, d, m = g.get("name"), g.get("sensor_dim"), g.get("motor_dim")
    if not isinstance(name, str) or not 1 <= len(name) <= 200:
        raise _invalid("graph.name must be a string of 1 to 200 characters")
    if type(d) is not int or type(m) is not int or not (1 <= d <= 4096 and 1 <= m <= 64):
        raise _invalid("graph.sensor_dim and graph.motor_dim must be positive integers")
    learner, params = g.get("learner"), g.get("params")
    if not isinstance(learner, dict) or not isinstance(params, dict):
        raise _invalid("graph.learner and graph.params must be objects")
    nodes = data.get("nodes")
    if not isinstance(nodes, list):
        raise _invalid("nodes must be a list")
    if len(nodes) > max_nodes:
        raise TooManyNodes(max_nodes)
    if any(not isinstance(n, dict) or n.get("id") != i for i, n in enumerate(nodes)):
        raise _invalid("nodes must be objects with ids 0, 1, ... in order")
    n = len(nodes)
    edges = learner.get("edges", [])
    e = len(edges) if isinstance(edges, list) else -1
    if e < 0:
        raise _invalid("graph.learner.edges must be a list")
    prev = learner.get("previous_input")
    scalars = {}
    for key in ("error", "input_change", "n_changes"):
        v = learner.get(key)
        if type(v) not in (int, float) or not math.isfinite(v):
            raise _invalid(f"graph.learner.{key} must be a finite number")
        scalars[key] = float(v)
    for key in ("version", "previous_winner", "n_steps"):
        if type(learner.get(key)) is not int:
            raise _invalid(f"graph.learner.{key} must be an integer")
    if learner["n_steps"] < 0:
        raise _invalid("graph.learner.n_steps must be >= 0")
    state = {
        "version": learner["version"],
        "params": params,
        "nodes": _array([nd.get("prototype") for nd in nodes], (n, d), "node prototypes"),
        "edges": _array(edges, (e, 2), "graph.learner.edges", np.int64),
        "experience": _array(learner.get("experience"), (e, 2), "graph.learner.experience"),
        "motors": _array(learner.get("motors"), (e, 2, m), "graph.learner.motors"),
        "motor_dim": m,
        "age": _array(learner.get("age"), (e,), "graph.learner.age"),
        "previous_winner": learner["previous_winner"],
        "previous_input": None if prev is None else _array(prev, (d,), "previous_input"),
        "n_steps": learner["n_steps"],
        **scalars,
    }
    if n == 0 and (e or learner["n_steps"] or learner["previous_winner"] != -1):
        raise _invalid("a snapshot without nodes cannot have edges, steps or a previous winner")
    if data.get(EDGES_KEY) != to_node_link(name, d, m, state)[EDGES_KEY]:
        raise _invalid(f"'{EDGES_KEY}' disagree with the learner state in graph.learner")
    return name, d, m, state


def to_graphml(name: str, state: dict[str, Any]) -> bytes:
    """GraphML of the traversable graph (scalar attributes only: p0.. x y, experience, m0..)."""
    sg = SensorimotorGraph.from_state(state)
    g = nx.DiGraph(name=name)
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


def to_geojson(name: str, state: dict[str, Any]) -> dict[str, Any]:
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
