"""Demonstrations: the expert's runs turned into a training dataset, as in the paper.

The paper's protocol: cycle through goal and obstacle positions over the
reachable region, start the arm at the two extremes of its movement (stretched
out along the base's +x and -x axes), and record every movement as one sample:
the seven inputs before the move and the delta theta taken.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.expert.planner import Expert
from nfarm.running.rollout import Trajectories, rollout
from nfarm.world.files import read_npz, write_npz
from nfarm.world.scenarios import (
    ANGLES,
    GOAL_OBSTACLE_GAP,
    GOAL_RADII,
    OBSTACLE_RADII,
    START_GOAL_GAP,
    Scenarios,
    sample_scenarios,
)
from nfarm.world.task import KELLY1996, SUCCESS, Task

DEFAULT_SAMPLES = 2150  # as in the paper
OBSTACLE_STRATA = (3, 6)  # radius x angle cells the obstacle cycles through
GOAL_STRATA = (4, 8)  # radius x angle cells the goal cycles through
FORMAT = "nfarm-demos-1"
SAMPLES_PER_RUN_GUESS = 25  # sizes each batch of expert runs; fewer moves per run is common


@dataclass(frozen=True)
class Demonstrations:
    """Training samples: inputs and the expert's moves."""

    obs: np.ndarray
    """The seven inputs before each move, of shape (n, 7)."""
    actions: np.ndarray
    """The delta theta taken, of shape (n, 3) [rad]."""
    episode: np.ndarray
    """Which demonstration run each sample came from, of shape (n,)."""
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.obs)
        if self.obs.shape != (n, 7) or self.actions.shape != (n, 3) or self.episode.shape != (n,):
            raise InputError("demonstrations need obs (n, 7), actions (n, 3) and episode (n,)")

    def __len__(self) -> int:
        return len(self.obs)

    def save(self, path: str | os.PathLike) -> Path:
        arrays = {"obs": self.obs, "actions": self.actions, "episode": self.episode}
        return write_npz(path, arrays, {"format": FORMAT, "settings": self.settings})

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstrations:
        """Read a dataset file; never unpickles; every defect is an InputError."""
        arrays, meta = read_npz(path, "dataset", frozenset(("obs", "actions", "episode")))
        for key in ("obs", "actions", "episode"):
            if key not in arrays:
                raise InputError(f"{path}: dataset lacks {key!r}")
        if meta.get("format") != FORMAT:
            raise InputError(f"{path}: unknown dataset format")
        obs, actions = arrays["obs"], arrays["actions"]
        if obs.dtype.kind not in "fiu" or actions.dtype.kind not in "fiu" or arrays["episode"].dtype.kind not in "iu":
            raise InputError(f"{path}: dataset arrays must be numeric")
        obs, actions = obs.astype(float), actions.astype(float)
        if (
            obs.ndim != 2
            or obs.shape[1:] != (7,)
            or actions.shape != (len(obs), 3)
            or arrays["episode"].shape != (len(obs),)
        ):
            raise InputError(f"{path}: dataset needs obs (n, 7), actions (n, 3) and episode (n,)")
        if len(obs) == 0:
            raise InputError(f"{path}: dataset holds no samples")
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(actions))):
            raise InputError(f"{path}: dataset holds NaN or infinity")
        settings = meta.get("settings", {})
        if not isinstance(settings, dict):
            raise InputError(f"{path}: dataset 'settings' must be a JSON object")
        return cls(obs, actions, arrays["episode"].astype(np.int64), settings)


def samples_from_runs(
    runs: Trajectories,
    scenarios: Scenarios,
    task: Task = KELLY1996,
    successful_only: bool = True,
    horizon: int = 1,
) -> Demonstrations:
    """Every move of every run as one sample (inputs before the move, the move).

    ``horizon > 1`` labels each state with the mean of the next ``horizon`` moves
    (fewer near the end), which is what :meth:`Expert.smoothed_moves` gives along
    the expert's own path, read off the path instead of planning again.
    """
    obs, actions, episode = [], [], []
    for k, thetas in enumerate(runs.thetas):
        if successful_only and runs.outcome[k] != SUCCESS:
            continue
        before = thetas[:-1]
        steps = np.arange(len(before))
        ahead = np.minimum(steps + horizon, len(before))
        obs.append(scenarios.observe(task, before, steps, np.full(len(before), k)))
        actions.append((thetas[ahead] - before) / (ahead - steps)[:, None])
        episode.append(np.full(len(before), k))
    if not obs:
        return Demonstrations(np.zeros((0, 7)), np.zeros((0, 3)), np.zeros(0, np.int64))
    return Demonstrations(np.concatenate(obs), np.concatenate(actions), np.concatenate(episode))


