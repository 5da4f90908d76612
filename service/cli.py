"""The `tgng serve`, `tgng explore` and `tgng keys` subcommands; their module imports nothing
optional."""

import argparse
import errno
import http.client
import importlib.util
import ipaddress
import os
import re
import socket
import sys
import threading
import time
from typing import Any

from tgng.cli import CLIError, auth_headers, integer, progress_bar
from tgng.cli import maze as maze_layout
from tgng.cli import theta as theta_value
from tgng.world import SENSORS

DEFAULT_URL = "http://127.0.0.1:8000"
EXTRA = "pip install 'tgng[service]'"
# What the service extra installs that each command imports.
SERVE_MODULES = (
    "fastapi",
    "pydantic",
    "pydantic_settings",
    "sqlalchemy",
    "alembic",
    "uvicorn",
    "orjson",
)
EXPLORE_MODULES = ("httpx",)
LOG_LEVELS = ("critical", "error", "warning", "info", "debug", "trace")
# With --workers > 1 uvicorn's supervisor pings every worker twice a second and kills one that
# does not answer within this many seconds (its default: 5). A starting worker imports numpy,
# scipy and numba and loads the compiled kernels, mostly holding the GIL, so on a loaded
# machine it missed 5 s again and again: each was killed and replaced, and the service never
# answered (tests/service/test_service_concurrency.py, two workers, load average 11). A worker
# that hangs later is now replaced after this long instead.
WORKER_HEALTHCHECK_S = 60


def missing_modules(modules: tuple[str, ...]) -> list[str]:
    """The modules of ``modules`` that cannot be imported (found without importing them)."""
    missing = []
    for name in modules:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            missing.append(name)
    return missing


def require_extra(modules: tuple[str, ...]) -> None:
    """Raise a one-line CLIError naming the extra to install if any of ``modules`` is missing."""
    missing = missing_modules(modules)
    if missing:
        raise CLIError(f"needs the service extra (missing: {', '.join(missing)}): {EXTRA}")


def _needs(modules: tuple[str, ...]) -> str:
    """A note for a command's help when its extra is missing."""
    return f" (needs: {EXTRA})" if missing_modules(modules) else ""


def _url(text: str) -> str:
    """Argparse type: an http(s) URL."""
    if not re.match(r"https?://[^/\s]+", text):
        raise argparse.ArgumentTypeError(f"expected an http:// or https:// URL, got {text!r}")
    return text.rstrip("/")


def add_serve_parser(subparsers: Any) -> None:
    """Register `tgng serve`: run the map service with uvicorn."""
    p = subparsers.add_parser(
        "serve",
        help="run the map service (REST API, OpenAPI at /docs)" + _needs(SERVE_MODULES),
        description="Run the map service. The database is migrated to the newest schema before "
        "the workers start; the address is printed once the service answers. Default: a SQLite "
        "file tgng.sqlite in the working directory. Needs the service extra: " + EXTRA + ".",
    )
    p.add_argument(
        "--database-url",
        default=None,
        help="SQLAlchemy URL, e.g. postgresql+psycopg://user@host/db "
        "(default: $TGNG_DATABASE_URL or sqlite:///./tgng.sqlite)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1)")
    p.add_argument("--port", type=integer(1, 65535), default=8000, help="port (default: 8000)")
    p.add_argument(
        "--workers",
        type=integer(1),
        default=1,
        help="worker processes (default: 1). Several workers answer reads in parallel on either "
        "backend; on SQLite their ingests queue (one writer per database)",
    )
    p.add_argument(
        "--log-level", choices=LOG_LEVELS, default="info", help="uvicorn log level (default: info)"
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="serve without API keys on a non-loopback --host while none exists (see "
        "docs/security.md); without it such a start is refused",
    )
    p.set_defaults(func=cmd_serve)


def _one_line(text: str) -> str:
    """``text`` with its line breaks and runs of spaces collapsed."""
    return " ".join(text.split())


def _shown_url(url: str) -> str:
    """A database URL as it may be printed: without its password."""
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # not a URL at all: nothing to hide
        return url


def _settings() -> Any:
    """The service settings, or a one-line CLIError naming the bad environment variable."""
    from pydantic import ValidationError

    from service.config import get_settings

    get_settings.cache_clear()
    try:
        return get_settings()
    except ValidationError as exc:
        err = exc.errors()[0]
        name = "TGNG_" + "_".join(str(p) for p in err["loc"]).upper()
        raise CLIError(f"bad setting {name}: {err['msg']}", status=2) from exc


