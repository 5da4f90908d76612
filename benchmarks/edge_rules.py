"""Planning-time edge rules on one learned map, for telling noise edges from rare true ones.

Learns one map on a *training* layout (theta="auto", adapt=0.05), then scores the same map
with the traversable edges chosen by each rule (docs/robustness.md, section 6):

* ``all``: every experienced direction (the paper);
* ``share.2``: ``min_share`` 0.2, experience at least 0.2 of the node's best out-edge;
* ``coherence.75``: the mean motor vector's norm at least 0.75 of the step length (a
  noise edge's motors were thought to disagree);
* ``direction.2``: the share among the node's out-edges within 45 degrees of its motor;
* ``share.2|opposite``: share, or a reverse direction whose motor points back (cos < -0.5);
* ``share.2|jump3``: share, or ends more than 3 mean input changes apart (teleports).

    python benchmarks/edge_rules.py generated:islands:11 100000 --noise 0 --seed 0
    python benchmarks/edge_rules.py generated:rooms:0 200000 --noise 0.2

Prints one JSON line: the layout and each rule's success out of 72.
"""

import argparse
import json

import numpy as np

from tgng.evaluation import score_map, step_limit
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.world.env import explore
from tgng.world.maze import Maze


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("layout")
    p.add_argument("steps", type=int)
    p.add_argument("--noise", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--step-length", type=float, default=0.5)
    a = p.parse_args()
    maze = Maze.load(a.layout)
    traj = explore(maze, a.steps, noise=a.noise, step_length=a.step_length, seed=a.seed)
    s = TGNG(theta="auto", adapt=0.05).fit(traj.sensors, traj.motors, traj.resets).get_state()
    n, e = len(s.nodes), len(s.edges)
    src = np.concatenate([s.edges[:, 0], s.edges[:, 1]])
    dst = np.concatenate([s.edges[:, 1], s.edges[:, 0]])
    exp = np.concatenate([s.experience[:, 0], s.experience[:, 1]])
    mv = np.concatenate([s.motors[:, 0], s.motors[:, 1]])
    norm = np.linalg.norm(mv, axis=1)
    best = np.zeros(n)
    np.maximum.at(best, src, exp)
    share = exp / np.maximum(best[src], 1e-300)
    direction = np.zeros_like(exp)  # share among out-edges within 45 degrees
    for u in range(n):
        idx = np.flatnonzero((src == u) & (exp > 0))
        if len(idx):
            unit = mv[idx] / np.maximum(norm[idx], 1e-300)[:, None]
            near = (unit @ unit.T) >= np.sqrt(0.5)
            direction[idx] = exp[idx] / (near @ exp[idx])
    rev = np.concatenate([np.arange(e, 2 * e), np.arange(e)])
    back = np.where(exp[rev] > 0, (mv * mv[rev]).sum(1)
                    / np.maximum(norm * norm[rev], 1e-300), 1.0)
    apart = np.linalg.norm(s.nodes[src] - s.nodes[dst], axis=1)
    rules = {
        "all": np.ones_like(exp, dtype=bool),
        "share.2": share >= 0.2,
        "coherence.75": norm >= 0.75 * a.step_length,
        "direction.2": direction >= 0.2,
        "share.2|opposite": (share >= 0.2) | (back < -0.5),
        "share.2|jump3": (share >= 0.2) | (apart > 3 * s.input_change),
    }
    out: dict[str, object] = {"layout": a.layout, "steps": a.steps, "noise": a.noise,
                              "seed": a.seed, "nodes": n}
    for name, keep in rules.items():
        k = keep & (exp > 0)
        order = np.lexsort((dst[k], src[k]))
        u, v, x, m = src[k][order], dst[k][order], exp[k][order], mv[k][order]
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(u, minlength=n), out=indptr[1:])
        graph = SensorimotorGraph(nodes=s.nodes.copy(), indptr=indptr, indices=v.copy(),
                                  motor=m.copy(), experience=x.copy())
        out[name] = score_map(graph, maze, noise=a.noise, max_steps=step_limit(a.step_length),
                              max_step=a.step_length, seed=a.seed).success
    print(json.dumps(out))


if __name__ == "__main__":
    main()
