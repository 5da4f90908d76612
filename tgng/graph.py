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


def directed_edges(n_nodes: int, edges: np.ndarray, experience: np.ndarray,
                   motors: np.ndarray, min_share: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    r"""The traversable directed edges of an undirected edge table, by source then target.

    Parameters
    ----------
    n_nodes : int
    edges : (E, 2) int64 ``[u, v]``, unique pairs; experience : (E, 2) ``[exp_uv, exp_vu]``;
    motors : (E, 2, m) ``[mv_uv, mv_vu]`` (any shape with E = 0).
    min_share : float, default 0
        A direction ``u -> v`` is kept if :math:`exp_{uv} > 0` and its share
        :math:`s_{uv} = exp_{uv} / \max_w exp_{uw}` is at least ``min_share``.

    Returns
    -------
    src, dst, exp, motor, share
        One row per kept direction, ordered by ``(src, dst)``; ``share`` is :math:`s_{uv}`
        of each, or None when ``min_share`` is 0 (the caller computes it if it needs it).
    """
    e = len(edges)
    src = edges.T.ravel()  # u -> v for every edge, then v -> u
    dst = edges[:, ::-1].T.ravel()
    exp = experience.T.ravel()
    keep = exp > 0
    share = None
    if min_share > 0 and keep.any():
        best = _best(n_nodes, src, exp)
        share = exp / np.where(keep, best, 1.0)  # s_uv; only read where exp > 0
        keep &= exp >= min_share * best
    pos = np.flatnonzero(keep)
    # Pairs are unique, so one int64 key per direction sorts as lexsort((dst, src)) does.
    pos = pos[np.argsort(src[pos] * np.int64(n_nodes) + dst[pos])]
    # Direction p is edge p's forward half (p < E) or edge p - E's backward one.
    halves = (motors.reshape(2 * e, motors.shape[-1]) if motors.ndim == 3
              else np.zeros((0, 2)))
    motor = halves[np.where(pos < e, 2 * pos, 2 * (pos - e) + 1)]
    return src[pos], dst[pos], exp[pos], motor, None if share is None else share[pos]


def _best(n_nodes: int, src: np.ndarray, exp: np.ndarray) -> np.ndarray:
    r""":math:`\max_w exp_{uw}` of each direction's source ``u``."""
    best = np.zeros(n_nodes)
    np.maximum.at(best, src, exp)
    out: np.ndarray = best[src]
    return out


@dataclass(frozen=True, eq=False)
class SensorimotorGraph:
    r"""Traversable directed edges of a TGNG map in compressed sparse row form.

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
    confidence : ndarray, shape (nnz,), or None
        :math:`\kappa_{ij} \in (0, 1]`, the factor by which each out-edge's propagation
        rate is lowered at planning (:func:`tgng.planner.propagation_factors`); None: 1 for
        every edge (the paper).

    Arrays are read-only, so one graph can be shared by many threads.
    """

    nodes: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    motor: np.ndarray
    experience: np.ndarray
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("nodes", "indptr", "indices", "motor", "experience", "confidence"):
            array = getattr(self, name)
            if array is not None:
                array.setflags(write=False)

    @classmethod
    def from_edges(cls, nodes: ArrayLike, edges: ArrayLike, experience: ArrayLike,
                   motors: ArrayLike, *, min_share: float = 0.0, confidence: float = 0.0,
                   confidence_share: float = 0.7) -> SensorimotorGraph:
        r"""Build from a learner's undirected edge table.

        The share of a directed edge ``u -> v`` is :math:`s_{uv} = exp_{uv} / \max_w exp_{uw}`,
        its experience over the largest experience among ``u``'s out-edges.

        Parameters
        ----------
        nodes : (N, d); edges : (E, 2) ``[u, v]``; experience : (E, 2)
            ``[exp_uv, exp_vu]``; motors : (E, 2, m) ``[mv_uv, mv_vu]``.
        min_share : float, default 0
            A directed edge ``u -> v`` is kept only if :math:`s_{uv} \ge` ``min_share``
            (the learner's ``min_share``); with 0, every edge with experience > 0.
        confidence, confidence_share : float, default 0 and 0.7
            :math:`c` and :math:`s_0` of the edge confidence
            :math:`\kappa_{uv} = \min(1, s_{uv} / s_0)^c` (the learner's parameters of
            the same names); with :math:`c = 0` the graph has no ``confidence`` array.

        Raises
        ------
        ValueError
            If a pair of nodes has more than one row, or ``confidence`` is not a number
            >= 0 or ``confidence_share`` not in (0, 1].
        """
        if not confidence >= 0 or not 0 < confidence_share <= 1:  # NaN fails both
            raise ValueError(f"confidence must be >= 0 and confidence_share in (0, 1], got "
                             f"{confidence!r} and {confidence_share!r}")
        nodes = np.array(nodes, dtype=np.float64)
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        experience = np.asarray(experience, dtype=np.float64).reshape(-1, 2)
        motors = np.asarray(motors, dtype=np.float64)
        if not _unique_pairs(edges):
            raise ValueError("edges must be unique: one row per pair of nodes")
        src, dst, exp, mv, share = directed_edges(len(nodes), edges, experience, motors,
                                                  min_share)
        kappa = None
        if confidence > 0:
            if share is None:  # every kept exp is > 0
                share = exp / _best(len(nodes), src, exp)
            # kappa_uv = min(1, s_uv / s_0)^c, in (0, 1] since s_uv > 0 where exp_uv > 0;
            # bounded below by the least positive float, so that -log kappa stays finite
            # (min(s, s_0) / s_0 is min(1, s / s_0) without overflow for a tiny s_0)
            capped = np.minimum(share, confidence_share) / confidence_share
            kappa = np.maximum(capped ** confidence, np.finfo(np.float64).smallest_subnormal)
        indptr = np.zeros(len(nodes) + 1, dtype=np.int64)
        np.cumsum(np.bincount(src, minlength=len(nodes)), out=indptr[1:])
        return cls(nodes=nodes, indptr=indptr, indices=dst.copy(), motor=mv.copy(),
                   experience=exp.copy(), confidence=kappa)

    @classmethod
    def from_state(cls, state: TGNGState) -> SensorimotorGraph:
        """Build from a learner state (:meth:`tgng.learner.TGNG.get_state`), with the
        learner's ``min_share``, ``confidence`` and ``confidence_share``."""
        p = state.learner_params()
        return cls.from_edges(state.nodes, state.edges, state.experience, state.motors,
                              min_share=float(p["min_share"]), confidence=float(p["confidence"]),
                              confidence_share=float(p["confidence_share"]))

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