def _migrate(settings: Any) -> str:
    """Bring the database to the newest schema; return its URL as printed. One line on failure."""
    from alembic.util import CommandError
    from sqlalchemy.exc import DBAPIError, SQLAlchemyError

    from service.storage import db

    shown = _shown_url(settings.database_url)
    try:
        engine = db.make_engine(settings)
        try:
            db.prepare_schema(engine, settings)
        finally:
            engine.dispose()
    except db.SchemaOutdatedError as exc:
        raise CLIError(_one_line(str(exc))) from exc
    except (SQLAlchemyError, CommandError, ImportError) as exc:
        cause = exc.orig if isinstance(exc, DBAPIError) else exc
        reason = _one_line(str(cause).split("(Background on this error")[0]) or type(cause).__name__
        raise CLIError(
            f"cannot open the database {shown}: {reason} "
            "(check --database-url or $TGNG_DATABASE_URL)"
        ) from exc
    return shown


def _check_port(host: str, port: int) -> None:
    """Fail in one line, before uvicorn tries, if ``host:port`` cannot be listened on."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise CLIError(f"cannot listen on {host!r}: {exc.strerror} (check --host)", 2) from exc
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                sock.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise CLIError(
                        f"port {port} on {host} is already in use (another tgng serve?): "
                        "stop that server or pass another --port"
                    ) from exc
                raise CLIError(
                    f"cannot listen on {host}:{port}: {exc.strerror} (check --host and --port)"
                ) from exc


def _print_when_answering(host: str, port: int, line: str) -> threading.Event:
    """Print ``line`` once GET /health answers 200 on ``host:port``; set the event to give up."""
    stop = threading.Event()
    target = {"": "127.0.0.1", "0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)

    def poll() -> None:
        while not stop.is_set():
            conn = http.client.HTTPConnection(target, port, timeout=2)
            try:
                conn.request("GET", "/health")
                if conn.getresponse().status == 200:
                    print(line, flush=True)
                    return
            except (OSError, http.client.HTTPException):
                pass  # not listening (or not answering) yet
            finally:
                conn.close()
            stop.wait(0.1)

    threading.Thread(target=poll, name="tgng-serve-ready", daemon=True).start()
    return stop


def cmd_serve(args: argparse.Namespace) -> int:
    """Migrate the database once, then start uvicorn on the app factory."""
    require_extra(SERVE_MODULES)
    import uvicorn

    if args.database_url:
        os.environ["TGNG_DATABASE_URL"] = args.database_url  # read by every worker's settings
    settings = _settings()
    shown = _migrate(settings)
    if not _any_key(settings):
        if not (args.insecure or _is_loopback(args.host)):
            raise CLIError(
                f"no API key exists, so {args.host} would serve anyone without one: create a key "
                "with `tgng keys create`, listen on 127.0.0.1, or pass --insecure"
            )
        if args.insecure:
            os.environ["TGNG_INSECURE"] = "true"  # read by every worker's settings
        open_to = "on every address (--insecure)" if args.insecure else "on loopback"
        warning = (
            f"tgng serve: warning: no API key exists: requests are served without one {open_to} "
            "until `tgng keys create` makes one"
        )
    else:
        warning = None
    _check_port(args.host, args.port)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    url = f"http://{f'[{args.host}]' if ':' in args.host else args.host}:{args.port}"
    stop = _print_when_answering(
        args.host,
        args.port,
        f"tgng serve: {url} answers (API docs at {url}/docs), database {shown}, "
        f"{args.workers} worker(s)",
    )
    try:
        uvicorn.run(
            "service.main:create_app",
            factory=True,
            host=args.host,
            port=args.port,
            workers=args.workers,
            log_level=args.log_level,
            timeout_worker_healthcheck=WORKER_HEALTHCHECK_S,
        )
    finally:
        stop.set()
    return 0


def _is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _database_error(settings: Any, exc: Exception) -> CLIError:
    """A one-line error for a database that cannot be used."""
    from sqlalchemy.exc import DBAPIError

    cause = exc.orig if isinstance(exc, DBAPIError) else exc
    reason = _one_line(str(cause).split("(Background on this error")[0]) or type(cause).__name__
    return CLIError(
        f"cannot use the database {_shown_url(settings.database_url)}: {reason} "
        "(check --database-url or $TGNG_DATABASE_URL)"
    )


def _any_key(settings: Any) -> bool:
    """Whether the (migrated) database holds any API key, revoked or not."""
    from sqlalchemy.exc import SQLAlchemyError

    from service.storage import db, keys

    try:
        engine = db.make_engine(settings, pool_size=1)
        try:
            return keys.any_key(engine)
        finally:
            engine.dispose()
    except SQLAlchemyError as exc:
        raise _database_error(settings, exc) from exc


def add_keys_parser(subparsers: Any) -> None:
    """Register `tgng keys create|list|revoke`: the service's API keys."""
    p = subparsers.add_parser(
        "keys",
        help="create, list and revoke the service's API keys" + _needs(SERVE_MODULES),
        description="Manage the API keys of the map service, in its database. Scopes nest: "
        "read (locate, plan, act, snapshots, reading maps), write (also create, ingest, "
        "import), admin (also delete). Once any key exists every route but /health and the "
        "docs needs one. Needs the service extra: " + EXTRA + ".",
    )
    sub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    url_help = "SQLAlchemy URL (default: $TGNG_DATABASE_URL or sqlite:///./tgng.sqlite)"
    create = sub.add_parser(
        "create",
        help="make a key and print its token, once",
        description="Make a key. Its token is printed once, alone on stdout "
        "(TOKEN=$(tgng keys create ...)); only its salted hash is stored.",
    )
    create.add_argument("--name", default="", help="what the key is for (default: none)")
    create.add_argument(
        "--scope", choices=("read", "write", "admin"), default="read", help="default: read"
    )
    create.add_argument("--database-url", default=None, help=url_help)
    create.set_defaults(func=cmd_keys_create)
    listing = sub.add_parser(
        "list", help="list the keys (never their tokens)", description="List every key."
    )
    listing.add_argument("--database-url", default=None, help=url_help)
    listing.set_defaults(func=cmd_keys_list)
    revoke = sub.add_parser(
        "revoke",
        help="revoke a key by id or prefix",
        description="Revoke a key; running workers refuse it within TGNG_AUTH_CACHE_TTL_S "
        "seconds. The key stays listed; keys are never deleted.",
    )
    revoke.add_argument("key", help="the key's id or prefix (as `tgng keys list` shows)")
    revoke.add_argument("--database-url", default=None, help=url_help)
    revoke.set_defaults(func=cmd_keys_revoke)
    for action in (create, listing, revoke):  # `tgng keys ACTION ... --debug`, as elsewhere
        action.add_argument(
            "--debug",
            action="store_true",
            default=argparse.SUPPRESS,
            help="show the traceback of an error rather than its one-line message",
        )


