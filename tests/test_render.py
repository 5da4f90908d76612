"""tgng.render: the SVG holds one element per node and edge where they are, one-way edges
carry an arrow, a plan's polylines go through its nodes, a layout's walls are drawn, and no
picture is ever empty."""

from __future__ import annotations

import fcntl
import http.server
import json
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import threading
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import Constraints, plan
from tgng.render import (
    draw,
    embed,
    positions_from_stream,
    render_png,
    render_svg,
    state_from_json,
)
from tgng.state import TGNGState
from tgng.world import Maze, explore

NS = {"svg": "http://www.w3.org/2000/svg"}

# Six columns, five rows; one teleporter pair A in the side walls (row 2).
LAYOUT = """\
######
#....#
A....A
#....#
######
"""


def small_state(sensor_dim: int = 2) -> TGNGState:
    """Four nodes in a row and up: 0-1 and 1-2 both ways, 2 -> 3 one way only."""
    nodes = np.array([[1.5, 2.5], [2.5, 2.5], [3.5, 2.5], [3.5, 3.5]])
    if sensor_dim != 2:
        nodes = np.column_stack([nodes, np.zeros((4, sensor_dim - 2))])
    return TGNGState(
        params={}, sensor_dim=sensor_dim, motor_dim=2, nodes=nodes,
        edge_ids=np.arange(3), edges=np.array([[0, 1], [1, 2], [2, 3]]),
        experience=np.array([[1.0, 1.0], [2.0, 2.0], [0.5, 0.0]]),
        motors=np.array([[[1, 0], [-1, 0]], [[1, 0], [-1, 0]], [[0, 1], [0, -1]]], dtype=float),
        age=np.zeros(3), next_edge_id=3, previous_winner=3, previous_input=nodes[3], n_steps=9)


def parse(svg: str) -> ET.Element:
    return ET.fromstring(svg)


def group(root: ET.Element, gid: str) -> ET.Element:
    found = root.find(f".//svg:g[@id='{gid}']", NS)
    assert found is not None, f"no <g id={gid!r}>"
    return found


def node_centres(root: ET.Element) -> dict[int, tuple[float, float]]:
    return {int(c.get("data-node")): (float(c.get("cx")), float(c.get("cy")))
            for c in group(root, "nodes").findall("svg:circle", NS)}


def test_one_circle_per_node_and_one_line_per_pair_at_the_prototypes():
    root = parse(render_svg(small_state()))
    circles = group(root, "nodes").findall("svg:circle", NS)
    lines = group(root, "edges").findall("svg:line", NS)
    assert len(circles) == 4
    assert sorted(line.get("data-edge") for line in lines) == ["0-1", "1-2", "2-3"]
    centres = node_centres(root)
    # Same y for the three nodes of the row (y up in the map is y down in the picture), and
    # equal steps in x between them.
    assert centres[0][1] == centres[1][1] == centres[2][1] > centres[3][1]
    assert centres[1][0] - centres[0][0] == pytest.approx(centres[2][0] - centres[1][0], abs=0.2)
    # Lines start at their first node's centre.
    for line in lines:
        u = int(line.get("data-edge").split("-")[0])
        assert (float(line.get("x1")), float(line.get("y1"))) == centres[u]


def test_only_the_one_way_edge_has_an_arrow_pointing_the_way_it_was_experienced():
    root = parse(render_svg(small_state()))
    lines = {line.get("data-edge"): line for line in group(root, "edges").findall("svg:line", NS)}
    assert lines["2-3"].get("marker-end") == "url(#arrow)"
    assert lines["0-1"].get("marker-end") is None and lines["1-2"].get("marker-end") is None
    assert root.find(".//svg:defs/svg:marker[@id='arrow']", NS) is not None
    # The arrow ends just short of node 3 (the node it enters), on the way from node 2.
    centres = node_centres(root)
    end = np.array([float(lines["2-3"].get("x2")), float(lines["2-3"].get("y2"))])
    assert 0 < np.linalg.norm(end - np.array(centres[3])) < 6
    assert np.linalg.norm(end - np.array(centres[2])) < np.linalg.norm(
        np.array(centres[3]) - np.array(centres[2]))


def test_line_width_grows_with_experience():
    root = parse(render_svg(small_state()))
    width = {line.get("data-edge"): float(line.get("stroke-width"))
             for line in group(root, "edges").findall("svg:line", NS)}
    assert width["2-3"] < width["0-1"] < width["1-2"]


