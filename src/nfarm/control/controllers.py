"""Every policy behind one interface: ``name`` and ``act(obs (n, 7)) -> (n, 3)``.

The expert (the planner), trained neuro-fuzzy models loaded from files, linguistic rule bases
(FLL files, :mod:`nfarm.rules`), and two reactive baselines: ``greedy`` (a damped-least-squares
step toward the goal that ignores the obstacle) and ``field`` (the same plus a repulsive potential
field). :func:`with_heuristics` runs any of them with exactly the named safety layers.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from nfarm.control.heuristics import LAYERS, check_heuristics, check_margin, drive, guard, start_runs
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.control.reactive import LAYER_SETTINGS, reactive_step
from nfarm.errors import InputError
from nfarm.expert.planner import Expert
from nfarm.world.task import KELLY1996, Task, check_obs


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
    """``expert``, ``greedy``, ``field``, the path of a saved model, or of a rule base (``.fll``)."""
    if name_or_path in BASELINES:
        return BASELINES[name_or_path](task)
    path = Path(name_or_path)
    if not path.exists():
        raise InputError(f"{name_or_path}: no such model file (or policy name: {', '.join(BASELINES)})")
    if path.suffix.lower() == ".fll":
        from nfarm.rules.fll import load_fll

        return load_fll(path, task)
    return NeuroFuzzyController.load(path, task)


class Guarded:
    """A policy run through exactly the named heuristics (:mod:`nfarm.control.heuristics`): the stateless
    layers around every command, keeping ``margin`` [m] of clearance, and, with ``escape``, the
    policy, the reactive step and the policy's own other views (``escape_views``, commands such as
    ``act``: a rule base's rules aiming beside the goal) as drivers, the views before the reactive
    step where the policy's ``escape_views_first`` says so."""

    def __init__(
        self, policy, heuristics: tuple[str, ...], task: Task = KELLY1996, margin: float = LAYER_SETTINGS.margin
    ):
        self.policy, self.task, self.margin = policy, task, check_margin(margin)
        self.heuristics = check_heuristics(tuple(heuristics))
        self.layers = tuple(h for h in self.heuristics if h in LAYERS)
        self.name = policy.name
        self.reactive = PotentialField(task)
        views = [partial(self._guarded, view) for view in getattr(policy, "escape_views", ())]
        first = getattr(policy, "escape_views_first", False)
        self.drivers = [self.act, *([*views, self.reactive_act] if first else [self.reactive_act, *views])]

    def _guarded(self, act, obs: np.ndarray) -> np.ndarray:
        """``act``'s commands through this policy's stateless layers."""
        return guard(act, check_obs(obs), self.layers, self.task, self.margin)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._guarded(self.policy.act, obs)

    def reactive_act(self, obs: np.ndarray) -> np.ndarray:
        """escape's second driver: the reactive step through the same layers."""
        return self._guarded(self.reactive.act, obs)

    def start_runs(self, n: int) -> np.ndarray:
        return start_runs(n)

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = check_obs(obs)
        if "escape" not in self.heuristics:
            return self.act(obs), memory
        return drive(self.drivers, obs, np.asarray(memory, dtype=float))


def with_heuristics(policy, heuristics: tuple[str, ...], margin: float | None = None):
    """``policy`` with exactly these heuristics, keeping ``margin`` [m] (None: the policy's own, or
    ``LAYER_SETTINGS.margin``): a model's own compiled ones replaced, any other policy (a rule base,
    a baseline, the expert) wrapped in :class:`Guarded`; none: the bare policy."""
    margin = getattr(policy, "margin", LAYER_SETTINGS.margin) if margin is None else margin
    if isinstance(policy, Guarded):
        policy = policy.policy
    if isinstance(policy, NeuroFuzzyController):
        return policy.with_(heuristics=tuple(heuristics), margin=margin)
    task = policy.task if hasattr(policy, "task") else KELLY1996
    return Guarded(policy, heuristics, task, margin) if heuristics else policy