def _keys_settings(args: argparse.Namespace) -> Any:
    """Settings for a keys command, its database migrated."""
    require_extra(SERVE_MODULES)
    if args.database_url:
        os.environ["TGNG_DATABASE_URL"] = args.database_url
    settings = _settings()
    _migrate(settings)
    return settings


def _in_session(settings: Any, work: Any) -> Any:
    """``work(session)`` in a session on the database; a one-line error if that fails."""
    from sqlalchemy.exc import SQLAlchemyError
    from sqlalchemy.orm import Session

    from service.storage import db

    try:
        engine = db.make_engine(settings, pool_size=1)
        try:
            with Session(engine) as session:
                return work(session)
        finally:
            engine.dispose()
    except SQLAlchemyError as exc:
        raise _database_error(settings, exc) from exc


def _key_line(row: Any) -> str:
    revoked = "-" if row.revoked_at is None else f"{row.revoked_at:%Y-%m-%dT%H:%M:%SZ}"
    return (
        f"{row.id:>4}  tgng_{row.prefix}  {row.scope:<5}  {row.created_at:%Y-%m-%dT%H:%M:%SZ}"
        f"  {revoked:<20}  {row.name}"
    )


def cmd_keys_create(args: argparse.Namespace) -> int:
    """Make a key; its token on stdout, what it is on stderr."""
    from service.storage import keys

    def create(session: Any) -> tuple[int, str, str]:
        row, token = keys.create_key(session, _one_line(args.name)[:200], args.scope)
        session.commit()
        return row.id, row.prefix, token

    key_id, prefix, token = _in_session(_keys_settings(args), create)
    print(
        f"created key {key_id} (tgng_{prefix}, scope {args.scope}); its token, shown only "
        "now, follows on stdout",
        file=sys.stderr,
    )
    print(token)
    return 0


