"""Sensitivity sweeps: the paired statistics on hand-computed figures, a tiny sweep end to end."""

import math

import pytest
from scipy import stats

from tgng.sensitivity import SWEEPS, paired, run_sweep


def test_paired_difference_interval_and_wilcoxon():
    a, b = [72, 70, 71, 72, 69], [70, 70, 69, 71, 68]
    got = paired(a, b)
    d = [2, 0, 2, 1, 1]
    half = stats.t.ppf(0.975, 4) * stats.tstd(d) / math.sqrt(5)
    assert got["diff"] == pytest.approx(1.2, abs=1e-12)
    assert (got["diff_lo"], got["diff_hi"]) == pytest.approx((1.2 - half, 1.2 + half))
    assert got["p"] == stats.wilcoxon(d, zero_method="zsplit").pvalue
    assert paired([5, 5], [5, 5]) == {"diff": 0.0, "diff_lo": 0.0, "diff_hi": 0.0, "p": 1.0}


def test_every_sweep_holds_its_default():
    from tgng.learner import TGNG
    from tgng.planner import GAMMA
    from tgng.world.env import STEP_LENGTH

    defaults = {**TGNG().get_params(), "gamma": GAMMA, "step_length": STEP_LENGTH}
    assert all(defaults[name] in values for name, values in SWEEPS.items())


def test_a_tiny_sweep_compares_each_value_with_the_default_seed_by_seed():
    rows = run_sweep("gamma", layout="empty", seeds=2, blocks=500)
    assert [r["value"] for r in rows] == list(SWEEPS["gamma"])
    base = next(r for r in rows if r["default"])
    assert base["diff"] == 0.0 and base["p"] == 1.0
    for r in rows:
        assert len(r["success"]) == 2 and r["lo"] <= r["mean"] <= r["hi"]
        assert r["diff"] == pytest.approx(r["mean"] - base["mean"])
