"""The ``tgng`` command: learn sensorimotor maps, score them, reproduce the paper, serve them.

``tgng evaluate`` learns a map per seed and scores it on the 72 start-goal pairs of section III;
``tgng experiment NAME`` reproduces one figure or table of the paper. ``tgng serve`` runs the map
service and ``tgng explore`` drives a running service with the simulator; these two need the
service extra (``pip install 'tgng[service]'``). ``tgng COMMAND --help`` lists a command's
options. An error is reported in one line; ``tgng --debug COMMAND ...`` shows its traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import textwrap
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from importlib.metadata import entry_points
from typing import Any, NoReturn

from tgng.controller import MODES
from tgng.evaluation import MAX_STEPS, SeedResult, run_seed, summarize
from tgng.exceptions import TGNGError
from tgng.learner import ASSOCIATIONS, TGNG
from tgng.planner import GAMMA, Constraints, parse_direction
from tgng.world import LAYOUTS, SENSORS, STEP_LENGTH, Maze

#: The service's subcommands, registered through the ``tgng.commands`` entry points of
#: pyproject.toml (``service.cli``), in the order ``tgng --help`` lists them.
SERVICE_COMMANDS = ("serve", "explore", "keys")

#: The paper's thresholds per sensor kind (sections III-B and III-C).
DEFAULT_THETA = {"xy": 0.4, "distance": 5.0}


class CLIError(TGNGError):
    """A command cannot do what it was asked; :func:`main` prints it as one line.

    Parameters
    ----------
    message : str
        What went wrong and what to do about it, in one line.
    status : int
        The exit status of the command (default 1).
    """

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose usage errors are one line on stderr.

    The standard parser prints the whole usage block before the error; this one
    prints only ``PROG: error: MESSAGE (see PROG --help)`` and exits with status 2.
    Subparsers made by :meth:`add_subparsers` are of this class too.
    """

    def error(self, message: str) -> NoReturn:
        """Print ``message`` as one line and exit with status 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def plain(text: str | None) -> str:
    """Strip reStructuredText inline markup from a docstring for ``--help``.

    Parameters
    ----------
    text : str or None
        A docstring; ``None`` gives an empty string.

    Returns
    -------
    str
        The text with ``:role:`target``` and double or single backquotes removed.

    Examples
    --------
    >>> plain("The ``tgng`` command, see :func:`tgng.cli.main`.")
    'The tgng command, see tgng.cli.main.'
    """
    text = re.sub(r":[a-z:]+:`~?([^`]+)`", r"\1", text or "")
    return re.sub(r"``?([^`]+)``?", r"\1", text)


def integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[low, high]``, with a readable error otherwise.

    Parameters
    ----------
    low : int
        The least value accepted.
    high : int, optional
        The greatest value accepted (default: no limit).

    Returns
    -------
    callable
        ``str -> int``, raising ``argparse.ArgumentTypeError`` on any other text.

    Examples
    --------
    >>> integer(1)("3")
    3
    >>> integer(1)("abc")
    Traceback (most recent call last):
    argparse.ArgumentTypeError: expected an integer >= 1, got 'abc'
    """
    bounds = f">= {low}" if high is None else f"from {low} to {high}"

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected an integer {bounds}, got {text!r}")
        return value

    return convert


