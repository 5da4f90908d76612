"""The experiments of section III, one command each: ``tgng experiment NAME``.

Each experiment is a list of settings (a label, the options that differ from the
defaults, and the learning checkpoints). One generic runner learns a map per seed
and setting with :func:`tgng.cli.run_seeds`, writes ``<out>/<name>.csv`` (one row
per seed and checkpoint), ``<out>/<name>.json`` (the rows, mean ± SD per setting
and checkpoint, the command and the runtime) and ``<out>/<name>.png``, and
prints a table. Settings shared by several experiments (e.g. the teleporter maze
with x,y sensors at theta = .4) are learned once per ``tgng experiment all``.

Learner parameters not named by a setting (delta, beta_m, max_age, ...) are the
defaults of :class:`tgng.learner.TGNG`, read when the experiment runs.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import pickle
import sys
import textwrap
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

from tgng.change import DRIVE_MODES
from tgng.cli import (
    MODE_HELP,
    PAPER_THETA,
    ArgumentParser,
    _noise,
    _positive_int,
    add_learning_arguments,
    format_table,
    learning_options,
    number,
    run_seeds,
)
from tgng.controller import MODES
from tgng.evaluation import SeedResult, summarize
from tgng.learner import TGNG
from tgng.world.env import _as_maze
from tgng.world.maze import Maze

__all__ = ["Setting", "Experiment", "EXPERIMENTS", "run_experiment", "add_parser"]

#: Learning checkpoints of the learning curves (Fig. 3, 4, 6, 7), log-spaced.
CURVE = (1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000)
#: Learning steps of the parameter sweeps (Fig. 5, 8, 9, Table I).
FINAL = 1_000_000
#: Learning steps of the distance-sensor noise sweep (Fig. 10): 300,000 rather than
#: 1,000,000 to keep ``all`` within about 25 minutes on two cores (noisy distance
#: readings grow the most nodes, and each step costs a nearest-node search).
NOISE_DISTANCE_STEPS = 300_000

XY_THETAS = (0.25, 0.4, 0.55, 0.7, 0.85)
DISTANCE_THETAS = (3.0, 5.0, 6.0, 9.0)
PENALTIES = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)
XY_NOISE = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
DISTANCE_NOISE = (0.0, 1.0, 2.0, 3.0)


@dataclass(frozen=True)
class Setting:
    """One learner/maze setting of an experiment.

    ``options`` override the defaults of ``tgng evaluate`` (same names as its
    options: maze, sensor, theta, noise, association, mode, penalty, ...).
    ``group`` is the line the setting belongs to in the plot and ``x`` its
    abscissa in a sweep (None: drawn as a horizontal reference line).
    """

    label: str
    options: dict[str, Any]
    group: str = ""
    x: float | None = None
    steps: tuple[int, ...] = (FINAL,)


@dataclass(frozen=True)
class Experiment:
    """An experiment: its settings and how to plot them.

    ``kind`` is "curve" (metrics against learning steps, log scale) or "sweep"
    (metrics at the last checkpoint against ``Setting.x``); ``metrics`` are keys
    of :meth:`tgng.evaluation.SeedResult.as_dict`, one panel each.
    """

    name: str
    title: str
    settings: tuple[Setting, ...]
    kind: str = "curve"
    metrics: tuple[str, ...] = ("success",)
    xlabel: str = "learning steps"
    panels_by_group: bool = False
    notes: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def _xy(theta: float) -> str:
    return f"x,y θ={theta:g}"


def _dist(theta: float) -> str:
    return f"distance θ={theta:g}"


def _theta_sweep() -> tuple[Setting, ...]:
    xy = [Setting(_xy(t), {"maze": "teleport", "sensor": "xy", "theta": t}, "x,y sensors", t,
                  CURVE) for t in XY_THETAS]
    dist = [Setting(_dist(t), {"maze": "teleport", "sensor": "distance", "theta": t},
                    "distance sensors", t, CURVE) for t in DISTANCE_THETAS]
    return tuple(xy + dist)


def _paper(metric: str, group: str, values: dict[float, float]) -> list[dict[str, Any]]:
    """The paper's numbers for one line of a sweep, drawn as crosses over ours."""
    return [{"metric": metric, "group": group, "x": x, "value": v} for x, v in values.items()]


