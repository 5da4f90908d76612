"""The compiled TGNG learning loop (numba). See :class:`tgng.learner.TGNG` for the maths.

State lives in plain arrays owned by the estimator; :func:`learn` advances it over
a batch and stops early, returning the number of rows it consumed, when an array
is full (the estimator then grows the arrays and calls again). One call per row
or one call per batch gives bit-identical results: all state is in the arrays.

Arrays
------
W : (cap_nodes, d)       node prototypes (place-cell centres in sensor space)
adj, adj_edge : (cap_nodes, max_degree)   per node: neighbour ids and edge ids
degree : (cap_nodes,)    neighbours in use per node
ends : (cap_edges, 2)    the two nodes [u, v] of each undirected edge ([-1, -1]: removed)
eid : (cap_edges,)       stable id of each edge (ids are given in creation order, never reused)
exp : (cap_edges, 2)     experience exp_uv (traversals u -> v) and exp_vu
mv : (cap_edges, 2, m)   mean motor vector of u -> v and of v -> u
age : (cap_edges,)       steps since the edge last learned (GNG steps 4 and 8)
counts : int64[3]        [n_nodes, edge slots used (removed edges included), next edge id]
node_dirty, edge_dirty : uint8 (cap_nodes,), (cap_edges,)   flags since the estimator last
                         cleared them, what a store must write: a node's bit CHANGED where
                         it was added or moved, its bit AGED where its edges aged (it won a
                         step, or it is a neighbour of the winner under neighbour ageing or
                         of a failed move); an edge slot's 1 where it was added, learned,
                         halved or forgotten by a failed move, or removed (an edge not
                         flagged whose end is AGED changed at most its age: what a store
                         writes of it)

A node's neighbours are kept in edge-creation order (removal shifts, never swaps),
so the order of the learner's computations depends on the map alone.
scalars : float64[3]     [epsilon, median input change, number of changes] (the last two
                         for theta="auto" and stall > 0)
prev : int64[2]          [previous winner (-1: none), n_steps]
prev_x : (d,)            the previous input (needed by the trajectory mode)
"""

from __future__ import annotations

import math

import numba

from tgng._grid import grid_insert, grid_move, grid_nearest, nearest

__all__ = ["learn", "mam_update", "nearest", "FULL_NODES", "FULL_EDGES", "FULL_DEGREE",
           "FULL_INDEX"]

#: Return codes (besides the number of rows consumed): why a call stopped early.
FULL_NODES = 1
FULL_EDGES = 2
FULL_DEGREE = 3
FULL_INDEX = 4  # the winner-search grid needs building or rebuilding (see tgng._grid)

#: Bits of node_dirty.
CHANGED = 1
AGED = 2
#: The largest float64.
FLOAT_MAX = 1.7976931348623157e308


@numba.njit(cache=True, inline="always")
def _dist(W, i, x):
    s = 0.0
    for k in range(x.shape[0]):
        t = W[i, k] - x[k]
        s += t * t
    return math.sqrt(s)


@numba.njit(cache=True, inline="always")
def _find_edge(adj, adj_edge, degree, i, j):
    for k in range(degree[i]):
        if adj[i, k] == j:
            return adj_edge[i, k]
    return -1


@numba.njit(cache=True)
def _add_edge(counts, ends, eid, edge_dirty, adj, adj_edge, degree, i, j):
    e = counts[1]
    ends[e, 0] = i
    ends[e, 1] = j
    eid[e] = counts[2]
    counts[2] += 1
    edge_dirty[e] = 1
    adj[i, degree[i]] = j
    adj_edge[i, degree[i]] = e
    degree[i] += 1
    adj[j, degree[j]] = i
    adj_edge[j, degree[j]] = e
    degree[j] += 1
    counts[1] = e + 1
    return e


