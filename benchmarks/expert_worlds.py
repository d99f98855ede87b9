"""The expert in every world: what share of scenarios it solves, and what planning costs.

    python benchmarks/expert_worlds.py --task kelly1996-moving --n 1000 --seed 1 --workers 2 \\
        --out benchmarks/results/expert_worlds.json

For each task named (all three by default): the expert's rollout of ``--n`` scenarios (its
outcomes: the planner's verdicts, ``nfarm.evaluate.expert_verdicts``, in a fresh cache), timed, and
the planner's cost-to-go from every theta(0) (``start_costs``), timed; the figures are added
to ``--out`` under the task's name. ``--verdicts DIR`` also writes each task's verdict file
there, as ``nfarm scenarios --verdicts`` does. ``--hold K`` measures instead, in the moving world,
an expert that plans again only every K steps (``held_plans``): what planning every step buys.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from nfarm.evaluate import expert_verdicts, planner_verdicts, start_costs
from nfarm.files import write_json
from nfarm.planner import Expert
from nfarm.rollout import legal_step
from nfarm.scenarios import sample_scenarios
from nfarm.task import MOVING, OUTCOMES, RUNNING, TASKS, TIMEOUT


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


def held_plans(n: int, seed: int, every: int) -> dict:
    """The moving world's expert planning on the world of step t0 + 1 and holding that plan until
    step t0 + ``every``, its moves judged as a rollout judges them (``rollout_chunk``, in chunks of
    ``Expert.chunk_size`` runs)."""
    task = MOVING
    scenarios = sample_scenarios(n, rng=np.random.default_rng(seed), task=task)
    outcome, steps = np.full(n, TIMEOUT), np.zeros(n, dtype=np.int64)
    start = time.perf_counter()
    for first in range(0, n, Expert.chunk_size):
        chunk = scenarios[first : first + Expert.chunk_size]
        expert = Expert(task, cache_size=2 * len(chunk))  # every run keeps its held plan
        theta, active = chunk.theta0.copy(), np.arange(len(chunk))
        held_obstacles, held_goal = chunk.world(1)
        for t in range(task.max_steps):
            if len(active) == 0:
                break
            if t % every == 0:
                held_obstacles[active], held_goal[active] = chunk.world(t + 1, active)
            move = expert.best_moves_in(theta, held_obstacles[active], held_goal[active])[0]
            theta = legal_step(theta, move, task.max_step)
            steps[first + active] = t + 1
            code = task.judge_among(theta, *chunk.world(t + 1, active))
            ended = code != RUNNING
            outcome[first + active[ended]] = code[ended]
            active, theta = active[~ended], theta[~ended]
    counts = {name: int(np.sum(outcome == code)) for code, name in enumerate(OUTCOMES)}
    seconds = round(time.perf_counter() - start, 1)
    return {"n": n, "seed": seed, "every": every, "counts": counts, "steps": int(steps.sum()), "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", action="append", choices=tuple(TASKS), help="a task (default: all three)")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True, help="JSON file the figures are added to")
    parser.add_argument("--verdicts", type=Path, help="also write each task's verdict file into this folder")
    parser.add_argument("--hold", type=int, action="append", help="measure the moving world's held plans instead")
    args = parser.parse_args()
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for every in args.hold or ():
        held = results.setdefault("kelly1996-moving, held plans", [])
        held.append(held_plans(args.n, args.seed, every))
        print(json.dumps(held[-1]), flush=True)
        write_json(args.out, results, indent=2)
    if args.hold:
        return
    with tempfile.TemporaryDirectory() as cache:
        os.environ["NFARM_CACHE"] = cache  # the rollout is timed, never read from an earlier cache
        for name in args.task or list(TASKS):
            results[name] = measure(name, args.n, args.seed, args.workers, args.verdicts)
            print(name, json.dumps(results[name]), flush=True)
            write_json(args.out, results, indent=2)


if __name__ == "__main__":
    main()
