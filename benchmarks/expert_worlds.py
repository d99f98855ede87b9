"""The expert in every world: what share of scenarios it solves, and what planning costs.

    python benchmarks/expert_worlds.py --task kelly1996-moving --n 1000 --seed 1 --workers 2 \\
        --out benchmarks/results/expert_worlds.json

For each task named (all three by default): the expert's rollout of ``--n`` scenarios (its
outcomes: the planner's verdicts, ``nfarm.running.evaluate.expert_verdicts``, in a fresh cache), timed, and
the planner's cost-to-go from every theta(0) (``start_costs``), timed; the figures are added
to ``--out`` under the task's name. ``--verdicts DIR`` also writes each task's verdict file
there, as ``nfarm scenarios --verdicts`` does. ``--replan-every K`` measures instead the moving
world's expert planning again every K steps (``Expert(replan_every=K)``; default 10).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from nfarm.expert.planner import Expert
from nfarm.running.evaluate import expert_verdicts, planner_verdicts, start_costs
from nfarm.running.rollout import rollout
from nfarm.world.files import write_json
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import MOVING, TASKS


def measure(task_name: str, n: int, seed: int, workers: int, verdicts: Path | None) -> dict:
    task = TASKS[task_name]
    scenarios = sample_scenarios(n, rng=np.random.default_rng(seed), task=task)
    start = time.perf_counter()
    solvable, runs = expert_verdicts(scenarios, task=task, workers=workers)
    rollout_seconds = time.perf_counter() - start
    start = time.perf_counter()
    cost = start_costs(scenarios, task, workers)
    cost_seconds = time.perf_counter() - start
    if verdicts is not None:  # the rollout is cached by now: this adds the costs again
        write_json(verdicts / f"{task_name}.verdicts.json", planner_verdicts(scenarios, task=task, workers=workers))
    return {
        "n": n,
        "seed": seed,
        "workers": workers,
        "counts": runs.counts(),
        "solvable": float(np.mean(solvable)),
        "reachable_at_start": float(np.mean(np.isfinite(cost))),
        "steps": int(sum(len(t) - 1 for t in runs.thetas)),
        "rollout_seconds": round(rollout_seconds, 1),
        "cost_seconds": round(cost_seconds, 1),
    }


def replanning(n: int, seed: int, workers: int, every: int) -> dict:
    """The moving world's expert holding its plans ``every`` steps (``Expert(replan_every=)``)."""
    scenarios = sample_scenarios(n, rng=np.random.default_rng(seed), task=MOVING)
    start = time.perf_counter()
    runs = rollout(Expert(MOVING, replan_every=every), scenarios, task=MOVING, workers=workers)
    seconds = round(time.perf_counter() - start, 1)
    steps = int(sum(len(t) - 1 for t in runs.thetas))
    return {
        "n": n,
        "seed": seed,
        "workers": workers,
        "every": every,
        "counts": runs.counts(),
        "steps": steps,
        "seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", action="append", choices=tuple(TASKS), help="a task (default: all three)")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True, help="JSON file the figures are added to")
    parser.add_argument("--verdicts", type=Path, help="also write each task's verdict file into this folder")
    parser.add_argument(
        "--replan-every", type=int, action="append", help="measure the moving world's expert planning every K steps"
    )
    args = parser.parse_args()
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for every in args.replan_every or ():
        held = results.setdefault("kelly1996-moving, replanning", [])
        held.append(replanning(args.n, args.seed, args.workers, every))
        print(json.dumps(held[-1]), flush=True)
        write_json(args.out, results, indent=2)
    if args.replan_every:
        return
    with tempfile.TemporaryDirectory() as cache:
        os.environ["NFARM_CACHE"] = cache  # the rollout is timed, never read from an earlier cache
        for name in args.task or list(TASKS):
            results[name] = measure(name, args.n, args.seed, args.workers, args.verdicts)
            print(name, json.dumps(results[name]), flush=True)
            write_json(args.out, results, indent=2)


if __name__ == "__main__":
    main()
