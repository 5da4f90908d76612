"""The evaluation protocol end to end on small budgets, and the tgng evaluate command."""

import dataclasses
import json

import numpy as np
import pytest

from tgng.cli import main
from tgng.controller import Controller
from tgng.evaluation import run_episode, run_seed, score_map, summarize
from tgng.learner import TGNG
from tgng.planner import Constraints, goal_field
from tgng.world import MazeEnv, explore
from tgng.world.env import clip_motor


def test_small_end_to_end_learning_reaches_most_goals():
    # 30,000 steps in the empty room (a few seconds); 10 seeds of 10,000 steps
    # reach 61.8 / 72 on average (tgng evaluate --maze empty --steps 10000).
    result = run_seed("empty", steps=30_000, seed=0)[0]
    assert result.score.pairs == 72
    assert result.score.success >= 60
    assert 0.9 < result.score.path_ratio < 1.5


@pytest.fixture(scope="module")
def teleport_map():
    traj = explore("teleport", 30_000, seed=3)
    return TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()


def python_closed_loop(graph, env, start, ctl, max_steps):
    """Controller + MazeEnv, as in the Controller's docstring, recording every step."""
    obs, _ = env.reset(options={"position": start})
    nodes, motors, positions = [], [], []
    for t in range(max_steps + 1):
        node, motor = ctl.act(obs)
        nodes.append(node)
        positions.append(env.position)
        if node == ctl.goal:
            return True, nodes, motors, positions
        # the compiled loop also gives up at a node without out-edges (with the plan's
        # edges, without one there), where the controller's zero motor would stand still
        # until max_steps
        if t == max_steps or graph.indptr[node] == graph.indptr[node + 1] or (
                ctl.mode == "plan" and ctl.field.next_edge[node] < 0):
            break
        motors.append(motor)
        obs, *_ = env.step(motor)
    return False, nodes, motors, positions


@pytest.mark.parametrize("max_step", [0.5, 0.3])
@pytest.mark.parametrize("mode", ["weighted", "best", "plan"])
def test_compiled_closed_loop_is_the_controller_driving_the_maze_env(teleport_map, mode,
                                                                     max_step):
    """The compiled run of score_map equals Controller + MazeEnv step for step.

    Same active nodes, motors and positions, exactly. Without noise: the compiled
    loop draws sensor noise from score_map's generator and MazeEnv from its own, so
    noisy runs differ by design. A max_step of 0.3 makes clip_motor shorten the
    learned motors (of length up to the explorer's 0.5).
    """
    g = teleport_map
    env = MazeEnv("teleport", max_step=max_step)
    locations = env.maze.evaluation_locations()
    nodes = [g.nearest(env.observe(loc)) for loc in locations]
    outcomes, clipped = [], 0
    # start and goal location, constraints, step limit (6 -> 4 takes some 50 steps)
    for s, t, constraints, max_steps in [
            (0, 8, None, 300), (8, 0, None, 300), (2, 6, None, 300), (6, 4, None, 300),
            (4, 1, None, 300), (3, 5, Constraints({"+x": 0.5}), 300), (6, 4, None, 20)]:
        goal = nodes[t]
        ctl = Controller(g, goal, constraints, mode=mode)
        field = goal_field(g, goal, constraints)  # as score_map does
        assert np.array_equal(field.activation, ctl.activation)
        run = run_episode(g, "teleport", locations[s], goal, field, mode=mode,
                          max_steps=max_steps, max_step=max_step, record=True)
        ok, want_nodes, want_motors, want_positions = python_closed_loop(
            g, env, locations[s], ctl, max_steps)
        assert run.success == ok and run.steps == len(want_motors)
        assert run.nodes.tolist() == want_nodes
        assert np.array_equal(run.motors, np.array(want_motors).reshape(-1, 2))
        assert np.array_equal(run.positions, np.array(want_positions))
        # the walked figures are those of the executed, clipped motors
        length = plus_x = l1 = 0.0
        for motor in want_motors:
            executed = motor.copy()
            length += clip_motor(executed, max_step)
            plus_x += max(executed[0], 0.0)
            l1 += abs(executed[0]) + abs(executed[1])
            clipped += np.linalg.norm(motor) > max_step
        assert (run.length, run.plus_x, run.l1) == (length, plus_x, l1)
        # a recorded run is the same run as an unrecorded one
        assert run_episode(g, "teleport", locations[s], goal, field, mode=mode,
                           max_steps=max_steps, max_step=max_step) == dataclasses.replace(
            run, nodes=None, motors=None, positions=None)
        outcomes.append(ok)
    assert any(outcomes) and not all(outcomes)  # runs reach goals, and run out of steps
    with pytest.raises(ValueError, match="mode"):
        run_episode(g, "teleport", locations[0], nodes[8], field, mode="fast")
    with pytest.raises(TypeError, match="GoalField"):  # the plan's edges are the field's
        run_episode(g, "teleport", locations[0], nodes[8], field.activation, mode="plan")
    if max_step < 0.5:
        assert clipped > 0


def test_checkpoints_continue_one_map():
    a, b = run_seed("maze", steps=[2_000, 6_000], seed=1)
    whole = run_seed("maze", steps=6_000, seed=1)[0]
    assert (a.steps, b.steps) == (2_000, 6_000)
    assert b.score == whole.score


def test_a_plus_x_penalty_lowers_the_share_of_plus_x_movement():
    traj = explore("teleport", 60_000, seed=2)
    g = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    free = score_map(g, "teleport")
    constrained = score_map(g, "teleport", constraints=Constraints({"+x": 0.5}))
    assert constrained.plus_x_share < free.plus_x_share
    assert constrained.walked_length > free.walked_length


def test_summarize_gives_mean_and_sd_over_seeds():
    results = [run_seed("empty", steps=3_000, seed=s)[0] for s in range(3)]
    s = summarize(results)
    successes = [r.score.success for r in results]
    assert s["success"][0] == pytest.approx(np.mean(successes))
    assert s["success"][1] == pytest.approx(np.std(successes, ddof=1))


def test_evaluate_command_prints_a_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--maze", "empty", "--sensor", "xy", "--steps", "3000",
                 "--seeds", "2", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "success /72" in printed and "empty xy 3,000 steps" in printed
    data = json.loads(out.read_text())
    assert [row["seed"] for row in data["seeds"]] == [0, 1]
    assert data["summary"]["success"]["mean"] == pytest.approx(
        np.mean([row["success"] for row in data["seeds"]]))


def test_evaluate_command_rejects_bad_options(capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "--penalty", "up=2"])
    assert "DIRECTION=PENALTY" in capsys.readouterr().err
