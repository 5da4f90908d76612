r"""Pictures of a learned map: SVG from the standard library, PNG through matplotlib.

:func:`draw` lays a map out once, in pixels, as a :class:`Drawing`; :func:`to_svg` writes it
as SVG with :mod:`xml.etree.ElementTree` (so the service draws maps with no plotting
dependency) and :func:`to_png` paints the same drawing with matplotlib (the ``plot`` extra:
``pip install 'tgng[plot]'``). matplotlib rather than an SVG rasteriser such as cairosvg
because the package already offers it for the experiment figures and it needs no system
library; the two writers read one :class:`Drawing`, so the SVG and the PNG show the same.

What a picture shows
--------------------
- **Nodes** (one circle each) and **edges** (one line per pair of nodes joined by a
  traversable edge, :class:`tgng.graph.SensorimotorGraph`): an arrow where only one direction
  was experienced (the line runs from the node it leaves to the node it enters), line width
  growing with the square root of the pair's experience (both directions summed), and a
  dashed line for a *jump*, an edge much longer than the motor vector that crosses it (more
  than 3 times, and more than twice the median edge length): a teleporter.
- Optionally the **walls and teleporters** of a :class:`tgng.world.Maze` (teleporter pairs in
  one colour and letter each), a **plan** (a node path, drawn as one polyline, start and goal
  marked), a **reachable set** (nodes highlighted, the others faded) and a **value per node**
  (e.g. the goal activation, eq. 3) as node colour with its colour bar.
- A **legend** (right of the map) and a **scale bar** (below it).

Where nodes are drawn (the 2-D embedding)
-----------------------------------------
- A map of 2-D prototypes (the ``"xy"`` sensor) is drawn at its prototypes (kind
  ``"prototypes"``); units are the sensor's (blocks, for the ``"xy"`` sensor).
- Otherwise, if the positions where the stream was read are given (``positions=`` of
  :func:`embed`, e.g. from :func:`positions_from_stream` with a
  :class:`tgng.world.Trajectory`'s readings and positions), each node is drawn at the position
  of the reading nearest to its prototype (kind ``"stream"``). A node is inserted at a
  reading (section II-B), so this is where it was made, up to how far it moved since.
  Neither :class:`tgng.state.TGNGState` nor the service stores positions (a map keeps
  prototypes only), so this needs the stream itself.
- Otherwise nodes are placed by a networkx layout of the undirected traversable graph: up to
  :data:`SPRING_MAX_NODES` nodes ``spring_layout`` with a fixed seed (kind ``"spring"``),
  beyond ``spectral_layout`` (kind ``"spectral"``, deterministic; networkx's spring layout is
  too slow there). The same map gives the same picture, but distances in it carry no unit,
  so no scale bar and no walls are drawn (the picture says so).

A map without nodes gives a picture that says it is empty (with the walls, if a maze is
given): never a blank one.
"""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from tgng.graph import SensorimotorGraph
from tgng.planner import Plan
from tgng.state import TGNGState
from tgng.world.maze import TELEPORTER, WALL, Maze

__all__ = [
    "EMBEDDINGS",
    "SPRING_SEED",
    "SPRING_MAX_NODES",
    "Embedding",
    "Drawing",
    "embed",
    "positions_from_stream",
    "draw",
    "to_svg",
    "to_png",
    "render_svg",
    "render_png",
    "state_from_json",
]

#: Kinds of 2-D embedding, in the order :func:`embed` prefers them.
EMBEDDINGS = ("prototypes", "stream", "spring", "spectral")
#: The seed of the spring layout of maps without 2-D prototypes.
SPRING_SEED = 0
#: The most nodes laid out by ``spring_layout``; beyond, ``spectral_layout``. networkx's
#: spring layout switches to a sparse solver from 500 nodes that took 20 s and more for 1,000
#: nodes here, while its spectral layout (one sparse eigensolve) takes about 0.5 s for 3,000.
SPRING_MAX_NODES = 400

_SVG_NS = "http://www.w3.org/2000/svg"
_LEGEND_WIDTH = 190
_TOP, _BOTTOM, _SIDE = 46, 44, 14
# matplotlib draws in points (1/72 inch); a drawing's pixel is 1/100 inch at scale 1.
_PT = 0.72
# Colours (Tableau's, as matplotlib's default cycle has them).
_INK, _FAINT = "#333333", "#bbbbbb"
_WALL, _EDGE = "#c8c8c8", "#8c8c8c"
_PLAN, _START, _GOAL = "#d62728", "#2ca02c", "#d62728"
_REACH = "#1f77b4"
_NO_VALUE = "#dddddd"
_TELEPORTERS = ("#9467bd", "#ff7f0e", "#17becf", "#e377c2", "#8c564b", "#bcbd22")
# viridis, sampled at 0, .25, .5, .75 and 1 (interpolated linearly between).
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98],
                     [253, 231, 37]], dtype=float)


# ---------------------------------------------------------------------------- embedding
@dataclass(frozen=True, eq=False)
class Embedding:
    """Where each node is drawn.

    Attributes
    ----------
    positions : ndarray of float64, shape (N, 2)
        One 2-D point per node (``x`` right, ``y`` up).
    kind : {"prototypes", "stream", "spring", "spectral"}
        How they were found (see the module docstring).
    """

    positions: np.ndarray
    kind: str

    @property
    def metric(self) -> bool:
        """Whether distances in the embedding have a unit (``"prototypes"``, ``"stream"``)."""
        return self.kind in ("prototypes", "stream")


def _as_graph(map_: TGNGState | SensorimotorGraph) -> SensorimotorGraph:
    return SensorimotorGraph.from_state(map_) if isinstance(map_, TGNGState) else map_


