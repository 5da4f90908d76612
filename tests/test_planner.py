"""Activity propagation (eq. 3), its exact Dijkstra equivalent, constraints and plans."""

import math

import numpy as np
import pytest

from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import (
    MIN_ACTIVATION,
    Constraints,
    NodeNotFound,
    NoPath,
    goal_activation,
    goal_field,
    plan,
    propagate_activity,
    propagation_factors,
)
from tgng.world import explore


def graph_from(n, directed_edges, dim=2):
    """A graph with nodes on the x axis and the given (i, j, motor) edges."""
    nodes = np.column_stack([np.arange(n, dtype=float), np.zeros(n)])[:, :dim]
    edges, exp, mv = [], [], []
    for i, j, m in directed_edges:
        edges.append([i, j])
        exp.append([1.0, 0.0])
        mv.append([m, [0.0] * len(m)])
    return SensorimotorGraph.from_edges(nodes, np.array(edges).reshape(-1, 2),
                                        np.array(exp).reshape(-1, 2),
                                        np.array(mv, dtype=float).reshape(-1, 2, len(m)))


CHAIN = [(0, 1, [1.0, 0.0]), (1, 2, [1.0, 0.0])]


def test_chain_activation_is_gamma_to_the_hops():
    g = graph_from(3, CHAIN)
    assert np.allclose(goal_activation(g, 2, gamma=0.9), [0.81, 0.9, 1.0])
    # edges are traversable only in the experienced direction
    assert np.allclose(goal_activation(g, 0, gamma=0.9), [1.0, 0.0, 0.0])


def test_direction_penalty_example_of_section_3d():
    # 70 % of the movement in +x, a .25 penalty on +x: gamma * ((1 - .25) * .7 + .3) = .825 gamma
    g = graph_from(2, [(0, 1, [0.7, 0.3])])
    f = propagation_factors(g, Constraints({"+x": 0.25}), gamma=0.9)
    assert f == pytest.approx([0.825 * 0.9])
    # several penalised directions combine: .7 share of +x at .25, .3 share of +y at .5
    f2 = propagation_factors(g, Constraints({"+x": 0.25, "+1": 0.5}), gamma=0.9)
    assert f2 == pytest.approx([0.9 * (1 - 0.25 * 0.7 - 0.5 * 0.3)])
    # a penalty on a direction the edge does not move in changes nothing
    assert propagation_factors(g, Constraints({"-x": 1.0}), gamma=0.9) == pytest.approx([0.9])


def test_effort_is_charged_per_unit_of_motor_norm():
    # edge 0 -> 1 moves 2 blocks (norm 2), edge 1 -> 2 half a block (norm .5)
    g = graph_from(3, [(0, 1, [1.2, 1.6]), (1, 2, [0.0, -0.5])])
    a = goal_activation(g, 2, Constraints(effort=0.1), gamma=0.9)
    a1 = 0.9 * 1.0 - 0.1 * 0.5  # a_i = gamma a_j - e ||mv_ij||
    assert a == pytest.approx([0.9 * a1 - 0.1 * 2.0, a1, 1.0], abs=1e-12)
    # an effort larger than what an edge keeps clips the activation at 0
    assert goal_activation(g, 2, Constraints(effort=1.0), gamma=0.9) == pytest.approx(
        [0.0, 0.4, 1.0], abs=1e-12)


# Route A, 0 -> 1 -> 4: two hops of norm 3. Route B, 0 -> 2 -> 3 -> 4: three hops of norm 1.
TWO_ROUTES = [(0, 1, [1.8, 2.4]), (1, 4, [3.0, 0.0]),
              (0, 2, [0.6, 0.8]), (2, 3, [0.0, 1.0]), (3, 4, [1.0, 0.0])]


def test_effort_per_norm_and_a_fixed_effort_per_hop_choose_different_routes():
    gamma, e = 0.9, 0.05
    # By hand, a_i = gamma a_j - e ||mv_ij||:
    a1 = gamma * 1.0 - 3 * e  # .75
    a3 = gamma * 1.0 - 1 * e  # .85
    a2 = gamma * a3 - 1 * e  # .715
    via_a = gamma * a1 - 3 * e  # .525
    via_b = gamma * a2 - 1 * e  # .5935
    assert via_b > via_a
    g = graph_from(5, TWO_ROUTES)
    a = goal_activation(g, 4, Constraints(effort=e), gamma=gamma)
    assert a == pytest.approx([via_b, a1, a2, a3, 1.0], abs=1e-12)
    p = plan(g, 0, 4, Constraints(effort=e), gamma=gamma)
    assert p.nodes == [0, 2, 3, 4]
    assert p.activation == pytest.approx(via_b, abs=1e-12)
    # A fixed effort e per hop is the same effort on unit-norm motor vectors: there
    # the fewer hops of route A win (gamma (gamma - e) - e = .715 > .5935).
    unit = [(i, j, np.array(m) / np.linalg.norm(m)) for i, j, m in TWO_ROUTES]
    per_hop = plan(graph_from(5, unit), 0, 4, Constraints(effort=e), gamma=gamma)
    assert per_hop.nodes == [0, 1, 4]
    assert per_hop.activation == pytest.approx(gamma * (gamma - e) - e, abs=1e-12)
    # and without effort route A wins too (gamma^2 > gamma^3)
    assert plan(g, 0, 4, gamma=gamma).nodes == [0, 1, 4]