@numba.njit(cache=True)
def mam_update(exp, mv, e, side, motor, frac, beta_m):
    """Moyenne adaptive modifiée (eq. 2) of edge ``e`` in direction ``side`` (0: u->v).

    Below 1/beta_m updates it is the running mean of all motor vectors seen;
    after that, an exponential moving average with rate beta_m * frac. Both
    cases are the weighted mean (w * mv + frac * m) / (w + frac) with weight
    w = min(exp, 1/beta_m), so the two branches join without a jump.
    """
    e_ij = exp[e, side]
    first = e_ij < 1.0 / beta_m
    for k in range(motor.shape[0]):
        old, m = mv[e, side, k], motor[k]
        if first:
            # eq. 2, first case: mv <- (exp mv + m frac) / (exp + frac)
            v = (e_ij * old + m * frac) / (e_ij + frac)
        else:
            # eq. 2, second case: mv <- (mv + m beta_m frac) / (1 + beta_m frac)
            v = (old + m * beta_m * frac) / (1.0 + beta_m * frac)
        # A weighted mean lies between its two values; rounding could step one ulp past them
        # (74 motors of 1e150 averaged to 1.0000000000000002e150, beyond MAX_VALUE).
        mv[e, side, k] = min(max(v, min(old, m)), max(old, m))
    # exp counts the update fractions received.
    exp[e, side] = e_ij + frac


@numba.njit(cache=True)
def _update_directed(ends, exp, mv, age, edge_dirty, e, src, motor, frac, beta_m):
    side = 0 if ends[e, 0] == src else 1
    mam_update(exp, mv, e, side, motor, frac, beta_m)
    age[e] = 0.0  # GNG step 7: an edge that learned is young again
    edge_dirty[e] = 1


@numba.njit(cache=True)
def _remove_edge(ends, exp, edge_dirty, adj, adj_edge, degree, e):
    for side in range(2):
        i = ends[e, side]
        k = 0
        while adj_edge[i, k] != e:
            k += 1
        for q in range(k, degree[i] - 1):  # shift, keeping creation order
            adj[i, q] = adj[i, q + 1]
            adj_edge[i, q] = adj_edge[i, q + 1]
        degree[i] -= 1
        adj[i, degree[i]] = -1
        adj_edge[i, degree[i]] = -1
    ends[e, 0] = -1
    ends[e, 1] = -1
    exp[e, 0] = 0.0
    exp[e, 1] = 0.0
    edge_dirty[e] = 1


@numba.njit(cache=True)
def _age_edges(ends, exp, age, edge_dirty, adj, adj_edge, degree, s1, max_age, amount=1.0,
               skip=-1):
    """GNG steps 4 and 8: age node s1's edges by ``amount`` (but its edge to ``skip``);
    remove those older than max_age (never the edge to ``skip``, which did not age)."""
    for k in range(degree[s1]):
        if adj[s1, k] != skip:
            age[adj_edge[s1, k]] += amount
    k = 0
    while k < degree[s1]:
        e = adj_edge[s1, k]
        if age[e] > max_age and adj[s1, k] != skip:
            _remove_edge(ends, exp, edge_dirty, adj, adj_edge, degree, e)
        else:
            k += 1


@numba.njit(cache=True)
def _age_neighbours(ends, exp, age, edge_dirty, node_dirty, adj, adj_edge, degree, u,
                    max_age, amount, cand):
    """Age the edges of each neighbour of node ``u`` by ``amount`` (but their edges to
    ``u``, which are left as they are), removing those older than max_age; an edge
    between two neighbours ages by ``amount`` for each. ``cand`` is scratch of length
    >= degree[u]."""
    nn = degree[u]
    for k in range(nn):
        cand[k] = adj[u, k]  # ageing a neighbour removes none of u's edges: u is skipped
    for k in range(nn):
        _age_edges(ends, exp, age, edge_dirty, adj, adj_edge, degree, cand[k], max_age,
                   amount, u)
        node_dirty[cand[k]] |= AGED


#: Gain of the running median of the input change (theta="auto", stall): the n-th change
#: moves log m by MEDIAN_RATE / n towards itself. This Robbins-Monro recursion converges to
#: the median for any gain > 0, and at the 1/sqrt(n) rate when 2 MEDIAN_RATE f > 1/2, f the
#: density of log |dx| at the median; the change streams measured (x,y with noise, distance
#: sensors) have f of about 0.7 to 1.9 per unit of log, so 2 * 0.5 * f >= 0.7.
MEDIAN_RATE = 0.5