def test_a_plan_is_drawn_through_the_centres_of_its_nodes_in_order():
    root = parse(render_svg(small_state(), plan=[0, 1, 2, 3]))
    layer = group(root, "plan")
    assert layer.get("data-nodes") == "0 1 2 3"
    centres = node_centres(root)
    points: list[tuple[float, float]] = []
    for polyline in layer.findall("svg:polyline", NS):
        run = [tuple(map(float, p.split(","))) for p in polyline.get("points").split()]
        if points:  # runs share their end node
            assert run[0] == points[-1]
            run = run[1:]
        points += run
    assert points == [centres[i] for i in (0, 1, 2, 3)]
    assert layer.find("svg:circle[@id='start']", NS) is not None
    assert layer.find("svg:circle[@id='goal']", NS) is not None


def test_a_planned_path_through_a_teleporter_dashes_the_jump():
    traj = explore("teleport", 60_000, sensor="xy", seed=0)
    model = TGNG(theta=0.4).partial_fit(traj.sensors, traj.motors, traj.resets)
    graph = model.graph()
    start, goal = graph.nearest([1.5, 19.5]), graph.nearest([19.5, 1.5])
    p = plan(graph, start, goal)
    d = draw(graph, maze="teleport", plan=p)
    assert any(d.plan_jumps), "the shortest way between these corners is a teleporter"
    root = parse(render_svg(graph, maze="teleport", plan=p))
    runs = group(root, "plan").findall("svg:polyline", NS)
    assert {r.get("class") for r in runs} == {"walk", "jump"}
    assert all(r.get("stroke-dasharray") for r in runs if r.get("class") == "jump")
    jumps = [line for line in group(root, "edges").findall("svg:line", NS)
             if line.get("stroke-dasharray")]
    assert jumps, "the teleporter edges are drawn dashed"


def test_walls_and_teleporters_are_drawn_when_a_layout_is_given():
    maze = Maze.from_text(LAYOUT, name="tiny")
    root = parse(render_svg(small_state(), maze=maze))
    # Wall runs per row: 1, 2 (either side), 0 (teleporters at both ends), 2, 1.
    assert len(group(root, "walls").findall("svg:rect", NS)) == 6
    teleporters = group(root, "teleporters")
    assert len(teleporters.findall("svg:rect", NS)) == 2
    assert [t.text for t in teleporters.findall("svg:text", NS)] == ["A", "A"]
    # The top row is one run of six blocks.
    top = group(root, "walls").findall("svg:rect", NS)[0]
    assert float(top.get("width")) == pytest.approx(6 * float(top.get("height")), abs=0.5)
    plain = parse(render_svg(small_state()))
    assert not group(plain, "walls").findall("svg:rect", NS)


def test_a_legend_and_a_scale_bar():
    root = parse(render_svg(small_state(), maze=Maze.from_text(LAYOUT), plan=[0, 1]))
    legend = " ".join(t.text or "" for t in group(root, "legend").iter(f"{{{NS['svg']}}}text"))
    for words in ("node", "edge, one direction", "edge width: experience", "wall block",
                  "teleporter pair", "plan: 1 hops", "start (node 0)", "goal (node 1)"):
        assert words in legend
    scale = group(root, "scale")
    assert scale.find("svg:path", NS) is not None
    assert scale.find("svg:text", NS).text == "1 block"


def test_an_empty_map_says_so():
    empty = TGNGState.empty(2, 2, {})
    root = parse(render_svg(empty))
    texts = [t.text for t in root.iter(f"{{{NS['svg']}}}text")]
    assert "empty map: no nodes yet" in texts
    assert not group(root, "nodes").findall("svg:circle", NS)
    with_walls = parse(render_svg(empty, maze=Maze.from_text(LAYOUT)))
    assert group(with_walls, "walls").findall("svg:rect", NS)


def test_maps_without_2d_prototypes_are_laid_out_by_spring_or_by_stream_positions():
    state = small_state(sensor_dim=3)
    emb = embed(state)
    assert emb.kind == "spring" and not emb.metric and emb.positions.shape == (4, 2)
    assert np.array_equal(embed(state).positions, emb.positions), "a fixed seed"
    root = parse(render_svg(state, maze=Maze.from_text(LAYOUT)))
    assert len(group(root, "nodes").findall("svg:circle", NS)) == 4
    assert not group(root, "walls").findall("svg:rect", NS), "walls need maze coordinates"
    assert group(root, "scale").find("svg:path", NS) is None
    # With the stream's positions: each node where its nearest reading was read.
    sensors = state.nodes + 0.01
    positions = np.array([[1.5, 2.5], [2.5, 2.5], [3.5, 2.5], [3.5, 3.5]])
    placed = embed(state, positions=positions_from_stream(state.nodes, sensors, positions))
    assert placed.kind == "stream" and np.array_equal(placed.positions, positions)
    root = parse(render_svg(state, embedding=placed, maze=Maze.from_text(LAYOUT)))
    assert group(root, "walls").findall("svg:rect", NS)


