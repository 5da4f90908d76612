"""The cyclic garbage collector paused around bulk work that builds millions of objects and no
cycles: parsing a large JSON body, fetching a large map's rows.

The collector runs whenever enough new containers (lists, dicts, tuples) have been allocated,
and walks them; for a document or a result set of millions of them it walks them again and
again and finds nothing (neither parsed JSON nor fetched rows can hold a cycle): 60% of the
parse of a 100 MB snapshot, a quarter of reading a 96k-node map's rows.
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
