"""The robustness protocol: defaults chosen on training layouts, reported on held-out ones.

A map is only trustworthy beyond the conditions it was tuned in if its defaults were chosen
on data it is not reported on. The protocol fixes three sets of layouts:

* **training**: generated layouts of seeds 0–99, the style cycling through
  :data:`tgng.world.generate.STYLES` (seed ``i`` has style ``STYLES[i % 4]``). Defaults may be
  tuned here, and only here.
* **held-out**: generated layouts of seeds 1000–1019 (five per style, the same rule), and the
  three paper layouts. These are only ever reported.

Each *case* is a line of the targets table of issue 8: a set of layouts, a sensor, a
distance travelled (the budget in blocks, so that a shorter step takes more steps: 50,000
blocks are 100,000 steps at 0.5 and 250,000 at 0.2) or a number of steps, step lengths,
noise, and learner settings. :func:`run_case` learns a map per layout, step length and seed
with :func:`tgng.evaluation.run_seed` and scores the 72 start-goal pairs; :func:`summarize`
gives the mean over seeds per layout, and over layouts the mean, the smallest layout mean,
and a 95% confidence interval (t distribution over the layout means).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import stats

from tgng.controller import check_mode
from tgng.learner import TGNG
from tgng.world.env import STEP_LENGTH
from tgng.world.generate import STYLES

__all__ = ["BLOCKS", "Case", "CASES", "training_layouts", "held_out_layouts", "training_case",
           "run_case", "ci95", "summarize", "run_protocol", "format_report"]

#: Distance travelled while learning, in blocks (100,000 steps at the default step of 0.5).
BLOCKS = 50_000
#: The paper's three layouts, always held out.
PAPER = ("empty", "maze", "teleport")


def training_layouts(n: int = 100, *, offset: int = 0) -> list[str]:
    """Generated training layouts: seeds ``offset .. offset + n - 1`` of 0–99."""
    if not (offset >= 0 and offset + n <= 100):
        raise ValueError("training layouts are seeds 0-99")
    return [f"generated:{STYLES[i % len(STYLES)]}:{i}" for i in range(offset, offset + n)]


def held_out_layouts() -> list[str]:
    """The 20 generated held-out layouts, seeds 1000–1019 (five per style)."""
    return [f"generated:{STYLES[i % len(STYLES)]}:{1000 + i}" for i in range(20)]


@dataclass(frozen=True)
class Case:
    """One line of the protocol: where, with what, for how long.

    ``blocks`` is the distance travelled while learning (steps = blocks / step length), or
    ``steps`` a fixed number of steps; ``learner`` overrides TGNG parameters on top of the
    defaults; ``target`` is the issue's target, as text.
    """

    name: str
    layouts: tuple[str, ...]
    sensor: str = "xy"
    blocks: float | None = BLOCKS
    steps: int | None = None
    step_lengths: tuple[float, ...] = (STEP_LENGTH,)
    noise: float = 0.0
    learner: dict[str, Any] = field(default_factory=dict)
    target: str = ""

    def steps_at(self, step_length: float) -> int:
        """Learning steps at one step length."""
        if self.steps is not None:
            return self.steps
        assert self.blocks is not None
        return round(self.blocks / step_length)


def _held_out_cases() -> tuple[Case, ...]:
    gen = tuple(held_out_layouts())
    return (
        Case("generated", gen, step_lengths=(0.5, 0.2),
             target="mean >= 69/72, no layout below 64"),
        Case("generated-4x", gen, blocks=4 * BLOCKS, step_lengths=(0.5, 0.2),
             target="mean >= 71/72"),
        Case("paper-1M", PAPER, blocks=None, steps=1_000_000, target="each >= 71"),
        *(Case(f"teleport-noise-{s:g}", ("teleport",), blocks=None, steps=1_000_000, noise=s,
               target=t) for s, t in ((0.1, ">= 71"), (0.2, ">= 68"), (0.3, ">= 62"))),
        Case("distance-generated", gen, sensor="distance", blocks=None, steps=1_000_000,
             target="mean >= 66/72, edges per node <= 4 (layouts with <= 1% aliasing)"),
        *(Case(f"teleport-distance-noise-{s:g}", ("teleport",), sensor="distance",
               blocks=None, steps=1_000_000, noise=s, target=t)
          for s, t in ((1.0, ">= 70"), (2.0, ">= 68"), (3.0, ">= 66"))),
        Case("teleport-averaging", ("teleport",), blocks=None, steps=1_000_000,
             learner={"association": "trajectory"}, target=">= 66"),
    )


#: The held-out cases of issue 8's targets table, by name.
CASES: dict[str, Case] = {c.name: c for c in _held_out_cases()}


def training_case(case: Case, n_layouts: int, offset: int = 0) -> Case:
    """``case`` on ``n_layouts`` training layouts instead of its held-out ones (a case stated
    on the teleporter maze too: it is a paper layout, held out)."""
    return replace(case, layouts=tuple(training_layouts(n_layouts, offset=offset)))


def case_learner(case: Case, learner: dict[str, Any] | None = None) -> dict[str, Any]:
    """The TGNG parameters a case learns with: ``learner`` on top of the case's own (and
    those on top of the learner's defaults, with either sensor)."""
    return {**case.learner, **(learner or {})}