def cmd_keys_list(args: argparse.Namespace) -> int:
    """Every key: id, prefix, scope, created, revoked, name. Never a token."""
    from service.storage import keys

    lines = _in_session(
        _keys_settings(args), lambda session: [_key_line(r) for r in keys.list_keys(session)]
    )
    print(f"{'id':>4}  {'prefix':<13}  scope  {'created':<20}  {'revoked':<20}  name")
    for line in lines:
        print(line)
    return 0


def cmd_keys_revoke(args: argparse.Namespace) -> int:
    """Revoke a key by id or prefix (with or without ``tgng_``)."""
    from service.storage import keys

    def revoke(session: Any) -> tuple[int, str] | None:
        row = keys.revoke_key(session, args.key.removeprefix("tgng_"))
        session.commit()
        return None if row is None else (row.id, row.prefix)

    found = _in_session(_keys_settings(args), revoke)
    if found is None:
        raise CLIError(f"no key with id or prefix {args.key!r} (see `tgng keys list`)")
    print(f"revoked key {found[0]} (tgng_{found[1]})")
    return 0


def add_explore_parser(subparsers: Any) -> None:
    """Register `tgng explore`: drive a running service with the simulator."""
    p = subparsers.add_parser(
        "explore",
        help="explore a simulated maze, stream it to the service, then plan and drive to goals"
        + _needs(EXPLORE_MODULES),
        description="Explore a maze at random with the simulator, post the readings to a "
        "running service (tgng serve) in batches (resuming exactly after a lost answer), then "
        "plan from the robot's position to the maze's test locations and drive to the first by "
        "/act. Needs the service extra: " + EXTRA + ".",
    )
    p.add_argument(
        "--url", type=_url, default=DEFAULT_URL, help=f"service URL (default: {DEFAULT_URL})"
    )
    p.add_argument(
        "--key",
        default=None,
        help="API key with the write scope (default: $TGNG_API_KEY; none while the service "
        "has none)",
    )
    p.add_argument(
        "--maze",
        type=maze_layout,
        default="teleport",
        help="empty, maze, teleport or a layout file (default: teleport)",
    )
    p.add_argument("--sensor", choices=SENSORS, default="xy", help="default: xy")
    p.add_argument("--steps", type=integer(1), default=100_000, help="readings (default: 100000)")
    p.add_argument(
        "--batch", type=integer(1), default=10_000, help="readings per request (default: 10000)"
    )
    p.add_argument("--seed", type=integer(0), default=0, help="exploration seed (default: 0)")
    p.add_argument(
        "--theta",
        type=theta_value,
        default=None,
        help="TGNG theta, a number > 0 or 'auto' (default: the learner's, auto)",
    )
    p.add_argument("--map-id", type=integer(1), default=None, help="continue this map instead")
    p.add_argument("--goals", type=integer(0), default=3, help="goals to plan to (default: 3)")
    p.add_argument(
        "--drive-steps", type=integer(0), default=400, help="/act steps at most (default: 400)"
    )
    p.set_defaults(func=cmd_explore)


def _problem(r: Any) -> str:
    """A service error answer in one line: its problem code and detail, or its text cut short."""
    try:
        body = r.json()
    except ValueError:
        body = None
    if isinstance(body, dict) and ("code" in body or "detail" in body):
        return _one_line(f"{body.get('code', '')}: {body.get('detail', '')}").strip(": ")
    text = _one_line(r.text)
    return text if len(text) <= 200 else text[:200] + " ..."


def _check(r: Any) -> dict[str, Any]:
    """The JSON body of a successful answer; a one-line CLIError for any other."""
    where = f"{r.request.method} {r.request.url.path}"
    if r.status_code >= 400:
        raise CLIError(f"{where}: {r.status_code} {r.reason_phrase}: {_problem(r)}")
    try:
        body: dict[str, Any] = r.json()  # every route the explorer calls answers an object
        return body
    except ValueError:
        raise CLIError(
            f"{where}: the answer is not JSON; is {r.request.url.host}:"
            f"{r.request.url.port} a tgng service?"
        ) from None


