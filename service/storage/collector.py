"""The cyclic garbage collector paused around bulk work that builds millions of containers and
no cycles (parsing a large JSON body, :func:`service.domain.ingest.loads_strict`).

The collector runs whenever enough new containers (lists, dicts) have been allocated, and walks
them; for a document of millions of them it walks them again and again and finds nothing
(parsed JSON cannot hold a cycle): 60% of the parse of a 100 MB snapshot.
"""

import gc
import threading


class _CollectorPause:
    """The collector off while at least one thread is inside (re-entrant, and left off if it
    was off already)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._inside = 0
        self._resume = False

    def __enter__(self) -> None:
        with self._lock:
            if not self._inside:
                self._resume = gc.isenabled()
                gc.disable()
            self._inside += 1

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._inside -= 1
            if not self._inside and self._resume:
                gc.enable()


#: ``with paused:`` runs a block with the collector paused (one pause shared by all threads).
paused = _CollectorPause()
