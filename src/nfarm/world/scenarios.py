"""Seeded scenario sampling (TASK.md) and the scenario file format.

Scenarios feed the planner, the demonstrations and every rollout.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from itertools import combinations
from typing import Any, NamedTuple

import numpy as np

from nfarm.errors import InputError
from nfarm.world.files import read_json, short, write_json
from nfarm.world.task import KELLY1996, TASKS, Task

OBSTACLE_RADII = (1.25, 2.2)  # [m] polar radius range of the obstacle centre
GOAL_RADII = (0.4, 2.3)  # [m] polar radius range of the goal
ANGLES = (0.0, math.pi)  # [rad] polar angle range of both
GOAL_OBSTACLE_GAP = 0.15  # [m] |g - o| >= obstacle radius + this
START_GOAL_GAP = 0.3  # [m] |e(0) - g| >= this
MAX_SCENARIOS = 1_000_000  # a scenario file holds at most this many
MAX_COORDINATE = 1000.0  # [m] obstacle and goal coordinates (and velocities [m per step]) in a file lie within +-this
VELOCITY_KEYS = ("obstacle_velocity", "goal_velocity")  # a moving world's scenario fields
EVALUATION_SCENARIOS = 1000  # the README's results are measured on this many random scenarios ...
EVALUATION_SEED = 2026  # ... drawn with this seed (nfarm reproduce, study and peers; bench times runs on them)


@dataclass(frozen=True)
class Scenarios:
    """A batch of scenarios (theta(0), obstacle, goal); one scenario is a batch of one.

    In the variants of TASK.md a scenario also has several obstacles (``obstacles``) or
    velocities; :meth:`world` gives the obstacles and goals at a step in every task.
    """

    ids: np.ndarray
    """Scenario ids, of shape (n,), int."""
    theta0: np.ndarray
    """Start configurations, of shape (n, 3) [rad]."""
    obstacle: np.ndarray
    """Obstacle centres, of shape (n, 2) [m]; with several obstacles, the first of ``obstacles``."""
    goal: np.ndarray
    """Goal points, of shape (n, 2) [m]; in a moving world, at step 0."""
    obstacles: np.ndarray | None = None
    """Every obstacle centre, of shape (n, K, 2) [m], K the most of any scenario, a scenario with
    fewer repeating its last (which changes no clearance); None: ``obstacle`` alone."""
    obstacle_count: np.ndarray | None = None
    """Each scenario's number of obstacles, of shape (n,); None: K each."""
    obstacle_velocity: np.ndarray | None = None
    """Obstacle velocities, of shape (n, 2) [m per step]; None: a still world."""
    goal_velocity: np.ndarray | None = None
    """Goal velocities, of shape (n, 2) [m per step]; given with ``obstacle_velocity``."""

    def __post_init__(self) -> None:
        n = len(self.ids)
        if self.obstacles is None:
            object.__setattr__(self, "obstacles", np.asarray(self.obstacle)[:, None, :])
        if self.obstacle_count is None:
            object.__setattr__(self, "obstacle_count", np.full(n, self.obstacles.shape[1], dtype=np.int64))
        if (self.obstacle_velocity is None) != (self.goal_velocity is None):
            raise InputError("Scenarios needs both obstacle_velocity and goal_velocity, or neither")
        shapes = {"theta0": (n, 3), "obstacle": (n, 2), "goal": (n, 2), "obstacle_count": (n,)}
        shapes["obstacles"] = (n, self.obstacles.shape[1] if self.obstacles.ndim == 3 else -1, 2)
        if self.obstacle_velocity is not None:
            shapes.update(obstacle_velocity=(n, 2), goal_velocity=(n, 2))
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value.shape != shape:
                raise InputError(f"Scenarios.{name} must have shape {shape}, got {value.shape}")

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: Any) -> Scenarios:
        index = np.atleast_1d(np.arange(len(self))[index])
        moving = self.obstacle_velocity is not None
        return Scenarios(
            self.ids[index],
            self.theta0[index],
            self.obstacle[index],
            self.goal[index],
            self.obstacles[index],
            self.obstacle_count[index],
            self.obstacle_velocity[index] if moving else None,
            self.goal_velocity[index] if moving else None,
        )

    def world(self, t: int | np.ndarray, rows: Any = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle centres (..., K, 2) and goals (..., 2) at step ``t`` (TASK.md: o + t v_o, g + t v_g):
        of the scenarios ``rows`` at one step or each at its own (``t`` of their shape), or of one
        scenario (an int ``rows``) at the steps ``t`` (T,)."""
        obstacles, goal = self.obstacles[rows], self.goal[rows]
        if self.obstacle_velocity is None:
            return obstacles, goal
        t = np.asarray(t, dtype=float)[..., None]
        return obstacles + (t * self.obstacle_velocity[rows])[..., None, :], goal + t * self.goal_velocity[rows]

    def world_of(self, k: int, t: int | np.ndarray = 0) -> tuple[np.ndarray, np.ndarray]:
        """Scenario ``k``'s own obstacles (its count of them, without the batch's padding) and goal at
        step ``t`` (an int: (K_k, 2) and (2,); in a moving world, steps (T,): (T, K_k, 2) and (T, 2))."""
        obstacles, goal = self.world(t, k)
        return obstacles[..., : self.obstacle_count[k], :], goal

    def observe(self, task: Task, theta: np.ndarray, t: int | np.ndarray, rows: Any = slice(None)) -> np.ndarray:
        """The controller's inputs (Table 1) at step ``t`` (as :meth:`world`): the obstacle nearest
        to the arm stands for all, and the goal is where it is at ``t``."""
        return self.observe_among(task, theta, t, rows)[0]

    def observe_among(
        self, task: Task, theta: np.ndarray, t: int | np.ndarray, rows: Any = slice(None)
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`observe`'s inputs, with every obstacle (..., K, 2) at step ``t`` and the one shown (..., 2)."""
        obstacles, goal = self.world(t, rows)
        shown = task.nearest_obstacle(theta, obstacles)
        return task.observe(theta, shown, goal), obstacles, shown

    @staticmethod
    def concatenate(parts: list[Scenarios]) -> Scenarios:
        """One batch of the scenarios of ``parts``, in order (of one task: the same K)."""
        moving = parts[0].obstacle_velocity is not None
        names = ["ids", "theta0", "obstacle", "goal", "obstacles", "obstacle_count"]
        names += ["obstacle_velocity", "goal_velocity"] if moving else []
        return Scenarios(**{name: np.concatenate([getattr(s, name) for s in parts]) for name in names})

    def to_json(self, task: Task = KELLY1996) -> dict:
        """The scenario file's content (TASK.md)."""
        return {"task": task.name, "scenarios": [self._entry(k, task) for k in range(len(self))]}

    def _entry(self, k: int, task: Task) -> dict:
        """Scenario ``k`` as its file entry, with the fields of ``task``'s world."""
        entry: dict[str, Any] = {"id": int(self.ids[k]), "theta0": _floats(self.theta0[k])}
        if task.several:
            entry["obstacles"] = [_floats(o) for o in self.obstacles[k, : self.obstacle_count[k]]]
        else:
            entry["obstacle"] = _floats(self.obstacle[k])
        entry["goal"] = _floats(self.goal[k])
        if task.moving:
            entry["obstacle_velocity"] = _floats(self.obstacle_velocity[k])
            entry["goal_velocity"] = _floats(self.goal_velocity[k])
        return entry


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in values]


