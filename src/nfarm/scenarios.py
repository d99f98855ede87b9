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
from nfarm.files import read_json, short, write_json
from nfarm.task import KELLY1996, Task

OBSTACLE_RADII = (1.25, 2.2)  # [m] polar radius range of the obstacle centre
GOAL_RADII = (0.4, 2.3)  # [m] polar radius range of the goal
ANGLES = (0.0, math.pi)  # [rad] polar angle range of both
GOAL_OBSTACLE_GAP = 0.15  # [m] |g - o| >= obstacle radius + this
START_GOAL_GAP = 0.3  # [m] |e(0) - g| >= this
MAX_SCENARIOS = 1_000_000  # a scenario file holds at most this many
MAX_COORDINATE = 1000.0  # [m] obstacle and goal coordinates in a file lie within +-this
ENTRY_KEYS = ("id", "theta0", "obstacle", "goal")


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
    """Validate a parsed scenario file; every problem names the file, the entry and the field."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: top level must be a JSON object")
    check_keys(data, ("task", "scenarios"), source)
    if data["task"] != task.name:
        raise InputError(f"{source}: 'task' must be {task.name!r}, got {short(data['task'])}")
    entries = data["scenarios"]
    if not isinstance(entries, list):
        raise InputError(f"{source}: 'scenarios' must be a list")
    if not entries:
        raise InputError(f"{source}: 'scenarios' holds no scenario")
    if len(entries) > MAX_SCENARIOS:
        raise InputError(f"{source}: {len(entries)} scenarios, at most {MAX_SCENARIOS}")
    ids, theta0, obstacle, goal = [], [], [], []
    seen: set[int] = set()
    for k, entry in enumerate(entries):
        where = f"{source}: scenario {k}"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: must be a JSON object")
        check_keys(entry, ENTRY_KEYS, where)
        sid = entry["id"]
        if not isinstance(sid, int) or isinstance(sid, bool) or not -(2**63) <= sid < 2**63:
            raise InputError(f"{where}: 'id' must be a 64-bit integer, got {short(sid)}")
        if sid in seen:
            raise InputError(f"{where}: duplicate id {sid}")
        seen.add(sid)
        where = f"{where} (id {sid})"
        t = number_list(entry["theta0"], 3, f"{where}: 'theta0'")
        outside = np.flatnonzero((t < task.qlim[:, 0]) | (t > task.qlim[:, 1]))
        if len(outside):
            j = int(outside[0])
            low, high = task.qlim[j]
            raise InputError(
                f"{where}: 'theta0'[{j}] = {t[j]:.6g} lies outside the joint limits [{low:.6g}, {high:.6g}]"
            )
        o = number_list(entry["obstacle"], 2, f"{where}: 'obstacle'", MAX_COORDINATE)
        g = number_list(entry["goal"], 2, f"{where}: 'goal'", MAX_COORDINATE)
        ids.append(sid)
        theta0.append(t)
        obstacle.append(o)
        goal.append(g)
    return Scenarios(
        np.array(ids, dtype=np.int64),
        np.array(theta0, dtype=float).reshape(-1, 3),
        np.array(obstacle, dtype=float).reshape(-1, 2),
        np.array(goal, dtype=float).reshape(-1, 2),
    )


def check_keys(entry: dict, keys: tuple[str, ...], where: str) -> None:
    """Refuse a JSON object whose keys are not exactly ``keys``, naming the missing or unknown ones."""
    missing = [k for k in keys if k not in entry]
    if missing:
        raise InputError(f"{where}: missing key(s) {missing}")
    unknown = sorted(set(entry) - set(keys))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {short(unknown)}")


def load_scenarios(path: str | os.PathLike, task: Task = KELLY1996) -> Scenarios:
    """Read and validate a scenario file."""
    return parse_scenarios(read_json(path), str(path), task)


def number_list(value: Any, length: int, where: str, bound: float | None = None) -> np.ndarray:
    """A JSON list of ``length`` finite numbers (within +-``bound``) as a float array."""
    if not isinstance(value, list) or len(value) != length:
        raise InputError(f"{where} must be a list of {length} numbers")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        raise InputError(f"{where} must hold numbers only")
    try:
        out = np.array(value, dtype=float)
    except OverflowError:
        raise InputError(f"{where} holds a number too large for a float") from None
    if not np.all(np.isfinite(out)):
        raise InputError(f"{where} must be finite (no NaN or infinity)")
    if bound is not None and np.any(np.abs(out) > bound):
        raise InputError(f"{where} must lie within +-{bound:g}")
    return out
