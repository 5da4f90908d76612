"""How much to trust a rarely taken edge, on training layouts only (docs/robustness.md, section 6).

One seed. The generated case at a step of 0.5 and 1,000,000 steps on training layouts 0-23
(where hiding rare true edges costs), and the teleporter-noise cases sigma = .2 and .3 on
training layouts 0-11 at 200,000 steps (where trusting noise edges costs), learned with the
learner's defaults overridden by each ``--set`` (values as JSON):

    python benchmarks/edge_trust_training.py --set confidence=0 --set min_share=0.1
    python benchmarks/edge_trust_training.py --set confidence=3 --set confidence_share=0.7

Prints one JSON line: the overrides, and the success per layout of each case with its mean
and worst layout.
"""
import argparse
import json
from dataclasses import replace

from tgng.experiments import parse_setting
from tgng.robustness import CASES, run_case, training_case


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--set", type=parse_setting, action="append", default=[],
                   metavar="KEY=VALUE", help="a learner parameter, its value as JSON (repeatable)")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default: 2)")
    a = p.parse_args()
    learner = dict(a.set)
    out: dict[str, object] = {"set": learner}
    cases = [("1M", replace(training_case(CASES["generated"], 24), step_lengths=(0.5,),
                            blocks=None, steps=1_000_000))]
    cases += [(name, replace(training_case(CASES[name], 12), steps=200_000))
              for name in ("teleport-noise-0.2", "teleport-noise-0.3")]
    for label, case in cases:
        success = [r["success"] for r in run_case(case, seeds=1, jobs=a.jobs, learner=learner)]
        out[label] = {"mean": round(sum(success) / len(success), 2), "worst": min(success),
                      "per_layout": success}
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
