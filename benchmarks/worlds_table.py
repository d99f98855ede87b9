"""The benchmark across worlds (issue 21's table): the expert, greedy, field, fnn7 and the flagship on
1000 scenarios of each world, success over the scenarios the expert solves with its Wilson 95%
interval (the expert's own row: over all scenarios), the other outcomes, clearance p5 and path
length against the expert's.

    python benchmarks/worlds_table.py --models results/models/fnn7.npz results/models/flagship.npz \
        --out benchmarks/results/worlds_table.json

The models are the default task's, not retrained: in the variants they see the obstacle nearest
the arm, and a model's own sensor filter is off there (it averages one still obstacle).
"""

from __future__ import annotations

import argparse

import numpy as np

from nfarm.control.controllers import load_policy
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.learning.train import versions
from nfarm.running.evaluate import evaluate, expert_verdicts, run_clearances
from nfarm.world.files import write_json
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996, TASKS

OUTCOMES = ("success", "collision", "joint_limit", "timeout")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="*", default=[], help="model files of the default task")
    parser.add_argument("--n", type=int, default=1000, help="scenarios per world")
    parser.add_argument("--seed", type=int, default=2026, help="scenario seed")
    parser.add_argument("--workers", type=int, default=2, help="processes for the expert")
    parser.add_argument("--out", required=True, help="JSON file to write")
    args = parser.parse_args()
    rows = []
    for task in TASKS.values():
        scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed), task=task)
        solvable, expert = expert_verdicts(scenarios, task=task, workers=args.workers)
        policies = [load_policy(name) for name in ("greedy", "field", *args.models)]
        policies = [in_world(p, task) for p in policies]
        for policy in policies:
            result, _ = evaluate(policy, scenarios, solvable, task=task, expert=expert)
            rows.append(row(task.name, result, int(solvable.sum())))
            print(markdown_row(rows[-1]), flush=True)
        counts = expert.counts()  # over all scenarios: the share it solves
        clearance = run_clearances(expert, scenarios, task)
        rows.append({"task": task.name, "policy": "expert", "solvable": int(solvable.sum()), "n": len(solvable)})
        rows[-1].update({name: counts[name] / len(solvable) for name in OUTCOMES})
        rows[-1]["clearance_p5"] = float(np.percentile(clearance, 5))
        print(markdown_row(rows[-1]), flush=True)
    report = {"scenarios": {"seed": args.seed, "n": args.n}, "rows": rows, "versions": versions()}
    write_json(args.out, report, indent=1)
    print(markdown(rows))


def in_world(policy, task):
    """A model's own sensor filter is for the default world's still obstacle."""
    if isinstance(policy, NeuroFuzzyController) and task is not KELLY1996:
        return policy.with_(sensor_filter=False)
    return policy


def row(task: str, result, solvable: int) -> dict:
    rates = result.rates(solvable=True)
    joint = np.asarray(result.joint_ratios, dtype=float)
    return {
        "task": task,
        "policy": result.policy,
        "n": result.n,
        "solvable": solvable,
        **{name: rates[name]["rate"] for name in OUTCOMES},
        "success_ci95": rates["success"]["ci95"],
        "clearance_p5": result.clearance_figures()["p5"],
        "joint_path_ratio_median": float(np.median(joint)) if len(joint) else None,
    }


def markdown_row(r: dict) -> str:
    if "success_ci95" not in r:  # the expert, over all scenarios: the share it solves
        rest = " | ".join(f"{100 * r[name]:.1f}" for name in OUTCOMES)
        return f"| {r['task']} | expert (of all) | {rest} | {r['clearance_p5']:+.3f} | 1 |"
    low, high = r["success_ci95"]
    rest = " | ".join(f"{100 * r[name]:.1f}" for name in OUTCOMES[1:])
    ratio = "" if r["joint_path_ratio_median"] is None else f"{r['joint_path_ratio_median']:.2f}"
    return (
        f"| {r['task']} | {r['policy']} | {100 * r['success']:.1f} [{100 * low:.1f}, {100 * high:.1f}] | {rest} | "
        f"{r['clearance_p5']:+.3f} | {ratio} |"
    )


def markdown(rows: list[dict]) -> str:
    head = "| world | policy | success [95% CI] | collision | joint_limit | timeout | clearance p5 [m] | path ratio |\n"
    return head + "|---|---|---|---|---|---|---|---|\n" + "\n".join(markdown_row(r) for r in rows)


if __name__ == "__main__":
    main()