#: cos 45 degrees: a failed motor counts against the out-edges whose motor vector points
#: within 45 degrees of it.
BLOCKED_COS = math.sqrt(0.5)
#: A failed move halves the experience of each direction it contradicts (below one
#: traversal, the direction is forgotten): one push is evidence against the direction,
#: not proof, as a node's cell near a wall may hold readings the motor leads on from.
BLOCKED_KEEP = 0.5


@numba.njit(cache=True)
def _forget_blocked(ends, exp, mv, age, edge_dirty, node_dirty, adj, adj_edge, degree, u,
                    motor, max_age, cand, stood):
    """A failed move from node ``u`` (the ``stall`` rule).

    The motor ``motor`` was executed at ``u`` and failed (the input did not change, or the
    robot said so), so the out-edges of ``u`` whose mean motor vector points the same way
    (cosine >= BLOCKED_COS) are contradicted: their experience in that direction is halved
    (exp_uv <- BLOCKED_KEEP exp_uv), and a direction left with less than one traversal is
    forgotten (exp_uv <- 0, mv_uv <- 0), so that the planner stops using it and the next
    real traversal starts its average afresh (eq. 2, first case). The other direction and
    the edge itself are kept.

    If the input confirms that the robot stood still (``stood``: it changed by less than
    ``stall`` times the median), the robot is at ``u``'s cell, and the wall is next to
    ``u``'s neighbours too, whose cells it may have cut down to slivers that seldom win:
    each neighbour's edges (but those to ``u``) age by one, as if it had won a step without
    taking them (GNG step 4), so that an edge through the wall between such slivers ages out
    with the failed pushes of the robot beside them. A failure only the robot reports (its
    reading moved: a slide along the wall, or noise) does not age them: with noisy readings
    ``u`` is only one of the nodes round the robot, and ageing the neighbours of the wrong
    node removes edges the robot still takes. ``cand`` is scratch of length >= degree[u].
    """
    norm_m = 0.0
    for k in range(motor.shape[0]):
        norm_m += motor[k] * motor[k]
    norm_m = math.sqrt(norm_m)
    for q in range(degree[u]):
        e = adj_edge[u, q]
        side = 0 if ends[e, 0] == u else 1
        if exp[e, side] <= 0.0:
            continue
        dot = 0.0
        norm_e = 0.0
        for k in range(motor.shape[0]):
            dot += mv[e, side, k] * motor[k]
            norm_e += mv[e, side, k] * mv[e, side, k]
        if norm_e > 0.0 and dot >= BLOCKED_COS * math.sqrt(norm_e) * norm_m:
            exp[e, side] *= BLOCKED_KEEP
            if exp[e, side] < 1.0:
                exp[e, side] = 0.0
                for k in range(motor.shape[0]):
                    mv[e, side, k] = 0.0
            edge_dirty[e] = 1
    if stood:
        _age_neighbours(ends, exp, age, edge_dirty, node_dirty, adj, adj_edge, degree, u,
                        max_age, 1.0, cand)


