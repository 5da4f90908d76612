"""Sensitivity of the map to its parameters, with 95% confidence intervals and paired tests.

Each sweep changes one parameter from the defaults (:class:`tgng.learner.TGNG`, θ
``"auto"`` among them, and the planner's γ) and learns the teleporter maze with the same
seeds, so the values of a sweep are compared seed by seed (the same seed explores from
the same start with the same random generator). For each value the report gives the mean
success out of 72, its 95% confidence interval over seeds (t distribution), and the paired
difference from the default value with a Wilcoxon signed-rank test.

:data:`COMPARISONS` are the paper's "slightly better" claims, as paired tests: the control
mode (averaging at control against the best edge, Fig. 4) on the same maps, and distance
sensors against x,y (Fig. 6) on the same explorations.

``tgng experiment sensitivity`` runs it (docs/robustness.md, section 8).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from tgng.evaluation import score_map, step_limit
from tgng.learner import TGNG
from tgng.planner import GAMMA
from tgng.robustness import ci95
from tgng.world.env import STEP_LENGTH, explore

__all__ = ["SWEEPS", "COMPARISONS", "paired", "run_sweep", "run_comparison", "format_sweeps"]

#: Values per swept parameter; the default of each is among them.
SWEEPS: dict[str, tuple[Any, ...]] = {
    "delta": (0.1, 0.2, 0.3, 0.5, 0.8),
    "beta_m": (0.01, 0.02, 0.05, 0.1, 0.2),
    "max_age": (25, 50, 100, 200, None),
    "gamma": (0.5, 0.7, 0.8, 0.9, 0.95),
    "step_length": (0.2, 0.3, 0.5, 0.7),
    "confidence": (0.0, 1.0, 3.0, 6.0),
    "confidence_share": (0.3, 0.5, 0.7, 1.0),
    "adapt": (0.0, 0.02, 0.05, 0.1),
}
#: Defaults of the swept values that are not TGNG parameters.
_DEFAULTS = {"gamma": GAMMA, "step_length": STEP_LENGTH}
#: Blocks travelled while learning (100,000 steps at the default step of 0.5).
BLOCKS = 50_000.0

#: The paper's "slightly better" claims: (name, layout, what differs, learning steps).
COMPARISONS: tuple[tuple[str, str, str, int], ...] = (
    ("weighted vs best control (Fig. 4)", "teleport", "mode", 1_000_000),
    ("distance vs x,y sensors (Fig. 6), maze", "maze", "sensor", 1_000_000),
    ("distance vs x,y sensors (Fig. 6), teleport", "teleport", "sensor", 1_000_000),
)


def _default(name: str) -> Any:
    return _DEFAULTS[name] if name in _DEFAULTS else TGNG().get_params()[name]


def paired(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """Paired comparison of per-seed figures ``a`` and ``b``.

    Parameters
    ----------
    a, b : sequence of float
        One figure per seed, in the same seed order.

    Returns
    -------
    dict
        ``diff``, the mean of :math:`d_s = a_s - b_s`; ``diff_lo``, ``diff_hi``, its 95%
        confidence interval (t distribution); ``p``, the two-sided Wilcoxon signed-rank
        p-value (1 when every :math:`d_s` is 0; zero differences are split between the signs).
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    lo, hi = ci95(d)
    p = 1.0 if not np.any(d) else float(stats.wilcoxon(d, zero_method="zsplit").pvalue)
    return {"diff": float(d.mean()), "diff_lo": lo, "diff_hi": hi, "p": p}


def _score(layout: str, seed: int, *, learner: dict[str, Any], gamma: float = GAMMA,
           step_length: float = STEP_LENGTH, sensor: str = "xy", steps: int | None = None,
           modes: Sequence[str] = ("weighted",), blocks: float = BLOCKS) -> list[int]:
    """Success of one seed's map, per control mode (``steps``, or ``blocks`` travelled)."""
    n = round(blocks / step_length) if steps is None else steps
    traj = explore(layout, n, sensor=sensor, step_length=step_length, seed=seed)
    model = TGNG(**learner).fit(traj.sensors, traj.motors, traj.resets)
    graph = model.graph()
    return [score_map(graph, layout, sensor=sensor, mode=mode, gamma=gamma,
                      max_steps=step_limit(step_length), max_step=step_length,
                      seed=seed).success for mode in modes]


