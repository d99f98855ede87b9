"""Success, failures and clearance against sensor noise (issue 19's robustness table): each policy on the
same 1000 scenarios without noise, at TASK.md's reference level and at twice it.

    python benchmarks/robustness.py --models results/models/flagship.npz results/models/fnn7.npz \
        --rules examples/flagship_rules.fll --out benchmarks/results/robustness.json --figure docs/robustness.png

Every policy is measured twice: reading its sensors raw, and behind the sensor filter (``--filter``;
rows ``*_filtered``; the flagship of ``nfarm fit`` filters by default). A rule base runs with the
flagship's six safety layers (``--heuristics all``). With ``--expert`` the planner runs too, on the
noisy observation: raw, where each reading is a new world to plan (``--expert-raw N`` of the scenarios
only: a new field per step costs hours for 1000 runs on 2 cores), and filtered, planning on the
estimate rounded to a centimetre (it plans again when the estimate moves by one).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from nfarm.control.controllers import load_policy, with_heuristics
from nfarm.control.heuristics import HEURISTICS
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.expert.planner import Expert
from nfarm.learning.train import versions
from nfarm.running.evaluate import evaluate, expert_verdicts
from nfarm.running.plots import plot_success_against_noise
from nfarm.world.files import write_json
from nfarm.world.noise import REFERENCE, Noise, SensorFilter
from nfarm.world.scenarios import sample_scenarios

LEVELS = {"none": None, "reference": REFERENCE, "2x reference": Noise(2 * REFERENCE.sigma_theta, 2 * REFERENCE.sigma_p)}
OUTCOMES = ("success", "collision", "joint_limit", "timeout")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="*", default=[], help="model files")
    parser.add_argument("--rules", nargs="*", default=[], help="rule bases (.fll), run with all six layers")
    parser.add_argument("--baselines", default="field,greedy", help="comma-separated baseline names")
    parser.add_argument("--n", type=int, default=1000, help="scenarios")
    parser.add_argument("--seed", type=int, default=2026, help="scenario seed")
    parser.add_argument("--noise-seed", type=int, default=0, help="noise seed")
    parser.add_argument("--out", required=True, help="JSON file to write")
    parser.add_argument("--figure", help="PNG of success against noise level")
    parser.add_argument("--expert", action="store_true", help="also the planner on the noisy observation")
    parser.add_argument("--only-expert", action="store_true", help="the planner's rows alone (with --expert)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the expert's runs")
    args = parser.parse_args()
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed))
    solvable, expert = expert_verdicts(scenarios, progress=True)
    policies = [load_policy(m) for m in args.models]
    policies += [with_heuristics(load_policy(r), HEURISTICS) for r in args.rules]
    policies += [load_policy(b) for b in args.baselines.split(",") if b]
    policies = [version for policy in policies for version in (raw(policy), filtered(policy))]
    if args.only_expert:
        policies = []
    if args.expert:
        policies.append(SensorFilter(Expert(world_digits=2)))
    rows = []
    for policy in policies:
        for level, noise in LEVELS.items():
            start = time.perf_counter()
            workers = args.workers if "expert" in policy.name else 1
            result, _ = evaluate(
                policy, scenarios, solvable, expert=expert, noise=noise, noise_seed=args.noise_seed, workers=workers
            )
            rates = result.rates()
            row = {
                "policy": policy.name + ("_filtered" if getattr(policy, "sensor_filter", False) else ""),
                "noise": level,
                "sigma": None if noise is None else [noise.sigma_theta, noise.sigma_p],
                **{name: rates[name]["rate"] for name in OUTCOMES},
                "success_ci95": rates["success"]["ci95"],
                "clearance_p5": result.clearance_figures()["p5"],
                "clearance_min": result.clearance_figures()["min"],
                "seconds": time.perf_counter() - start,
            }
            rows.append(row)
            print(markdown_row(row), flush=True)
    report = {
        "scenarios": {"seed": args.seed, "n": args.n, "solvable": int(solvable.sum())},
        "noise_seed": args.noise_seed,
        "rows": rows,
        "versions": versions(),
    }
    write_json(args.out, report, indent=1)
    print(markdown(rows))
    if args.figure:
        plot_success_against_noise(rows, list(LEVELS), args.figure)


def raw(policy):
    """The policy reading its sensors as they come."""
    return policy.with_(sensor_filter=False) if isinstance(policy, NeuroFuzzyController) else policy


def filtered(policy):
    """The policy behind the sensor filter (a model's own)."""
    return policy.with_(sensor_filter=True) if isinstance(policy, NeuroFuzzyController) else SensorFilter(policy)


def markdown_row(row: dict) -> str:
    low, high = row["success_ci95"]
    rates = " | ".join(f"{100 * row[name]:.1f}" for name in OUTCOMES[1:])
    return (
        f"| {row['policy']} | {row['noise']} | {100 * row['success']:.1f} [{100 * low:.1f}, {100 * high:.1f}] | "
        f"{rates} | {row['clearance_p5']:+.3f} |"
    )


def markdown(rows: list[dict]) -> str:
    head = "| policy | noise | success [95% CI] | collision | joint_limit | timeout | clearance p5 [m] |\n"
    return head + "|---|---|---|---|---|---|---|\n" + "\n".join(markdown_row(r) for r in rows)


if __name__ == "__main__":
    main()
