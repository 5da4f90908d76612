"""Immutable in-memory views of map versions (CSR graph + KD-tree), shared by all readers.

A reader asks the database for the map's committed version
(:class:`service.storage.store.VersionReader`: on SQLite a change counter, on PostgreSQL one
primary-key lookup) and uses the cached view if it is of that version; otherwise it builds one
from the rows of a single consistent read transaction. Views are never modified, only replaced,
so a reader can never see a half-applied ingest, and reading never waits for a writer.
"""

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from anyio import to_thread
from scipy.spatial import cKDTree
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.exceptions import MapNotFound
from service.storage import store
from tgng.graph import SensorimotorGraph
from tgng.state import TGNGState

# Localising one reading, a compiled scan of every node beats a KD-tree query (whose fixed cost
# per call is ~12 us) up to some thousands of nodes: `python benchmarks/localize.py` prints the
# crossover, 8000 nodes for 2- and 8-dimensional readings on the machine this was set on.
SCAN_MAX_NODES = 4096
# Localisations that take microseconds, and so may run on the event loop: a scan of at most this
# many values (nodes times sensor dimension), or a KD-tree query in at most this many dimensions
# (beyond, a KD-tree query tends to a scan of every node).
QUICK_SCAN_VALUES = 1 << 16
QUICK_TREE_DIMS = 8