#: Table I as we read it (the x,y node row shifted by one column; docs/reproduction.md).
PAPER_TABLE1 = (
    _paper("nodes", "x,y sensors", {0.25: 1675, 0.4: 848, 0.55: 545, 0.7: 409})
    + _paper("edges", "x,y sensors", {0.25: 4719, 0.4: 2257, 0.55: 1397, 0.7: 1024, 0.85: 783})
    + _paper("nodes", "distance sensors", {3.0: 5431, 5.0: 2511, 6.0: 1968, 9.0: 1137})
    + _paper("edges", "distance sensors", {3.0: 18293, 5.0: 7844, 6.0: 6037, 9.0: 3407})
)


def _build() -> dict[str, Experiment]:
    mazes = ("empty", "maze", "teleport")
    fig3 = Experiment("fig3", "Fig. 3: learning curves, x,y sensors", tuple(
        Setting(m, {"maze": m}, m, steps=CURVE) for m in mazes))
    fig4 = Experiment("fig4", "Fig. 4: association at learning and motor selection at control "
                              "(teleporter maze)", (
        Setting("best edge / best edge", {"association": "winner", "mode": "best"},
                "learn winner, control best", steps=CURVE),
        Setting("best edge / weighted", {"association": "winner", "mode": "weighted"},
                "learn winner, control weighted", steps=CURVE),
        Setting("averaging / weighted", {"association": "trajectory", "mode": "weighted"},
                "learn trajectory, control weighted", steps=CURVE),
    ))
    fig5 = Experiment("fig5", "Fig. 5: success after 1M steps against theta_eps (teleporter maze)",
                      _theta_sweep(), kind="sweep", metrics=("success",),
                      xlabel="θ_ε", panels_by_group=True)
    table1 = Experiment("table1", "Table I: nodes and edges after 1M steps (teleporter maze)",
                        _theta_sweep(), kind="sweep", metrics=("nodes", "edges"),
                        xlabel="θ_ε", panels_by_group=True, extra={"paper": PAPER_TABLE1})
    fig6 = Experiment("fig6", "Fig. 6: x,y against distance sensors", tuple(
        Setting(f"{m} {s}", {"maze": m, "sensor": s}, f"{m}, {s}", steps=CURVE)
        for m in ("maze", "teleport") for s in ("xy", "distance")))
    fig7 = Experiment("fig7", "Fig. 7: distance sensors, theta_eps sweep (teleporter maze)", tuple(
        Setting(_dist(t), {"maze": "teleport", "sensor": "distance", "theta": t}, _dist(t),
                steps=CURVE) for t in DISTANCE_THETAS))
    fig8 = Experiment("fig8", "Fig. 8: +x movement penalty at planning (teleporter maze, x,y, "
                              "1M steps)", tuple(
        Setting(f"+x penalty {p:g}", {"penalty": [("+x", p)] if p else []}, "x,y", p)
        for p in PENALTIES), kind="sweep", metrics=("path_ratio", "plus_x_share"),
                      xlabel="+x penalty", extra={"paper": _paper("plus_x_share", "x,y",
                                                                  {0.0: 0.35, 0.5: 0.14})})
    fig9 = Experiment("fig9", "Fig. 9: Gaussian sensor noise, x,y sensors, θ_ε = .4 (teleporter "
                              "maze, 1M steps)", tuple(
        Setting(f"x,y σ={s:g}", {"noise": s}, "x,y θ=0.4", s) for s in XY_NOISE),
                      kind="sweep", metrics=("success", "nodes", "edges"), xlabel="noise σ",
                      extra={"paper": _paper("nodes", "x,y θ=0.4", {0.5: 953})
                             + _paper("edges", "x,y θ=0.4", {0.5: 3846})})
    fig10 = Experiment("fig10", "Fig. 10: Gaussian sensor noise, distance sensors, θ_ε = 5 "
                                "(teleporter maze, 300k steps)", tuple(
        Setting(f"distance σ={s:g}", {"sensor": "distance", "noise": s}, "distance θ=5", s,
                (NOISE_DISTANCE_STEPS,))
        for s in DISTANCE_NOISE), kind="sweep", metrics=("success", "nodes", "edges"),
                       xlabel="noise σ",
                       extra={"paper": _paper("nodes", "distance θ=5", {1.0: 2617, 3.0: 3604})
                              + _paper("edges", "distance θ=5", {1.0: 8256, 3.0: 13193})})
    auto = Experiment(
        "auto", "Beyond the paper: theta='auto' against the hand-set θ_ε (teleporter maze, 1M)",
        _theta_sweep() + (
            Setting("x,y θ=auto", {"sensor": "xy", "theta": "auto"}, "x,y sensors", None, CURVE),
            Setting("distance θ=auto", {"sensor": "distance", "theta": "auto"},
                    "distance sensors", None, CURVE)),
        kind="sweep", metrics=("success", "nodes"), xlabel="θ_ε", panels_by_group=True)
    # x,y-only experiments first: the distance-sensor runs take most of the time
    return {e.name: e for e in (fig3, fig4, fig8, fig9, fig5, table1, fig6, fig7, fig10, auto)}


