"""Every policy behind one interface: ``name`` and ``act(obs (n, 7)) -> (n, 3)``.

The expert (the planner), trained neuro-fuzzy models loaded from files, and two
reactive baselines: ``greedy`` (a damped-least-squares step toward the goal that
ignores the obstacle) and ``field`` (the same plus a repulsive potential field).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nfarm.errors import InputError
from nfarm.network import NeuroFuzzyController, check_obs
from nfarm.planner import Expert
from nfarm.task import KELLY1996, Task

DAMPING = 0.05  # [m] damped least squares: J^T (J J^T + DAMPING^2 I)^-1
REPULSION_RANGE = 0.25  # [m] links closer than this to the obstacle surface are pushed away
REPULSION_GAIN = 0.1  # repulsive step per unit of (1/clearance - 1/range) [rad m]


class Greedy:
    """A damped-least-squares step of the end-effector straight toward the goal.

    Its commands stop at the joint limits (the paper's suggested heuristic), so
    a blocked run ends stuck (timeout) rather than at a limit.
    """

    name = "greedy"

    def __init__(self, task: Task = KELLY1996):
        self.task = task

    def act(self, obs: np.ndarray) -> np.ndarray:
        theta, obstacle, goal = self.task.world_from_obs(check_obs(obs))
        step = _bounded(self._toward_goal(theta, goal) + self._avoid(theta, obstacle), self.task.max_step)
        return np.clip(theta + step, self.task.qlim[:, 0], self.task.qlim[:, 1]) - theta

    def _toward_goal(self, theta: np.ndarray, goal: np.ndarray) -> np.ndarray:
        jac = self.task.jacobian(theta)
        error = goal - self.task.fkine(theta)
        jjt = jac @ np.swapaxes(jac, -1, -2) + DAMPING**2 * np.eye(2)
        return np.einsum("nji,nj->ni", jac, np.linalg.solve(jjt, error[..., None])[..., 0])

    def _avoid(self, theta: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
        return np.zeros_like(theta)


class PotentialField(Greedy):
    """Greedy plus a repulsive term pushing each link's nearest point off the obstacle."""

    name = "field"

    def _avoid(self, theta: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
        task = self.task
        points = task.fkine_all(theta)  # (n, 4, 2)
        push = np.zeros_like(theta)
        for link in range(3):
            a, b = points[:, link], points[:, link + 1]
            ab = b - a
            t = np.clip(np.sum((obstacle - a) * ab, -1) / np.sum(ab * ab, -1), 0.0, 1.0)
            nearest = a + t[:, None] * ab
            away = nearest - obstacle
            distance = np.linalg.norm(away, axis=-1)
            surface = np.maximum(distance - task.obstacle_radius, 1e-3)
            gain = np.where(surface < REPULSION_RANGE, REPULSION_GAIN * (1 / surface - 1 / REPULSION_RANGE), 0.0)
            direction = away / np.maximum(distance, 1e-9)[:, None]
            for joint in range(link + 1):  # joints up to this link move the nearest point
                lever = nearest - points[:, joint]
                column = np.stack([-lever[:, 1], lever[:, 0]], axis=-1)
                push[:, joint] += gain * np.sum(column * direction, -1)
        return push


def _bounded(step: np.ndarray, bound: float) -> np.ndarray:
    """Scale each row so its largest joint change is at most ``bound``, keeping its direction."""
    largest = np.max(np.abs(step), axis=-1, keepdims=True)
    return step * np.minimum(1.0, bound / np.maximum(largest, 1e-12))


BASELINES = {"expert": Expert, "greedy": Greedy, "field": PotentialField}


def load_policy(name_or_path: str, task: Task = KELLY1996):
    """``expert``, ``greedy``, ``field``, or the path of a saved model."""
    if name_or_path in BASELINES:
        return BASELINES[name_or_path](task)
    path = Path(name_or_path)
    if not path.exists():
        raise InputError(f"{name_or_path}: no such model file (or policy name: {', '.join(BASELINES)})")
    return NeuroFuzzyController.load(path, task)
