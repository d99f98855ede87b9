"""Checks a trajectory file against TASK.md's rules: legal steps and agreeing outcome labels.

In every task: configuration t is judged against the world at step t, among all obstacles.
"""

from __future__ import annotations

import numpy as np

from nfarm.running.rollout import Trajectories
from nfarm.world.scenarios import Scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, RUNNING, TIMEOUT, Task


def check_runs(
    scenarios: Scenarios, runs: Trajectories, task: Task = KELLY1996, *, progress: bool = False
) -> list[str]:
    """Every way ``runs`` breaks the rules, one line each; empty when all is well."""
    from tqdm import tqdm

    if len(runs) != len(scenarios):
        return [f"{len(runs)} runs for {len(scenarios)} scenarios"]
    problems = []
    for k, thetas in enumerate(tqdm(runs.thetas, desc="check", unit="run", leave=False, disable=not progress)):
        sid = int(scenarios.ids[k])
        if int(runs.ids[k]) != sid:
            problems.append(f"run {k}: id {int(runs.ids[k])}, expected {sid}")
            continue
        if not np.array_equal(thetas[0], scenarios.theta0[k]):
            problems.append(f"run {k} (id {sid}): does not start at theta0")
        steps = np.abs(np.diff(thetas, axis=0))
        if len(steps) and steps.max() > task.max_step:
            problems.append(f"run {k} (id {sid}): a step of {steps.max():.17g} rad exceeds {task.max_step}")
        if len(thetas) - 1 > task.max_steps:
            problems.append(f"run {k} (id {sid}): {len(thetas) - 1} steps, more than {task.max_steps}")
        obstacles, goal = scenarios.world(np.arange(1, len(thetas)), k)
        codes = task.judge_among(thetas[1:], obstacles, goal)
        ended = np.flatnonzero(codes != RUNNING)
        if len(ended) and ended[0] != len(codes) - 1:
            problems.append(f"run {k} (id {sid}): goes on after ending at step {ended[0] + 1}")
        truth = int(codes[ended[0]]) if len(ended) else TIMEOUT
        if truth != int(runs.outcome[k]):
            problems.append(
                f"run {k} (id {sid}): labelled {OUTCOMES[int(runs.outcome[k])]}, rules say {OUTCOMES[truth]}"
            )
    return problems