def _run(tasks: list[tuple[str, int, dict[str, Any]]], jobs: int) -> list[list[int]]:
    """:func:`_score` of each (layout, seed, keyword arguments), in ``jobs`` processes."""
    if jobs <= 1:
        return [_score(layout, seed, **kw) for layout, seed, kw in tasks]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(jobs) as pool:
        futures = [pool.submit(_score, layout, seed, **kw) for layout, seed, kw in tasks]
        return [f.result() for f in futures]


def run_sweep(name: str, *, layout: str = "teleport", seeds: int = 10, jobs: int = 1,
              learner: dict[str, Any] | None = None,
              blocks: float = BLOCKS) -> list[dict[str, Any]]:
    """Sweep one parameter, the others at their defaults.

    Parameters
    ----------
    name : str
        A key of :data:`SWEEPS` (a TGNG parameter, ``gamma`` or ``step_length``).
    layout : str
        The maze learned and scored.
    seeds : int
        Seeds ``0 .. seeds-1``, the same for every value.
    jobs : int
        Processes.
    learner : dict, optional
        TGNG parameters that differ from the defaults for every value.
    blocks : float
        Distance travelled while learning (steps = blocks / step length).

    Returns
    -------
    list of dict
        One row per value: ``success`` per seed, ``mean``, its 95% CI (``lo``, ``hi``),
        ``default``, and :func:`paired` against the default value.
    """
    tasks = []
    for value in SWEEPS[name]:
        for seed in range(seeds):
            kwargs: dict[str, Any] = {"learner": dict(learner or {}), "blocks": blocks}
            if name in _DEFAULTS:
                kwargs[name] = value
            else:
                kwargs["learner"][name] = value
            tasks.append((layout, seed, kwargs))
    results = iter(_run(tasks, jobs))
    per_value = {value: [next(results)[0] for _ in range(seeds)] for value in SWEEPS[name]}
    base = per_value[_default(name)]
    rows = []
    for value, success in per_value.items():
        lo, hi = ci95(success)
        rows.append({"parameter": name, "value": value, "default": value == _default(name),
                     "seeds": seeds, "success": success, "mean": float(np.mean(success)),
                     "lo": lo, "hi": hi, **paired(success, base)})
    return rows


def run_comparison(index: int, *, seeds: int = 10, jobs: int = 1) -> dict[str, Any]:
    """One of :data:`COMPARISONS`, as a paired test.

    Parameters
    ----------
    index : int
        Position in :data:`COMPARISONS`.
    seeds, jobs : int
        Seeds ``0 .. seeds-1``; processes.

    Returns
    -------
    dict
        The comparison's name, per-seed figures ``a`` (the claimed better setting) and ``b``,
        their means, and :func:`paired` of ``a`` against ``b``.
    """
    name, layout, what, steps = COMPARISONS[index]
    if what == "mode":
        both = _run([(layout, s, {"learner": {}, "steps": steps, "modes": ("weighted", "best")})
                     for s in range(seeds)], jobs)
        a, b = [x[0] for x in both], [x[1] for x in both]
    else:
        res = _run([(layout, s, {"learner": {}, "steps": steps, "sensor": sensor})
                    for sensor in ("distance", "xy") for s in range(seeds)], jobs)
        a, b = [x[0] for x in res[:seeds]], [x[0] for x in res[seeds:]]
    return {"comparison": name, "steps": steps, "seeds": seeds, "a": a, "b": b,
            "mean_a": float(np.mean(a)), "mean_b": float(np.mean(b)), **paired(a, b)}


def format_sweeps(rows: Sequence[dict[str, Any]],
                  comparisons: Sequence[dict[str, Any]] = ()) -> str:
    """The sweeps and comparisons as text tables."""
    lines = [f"{'parameter':<12} {'value':>6} {'success (95% CI)':>22} "
             f"{'paired diff (95% CI)':>24} {'Wilcoxon p':>10}"]
    for r in rows:
        mark = "*" if r["default"] else " "
        lines.append(f"{r['parameter']:<12} {str(r['value']):>5}{mark} "
                     f"{r['mean']:6.1f} [{r['lo']:5.1f}, {r['hi']:5.1f}]".ljust(42)
                     + f" {r['diff']:+6.1f} [{r['diff_lo']:+5.1f}, {r['diff_hi']:+5.1f}]"
                     f" {r['p']:10.3f}")
    for c in comparisons:
        lines.append(f"{c['comparison']}: {c['mean_a']:.1f} vs {c['mean_b']:.1f}, "
                     f"diff {c['diff']:+.2f} [{c['diff_lo']:+.2f}, {c['diff_hi']:+.2f}], "
                     f"Wilcoxon p = {c['p']:.3f} ({c['seeds']} seeds)")
    return "\n".join(lines) + ("\n* the default" if rows else "")


