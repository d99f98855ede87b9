"""The heuristics' ceiling: the expert itself run through each safety layer and all five.

    python benchmarks/expert_under_layers.py --n 300 --seed 99 --out benchmarks/results/expert_under_layers.json

A layer that changes a move the expert needs makes a scenario fail for any controller
behind it, however good its rule base; this measures how many. The expert alone solves
every solvable scenario.
"""

from __future__ import annotations

import argparse

import numpy as np

from nfarm.control.controllers import with_heuristics
from nfarm.control.heuristics import LAYERS
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.expert.planner import Expert
from nfarm.running.rollout import default_workers, rollout
from nfarm.world.files import write_json
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996 as T
from nfarm.world.task import SUCCESS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--seed", type=int, default=99)
    parser.add_argument("--workers", type=int, default=default_workers())
    parser.add_argument("--out")
    args = parser.parse_args()
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed))
    rows = []
    for names in [(), *((name,) for name in LAYERS), LAYERS]:
        runs = rollout(with_heuristics(Expert(T), names), scenarios, workers=args.workers)
        failed = np.flatnonzero(runs.outcome != SUCCESS)
        rows.append({"layers": list(names), **runs.counts(), "failed_ids": failed.tolist()})
        print(f"{'+'.join(names) or 'none':<48} {runs.counts()}", flush=True)
    if args.out:
        report = {"scenarios": args.n, "seed": args.seed, "margin": LAYER_SETTINGS.margin, "rows": rows}
        write_json(args.out, report, indent=1)


if __name__ == "__main__":
    main()