def positions_from_stream(nodes: ArrayLike, sensors: ArrayLike, positions: ArrayLike
                          ) -> np.ndarray:
    """For each node, the position at which the stream's reading nearest its prototype was read.

    Parameters
    ----------
    nodes : array_like, shape (N, d)
        Node prototypes.
    sensors : array_like, shape (n, d)
        The readings of a stream (e.g. :attr:`tgng.world.Trajectory.sensors`).
    positions : array_like, shape (n, 2)
        Where each reading was read (e.g. :attr:`tgng.world.Trajectory.positions`).

    Returns
    -------
    ndarray of float64, shape (N, 2)

    Raises
    ------
    ValueError
        If the shapes disagree or the stream is empty while there are nodes.

    Examples
    --------
    >>> positions_from_stream([[0.0], [5.0]], [[0.1], [4.0], [5.2]],
    ...                       [[1, 1], [2, 2], [3, 3]]).tolist()
    [[1.0, 1.0], [3.0, 3.0]]
    """
    from scipy.spatial import cKDTree

    nodes = np.asarray(nodes, dtype=np.float64)
    sensors = np.asarray(sensors, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    if nodes.ndim != 2 or sensors.ndim != 2 or sensors.shape[1] != nodes.shape[1]:
        raise ValueError(f"nodes and sensors must be 2-D arrays of one width, got shapes "
                         f"{nodes.shape} and {sensors.shape}")
    if positions.shape != (len(sensors), 2):
        raise ValueError(f"positions must have shape ({len(sensors)}, 2), got {positions.shape}")
    if not len(nodes):
        return np.zeros((0, 2))
    if not len(sensors):
        raise ValueError("an empty stream places no node")
    _, nearest = cKDTree(sensors).query(nodes, k=1)
    out: np.ndarray = positions[np.asarray(nearest, dtype=np.int64)]
    return out


def embed(map_: TGNGState | SensorimotorGraph, *, positions: ArrayLike | None = None,
          seed: int = SPRING_SEED) -> Embedding:
    """The 2-D embedding a picture of ``map_`` uses (see the module docstring).

    Parameters
    ----------
    map_ : TGNGState or SensorimotorGraph
    positions : array_like, shape (N, 2), optional
        Per-node positions (e.g. :func:`positions_from_stream`); used for maps whose
        prototypes are not 2-D.
    seed : int
        Seed of the spring layout.

    Examples
    --------
    >>> from tgng.state import TGNGState
    >>> embed(TGNGState.empty(8, 2, {})).kind
    'spring'

    Raises
    ------
    ValueError
        If ``positions`` is not one finite 2-D point per node.
    """
    graph = _as_graph(map_)
    nodes = graph.nodes
    n, d = nodes.shape
    if d == 2:
        return Embedding(np.array(nodes, dtype=np.float64), "prototypes")
    if positions is not None:
        pos = np.array(positions, dtype=np.float64)
        if pos.shape != (n, 2) or not np.isfinite(pos).all():
            raise ValueError(f"positions must be {n} finite 2-D points, got shape {pos.shape}")
        return Embedding(pos, "stream")
    if n <= 1:
        return Embedding(np.zeros((n, 2)), "spring")
    import networkx as nx

    g: nx.Graph[int] = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(zip(graph.sources.tolist(), graph.indices.tolist(), strict=True))
    if n <= SPRING_MAX_NODES:
        layout, kind = nx.spring_layout(g, seed=seed), "spring"
    else:
        layout, kind = nx.spectral_layout(g), "spectral"
    return Embedding(np.array([layout[i] for i in range(n)], dtype=np.float64), kind)


# ---------------------------------------------------------------------------- drawing
@dataclass
class Drawing:
    """A laid-out picture, in pixels (``x`` right, ``y`` down), that :func:`to_svg` and
    :func:`to_png` write.

    Attributes
    ----------
    width, height : float
        The picture's size.
    embedding : Embedding
        Where nodes are (in map units; ``node_xy`` has them in pixels).
    node_xy : ndarray, shape (N, 2)
        Node centres in pixels.
    node_fill : list of str
        Each node's colour.
    node_radius : float
    edges : ndarray of int64, shape (K, 2)
        One row ``[u, v]`` per drawn pair; for a one-way pair, ``u -> v`` is the direction
        experienced.
    edge_width : ndarray, shape (K,)
    one_way, jump : ndarray of bool, shape (K,)
    walls : list of (x, y, w, h)
        Wall rectangles (runs of wall blocks in a row).
    teleporters : list of (x, y, w, h, colour, letter)
    plan : list of int
        The plan's node path (empty without a plan).
    plan_jumps : list of bool
        Per hop of the plan, whether it is a jump (drawn dashed).
    goal : int or None
        A goal marked without a plan.
    texts : list of (x, y, text, size, anchor, colour, weight)
    legend : list of dict
        Legend entries (``kind`` and what that kind needs), top to bottom.
    scale_bar : tuple (x, y, length_px, label) or None
    """

    width: float
    height: float
    embedding: Embedding
    node_xy: np.ndarray
    node_fill: list[str]
    node_radius: float
    edges: np.ndarray
    edge_width: np.ndarray
    one_way: np.ndarray
    jump: np.ndarray
    walls: list[tuple[float, float, float, float]] = field(default_factory=list)
    teleporters: list[tuple[float, float, float, float, str, str]] = field(default_factory=list)
    plan: list[int] = field(default_factory=list)
    plan_jumps: list[bool] = field(default_factory=list)
    goal: int | None = None
    texts: list[tuple[float, float, str, float, str, str, str]] = field(default_factory=list)
    legend: list[dict[str, Any]] = field(default_factory=list)
    scale_bar: tuple[float, float, float, str] | None = None

    @property
    def plan_xy(self) -> np.ndarray:
        """The plan's vertices in pixels, shape (len(plan), 2)."""
        return self.node_xy[np.asarray(self.plan, dtype=np.int64)].reshape(-1, 2)

    def plan_runs(self) -> list[tuple[list[int], bool]]:
        """The plan cut into runs of hops: (node path of the run, whether its hops are jumps).

        Consecutive runs share their end node, so the runs' paths joined are the plan.
        """
        runs: list[tuple[list[int], bool]] = []
        for k, jump in enumerate(self.plan_jumps):
            u, v = self.plan[k], self.plan[k + 1]
            if runs and runs[-1][1] == jump:
                runs[-1][0].append(v)
            else:
                runs.append(([u, v], jump))
        return runs


def _viridis(t: np.ndarray) -> list[str]:
    """Hex colours of viridis at ``t`` in [0, 1]."""
    t = np.clip(np.asarray(t, dtype=float), 0, 1) * (len(_VIRIDIS) - 1)
    lo = np.minimum(t.astype(int), len(_VIRIDIS) - 2)
    rgb = _VIRIDIS[lo] + (t - lo)[:, None] * (_VIRIDIS[lo + 1] - _VIRIDIS[lo])
    return ["#" + "".join(f"{int(round(c)):02x}" for c in row) for row in rgb]


def _nice(span: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) near a fifth of ``span``."""
    target = max(span, 1e-12) / 5
    power = 10 ** math.floor(math.log10(target))
    return float(min((m * power for m in (1, 2, 5, 10)),
                     key=lambda v: abs(math.log(v / target))))


def _fmt(v: float) -> str:
    return f"{v:.3g}" if v < 1000 else f"{v:,.0f}"


def _mask(n: int, nodes: ArrayLike | None, what: str) -> np.ndarray | None:
    """A boolean mask of ``n`` nodes from a mask or from node ids."""
    if nodes is None:
        return None
    a = np.asarray(nodes)
    if a.dtype == bool:
        if a.shape != (n,):
            raise ValueError(f"{what} as a mask must have {n} entries, got shape {a.shape}")
        return a
    ids = a.astype(np.int64).ravel()
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        raise ValueError(f"{what} names a node that is not in the map (0..{n - 1})")
    out = np.zeros(n, dtype=bool)
    out[ids] = True
    return out


def draw(map_: TGNGState | SensorimotorGraph, *, maze: Maze | str | Path | None = None,
         plan: Plan | Sequence[int] | None = None, reachable: ArrayLike | None = None,
         goal: int | None = None, values: ArrayLike | None = None, value_label: str = "value",
         value_scale: str = "linear", embedding: Embedding | None = None,
         title: str | None = None, size: float = 640) -> Drawing:
    """Lay a map out as a picture (see the module docstring for what it shows).

    Parameters
    ----------
    map_ : TGNGState or SensorimotorGraph
        The map; its traversable edges are drawn (a state's with its learner's
        ``min_share``, as planning reads it).
    maze : Maze or str or Path, optional
        A layout to draw under the map: a :class:`tgng.world.Maze`, or what
        :meth:`tgng.world.Maze.load` takes (``"teleport"``, ``"generated:rooms:3"``,
        a file). Drawn only under a metric embedding (not the spring layout).
    plan : Plan or sequence of int, optional
        A node path (:attr:`tgng.planner.Plan.nodes`), drawn as a polyline.
    reachable : array_like, optional
        Nodes to highlight: a boolean mask of N, or node ids.
    goal : int, optional
        A node to mark as the goal when there is no plan (e.g. the goal of ``values``).
    values : array_like, shape (N,), optional
        A number per node shown as its colour (NaN, and with ``value_scale="log"`` values
        <= 0, in grey as "no value").
    value_label : str
        What ``values`` are, for the legend.
    value_scale : {"linear", "log"}
        How values map to colours: linearly from their least to their greatest, or by their
        logarithm (for an activation, which falls by a factor gamma per edge).
    embedding : Embedding, optional
        Where nodes go (default: :func:`embed` of the map).
    title : str, optional
        The first line of the heading (default: node and edge counts).
    size : float
        Pixels of the longer side of the map's area.

    Raises
    ------
    ValueError
        If an argument does not fit the map (a plan or reachable node that is not in it,
        values or an embedding of the wrong length, an unknown ``value_scale``).
    FileNotFoundError
        If ``maze`` names no layout.
    """
    graph = _as_graph(map_)
    n = graph.n_nodes
    emb = embedding if embedding is not None else embed(graph)
    if emb.positions.shape != (n, 2):
        raise ValueError(f"the embedding has {len(emb.positions)} points for {n} nodes")
    if value_scale not in ("linear", "log"):
        raise ValueError(f"value_scale must be 'linear' or 'log', got {value_scale!r}")
    if isinstance(maze, str | Path):
        maze = Maze.load(maze)
    path = list(plan.nodes) if isinstance(plan, Plan) else [int(i) for i in plan or ()]
    if path and (min(path) < 0 or max(path) >= n):
        raise ValueError(f"the plan names a node that is not in the map (0..{n - 1})")
    if goal is not None and not 0 <= goal < n:
        raise ValueError(f"goal {goal} is not a node of the map (0..{n - 1})")
    reach = _mask(n, reachable, "reachable")
    vals = None
    if values is not None:
        vals = np.asarray(values, dtype=np.float64)
        if vals.shape != (n,):
            raise ValueError(f"values must have one number per node ({n}), got {vals.shape}")
    walls_drawn = maze is not None and emb.metric

    # The map's area in map units: the maze's extent, else the nodes' bounding box.
    if walls_drawn:
        assert maze is not None
        H, W = maze.shape
        x0, y0, x1, y1 = 0.0, 0.0, float(W), float(H)
    elif n:
        (x0, y0), (x1, y1) = emb.positions.min(axis=0), emb.positions.max(axis=0)
        pad = max(x1 - x0, y1 - y0, 1e-9) * 0.05 or 1.0
        x0, y0, x1, y1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
    else:
        x0, y0, x1, y1 = 0.0, 0.0, 1.0, 1.0
    span = max(x1 - x0, y1 - y0)
    s = size / span
    map_w, map_h = (x1 - x0) * s, (y1 - y0) * s
    width = _SIDE + map_w + _SIDE + _LEGEND_WIDTH
    height = _TOP + map_h + _BOTTOM

    def px(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([_SIDE + (xy[:, 0] - x0) * s, _TOP + (y1 - xy[:, 1]) * s])

    node_xy = np.round(px(emb.positions), 1)
    radius = float(np.clip(0.11 * s if emb.metric else 3.0, 1.5, 4.0))

    # Edges: one per pair of nodes with a traversable edge in at least one direction.
    src, dst = graph.sources.astype(np.int64), graph.indices.astype(np.int64)
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    key = lo * max(n, 1) + hi
    _, first, inverse, counts = np.unique(key, return_index=True, return_inverse=True,
                                          return_counts=True)
    pairs = np.column_stack([src[first], dst[first]]).reshape(-1, 2)
    one_way = counts == 1
    pairs[~one_way] = np.sort(pairs[~one_way], axis=1)
    exp = np.bincount(inverse, weights=graph.experience, minlength=len(first))
    motor = np.zeros(len(first))
    np.maximum.at(motor, inverse, graph.motor_norm if len(src) else np.zeros(0))
    emax = float(exp.max()) if len(exp) else 0.0
    edge_width = np.round(0.5 + 2.5 * np.sqrt(exp / emax), 2) if emax > 0 else np.ones(len(exp))
    length = np.linalg.norm(emb.positions[pairs[:, 0]] - emb.positions[pairs[:, 1]], axis=1)
    if emb.metric and len(length):
        jump = (length > 3 * motor) & (length > 2 * float(np.median(length)))
    else:
        jump = np.zeros(len(pairs), dtype=bool)

    # Node colours: by value, else by reachability, else plain.
    fill = [_INK] * n
    if vals is not None:
        ok = np.isfinite(vals) & ((vals > 0) if value_scale == "log" else True)
        shown = np.log(vals[ok]) if value_scale == "log" else vals[ok]
        if shown.size:
            vmin, vmax = float(shown.min()), float(shown.max())
            t = (shown - vmin) / (vmax - vmin) if vmax > vmin else np.ones(shown.size)
            colours = iter(_viridis(t))
            fill = [next(colours) if good else _NO_VALUE for good in ok]
        else:
            fill = [_NO_VALUE] * n
    elif reach is not None:
        fill = [_REACH if r else _FAINT for r in reach]

    d = Drawing(width=round(width, 2), height=round(height, 2), embedding=emb, node_xy=node_xy,
                node_fill=fill, node_radius=round(radius, 2), edges=pairs,
                edge_width=edge_width, one_way=one_way, jump=jump, plan=path,
                goal=None if path else goal)
    if len(path) > 1:
        # A hop of the plan is a jump if its pair of nodes is (a pair not drawn, e.g. a path
        # given by hand, counts as walked).
        jumps = dict(zip((pairs.min(axis=1) * max(n, 1) + pairs.max(axis=1)).tolist(),
                         jump.tolist(), strict=True))
        hops = np.array([path[:-1], path[1:]])
        keys = (hops.min(axis=0) * max(n, 1) + hops.max(axis=0)).tolist()
        d.plan_jumps = [jumps.get(k, False) for k in keys]

    if walls_drawn:
        assert maze is not None
        grid = maze.grid
        for r in range(grid.shape[0]):
            c = 0
            while c < grid.shape[1]:
                if grid[r, c] != WALL:
                    c += 1
                    continue
                start = c
                while c < grid.shape[1] and grid[r, c] == WALL:
                    c += 1
                (xa, ya), = px(np.array([[start, grid.shape[0] - r]]))
                d.walls.append((round(xa, 2), round(ya, 2), round((c - start) * s, 2),
                                round(s, 2)))
        for k, pair in enumerate(maze.pairs):
            colour, letter = _TELEPORTERS[k % len(_TELEPORTERS)], chr(ord("A") + k % 26)
            for r, c in pair:
                assert grid[r, c] == TELEPORTER
                (xa, ya), = px(np.array([[c, grid.shape[0] - r]]))
                d.teleporters.append((round(xa, 2), round(ya, 2), round(s, 2), round(s, 2),
                                      colour, letter))

    # Heading.
    n_edges = int(len(pairs))
    heading = title or f"learned map: {n:,} nodes, {n_edges:,} edges"
    d.texts.append((_SIDE, 20, heading, 15, "start", _INK, "bold"))
    where = {"prototypes": "nodes at their prototypes",
             "stream": "nodes where the stream read them",
             "spring": f"nodes by networkx spring_layout (seed {SPRING_SEED}); not to scale",
             "spectral": "nodes by networkx spectral_layout; not to scale"}
    sub = where[emb.kind]
    if maze is not None:
        sub += (f", over layout {maze.name}" if walls_drawn
                else f"; layout {maze.name} not drawn (not in maze coordinates)")
    d.texts.append((_SIDE, 37, sub, 11, "start", "#555555", "normal"))
    if not n:
        d.texts.append((_SIDE + map_w / 2, _TOP + map_h / 2, "empty map: no nodes yet", 20,
                        "middle", _INK, "bold"))

    # Legend.
    plain = vals is None and reach is None
    items: list[dict[str, Any]] = [{"kind": "node", "label": "node", "fill": _INK}] if plain else []
    if n_edges:
        items.append({"kind": "edge", "label": "edge, both directions", "width": 1.5})
        if one_way.any():
            items.append({"kind": "one_way", "label": "edge, one direction", "width": 1.5})
        if jump.any():
            items.append({"kind": "jump", "label": "jump (teleporter)", "width": 1.5})
        if emax > 0:
            items.append({"kind": "width", "label": "edge width: experience",
                          "low": float(exp.min()), "high": emax,
                          "widths": (float(edge_width.min()), float(edge_width.max()))})
    if d.teleporters:
        items.append({"kind": "teleporter", "label": "teleporter pair",
                      "fill": _TELEPORTERS[0]})
    if walls_drawn:
        items.append({"kind": "wall", "label": "wall block", "fill": _WALL})
    if path:
        n_jumps = sum(d.plan_jumps)
        items.append({"kind": "plan", "label": f"plan: {len(path) - 1} hops"
                      + (f" ({n_jumps} jump{'s' if n_jumps > 1 else ''})" if n_jumps else "")})
        items.append({"kind": "marker", "label": f"start (node {path[0]})", "fill": _START})
        items.append({"kind": "marker", "label": f"goal (node {path[-1]})", "fill": _GOAL})
    elif d.goal is not None:
        items.append({"kind": "marker", "label": f"goal (node {d.goal})", "fill": _GOAL})
    if reach is not None and vals is None:
        items.append({"kind": "node", "label": f"reachable ({int(reach.sum())})",
                      "fill": _REACH})
        items.append({"kind": "node", "label": "not reachable", "fill": _FAINT})
    if vals is not None:
        ok = np.isfinite(vals) & ((vals > 0) if value_scale == "log" else True)
        lo_v = float(vals[ok].min()) if ok.any() else math.nan
        hi_v = float(vals[ok].max()) if ok.any() else math.nan
        items.append({"kind": "colorbar", "label": value_label + (" (log scale)"
                                                                  if value_scale == "log"
                                                                  else ""),
                      "low": lo_v, "high": hi_v})
        if not ok.all():
            items.append({"kind": "node", "label": "no value", "fill": _NO_VALUE})
    d.legend = items

    if n and emb.metric:
        bar = _nice(x1 - x0)
        unit = "block" if walls_drawn else "unit"
        label = f"{_fmt(bar)} {unit}{'' if bar == 1 else 's'}"
        d.scale_bar = (_SIDE, _TOP + map_h + 22, round(bar * s, 2), label)
    return d


# ---------------------------------------------------------------------------- SVG
def _f(v: float) -> str:
    """A coordinate as SVG text: at most one decimal (a tenth of a pixel), no trailing zeros."""
    text = f"{v:.1f}".rstrip("0").rstrip(".")
    return "0" if text == "-0" else text


def _shorten(a: np.ndarray, b: np.ndarray, by: float) -> np.ndarray:
    """The point ``by`` pixels before ``b`` on the segment from ``a`` (``b`` if too short)."""
    v = b - a
    norm = float(np.hypot(*v))
    return b - v * (by / norm) if norm > 2 * by else b


def to_svg(d: Drawing) -> str:
    """The drawing as an SVG document.

    Elements carry what tests and scripts look for: in ``<g id="edges">`` one ``<line>`` per
    drawn pair with ``data-edge="u-v"`` (one-way ones with ``marker-end``, jumps with
    ``stroke-dasharray``), in ``<g id="nodes">`` one ``<circle>`` per node with
    ``data-node``, the plan as ``<g id="plan">`` (``data-nodes``: its node path) of
    ``<polyline>`` runs through the centres of its nodes, walked hops solid and jumps dashed,
    its start and goal marked by ``<circle id="start">`` and ``<circle id="goal">``,
    walls in ``<g id="walls">``, teleporters in ``<g id="teleporters">``, then
    ``<g id="legend">`` and ``<g id="scale">``.
    """
    ET.register_namespace("", _SVG_NS)
    root = ET.Element("svg", {"xmlns": _SVG_NS, "width": _f(d.width), "height": _f(d.height),
                              "viewBox": f"0 0 {_f(d.width)} {_f(d.height)}",
                              "font-family": "Helvetica, Arial, sans-serif"})
    ET.SubElement(root, "title").text = d.texts[0][2] if d.texts else "learned map"
    defs = ET.SubElement(root, "defs")
    marker = ET.SubElement(defs, "marker", {
        "id": "arrow", "viewBox": "0 0 10 10", "refX": "10", "refY": "5",
        "markerWidth": "7", "markerHeight": "7", "markerUnits": "userSpaceOnUse",
        "orient": "auto"})
    ET.SubElement(marker, "path", {"d": "M0,0 L10,5 L0,10 z", "fill": _EDGE})
    ET.SubElement(root, "rect", {"width": "100%", "height": "100%", "fill": "white"})

    walls = ET.SubElement(root, "g", {"id": "walls", "fill": _WALL})
    for x, y, w, h in d.walls:
        ET.SubElement(walls, "rect", {"x": _f(x), "y": _f(y), "width": _f(w), "height": _f(h)})
    tel = ET.SubElement(root, "g", {"id": "teleporters", "font-size": "10",
                                    "text-anchor": "middle", "font-weight": "bold"})
    for x, y, w, h, colour, letter in d.teleporters:
        ET.SubElement(tel, "rect", {"x": _f(x), "y": _f(y), "width": _f(w), "height": _f(h),
                                    "fill": colour})
        ET.SubElement(tel, "text", {"x": _f(x + w / 2), "y": _f(y + h / 2 + 3.5),
                                    "fill": "white"}).text = letter

    edges = ET.SubElement(root, "g", {"id": "edges", "stroke": _EDGE, "stroke-linecap": "round"})
    xy, r = d.node_xy, d.node_radius
    for (u, v), width, one_way, jump in zip(d.edges.tolist(), d.edge_width.tolist(),
                                            d.one_way.tolist(), d.jump.tolist(), strict=True):
        a, b = xy[u], xy[v]
        if one_way:
            b = _shorten(a, b, r + 0.5)
        attrs = {"x1": _f(a[0]), "y1": _f(a[1]), "x2": _f(b[0]), "y2": _f(b[1]),
                 "stroke-width": _f(width), "data-edge": f"{u}-{v}"}
        if one_way:
            attrs["marker-end"] = "url(#arrow)"
        if jump:
            attrs |= {"stroke-dasharray": "4 3", "stroke-opacity": "0.45"}
        ET.SubElement(edges, "line", attrs)

    nodes = ET.SubElement(root, "g", {"id": "nodes", "stroke": "white", "stroke-width": "0.5"})
    for i, ((cx, cy), fill) in enumerate(zip(xy.tolist(), d.node_fill, strict=True)):
        ET.SubElement(nodes, "circle", {"cx": _f(cx), "cy": _f(cy), "r": _f(r), "fill": fill,
                                        "data-node": str(i)})

    if d.plan:
        plan = ET.SubElement(root, "g", {
            "id": "plan", "fill": "none", "stroke": _PLAN, "stroke-linejoin": "round",
            "stroke-linecap": "round", "stroke-opacity": "0.85",
            "data-nodes": " ".join(map(str, d.plan))})
        for run, jump in d.plan_runs():
            points = " ".join(f"{_f(x)},{_f(y)}" for x, y in xy[run].tolist())
            attrs = {"points": points, "data-nodes": " ".join(map(str, run))}
            attrs |= ({"stroke-width": "1.5", "stroke-dasharray": "6 4", "class": "jump"}
                      if jump else {"stroke-width": "3", "class": "walk"})
            ET.SubElement(plan, "polyline", attrs)
        for node, colour, what in ((d.plan[0], _START, "start"), (d.plan[-1], _GOAL, "goal")):
            cx, cy = xy[node]
            ET.SubElement(plan, "circle", {"cx": _f(cx), "cy": _f(cy), "r": _f(r + 3.5),
                                           "fill": colour, "stroke": "white",
                                           "stroke-width": "1.5", "id": what})

    if d.goal is not None:
        cx, cy = xy[d.goal]
        ET.SubElement(root, "circle", {"cx": _f(cx), "cy": _f(cy), "r": _f(r + 3.5),
                                       "fill": _GOAL, "stroke": "white", "stroke-width": "1.5",
                                       "id": "goal"})
    for x, y, text, size, anchor, colour, weight in d.texts:
        ET.SubElement(root, "text", {"x": _f(x), "y": _f(y), "font-size": _f(size),
                                     "text-anchor": anchor, "fill": colour,
                                     "font-weight": weight}).text = text

    legend = ET.SubElement(root, "g", {"id": "legend", "font-size": "11", "fill": _INK})
    lx = d.width - _LEGEND_WIDTH + 6
    for item, y in _legend_rows(d):
        _svg_legend_item(legend, item, lx, y)
    scale = ET.SubElement(root, "g", {"id": "scale", "stroke": _INK, "stroke-width": "1.5"})
    if d.scale_bar is not None:
        x, y, length, label = d.scale_bar
        ET.SubElement(scale, "path", {
            "d": f"M{_f(x)},{_f(y - 4)} V{_f(y)} H{_f(x + length)} V{_f(y - 4)}",
            "fill": "none"})
        ET.SubElement(scale, "text", {"x": _f(x + length + 6), "y": _f(y + 1),
                                      "font-size": "11", "stroke": "none",
                                      "fill": _INK}).text = label
    elif d.node_xy.size:
        ET.SubElement(scale, "text", {"x": _f(_SIDE), "y": _f(d.height - 18),
                                      "font-size": "11", "stroke": "none", "fill": _INK}
                      ).text = "no scale: the layout's distances have no unit"
    ET.indent(root, space="")
    return ET.tostring(root, encoding="unicode", xml_declaration=False) + "\n"


def _legend_rows(d: Drawing) -> Iterable[tuple[dict[str, Any], float]]:
    """Each legend item with the y of its row."""
    y = _TOP + 8
    for item in d.legend:
        yield item, y
        y += {"colorbar": 40, "width": 52}.get(item["kind"], 20)


def _svg_legend_item(g: ET.Element, item: dict[str, Any], x: float, y: float) -> None:
    kind, label = item["kind"], item["label"]
    sub = ET.SubElement(g, "g", {"class": f"legend-{kind}"})
    if kind in ("node", "marker"):
        ET.SubElement(sub, "circle", {"cx": _f(x + 12), "cy": _f(y), "r": "4" if kind == "node"
                                      else "6", "fill": item["fill"]})
    elif kind in ("edge", "one_way", "jump"):
        attrs = {"x1": _f(x), "y1": _f(y), "x2": _f(x + 22), "y2": _f(y), "stroke": _EDGE,
                 "stroke-width": _f(item["width"])}
        if kind == "one_way":
            attrs["marker-end"] = "url(#arrow)"
        if kind == "jump":
            attrs["stroke-dasharray"] = "4 3"
        ET.SubElement(sub, "line", attrs)
    elif kind == "width":
        thin, thick = item["widths"]
        for dy, w, v in ((16, thin, item["low"]), (32, thick, item["high"])):
            ET.SubElement(sub, "line", {"x1": _f(x), "y1": _f(y + dy), "x2": _f(x + 22),
                                        "y2": _f(y + dy), "stroke": _EDGE,
                                        "stroke-width": _f(w)})
            ET.SubElement(sub, "text", {"x": _f(x + 30), "y": _f(y + dy + 4)}).text = _fmt(v)
        ET.SubElement(sub, "text", {"x": _f(x), "y": _f(y + 4)}).text = label
        return
    elif kind in ("teleporter", "wall"):
        ET.SubElement(sub, "rect", {"x": _f(x + 5), "y": _f(y - 7), "width": "14",
                                    "height": "14", "fill": item["fill"]})
    elif kind == "plan":
        ET.SubElement(sub, "line", {"x1": _f(x), "y1": _f(y), "x2": _f(x + 22), "y2": _f(y),
                                    "stroke": _PLAN, "stroke-width": "3"})
    elif kind == "colorbar":
        steps = 24
        for k, colour in enumerate(_viridis(np.linspace(0, 1, steps))):
            ET.SubElement(sub, "rect", {"x": _f(x + k * 140 / steps), "y": _f(y + 6),
                                        "width": _f(140 / steps + 0.3), "height": "9",
                                        "fill": colour})
        for tx, v, anchor in ((x, item["low"], "start"), (x + 140, item["high"], "end")):
            ET.SubElement(sub, "text", {"x": _f(tx), "y": _f(y + 28), "text-anchor": anchor,
                                        "font-size": "10"}).text = (
                "-" if math.isnan(v) else _fmt(v))
        ET.SubElement(sub, "text", {"x": _f(x), "y": _f(y + 2)}).text = label
        return
    ET.SubElement(sub, "text", {"x": _f(x + 30), "y": _f(y + 4)}).text = label


# ---------------------------------------------------------------------------- PNG
def to_png(d: Drawing, *, scale: float = 2.0) -> bytes:
    """The drawing as PNG, painted by matplotlib (``scale`` PNG pixels per drawing pixel).

    Raises
    ------
    RuntimeError
        If matplotlib is not installed (``pip install 'tgng[plot]'``).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.collections import LineCollection, PatchCollection
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, Polygon, Rectangle
    except ImportError:
        raise RuntimeError("PNG pictures need matplotlib: pip install 'tgng[plot]' "
                           "(or write SVG)") from None

    fig = Figure(figsize=(d.width / 100, d.height / 100), dpi=100 * scale)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, d.width)
    ax.set_ylim(d.height, 0)
    ax.set_axis_off()
    ax.add_patch(Rectangle((0, 0), d.width, d.height, color="white", zorder=0))
    ax.add_collection(PatchCollection([Rectangle((x, y), w, h) for x, y, w, h in d.walls],
                                      facecolor=_WALL, edgecolor="none", zorder=1))
    for x, y, w, h, colour, letter in d.teleporters:
        ax.add_patch(Rectangle((x, y), w, h, facecolor=colour, edgecolor="none", zorder=1))
        ax.text(x + w / 2, y + h / 2, letter, color="white", fontsize=10 * _PT,
                fontweight="bold", ha="center", va="center", zorder=2)
    xy, r = d.node_xy, d.node_radius
    segments, arrows = [], []
    for (u, v), one_way in zip(d.edges.tolist(), d.one_way.tolist(), strict=True):
        a, b = xy[u], xy[v]
        if one_way:
            tip = _shorten(a, b, r + 0.5)
            direction = (tip - a) / max(float(np.hypot(*(tip - a))), 1e-9)
            normal = np.array([-direction[1], direction[0]])
            base = tip - 7 * direction
            arrows.append(Polygon([tip, base + 3.5 * normal, base - 3.5 * normal]))
            b = base
        segments.append([a, b])
    if segments:
        widths = d.edge_width * _PT
        styles: list[Any] = [(0, (4 / w, 3 / w)) if j else "solid"
                             for j, w in zip(d.jump, np.maximum(widths / _PT, 0.1), strict=True)]
        colours = [(0.55, 0.55, 0.55, 0.45 if j else 1.0) for j in d.jump.tolist()]
        ax.add_collection(LineCollection(segments, linewidths=widths, colors=colours,
                                         linestyles=styles, capstyle="round", zorder=3))
    if arrows:
        ax.add_collection(PatchCollection(arrows, facecolor=_EDGE, edgecolor="none", zorder=3))
    if len(xy):
        ax.add_collection(PatchCollection([Circle((x, y), r) for x, y in xy.tolist()],
                                          facecolor=d.node_fill, edgecolor="white",
                                          linewidth=0.5 * _PT, zorder=4))
    if d.plan:
        for run, jump in d.plan_runs():
            pts = xy[run]
            ax.plot(pts[:, 0], pts[:, 1], color=_PLAN, linewidth=(1.5 if jump else 3) * _PT,
                    alpha=0.85, linestyle=(0, (4, 8 / 3)) if jump else "solid",
                    solid_joinstyle="round", solid_capstyle="round", zorder=5)
        for node, colour in ((d.plan[0], _START), (d.plan[-1], _GOAL)):
            ax.add_patch(Circle(tuple(xy[node]), r + 3.5, facecolor=colour, edgecolor="white",
                                linewidth=1.5 * _PT, zorder=6))
    if d.goal is not None:
        ax.add_patch(Circle(tuple(xy[d.goal]), r + 3.5, facecolor=_GOAL, edgecolor="white",
                            linewidth=1.5 * _PT, zorder=6))
    for x, y, text, size, anchor, colour, weight in d.texts:
        ax.text(x, y, text, fontsize=size * _PT, color=colour, fontweight=weight,
                ha={"start": "left", "middle": "center"}[anchor], va="baseline", zorder=7)
    lx = d.width - _LEGEND_WIDTH + 6
    for item, y in _legend_rows(d):
        _png_legend_item(ax, item, lx, y)
    if d.scale_bar is not None:
        x, y, length, label = d.scale_bar
        ax.plot([x, x, x + length, x + length], [y - 4, y, y, y - 4], color=_INK,
                linewidth=1.5 * _PT)
        ax.text(x + length + 6, y + 1, label, fontsize=11 * _PT, color=_INK, va="baseline")
    elif len(xy):
        ax.text(_SIDE, d.height - 18, "no scale: the layout's distances have no unit",
                fontsize=11 * _PT, color=_INK, va="baseline")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100 * scale)
    return buf.getvalue()