def number(low: float, high: float | None = None, *, low_closed: bool = False,
           high_closed: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in an interval, with a readable error otherwise.

    Parameters
    ----------
    low : float
        The lower end of the interval.
    high : float, optional
        The upper end (default: no limit).
    low_closed, high_closed : bool
        Whether the ends themselves are accepted (default: open interval).

    Returns
    -------
    callable
        ``str -> float``, raising ``argparse.ArgumentTypeError`` on any other text.

    Examples
    --------
    >>> number(0, 1, high_closed=True)("0.5")
    0.5
    >>> number(0, 1, high_closed=True)("5")
    Traceback (most recent call last):
    argparse.ArgumentTypeError: expected a number in (0, 1], got '5'
    """
    if high is None:
        bounds = f"{'>=' if low_closed else '>'} {low:g}"
    else:
        bounds = f"in {'[' if low_closed else '('}{low:g}, {high:g}{']' if high_closed else ')'}"

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        ok = (math.isfinite(value) and (value >= low if low_closed else value > low)
              and (high is None or (value <= high if high_closed else value < high)))
        if not ok:
            raise argparse.ArgumentTypeError(f"expected a number {bounds}, got {text!r}")
        return value

    return convert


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


def theta(text: str) -> float | str:
    """An argparse ``type``: the insertion threshold, a number > 0 or ``"auto"``.

    Examples
    --------
    >>> theta("auto"), theta("0.4")
    ('auto', 0.4)
    """
    if text == "auto":
        return text
    try:
        return number(0)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected a number > 0 or 'auto', got {text!r}") from None


def maze(text: str) -> str:
    """An argparse ``type``: a layout that :meth:`tgng.world.Maze.load` can load.

    The layout is loaded once to check it; the name or path is returned as given.

    Examples
    --------
    >>> maze("teleport")
    'teleport'
    """
    try:
        Maze.load(text)
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


_positive_int = integer(1)  # the name tgng.experiments imports


def add_learning_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that learns and scores maps."""
    defaults = TGNG().get_params()
    parser.add_argument("--maze", type=maze, default="teleport",
                        help=f"a shipped layout ({', '.join(LAYOUTS)}) or a layout file "
                             "(default: teleport)")
    parser.add_argument("--sensor", choices=SENSORS, default="xy",
                        help="xy: absolute position; distance: eight wall distances (default: xy)")
    parser.add_argument("--theta", type=theta, default=None,
                        help="insertion threshold theta_eps, or 'auto' (default: 0.4 for xy, "
                             "5 for distance)")
    parser.add_argument("--delta", type=number(0, 1, high_closed=True),
                        default=defaults["delta"],
                        help=f"leak delta of the error filter, eq. 1, in (0, 1] "
                             f"(default: {defaults['delta']})")
    parser.add_argument("--beta-m", type=number(0, 1, high_closed=True),
                        default=defaults["beta_m"],
                        help=f"motor learning rate beta_m, eq. 2, in (0, 1] "
                             f"(default: {defaults['beta_m']})")
    parser.add_argument("--max-age", type=integer(0), default=defaults["max_age"],
                        help=f"edge age limit; 0 keeps edges forever "
                             f"(default: {defaults['max_age']})")
    parser.add_argument("--association", choices=ASSOCIATIONS, default=defaults["association"],
                        help="edges learned per step: the winner edge or all trajectory edges "
                             f"(default: {defaults['association']})")
    parser.add_argument("--mode", choices=MODES, default="weighted",
                        help="motor selection at control: activity-weighted average or best edge "
                             "(default: weighted)")
    parser.add_argument("--noise", type=number(0, low_closed=True), default=0.0,
                        help="standard deviation of Gaussian sensor noise, sensor units "
                             "(default: 0)")
    parser.add_argument("--penalty", type=_penalty, action="append", default=[],
                        metavar="DIR=P", help="direction penalty at planning, e.g. +x=0.5 "
                                              "(repeatable)")
    parser.add_argument("--gamma", type=number(0, 1), default=GAMMA,
                        help=f"activity propagation factor gamma, eq. 3, in (0, 1) "
                             f"(default: {GAMMA})")
    parser.add_argument("--max-steps", type=_positive_int, default=None,
                        help=f"step limit of one goal-directed run (default: {MAX_STEPS} at "
                             f"step length {STEP_LENGTH}, scaled to walk the same distance at "
                             "another step length)")
    parser.add_argument("--step-length", type=number(0, 1), default=STEP_LENGTH,
                        help=f"exploration step length in blocks, in (0, 1) "
                             f"(default: {STEP_LENGTH})")
    parser.add_argument("--jobs", type=_positive_int, default=1,
                        help="seeds run in parallel processes (default: 1)")


def learning_options(args: argparse.Namespace) -> dict[str, Any]:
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


def check_learner(options: dict[str, Any]) -> None:
    """Fail before a long exploration if the learner parameters are not valid.

    Parameters
    ----------
    options : dict
        Keyword arguments of :func:`tgng.evaluation.run_seed`, as made by
        :func:`learning_options`.

    Raises
    ------
    CLIError
        The message of :meth:`tgng.learner.TGNG.validate_params`, in one line.
    """
    try:
        TGNG(**options["learner"]).validate_params()
    except (TypeError, ValueError) as exc:
        raise CLIError(f"invalid learner parameters: {exc}", status=2) from exc


def run_seeds(options: dict[str, Any], steps: int | Sequence[int], seeds: Sequence[int],
              jobs: int = 1) -> list[list[SeedResult]]:
    """:func:`run_seed` for each seed (in ``jobs`` processes), in seed order.

    Raises
    ------
    CLIError
        If the learner parameters are not valid (checked once, before any seed runs).
    """
    check_learner(options)
    work = partial(_run_one, options, steps)
    if jobs == 1:
        return [work(s) for s in seeds]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(work, seeds))


