"""Success, failures and clearance against sensor noise (issue 19's robustness table): each policy on the
same 1000 scenarios without noise, at TASK.md's reference level and at twice it.

    python benchmarks/robustness.py --models results/models/flagship.npz results/models/fnn7.npz \
        --rules examples/flagship_rules.fll --out benchmarks/results/robustness.json --figure docs/robustness.png

The expert is left out: planning afresh on every noisy observation costs a new field per step (hours
for 1000 runs on 2 cores). A rule base runs with the flagship's six safety layers (``--heuristics all``).
Every policy is measured twice: as it is, and behind the sensor filter (``--filter``, ``*_filtered``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from nfarm.controllers import load_policy, with_heuristics
from nfarm.evaluate import evaluate, expert_verdicts
from nfarm.files import write_json
from nfarm.heuristics import HEURISTICS
from nfarm.noise import REFERENCE, Noise, SensorFilter
from nfarm.plots import plot_success_against_noise
from nfarm.scenarios import sample_scenarios
from nfarm.train import versions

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
    args = parser.parse_args()
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed))
    solvable, expert = expert_verdicts(scenarios, progress=True)
    policies = [load_policy(m) for m in args.models]
    policies += [with_heuristics(load_policy(r), HEURISTICS) for r in args.rules]
    policies += [load_policy(b) for b in args.baselines.split(",") if b]
    policies += [SensorFilter(p) for p in policies]  # each again behind the sensor filter (--filter)
    rows = []
    for policy in policies:
        for level, noise in LEVELS.items():
            start = time.perf_counter()
            result, _ = evaluate(policy, scenarios, solvable, expert=expert, noise=noise, noise_seed=args.noise_seed)
            rates = result.rates()
            row = {
                "policy": policy.name,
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
