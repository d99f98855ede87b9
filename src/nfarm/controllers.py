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
from nfarm.reactive import reactive_step
from nfarm.task import KELLY1996, Task


class Greedy:
    """A damped-least-squares step of the end-effector straight toward the goal.

    Its commands stop at the joint limits (the paper's suggested heuristic), so
    a blocked run ends stuck (timeout) rather than at a limit.
    """

    name = "greedy"

    def __init__(self, task: Task = KELLY1996):
        self.task = task

    repel = False

    def act(self, obs: np.ndarray) -> np.ndarray:
        theta, obstacle, goal = self.task.world_from_obs(check_obs(obs))
        return reactive_step(theta, obstacle, goal, repel=self.repel, task=self.task)


class PotentialField(Greedy):
    """Greedy plus a repulsive term pushing each link's nearest point off the obstacle."""

    name = "field"
    repel = True


BASELINES = {"expert": Expert, "greedy": Greedy, "field": PotentialField}


def load_policy(name_or_path: str, task: Task = KELLY1996):
    """``expert``, ``greedy``, ``field``, or the path of a saved model."""
    if name_or_path in BASELINES:
        return BASELINES[name_or_path](task)
    path = Path(name_or_path)
    if not path.exists():
        raise InputError(f"{name_or_path}: no such model file (or policy name: {', '.join(BASELINES)})")
    return NeuroFuzzyController.load(path, task)
