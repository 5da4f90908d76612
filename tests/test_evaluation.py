"""The evaluation protocol end to end on small budgets, and the tgng evaluate command."""

import json

import numpy as np
import pytest

from tgng.cli import main
from tgng.evaluation import run_seed, score_map, summarize
from tgng.learner import TGNG
from tgng.planner import Constraints
from tgng.world import explore


def test_small_end_to_end_learning_reaches_most_goals():
    # 30,000 steps in the empty room (a few seconds); 10 seeds of 10,000 steps
    # reach 61.8 / 72 on average (tgng evaluate --maze empty --steps 10000).
    result = run_seed("empty", steps=30_000, seed=0)[0]
    assert result.score.pairs == 72
    assert result.score.success >= 60
    assert 0.9 < result.score.path_ratio < 1.5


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