def entry_keys(task: Task) -> tuple[str, ...]:
    """The keys of a scenario entry of ``task`` (TASK.md), in their order."""
    keys = ("id", "theta0", "obstacles" if task.several else "obstacle", "goal")
    return keys + (VELOCITY_KEYS if task.moving else ())


def uniform_by_area(rng: np.random.Generator, low: float, high: float, size: int) -> np.ndarray:
    """Polar radii whose points are uniform over the annulus [low, high]."""
    return np.sqrt(low**2 + rng.uniform(size=size) * (high**2 - low**2))


def _polar(rng: np.random.Generator, radii: tuple[float, float], size: int) -> np.ndarray:
    rho = uniform_by_area(rng, *radii, size)
    phi = rng.uniform(*ANGLES, size=size)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=-1)


class Drawn(NamedTuple):
    """One scenario on its way into :class:`Scenarios`, drawn or read."""

    theta0: np.ndarray  # (3,) [rad]
    obstacles: np.ndarray  # (k, 2) [m]
    goal: np.ndarray  # (2,) [m]
    velocities: tuple[np.ndarray, np.ndarray] | None  # obstacle's and goal's, (2,) each [m per step]


def sample_scenarios(n: int, *, rng: np.random.Generator, task: Task = KELLY1996) -> Scenarios:
    """Draw ``n`` scenarios as TASK.md says for ``task``, each one independently in turn.

    Each scenario draws its obstacle(s), then g (redrawn until clear of them), then theta(0)
    (redrawn until clear of them and away from the goal), then, in a moving world, the velocities.
    """
    if n < 0:
        raise InputError(f"number of scenarios must be >= 0, got {n}")
    return _assemble(np.arange(n), [_draw(rng, task) for _ in range(n)], task)