def test_an_edge_without_movement_costs_no_effort():
    g = graph_from(3, [(0, 1, [0.0, 0.0]), (1, 2, [2.0, 0.0])])
    a = goal_activation(g, 2, Constraints(effort=0.1), gamma=0.9)
    assert a == pytest.approx([0.9 * (0.9 - 0.2), 0.9 - 0.2, 1.0], abs=1e-12)
    assert plan(g, 0, 2, Constraints(effort=0.1), gamma=0.9).nodes == [0, 1, 2]


def test_plan_takes_the_cheaper_route_and_constraints_reroute_it():
    # 0 -> 1 -> 3 moves +x; 0 -> 2 -> 4 -> 3 moves -y first (a detour)
    edges = [(0, 1, [1.0, 0.0]), (1, 3, [1.0, 0.0]), (0, 2, [0.0, -1.0]),
             (2, 4, [0.0, -1.0]), (4, 3, [0.0, 1.0])]
    g = graph_from(5, edges)
    p = plan(g, 0, 3, gamma=0.9)
    assert p.nodes == [0, 1, 3] and p.hops == 2
    assert np.allclose(p.motors, [[1, 0], [1, 0]])
    assert p.activation == pytest.approx(0.81)
    assert p.cost == pytest.approx(-2 * math.log(0.9))
    assert p.length == pytest.approx(2.0)
    q = plan(g, 0, 3, Constraints({"+x": 0.5}), gamma=0.9)
    assert q.nodes == [0, 2, 4, 3]
    assert plan(g, 0, 3, Constraints(avoid_nodes={1}), gamma=0.9).nodes == [0, 2, 4, 3]


def _shortcut_graph(confidence, dead_end):
    """Node 0's out-edges: a direct edge to 1 seen once and an edge to 2 seen ten times; from
    2 either a route 2 -> 3 -> 1 (each seen ten times) or, with ``dead_end``, nothing."""
    nodes = np.column_stack([np.arange(4, dtype=float), np.zeros(4)])
    edges = [[0, 1], [0, 2]] + ([] if dead_end else [[2, 3], [3, 1]])
    exp = [[1.0, 0.0], [10.0, 0.0]] + ([] if dead_end else [[10.0, 0.0], [10.0, 0.0]])
    mv = np.zeros((len(edges), 2, 2))
    mv[:, 0, 0] = 1.0
    return SensorimotorGraph.from_edges(nodes, edges, exp, mv, confidence=confidence,
                                        confidence_share=0.5)


def test_confidence_is_the_capped_share_to_the_power_c():
    # out of node 0: shares 1/10 and 1, so kappa = min(1, .1 / .5)^3 = .008 and 1; the
    # edges out of 2 and 3 are their nodes' only ones (share 1)
    g = _shortcut_graph(3.0, dead_end=False)
    assert g.indices[g.out_edges(0)].tolist() == [1, 2]
    assert g.confidence.tolist() == pytest.approx([0.2**3, 1.0, 1.0, 1.0], rel=1e-15)
    assert propagation_factors(g, gamma=0.9) == pytest.approx(0.9 * g.confidence, rel=1e-15)
    # without confidence there is no array and every factor is gamma
    plain = _shortcut_graph(0.0, dead_end=False)
    assert plain.confidence is None
    assert propagation_factors(plain, gamma=0.9).tolist() == [0.9] * 4


def test_confidence_goes_round_a_doubted_edge_and_still_takes_a_lone_one():
    # the paper takes the one-hop shortcut; with confidence its factor .9 * .008 is below the
    # three hops .9^3 of the route the map trusts
    assert plan(_shortcut_graph(0.0, dead_end=False), 0, 1).nodes == [0, 1]
    p = plan(_shortcut_graph(3.0, dead_end=False), 0, 1)
    assert p.nodes == [0, 2, 3, 1]
    assert p.activation == pytest.approx(0.9**3, rel=1e-15)
    # where the doubted edge is the only way, it is still taken, at its higher cost
    lone = plan(_shortcut_graph(3.0, dead_end=True), 0, 1)
    assert lone.nodes == [0, 1]
    assert lone.cost == pytest.approx(-math.log(0.9 * 0.2**3), rel=1e-12)


