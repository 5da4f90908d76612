"""The learned map as an immutable graph: where the planner and the service read it."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import networkx as nx
import numpy as np
from numpy.typing import ArrayLike

from tgng._tgng_kernel import nearest as _nearest

if TYPE_CHECKING:
    from tgng.state import TGNGState

__all__ = ["SensorimotorGraph"]


def _unique_pairs(edges: np.ndarray) -> bool:
    """Whether no two rows of an (E, 2) int64 array join the same pair of nodes (either
    order): by one sorted int64 key per pair where the ids allow it (a tenth of the time of
    ``np.unique`` over rows), else by ``np.unique``."""
    if not len(edges):
        return True
    lo, hi = edges.min(axis=1), edges.max(axis=1)
    if lo.min() >= 0 and hi.max() < 2**31:
        keys = np.sort(lo * np.int64(2**31) + hi)
        return not bool((keys[1:] == keys[:-1]).any())
    pairs = np.stack([lo, hi], axis=1)
    return len(np.unique(pairs, axis=0)) == len(pairs)


@dataclass(frozen=True, eq=False)
class SensorimotorGraph:
    """Traversable directed edges of a TGNG map in compressed sparse row form.

    Attributes
    ----------
    nodes : ndarray, shape (N, d)
        Node prototypes.
    indptr : ndarray of int64, shape (N + 1,)
        Out-edges of node ``i`` are positions ``indptr[i]:indptr[i + 1]``.
    indices : ndarray of int64, shape (nnz,)
        Target node of each out-edge.
    motor : ndarray, shape (nnz, m)
        Mean motor vector of each out-edge.
    experience : ndarray, shape (nnz,)
        Its experience; always > 0 (an edge is traversable only where it was
        experienced in that direction).

    Arrays are read-only, so one graph can be shared by many threads.
    """

    nodes: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    motor: np.ndarray
    experience: np.ndarray

    def __post_init__(self) -> None:
        for name in ("nodes", "indptr", "indices", "motor", "experience"):
            getattr(self, name).setflags(write=False)

    @classmethod
    def from_edges(cls, nodes: ArrayLike, edges: ArrayLike, experience: ArrayLike,
                   motors: ArrayLike, *, min_share: float = 0.0) -> SensorimotorGraph:
        """Build from a learner's undirected edge table.

        Parameters
        ----------
        nodes : (N, d); edges : (E, 2) ``[u, v]``; experience : (E, 2)
            ``[exp_uv, exp_vu]``; motors : (E, 2, m) ``[mv_uv, mv_vu]``.
        min_share : float, default 0
            A directed edge ``u -> v`` is kept only if its experience is at least
            ``min_share`` times the largest experience among ``u``'s out-edges (the
            learner's ``min_share``); with 0, every edge with experience > 0.

        Raises
        ------
        ValueError
            If a pair of nodes has more than one row.
        """
        nodes = np.array(nodes, dtype=np.float64)
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        experience = np.asarray(experience, dtype=np.float64).reshape(-1, 2)
        motors = np.asarray(motors, dtype=np.float64)
        m = motors.shape[-1] if motors.ndim == 3 else 0
        if not _unique_pairs(edges):
            raise ValueError("edges must be unique: one row per pair of nodes")
        src = np.concatenate([edges[:, 0], edges[:, 1]])
        dst = np.concatenate([edges[:, 1], edges[:, 0]])
        exp = np.concatenate([experience[:, 0], experience[:, 1]])
        mv = (np.concatenate([motors[:, 0], motors[:, 1]]) if m
              else np.zeros((0, 2)))
        keep = exp > 0
        if min_share > 0 and keep.any():
            best = np.zeros(len(nodes))
            np.maximum.at(best, src, exp)
            keep &= exp >= min_share * best[src]
        src, dst, exp, mv = src[keep], dst[keep], exp[keep], mv[keep]
        order = np.lexsort((dst, src))  # by source, then target: deterministic rows
        src, dst, exp, mv = src[order], dst[order], exp[order], mv[order]
        indptr = np.zeros(len(nodes) + 1, dtype=np.int64)
        np.cumsum(np.bincount(src, minlength=len(nodes)), out=indptr[1:])
        return cls(nodes=nodes, indptr=indptr, indices=dst.copy(), motor=mv.copy(),
                   experience=exp.copy())

    @classmethod
    def from_state(cls, state: TGNGState) -> SensorimotorGraph:
        """Build from a learner state (:meth:`tgng.learner.TGNG.get_state`), with the
        learner's ``min_share``."""
        return cls.from_edges(state.nodes, state.edges, state.experience, state.motors,
                              min_share=float(state.params.get("min_share", 0.0)))

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return len(self.nodes)

    def nearest(self, x: ArrayLike) -> int:
        """The node whose prototype is nearest to reading ``x`` (Euclidean).

        The same winner rule as the learner's (a compiled scan of every node; the
        lowest index on an exact tie), so the controller and the service localise a
        reading exactly as learning did.

        Raises
        ------
        ValueError
            If the graph has no nodes or ``x`` has the wrong length.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.nodes.shape[1],) or not self.n_nodes:
            raise ValueError(f"need a reading of shape ({self.nodes.shape[1]},) and a node, "
                             f"got shape {x.shape} and {self.n_nodes} nodes")
        return int(_nearest(self.nodes, self.n_nodes, x)[0])

    @cached_property
    def sources(self) -> np.ndarray:
        """Source node of each out-edge, shape (nnz,) (computed once, read-only)."""
        src = np.repeat(np.arange(self.n_nodes), np.diff(self.indptr))
        src.setflags(write=False)
        return src

    @cached_property
    def motor_norm(self) -> np.ndarray:
        """Euclidean norm of each out-edge's motor vector, shape (nnz,) (computed once)."""
        norm: np.ndarray = np.linalg.norm(self.motor, axis=1)
        norm.setflags(write=False)
        return norm

    def out_edges(self, i: int) -> slice:
        """The positions of node ``i``'s out-edges in ``indices``/``motor``."""
        return slice(int(self.indptr[i]), int(self.indptr[i + 1]))

    def to_networkx(self) -> nx.DiGraph[int]:
        """A ``networkx.DiGraph``: node attribute ``prototype``; edge ``motor``, ``experience``."""
        g: nx.DiGraph[int] = nx.DiGraph()
        for i, w in enumerate(self.nodes):
            g.add_node(i, prototype=w.tolist())
        for s, t, mv, e in zip(self.sources, self.indices, self.motor, self.experience,
                               strict=True):
            g.add_edge(int(s), int(t), motor=mv.tolist(), experience=float(e))
        return g