def test_values_colour_the_nodes_and_reachable_ones_are_highlighted():
    root = parse(render_svg(small_state(), values=[1.0, 0.5, 0.25, np.nan], value_scale="log",
                            value_label="goal activation", goal=0))
    fills = [c.get("fill") for c in group(root, "nodes").findall("svg:circle", NS)]
    assert len(set(fills[:3])) == 3 and fills[3] == "#dddddd"
    assert root.find(".//svg:circle[@id='goal']", NS) is not None
    legend = " ".join(t.text or "" for t in group(root, "legend").iter(f"{{{NS['svg']}}}text"))
    assert "goal activation (log scale)" in legend and "no value" in legend
    root = parse(render_svg(small_state(), reachable=[0, 1]))
    fills = [c.get("fill") for c in group(root, "nodes").findall("svg:circle", NS)]
    assert fills[0] == fills[1] != fills[2] == fills[3]


def test_arguments_that_do_not_fit_the_map_are_value_errors():
    state = small_state()
    for kwargs in ({"plan": [0, 9]}, {"reachable": [7]}, {"values": [1.0]}, {"goal": 4},
                   {"value_scale": "cubic"}):
        with pytest.raises(ValueError):
            draw(state, **kwargs)
    with pytest.raises(FileNotFoundError):
        draw(state, maze="no-such-layout")


def test_png_is_a_picture():
    png = render_png(small_state(), maze=Maze.from_text(LAYOUT), plan=[0, 1, 2, 3], scale=1)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(png) > 1000


def test_state_from_json_reads_a_state_and_a_snapshot():
    state = small_state()
    assert state_from_json(state.to_json())[1].same_as(state)
    learner = state.to_json()
    outside = {k: learner.pop(k) for k in ("nodes", "params", "sensor_dim", "motor_dim")}
    snapshot = {"graph": {"name": "four", "learner": learner, "params": outside["params"],
                          "sensor_dim": 2, "motor_dim": 2},
                "nodes": [{"id": i, "prototype": p} for i, p in enumerate(outside["nodes"])]}
    name, read = state_from_json(snapshot)
    assert name == "four" and read.same_as(state)


# ---------------------------------------------------------------------------- tgng render
def test_render_command_draws_a_map_file_with_a_plan(tmp_path, capsys):
    from tgng.cli import main

    traj = explore("teleport", 20_000, sensor="xy", seed=1)
    state = TGNG(theta=0.4).partial_fit(traj.sensors, traj.motors, traj.resets).get_state()
    path = tmp_path / "map.json"
    path.write_text(json.dumps(state.to_json()))
    out = tmp_path / "map.svg"
    argv = [str(path), "--layout", "teleport", "--start", "1.5,1.5", "--goal", "19.5,1.5",
            "--penalty", "+x=0.5", "-o", str(out)]
    assert main(["render", *argv]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    root = parse(out.read_text())
    graph = SensorimotorGraph.from_state(state)
    want = plan(graph, graph.nearest([1.5, 1.5]), graph.nearest([19.5, 1.5]),
                Constraints({"+x": 0.5}))
    assert group(root, "plan").get("data-nodes") == " ".join(map(str, want.nodes))
    assert len(group(root, "nodes").findall("svg:circle", NS)) == state.n_nodes
    assert group(root, "walls").findall("svg:rect", NS)
    png = tmp_path / "map.png"
    assert main(["render", str(path), "--goal", "3", "--value", "activation", "-o", str(png),
                 "--scale", "1"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_render_command_reads_a_running_service(tmp_path, capsys):
    from tgng.cli import main

    state = small_state()
    learner = state.to_json()
    outside = {k: learner.pop(k) for k in ("nodes", "params", "sensor_dim", "motor_dim")}
    snapshot = {"graph": {"name": "four", "learner": learner, "params": {}, "sensor_dim": 2,
                          "motor_dim": 2},
                "nodes": [{"id": i, "prototype": p} for i, p in enumerate(outside["nodes"])]}
    seen = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the standard library's name
            seen.append((self.path, self.headers.get("Authorization")))
            ok = self.path == "/v1/maps/7/snapshot"
            body = json.dumps(snapshot if ok else {"code": "map_not_found",
                                                   "detail": "no map"}).encode()
            self.send_response(200 if ok else 404)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_port}"
    try:
        out = tmp_path / "m.svg"
        assert main(["render", "--url", url, "--map-id", "7", "--key", "tgng_k",
                     "-o", str(out)]) == 0
        assert seen[-1] == ("/v1/maps/7/snapshot", "Bearer tgng_k")
        assert len(group(parse(out.read_text()), "nodes").findall("svg:circle", NS)) == 4
        capsys.readouterr()
        assert main(["render", "--url", url, "--map-id", "8", "-o", str(out)]) == 1
        assert "404 map_not_found: no map" in capsys.readouterr().err
    finally:
        server.shutdown()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["-o", "x.svg"], "give exactly one map"),
        (["m.json", "-o", "x.gif"], "must end in .svg or .png"),
        (["no-such.json", "-o", "x.svg"], "cannot read no-such.json"),
    ],
)
def test_render_command_errors_are_one_line(argv, expected, capsys, tmp_path, monkeypatch):
    from tgng.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.json").write_text("{}")
    assert main(["render", *argv]) != 0
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and expected in err