def test_a_goal_whose_activation_would_be_subnormal_has_no_path():
    # 0 -> 1 -> 2 where 1 -> 2 has a share of 1e-5 beside 1 -> 0: with c = 100 its confidence
    # is the least positive float, so a_1 = .9 * 5e-324 rounds to 5e-324 and a_0 to the same:
    # a plan could not climb. Such activations count as 0 (MIN_ACTIVATION): no path, not a
    # walk that never ends.
    nodes = np.column_stack([np.arange(3, dtype=float), np.zeros(3)])
    g = SensorimotorGraph.from_edges(nodes, [[0, 1], [1, 2]], [[1.0, 1.0], [1e-5, 0.0]],
                                     np.ones((2, 2, 2)), confidence=100.0)
    assert g.confidence.min() == np.finfo(np.float64).smallest_subnormal
    field = goal_field(g, 2)
    assert field.activation.tolist() == [0.0, 0.0, 1.0]
    for f in (None, field):
        with pytest.raises(NoPath):
            plan(g, 0, 2, field=f)
    assert reachable_within(g, 0, max_cost=math.inf).nodes.tolist() == [0, 1]
    # with effort, the same
    assert goal_activation(g, 2, Constraints(effort=1e-9)).tolist()[:2] == [0.0, 0.0]
    assert np.finfo(np.float64).tiny == MIN_ACTIVATION


def test_from_edges_refuses_a_confidence_out_of_range():
    nodes = np.zeros((2, 2))
    for kwargs in ({"confidence": -1.0}, {"confidence": math.nan},
                   {"confidence": 1.0, "confidence_share": 0.0},
                   {"confidence": 1.0, "confidence_share": 1.5}):
        with pytest.raises(ValueError, match="confidence"):
            SensorimotorGraph.from_edges(nodes, [[0, 1]], [[1.0, 1.0]], np.ones((1, 2, 2)),
                                         **kwargs)


def test_min_share_and_confidence_together():
    # node 0: out-edges of experience 10, 4 and 1 (shares 1, .4, .1); min_share .2 hides the
    # last, confidence c = 1, s_0 = .5 then gives the kept ones kappa 1 and .8
    nodes = np.zeros((4, 2))
    g = SensorimotorGraph.from_edges(nodes, [[0, 1], [0, 2], [0, 3]],
                                     [[10.0, 0.0], [4.0, 0.0], [1.0, 0.0]], np.ones((3, 2, 2)),
                                     min_share=0.2, confidence=1.0, confidence_share=0.5)
    assert g.indices.tolist() == [1, 2]
    assert g.confidence.tolist() == pytest.approx([1.0, 0.8], rel=1e-15)


def test_unreachable_goal_says_whether_map_or_constraints_cut_it():
    g = graph_from(4, CHAIN)
    with pytest.raises(NoPath) as err:
        plan(g, 0, 3)
    assert err.value.reason == "map"
    with pytest.raises(NoPath) as err:
        plan(g, 0, 2, Constraints({"+x": 1.0}))
    assert err.value.reason == "constraints"
    with pytest.raises(NoPath) as err:
        plan(g, 0, 2, Constraints(avoid_nodes={1}))
    assert err.value.reason == "constraints"
    with pytest.raises(NodeNotFound):
        plan(g, 0, 9)


def test_duplicate_edges_are_rejected():
    with pytest.raises(ValueError, match="unique"):
        graph_from(2, [(0, 1, [1.0, 0.0]), (1, 0, [-1.0, 0.0])])


def test_goal_field_takes_each_nodes_best_edge_first_on_ties():
    # 0 -> 1 -> 3 and 0 -> 2 -> 3 are equally good: the first edge of 0 wins
    edges = [(0, 1, [1.0, 0.0]), (0, 2, [0.0, 1.0]), (1, 3, [1.0, 0.0]), (2, 3, [0.0, 1.0])]
    g = graph_from(4, edges)
    field = goal_field(g, 3, gamma=0.9)
    targets = [int(g.indices[k]) if k >= 0 else -1 for k in field.next_edge]
    assert targets == [1, 3, 3, -1]
    assert field.next_node.tolist() == targets
    assert field.walk == (field.next_edge.tolist(), targets)
    assert plan(g, 0, 3, field=field).nodes == [0, 1, 3]
    with pytest.raises(ValueError, match="toward node 3"):
        plan(g, 0, 2, field=field)