@numba.njit(cache=True)
def learn(X, M, R, F, start, theta, auto_kappa, delta, beta_m, trajectory, max_age,
          age_transitions, adapt, stall, neighbour_ageing,
          W, adj, adj_edge, degree, ends, eid, exp, mv, age, counts, scalars, prev, prev_x,
          node_dirty, edge_dirty, cand, delta_d,
          index_min, h, gnext, gcell, hkeys, hhead, gint):
    """Learn rows ``start..`` of (X, M, R, F); return (rows consumed, stop code).

    ``theta`` is the insertion threshold; if ``auto_kappa`` > 0 the threshold is
    instead ``auto_kappa`` times the running median of the change of sensory input
    between consecutive readings (theta="auto"; steps without change are left out).
    Edges older than ``max_age`` are removed (inf: never); an edge ages by one each
    step its node wins, or with ``age_transitions`` only on the steps where the winner
    changes; with ``neighbour_ageing`` > 0 the edges of the winner's neighbours age by
    that much on the same steps (not their edges to the winner). ``adapt`` > 0 moves the
    winner's prototype that fraction of the way to the input (GNG step 6, the winner
    only). ``stall`` > 0 marks a step whose input changed by less than ``stall`` times the
    running median change, under a non-zero motor, as a failed move
    (:func:`_forget_blocked`), as is a row that ``F`` marks (a failed move the robot
    reports; not on a reset row, without a motor or with ``stall`` 0); such steps are left
    out of the median, age no edge of the winner (the motor did not take the robot where it
    led) and teach no edge, and only those whose input stood still (the ``stall`` test; not
    before the median exists) age the edges of the winner's neighbours.
    ``cand``/``delta_d`` are scratch buffers of length max_degree + 2.

    From ``index_min`` nodes on (0: never) the winner search uses the grid of
    :mod:`tgng._grid` (``h``, ``gnext`` ... ``gint``), which finds exactly the scan's
    winner; the call returns ``FULL_INDEX`` at the start of a row when the grid must be
    built or rebuilt (it is off, or the nodes doubled since it was built).
    """
    n_rows = X.shape[0]
    cap_nodes = W.shape[0]
    t = start
    while t < n_rows:
        x = X[t]
        n = counts[0]
        first = n == 0
        reset = R[t] or prev[0] < 0
        # Room check up front so that a row is applied whole or not at all:
        # a row adds at most one node and two edges touching at most two nodes.
        if n >= cap_nodes:
            return t - start, FULL_NODES
        if counts[1] + 2 > ends.shape[0]:
            return t - start, FULL_EDGES
        # gint = [nodes at the last build, cells, active, the last build failed]
        if index_min > 0 and n >= index_min and (
                n >= 2 * gint[0] or (gint[2] == 0 and gint[3] == 0)):
            return t - start, FULL_INDEX
        if first:
            # Step 1 (changed): the map starts with one node at the first input.
            for k in range(x.shape[0]):
                W[0, k] = x[k]
            counts[0] = 1
            node_dirty[0] |= CHANGED
            prev[0] = 0
            prev[1] += 1
            for k in range(x.shape[0]):
                prev_x[k] = x[k]
            t += 1
            continue
        # Step 3, first winner: the node nearest to the current input.
        if gint[2] == 1:
            s1, d = grid_nearest(W, n, x, h, gnext, hkeys, hhead)
        else:
            s1, d = nearest(W, n, x)
        s2 = prev[0]  # Step 3, second winner: the previous iteration's nearest node.
        if degree[s1] + 2 > adj.shape[1] or (s2 >= 0 and degree[s2] + 2 > adj.shape[1]):
            return t - start, FULL_DEGREE
        # theta="auto": the threshold follows the median change of input per step,
        # which the large jumps (teleports, a distance ray passing a corner) do not move:
        # they are a minority of steps, whatever their size.
        th = theta
        blocked = False
        stood = False  # the input confirms a failed move: the robot stood still
        push = 0.0  # |motor|^2, where the failed-move rule is on
        if stall > 0.0 and not reset:
            for k in range(M.shape[1]):
                push += M[t, k] * M[t, k]
            # A failed move the robot reports (a bumper, a slide along a wall), whatever the
            # input did: the motor pushed and was not (all) executed.
            blocked = F[t] and push > 0.0
        if (auto_kappa > 0.0 or stall > 0.0) and not reset:
            step = 0.0
            for k in range(x.shape[0]):
                u = x[k] - prev_x[k]
                step += u * u
            if stall > 0.0 and scalars[2] > 0.0:
                # A failed move: the motor pushed, the input (almost) did not change.
                stood = push > 0.0 and math.sqrt(step) < stall * scalars[1]
                blocked = blocked or stood
            if step > 0.0 and not blocked:
                # Running median m of |dx| over the steps that change, by stochastic
                # approximation (Robbins-Monro) in log space:
                #   log m <- log m + MEDIAN_RATE sign(log |dx| - log m) / n.
                scalars[2] += 1.0
                change = math.sqrt(step)
                if scalars[2] == 1.0:
                    scalars[1] = change
                elif change > scalars[1]:
                    scalars[1] *= math.exp(MEDIAN_RATE / scalars[2])
                elif change < scalars[1]:
                    scalars[1] *= math.exp(-MEDIAN_RATE / scalars[2])
        if auto_kappa > 0.0:
            th = auto_kappa * scalars[1]
        # eq. 1: eps <- eps + delta (d - eps)
        scalars[0] += delta * (d - scalars[0])
        if th > 0.0 and scalars[0] > th:
            # Insertion: a node at the current input, connected to the nearest node.
            r = n
            for k in range(x.shape[0]):
                W[r, k] = x[k]
            counts[0] = n + 1
            node_dirty[r] |= CHANGED
            if gint[2] == 1 and not grid_insert(W, r, h, gnext, gcell, hkeys, hhead, gint):
                gint[2] = 0  # off until rebuilt: the scan serves meanwhile
            _add_edge(counts, ends, eid, edge_dirty, adj, adj_edge, degree, r, s1)
            s1 = r
            d = 0.0
            scalars[0] = 0.0  # the error is spent on the new node
        elif adapt > 0.0:
            # GNG step 6, the winner only: w_s1 <- w_s1 + adapt (x - w_s1)
            for k in range(x.shape[0]):
                W[s1, k] += adapt * (x[k] - W[s1, k])
            node_dirty[s1] |= CHANGED
            if gint[2] == 1 and not grid_move(W, s1, h, gnext, gcell, hkeys, hhead, gint):
                gint[2] = 0
        # GNG step 4, ageing: not on a failed move, whose motor did not take the robot on
        if not reset and not blocked and (s1 != s2 or not age_transitions):
            _age_edges(ends, exp, age, edge_dirty, adj, adj_edge, degree, s1, max_age)
            node_dirty[s1] |= AGED  # every edge of s1 changed: one flag, not one per edge
            if neighbour_ageing > 0.0:
                # Neighbour ageing: the robot is next to each of the winner's neighbours u
                # and took none of their edges, so those age too, by nu = neighbour_ageing
                # (u's edge to the winner has aged once already, above; an edge between two
                # neighbours ages by nu for each):  age_e <- age_e + nu  for every edge
                # e = (u, v) of every neighbour u of s1, v != s1. An edge then ages with
                # the traffic around its ends, not only with their own wins: a node whose
                # cell a new wall cut down to a sliver seldom wins (at most 17 times in the
                # 20,000 steps after the change, teleport seed 0), so its edges through the
                # wall, aged only on those wins, outlive the change; the nodes next to it, on
                # either side of the wall, win all the time.
                _age_neighbours(ends, exp, age, edge_dirty, node_dirty, adj, adj_edge, degree,
                                s1, max_age, neighbour_ageing, cand)
        if blocked and s2 >= 0:
            _forget_blocked(ends, exp, mv, age, edge_dirty, node_dirty, adj, adj_edge, degree,
                            s2, M[t], max_age, cand, stood)
        if not reset and s1 != s2 and not blocked:  # a failed move teaches no edge
            motor = M[t]
            if not trajectory:
                # Step 7 (changed): strengthen the edge previous winner -> winner.
                e = _find_edge(adj, adj_edge, degree, s2, s1)
                if e < 0:
                    e = _add_edge(counts, ends, eid, edge_dirty, adj, adj_edge, degree, s2, s1)
                _update_directed(ends, exp, mv, age, edge_dirty, e, s2, motor, 1.0, beta_m)
            else:
                _associate_trajectory(x, prev_x, s1, s2, motor, beta_m, th, W, adj,
                                      adj_edge, degree, ends, eid, exp, mv, age, edge_dirty,
                                      counts, cand, delta_d)
        prev[0] = s1
        prev[1] += 1
        for k in range(x.shape[0]):
            prev_x[k] = x[k]
        t += 1
    return t - start, 0


