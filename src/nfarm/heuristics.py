"""The paper's suggested heuristics, as a stateless safety layer over any command.

- ``limits``: the command stops short of the joint limits, so a run never ends
  at a joint limit;
- ``collisions``: a command whose next configuration would touch the obstacle
  (with a small margin) is shortened, and failing that replaced by a step that
  moves the arm away from the obstacle, or by no move at all;
- ``oscillation``: a two-step look-ahead spots a command the policy would undo
  at once (the two-point oscillation the paper reports) and takes a reactive
  step instead (toward the goal, pushed off the obstacle), which leaves the cycle.

Each works from the observation alone (the world is rebuilt from it), so the
layer gives the same answer through a rollout, an environment or an exported model.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from nfarm.reactive import reactive_step
from nfarm.task import KELLY1996, Task

HEURISTICS = ("limits", "collisions", "oscillation")
LIMIT_MARGIN = 1e-6  # [rad] commands stop this far inside the limits
COLLISION_MARGIN = 0.01  # [m] extra clearance a command must keep
SHORTER = (0.5, 0.25)  # fractions of a command tried before giving up on it
REVERSAL = -0.5  # cosine between consecutive commands below which they oscillate


def check_heuristics(names: tuple[str, ...]) -> tuple[str, ...]:
    unknown = set(names) - set(HEURISTICS)
    if unknown:
        raise ValueError(f"unknown heuristic(s) {sorted(unknown)}; choose from {', '.join(HEURISTICS)}")
    return tuple(h for h in HEURISTICS if h in names)


def guard(
    policy: Callable[[np.ndarray], np.ndarray], obs: np.ndarray, names: tuple[str, ...], task: Task = KELLY1996
) -> np.ndarray:
    """``policy(obs)`` passed through the named heuristics; obs (n, 7) -> (n, 3)."""
    step = policy(obs)
    if not names:
        return step
    theta, obstacle, goal = task.world_from_obs(obs)
    if "oscillation" in names:
        step = _avoid_reversal(policy, step, theta, obstacle, goal, task)
    if "limits" in names:
        step = within_limits(theta, step, task)
    if "collisions" in names:
        step = _avoid_contact(theta, step, obstacle, task, keep_limits="limits" in names)
    return step


def within_limits(theta: np.ndarray, step: np.ndarray, task: Task = KELLY1996) -> np.ndarray:
    """The step clipped so that theta + step stays inside the joint limits."""
    low, high = task.qlim[:, 0] + LIMIT_MARGIN, task.qlim[:, 1] - LIMIT_MARGIN
    return np.clip(theta + step, np.minimum(low, theta), np.maximum(high, theta)) - theta


def _safe(theta: np.ndarray, obstacle: np.ndarray, task: Task) -> np.ndarray:
    return task.clearance(theta, obstacle) >= task.obstacle_radius + COLLISION_MARGIN


def _avoid_contact(
    theta: np.ndarray, step: np.ndarray, obstacle: np.ndarray, task: Task, keep_limits: bool
) -> np.ndarray:
    step = step.copy()
    bad = ~_safe(theta + step, obstacle, task)
    for fraction in SHORTER:
        if not bad.any():
            return step
        trial = step[bad] * fraction
        ok = _safe(theta[bad] + trial, obstacle[bad], task)
        rows = np.flatnonzero(bad)[ok]
        step[rows] = trial[ok]
        bad[rows] = False
    if bad.any():
        away = _away_from_obstacle(theta[bad], obstacle[bad], task)
        if keep_limits:
            away = within_limits(theta[bad], away, task)
        ok = _safe(theta[bad] + away, obstacle[bad], task)
        rows = np.flatnonzero(bad)
        step[rows] = np.where(ok[:, None], away, 0.0)
    return step


def _away_from_obstacle(theta: np.ndarray, obstacle: np.ndarray, task: Task) -> np.ndarray:
    """A full step up the gradient of the clearance (finite differences)."""
    h = 1e-4
    base = task.clearance(theta, obstacle)
    grad = np.stack([(task.clearance(theta + h * e, obstacle) - base) / h for e in np.eye(3)], axis=-1)
    largest = np.max(np.abs(grad), axis=-1, keepdims=True)
    return task.max_step * grad / np.maximum(largest, 1e-12)


def _avoid_reversal(
    policy: Callable[[np.ndarray], np.ndarray],
    step: np.ndarray,
    theta: np.ndarray,
    obstacle: np.ndarray,
    goal: np.ndarray,
    task: Task,
) -> np.ndarray:
    after = policy(task.observe(theta + step, obstacle, goal))
    dot = np.sum(step * after, axis=-1)
    norms = np.linalg.norm(step, axis=-1) * np.linalg.norm(after, axis=-1)
    reverses = dot < REVERSAL * np.maximum(norms, 1e-12)
    if not reverses.any():
        return step
    # the way out: a reactive step toward the goal and off the obstacle
    step = step.copy()
    step[reverses] = reactive_step(theta[reverses], obstacle[reverses], goal[reverses], repel=True, task=task)
    return step