def _draw(rng: np.random.Generator, task: Task) -> Drawn:
    obstacles = _draw_obstacles(rng, task)
    while True:
        g = _polar(rng, GOAL_RADII, 1)[0]
        if min(np.linalg.norm(g - o) for o in obstacles) >= task.obstacle_radius + GOAL_OBSTACLE_GAP:
            break
    while True:
        t = rng.uniform(task.qlim[:, 0], task.qlim[:, 1])
        far = np.linalg.norm(task.fkine(t) - g) >= START_GOAL_GAP
        if far and not any(task.touches(t, o) for o in obstacles):
            break
    return Drawn(t, obstacles, g, _draw_velocities(rng, g, task) if task.moving else None)


def _draw_obstacles(rng: np.random.Generator, task: Task) -> np.ndarray:
    """K obstacle centres (K, 2), redrawn together until every two are ``task.obstacle_spacing`` apart."""
    counts = task.obstacle_counts
    k = counts[0] if len(counts) == 1 else counts[int(rng.integers(len(counts)))]
    while True:
        obstacles = _polar(rng, OBSTACLE_RADII, k)
        if _closest_pair(obstacles)[2] >= task.obstacle_spacing:
            return obstacles


def _closest_pair(obstacles: np.ndarray) -> tuple[int, int, float]:
    """The two closest of the centres (k, 2) and their distance [m] (infinite for one centre)."""
    return min(
        ((i, j, float(np.linalg.norm(obstacles[i] - obstacles[j]))) for i, j in combinations(range(len(obstacles)), 2)),
        key=lambda pair: pair[2],
        default=(0, 0, math.inf),
    )


def _draw_velocities(rng: np.random.Generator, g: np.ndarray, task: Task) -> tuple[np.ndarray, np.ndarray]:
    """The obstacle's velocity, then the goal's, redrawn until the goal ends its 400 steps within its radii."""
    obstacle_velocity = _velocity(rng, task.max_speed)
    while True:
        goal_velocity = _velocity(rng, task.max_speed)
        if GOAL_RADII[0] <= np.linalg.norm(g + task.max_steps * goal_velocity) <= GOAL_RADII[1]:
            return obstacle_velocity, goal_velocity


def _velocity(rng: np.random.Generator, max_speed: float) -> np.ndarray:
    """Speed uniform in [0, max_speed], direction uniform in [0, 2 pi); (2,) [m per step]."""
    speed = rng.uniform(0.0, max_speed)
    direction = rng.uniform(0.0, 2 * math.pi)
    return speed * np.array([math.cos(direction), math.sin(direction)])


def _assemble(ids: np.ndarray, drawn: list[Drawn], task: Task) -> Scenarios:
    """Scenarios from their draws; a scenario with fewer obstacles than the most repeats its last."""
    n, k = len(drawn), max(task.obstacle_counts)
    padded = [np.concatenate([d.obstacles, np.repeat(d.obstacles[-1:], k - len(d.obstacles), 0)]) for d in drawn]
    obstacles = np.array(padded, dtype=float).reshape(n, k, 2)
    velocities = [np.array([d.velocities[i] for d in drawn]).reshape(n, 2) for i in (0, 1)] if task.moving else None
    return Scenarios(
        np.asarray(ids, dtype=np.int64),
        np.array([d.theta0 for d in drawn], dtype=float).reshape(n, 3),
        obstacles[:, 0].copy(),
        np.array([d.goal for d in drawn], dtype=float).reshape(n, 2),
        obstacles,
        np.array([len(d.obstacles) for d in drawn], dtype=np.int64),
        *(velocities or (None, None)),
    )