def _unreachable(r: Any) -> bool:
    """Whether a /plan or /act answer is the 422 that says the map has no way to the goal."""
    if r.status_code != 422:
        return False
    try:
        body = r.json()
    except ValueError:
        return False
    return isinstance(body, dict) and body.get("code") == "unreachable"


def _observations(tr: Any, lo: int, hi: int) -> list[dict[str, Any]]:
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
    require_extra(EXPLORE_MODULES)
    import httpx

    try:
        with httpx.Client(base_url=args.url, timeout=300, headers=auth_headers(args.key)) as c:
            return _explore(c, args)
    except httpx.ConnectError as exc:
        reason = re.sub(r"^\[Errno -?\d+\] ", "", _one_line(str(exc))) or "no answer"
        raise CLIError(
            f"no service answers at {args.url} ({reason}): start one with `tgng serve` "
            "or pass --url"
        ) from exc
    except httpx.TimeoutException as exc:
        raise CLIError(f"{args.url} did not answer in time ({type(exc).__name__})") from exc
    except httpx.HTTPError as exc:
        raise CLIError(f"{args.url}: {_one_line(str(exc)) or type(exc).__name__}") from exc


def _explore(c: Any, args: argparse.Namespace) -> int:
    """The body of `tgng explore`, on an open httpx client."""
    from tgng.world import Maze, MazeEnv, explore

    maze = Maze.load(args.maze)
    _check(c.get("/health"))
    if args.map_id is None:
        dim = 2 if args.sensor == "xy" else 8
        body: dict[str, Any] = {
            "name": f"{args.maze}-{args.sensor}-seed{args.seed}",
            "sensor_dim": dim,
            "params": {} if args.theta is None else {"theta": args.theta},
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
    # A progress bar on a terminal only (tqdm's disable=None); the last batch's line in any case.
    with progress_bar(total=args.steps, unit="obs", unit_scale=True, desc="ingest") as bar:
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
            bar.update(hi - sent)
            bar.set_postfix(version=res["version"], nodes=res["nodes"], edges=res["edges"])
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
    first_reachable = False  # whether the map plans to the goal the drive heads for
    for k, g in enumerate(goals):
        goal_sensor = env.observe(g).tolist()
        r = c.post(
            f"/v1/maps/{map_id}/plan",
            json={"start": {"sensor": here}, "goal": {"sensor": goal_sensor}},
        )
        where = f"({tr.positions[-1][0]:.2f}, {tr.positions[-1][1]:.2f}) -> ({g[0]}, {g[1]})"
        if _unreachable(r):
            print(f"plan {where}: unreachable ({r.json().get('reason', '')})")
            continue
        p = _check(r)
        first_reachable |= k == 0
        print(
            f"plan {where}: {p['hops']} hops, length {p['length']:.2f} blocks, "
            f"cost {p['cost']:.3f}, nodes {p['nodes'][:8]}{' ...' if p['hops'] > 7 else ''}"
        )
    if len(goals) and args.drive_steps > 0:
        if first_reachable:
            _drive(c, env, map_id, tr.positions[-1], goals[0], args.drive_steps)
        else:
            print("drive skipped: the first goal is unreachable on this map")
    return 0


def _drive(c: Any, env: Any, map_id: int, start: Any, goal: Any, steps: int) -> None:
    """Drive the simulated robot from ``start`` to ``goal`` by /act, at most ``steps`` moves."""
    import numpy as np

    obs, _ = env.reset(options={"position": start})
    goal_sensor = env.observe(goal).tolist()
    for k in range(1, steps + 1):
        r = c.post(
            f"/v1/maps/{map_id}/act", json={"sensor": obs.tolist(), "goal": {"sensor": goal_sensor}}
        )
        pos = env.position
        if _unreachable(r):  # the robot reached a node with no way to the goal
            print(
                f"drive: no way on to the goal from ({pos[0]:.2f}, {pos[1]:.2f}) after "
                f"{k - 1} moves ({r.json().get('reason', '')})"
            )
            return
        a = _check(r)
        if a["at_goal"]:
            print(
                f"drive to ({goal[0]}, {goal[1]}) by /act: at the goal node after {k - 1} "
                f"moves, at ({pos[0]:.2f}, {pos[1]:.2f})"
            )
            return
        obs, *_ = env.step(np.asarray(a["motor"]))
    print(f"drive: not at the goal after {steps} moves")
