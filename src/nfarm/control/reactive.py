"""Reactive steps from the geometry alone: damped least squares toward the goal, and a
repulsive potential field off the obstacle. The ``greedy`` and ``field`` baselines are
these steps; the oscillation heuristic uses the field step as its way out, and the
approach and slide heuristics the constrained step onto the goal."""

from __future__ import annotations

import numpy as np

from nfarm.world.task import KELLY1996, Task, nearest_on_segment

DAMPING = 0.05  # [m] damped least squares: J^T (J J^T + DAMPING^2 I)^-1
REPULSION_RANGE = 0.25  # [m] links closer than this to the obstacle surface are pushed away
REPULSION_GAIN = 0.1  # repulsive step per unit of (1/clearance - 1/range) [rad m]
ONTO_GOAL_DAMPING = 0.01  # [m] damping of the constrained step onto the goal (near-exact)
LIMIT_MARGIN = 1e-6  # [rad] constrained steps stop this far inside the joint limits


def toward_goal(theta: np.ndarray, goal: np.ndarray, task: Task = KELLY1996, damping: float = DAMPING) -> np.ndarray:
    """The damped-least-squares joint step that moves the end-effector onto the goal; (n, 3)."""
    jac = task.jacobian(theta)
    error = goal - task.fkine(theta)
    jjt = jac @ np.swapaxes(jac, -1, -2) + damping**2 * np.eye(2)
    return np.einsum("nji,nj->ni", jac, np.linalg.solve(jjt, error[..., None])[..., 0])


def repulsion(theta: np.ndarray, obstacle: np.ndarray, task: Task = KELLY1996) -> np.ndarray:
    """Joint step pushing each link's nearest point off the obstacle, inside the range; (n, 3)."""
    points = task.fkine_all(theta)  # (n, 4, 2)
    push = np.zeros_like(theta)
    for link in range(3):
        nearest, distance = nearest_on_segment(obstacle, points[:, link], points[:, link + 1])
        away = nearest - obstacle
        surface = np.maximum(distance - task.obstacle_radius, 1e-3)
        gain = np.where(surface < REPULSION_RANGE, REPULSION_GAIN * (1 / surface - 1 / REPULSION_RANGE), 0.0)
        direction = away / np.maximum(distance, 1e-9)[:, None]
        for joint in range(link + 1):  # joints up to this link move the nearest point
            lever = nearest - points[:, joint]
            column = np.stack([-lever[:, 1], lever[:, 0]], axis=-1)
            push[:, joint] += gain * np.sum(column * direction, -1)
    return push


def reactive_step(
    theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray, *, repel: bool, task: Task = KELLY1996
) -> np.ndarray:
    """Toward the goal (plus repulsion), at most one step per joint, stopping at the limits."""
    step = toward_goal(theta, goal, task)
    if repel:
        step = step + repulsion(theta, obstacle, task)
    largest = np.max(np.abs(step), axis=-1, keepdims=True)
    step = step * np.minimum(1.0, task.max_step / np.maximum(largest, 1e-12))
    return np.clip(theta + step, task.qlim[:, 0], task.qlim[:, 1]) - theta


def step_onto_goal(theta: np.ndarray, goal: np.ndarray, iterations: int, task: Task = KELLY1996) -> np.ndarray:
    """The step that brings the end-effector nearest the goal within the step bound and the joint
    limits: damped least squares, iterated, clipped to both after each iteration; (n, 3).

    Where a joint is held at its limit the others take over its share of the motion.
    """
    low, high = task.qlim[:, 0] + LIMIT_MARGIN, task.qlim[:, 1] - LIMIT_MARGIN
    step = np.zeros_like(theta)
    for _ in range(iterations):
        pull = toward_goal(theta + step, goal, task, ONTO_GOAL_DAMPING)
        step = np.clip(step + pull, -task.max_step, task.max_step)
        step = np.clip(theta + step, low, high) - theta
    return step
