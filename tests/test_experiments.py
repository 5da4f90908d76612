"""Plumbing of ``tgng experiment``: each experiment on a tiny budget (one seed,
checkpoints scaled by 1/1000). These tests check files, rows and options, never
the paper's numbers."""

from __future__ import annotations

import csv
import json

import pytest

from tgng.cli import build_parser, main
from tgng.experiments import EXPERIMENTS, _Cache, _options, _scaled, run_experiment
from tgng.learner import TGNG

SCALE = 0.001


@pytest.fixture(scope="module")
def cache():
    return _Cache()


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_experiment_writes_rows_summary_and_plot(name, tmp_path, cache, capsys):
    exp = EXPERIMENTS[name]
    payload = run_experiment(name, seeds=1, out=str(tmp_path), scale=SCALE, cache=cache,
                             plot=True)
    expected = sum(len(_scaled(s.steps, SCALE)) for s in exp.settings)
    with open(tmp_path / f"{name}.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == expected == len(payload["summary"])
    assert {r["setting"] for r in rows} == {s.label for s in exp.settings}
    assert all(0 <= int(r["success"]) <= int(r["pairs"]) == 72 for r in rows)
    saved = json.loads((tmp_path / f"{name}.json").read_text())
    assert saved["seeds"] == 1 and saved["scale"] == SCALE
    assert {"mean", "sd"} <= set(saved["summary"][0]["success"])
    assert (tmp_path / f"{name}.png").stat().st_size > 1000
    assert exp.title in capsys.readouterr().out


def test_settings_use_the_learner_defaults_and_the_paper_thresholds():
    defaults = TGNG().get_params()
    options, described = _options({"sensor": "distance"})
    assert options["learner"]["theta"] == 5.0
    assert options["learner"]["delta"] == defaults["delta"]
    assert options["learner"]["max_age"] == defaults["max_age"]
    options, described = _options({"penalty": [("+x", 0.5)]})
    assert options["constraints"].direction_penalties == {"+x": 0.5}
    assert described["penalties"] == {"+x": 0.5}


def test_fig4_maps_the_three_settings_of_the_paper():
    pairs = [(s.options["association"], s.options["mode"]) for s in EXPERIMENTS["fig4"].settings]
    assert pairs == [("winner", "best"), ("winner", "weighted"), ("trajectory", "weighted")]


def test_scaled_checkpoints_stay_positive_and_increasing():
    assert _scaled((1_000, 3_000, 1_000_000), 0.001) == [1, 3, 1000]
    assert _scaled((1_000, 1_500), 0.0001) == [1]


def test_shared_settings_are_learned_once(tmp_path):
    cache = _Cache()
    run_experiment("fig3", seeds=1, out=str(tmp_path), scale=SCALE, cache=cache, plot=False)
    run_experiment("fig8", seeds=1, out=str(tmp_path), scale=SCALE, cache=cache, plot=False,
                   log=(log := _Log()))
    assert "+x penalty 0: reused" in log.text


def test_command_line_documents_the_budget_option(tmp_path, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["experiment", "--help"])
    assert "--scale" in capsys.readouterr().out
    assert main(["experiment", "fig4", "--seeds", "1", "--scale", str(SCALE), "--no-plot",
                 "--out", str(tmp_path)]) == 0
    assert (tmp_path / "fig4.csv").exists() and not (tmp_path / "fig4.png").exists()


class _Log:
    def __init__(self) -> None:
        self.text = ""

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass


def test_resume_reuses_the_settings_of_an_interrupted_run(tmp_path, capsys):
    argv = ["experiment", "fig9", "--seeds", "1", "--scale", str(SCALE), "--no-plot",
            "--out", str(tmp_path), "--resume"]
    assert main(argv) == 0
    assert len(list((tmp_path / "cache").iterdir())) == len(EXPERIMENTS["fig9"].settings)
    capsys.readouterr()
    assert main(argv) == 0
    assert capsys.readouterr().err.count("reused") == len(EXPERIMENTS["fig9"].settings)