def _png_legend_item(ax: Any, item: dict[str, Any], x: float, y: float) -> None:
    from matplotlib.patches import Circle, Rectangle

    kind, label, fs = item["kind"], item["label"], 11 * _PT
    if kind in ("node", "marker"):
        ax.add_patch(Circle((x + 12, y), 4 if kind == "node" else 6, facecolor=item["fill"],
                            edgecolor="none"))
    elif kind in ("edge", "one_way", "jump"):
        ax.plot([x, x + 22], [y, y], color=_EDGE, linewidth=item["width"] * _PT,
                linestyle=(0, (4 / 1.5, 3 / 1.5)) if kind == "jump" else "solid")
        if kind == "one_way":
            ax.fill([x + 22, x + 15, x + 15], [y, y - 3.5, y + 3.5], color=_EDGE)
    elif kind == "width":
        thin, thick = item["widths"]
        for dy, w, v in ((16, thin, item["low"]), (32, thick, item["high"])):
            ax.plot([x, x + 22], [y + dy, y + dy], color=_EDGE, linewidth=w * _PT)
            ax.text(x + 30, y + dy + 4, _fmt(v), fontsize=fs, va="baseline")
        ax.text(x, y + 4, label, fontsize=fs, va="baseline")
        return
    elif kind in ("teleporter", "wall"):
        ax.add_patch(Rectangle((x + 5, y - 7), 14, 14, facecolor=item["fill"],
                               edgecolor="none"))
    elif kind == "plan":
        ax.plot([x, x + 22], [y, y], color=_PLAN, linewidth=3 * _PT)
    elif kind == "colorbar":
        steps = 24
        for k, colour in enumerate(_viridis(np.linspace(0, 1, steps))):
            ax.add_patch(Rectangle((x + k * 140 / steps, y + 6), 140 / steps + 0.3, 9,
                                   facecolor=colour, edgecolor="none"))
        for tx, v, ha in ((x, item["low"], "left"), (x + 140, item["high"], "right")):
            ax.text(tx, y + 28, "-" if math.isnan(v) else _fmt(v), fontsize=10 * _PT, ha=ha,
                    va="baseline")
        ax.text(x, y + 2, label, fontsize=fs, va="baseline")
        return
    ax.text(x + 30, y + 4, label, fontsize=fs, va="baseline")