# ---------------------------------------------------------------------------- progress
PROGRESS = re.compile(r"\r|it/s|s/it|seed/s|step/s|obs/s|\d+%\|")


def _tgng(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tgng.cli", *args], text=True, timeout=600,
                          **kw)


def test_long_commands_print_no_progress_into_a_pipe(tmp_path):
    for args in (["evaluate", "--maze", "empty", "--steps", "3000", "--seeds", "2"],
                 ["experiment", "fig3", "--seeds", "2", "--scale", "0.002", "--no-plot",
                  "--out", str(tmp_path / "results")],
                 ["render", "--explore", "empty", "--steps", "30000", "-o",
                  str(tmp_path / "e.svg")]):
        done = _tgng(args, capture_output=True)  # stdout and stderr are pipes, not terminals
        assert done.returncode == 0, done.stderr
        assert not PROGRESS.search(done.stderr) and not PROGRESS.search(done.stdout), done


def test_on_a_terminal_a_progress_bar_is_shown(tmp_path):
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    try:
        done = _tgng(["render", "--explore", "empty", "--steps", "30000", "-o",
                      str(tmp_path / "e.svg")], stdout=subprocess.PIPE, stderr=follower)
        os.close(follower)
        shown = b""
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the terminal is closed once the process is gone
                break
            if not chunk:
                break
            shown += chunk
    finally:
        os.close(leader)
    assert done.returncode == 0
    assert b"learning" in shown and b"100%" in shown


def test_render_command_highlights_the_reachable_set(tmp_path):
    from tgng.cli import main
    from tgng.planner import reachable_within

    state = small_state()
    path = tmp_path / "map.json"
    path.write_text(json.dumps(state.to_json()))
    out = tmp_path / "r.svg"
    assert main(["render", str(path), "--start", "0", "--max-cost", "0.2", "-o", str(out)]) == 0
    want = reachable_within(SensorimotorGraph.from_state(state), 0, max_cost=0.2).nodes
    circles = group(parse(out.read_text()), "nodes").findall("svg:circle", NS)
    highlighted = {int(c.get("data-node")) for c in circles if c.get("fill") == "#1f77b4"}
    assert highlighted == set(want.tolist()) and 0 < len(highlighted) < 4


def test_large_maps_without_2d_prototypes_get_the_spectral_layout():
    n = 450  # beyond SPRING_MAX_NODES: a ring of 3-D readings
    nodes = np.column_stack([np.cos(np.arange(n)), np.sin(np.arange(n)), np.arange(n) / n])
    edges = np.column_stack([np.arange(n), (np.arange(n) + 1) % n])
    state = TGNGState(params={}, sensor_dim=3, motor_dim=2, nodes=nodes,
                      edge_ids=np.arange(n), edges=edges, experience=np.ones((n, 2)),
                      motors=np.zeros((n, 2, 2)), age=np.zeros(n), next_edge_id=n)
    emb = embed(state)
    assert emb.kind == "spectral" and np.isfinite(emb.positions).all()
    assert len(np.unique(emb.positions.round(6), axis=0)) == n
    texts = [t.text for t in parse(render_svg(state)).iter(f"{{{NS['svg']}}}text")]
    assert any("spectral_layout" in (t or "") for t in texts)


def test_render_command_marks_a_goal_alone_and_refuses_odd_node_ids(tmp_path, capsys):
    from tgng.cli import main

    path = tmp_path / "map.json"
    path.write_text(json.dumps(small_state().to_json()))
    out = tmp_path / "g.svg"
    # --goal without --start marks the goal (it was only marked with --value).
    assert main(["render", str(path), "--goal", "2", "-o", str(out)]) == 0
    marker = parse(out.read_text()).find(".//svg:circle[@id='goal']", NS)
    assert marker is not None
    # A superscript digit (str.isdigit) and an id past int()'s digit limit are one-line errors.
    for goal in ("²", "9" * 5000):
        capsys.readouterr()
        assert main(["render", str(path), "--goal", goal, "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and "--goal" in err
