"""An exact nearest-node index for the learner's winner search (numba): a uniform grid over the
first two sensor dimensions.

Every learning step looks for the node nearest to the reading; a scan of every node costs
O(N) per step, which dominates learning once a map has thousands of nodes. The grid hashes each
node by the cell of its first two coordinates; a query visits rings of cells around the
reading's cell, nearest first, and stops once every unvisited cell is farther away (in those two
coordinates, a lower bound on the full Euclidean distance) than the best node found. The answer
is exactly the scan's (:func:`nearest`): the same squared distances summed in
the same order, the lowest index on an exact tie. When a query would visit more cells than
there are nodes it scans instead.

Arrays (owned by the estimator, rebuilt whenever it likes: nothing here is learner state):

gnext : (cap_nodes,) int64     next node in the same cell (-1: last)
gcell : (cap_nodes, 2) int64   the cell of each indexed node
hkeys : (H, 2) int64           cell coordinates of each hash slot
hhead : (H,) int64             first node of the slot's cell (-1: empty slot); H a power of two
gint : int64[4]                [nodes at the last build, cells used, active (1/0), unused]
h : float                      cell side, in sensor units
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: Largest cell coordinate the grid accepts; a reading farther out is searched by the scan.
MAX_CELL = 2**40


@numba.njit(cache=True, inline="always")
def _slot(hkeys, hhead, cx, cy):
    """The hash slot of cell (cx, cy): the one holding it, or the empty one it would take."""
    mask = hhead.shape[0] - 1
    k = ((cx * 73856093) ^ (cy * 19349663)) & mask
    # A slot is taken while its head is not -1 (-2: a cell left empty by grid_move).
    while hhead[k] != -1 and (hkeys[k, 0] != cx or hkeys[k, 1] != cy):
        k = (k + 1) & mask
    return k


@numba.njit(cache=True, inline="always")
def _cell(v, h):
    """The cell coordinate of value v, or MAX_CELL + 1 if it is out of the grid's range."""
    c = v / h
    if not (-MAX_CELL < c < MAX_CELL):
        return MAX_CELL + 1
    return math.floor(c)


@numba.njit(cache=True)
def grid_insert(W, i, h, gnext, gcell, hkeys, hhead, gint):
    """Index node ``i``; False (and nothing changed) if it is out of range or the table full."""
    cx = _cell(W[i, 0], h)
    cy = _cell(W[i, 1], h)
    if cx > MAX_CELL or cy > MAX_CELL:
        return False
    k = _slot(hkeys, hhead, cx, cy)
    if hhead[k] == -1:  # a new cell
        if 2 * (gint[1] + 1) > hhead.shape[0]:
            return False
        gint[1] += 1
        hkeys[k, 0] = cx
        hkeys[k, 1] = cy
    gnext[i] = max(hhead[k], -1)  # -2 (an emptied cell of these coordinates) ends the list
    hhead[k] = i
    gcell[i, 0] = cx
    gcell[i, 1] = cy
    return True


@numba.njit(cache=True)
def grid_build(W, n, h, gnext, gcell, hkeys, hhead, gint):
    """Index nodes 0..n-1 from scratch; False if one is out of range (the grid is then off)."""
    hhead[:] = -1
    gint[0] = n
    gint[1] = 0
    gint[2] = 0
    for i in range(n):
        if not grid_insert(W, i, h, gnext, gcell, hkeys, hhead, gint):
            return False
    gint[2] = 1
    return True


@numba.njit(cache=True)
def grid_move(W, i, h, gnext, gcell, hkeys, hhead, gint):
    """Re-index node ``i`` after its prototype moved; False if that failed (grid then off)."""
    cx = _cell(W[i, 0], h)
    cy = _cell(W[i, 1], h)
    if cx == gcell[i, 0] and cy == gcell[i, 1]:
        return True
    k = _slot(hkeys, hhead, gcell[i, 0], gcell[i, 1])
    # Unlink i from its old cell's list (an emptied cell keeps its slot: probing stays valid).
    j = hhead[k]
    if j == i:
        hhead[k] = gnext[i]
        if hhead[k] < 0:
            hhead[k] = -2  # tombstone: empty cell, slot still taken
    else:
        while gnext[j] != i:
            j = gnext[j]
        gnext[j] = gnext[i]
    return grid_insert(W, i, h, gnext, gcell, hkeys, hhead, gint)


@numba.njit(cache=True)
def nearest(W, n, x):
    """Index and Euclidean distance of the node nearest to ``x`` among the first ``n``: a scan
    of every node, the lowest index on an exact tie."""
    best = -1
    best_s = np.inf
    d = x.shape[0]
    for i in range(n):
        s = 0.0
        for k in range(d):
            t = W[i, k] - x[k]
            s += t * t
        if s < best_s:
            best_s = s
            best = i
    return best, math.sqrt(best_s)


@numba.njit(cache=True)
def grid_nearest(W, n, x, h, gnext, hkeys, hhead):
    """Index and Euclidean distance of the node nearest to ``x`` among the first ``n``
    (all indexed), exactly as :func:`nearest` finds it."""
    d = x.shape[0]
    cx = _cell(x[0], h)
    cy = _cell(x[1], h)
    if cx > MAX_CELL or cy > MAX_CELL:
        return nearest(W, n, x)
    best = -1
    best_s = np.inf
    probes = 0
    r = 0
    while True:
        # The cells of ring r: those at Chebyshev distance r from the reading's cell.
        for a in range(-r, r + 1):
            for b in range(-r, r + 1):
                if max(abs(a), abs(b)) != r:
                    continue
                probes += 1
                k = _slot(hkeys, hhead, cx + a, cy + b)
                j = hhead[k]
                while j >= 0:
                    s = 0.0
                    for q in range(d):
                        t = W[j, q] - x[q]
                        s += t * t
                    if s < best_s or (s == best_s and j < best):
                        best_s = s
                        best = j
                    j = gnext[j]
        # Every cell outside rings 0..r is at least lb away in the first two coordinates.
        lb = min(x[0] - (cx - r) * h, (cx + r + 1) * h - x[0],
                 x[1] - (cy - r) * h, (cy + r + 1) * h - x[1])
        # Stop only when that is strictly farther than the best (with a margin for rounding),
        # so a node at the same distance with a lower index cannot be left unvisited.
        if best >= 0 and lb > 0.0 and lb * lb > best_s * (1.0 + 1e-9) + 1e-300:
            return best, math.sqrt(best_s)
        r += 1
        if probes + 8 * r > n:  # the next ring would cost more than a scan
            return nearest(W, n, x)