def paper_scenarios(n_cycles: int, *, rng: np.random.Generator, task: Task = KELLY1996) -> Scenarios:
    """The paper's protocol as scenarios: obstacle x goal cells, both starting extremes.

    Each cycle visits every pair of an obstacle cell and a goal cell (stratified
    by area and angle, jittered within the cell, in a seeded order) from both
    extremes; pairs that break TASK.md's spacing rules are left out.
    """
    extremes = np.array([[task.qlim[0, 0], 0.0, 0.0], [task.qlim[0, 1], 0.0, 0.0]])
    theta0, obstacle, goal = [], [], []
    for _ in range(n_cycles):
        obstacles = _stratified(rng, OBSTACLE_RADII, OBSTACLE_STRATA)
        goals = _stratified(rng, GOAL_RADII, GOAL_STRATA)
        pairs = [(o, g) for o in obstacles for g in goals]
        for index in rng.permutation(len(pairs)):
            o, g = pairs[index]
            if np.linalg.norm(g - o) < task.obstacle_radius + GOAL_OBSTACLE_GAP:
                continue
            for start in extremes:
                if task.touches(start, o) or np.linalg.norm(task.fkine(start) - g) < START_GOAL_GAP:
                    continue
                theta0.append(start)
                obstacle.append(o)
                goal.append(g)
    n = len(theta0)
    return Scenarios(
        np.arange(n), np.array(theta0).reshape(n, 3), np.array(obstacle).reshape(n, 2), np.array(goal).reshape(n, 2)
    )


@dataclass(frozen=True)
class Recording:
    """Demonstrations with the runs they came from: ``demos.episode`` indexes ``scenarios`` and ``runs``."""

    demos: Demonstrations
    scenarios: Scenarios
    runs: Trajectories

    def used_runs(self) -> tuple[Scenarios, Trajectories]:
        """The scenarios and runs whose moves are samples (the successful ones the protocol reached)."""
        return used_runs(self.demos, self.scenarios, self.runs)


def used_runs(demos: Demonstrations, scenarios: Scenarios, runs: Trajectories) -> tuple[Scenarios, Trajectories]:
    """The scenarios and runs that samples came from, ``demos.episode`` indexing both."""
    used = np.unique(demos.episode)
    picked = Trajectories(runs.policy, runs.ids[used], runs.outcome[used], tuple(runs.thetas[k] for k in used))
    return scenarios[used], picked


def make_demos(
    n_samples: int = DEFAULT_SAMPLES,
    *,
    rng: np.random.Generator,
    expert: Expert | None = None,
    task: Task = KELLY1996,
    workers: int = 1,
    progress: bool = False,
) -> Demonstrations:
    """Record the expert under the paper's protocol until ``n_samples`` moves are collected."""
    return record_demos(n_samples, rng=rng, expert=expert, task=task, workers=workers, progress=progress).demos


def record_demos(
    n_samples: int = DEFAULT_SAMPLES,
    *,
    rng: np.random.Generator,
    expert: Expert | None = None,
    task: Task = KELLY1996,
    workers: int = 1,
    progress: bool = False,
) -> Recording:
    """:func:`make_demos`, keeping the expert's runs (for :mod:`nfarm.learning.minari_format`)."""
    if n_samples < 1:
        raise InputError(f"--samples must be at least 1, got {n_samples}")
    expert = expert or Expert(task)
    pairs_per_cycle = math.prod(OBSTACLE_STRATA) * math.prod(GOAL_STRATA)
    cycles = 1 + n_samples // (10 * pairs_per_cycle)
    paper = not task.variant  # the paper places one still obstacle; a variant draws its world
    if paper:
        scenarios = paper_scenarios(cycles, rng=rng, task=task)
    else:
        scenarios = sample_scenarios(2 * pairs_per_cycle * cycles, rng=rng, task=task)
    parts, runs, total, start = [], [], 0, 0
    while total < n_samples:
        batch = math.ceil((n_samples - total) / SAMPLES_PER_RUN_GUESS)
        if start >= len(scenarios):
            raise InputError("the protocol ran out of solvable runs before reaching --samples")
        chunk = scenarios[start : start + batch]
        runs.append(rollout(expert, chunk, task=task, workers=workers, progress=progress))
        demos = samples_from_runs(runs[-1], chunk, task)
        parts.append(Demonstrations(demos.obs, demos.actions, demos.episode + start))
        total += len(demos)
        start += batch
    obs = np.concatenate([p.obs for p in parts])[:n_samples]
    actions = np.concatenate([p.actions for p in parts])[:n_samples]
    episode = np.concatenate([p.episode for p in parts])[:n_samples]
    settings = {
        "samples": n_samples,
        "protocol": "paper" if paper else "random",
        "expert": expert.name,
        "runs": int(len(np.unique(episode))),
        "task": task.name,
    }
    demos = Demonstrations(obs, actions, episode, settings)
    return Recording(demos, scenarios[:start], Trajectories.concatenate(runs, expert.name))


def load_data(source: str | os.PathLike) -> Demonstrations:
    """A dataset file (``.npz``), or a Minari dataset (its folder, or its id under the datasets root)."""
    if Path(source).is_file() or str(source).endswith(".npz"):
        return Demonstrations.load(source)
    from nfarm.learning.minari_format import load_minari

    return load_minari(source)


def _stratified(rng: np.random.Generator, radii: tuple[float, float], strata: tuple[int, int]) -> list[np.ndarray]:
    """One point per (area, angle) cell of the annular sector, jittered inside its cell."""
    n_r, n_a = strata
    area = (np.arange(n_r)[:, None] + rng.uniform(size=(n_r, n_a))) / n_r
    angle = ANGLES[0] + (np.arange(n_a)[None, :] + rng.uniform(size=(n_r, n_a))) / n_a * (ANGLES[1] - ANGLES[0])
    rho = np.sqrt(radii[0] ** 2 + area * (radii[1] ** 2 - radii[0] ** 2))
    points = np.stack([rho * np.cos(angle), rho * np.sin(angle)], axis=-1).reshape(-1, 2)
    return list(points)