# ---------------------------------------------------------------------------- shortcuts
def render_svg(map_: TGNGState | SensorimotorGraph, **options: Any) -> str:
    """:func:`to_svg` of :func:`draw` (``options`` are :func:`draw`'s)."""
    return to_svg(draw(map_, **options))


def render_png(map_: TGNGState | SensorimotorGraph, *, scale: float = 2.0,
               **options: Any) -> bytes:
    """:func:`to_png` of :func:`draw` (``options`` are :func:`draw`'s)."""
    return to_png(draw(map_, **options), scale=scale)


def state_from_json(data: Any) -> tuple[str | None, TGNGState]:
    """A map's name (if it has one) and state from JSON: :meth:`TGNGState.to_json` output, or
    the service's JSON snapshot (``GET /v1/maps/{id}/snapshot``: node-link data with the
    learner state in ``graph.learner`` and the prototypes in ``nodes``).

    Only the state is read from a snapshot (its node-link edges are derived from it); the
    service checks the rest when it imports one.

    Raises
    ------
    tgng.exceptions.InvalidState
        If it is neither, or the state breaks an invariant.
    """
    from tgng.exceptions import InvalidState

    if isinstance(data, dict) and isinstance(data.get("graph"), dict):
        g = data["graph"]
        nodes = data.get("nodes")
        learner = g.get("learner")
        if not isinstance(learner, dict) or not isinstance(nodes, list):
            raise InvalidState("a snapshot has graph.learner and a node list")
        prototypes = [n.get("prototype") if isinstance(n, dict) else None for n in nodes]
        state = TGNGState.from_json(learner | {
            "nodes": prototypes, "params": g.get("params"), "sensor_dim": g.get("sensor_dim"),
            "motor_dim": g.get("motor_dim")})
        name = g.get("name")
        return (name if isinstance(name, str) else None), state
    return None, TGNGState.from_json(data)