def run_case(case: Case, *, seeds: int = 10, jobs: int = 1,
             learner: dict[str, Any] | None = None,
             mode: str = "weighted") -> list[dict[str, Any]]:
    """Learn and score every layout, step length and seed of ``case``; one row each.

    ``learner`` overrides TGNG parameters on top of the case's (:func:`case_learner`);
    ``mode`` is the controller's (:func:`tgng.controller.control_motor`).
    """
    from tgng.cli import run_seeds  # the CLI's runner (parallel seeds)

    params = case_learner(case, learner)
    rows = []
    for layout in case.layouts:
        for step_length in case.step_lengths:
            options = {"maze": layout, "sensor": case.sensor, "noise": case.noise,
                       "learner": params, "step_length": step_length, "mode": mode}
            steps = case.steps_at(step_length)
            for results in run_seeds(options, steps, range(seeds), jobs):
                r = results[0]
                rows.append({"case": case.name, "layout": layout, "step_length": step_length,
                             "steps": steps, "seed": r.seed, "success": r.score.success,
                             "nodes": r.score.nodes, "edges": r.score.edges,
                             "path_ratio": r.score.path_ratio, "seconds": r.seconds})
    return rows


def ci95(values: Sequence[float]) -> tuple[float, float]:
    """The 95% confidence interval of the mean (t distribution), or (mean, mean) for one."""
    v = np.asarray(values, dtype=float)
    m = float(v.mean())
    if len(v) < 2:
        return m, m
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m - half, m + half


def summarize(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per step length: mean success over layouts (each layout's mean over seeds), its 95%
    CI, the smallest layout mean and its layout, and edges per node."""
    out: dict[str, dict[str, Any]] = {}
    for step_length in sorted({r["step_length"] for r in rows}, reverse=True):
        mine = [r for r in rows if r["step_length"] == step_length]
        layouts = sorted({r["layout"] for r in mine})
        means = {lay: float(np.mean([r["success"] for r in mine if r["layout"] == lay]))
                 for lay in layouts}
        worst = min(means, key=lambda k: means[k])
        lo, hi = ci95(list(means.values()))
        out[f"{step_length:g}"] = {
            "success": float(np.mean(list(means.values()))),
            "ci95": (lo, hi),
            "worst": means[worst],
            "worst_layout": worst,
            "edges_per_node": float(np.mean([r["edges"] / r["nodes"] for r in mine])),
            "runs": len(mine),
            "per_layout": means,
        }
    return out


def run_protocol(split: str, *, cases: Sequence[str] | None = None, seeds: int = 10,
                 jobs: int = 1, n_training: int = 100, learner: dict[str, Any] | None = None,
                 scale: float = 1.0, log: Any = None,
                 mode: str = "weighted") -> dict[str, Any]:
    """Run the named cases (default: all) on the ``"held-out"`` or ``"training"`` layouts.

    ``scale`` multiplies every case's budget (for quick checks: it reproduces nothing);
    ``learner`` overrides TGNG parameters (tuning belongs on the training split); ``mode``
    is the controller's at scoring. Returns ``{"split", "seeds", "learner", "mode",
    "scale", "cases": {name: {"target", "summary", "rows"}}}``.
    """
    if split not in ("held-out", "training"):
        raise ValueError(f"split must be 'held-out' or 'training', got {split!r}")
    names = list(CASES) if not cases else list(cases)
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        raise ValueError(f"unknown cases {unknown}; known: {', '.join(CASES)}")
    check_mode(mode)
    out: dict[str, Any] = {"split": split, "seeds": seeds, "learner": learner or {},
                           "mode": mode, "scale": scale, "cases": {}}
    for name in names:
        case = CASES[name]
        if split == "training":
            case = training_case(case, n_training)
        case = replace(case, blocks=None if case.blocks is None else case.blocks * scale,
                       steps=None if case.steps is None else max(1, round(case.steps * scale)))
        if log is not None:
            print(f"[robustness {split}] {name}: {len(case.layouts)} layouts x "
                  f"{len(case.step_lengths)} step lengths x {seeds} seeds", file=log, flush=True)
        rows = run_case(case, seeds=seeds, jobs=jobs, learner=learner, mode=mode)
        params = TGNG(**case_learner(case, learner)).get_params()  # every value used
        out["cases"][name] = {"target": case.target, "learner": params,
                              "summary": summarize(rows), "rows": rows}
    return out


def format_report(result: dict[str, Any]) -> str:
    """A Markdown table: one row per case and step length."""
    lines = ["| case | step | success /72 (95% CI) | worst layout | edges/node | runs | target |",
             "|---|---:|---:|---|---:|---:|---|"]
    for name, case in result["cases"].items():
        for step, s in case["summary"].items():
            lo, hi = s["ci95"]
            lines.append(f"| {name} | {step} | {s['success']:.1f} ({lo:.1f}–{hi:.1f}) | "
                         f"{s['worst']:.1f} ({s['worst_layout']}) | {s['edges_per_node']:.2f} | "
                         f"{s['runs']} | {case['target']} |")
    return "\n".join(lines)