@dataclass(frozen=True, eq=False)
class MapView:
    """One map version, read-only: the planner's graph, a KD-tree over prototypes, and a small
    cache of goal activations computed on this version."""

    map_id: int
    version: int
    sensor_dim: int
    motor_dim: int
    graph: SensorimotorGraph
    tree: cKDTree | None
    cache_size: int = 256
    # A key's entry is in the cache from the moment one thread starts computing it: the others
    # wait for that result instead of computing it again.
    _cache: OrderedDict[Hashable, Future[Any]] = field(default_factory=OrderedDict, repr=False)
    # The keys passed to seen(), the last cache_size of them.
    _seen: OrderedDict[Hashable, None] = field(default_factory=OrderedDict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def n_nodes(self) -> int:
        """How many nodes the map has."""
        return int(self.graph.nodes.shape[0])

    @property
    def quick_to_locate(self) -> bool:
        """Whether localising a reading takes microseconds (see :data:`QUICK_SCAN_VALUES`)."""
        if self.n_nodes <= SCAN_MAX_NODES:
            return self.n_nodes * self.sensor_dim <= QUICK_SCAN_VALUES
        return self.sensor_dim <= QUICK_TREE_DIMS

    def nearest(self, readings: list[list[float]]) -> list[int]:
        """The node nearest to each reading (of the map's sensor dimension; the map has nodes).

        Up to :data:`SCAN_MAX_NODES` nodes by the library's own scan (the learner's and the
        controller's winner rule, lowest index on a tie), beyond by the KD-tree (on an exact
        tie, any of the nearest).
        """
        if self.n_nodes <= SCAN_MAX_NODES:
            return [self.graph.nearest(x) for x in readings]
        assert self.tree is not None, "a view with nodes has a KD-tree (see build_view)"
        _, found = self.tree.query(np.array(readings, dtype=np.float64), k=1)
        nodes: list[int] = np.atleast_1d(found).tolist()
        return nodes

    def has(self, key: Hashable) -> bool:
        """Whether ``key``'s value is computed and cached (so :meth:`cached` will not wait)."""
        with self._lock:
            entry = self._cache.get(key)
        return entry is not None and entry.done()

    def seen(self, key: Hashable) -> bool:
        """Whether ``key`` was passed here before on this version (the last cache_size kept)."""
        with self._lock:
            if key in self._seen:
                self._seen.move_to_end(key)
                return True
            self._seen[key] = None
            while len(self._seen) > self.cache_size:
                self._seen.popitem(last=False)
            return False

    def cached(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        """``compute()`` once per key on this version, however many threads ask at once."""
        with self._lock:  # an LRU of cache_size entries, computed or being computed
            found = self._cache.get(key)
            owner = found is None
            if found is None:
                entry: Future[Any] = Future()
                self._cache[key] = entry
                while len(self._cache) > self.cache_size:
                    self._cache.popitem(last=False)
            else:
                entry = found
                self._cache.move_to_end(key)
        if not owner:
            return entry.result()
        try:
            value = compute()
        except BaseException as exc:  # not cached: the waiters get it, the next call retries
            with self._lock:
                if self._cache.get(key) is entry:
                    del self._cache[key]
            entry.set_exception(exc)
            raise
        entry.set_result(value)
        return value


# A cached goal field holds three arrays of a value per node and, once a plan walked it, two
# lists of Python ints: about this many bytes per node. The goal fields a view keeps take at
# most PLAN_CACHE_BYTES (at 96,000 nodes, 100 fields took a worker from 290 MB to 1,280 MB).
GOAL_FIELD_BYTES_PER_NODE = 104
PLAN_CACHE_BYTES = 256 << 20


def plan_cache_entries(cache_size: int, n_nodes: int) -> int:
    """How many goal fields a view of ``n_nodes`` nodes keeps: ``cache_size``, fewer where
    that many would pass :data:`PLAN_CACHE_BYTES` (but one, unless ``cache_size`` is 0)."""
    fit = PLAN_CACHE_BYTES // max(1, n_nodes * GOAL_FIELD_BYTES_PER_NODE)
    return min(cache_size, max(1, fit))


def build_view(map_id: int, version: int, state: TGNGState, cache_size: int = 256) -> MapView:
    """A view of one learner state."""
    graph = SensorimotorGraph.from_state(state)
    nodes = np.asarray(graph.nodes, dtype=np.float64)
    tree = cKDTree(nodes) if len(nodes) else None
    entries = plan_cache_entries(cache_size, len(nodes))
    return MapView(map_id, version, state.sensor_dim, state.motor_dim, graph, tree, entries)


class ViewCache:
    """The newest view of each map this process has seen, replaced atomically."""

    def __init__(
        self, reader: Engine, factory: sessionmaker[Session], cache_size: int = 256
    ) -> None:
        self.versions = store.VersionReader(reader)
        # A SQLite version check reads a local file in microseconds: do it on the event loop.
        # Over a network (PostgreSQL) it goes to the threadpool so the loop never waits on it.
        self.inline_io = reader.dialect.name == "sqlite"
        self._factory = factory
        self._cache_size = cache_size
        self._views: dict[int, MapView] = {}
        self._lock = threading.Lock()
        self._build_locks: dict[int, threading.Lock] = {}
        # The state of the version this process committed last, per map, until a view of it is
        # built (see publish).
        self._pending: dict[int, tuple[int, TGNGState]] = {}

    def _install(self, view: MapView) -> MapView:
        """Keep ``view`` unless a newer one is already there; return the one kept."""
        with self._lock:
            held = self._views.get(view.map_id)
            if held is not None and held.version >= view.version:
                return held
            self._views[view.map_id] = view
            return view

    def publish(self, map_id: int, version: int, state: TGNGState) -> None:
        """Keep the state of a version this process just committed: its view is built from it
        when a reader first asks, not here (a stream of ingests builds no view it never needs,
        and a view costs far more than the ingest of a batch on a large map)."""
        with self._lock:
            held = self._pending.get(map_id)
            if held is None or held[0] < version:
                self._pending[map_id] = (version, state)

    def evict(self, map_id: int) -> None:
        """Forget a (deleted) map."""
        with self._lock:
            self._views.pop(map_id, None)
            self._pending.pop(map_id, None)

    async def io(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a quick database call inline (SQLite) or in the threadpool (PostgreSQL)."""
        if self.inline_io:
            return fn(*args)
        return await to_thread.run_sync(fn, *args)

    async def get(self, map_id: int) -> MapView:
        """The view of the map's newest committed version (or :class:`MapNotFound`)."""
        version = await self.io(self.versions.read, map_id)
        if version is None:
            self.evict(map_id)
            raise MapNotFound(map_id)
        with self._lock:
            view = self._views.get(map_id)
        if view is not None and view.version >= version:
            return view
        return await to_thread.run_sync(self._rebuild, map_id, version)

    def _rebuild(self, map_id: int, version: int) -> MapView:
        """Load and install a view of at least ``version``, one rebuild per map at a time."""
        with self._lock:
            build_lock = self._build_locks.setdefault(map_id, threading.Lock())
        with build_lock:  # the others then find it done
            with self._lock:
                view = self._views.get(map_id)
            if view is not None and view.version >= version:
                return view
            return self._install(self._load(map_id, version))

    def _load(self, map_id: int, version: int = 0) -> MapView:
        """Build a view of at least ``version``: from the state this process published, if it
        is that new, else from the rows of one consistent read."""
        with self._lock:  # the view replaces it, or it is older than the database's version
            pending = self._pending.pop(map_id, None)
        if pending is not None and pending[0] >= version:
            return build_view(map_id, pending[0], pending[1], self._cache_size)
        row, state = store.read_map_state(self._factory, map_id)
        return build_view(map_id, row.version, state, self._cache_size)