def save_scenarios(path: str | os.PathLike, scenarios: Scenarios, task: Task = KELLY1996) -> None:
    """Write a scenario file (TASK.md format) atomically."""
    write_json(path, scenarios.to_json(task))


def parse_scenarios(data: Any, source: str = "scenarios", task: Task = KELLY1996) -> Scenarios:
    """Validate a parsed scenario file; every problem names the file, the entry and the field."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: top level must be a JSON object")
    check_keys(data, ("task", "scenarios"), source)
    if data["task"] != task.name:
        known = f" (a {data['task']} file: read it as that task)" if str(data["task"]) in TASKS else ""
        raise InputError(f"{source}: 'task' must be {task.name!r}, got {short(data['task'])}{known}")
    entries = data["scenarios"]
    if not isinstance(entries, list):
        raise InputError(f"{source}: 'scenarios' must be a list")
    if not entries:
        raise InputError(f"{source}: 'scenarios' holds no scenario")
    if len(entries) > MAX_SCENARIOS:
        raise InputError(f"{source}: {len(entries)} scenarios, at most {MAX_SCENARIOS}")
    ids, drawn = [], []
    seen: set[int] = set()
    for k, entry in enumerate(entries):
        where = f"{source}: scenario {k}"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: must be a JSON object")
        _check_entry_keys(entry, task, where)
        sid = entry["id"]
        if not isinstance(sid, int) or isinstance(sid, bool) or not -(2**63) <= sid < 2**63:
            raise InputError(f"{where}: 'id' must be a 64-bit integer, got {short(sid)}")
        if sid in seen:
            raise InputError(f"{where}: duplicate id {sid}")
        seen.add(sid)
        ids.append(sid)
        drawn.append(_parse_entry(entry, f"{where} (id {sid})", task))
    return _assemble(np.array(ids, dtype=np.int64), drawn, task)


def _check_entry_keys(entry: dict, task: Task, where: str) -> None:
    """check_keys, naming the variant a field belongs to when it is another task's."""
    keys = entry_keys(task)
    for other in TASKS.values():
        foreign = [k for k in entry if k in entry_keys(other) and k not in keys]
        if foreign:
            raise InputError(f"{where}: {short(foreign[0])} is a field of task {other.name!r}, not of {task.name!r}")
    check_keys(entry, keys, where)


def _parse_entry(entry: dict, where: str, task: Task) -> Drawn:
    t = number_list(entry["theta0"], 3, f"{where}: 'theta0'")
    outside = np.flatnonzero((t < task.qlim[:, 0]) | (t > task.qlim[:, 1]))
    if len(outside):
        j = int(outside[0])
        low, high = task.qlim[j]
        raise InputError(f"{where}: 'theta0'[{j}] = {t[j]:.6g} lies outside the joint limits [{low:.6g}, {high:.6g}]")
    obstacles = _parse_obstacles(entry, where, task)
    g = number_list(entry["goal"], 2, f"{where}: 'goal'", MAX_COORDINATE)
    velocities = None
    if task.moving:
        velocities = tuple(number_list(entry[k], 2, f"{where}: {k!r}", MAX_COORDINATE) for k in VELOCITY_KEYS)
    return Drawn(t, obstacles, g, velocities)


def _parse_obstacles(entry: dict, where: str, task: Task) -> np.ndarray:
    """The entry's obstacle centres (k, 2): one ``"obstacle"``, or ``"obstacles"`` apart by the task's spacing."""
    if not task.several:
        return number_list(entry["obstacle"], 2, f"{where}: 'obstacle'", MAX_COORDINATE)[None]
    value = entry["obstacles"]
    counts = " or ".join(str(c) for c in task.obstacle_counts)
    if not isinstance(value, list) or len(value) not in task.obstacle_counts:
        raise InputError(f"{where}: 'obstacles' must be a list of {counts} [x, y] centres")
    obstacles = np.stack([number_list(o, 2, f"{where}: 'obstacles'[{i}]", MAX_COORDINATE) for i, o in enumerate(value)])
    i, j, distance = _closest_pair(obstacles)
    if distance < task.obstacle_spacing:
        raise InputError(
            f"{where}: 'obstacles'[{i}] and [{j}] are {distance:.6g} m apart, closer than {task.obstacle_spacing:g}"
        )
    return obstacles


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