def _run_one(options: dict[str, Any], steps: int | Sequence[int],
             seed: int) -> list[SeedResult]:
    return run_seed(steps=steps, seed=seed, **options)


def format_table(rows: list[tuple[str, dict[str, tuple[float, float]]]],
                 pairs: int = 72) -> str:
    """A text table of mean +- SD figures, one row per labelled summary."""
    head = (f"{'setting':<28} {'success /' + str(pairs):>14} {'path ratio':>13} "
            f"{'nodes':>14} {'edges':>15} {'seconds':>8}")
    lines = [head, "-" * len(head)]
    def pm(s: dict[str, tuple[float, float]], key: str, fmt: str) -> str:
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
    if args.json:
        folder = os.path.dirname(os.path.abspath(args.json))
        if not os.path.isdir(folder):
            raise CLIError(f"cannot write --json {args.json}: no folder {folder}", status=2)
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
        try:
            with open(args.json, "w") as fh:
                json.dump(payload, fh, indent=2)
        except OSError as exc:
            raise CLIError(f"cannot write --json {args.json}: {exc.strerror}") from exc
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``tgng`` command.

    The service's subcommands (``serve``, ``explore``, ``keys``) come from the
    ``tgng.commands`` entry points the package declares, so the library never
    imports the service: each entry point's module imports nothing optional, and
    its commands check for the service extra when they run (see
    :mod:`service.cli`).
    """
    # Imported here, not at the top: it imports this module.
    from tgng.experiments import add_parser as add_experiment_parser

    debug = "show the traceback of an error rather than its one-line message"
    paragraphs = plain(__doc__).strip().split("\n\n")
    parser = ArgumentParser(prog="tgng", formatter_class=argparse.RawDescriptionHelpFormatter,
                            description="\n\n".join(textwrap.fill(p, 79) for p in paragraphs))
    parser.add_argument("--debug", action="store_true", help=debug)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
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
    add_experiment_parser(sub)
    for name in SERVICE_COMMANDS:  # in this order, whatever order the metadata lists them in
        for ep in entry_points(group="tgng.commands", name=name):
            ep.load()(sub)
    for command in sub.choices.values():  # --debug after the command name too
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help=debug)
    return parser


def _one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type name if it has none)."""
    lines = str(exc).strip().splitlines()
    return lines[0].strip() if lines else type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tgng`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 on success, 1 when the command failed, 2 for a bad
        option that only shows when the command runs. A bad option that the
        parser sees exits through ``SystemExit(2)``, as argparse does.

    Every error is printed as one line on stderr, ``tgng COMMAND: error: ...``;
    with ``--debug`` the exception propagates with its traceback.
    """
    args = build_parser().parse_args(argv)
    prog = f"tgng {args.command}"
    try:
        status: int = args.func(args)  # the command's cmd_* function, set by build_parser
        return status
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if args.debug:
            raise
        if isinstance(exc, TGNGError):  # an error raised on purpose: its message says it all
            message, status = _one_line(exc), getattr(exc, "status", 1)
        else:
            message, status = (f"{type(exc).__name__}: {_one_line(exc)} "
                               f"(tgng --debug {args.command} ... shows the traceback)"), 1
        print(f"{prog}: error: {message}", file=sys.stderr)
        return status


if __name__ == "__main__":
    # Run the importable module's main, not this __main__ copy, so that the CLIError
    # raised by service.cli and tgng.experiments is the class main() catches.
    from tgng.cli import main as _main

    sys.exit(_main())
