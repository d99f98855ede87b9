"""What every peer adapter shares: its run's context, policies that wrap other libraries' models
for nfarm's rollout, learning-curve points, and the files an adapter leaves behind.

Imports only NumPy and nfarm's core (no Gymnasium), so that it runs in the imitation
environment too, whose Gymnasium is older than nfarm.apps.env needs.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.running.rollout import Trajectories, rollout, save_trajectories
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import KELLY1996, SUCCESS, Task

CURVE_SEED = 7919  # learning-curve scenarios: drawn with [seed, CURVE_SEED], apart from the evaluation's


@dataclass
class Context:
    """One peer's run: where to write, the evaluation scenarios and the seed."""

    peer: str
    budget: str
    folder: Path
    scenarios: Scenarios
    seed: int
    quiet: bool = False
    task: Task = KELLY1996
    started: float = field(default_factory=time.perf_counter)

    def say(self, message: str) -> None:
        if not self.quiet:
            print(f"[{self.peer}] {message}", file=sys.stderr, flush=True)

    def curve_scenarios(self, n: int) -> Scenarios:
        """``n`` scenarios for learning curves, the same for every peer of a run, none of the evaluation's."""
        return sample_scenarios(n, rng=np.random.default_rng([self.seed, CURVE_SEED]), task=self.task)

    def trajectory_file(self, seed_index: int = 0) -> str:
        """``PEER.json`` for the first seed, ``PEER.seedK.json`` for the others."""
        return f"{self.peer}.json" if seed_index == 0 else f"{self.peer}.seed{seed_index}.json"

    def save(self, runs: Trajectories, seed_index: int = 0) -> str:
        name = self.trajectory_file(seed_index)
        save_trajectories(self.folder / name, runs, self.task)
        return name


@dataclass(frozen=True)
class ScaledPolicy:
    """A model acting in [-1, 1] per joint (another library's), as an nfarm policy acting in rad."""

    name: str
    predict: Callable[[np.ndarray], np.ndarray]
    """obs (n, 7) -> action in [-1, 1], (n, 3)."""
    max_step: float = KELLY1996.max_step

    def act(self, obs: np.ndarray) -> np.ndarray:
        action = np.asarray(self.predict(np.asarray(obs, dtype=np.float64)), dtype=float).reshape(len(obs), 3)
        return np.clip(action, -1.0, 1.0) * self.max_step


class ReplayPolicy:
    """Planned paths replayed step by step through nfarm's rollout, so that the runs are judged,
    stepped and recorded exactly as every policy's: ``paths[k]`` starts at scenario k's theta(0);
    past its end the arm stays put (a timeout, unless the path's end ended the run)."""

    def __init__(self, name: str, paths: list[np.ndarray]):
        self.name = name
        self.paths = paths
        self.chunk_size = max(1, len(paths))  # one chunk: the memory's run index is the scenario's position

    def start_runs(self, n: int) -> np.ndarray:
        return np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - the rollout calls act_with_memory
        raise NotImplementedError("a replay needs its memory: nfarm's rollout calls act_with_memory")

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        action = np.zeros((len(obs), 3))
        for row, (k, step) in enumerate(memory.astype(int)):
            path = self.paths[k]
            if step + 1 < len(path):
                action[row] = path[step + 1] - obs[row, :3]
        return action, memory + np.array([0.0, 1.0])


def success_rate(policy: Any, scenarios: Scenarios, task: Task = KELLY1996) -> float:
    """The fraction of ``scenarios`` the policy solves, by nfarm's rollout (a learning-curve point)."""
    runs = rollout(policy, scenarios, task=task)
    return float(np.mean(runs.outcome == SUCCESS))


def cut_path(vertices: np.ndarray, max_step: float) -> np.ndarray:
    """A piecewise-linear joint-space path through ``vertices`` (m, 3), cut into straight steps of
    at most ``max_step`` rad per joint (a hair less, so that rounding never exceeds it)."""
    vertices = np.asarray(vertices, dtype=float)
    out = [vertices[:1]]
    bound = max_step * (1 - 1e-9)
    for a, b in zip(vertices[:-1], vertices[1:], strict=True):
        k = max(1, int(np.ceil(np.max(np.abs(b - a)) / bound)))
        out.append(a + (b - a) * (np.arange(1, k + 1)[:, None] / k))
    return np.concatenate(out)