def test_goal_field_on_a_map_without_edges():
    g = SensorimotorGraph.from_edges(np.zeros((3, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                                     np.zeros((0, 2, 2)))
    field = goal_field(g, 1)
    assert field.activation.tolist() == [0.0, 1.0, 0.0]
    assert field.next_edge.tolist() == field.next_node.tolist() == [-1, -1, -1]


def test_plan_from_goal_to_itself_is_empty():
    g = graph_from(3, CHAIN)
    p = plan(g, 2, 2)
    assert p.nodes == [2] and p.hops == 0 and p.cost == 0.0 and p.motors.shape == (0, 2)
    assert p.length == 0.0


@pytest.mark.parametrize(
    ("params", "message"),
    [({"gamma": 1.0}, "gamma must be in"), ({"gamma": 0.0}, "gamma must be in")],
)
def test_invalid_gamma(params, message):
    with pytest.raises(ValueError, match=message):
        goal_activation(graph_from(3, CHAIN), 2, **params)


def test_invalid_constraints():
    with pytest.raises(ValueError, match="must be in"):
        Constraints({"+x": 1.5})
    with pytest.raises(ValueError, match="effort"):
        Constraints(effort=-1)
    with pytest.raises(ValueError, match="direction"):
        propagation_factors(graph_from(3, CHAIN), Constraints({"up": 0.5}))
    with pytest.raises(ValueError, match="axis 2"):
        propagation_factors(graph_from(3, CHAIN), Constraints({"+2": 0.5}))


def random_graph(rng, n):
    m = rng.integers(n, 4 * n)
    edges = rng.integers(0, n, size=(m, 2))
    edges = edges[edges[:, 0] != edges[:, 1]]
    _, first = np.unique(np.sort(edges, axis=1), axis=0, return_index=True)
    edges = edges[np.sort(first)]  # one row per pair, as a learner makes them
    exp = rng.integers(0, 3, size=(len(edges), 2)).astype(float)
    mv = rng.normal(size=(len(edges), 2, 2))
    return SensorimotorGraph.from_edges(rng.normal(size=(n, 2)), edges, exp, mv)


@pytest.mark.parametrize("seed", range(40))
def test_iterating_eq3_and_dijkstra_give_the_same_activation(seed):
    rng = np.random.default_rng(seed)
    g = random_graph(rng, int(rng.integers(2, 60)))
    goal = int(rng.integers(g.n_nodes))
    constraints = Constraints(
        {"+x": float(rng.uniform()), "-y": float(rng.uniform())} if seed % 2 else {},
        avoid_nodes=set(rng.integers(0, g.n_nodes, size=2).tolist()) - {goal} if seed % 3 == 0
        else set(),
        # small efforts, and on seeds 3 mod 4 efforts large enough to clip activity at 0
        effort=float(rng.uniform(0, 0.05 if seed % 4 == 1 else 0.3)) if seed % 2 else 0.0,
    )
    gamma = float(rng.uniform(0.5, 0.99))
    exact = goal_activation(g, goal, constraints, gamma=gamma)
    iterated = propagate_activity(g, goal, constraints, gamma=gamma, beta_a=0.7, tol=1e-14)
    assert np.allclose(exact, iterated, atol=1e-9)


def test_equivalence_on_a_learned_map():
    traj = explore("teleport", 30_000, seed=3)
    g = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    c = Constraints({"+x": 0.5})
    for goal in (0, g.n_nodes // 2, g.n_nodes - 1):
        assert np.allclose(goal_activation(g, goal, c), propagate_activity(g, goal, c), atol=1e-9)


def test_plan_realises_the_start_activation():
    traj = explore("teleport", 30_000, seed=3)
    g = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    field = goal_field(g, 5)
    a = field.activation
    for start in range(0, g.n_nodes, 37):
        if a[start] > 0:
            p = plan(g, start, 5, field=field)
            assert p.nodes[-1] == 5 and len(set(p.nodes)) == len(p.nodes)
            # the activation is the product of the factors gamma kappa_ij along the path
            factors = [0.9 * g.confidence[g.out_edges(u)][list(g.indices[g.out_edges(u)]).index(v)]
                       for u, v in zip(p.nodes, p.nodes[1:], strict=False)]
            assert math.prod(factors) == pytest.approx(p.activation, rel=1e-12)


# ---------------------------------------------------------------- many plans at once
from tgng.planner import (  # noqa: E402
    field_paths,
    goal_fields,
    plan_lower_bounds,
    reachable_within,
)

# 0 -> 1 -> 3 (norms 1 and 1) and 0 -> 2 -> 3 (norms 2 and 2): two hops either way, so the
# plan takes node 0's first edge (to 1); 3 -> 4 is a dead end's way in, 4 reaches nothing.
DIAMOND = [(0, 1, [1.0, 0.0]), (0, 2, [0.0, 2.0]), (1, 3, [0.0, 1.0]), (2, 3, [2.0, 0.0]),
           (3, 4, [0.5, 0.0])]

CONSTRAINTS = [
    (None, 0.9),
    (Constraints({"+x": 0.5, "-1": 0.2}), 0.8),
    # effort is subtracted from activations: 0.005 per unit of motor cuts off a tenth of the
    # pairs of the 600-step map below that no other constraint cuts (13,318 of 29,241 pairs
    # unreachable against 11,040 without constraints)
    (Constraints(effort=0.005), 0.9),
    (Constraints(avoid_nodes={3, 10, 50}), 0.95),
]


@pytest.fixture(scope="module", params=[{"confidence": 0.0}, {"confidence": 3.0}],
                ids=["plain", "confidence"])
def small_map(request):
    tr = explore("teleport", 600, seed=3)
    return TGNG(**request.param).partial_fit(tr.sensors, tr.motors, resets=tr.resets).graph()


def _plans_from(g, start, constraints, gamma):
    """plan()'s (cost, length, hops) from ``start`` to every node it reaches."""
    out = {}
    for v in range(g.n_nodes):
        try:
            p = plan(g, start, v, constraints, gamma=gamma)
        except NoPath:
            continue
        out[v] = (p.cost, p.length, p.hops)
    return out


def test_field_paths_on_a_diamond():
    g = graph_from(5, DIAMOND)
    f = goal_field(g, 3, gamma=0.9)
    fp = field_paths(g, f)
    assert fp.sources.tolist() == [0, 1, 2, 3, 4]
    # 0 reaches 3 in two hops through 1 (the first edge on the tie): length 1 + 1
    assert fp.cost[:4].tolist() == [-math.log(0.9 * 0.9), -math.log(0.9), -math.log(0.9), 0.0]
    assert fp.length[:4].tolist() == [2.0, 1.0, 2.0, 0.0]
    assert fp.hops.tolist() == [2, 1, 1, 0, -1]
    assert fp.cost[4] == fp.length[4] == math.inf  # 4 has no way to 3
    # an avoided start has no plan, though it has activation
    fp = field_paths(g, goal_field(g, 3, Constraints(avoid_nodes={1})),
                     [0, 1], Constraints(avoid_nodes={1}))
    assert fp.hops.tolist() == [2, -1] and fp.length.tolist() == [4.0, math.inf]
    with pytest.raises(NodeNotFound):
        field_paths(g, f, [5])


def test_field_paths_sums_a_long_path_as_plan_does():
    # 300 hops of irregular norms: numpy's pairwise sum, not a running one, is the plan's length
    rng = np.random.default_rng(0)
    steps = rng.uniform(0.1, 1.0, (300, 1)) * [[1.0, 0.0]]
    g = graph_from(301, [(i, i + 1, steps[i].tolist()) for i in range(300)])
    fp = field_paths(g, goal_field(g, 300))
    p = plan(g, 0, 300)
    assert (fp.cost[0], fp.length[0], fp.hops[0]) == (p.cost, p.length, p.hops)
    assert p.length != sum(steps[:, 0].tolist())  # a running sum would be off in the last place


@pytest.mark.parametrize(("constraints", "gamma"), CONSTRAINTS)
def test_goal_fields_equal_goal_field_bit_for_bit(small_map, constraints, gamma):
    g = small_map
    goals = [0, 7, 7, 3, g.n_nodes - 1]
    for field, goal in zip(goal_fields(g, goals, constraints, gamma=gamma), goals, strict=True):
        want = goal_field(g, goal, constraints, gamma=gamma)
        assert field.goal == goal
        assert np.array_equal(field.activation, want.activation)
        assert np.array_equal(field.next_edge, want.next_edge)
        assert np.array_equal(field.next_node, want.next_node)
    assert goal_fields(g, [], constraints, gamma=gamma) == []
    with pytest.raises(NodeNotFound):
        goal_fields(g, [g.n_nodes])


@pytest.mark.parametrize(("constraints", "gamma"), CONSTRAINTS)
def test_field_paths_equal_plan_on_every_pair(small_map, constraints, gamma):
    g = small_map
    fields = goal_fields(g, range(g.n_nodes), constraints, gamma=gamma)
    unreachable = 0
    for f in fields:
        fp = field_paths(g, f, None, constraints)
        for s in range(g.n_nodes):
            try:
                p = plan(g, s, f.goal, constraints, gamma=gamma, field=f)
            except NoPath:
                assert (fp.cost[s], fp.length[s], fp.hops[s]) == (math.inf, math.inf, -1)
                unreachable += 1
                continue
            assert (fp.cost[s], fp.length[s], fp.hops[s]) == (p.cost, p.length, p.hops)
            assert math.copysign(1, fp.cost[s]) == math.copysign(1, p.cost)
    assert 0 < unreachable < g.n_nodes ** 2 / 2


def test_reachable_within_on_a_diamond():
    g = graph_from(5, DIAMOND)
    w = -math.log(0.9)
    r = reachable_within(g, 0, max_cost=w * 1.5)
    assert r.start == 0 and r.nodes.tolist() == [0, 1, 2]
    assert r.cost.tolist() == [-0.0, w, w] and r.length.tolist() == [0.0, 1.0, 2.0]
    assert r.hops.tolist() == [0, 1, 1]
    everything = reachable_within(g, 0, max_cost=math.inf)
    assert everything.nodes.tolist() == [0, 1, 2, 3, 4]
    assert everything.length.tolist() == [0.0, 1.0, 2.0, 2.0, 2.5]
    # the plan to 3 goes through 1 (length 2), so 3 is within a length of 2 but 2 is not
    assert reachable_within(g, 0, max_length=1.0).nodes.tolist() == [0, 1]
    assert reachable_within(g, 0, max_length=2.0).nodes.tolist() == [0, 1, 2, 3]
    assert reachable_within(g, 0, max_length=0.0).nodes.tolist() == [0]
    assert reachable_within(g, 4, max_cost=10.0).nodes.tolist() == [4]
    avoided = reachable_within(g, 0, Constraints(avoid_nodes={1}), max_cost=10.0)
    assert avoided.nodes.tolist() == [0, 2, 3, 4] and avoided.length[2] == 4.0
    assert len(reachable_within(g, 0, Constraints(avoid_nodes={0}), max_cost=10.0).nodes) == 0
    for bad in [{}, {"max_cost": 1.0, "max_length": 1.0}, {"max_cost": -1.0},
                {"max_length": math.nan}]:
        with pytest.raises(ValueError):
            reachable_within(g, 0, **bad)


@pytest.mark.parametrize(("constraints", "gamma"), CONSTRAINTS)
def test_reachable_within_equals_plan_from_every_start(small_map, constraints, gamma):
    g = small_map
    for start in range(0, g.n_nodes, 41):
        plans = _plans_from(g, start, constraints, gamma)
        lower_cost, lower_length = plan_lower_bounds(g, start, constraints, gamma=gamma)
        for v, (cost, length, _) in plans.items():
            assert lower_cost[v] <= cost * (1 + 1e-12) and lower_length[v] <= length * (1 + 1e-12)
        costs = sorted({c for c, _, _ in plans.values()})
        lengths = sorted({ln for _, ln, _ in plans.values()})
        # bounds at, between and beyond the plans' own values
        for key, values in (("max_cost", costs), ("max_length", lengths)):
            picks = [values[0], values[len(values) // 2], values[-1], values[-1] * 2]
            picks += [(values[i] + values[i + 1]) / 2 for i in range(0, len(values) - 1, 7)]
            for bound in picks:
                r = reachable_within(g, start, constraints, gamma=gamma, **{key: bound})
                index = 0 if key == "max_cost" else 1
                want = {v for v, p in plans.items() if p[index] <= bound}
                assert set(r.nodes.tolist()) == want
                for v, c, ln, h in zip(r.nodes, r.cost, r.length, r.hops, strict=True):
                    assert (c, ln, h) == plans[v]
                assert list(zip(r.cost, r.nodes, strict=True)) == sorted(
                    zip(r.cost, r.nodes, strict=True))


def test_goal_field_equals_dijkstra_on_the_scipy_matrix_bit_for_bit():
    # The planner's cached reversed graph and its breadth-first search for uniform weights give
    # the very floats of scipy's Dijkstra on the matrix built from COO, with and without
    # constraints that cut edges or make weights differ.
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from tgng.planner import propagation_factors

    traj = explore("teleport", 30_000, seed=4)
    g = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    for constraints in (None, Constraints(avoid_nodes=range(0, g.n_nodes, 5)),
                        Constraints({"+x": 0.5})):
        factor = propagation_factors(g, constraints)
        keep = factor > 0
        rev = csr_matrix((-np.log(factor[keep]), (g.indices[keep], g.sources[keep])),
                         shape=(g.n_nodes, g.n_nodes))
        for goal in (1, g.n_nodes // 2, g.n_nodes - 1):
            if constraints and goal in constraints.avoid_nodes:
                continue
            expected = np.exp(-dijkstra(rev, directed=True, indices=[goal])[0])
            got = goal_activation(g, goal, constraints)
            assert got.tobytes() == expected.tobytes()


# ---------------------------------------------------------------- one plan, a partial search
# plan() without a field searches from the goal only until the start is settled; the plans
# must be the very ones the whole goal field gives.
from tgng.planner import GAMMA, _hops_until, _plan_by_search, _reversed  # noqa: E402


def _same_plan(got, want):
    """Equal plans: the same nodes, motors and floats, bit for bit (the sign of 0 included)."""
    assert got.nodes == want.nodes
    assert got.motors.shape == want.motors.shape
    assert got.motors.tobytes() == want.motors.tobytes()
    for name in ("activation", "cost", "length"):
        a, b = getattr(got, name), getattr(want, name)
        assert type(a) is type(b) is float
        assert a == b and math.copysign(1, a) == math.copysign(1, b), name


def _outcome(g, start, goal, constraints, gamma, field=None):
    try:
        return plan(g, start, goal, constraints, gamma=gamma, field=field)
    except NoPath as exc:
        return exc.reason, str(exc)


def _assert_same_outcome(got, want):
    if isinstance(want, tuple):
        assert got == want
    else:
        _same_plan(got, want)


def test_the_search_stops_at_the_start_and_the_walk_reads_only_settled_nodes():
    # A chain 6 -> 5 -> ... -> 0 toward goal 0, and a branch 3 -> 7 -> 8 of nodes nearer to
    # nothing: from start 2 the search needs the levels 0..2 only.
    edges = [(i, i - 1, [-1.0, 0.0]) for i in range(1, 7)] + [(3, 7, [0.0, 1.0]),
                                                             (7, 8, [0.0, 1.0])]
    g = graph_from(9, edges)
    rev = _reversed(g)
    hops = np.full(9, -1, dtype=np.int64)
    queue = np.empty(9, dtype=np.int64)
    found = _hops_until(rev.indptr, rev.indices, 0, 2, np.zeros(9, dtype=bool), hops, queue)
    assert sorted(queue[:found].tolist()) == [0, 1, 2]
    assert hops.tolist() == [0, 1, 2] + [-1] * 6
    p = plan(g, 2, 0)
    _same_plan(p, plan(g, 2, 0, field=goal_field(g, 0)))
    assert p.nodes == [2, 1, 0] and p.activation == 0.9 * 0.9
    # node 3's out-edge to 7 leads to a node that never reaches the goal: never settled
    _same_plan(plan(g, 3, 0), plan(g, 3, 0, field=goal_field(g, 0)))
    with pytest.raises(NoPath) as err:
        plan(g, 0, 8)
    assert err.value.reason == "map"


def test_a_neighbour_the_search_did_not_settle_offers_less_than_the_best_edge(small_map):
    # The claim the partial walk rests on, on the whole field: for every node i at most as
    # far from the goal as the start, every out-neighbour j farther than the start offers
    # gamma_ij a_j < a_i, so it can never be i's best edge.
    g = small_map
    factor = propagation_factors(g)
    for goal in range(0, g.n_nodes, 7):
        a = goal_activation(g, goal)
        for start in range(0, g.n_nodes, 5):
            if not a[start] > 0:
                continue
            settled = a >= a[start]
            for i in np.flatnonzero(settled):
                out = np.arange(g.indptr[i], g.indptr[i + 1])
                far = out[~settled[g.indices[out]]]
                assert (factor[far] * a[g.indices[far]] < a[i]).all()


def test_a_walk_the_search_cannot_vouch_for_falls_back_to_the_whole_field(monkeypatch):
    # With gamma a hair below 1 the frontier's activation rounds to the start's, so the
    # check cannot rule out node 0's edge to the far node 3: plan() computes the whole field.
    g = graph_from(6, [(0, 1, [1.0, 0.0]), (1, 2, [1.0, 0.0]), (0, 3, [0.0, 1.0]),
                       (3, 4, [0.0, 1.0]), (4, 5, [1.0, 0.0]), (5, 2, [1.0, 0.0])])
    gamma = 1 - 2**-52
    assert _plan_by_search(g, 0, 2, Constraints(), gamma) is None
    import tgng.planner as planner

    calls = []
    real = planner.goal_field
    monkeypatch.setattr(planner, "goal_field", lambda *a, **k: calls.append(a) or real(*a, **k))
    p = plan(g, 0, 2, gamma=gamma)
    assert len(calls) == 1 and p.nodes == [0, 1, 2]
    _same_plan(p, plan(g, 0, 2, gamma=gamma, field=real(g, 2, gamma=gamma)))
    # at the default gamma the search vouches for it
    assert _plan_by_search(g, 0, 2, Constraints(), GAMMA).nodes == [0, 1, 2]


def test_the_partial_search_keeps_plans_errors_and_their_order():
    g = graph_from(4, CHAIN)
    with pytest.raises(ValueError, match="gamma must be in"):
        plan(g, 0, 2, gamma=1.0)
    with pytest.raises(ValueError, match="direction"):
        plan(g, 0, 2, Constraints({"up": 0.5}))
    # an avoided start is refused before the gamma is checked, an avoided goal after
    with pytest.raises(NoPath, match="start node 0"):
        plan(g, 0, 2, Constraints(avoid_nodes={0}), gamma=1.0)
    with pytest.raises(ValueError, match="gamma must be in"):
        plan(g, 0, 2, Constraints(avoid_nodes={2}), gamma=1.0)
    for c in (Constraints(avoid_nodes={2}), Constraints(avoid_nodes={2}, effort=0.1),
              Constraints({"+x": 0.5}, avoid_nodes={2})):
        with pytest.raises(NoPath) as err:
            plan(g, 0, 2, c)
        assert err.value.reason == "constraints"
    # an effort that clips the start's activation at 0, and one that only lowers it
    with pytest.raises(NoPath) as err:
        plan(g, 0, 2, Constraints(effort=0.5))
    assert err.value.reason == "constraints"
    p = plan(g, 0, 2, Constraints(effort=0.1))
    _same_plan(p, plan(g, 0, 2, Constraints(effort=0.1),
                       field=goal_field(g, 2, Constraints(effort=0.1))))
    # a start whose activation underflows to 0 has no plan, as with the field
    long = graph_from(801, [(i, i + 1, [1.0, 0.0]) for i in range(800)])
    with pytest.raises(NoPath) as err:
        plan(long, 0, 800, gamma=0.3)
    assert err.value.reason == "map"  # no constraint cut it: the map's own path is too dear
    assert str(err.value) == "node 800 is more than 708 nats from node 0 at gamma 0.3 (the " \
        "activation underflows)"
    with pytest.raises(NoPath) as err:  # constraints that change nothing say the same
        plan(long, 0, 800, Constraints({"+x": 0.0}), gamma=0.3)
    assert err.value.reason == "map"
    with pytest.raises(NoPath) as err:  # a penalty that adds to the cost is the cause
        plan(long, 0, 800, Constraints({"+x": 0.9}), gamma=0.95)
    assert err.value.reason == "constraints"
    assert plan(long, 0, 800, gamma=0.95).hops == 800  # without it, 41 nats
    assert goal_activation(long, 800, gamma=0.3)[0] == 0.0
    # the goal itself: no hops, activation 1, cost -0.0
    _same_plan(plan(g, 2, 2, Constraints(effort=0.1)), plan(g, 2, 2, field=goal_field(g, 2)))
    _same_plan(plan(g, 2, 2, Constraints({"+x": 0.5})), plan(g, 2, 2, field=goal_field(g, 2)))


@pytest.mark.parametrize(("constraints", "gamma"), [
    *CONSTRAINTS,
    (Constraints({"+x": 0.3}, avoid_nodes={5, 6, 40}, effort=0.002), 0.85),
    (Constraints({"-x": 1.0, "+y": 1.0}), 0.9),
])
def test_plan_without_a_field_equals_plan_with_it_on_every_pair(small_map, constraints, gamma):
    g = small_map
    fields = goal_fields(g, range(g.n_nodes), constraints, gamma=gamma)
    missing = 0
    for f in fields:
        for s in range(g.n_nodes):
            want = _outcome(g, s, f.goal, constraints, gamma, field=f)
            _assert_same_outcome(_outcome(g, s, f.goal, constraints, gamma), want)
            missing += isinstance(want, tuple)
    assert 0 < missing < g.n_nodes ** 2


@pytest.mark.parametrize("confidence", [0.0, 2.0])
def test_plan_without_a_field_equals_plan_with_it_on_a_larger_map(confidence):
    # longer walks with more ties than the small map's, with and without edge confidence
    traj = explore("teleport", 30_000, seed=3)
    g = TGNG(confidence=confidence).partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    assert (g.confidence is None) == (confidence == 0.0)
    rng = np.random.default_rng(5)
    for constraints, gamma in [(None, 0.9), (Constraints({"+y": 0.7}), 0.9),
                               (Constraints(avoid_nodes=range(0, g.n_nodes, 9)), 0.95),
                               (Constraints(effort=0.001), 0.9)]:
        for goal in rng.integers(0, g.n_nodes, 6).tolist():
            f = goal_field(g, goal, constraints, gamma=gamma)
            for s in rng.integers(0, g.n_nodes, 40).tolist():
                _assert_same_outcome(_outcome(g, s, goal, constraints, gamma),
                                     _outcome(g, s, goal, constraints, gamma, field=f))


@pytest.mark.parametrize("seed", range(10))
def test_reachable_from_is_every_descendant(seed):
    import networkx as nx

    from tgng.planner import reachable_from

    g = random_graph(np.random.default_rng(seed), 40)
    nxg = g.to_networkx()
    for start in range(g.n_nodes):
        want = np.zeros(g.n_nodes, dtype=bool)
        want[[start, *nx.descendants(nxg, start)]] = True
        assert reachable_from(g, start).tolist() == want.tolist()


def test_a_confident_maps_weights_are_kept_for_two_gammas():
    from tgng.planner import _WEIGHTS

    g = _shortcut_graph(3.0, dead_end=False)
    for gamma in (0.9, 0.8, 0.7, 0.8):
        p = plan(g, 0, 1, gamma=gamma)
        _same_plan(p, plan(g, 0, 1, gamma=gamma, field=goal_field(g, 1, gamma=gamma)))
    assert list(_WEIGHTS[g]) == [0.7, 0.8]  # the least recent first
    kept = _WEIGHTS[g][0.8]
    assert not kept.factor.flags.writeable and not kept.reversed.flags.writeable
    assert kept.factor.tobytes() == propagation_factors(g, gamma=0.8).tobytes()
