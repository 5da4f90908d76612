"""The ``tgng`` command: evaluate, experiment, serve, explore."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial

from tgng.controller import MODES
from tgng.evaluation import MAX_STEPS, SeedResult, run_seed, summarize
from tgng.learner import ASSOCIATIONS, TGNG
from tgng.planner import GAMMA, Constraints, parse_direction
from tgng.world import SENSORS, STEP_LENGTH

#: The paper's thresholds per sensor kind (sections III-B and III-C).
DEFAULT_THETA = {"xy": 0.4, "distance": 5.0}


def _penalty(text: str) -> tuple[str, float]:
    key, _, value = text.partition("=")
    try:
        parse_direction(key, 2)
        p = float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected DIRECTION=PENALTY, e.g. +x=0.5 "
                                         f"({exc})") from None
    if not 0 <= p <= 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the penalty must be in [0, 1]")
    return key, p


def _theta(text: str) -> float | str:
    if text == "auto":
        return text
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError("theta must be a number > 0 or 'auto'")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be an integer >= 1")
    return value


def add_learning_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that learns and scores maps."""
    defaults = TGNG().get_params()
    parser.add_argument("--maze", default="teleport",
                        help="a shipped layout (empty, maze, teleport) or a layout file "
                             "(default: teleport)")
    parser.add_argument("--sensor", choices=SENSORS, default="xy",
                        help="xy: absolute position; distance: eight wall distances (default: xy)")
    parser.add_argument("--theta", type=_theta, default=None,
                        help="insertion threshold theta_eps, or 'auto' (default: 0.4 for xy, "
                             "5 for distance)")
    parser.add_argument("--delta", type=float, default=defaults["delta"],
                        help=f"leak delta of the error filter, eq. 1 "
                             f"(default: {defaults['delta']})")
    parser.add_argument("--beta-m", type=float, default=defaults["beta_m"],
                        help=f"motor learning rate beta_m, eq. 2 "
                             f"(default: {defaults['beta_m']})")
    parser.add_argument("--max-age", type=int, default=defaults["max_age"],
                        help=f"edge age limit; 0 keeps edges forever "
                             f"(default: {defaults['max_age']})")
    parser.add_argument("--association", choices=ASSOCIATIONS, default=defaults["association"],
                        help="edges learned per step: the winner edge or all trajectory edges "
                             f"(default: {defaults['association']})")
    parser.add_argument("--mode", choices=MODES, default="weighted",
                        help="motor selection at control: activity-weighted average or best edge "
                             "(default: weighted)")
    parser.add_argument("--noise", type=float, default=0.0,
                        help="standard deviation of Gaussian sensor noise, sensor units "
                             "(default: 0)")
    parser.add_argument("--penalty", type=_penalty, action="append", default=[],
                        metavar="DIR=P", help="direction penalty at planning, e.g. +x=0.5 "
                                              "(repeatable)")
    parser.add_argument("--gamma", type=float, default=GAMMA,
                        help=f"activity propagation factor gamma, eq. 3 (default: {GAMMA})")
    parser.add_argument("--max-steps", type=_positive_int, default=MAX_STEPS,
                        help=f"step limit of one goal-directed run (default: {MAX_STEPS})")
    parser.add_argument("--step-length", type=float, default=STEP_LENGTH,
                        help=f"exploration step length in blocks (default: {STEP_LENGTH})")
    parser.add_argument("--jobs", type=_positive_int, default=1,
                        help="seeds run in parallel processes (default: 1)")


def learning_options(args: argparse.Namespace) -> dict:
    """Keyword arguments of :func:`tgng.evaluation.run_seed` from parsed options."""
    theta = DEFAULT_THETA[args.sensor] if args.theta is None else args.theta
    return {
        "maze": args.maze,
        "sensor": args.sensor,
        "noise": args.noise,
        "learner": {"theta": theta, "delta": args.delta, "beta_m": args.beta_m,
                    "association": args.association, "max_age": args.max_age or None},
        "mode": args.mode,
        "constraints": Constraints(dict(args.penalty)) if args.penalty else None,
        "gamma": args.gamma,
        "max_steps": args.max_steps,
        "step_length": args.step_length,
    }


