"""The tgng command line: every failure is one clear line on stderr (no traceback, exit != 0),
the library works without the service extra, and serve/explore behave as a user sees them."""

from __future__ import annotations

import http.server
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import pytest

import tgng.cli
from tgng.cli import CLIError, check_learner, main
from tgng.experiments import EXPERIMENTS, FIGURE_ORDER

ROOT = Path(__file__).resolve().parent.parent
EXTRA = "pip install 'tgng[service]'"
# The modules the service extra installs: blocked to act out `pip install tgng` without it.
SERVICE_MODULES = ("fastapi", "starlette", "pydantic", "pydantic_settings", "sqlalchemy",
                   "alembic", "psycopg", "uvicorn", "httpx", "orjson", "httptools", "uvloop")


def _one_line(err: str) -> str:
    """The only line of ``err``, after checking that there is exactly one and no traceback."""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    return lines[0]


def _fails(argv: list[str], capsys) -> tuple[int, str]:
    """Run ``tgng argv`` in-process; its exit status (returned or raised) and its one line."""
    try:
        status = main(argv)
    except SystemExit as exc:
        status = exc.code
    captured = capsys.readouterr()
    assert status not in (0, None), captured
    return status, _one_line(captured.err)


def _free_port() -> int:
    """A port on 127.0.0.1 with nothing listening on it."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _run(args: list[str], env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    """``python -m tgng.cli args`` in a fresh process."""
    return subprocess.run([sys.executable, "-m", "tgng.cli", *args], capture_output=True,
                          text=True, timeout=120, cwd=kw.pop("cwd", ROOT), env=env, **kw)


# ------------------------------------------------------------------ the rows of the table
def test_serve_rejects_a_port_beyond_65535(capsys):
    status, line = _fails(["serve", "--port", "99999"], capsys)
    assert status == 2
    assert line.startswith("tgng serve: error: argument --port:")
    assert "from 1 to 65535, got '99999'" in line


def test_evaluate_names_the_layouts_for_an_unknown_maze(capsys):
    status, line = _fails(["evaluate", "--maze", "nosuch"], capsys)
    assert status == 2
    assert line.startswith("tgng evaluate: error: argument --maze: no maze layout 'nosuch'")
    assert "teleport" in line and "tgng evaluate --help" in line


@pytest.fixture
def clean_settings(monkeypatch):
    """Let serve set TGNG_DATABASE_URL and read the settings; restore both afterwards."""
    pytest.importorskip("fastapi")
    from service.config import get_settings

    monkeypatch.delenv("TGNG_DATABASE_URL", raising=False)
    yield
    get_settings.cache_clear()


@pytest.mark.parametrize("url", ["postgresql+psycopg://postgres@127.0.0.1:5432/nosuchdb",
                                 "postgresql+psycopg://postgres:s3cret@127.0.0.1:5432/nosuchdb"])
def test_serve_says_the_database_cannot_be_opened(url, capsys, clean_settings):
    status, line = _fails(["serve", "--database-url", url], capsys)
    assert status == 1
    assert line.startswith("tgng serve: error: cannot open the database postgresql+psycopg://")
    assert "nosuchdb" in line and "check --database-url" in line
    assert "s3cret" not in line


def test_serve_says_a_sqlite_file_cannot_be_opened(tmp_path, capsys, clean_settings):
    url = f"sqlite:///{tmp_path}/no/such/folder/x.sqlite"
    status, line = _fails(["serve", "--database-url", url], capsys)
    assert status == 1
    assert "cannot open the database" in line and "unable to open database file" in line


def test_serve_names_a_bad_setting(monkeypatch, capsys, clean_settings):
    monkeypatch.setenv("TGNG_MAX_K", "many")
    status, line = _fails(["serve"], capsys)
    assert status == 2
    assert line.startswith("tgng serve: error: bad setting TGNG_MAX_K:")


def test_explore_without_a_server_says_to_start_one():
    pytest.importorskip("httpx")
    url = f"http://127.0.0.1:{_free_port()}"
    r = _run(["explore", "--url", url, "--steps", "100"])
    assert r.returncode == 1
    line = _one_line(r.stderr)
    assert line.startswith(f"tgng explore: error: no service answers at {url}")
    assert "start one with `tgng serve`" in line and "--url" in line
    assert r.stdout == ""


def test_evaluate_says_steps_must_be_a_positive_integer(capsys):
    status, line = _fails(["evaluate", "--steps", "abc"], capsys)
    assert status == 2
    assert line == ("tgng evaluate: error: argument --steps: expected an integer >= 1, got 'abc' "
                    "(see tgng evaluate --help)")


# ------------------------------------------------------------- the same class in the other options
@pytest.mark.parametrize("argv, expected", [
    (["evaluate", "--theta", "abc"], "argument --theta: expected a number > 0 or 'auto'"),
    (["evaluate", "--theta", "-1"], "argument --theta: expected a number > 0 or 'auto'"),
    (["evaluate", "--jobs", "0"], "argument --jobs: expected an integer >= 1, got '0'"),
    (["evaluate", "--noise", "-1"], "argument --noise: expected a number >= 0, got '-1'"),
    (["evaluate", "--noise", "nan"], "argument --noise: expected a number >= 0"),
    (["evaluate", "--penalty", "up=0.5"], "argument --penalty: 'up=0.5': expected DIRECTION="),
    (["evaluate", "--penalty", "+x=2"], "the penalty must be in [0, 1]"),
    (["evaluate", "--penalty", "+x=abc"], "expected DIRECTION=PENALTY"),
    (["evaluate", "--delta", "5"], "argument --delta: expected a number in (0, 1], got '5'"),
    (["evaluate", "--beta-m", "0"], "argument --beta-m: expected a number in (0, 1]"),
    (["evaluate", "--max-age", "-1"], "argument --max-age: expected an integer >= 0"),
    (["evaluate", "--gamma", "1"], "argument --gamma: expected a number in (0, 1), got '1'"),
    (["evaluate", "--step-length", "1.5"], "argument --step-length: expected a number in (0, 1)"),
    (["evaluate", "--max-steps", "0"], "argument --max-steps: expected an integer >= 1"),
    (["evaluate", "--seeds", "ten"], "argument --seeds: expected an integer >= 1"),
    (["evaluate", "--sensor", "sonar"], "argument --sensor: invalid choice: 'sonar'"),
    (["experiment", "fig3", "--scale", "abc"], "argument --scale: expected a number > 0"),
    (["experiment", "fig3", "--jobs", "0"], "argument --jobs: expected an integer >= 1"),
    (["experiment", "fig11"], "argument NAME: invalid choice: 'fig11'"),
    (["serve", "--port", "http"], "argument --port: expected an integer from 1 to 65535"),
    (["serve", "--workers", "0"], "argument --workers: expected an integer >= 1"),
    (["serve", "--log-level", "loud"], "argument --log-level: invalid choice: 'loud'"),
    (["explore", "--batch", "0"], "argument --batch: expected an integer >= 1"),
    (["explore", "--steps", "-5"], "argument --steps: expected an integer >= 1"),
    (["explore", "--seed", "-1"], "argument --seed: expected an integer >= 0"),
    (["explore", "--goals", "-1"], "argument --goals: expected an integer >= 0"),
    (["explore", "--theta", "x"], "argument --theta: expected a number > 0 or 'auto'"),
    (["explore", "--maze", "nosuch"], "argument --maze: no maze layout 'nosuch'"),
    (["explore", "--url", "localhost:8000"], "argument --url: expected an http:// or https://"),
    (["frobnicate"], "argument COMMAND: invalid choice: 'frobnicate'"),
    ([], "the following arguments are required: COMMAND"),
])
def test_every_bad_option_is_one_readable_line(argv, expected, capsys):
    status, line = _fails(argv, capsys)
    assert status == 2
    assert expected in line
    assert "invalid _" not in line and "value:" not in line  # argparse's "invalid _f value: 'x'"
    assert line.endswith("--help)")


def test_bad_learner_parameters_are_one_line_before_any_exploration(monkeypatch, capsys):
    """The check of TGNG.validate_params runs once, in this process, before learning."""
    made = tgng.cli.learning_options

    def bad_delta(args):
        options = made(args)
        options["learner"]["delta"] = 5.0
        return options

    monkeypatch.setattr(tgng.cli, "learning_options", bad_delta)
    monkeypatch.setattr(tgng.cli, "run_seed", lambda **kw: pytest.fail("explored anyway"))
    status, line = _fails(["evaluate", "--steps", "100", "--seeds", "1"], capsys)
    assert status == 2
    assert line == ("tgng evaluate: error: invalid learner parameters: "
                    "delta must be in (0, 1], got 5.0")
    with pytest.raises(CLIError, match="max_age must be"):
        check_learner({"learner": {"theta": 0.4, "max_age": -3}})


def test_debug_shows_the_traceback_and_an_unexpected_error_is_one_line(monkeypatch, capsys):
    def boom(args):
        raise KeyError("frames")

    monkeypatch.setattr(tgng.cli, "cmd_evaluate", boom)
    status, line = _fails(["evaluate"], capsys)
    assert status == 1
    assert line == ("tgng evaluate: error: KeyError: 'frames' "
                    "(tgng --debug evaluate ... shows the traceback)")
    for argv in (["--debug", "evaluate"], ["evaluate", "--debug"]):
        with pytest.raises(KeyError):
            main(argv)


@pytest.mark.parametrize("sensor", ["xy", "distance"])
def test_evaluate_and_render_learn_with_the_learners_threshold_for_either_sensor(sensor):
    """No threshold given: the learner's default ("auto") for both sensors, not a per-sensor
    table (the reproduction's experiments keep the paper's .4 and 5, tests/test_experiments)."""
    from tgng.learner import TGNG

    parser = tgng.cli.build_parser()
    args = parser.parse_args(["evaluate", "--sensor", sensor])
    assert tgng.cli.learning_options(args)["learner"]["theta"] == TGNG().theta == "auto"
    args = parser.parse_args(["render", "--explore", "teleport", "--sensor", sensor, "-o", "x.svg"])
    assert args.theta is None  # render --explore then builds TGNG() with no theta
    given = parser.parse_args(["evaluate", "--sensor", sensor, "--theta", "5"])
    assert tgng.cli.learning_options(given)["learner"]["theta"] == 5


def test_evaluate_refuses_a_json_file_in_a_missing_folder(tmp_path, capsys):
    out = tmp_path / "missing" / "out.json"
    status, line = _fails(["evaluate", "--steps", "100", "--seeds", "1", "--json", str(out)],
                          capsys)
    assert status == 2
    assert line.startswith(f"tgng evaluate: error: cannot write --json {out}: no folder")


# ------------------------------------------------------------------ the library without the extra
@pytest.fixture(scope="module")
def no_service_extra(tmp_path_factory) -> dict:
    """An environment whose Python cannot import any module of the service extra."""
    folder = tmp_path_factory.mktemp("no_service_extra")
    (folder / "sitecustomize.py").write_text(
        "import sys\n"
        f"for name in {SERVICE_MODULES!r}:\n"
        "    sys.modules[name] = None  # import fails, importlib.util.find_spec gives None\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(ROOT)])
    probe = subprocess.run([sys.executable, "-c", "import fastapi"], env=env, capture_output=True)
    assert probe.returncode != 0, "the sitecustomize hook did not block fastapi"
    return env


@pytest.mark.parametrize("command", ["serve", "explore"])
def test_service_commands_without_the_extra_name_it(command, no_service_extra):
    r = _run([command], env=no_service_extra)
    assert r.returncode == 1
    line = _one_line(r.stderr)
    assert line.startswith(f"tgng {command}: error: needs the service extra (missing: ")
    assert line.endswith(EXTRA)
    assert r.stdout == ""


def test_the_library_without_the_extra_evaluates_and_lists_every_command(no_service_extra):
    r = _run(["evaluate", "--maze", "empty", "--steps", "300", "--seeds", "1"],
             env=no_service_extra)
    assert r.returncode == 0, r.stderr
    assert "empty xy 300 steps" in r.stdout
    r = _run(["--help"], env=no_service_extra)
    assert r.returncode == 0
    assert re.search(r"serve .*needs: pip install 'tgng\[service\]'", " ".join(r.stdout.split()))


# ----------------------------------------------------------------------------- serve, for real
def test_serve_on_a_taken_port_says_so_in_one_line(tmp_path):
    pytest.importorskip("uvicorn")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = _run(["serve", "--port", str(port), "--database-url",
                  f"sqlite:///{tmp_path / 'x.sqlite'}"], cwd=tmp_path)
    assert r.returncode == 1
    line = _one_line(r.stderr)
    assert line == (f"tgng serve: error: port {port} on 127.0.0.1 is already in use "
                    "(another tgng serve?): stop that server or pass another --port")
    assert r.stdout == ""  # no address that is not served


def _lines(stream, into: queue.Queue) -> None:
    for line in stream:
        into.put(line)


def test_serve_prints_its_address_once_it_answers(tmp_path, capsys):
    pytest.importorskip("uvicorn")
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tgng.cli", "serve", "--port", str(port), "--log-level",
         "warning", "--database-url", f"sqlite:///{tmp_path / 'x.sqlite'}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out: queue.Queue = queue.Queue()
    threading.Thread(target=_lines, args=(proc.stdout, out), daemon=True).start()
    try:
        line = out.get(timeout=60)
        url = f"http://127.0.0.1:{port}"
        assert line.startswith(f"tgng serve: {url} answers (API docs at {url}/docs)")
        assert "1 worker(s)" in line
        no_proxy = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        with no_proxy.open(f"{url}/health", timeout=5) as health:  # answers at once
            assert health.status == 200
        # explore against a service that answers an error: one line, not the problem body
        status, err = _fails(["explore", "--url", url, "--map-id", "999"], capsys)
        assert status == 1
        assert err == ("tgng explore: error: GET /v1/maps/999: 404 Not Found: map_not_found: "
                       "no map with id 999")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0


# ---------------------------------------------------------- explore against a server that errs
class _Answer(http.server.BaseHTTPRequestHandler):
    """Answers every GET with the class's status, content type and body."""

    status, kind, body = 503, "application/problem+json", b""

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        self.send_response(self.status)
        self.send_header("Content-Type", self.kind)
        self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, *args) -> None:
        pass


