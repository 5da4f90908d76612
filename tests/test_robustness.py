"""The robustness protocol's plumbing: which layouts are training and which held out, and one
case on a tiny budget (these tests check rows and summaries, never the targets)."""

import json

import numpy as np
import pytest

from tgng.cli import main
from tgng.robustness import (
    CASES,
    held_out_layouts,
    run_protocol,
    summarize,
    training_case,
    training_layouts,
)
from tgng.world.generate import STYLES


def _seed(name: str) -> int:
    return int(name.split(":")[2])


def test_training_and_held_out_layouts_never_overlap():
    train, held = training_layouts(), held_out_layouts()
    assert [_seed(n) for n in train] == list(range(100))
    assert [_seed(n) for n in held] == list(range(1000, 1020))
    for names in (train, held):  # the styles take turns: five held-out layouts per style
        assert [n.split(":")[1] for n in names[:4]] == list(STYLES)
    assert {n.split(":")[1] for n in held} == set(STYLES)
    assert not {_seed(n) for n in train} & {_seed(n) for n in held}
    with pytest.raises(ValueError, match="seeds 0-99"):
        training_layouts(10, offset=95)


def test_every_held_out_case_has_a_training_twin_on_training_layouts():
    for case in CASES.values():
        twin = training_case(case, 3)
        assert all(0 <= _seed(n) < 100 for n in twin.layouts)
        assert twin.steps_at(0.2) == case.steps_at(0.2)
    gen = CASES["generated"]
    assert gen.steps_at(0.5) == 100_000 and gen.steps_at(0.2) == 250_000


def test_a_case_runs_and_summarizes(tmp_path):
    result = run_protocol("training", cases=["generated"], seeds=2, n_training=2, scale=0.01)
    rows = result["cases"]["generated"]["rows"]
    assert len(rows) == 2 * 2 * 2  # layouts x step lengths x seeds
    assert {r["steps"] for r in rows} == {1_000, 2_500}  # 500 blocks at 0.5 and at 0.2
    s = summarize(rows)["0.5"]
    mine = [r["success"] for r in rows if r["step_length"] == 0.5]
    assert s["success"] == pytest.approx(np.mean(mine))
    assert s["ci95"][0] <= s["success"] <= s["ci95"][1]
    assert s["worst"] == min(s["per_layout"].values())


def test_the_command_writes_json_and_csv(tmp_path, capsys):
    assert main(["experiment", "robustness", "--split", "training", "--layouts", "1",
                 "--cases", "teleport-averaging", "--seeds", "1", "--scale", "0.005",
                 "--set", "min_share=0.3", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "robustness-training.json").read_text())
    assert data["learner"] == {"min_share": 0.3}
    assert (tmp_path / "robustness-training.csv").read_text().count("\n") == 2
    assert "| teleport-averaging | 0.5 |" in capsys.readouterr().out


def test_the_mode_reaches_the_scoring_and_the_record(monkeypatch, tmp_path):
    import tgng.robustness
    from tgng.evaluation import run_seed as real_run_seed

    seen = []

    def spy(maze, **kwargs):
        seen.append(kwargs["mode"])
        return real_run_seed(maze, **kwargs)

    monkeypatch.setattr("tgng.cli.run_seed", spy)
    result = tgng.robustness.run_protocol("training", cases=["generated"], seeds=1,
                                          n_training=1, scale=0.01, mode="plan")
    assert result["mode"] == "plan" and seen == ["plan", "plan"]  # both step lengths
    with pytest.raises(ValueError, match="mode must be one of"):
        run_protocol("training", cases=["generated"], mode="fastest")
    assert main(["experiment", "robustness", "--split", "training", "--layouts", "1",
                 "--cases", "generated", "--seeds", "1", "--scale", "0.01", "--mode", "best",
                 "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "robustness-training.json").read_text())["mode"] == "best"