#: Every experiment by name, in the order ``all`` runs them.
EXPERIMENTS: dict[str, Experiment] = _build()
#: The order ``tgng experiment --help`` lists them in: the paper's figures and table.
FIGURE_ORDER = ("fig3", "fig4", "fig5", "table1", "fig6", "fig7", "fig8", "fig9", "fig10", "auto")


def _in_figure_order() -> list[str]:
    """The names of :data:`EXPERIMENTS` in :data:`FIGURE_ORDER` (any others last)."""
    return ([n for n in FIGURE_ORDER if n in EXPERIMENTS]
            + [n for n in EXPERIMENTS if n not in FIGURE_ORDER])


def _scaled(steps: tuple[int, ...], scale: float) -> list[int]:
    """Checkpoints times ``scale`` (at least 1 step each, duplicates dropped)."""
    return sorted({max(1, round(s * scale)) for s in steps})


def _options(overrides: dict[str, Any],
             cache: _Cache | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """``run_seed`` keyword arguments and their JSON-friendly description.

    With a ``cache``, the defaults of ``tgng evaluate`` and the maze layouts are
    those read when the cache was made, so one ``all`` run never mixes versions
    of them; the description records the SHA-1 of each layout.
    """
    cache = cache if cache is not None else _Cache()
    args = argparse.Namespace(**vars(cache.defaults))
    for key, value in overrides.items():
        setattr(args, key.replace("-", "_"), value)
    if args.theta is None:
        args.theta = PAPER_THETA[args.sensor]  # the reproduction keeps the paper's thresholds
    options = learning_options(args)
    described = {k: v for k, v in options.items() if k != "constraints"}
    # every learner parameter, the defaults included: the record says what learned, and a
    # --resume cache keyed on it is not reused after a default changes
    described["learner"] = TGNG(**options["learner"]).get_params()
    described["penalties"] = dict(args.penalty)
    maze = cache.maze(options["maze"])
    options["maze"] = maze
    described["maze_sha1"] = hashlib.sha1(maze.to_text().encode()).hexdigest()[:12]
    return options, described


class _Cache:
    """Results per (options, seeds): a setting learned once serves every
    experiment asking for a subset of its checkpoints.

    With a ``folder``, each setting's results are also pickled there as soon as
    they are learned, so an interrupted ``all`` run resumes where it stopped.
    """

    def __init__(self, folder: str | None = None) -> None:
        self._runs: dict[str, dict[int, list[SeedResult]]] = {}
        self.folder = folder
        parser = argparse.ArgumentParser(add_help=False)
        add_learning_arguments(parser)
        self.defaults = parser.parse_args([])  # the defaults of ``tgng evaluate``, read now
        self._mazes: dict[str, Maze] = {}

    def maze(self, name: str) -> Maze:
        """The layout ``name``, loaded once."""
        if name not in self._mazes:
            self._mazes[name] = _as_maze(name)
        return self._mazes[name]

    def _file(self, key: str) -> str:
        assert self.folder is not None, "only a cache with a folder keeps files"
        return os.path.join(self.folder, hashlib.sha1(key.encode()).hexdigest() + ".pickle")

    def get(self, key: str, steps: list[int]) -> list[list[SeedResult]] | None:
        if key not in self._runs and self.folder and os.path.exists(self._file(key)):
            with open(self._file(key), "rb") as fh:
                self._runs[key] = pickle.load(fh)
        by_steps = self._runs.get(key)
        if by_steps is None or not set(steps) <= set(by_steps):
            return None
        n_seeds = len(next(iter(by_steps.values())))
        return [[by_steps[s][i] for s in steps] for i in range(n_seeds)]

    def put(self, key: str, steps: list[int], runs: list[list[SeedResult]]) -> None:
        by_steps = self._runs.setdefault(key, {})
        for j, s in enumerate(steps):
            by_steps[s] = [run[j] for run in runs]
        if self.folder:
            os.makedirs(self.folder, exist_ok=True)
            with open(self._file(key), "wb") as fh:
                pickle.dump(by_steps, fh)


def run_experiment(name: str, *, seeds: int = 10, out: str = "results", jobs: int = 1,
                   scale: float = 1.0, plot: bool = True, cache: _Cache | None = None,
                   log: TextIO | None = None) -> dict[str, Any]:
    """Run one experiment, write its CSV, JSON and PNG into ``out``; return the JSON payload.

    Parameters
    ----------
    name : str
        A key of :data:`EXPERIMENTS`.
    seeds : int
        Seeds 0 .. seeds-1 per setting (the paper: 10).
    scale : float
        Factor on every learning checkpoint, for quick checks (1: the paper's budget).
    plot : bool
        Draw ``<name>.png`` (needs matplotlib, the ``plot`` extra).

    Raises
    ------
    KeyError
        Unknown experiment name.
    """
    exp = EXPERIMENTS[name]
    log = sys.stderr if log is None else log
    cache = cache if cache is not None else _Cache()
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    summaries: list[dict[str, Any]] = []
    table: list[tuple[str, dict[str, tuple[float, float]]]] = []
    n = len(exp.settings)
    for i, setting in enumerate(exp.settings, 1):
        options, described = _options(setting.options, cache)
        steps = _scaled(setting.steps, scale)
        key = json.dumps([described, seeds], sort_keys=True, default=str)
        t1 = time.perf_counter()
        runs = cache.get(key, steps)
        reused = runs is not None
        if runs is None:
            print(f"[{name} {i}/{n}] {setting.label}: {seeds} seeds × {steps[-1]:,} steps ...",
                  file=log, flush=True)
            runs = run_seeds(options, steps, range(seeds), jobs, desc=setting.label)
            cache.put(key, steps, runs)
        print(f"[{name} {i}/{n}] {setting.label}: "
              + ("reused" if reused else f"done in {time.perf_counter() - t1:.1f} s"),
              file=log, flush=True)
        for j, n_steps in enumerate(steps):
            results = [run[j] for run in runs]
            summary = summarize(results)
            for r in results:
                rows.append({"experiment": name, "setting": setting.label,
                             "group": setting.group, "x": setting.x, **r.as_dict()})
            summaries.append({"setting": setting.label, "group": setting.group, "x": setting.x,
                              "steps": n_steps, "options": described,
                              **{k: {"mean": m, "sd": s} for k, (m, s) in summary.items()}})
            if j == len(steps) - 1 or exp.kind == "curve":
                table.append((f"{setting.label[:18]} {n_steps:>9,}", summary))
    seconds = time.perf_counter() - t0
    payload = {"experiment": name, "title": exp.title, "command": " ".join(sys.argv),
               "seeds": seeds, "scale": scale, "seconds": seconds, "summary": summaries,
               "rows": rows}
    base = os.path.join(out, name)
    with open(base + ".json", "w") as fh:
        json.dump(payload, fh, indent=1, default=str)
    with open(base + ".csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(exp.title)
    print(format_table(table))
    if exp.name in ("fig8",):
        for s in summaries:
            print(f"  {s['setting']:<18} path ratio {s['path_ratio']['mean']:.3f} ± "
                  f"{s['path_ratio']['sd']:.3f}   +x share {s['plus_x_share']['mean']:.3f} ± "
                  f"{s['plus_x_share']['sd']:.3f}")
    written = [base + ".csv", base + ".json"]
    if plot:
        plot_experiment(exp, summaries, base + ".png", seeds=seeds)
        written.append(base + ".png")
    print(f"{name}: {seconds:.1f} s; wrote {', '.join(written)}")
    return payload


def plot_experiment(exp: Experiment, summaries: list[dict[str, Any]], path: str,
                    seeds: int | None = None) -> None:
    """Draw the mean ± SD (over ``seeds`` seeds) of ``exp.metrics`` into ``path`` (a PNG at
    150 dpi), with the paper's own numbers as crosses where its text gives them
    (``exp.extra["paper"]``).

    Raises
    ------
    RuntimeError
        matplotlib is not installed (``pip install 'tgng[plot]'``).
    """
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # the optional ``plot`` extra
        raise RuntimeError("plots need matplotlib: pip install 'tgng[plot]' "
                           "(or pass --no-plot)") from exc
    groups = list(dict.fromkeys(s["group"] for s in summaries))
    panels = [(m, g) for g in groups for m in exp.metrics] if exp.panels_by_group \
        else [(m, None) for m in exp.metrics]
    cols = len(exp.metrics)
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (metric, only) in zip(axes.flat, panels, strict=False):
        for g in groups:
            if only is not None and g != only:
                continue
            mine = [s for s in summaries if s["group"] == g]
            if exp.kind == "curve":
                xs = [s["steps"] for s in mine]
            else:
                last = {}
                for s in mine:  # the last checkpoint of each setting
                    last[s["setting"]] = s
                mine = list(last.values())
                refs = [s for s in mine if s["x"] is None]
                mine = [s for s in mine if s["x"] is not None]
                xs = [s["x"] for s in mine]
                for s in refs:
                    m, sd = s[metric]["mean"], s[metric]["sd"]
                    ax.axhline(m, ls="--", color="k", lw=1, label=f"{s['setting']}: {m:.3g}")
                    ax.axhspan(m - sd, m + sd, color="k", alpha=0.08)
            means = [s[metric]["mean"] for s in mine]
            sds = [s[metric]["sd"] for s in mine]
            ax.errorbar(xs, means, yerr=sds, marker="o", ms=3, capsize=2, label=g or None)
            paper = [p for p in exp.extra.get("paper", ())
                     if p["metric"] == metric and p["group"] == g]
            if paper:  # the paper's own numbers, where its text gives them
                ax.plot([p["x"] for p in paper], [p["value"] for p in paper], "x", color="C3",
                        ms=7, mew=1.5, label=f"paper ({g})" if only is None else "paper")
        if exp.kind == "curve":
            ax.set_xscale("log")
        if metric == "success":
            ax.set_ylim(0, 74)
        ax.set_xlabel(exp.xlabel)
        ax.set_ylabel(metric.replace("_", " ") + (" (of 72)" if metric == "success" else ""))
        if only:
            ax.set_title(only, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    spread = "mean ± SD" + (f" over {seeds} seeds" if seeds else " over seeds")
    fig.suptitle(textwrap.fill(f"{exp.title}; {spread}", 55 * cols), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


#: The cases of ``tgng experiment baselines`` (issue 8, item 8): name -> (layouts or an
#: ``islands`` style, sensor, learning steps).
BASELINE_CASES: dict[str, tuple[tuple[str, ...], str, int]] = {
    "teleport-xy-100k": (("teleport",), "xy", 100_000),
    "teleport-xy-1M": (("teleport",), "xy", 1_000_000),
    "islands-xy-100k": (("islands",), "xy", 100_000),  # the five held-out island layouts
    "teleport-distance-1M": (("teleport",), "distance", 1_000_000),
}


def _baseline_models(sensor: str, steps: int, tgng_nodes: float) -> list[tuple[str, Any]]:
    """The baselines of ``tgng experiment baselines`` as (label, model for ``run_seed``).

    θ is the paper's per sensor; δ, β_m and ``max_age`` are TGNG's defaults. GNG gets TGNG's
    node count (``tgng_nodes``, the mean over seeds on the layout) as its size, and Fritzke's
    λ = 100, lowered where needed so that it reaches that size by half the stream.
    """
    from tgng.baselines import GNG, GridMap, SensoryTGNG

    theta = float(PAPER_THETA[sensor])
    tgng = TGNG().get_params()
    n = max(2, round(tgng_nodes))
    return [
        ("GNG", GNG(max_nodes=n, insert_every=min(100, max(1, steps // (2 * n))),
                    max_age=tgng["max_age"], beta_m=tgng["beta_m"])),
        ("TGNG, sensory edges", SensoryTGNG(theta=theta, delta=tgng["delta"],
                                            beta_m=tgng["beta_m"], max_age=tgng["max_age"])),
        ("grid", GridMap(theta=theta, beta_m=tgng["beta_m"])),
    ]


def _baseline_summary(rows: list[dict[str, Any]]) -> dict[str, tuple[float, float]]:
    """Mean and sample SD over runs (layouts x seeds) of the figures the report shows."""
    import numpy as np

    out = {}
    for key in ("success", "edges_per_node", "path_ratio", "planned_length", "nodes", "edges"):
        v = np.array([r[key] for r in rows], dtype=float)
        v = v[np.isfinite(v)]
        out[key] = ((float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0) if len(v)
                    else (math.nan, math.nan))
    return out


def _learn_baseline(cache: _Cache, options: dict[str, Any], described: dict[str, Any],
                    model: Any, steps: int, args: argparse.Namespace,
                    what: str) -> list[SeedResult]:
    """One method on one layout: ``run_seed`` per seed with ``model`` (None: TGNG), or the
    results kept in ``cache``."""
    key = json.dumps([described, repr(model), args.seeds], sort_keys=True, default=str)
    runs = cache.get(key, [steps])
    if runs is None:
        t1 = time.perf_counter()
        print(f"[baselines] {what}: {args.seeds} seeds × {steps:,} steps ...", file=sys.stderr,
              flush=True)
        runs = run_seeds({**options, "model": model}, steps, range(args.seeds), args.jobs)
        cache.put(key, [steps], runs)
        print(f"[baselines] {what}: done in {time.perf_counter() - t1:.1f} s", file=sys.stderr,
              flush=True)
    return [run[0] for run in runs]


def cmd_baselines(args: argparse.Namespace) -> int:
    """``tgng experiment baselines``: TGNG against GNG, TGNG with sensory edges and a grid map
    (:mod:`tgng.baselines`), each learned from the same explorations and scored by the same
    planner, controller and 72 pairs (:func:`tgng.evaluation.run_seed` with ``model=``)."""
    import numpy as np

    from tgng.cli import CLIError
    from tgng.robustness import held_out_layouts

    names = args.cases.split(",") if args.cases else list(BASELINE_CASES)
    unknown = sorted(set(names) - set(BASELINE_CASES))
    if unknown:
        raise CLIError(f"unknown cases {unknown}; known: {', '.join(BASELINE_CASES)}", status=2)
    cache = _Cache(os.path.join(args.out, "cache") if args.resume else None)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for name in names:
        where, sensor, budget = BASELINE_CASES[name]
        layouts = [lay for lay in held_out_layouts() if ":islands:" in lay] \
            if where == ("islands",) else list(where)
        steps = max(1, round(budget * args.scale))
        for layout in layouts:
            options, described = _options({"maze": layout, "sensor": sensor}, cache)
            what = f"{name} {layout}"
            tgng = _learn_baseline(cache, options, described, None, steps, args, f"{what} TGNG")
            size = float(np.mean([r.score.nodes for r in tgng]))
            methods = [("TGNG", None, tgng)] + [
                (label, model, _learn_baseline(cache, options, described, model, steps, args,
                                               f"{what} {label}"))
                for label, model in _baseline_models(sensor, steps, size)]
            for label, model, results in methods:
                for r in results:
                    s = r.score
                    rows.append({"case": name, "method": label, "layout": layout,
                                 "sensor": sensor, "steps": steps, "seed": r.seed,
                                 "model": repr(model) if model is not None else "TGNG",
                                 "success": s.success, "nodes": s.nodes, "edges": s.edges,
                                 "edges_per_node": s.edges / s.nodes if s.nodes else math.nan,
                                 "path_ratio": s.path_ratio, "planned_length": s.planned_length,
                                 "seconds": r.seconds})
    summary = []
    head = (f"{'case':<22} {'method':<20} {'success /72':>13} {'edges/node':>12} "
            f"{'path ratio':>12} {'nodes':>7} {'runs':>5}")
    lines = [head, "-" * len(head)]
    for name in names:
        for label in dict.fromkeys(r["method"] for r in rows if r["case"] == name):
            mine = [r for r in rows if r["case"] == name and r["method"] == label]
            stats = _baseline_summary(mine)
            summary.append({"case": name, "method": label, "runs": len(mine),
                            **{k: {"mean": m, "sd": sd} for k, (m, sd) in stats.items()}})
            lines.append(f"{name:<22} {label:<20} {stats['success'][0]:>6.1f} ± "
                         f"{stats['success'][1]:<4.1f} {stats['edges_per_node'][0]:>5.2f} ± "
                         f"{stats['edges_per_node'][1]:<4.2f}"
                         f" {stats['path_ratio'][0]:>5.2f} ± {stats['path_ratio'][1]:<4.2f}"
                         f" {stats['nodes'][0]:>7.0f} {len(mine):>5}")
    seconds = time.perf_counter() - t0
    payload = {"experiment": "baselines", "command": " ".join(sys.argv), "seeds": args.seeds,
               "scale": args.scale, "seconds": seconds, "summary": summary, "rows": rows}
    base = os.path.join(args.out, "baselines")
    with open(base + ".json", "w") as fh:
        json.dump(payload, fh, indent=1, default=str)
    with open(base + ".csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print("Baselines (issue 8, item 8): mean ± SD over layouts × seeds")
    print("\n".join(lines))
    print(f"baselines: {seconds:.1f} s; wrote {base}.json, {base}.csv")
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    """``tgng experiment robustness``: the training / held-out protocol (tgng.robustness)."""
    from tgng import robustness

    learner = dict(args.set)
    result = robustness.run_protocol(
        args.split, cases=args.cases.split(",") if args.cases else None, seeds=args.seeds,
        jobs=args.jobs, n_training=args.layouts, learner=learner, scale=args.scale,
        log=sys.stderr, mode=args.mode)
    result["command"] = " ".join(sys.argv)
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, f"robustness-{args.split}")
    with open(base + ".json", "w") as fh:
        json.dump(result, fh, indent=1, default=str)
    rows = [row for case in result["cases"].values() for row in case["rows"]]
    with open(base + ".csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(robustness.format_report(result))
    print(f"wrote {base}.json, {base}.csv")
    return 0


def parse_setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` with VALUE read as JSON where it parses (0.3, "auto", null), else text: the
    type of every ``--set`` option (``tgng experiment`` and the training benchmarks)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


#: The layouts of ``tgng experiment change`` by default: two paper layouts (the empty room
#: has no passage to close) and one held-out generated layout per style.
CHANGE_LAYOUTS = ("maze", "teleport", "generated:rooms:1000", "generated:corridors:1001",
                  "generated:caves:1010", "generated:islands:1003")


def cmd_change(args: argparse.Namespace) -> int:
    """``tgng experiment change``: close a passage or remove a teleporter pair after
    learning, keep exploring, score again (tgng.change)."""
    from tgng import change

    layouts = args.mazes.split(",") if args.mazes else list(CHANGE_LAYOUTS)
    t0 = time.perf_counter()
    rows = change.run_changes(layouts, seeds=args.seeds, jobs=args.jobs, learner=dict(args.set),
                              steps=max(1, round(100_000 * args.scale)),
                              failed_moves=not args.no_failed_moves, noise=args.noise,
                              drives=args.drives, drive_mode=args.drive_mode)
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, "change")
    with open(base + ".json", "w") as fh:
        json.dump({"command": " ".join(sys.argv), "seconds": time.perf_counter() - t0,
                   "rows": rows}, fh, indent=1, default=str)
    print(change.format_changes(rows))
    print(f"wrote {base}.json")
    return 0


def cmd_sensitivity(args: argparse.Namespace) -> int:
    """``tgng experiment sensitivity``: one-parameter sweeps and the paper's "slightly better"
    claims as paired tests (tgng.sensitivity)."""
    from tgng import sensitivity

    t0 = time.perf_counter()
    blocks = sensitivity.BLOCKS * args.scale
    rows = [row for name in sensitivity.SWEEPS
            for row in sensitivity.run_sweep(name, seeds=args.seeds, jobs=args.jobs,
                                             learner=dict(args.set), blocks=blocks)]
    comparisons = ([] if args.scale != 1.0 else
                   [sensitivity.run_comparison(i, seeds=args.seeds, jobs=args.jobs)
                    for i in range(len(sensitivity.COMPARISONS))])
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, "sensitivity")
    with open(base + ".json", "w") as fh:
        json.dump({"command": " ".join(sys.argv), "seconds": time.perf_counter() - t0,
                   "sweeps": rows, "comparisons": comparisons}, fh, indent=1, default=str)
    print(sensitivity.format_sweeps(rows, comparisons))
    print(f"wrote {base}.json")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    """``tgng experiment NAME``: run one experiment (or ``all``) and write its files."""
    if args.name == "robustness":
        return cmd_robustness(args)
    if args.name == "baselines":
        return cmd_baselines(args)
    if args.name == "change":
        return cmd_change(args)
    if args.name == "sensitivity":
        return cmd_sensitivity(args)
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    cache = _Cache(os.path.join(args.out, "cache") if args.resume else None)
    t0 = time.perf_counter()
    for name in names:
        run_experiment(name, seeds=args.seeds, out=args.out, jobs=args.jobs, scale=args.scale,
                       plot=not args.no_plot, cache=cache)
    if len(names) > 1:
        total = time.perf_counter() - t0
        print(f"all {len(names)} experiments: {total:.1f} s ({total / 60:.1f} min), "
              f"{args.jobs} jobs")
        with open(os.path.join(args.out, "all.json"), "w") as fh:
            json.dump({"command": " ".join(sys.argv), "seconds": total, "jobs": args.jobs,
                       "seeds": args.seeds, "scale": args.scale, "experiments": names}, fh)
    return 0


_scale = number(0)  # a finite number > 0, with a readable message otherwise


def add_parser(subparsers: argparse._SubParsersAction[ArgumentParser]) -> None:
    """Register ``tgng experiment`` (called by :func:`tgng.cli.build_parser`)."""
    names = _in_figure_order()
    lines = [f"  {n:<7} {EXPERIMENTS[n].title}" for n in names]
    p = subparsers.add_parser(
        "experiment", help="reproduce a figure or table of section III",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Reproduce one experiment of section III (or all of them): learn maps "
                    "per seed and setting, score them on the 72 start-goal pairs, write "
                    "OUT/NAME.csv, OUT/NAME.json and OUT/NAME.png, and print mean ± SD "
                    "(the experiments beyond the paper write OUT/NAME.json, robustness and "
                    "baselines OUT/NAME.csv too, and print a table).\n\n"
                    "experiments:\n" + "\n".join(lines)
                    + "\n  all     every experiment above (shared settings learned once; "
                      "the x,y-only experiments run first)"
                    + "\n  robustness  beyond the paper: defaults chosen on training layouts, "
                      "reported on held-out ones (docs/robustness.md)"
                    + "\n  baselines   TGNG against GNG, TGNG with sensory edges and a grid "
                      "map (docs/baselines.md)"
                    + "\n  change      a world that changes: a passage closes or a teleporter "
                      "goes after 100,000 steps (docs/robustness.md)"
                    + "\n  sensitivity one-parameter sweeps with 95% CIs and paired tests "
                      "(docs/robustness.md; the paired comparisons only at --scale 1)")
    extra = ["all", "robustness", "baselines", "change", "sensitivity"]
    p.add_argument("name", choices=[*names, *extra], metavar="NAME",
                   help="one of: " + ", ".join([*names, *extra]))
    p.add_argument("--seeds", type=_positive_int, default=10,
                   help="seeds 0..N-1 per setting (default: 10, as in the paper)")
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="seeds run in parallel processes (default: 1)")
    p.add_argument("--scale", type=_scale, default=1.0,
                   help="factor on every learning checkpoint, for quick plumbing checks: "
                        "e.g. 0.002 turns 1,000,000 steps into 2,000 (default: 1, the paper's "
                        "budget)")
    p.add_argument("--resume", action="store_true",
                   help="keep each setting's results in OUT/cache/ and reuse them: an "
                        "interrupted run continues where it stopped (delete the folder after "
                        "changing the library)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG (no matplotlib needed)")
    r = p.add_argument_group("robustness only")
    r.add_argument("--split", choices=("held-out", "training"), default="held-out",
                   help="layouts to run on: the held-out ones (generated seeds 1000-1019 and "
                        "the paper's) or the training ones (generated seeds 0-99) "
                        "(default: held-out)")
    r.add_argument("--cases", default=None, metavar="A,B",
                   help="cases to run, comma-separated (default: all; see tgng.robustness.CASES"
                        "; for baselines, tgng.experiments.BASELINE_CASES)")
    r.add_argument("--layouts", type=_positive_int, default=100,
                   help="training layouts to use, seeds 0..N-1 (default: 100)")
    r.add_argument("--set", type=parse_setting, action="append", default=[], metavar="KEY=VALUE",
                   help="a TGNG parameter to override, e.g. min_share=0.3 (repeatable; tune "
                        "on the training split only)")
    r.add_argument("--mode", choices=MODES, default="weighted", help=MODE_HELP)
    c = p.add_argument_group("change only")
    c.add_argument("--mazes", default=None, metavar="A,B",
                   help="layouts, comma-separated (default: " + ",".join(CHANGE_LAYOUTS) + ")")
    c.add_argument("--no-failed-moves", action="store_true",
                   help="explore as the paper's robot, which never tries a step into a wall "
                        "(default: the robot streams its failed moves)")
    c.add_argument("--noise", type=_noise, default=0.0, metavar="SIGMA",
                   help="x,y sensor noise (blocks) while exploring, driving and scoring "
                        "(default: 0)")
    c.add_argument("--drive-mode", choices=DRIVE_MODES, default="plan",
                   help="how the driven runs choose their motor: the plan's next edge, or the "
                        "controller's weighted or best (default: plan)")
    c.add_argument("--drives", type=_positive_int, default=1, metavar="N",
                   help="drive a pair whose plan still crosses after its drive again from its "
                        "start, up to N drives in all (default: 1)")
    p.set_defaults(func=cmd_experiment)
