"""Closed-loop control: motor selection on hand-built graphs, and reaching goals."""

import numpy as np
import pytest

from tgng.controller import Controller, control_motor
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import goal_field, plan
from tgng.world import MazeEnv, explore


@pytest.fixture
def star():
    # node 0 has edges to 1 (+x), 2 (+y) and 3 (-x)
    nodes = np.array([[0, 0], [1, 0], [0, 1], [-1, 0]], dtype=float)
    edges = np.array([[0, 1], [0, 2], [0, 3]])
    exp = np.array([[1, 0], [1, 0], [1, 0]], dtype=float)
    mv = np.zeros((3, 2, 2))
    mv[:, 0] = [[1, 0], [0, 1], [-1, 0]]
    return SensorimotorGraph.from_edges(nodes, edges, exp, mv)


def test_best_takes_the_edge_to_the_most_active_neighbour(star):
    a = np.array([0.5, 0.9, 0.6, 0.1])
    assert np.array_equal(control_motor(star, a, 0, "best"), [1, 0])


def test_weighted_averages_edges_to_higher_neighbours_by_activation(star):
    a = np.array([0.5, 0.9, 0.6, 0.1])
    expected = (0.9 * np.array([1, 0]) + 0.6 * np.array([0, 1])) / 1.5
    assert np.allclose(control_motor(star, a, 0, "weighted"), expected)


def test_weighted_falls_back_to_best_at_a_local_maximum(star):
    a = np.array([0.95, 0.9, 0.6, 0.1])
    assert np.array_equal(control_motor(star, a, 0, "weighted"), [1, 0])


@pytest.fixture
def doubted():
    # goal 1; node 0 has a doubted edge straight to it (+x, experience 1 beside 10, share .1,
    # confidence (.1 / .7)^3) and a sure one round by node 2 (+y, then +x)
    nodes = np.array([[0, 0], [1, 0], [0, 1]], dtype=float)
    edges = np.array([[0, 1], [0, 2], [2, 1]])
    exp = np.array([[1, 0], [10, 0], [10, 0]], dtype=float)
    mv = np.zeros((3, 2, 2))
    mv[:, 0] = [[1, 0], [0, 1], [1, -1]]
    return SensorimotorGraph.from_edges(nodes, edges, exp, mv, confidence=3.0)


def test_plan_takes_the_plans_edge_where_best_takes_the_most_active_neighbour(doubted):
    field = goal_field(doubted, 1)
    # a_0 = max(.9 (1/7)^3 * 1, .9 * .9): the plan goes round by node 2
    assert field.activation[0] == pytest.approx(0.81)
    assert plan(doubted, 0, 1).nodes == [0, 2, 1]
    assert np.array_equal(control_motor(doubted, field, 0, "plan"), [0, 1])
    assert np.array_equal(control_motor(doubted, field, 0, "best"), [1, 0])
    assert np.allclose(control_motor(doubted, field, 0, "weighted"),
                       (1.0 * np.array([1, 0]) + 0.9 * np.array([0, 1])) / 1.9)
    # at the goal the plan has no edge: zeros, as at a node without out-edges
    assert np.array_equal(control_motor(doubted, field, 1, "plan"), [0, 0])
    with pytest.raises(TypeError, match="GoalField"):
        control_motor(doubted, field.activation, 0, "plan")
    node, motor = Controller(doubted, 1, mode="plan").act([0.1, 0.0])
    assert node == 0 and np.array_equal(motor, [0, 1])


def test_node_without_edges_gives_zero_motor(star):
    assert np.array_equal(control_motor(star, np.ones(4), 1), [0, 0])
    with pytest.raises(ValueError, match="mode"):
        control_motor(star, np.ones(4), 0, "fast")


@pytest.mark.parametrize("mode", ["weighted", "best"])
def test_controller_reaches_a_goal_across_the_teleporter_maze(mode):
    traj = explore("teleport", 100_000, seed=0)
    g = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    env = MazeEnv("teleport")
    start, goal_pos = (1.5, 19.5), (19.5, 1.5)
    ctl = Controller(g, ctl_goal := ctl_node(g, env, goal_pos), mode=mode)
    obs, _ = env.reset(options={"position": start})
    for _ in range(1_000):
        node, motor = ctl.act(obs)
        if node == ctl_goal:
            break
        obs, *_ = env.step(motor)
    assert node == ctl_goal


def ctl_node(g, env, position):
    return int(np.argmin(np.linalg.norm(g.nodes - env.observe(position), axis=1)))


def test_nearest_is_the_learners_winner_rule():
    g = SensorimotorGraph.from_edges(np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]]),
                                     np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert g.nearest([1.9, 0.4]) == 1 and g.nearest([1.0, 2.0]) == 2
    assert g.nearest([1.0, 0.0]) == 0  # equidistant from 0 and 1: the lower index
    with pytest.raises(ValueError, match="shape"):
        g.nearest([1.0, 0.0, 0.0])