@numba.njit(cache=True)
def _associate_trajectory(x, prev_x, s1, s2, motor, beta_m, sigma, W, adj, adj_edge, degree,
                          ends, eid, exp, mv, age, edge_dirty, counts, cand, delta_d):
    """Update all edges from nodes the robot left to nodes it approached (section II-B).

    Candidates are the winner s1, its neighbours, and the previous winner s2. Node
    n's activity is a Gaussian of its distance to the input,
    a_n(x) = exp(-|x - w_n|^2 / (2 sigma^2)), sigma the insertion threshold theta;
    its change is Delta_n = a_n(x_{t-1}) - a_n(x_t): it was left (activity
    decreased) if Delta_n > 0 and approached if Delta_n < 0. Each edge a -> b with
    a left and b approached gets the share frac_ab = Delta_a (-Delta_b) / sum of
    such products ("based on the extent the previous node's activity decreased and
    the current node's activity increased"), the winner pair s2 -> s1 included (its
    edge is created if missing). A node far from both readings (such as the other
    side of a teleporter) has activity near 0 at both and gets no share; with raw
    distances it changed by about a step and took a share. If no pair has a positive
    share
    the winner edge gets the full update.
    """
    nc = 0
    cand[nc] = s1
    nc += 1
    for k in range(degree[s1]):
        cand[nc] = adj[s1, k]
        nc += 1
    has_s2 = False
    for k in range(nc):
        if cand[k] == s2:
            has_s2 = True
    if not has_s2:
        cand[nc] = s2
        nc += 1
    # 1 / (2 sigma^2), bounded: where 2 sigma^2 underflows to 0 or its inverse overflows
    # (sigma below about 1e-154), the largest float, so that a node at distance 0 keeps
    # activity 1 (0 * inf would be NaN) and one farther away gets 0, as in the limit.
    var2 = 2.0 * sigma * sigma
    inv = 0.0 if sigma <= 0.0 else (min(1.0 / var2, FLOAT_MAX) if var2 > 0.0 else FLOAT_MAX)
    for k in range(nc):
        d_now = _dist(W, cand[k], x)
        d_before = _dist(W, cand[k], prev_x)
        delta_d[k] = math.exp(-d_before * d_before * inv) - math.exp(-d_now * d_now * inv)
    total = _share_pairs(cand, nc, delta_d, s1, s2, 0.0, motor, beta_m, adj, adj_edge, degree,
                         ends, eid, exp, mv, age, edge_dirty, counts)
    if total <= 0.0:
        e = _find_edge(adj, adj_edge, degree, s2, s1)
        if e < 0:
            e = _add_edge(counts, ends, eid, edge_dirty, adj, adj_edge, degree, s2, s1)
        _update_directed(ends, exp, mv, age, edge_dirty, e, s2, motor, 1.0, beta_m)
        return
    _share_pairs(cand, nc, delta_d, s1, s2, total, motor, beta_m, adj, adj_edge, degree,
                 ends, eid, exp, mv, age, edge_dirty, counts)


