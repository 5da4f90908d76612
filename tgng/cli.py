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

#: The paper's thresholds per sensor kind (sections III-B and III-C): the reproduction's.
PAPER_THETA: dict[str, float | str] = {"xy": 0.4, "distance": 5.0}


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
_noise = number(0, low_closed=True)  # a sensor noise: a finite number >= 0 (imported too)


#: The help of every --mode (tgng.controller.MODES).
MODE_HELP = ("motor selection at control: activity-weighted average, the edge to the most "
             "active neighbour, or the plan's edge (default: weighted)")


def add_learning_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that learns and scores maps."""
    defaults = TGNG().get_params()
    parser.add_argument("--maze", type=maze, default="teleport",
                        help=f"a shipped layout ({', '.join(LAYOUTS)}) or a layout file "
                             "(default: teleport)")
    parser.add_argument("--sensor", choices=SENSORS, default="xy",
                        help="xy: absolute position; distance: eight wall distances (default: xy)")
    parser.add_argument("--theta", type=theta, default=None,
                        help="insertion threshold theta_eps, or 'auto' (default: the "
                             f"learner's, {defaults['theta']})")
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
    parser.add_argument("--mode", choices=MODES, default="weighted", help=MODE_HELP)
    parser.add_argument("--noise", type=_noise, default=0.0,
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
    theta = TGNG().theta if args.theta is None else args.theta  # None: the learner's default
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
              jobs: int = 1, desc: str = "seeds") -> list[list[SeedResult]]:
    """:func:`run_seed` for each seed (in ``jobs`` processes), in seed order.

    A progress bar counts the seeds done on stderr when it is a terminal (none in a pipe).

    Raises
    ------
    CLIError
        If the learner parameters are not valid (checked once, before any seed runs).
    """
    check_learner(options)
    work = partial(_run_one, options, steps)
    with progress_bar(total=len(seeds), unit="seed", desc=desc, leave=False) as bar:
        if jobs == 1:
            done = []
            for s in seeds:
                done.append(work(s))
                bar.update()
            return done
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            results = []
            for result in pool.map(work, seeds):  # in seed order, as each one is done
                results.append(result)
                bar.update()
            return results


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
    results = [r[0] for r in run_seeds(options, args.steps, range(args.seeds), args.jobs,
                                       desc=f"{args.steps:,} steps per seed")]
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


def progress_bar(**kwargs: Any) -> Any:
    """A tqdm progress bar on stderr, shown only when stderr is a terminal (``disable=None``):
    a pipe, a log file or CI gets none."""
    from tqdm import tqdm

    return tqdm(disable=None, file=sys.stderr, dynamic_ncols=True, **kwargs)


def _learn_with_progress(args: argparse.Namespace) -> tuple[Any, Any]:
    """``tgng render --explore``: explore and learn as ``tgng evaluate`` does.

    Returns the learned state and the trajectory.
    """
    from tgng.world import explore

    options: dict[str, Any] = {} if args.theta is None else {"theta": args.theta}
    check_learner({"learner": options})
    traj = explore(args.explore, args.steps, sensor=args.sensor, seed=args.seed)
    model = TGNG(**options)
    chunk = 10_000  # learning in batches gives the identical map (TGNG.partial_fit)
    with progress_bar(total=args.steps, unit="step", unit_scale=True, desc="learning") as bar:
        for lo in range(0, args.steps, chunk):
            hi = min(lo + chunk, args.steps)
            model.partial_fit(traj.sensors[lo:hi], traj.motors[lo:hi], traj.resets[lo:hi])
            bar.update(hi - lo)
    return model.get_state(), traj


def auth_headers(key: str | None) -> dict[str, str]:
    """The ``Authorization`` header of API key ``key``, else of ``$TGNG_API_KEY``; none
    without either (a service that has no key yet serves loopback clients without one)."""
    key = key or os.environ.get("TGNG_API_KEY")
    return {"Authorization": f"Bearer {key}"} if key else {}


def _fetch_map(url: str, map_id: int, key: str | None) -> Any:
    """The JSON snapshot of a map of a running service (``GET /v1/maps/{id}/snapshot``)."""
    import urllib.error
    import urllib.request

    request = urllib.request.Request(f"{url}/v1/maps/{map_id}/snapshot",
                                     headers=auth_headers(key))
    try:
        with urllib.request.urlopen(request, timeout=300) as response:
            return json.load(response)
    except urllib.error.HTTPError as exc:
        try:
            problem = json.load(exc)
            reason = f"{problem.get('code', '')}: {problem.get('detail', '')}"
        except (ValueError, AttributeError):
            reason = exc.reason
        raise CLIError(f"{url}: GET /v1/maps/{map_id}/snapshot: {exc.code} {reason}") from exc
    except (urllib.error.URLError, OSError) as exc:
        why = exc.reason if isinstance(exc, urllib.error.URLError) else exc.strerror
        raise CLIError(f"no service answers at {url} ({why}): start one with "
                       "`tgng serve` or check --url") from exc
    except ValueError as exc:
        raise CLIError(f"{url}: the snapshot is not JSON; is it a tgng service?") from exc


def _place(graph: Any, text: str, what: str) -> int:
    """A node id (an integer) or the node nearest a reading (numbers joined by commas)."""
    digits = text.strip()
    if re.fullmatch(r"[0-9]+", digits):  # ASCII only: "²".isdigit(), yet int() refuses it
        if len(digits.lstrip("0")) > 18:  # past int()'s digit limit, and any map's size
            raise CLIError(f"--{what} node {digits[:20]}... is not in the map "
                           f"(0..{graph.n_nodes - 1})", 2)
        node = int(digits)
        if node >= graph.n_nodes:
            raise CLIError(f"--{what} node {node} is not in the map (0..{graph.n_nodes - 1})", 2)
        return node
    try:
        reading = [float(v) for v in text.split(",")]
    except ValueError:
        raise CLIError(f"--{what}: a node id or a reading such as 1.5,19.5, got {text!r}",
                       2) from None
    if len(reading) != graph.nodes.shape[1]:
        raise CLIError(f"--{what} has {len(reading)} values, the map's readings "
                       f"{graph.nodes.shape[1]}", 2)
    return int(graph.nearest(reading))


def cmd_render(args: argparse.Namespace) -> int:
    """``tgng render``: draw a map (from a file, a service or a fresh exploration) as SVG/PNG."""
    from tgng import render
    from tgng.exceptions import InvalidState
    from tgng.graph import SensorimotorGraph
    from tgng.planner import goal_field, plan

    out = args.output
    kind = os.path.splitext(out)[1].lower()
    if kind not in (".svg", ".png"):
        raise CLIError(f"--output {out}: the name must end in .svg or .png", 2)
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise CLIError(f"cannot write --output {out}: no folder {folder}", 2)
    sources = [args.map is not None, args.map_id is not None, args.explore is not None]
    if sum(sources) != 1:
        raise CLIError("give exactly one map: a file, --map-id (of the service at --url) or "
                       "--explore LAYOUT", 2)
    name, traj = None, None
    if args.explore is not None:
        state, traj = _learn_with_progress(args)
        name = f"{args.explore}, {args.sensor} sensor, {args.steps:,} steps, seed {args.seed}"
    else:
        if args.map is not None:
            try:
                with open(args.map, "rb") as fh:  # JSON is UTF-8 whatever the locale
                    data = json.load(fh)
            except OSError as exc:
                raise CLIError(f"cannot read {args.map}: {exc.strerror}") from exc
            except ValueError as exc:
                raise CLIError(f"{args.map} is not JSON: {exc}") from exc
        else:
            data = _fetch_map(args.url, args.map_id, args.key)
        try:
            name, state = render.state_from_json(data)
        except InvalidState as exc:
            raise CLIError(f"not a map (a TGNGState or a service snapshot): {exc}") from exc
    if args.save_map:
        with open(args.save_map, "w") as fh:
            json.dump(state.to_json(), fh)
    graph = SensorimotorGraph.from_state(state)
    layout = args.layout if args.layout is not None else args.explore
    options: dict[str, Any] = {"maze": layout, "size": args.size}
    if traj is not None and graph.nodes.shape[1] != 2:
        positions = render.positions_from_stream(graph.nodes, traj.sensors, traj.positions)
        options["embedding"] = render.embed(graph, positions=positions)
    constraints = Constraints(dict(args.penalty), frozenset(args.avoid_node), args.effort)
    heading = name or "learned map"
    if args.start is not None and args.goal is None and args.max_cost is None:
        raise CLIError("--start needs a --goal (or --max-cost)", 2)
    if args.max_cost is not None and args.start is None:
        raise CLIError("--max-cost needs a --start", 2)
    if args.value and args.goal is None:
        raise CLIError("--value activation needs a --goal", 2)
    if graph.n_nodes == 0 and (args.goal is not None or args.start is not None):
        raise CLIError("the map has no nodes yet: nothing to plan on")
    if args.goal is not None:
        goal = _place(graph, args.goal, "goal")
        bad = [n for n in args.avoid_node if n >= graph.n_nodes]
        if bad:
            raise CLIError(f"--avoid-node {bad[0]} is not in the map", 2)
        field = goal_field(graph, goal, constraints, gamma=args.gamma)
        if args.value:
            options |= {"values": field.activation, "value_label": "goal activation",
                        "value_scale": "log"}
        if args.start is None:
            options["goal"] = goal
        else:
            p = plan(graph, _place(graph, args.start, "start"), goal, constraints,
                     gamma=args.gamma, field=field)
            options["plan"] = p
            penalties = ", ".join(f"{k}={v:g}" for k, v in args.penalty)
            heading += (f" — plan cost {p.cost:.2f}, length {p.length:.1f}"
                        + (f" ({penalties})" if penalties else ""))
    if args.max_cost is not None:
        from tgng.planner import reachable_within

        start = _place(graph, args.start, "start")
        found = reachable_within(graph, start, constraints, gamma=args.gamma,
                                 max_cost=args.max_cost)
        options["reachable"] = found.nodes
        heading += f" — {len(found.nodes):,} nodes within cost {args.max_cost:g}"
    options["title"] = args.title or heading
    try:
        if kind == ".svg":
            with open(out, "w") as fh:
                fh.write(render.render_svg(graph, **options))
        else:
            png = render.render_png(graph, scale=args.scale, **options)
            with open(out, "wb") as fh:
                fh.write(png)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(str(exc), 2) from exc
    except RuntimeError as exc:  # no matplotlib for a PNG
        raise CLIError(str(exc)) from exc
    print(f"wrote {out} ({graph.n_nodes:,} nodes)")
    return 0


def add_render_parser(sub: Any) -> None:
    """Register ``tgng render``."""
    p = sub.add_parser(
        "render", help="draw a learned map as SVG or PNG, over its maze, with a plan",
        description="Draw a learned map (see tgng.render): nodes, edges (an arrow where only "
                    "one direction was experienced, width by experience), optionally the walls "
                    "and teleporters of a layout, a plan from --start to --goal under direction "
                    "penalties, or the goal activation as node colour; a legend and a scale. "
                    "The map is a JSON file (TGNGState.to_json(), or the service's snapshot), a "
                    "map of a running service (--map-id, --url, --key), or learned now "
                    "(--explore LAYOUT). PNG needs matplotlib (pip install 'tgng[plot]').")
    p.add_argument("map", nargs="?", default=None, metavar="MAP.json",
                   help="a map file: TGNGState.to_json() or GET /v1/maps/{id}/snapshot")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="the picture to write, OUT.svg or OUT.png")
    src = p.add_argument_group("a map of a running service")
    src.add_argument("--url", default="http://127.0.0.1:8000",
                     help="service URL (default: http://127.0.0.1:8000)")
    src.add_argument("--map-id", type=_positive_int, default=None, help="the map's id")
    src.add_argument("--key", default=None,
                     help="API key (default: $TGNG_API_KEY; none while the service has none)")
    new = p.add_argument_group("a map learned now")
    new.add_argument("--explore", type=maze, default=None, metavar="LAYOUT",
                     help="explore this layout at random and learn a map, as tgng evaluate "
                          "does (the layout is then drawn too)")
    new.add_argument("--steps", type=_positive_int, default=300_000,
                     help="exploration steps (default: 300000)")
    new.add_argument("--seed", type=integer(0), default=0, help="exploration seed (default: 0)")
    new.add_argument("--sensor", choices=SENSORS, default="xy", help="default: xy")
    new.add_argument("--theta", type=theta, default=None,
                     help=f"insertion threshold (default: the learner's, {TGNG().theta})")
    new.add_argument("--save-map", metavar="FILE", default=None,
                     help="also write the map as JSON (TGNGState.to_json())")
    q = p.add_argument_group("what to draw")
    q.add_argument("--layout", type=maze, default=None,
                   help=f"a layout to draw under a map of 2-D prototypes: {', '.join(LAYOUTS)}, "
                        "generated:STYLE:SEED or a file (default: the --explore layout)")
    q.add_argument("--start", default=None,
                   help="the plan's start: a node id, or a reading such as 1.5,19.5")
    q.add_argument("--goal", default=None, help="the plan's goal, as --start")
    q.add_argument("--penalty", type=_penalty, action="append", default=[], metavar="DIR=P",
                   help="direction penalty of the plan, e.g. +x=0.5 (repeatable)")
    q.add_argument("--avoid-node", type=integer(0), action="append", default=[], metavar="N",
                   help="a node the plan may not enter (repeatable)")
    q.add_argument("--effort", type=number(0, low_closed=True), default=0.0,
                   help="effort per unit of motor norm (default: 0)")
    q.add_argument("--gamma", type=number(0, 1), default=GAMMA,
                   help=f"propagation factor gamma (default: {GAMMA})")
    q.add_argument("--max-cost", type=number(0, low_closed=True), default=None,
                   help="highlight the nodes whose plan from --start costs at most this "
                        "(the reachable set of POST /reachable)")
    q.add_argument("--value", choices=("activation",), default=None,
                   help="colour nodes by the goal activation (needs --goal)")
    q.add_argument("--title", default=None, help="the heading (default: the map and its plan)")
    q.add_argument("--size", type=integer(100, 4000), default=640,
                   help="pixels of the map's longer side (default: 640)")
    q.add_argument("--scale", type=number(0, 10), default=2.0,
                   help="PNG pixels per picture pixel (default: 2)")
    p.set_defaults(func=cmd_render)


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
    add_render_parser(sub)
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
