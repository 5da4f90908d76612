"""min_share on training layouts only (docs/robustness.md, section 6), one seed.

The generated case at a step of 0.5 and 1,000,000 steps on training layouts 0-23, and the
teleporter-noise cases sigma = .2 and .3 on training layouts 0-11 at 200,000 steps, with
theta="auto", adapt=0.05 and the given min_share:

    python benchmarks/min_share_training.py 0.1

Prints one JSON line: the success per layout of each case.
"""
import json
import sys
from dataclasses import replace

from tgng.robustness import CASES, run_case, training_case

share = float(sys.argv[1])
learner = {"theta": "auto", "adapt": 0.05, "min_share": share}
out = {"min_share": share}
c = replace(training_case(CASES["generated"], 24), step_lengths=(0.5,), blocks=None,
            steps=1_000_000)
rows = run_case(c, seeds=1, learner=learner)
out["1M"] = [r["success"] for r in rows]
for name in ("teleport-noise-0.2", "teleport-noise-0.3"):
    c = replace(training_case(CASES[name], 12), steps=200_000)
    rows = run_case(c, seeds=1, learner=learner)
    out[name] = [r["success"] for r in rows]
print(json.dumps(out), flush=True)
