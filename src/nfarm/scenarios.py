"""Seeded scenario sampling (TASK.md) and the scenario file format.

Scenarios feed the planner, the demonstrations and every rollout.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.files import read_json, write_json
from nfarm.task import KELLY1996, Task

OBSTACLE_RADII = (1.25, 2.2)  # [m] polar radius range of the obstacle centre
GOAL_RADII = (0.4, 2.3)  # [m] polar radius range of the goal
ANGLES = (0.0, math.pi)  # [rad] polar angle range of both
GOAL_OBSTACLE_GAP = 0.15  # [m] |g - o| >= obstacle radius + this
START_GOAL_GAP = 0.3  # [m] |e(0) - g| >= this


@dataclass(frozen=True)
class Scenarios:
    """A batch of scenarios (theta(0), obstacle, goal); one scenario is a batch of one."""

    ids: np.ndarray
    """Scenario ids, of shape (n,), int."""
    theta0: np.ndarray
    """Start configurations, of shape (n, 3) [rad]."""
    obstacle: np.ndarray
    """Obstacle centres, of shape (n, 2) [m]."""
    goal: np.ndarray
    """Goal points, of shape (n, 2) [m]."""

    def __post_init__(self) -> None:
        n = len(self.ids)
        for name, width in (("theta0", 3), ("obstacle", 2), ("goal", 2)):
            value = getattr(self, name)
            if value.shape != (n, width):
                raise InputError(f"Scenarios.{name} must have shape ({n}, {width}), got {value.shape}")

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: Any) -> Scenarios:
        index = np.atleast_1d(np.arange(len(self))[index])
        return Scenarios(self.ids[index], self.theta0[index], self.obstacle[index], self.goal[index])

    def to_json(self, task: Task = KELLY1996) -> dict:
        """The scenario file's content (TASK.md)."""
        return {
            "task": task.name,
            "scenarios": [
                {
                    "id": int(i),
                    "theta0": [float(v) for v in t],
                    "obstacle": [float(v) for v in o],
                    "goal": [float(v) for v in g],
                }
                for i, t, o, g in zip(self.ids, self.theta0, self.obstacle, self.goal, strict=True)
            ],
        }


def uniform_by_area(rng: np.random.Generator, low: float, high: float, size: int) -> np.ndarray:
    """Polar radii whose points are uniform over the annulus [low, high]."""
    return np.sqrt(low**2 + rng.uniform(size=size) * (high**2 - low**2))


def _polar(rng: np.random.Generator, radii: tuple[float, float], size: int) -> np.ndarray:
    rho = uniform_by_area(rng, *radii, size)
    phi = rng.uniform(*ANGLES, size=size)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=-1)


def sample_scenarios(n: int, *, rng: np.random.Generator, task: Task = KELLY1996) -> Scenarios:
    """Draw ``n`` scenarios as TASK.md says, each one independently in turn.

    Each scenario draws o, then g (redrawn until clear of o), then theta(0)
    (redrawn until clear of the obstacle and away from the goal).
    """
    if n < 0:
        raise InputError(f"number of scenarios must be >= 0, got {n}")
    theta0 = np.empty((n, 3))
    obstacle = np.empty((n, 2))
    goal = np.empty((n, 2))
    for k in range(n):
        o = _polar(rng, OBSTACLE_RADII, 1)[0]
        while True:
            g = _polar(rng, GOAL_RADII, 1)[0]
            if np.linalg.norm(g - o) >= task.obstacle_radius + GOAL_OBSTACLE_GAP:
                break
        while True:
            t = rng.uniform(task.qlim[:, 0], task.qlim[:, 1])
            far = np.linalg.norm(task.fkine(t) - g) >= START_GOAL_GAP
            if far and not task.touches(t, o):
                break
        theta0[k], obstacle[k], goal[k] = t, o, g
    return Scenarios(np.arange(n), theta0, obstacle, goal)


def save_scenarios(path: str | os.PathLike, scenarios: Scenarios, task: Task = KELLY1996) -> None:
    """Write a scenario file (TASK.md format) atomically."""
    write_json(path, scenarios.to_json(task))


def parse_scenarios(data: Any, source: str = "scenarios", task: Task = KELLY1996) -> Scenarios:
    """Validate a parsed scenario file; every problem names the entry and field."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: top level must be a JSON object")
    extra = set(data) - {"task", "scenarios"}
    if extra:
        raise InputError(f"{source}: unknown key(s) {sorted(extra)}")
    if data.get("task") != task.name:
        raise InputError(f"{source}: 'task' must be {task.name!r}, got {data.get('task')!r}")
    entries = data.get("scenarios")
    if not isinstance(entries, list):
        raise InputError(f"{source}: 'scenarios' must be a list")
    ids, theta0, obstacle, goal = [], [], [], []
    seen: set[int] = set()
    for k, entry in enumerate(entries):
        where = f"{source}: scenario {k}"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: must be a JSON object")
        keys = set(entry)
        if keys != {"id", "theta0", "obstacle", "goal"}:
            missing = {"id", "theta0", "obstacle", "goal"} - keys
            detail = (
                f"missing {sorted(missing)}"
                if missing
                else f"unknown {sorted(keys - {'id', 'theta0', 'obstacle', 'goal'})}"
            )
            raise InputError(f"{where}: {detail} key(s)")
        sid = entry["id"]
        if not isinstance(sid, int) or isinstance(sid, bool):
            raise InputError(f"{where}: 'id' must be an integer")
        if sid in seen:
            raise InputError(f"{where}: duplicate id {sid}")
        seen.add(sid)
        t = _vector(entry["theta0"], 3, f"{where} (id {sid}): 'theta0'")
        if not task.within_limits(t):
            raise InputError(f"{where} (id {sid}): 'theta0' lies outside the joint limits")
        ids.append(sid)
        theta0.append(t)
        obstacle.append(_vector(entry["obstacle"], 2, f"{where} (id {sid}): 'obstacle'"))
        goal.append(_vector(entry["goal"], 2, f"{where} (id {sid}): 'goal'"))
    return Scenarios(
        np.array(ids, dtype=np.int64),
        np.array(theta0, dtype=float).reshape(-1, 3),
        np.array(obstacle, dtype=float).reshape(-1, 2),
        np.array(goal, dtype=float).reshape(-1, 2),
    )


def load_scenarios(path: str | os.PathLike, task: Task = KELLY1996) -> Scenarios:
    """Read and validate a scenario file."""
    return parse_scenarios(read_json(path), str(path), task)


def _vector(value: Any, length: int, where: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length:
        raise InputError(f"{where} must be a list of {length} numbers")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        raise InputError(f"{where} must hold numbers only")
    out = np.array(value, dtype=float)
    if not np.all(np.isfinite(out)):
        raise InputError(f"{where} must be finite (no NaN or infinity)")
    return out