@numba.njit(cache=True)
def _share_pairs(cand, nc, delta_d, s1, s2, total, motor, beta_m, adj, adj_edge, degree,
                 ends, eid, exp, mv, age, edge_dirty, counts):
    """Sum the weights Delta_a (-Delta_b) of the pairs a -> b to update (total = 0), or
    update each with frac = weight / total (total > 0); returns the sum.

    A pair is an existing edge between a left node a and an approached node b, or the
    winner pair s2 -> s1, whose edge is created when it is first updated.
    """
    weight_sum = 0.0
    for ia in range(nc):
        if delta_d[ia] <= 0.0:
            continue
        a = cand[ia]
        for ib in range(nc):
            if delta_d[ib] >= 0.0:
                continue
            b = cand[ib]
            e = _find_edge(adj, adj_edge, degree, a, b)
            winners = a == s2 and b == s1
            if e < 0 and not winners:
                continue
            w = delta_d[ia] * -delta_d[ib]
            if w <= 0.0:  # two tiny activity changes whose product underflows: no share
                continue
            weight_sum += w
            if total > 0.0:
                if e < 0:
                    e = _add_edge(counts, ends, eid, edge_dirty, adj, adj_edge, degree, a, b)
                _update_directed(ends, exp, mv, age, edge_dirty, e, a, motor, w / total, beta_m)
    return weight_sum