@pytest.mark.parametrize("status, kind, body, expected", [
    (503, "application/problem+json",
     json.dumps({"type": "urn:tgng:problem:database_unavailable", "status": 503,
                 "code": "database_unavailable", "detail": "the database does not answer",
                 "errors": [{"loc": ["x"], "msg": "m" * 50}] * 40}, indent=2).encode(),
     "GET /health: 503 Service Unavailable: database_unavailable: the database does not answer"),
    (500, "text/html", b"<html>\n<body>\n" + b"<p>oops</p>\n" * 200 + b"</body></html>",
     "GET /health: 500 Internal Server Error: <html> <body> <p>oops</p>"),
    (200, "text/html", b"<html>not a tgng service</html>", "GET /health: the answer is not JSON"),
])
def test_explore_prints_a_server_error_in_one_line(status, kind, body, expected, capsys):
    pytest.importorskip("httpx")
    handler = type("Handler", (_Answer,), {"status": status, "kind": kind, "body": body})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        code, line = _fails(["explore", "--url", url], capsys)
    finally:
        server.shutdown()
        server.server_close()
    assert code == 1
    assert line.startswith(f"tgng explore: error: {expected}")
    assert len(line) < 300


# ----------------------------------------------------------------------------------- help text
@pytest.mark.parametrize("command", [[], ["evaluate"], ["experiment"], ["serve"], ["explore"]])
def test_help_shows_no_restructuredtext_markup(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "``" not in out and ":func:" not in out and ":class:" not in out
    assert "--debug" in out


def test_experiments_are_listed_in_figure_order_and_run_in_their_own(capsys):
    with pytest.raises(SystemExit):
        main(["experiment", "--help"])
    out = capsys.readouterr().out
    listing = out.split("experiments:")[1].split("positional arguments:")[0]
    # the paper's figures in order, then `all`, then the experiments beyond the paper
    beyond = ["robustness", "baselines", "change", "sensitivity"]
    assert re.findall(r"^  (\w+) +\S", listing, flags=re.M) == [*FIGURE_ORDER, "all", *beyond]
    _, line = _fails(["experiment", "fig11"], capsys)  # the NAME choices, in the same order
    assert re.findall(r"'(\w+)'", line.split("choose from")[1]) == [*FIGURE_ORDER, "all",
                                                                     *beyond]
    # `all` runs them in the dict's order: the x,y-only experiments first (unchanged)
    assert list(EXPERIMENTS) == ["fig3", "fig4", "fig8", "fig9", "fig5", "table1", "fig6",
                                 "fig7", "fig10", "auto"]


def test_serve_workers_help_agrees_with_the_docs(capsys):
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "use PostgreSQL for >1" not in out
    assert "Several workers answer reads in parallel on either backend; on SQLite their " \
           "ingests queue" in out
    docs = " ".join((ROOT / "docs" / "service.md").read_text().split())
    assert "Several workers answer reads in parallel on either backend" in docs
    assert "on SQLite their ingests queue" in docs


def test_readme_runs_the_command_one_way():
    """Every tgng or python invocation in the README goes through .venv/bin/."""
    text = (ROOT / "README.md").read_text()
    code = re.findall(r"```\w*\n(.*?)```", text, flags=re.S) + re.findall(r"`([^`\n]+)`", text)
    bare = [c for c in code
            if re.search(r"(?<![/\w.-])(tgng (evaluate|experiment|serve|explore)|python )", c)]
    assert bare == []


def test_an_interrupted_command_is_one_line(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(tgng.cli, "cmd_evaluate", interrupted)
    status, line = _fails(["evaluate"], capsys)
    assert (status, line) == (130, "tgng evaluate: interrupted")


class _Recorder(_Answer):
    """Answers 401, recording each request's Authorization header in the class's ``seen``."""

    status, kind = 401, "application/problem+json"
    body = json.dumps({"status": 401, "code": "unauthorized", "detail": "no"}).encode()
    seen: list[str | None] = []

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        self.seen.append(self.headers.get("Authorization"))
        super().do_GET()

    do_POST = do_GET  # noqa: N815 (http.server's name)


@pytest.mark.parametrize("flag, env, sent", [
    (["--key", "tgng_flag"], "tgng_env", "Bearer tgng_flag"),  # the flag wins
    ([], "tgng_env", "Bearer tgng_env"),
    ([], None, None),
])
def test_explore_sends_the_api_key_of_its_flag_or_the_environment(flag, env, sent, capsys,
                                                                  monkeypatch):
    pytest.importorskip("httpx")
    if env is None:
        monkeypatch.delenv("TGNG_API_KEY", raising=False)
    else:
        monkeypatch.setenv("TGNG_API_KEY", env)
    handler = type("Handler", (_Recorder,), {"seen": []})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        code, line = _fails(["explore", "--url", url, *flag], capsys)
    finally:
        server.shutdown()
        server.server_close()
    assert code == 1 and "401 Unauthorized: unauthorized: no" in line
    assert handler.seen and set(handler.seen) == {sent}


class _NoWayOn(http.server.BaseHTTPRequestHandler):
    """A service whose map plans to the goal, but whose /act finds no way on from the robot."""

    def _json(self, status: int, body: dict) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        self._json(200, {"status": "ok"})

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        self.rfile.read(int(self.headers["Content-Length"]))
        path = self.path
        if path == "/v1/maps":
            self._json(201, {"id": 1, "name": "m", "steps": 0})
        elif path.endswith("/observations"):
            self._json(200, {"version": 2, "steps": 50, "nodes": 3, "edges": 2})
        elif path.endswith("/plan"):
            self._json(200, {"hops": 1, "length": 1.0, "cost": 0.1, "nodes": [0, 1]})
        else:
            self._json(422, {"status": 422, "code": "unreachable", "reason": "map",
                             "detail": "the map has no path from node 2 to node 1"})

    def log_message(self, *args) -> None:
        pass


def test_explore_stops_the_drive_where_act_finds_no_way_on(capsys):
    pytest.importorskip("httpx")
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _NoWayOn)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        status = main(["explore", "--url", url, "--steps", "50", "--goals", "1"])
    finally:
        server.shutdown()
        server.server_close()
    out = capsys.readouterr()
    assert status == 0, out.err
    assert out.out.splitlines()[-1].startswith("drive: no way on to the goal from (")
    assert out.out.splitlines()[-1].endswith(" after 0 moves (map)")
