"""The expert's speed, and a check that a planner change leaves its answers byte-identical.

    python benchmarks/expert_speed.py record before.npz     # answers of the current planner
    python benchmarks/expert_speed.py compare before.npz    # the same answers again, or a failure
    python benchmarks/expert_speed.py time                  # plan time per scenario, 1000 expert runs

The answers are: the expert's own runs (``rollout``), DAgger labels (``label_visited``) at the
states the greedy baseline visits, and ``best_moves`` at random states of each world, asked
in several orders (first question, later questions beyond the planned part) - on ``--n``
scenarios. The plan time is measured as ``nfarm bench`` does (``_expert_row``: a fresh
field per world, median over 20 scenarios), repeated; timings drift with the machine's load.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from nfarm.control.controllers import Greedy
from nfarm.expert.planner import Expert
from nfarm.learning.dagger import label_visited
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996 as T


def answers(n: int) -> dict[str, np.ndarray]:
    scenarios = sample_scenarios(n, rng=np.random.default_rng(2026))
    runs = rollout(Expert(), scenarios)
    out = {"rollout_outcome": runs.outcome, "rollout_thetas": np.concatenate(runs.thetas)}
    visited = rollout(Greedy(), scenarios)
    out["label_obs"], out["label_moves"] = label_visited(visited, scenarios)
    rng = np.random.default_rng(1)
    expert = Expert()
    moves, costs = [], []
    for k in range(n):
        obstacle, goal = scenarios.obstacle[k], scenarios.goal[k]
        anywhere = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], size=(20, 3))
        for theta in (scenarios.theta0[k : k + 1], runs.thetas[k][len(runs.thetas[k]) // 2 :][:5], anywhere):
            m, c = expert.best_moves(T.observe(theta, obstacle, goal))
            moves.append(m)
            costs.append(c)
    out["query_moves"], out["query_costs"] = np.concatenate(moves), np.concatenate(costs)
    return out


def plan_times(scenarios: int = 20, repeats: int = 5) -> list[float]:
    """Median milliseconds to plan one scenario (as ``nfarm bench``), per repeat."""
    sc = sample_scenarios(scenarios + 1, rng=np.random.default_rng(2026))
    obs = T.observe(sc.theta0, sc.obstacle, sc.goal)
    medians = []
    for _ in range(repeats):
        expert = Expert()
        expert.best_moves(obs[:1])
        times = []
        for k in range(1, len(obs)):
            start = time.perf_counter()
            expert.best_moves(obs[k : k + 1])
            times.append(time.perf_counter() - start)
        medians.append(1e3 * float(np.median(times)))
    return medians


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=("record", "compare", "time"))
    parser.add_argument("path", nargs="?")
    parser.add_argument("--n", type=int, default=50, help="scenarios for record/compare")
    parser.add_argument("--runs", type=int, default=1000, help="expert runs to time (0: skip)")
    args = parser.parse_args()
    if args.action == "record":
        np.savez(args.path, **answers(args.n))
    elif args.action == "compare":
        want = np.load(args.path)
        got = answers(args.n)
        for key in want.files:
            same = want[key].shape == got[key].shape and want[key].tobytes() == got[key].tobytes()
            print(f"{key:16s} {want[key].shape!s:14s} {'identical' if same else 'DIFFERENT'}")
            if not same:
                raise SystemExit(1)
    else:
        medians = plan_times()
        repeats = ", ".join(f"{m:.1f}" for m in medians)
        print(f"plan one scenario: median {np.median(medians):.1f} ms (repeats: {repeats})")
        if args.runs:
            sc = sample_scenarios(args.runs, rng=np.random.default_rng(2026))
            start = time.perf_counter()
            runs = rollout(Expert(), sc)
            print(f"{args.runs} expert runs: {time.perf_counter() - start:.1f} s, {sum(map(len, runs.thetas))} states")


if __name__ == "__main__":
    main()
