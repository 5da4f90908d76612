"""The ``tgng serve`` and ``tgng explore`` subcommands (wired into tgng.cli)."""

import argparse
import os
import sys
import time
from typing import Any

DEFAULT_URL = "http://127.0.0.1:8000"


def add_serve_parser(subparsers: Any) -> None:
    """``tgng serve``: run the map service with uvicorn."""
    p = subparsers.add_parser(
        "serve",
        help="run the map service (REST API, OpenAPI at /docs)",
        description="Run the map service. The database is migrated to the newest schema before "
        "the workers start. Default: a SQLite file tgng.sqlite in the working directory.",
    )
    p.add_argument(
        "--database-url",
        default=None,
        help="SQLAlchemy URL, e.g. postgresql+psycopg://user@host/db "
        "(default: $TGNG_DATABASE_URL or sqlite:///./tgng.sqlite)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default: 8000)")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="worker processes (default: 1; use PostgreSQL for >1)",
    )
    p.add_argument("--log-level", default="info", help="uvicorn log level (default: info)")
    p.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """Migrate the database once, then start uvicorn on the app factory."""
    import uvicorn

    from service.config import get_settings
    from service.storage import db

    if args.database_url:
        os.environ["TGNG_DATABASE_URL"] = args.database_url  # read by every worker's settings
    get_settings.cache_clear()
    settings = get_settings()
    if args.workers < 1:
        print("--workers must be >= 1", file=sys.stderr)
        return 2
    engine = db.make_engine(settings)
    try:
        db.prepare_schema(engine, settings)
    except db.SchemaOutdatedError as exc:
        print(f"tgng serve: {exc}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    backend = engine.url.render_as_string(hide_password=True)
    print(
        f"tgng serve: http://{args.host}:{args.port} (API docs at /docs), database {backend}, "
        f"{args.workers} worker(s)",
        flush=True,
    )
    uvicorn.run(
        "service.main:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        log_level=args.log_level,
    )
    return 0


def add_explore_parser(subparsers: Any) -> None:
    """``tgng explore``: drive the service with the simulator."""
    p = subparsers.add_parser(
        "explore",
        help="explore a simulated maze, stream it to the service, then plan and drive to goals",
        description="Explore a maze at random with the simulator, post the readings to a "
        "running service in batches (resuming exactly after a lost answer), then plan from the "
        "robot's position to the maze's test locations and drive to the first by /act.",
    )
    p.add_argument("--url", default=DEFAULT_URL, help=f"service URL (default: {DEFAULT_URL})")
    p.add_argument("--maze", default="teleport", help="empty, maze, teleport or a layout file")
    p.add_argument("--sensor", choices=("xy", "distance"), default="xy", help="default: xy")
    p.add_argument("--steps", type=int, default=100_000, help="readings (default: 100000)")
    p.add_argument("--batch", type=int, default=10_000, help="readings per request (10000)")
    p.add_argument("--seed", type=int, default=0, help="exploration seed (default: 0)")
    p.add_argument("--theta", default=None, help="TGNG theta (default: 0.4 xy, 5 distance)")
    p.add_argument("--map-id", type=int, default=None, help="continue this map instead")
    p.add_argument("--goals", type=int, default=3, help="goals to plan to (default: 3)")
    p.add_argument("--drive-steps", type=int, default=400, help="/act steps at most (400)")
    p.set_defaults(func=cmd_explore)


def _check(r: Any) -> dict:
    if r.status_code >= 400:
        raise SystemExit(
            f"tgng explore: {r.request.method} {r.request.url}: {r.status_code} {r.text}"
        )
    return r.json()


def _observations(tr: Any, lo: int, hi: int) -> list[dict]:
    return [
        {
            "sensor": tr.sensors[t].tolist(),
            "motor": None if tr.resets[t] else tr.motors[t].tolist(),
            "reset": bool(tr.resets[t]),
        }
        for t in range(lo, hi)
    ]


def cmd_explore(args: argparse.Namespace) -> int:
    """Create (or continue) a map, stream an exploration into it, plan and drive."""
    import httpx
    import numpy as np

    from tgng.world import Maze, MazeEnv, explore

    maze = Maze.load(args.maze)
    with httpx.Client(base_url=args.url, timeout=300) as c:
        _check(c.get("/health"))
        if args.map_id is None:
            theta: Any = args.theta or (0.4 if args.sensor == "xy" else 5.0)
            theta = theta if theta == "auto" else float(theta)
            dim = 2 if args.sensor == "xy" else 8
            body = {
                "name": f"{args.maze}-{args.sensor}-seed{args.seed}",
                "sensor_dim": dim,
                "params": {"theta": theta},
            }
            m = _check(c.post("/v1/maps", json=body))
            print(f"created map {m['id']} ({m['name']})")
        else:
            m = _check(c.get(f"/v1/maps/{args.map_id}"))
        map_id = m["id"]
        print(f"exploring {args.maze} for {args.steps:,} steps (seed {args.seed}) ...", flush=True)
        tr = explore(maze, args.steps, sensor=args.sensor, seed=args.seed)
        steps = m["steps"]
        t0, sent = time.perf_counter(), 0
        while sent < args.steps:
            hi = min(sent + args.batch, args.steps)
            body = {"observations": _observations(tr, sent, hi), "expected_steps": steps}
            if sent == 0 and steps:
                body["observations"][0]["reset"] = True  # a new episode on an existing map
            r = c.post(f"/v1/maps/{map_id}/observations", json=body)
            if r.status_code == 409:  # another client moved the map on: resume from its count
                steps = r.json()["current_steps"]
                continue
            res = _check(r)
            steps, sent = res["steps"], hi
            rate = sent / (time.perf_counter() - t0)
            print(
                f"  version {res['version']}: {res['steps']:,} steps, {res['nodes']} nodes, "
                f"{res['edges']} edges ({rate:,.0f} obs/s)",
                flush=True,
            )
        env = MazeEnv(maze, sensor=args.sensor)
        here = tr.sensors[-1].tolist()
        goals = maze.evaluation_locations()[: args.goals]
        for g in goals:
            goal_sensor = env.observe(g).tolist()
            r = c.post(
                f"/v1/maps/{map_id}/plan",
                json={"start": {"sensor": here}, "goal": {"sensor": goal_sensor}},
            )
            where = f"({tr.positions[-1][0]:.2f}, {tr.positions[-1][1]:.2f}) -> ({g[0]}, {g[1]})"
            if r.status_code == 422 and r.json().get("code") == "unreachable":
                print(f"plan {where}: unreachable ({r.json()['reason']})")
                continue
            p = _check(r)
            print(
                f"plan {where}: {p['hops']} hops, length {p['length']:.2f} blocks, "
                f"cost {p['cost']:.3f}, nodes {p['nodes'][:8]}{' ...' if p['hops'] > 7 else ''}"
            )
        if len(goals) and args.drive_steps > 0:
            obs, _ = env.reset(options={"position": tr.positions[-1]})
            goal_sensor = env.observe(goals[0]).tolist()
            for k in range(1, args.drive_steps + 1):
                a = _check(
                    c.post(
                        f"/v1/maps/{map_id}/act",
                        json={"sensor": obs.tolist(), "goal": {"sensor": goal_sensor}},
                    )
                )
                if a["at_goal"]:
                    pos = env.position
                    print(
                        f"drive to ({goals[0][0]}, {goals[0][1]}) by /act: at the goal node "
                        f"after {k - 1} moves, at ({pos[0]:.2f}, {pos[1]:.2f})"
                    )
                    break
                obs, *_ = env.step(np.asarray(a["motor"]))
            else:
                print(f"drive: not at the goal after {args.drive_steps} moves")
    return 0