def run_seeds(options: dict, steps: int | Sequence[int], seeds: Sequence[int],
              jobs: int = 1) -> list[list[SeedResult]]:
    """:func:`run_seed` for each seed (in ``jobs`` processes), in seed order."""
    work = partial(_run_one, options, steps)
    if jobs == 1:
        return [work(s) for s in seeds]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(work, seeds))


def _run_one(options: dict, steps, seed: int) -> list[SeedResult]:
    TGNG(**options["learner"]).validate_params()
    return run_seed(steps=steps, seed=seed, **options)


def format_table(rows: list[tuple[str, dict]], pairs: int = 72) -> str:
    """A text table of mean +- SD figures, one row per labelled summary."""
    head = (f"{'setting':<28} {'success /' + str(pairs):>14} {'path ratio':>13} "
            f"{'nodes':>14} {'edges':>15} {'seconds':>8}")
    lines = [head, "-" * len(head)]
    def pm(s: dict, key: str, fmt: str) -> str:
        mean, sd = s[key]
        return f"{mean:{fmt}} ± {sd:{fmt}}"

    for label, s in rows:
        lines.append(f"{label:<28} {pm(s, 'success', '.1f'):>14} "
                     f"{pm(s, 'path_ratio', '.2f'):>13} {pm(s, 'nodes', '.0f'):>14} "
                     f"{pm(s, 'edges', '.0f'):>15} {s['seconds'][0]:>8.1f}")
    return "\n".join(lines)


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``tgng evaluate``: learn with each seed, run the 72 goals, print mean ± SD."""
    options = learning_options(args)
    t0 = time.perf_counter()
    results = [r[0] for r in run_seeds(options, args.steps, range(args.seeds), args.jobs)]
    summary = summarize(results)
    label = f"{args.maze} {args.sensor} {args.steps:,} steps"
    print(format_table([(label, summary)]))
    print(f"{len(results)} seeds in {time.perf_counter() - t0:.1f} s")
    if args.json:
        payload = {
            "command": " ".join(sys.argv),
            "options": {k: v for k, v in options.items() if k != "constraints"}
            | {"penalties": dict(args.penalty), "steps": args.steps, "seeds": args.seeds},
            "summary": {k: {"mean": m, "sd": s} for k, (m, s) in summary.items()},
            "seeds": [r.as_dict() for r in results],
        }
        with open(args.json, "w") as fh:
            json.dump(payload, fh, indent=2)
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``tgng`` command."""
    parser = argparse.ArgumentParser(prog="tgng", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="learn maps and score them on the 72 goals (section III)",
                        description="Learn a map per seed by random exploration, then run the "
                                    "72 start-goal pairs of section III in closed loop and print "
                                    "success (mean ± SD out of 72), path length relative to the "
                                    "approximate optimal, node and edge counts, and seconds.")
    ev.add_argument("--steps", type=_positive_int, default=100_000,
                    help="learning steps per seed (default: 100000)")
    ev.add_argument("--seeds", type=_positive_int, default=10,
                    help="seeds 0..N-1 (default: 10)")
    ev.add_argument("--json", metavar="OUT", help="also write the figures, per seed, as JSON")
    add_learning_arguments(ev)
    ev.set_defaults(func=cmd_evaluate)
    for module, names in (("tgng.experiments", ("add_parser",)),
                          ("service.cli", ("add_serve_parser", "add_explore_parser"))):
        try:
            mod = __import__(module, fromlist=list(names))
        except ModuleNotFoundError:  # optional part not installed (e.g. the service extra)
            continue
        for name in names:
            getattr(mod, name)(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tgng`` console script."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
