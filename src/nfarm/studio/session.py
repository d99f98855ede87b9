"""One person's teleoperation session: a scenario, the run in progress, the runs recorded.

Every move is judged by the task's own rules (``nfarm.world.task``) with the rollout's
step rule, and the recorded runs become a dataset through the same
``samples_from_runs`` that turns the expert's runs into demonstrations. In a variant
of the task (TASK.md, "Worlds beyond the paper") a move is judged among every obstacle
of the world as it stands after the move (``Scenarios.world``), and the samples hold
what a controller sees there (``Scenarios.observe``); the dataset names its task.
"""

from __future__ import annotations

import dataclasses
import json
import re
import secrets
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.errors import InputError, NfarmError
from nfarm.learning.demos import Demonstrations, samples_from_runs
from nfarm.running.rollout import Trajectories, legal_step
from nfarm.world.scenarios import Scenarios, parse_scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, RUNNING, TIMEOUT, Task

MAX_RUNS = 1000  # recorded runs kept per session
MAX_SESSIONS = 64  # live sessions; the least recently used one is dropped first
NAME_LENGTH = 64  # characters of a file name from the page


class RunEnded(NfarmError):
    """A move was sent after the run had ended."""


class NotFound(NfarmError):
    """A request named something (a session, a file, a job) the server does not hold."""


class UnknownSession(NotFound):
    """A request named a session the server does not hold."""


@dataclass(frozen=True)
class Run:
    """A finished run of the person's, as the rollout would record it."""

    scenario: Scenarios
    """The scenario, a batch of one."""
    thetas: np.ndarray
    """Every configuration visited, of shape (steps + 1, 3), theta(0) first."""
    outcome: int


class TeleopSession:
    """The state behind one browser tab."""

    def __init__(self, session_id: str, scenario: Scenarios, source: str, task: Task = KELLY1996):
        self.id = session_id
        self.task = task
        self.runs: list[Run] = []
        self.set_scenario(scenario, source)

    def set_scenario(self, scenario: Scenarios, source: str) -> None:
        """Start a fresh run on ``scenario`` (a batch of one); a run in progress is kept as a timeout."""
        self._archive_unfinished()
        self.scenario = scenario
        self.source = source
        self.thetas = [scenario.theta0[0].copy()]
        self.outcome = RUNNING

    def reset(self) -> None:
        """Start the current scenario again."""
        self.set_scenario(self.scenario, self.source)

    def step(self, dtheta: np.ndarray) -> None:
        """Apply one move, judge the new configuration (TASK.md's order), end the run if it ends."""
        if self.outcome != RUNNING:
            raise RunEnded(f"the run has ended ({OUTCOMES[self.outcome]}); reset or pick a scenario")
        task = self.task
        theta = self.thetas[-1]
        new = legal_step(theta, np.clip(np.asarray(dtheta, dtype=float), -task.max_step, task.max_step), task.max_step)
        self.thetas.append(new)
        code = int(task.judge_among(new, *self.world()))
        if code == RUNNING and len(self.thetas) - 1 >= task.max_steps:
            code = TIMEOUT
        if code != RUNNING:
            self.outcome = code
            self._archive(code)

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """Every obstacle centre (K, 2) and the goal (2,) at the current step (TASK.md: a moving
        world's obstacle at o + t v_o, its goal at g + t v_g; theta(t) is judged against them)."""
        return self.scenario.world_of(0, len(self.thetas) - 1)

    def _archive_unfinished(self) -> None:
        # TASK.md: a run the controller stops early is a timeout.
        if getattr(self, "outcome", None) == RUNNING and len(self.thetas) > 1:
            self._archive(TIMEOUT)

    def _archive(self, code: int) -> None:
        self.runs.append(Run(self.scenario, np.array(self.thetas), code))
        del self.runs[:-MAX_RUNS]

    def demonstrations(self, successful_only: bool = True) -> Demonstrations:
        """Every move of the recorded runs as a sample (the seven inputs, the delta theta)."""
        scenarios, runs = self.recorded()
        demos = samples_from_runs(runs, scenarios, self.task, successful_only=successful_only)
        settings = {
            "protocol": "human",
            "source": "nfarm studio",
            "runs": len(self.runs),
            "outcomes": runs.counts(),
            "successful_only": successful_only,
            "task": self.task.name,
        }
        return Demonstrations(demos.obs, demos.actions, demos.episode, settings)

    def recorded(self) -> tuple[Scenarios, Trajectories]:
        """The finished runs and their scenarios (ids 0, 1, ...), as a rollout gives them."""
        runs = Trajectories(
            "human",
            np.arange(len(self.runs)),
            np.array([r.outcome for r in self.runs], dtype=np.int8),
            tuple(r.thetas for r in self.runs),
        )
        if not self.runs:
            return Scenarios(np.arange(0), np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2))), runs
        scenarios = Scenarios.concatenate([r.scenario for r in self.runs])  # every obstacle, any velocities
        return dataclasses.replace(scenarios, ids=np.arange(len(self.runs))), runs

    def state(self) -> dict[str, Any]:
        """What the page draws: the world, the arm's joints, the trail, distances, the outcome.

        In a variant, ``world`` adds every obstacle and the goal where they stand at this step."""
        task, scenario = self.task, self.scenario
        theta = self.thetas[-1]
        path = np.array(self.thetas)
        outcomes = [r.outcome for r in self.runs]
        obstacles, goal = self.world()
        state = {
            "session": self.id,
            "scenario": scenario_json(scenario, self.source, task),
            "theta": theta.tolist(),
            "steps": len(self.thetas) - 1,
            "outcome": None if self.outcome == RUNNING else OUTCOMES[self.outcome],
            "arm": task.fkine_all(theta).tolist(),
            "trail": task.fkine(path).tolist(),
            "goal_distance": float(np.linalg.norm(task.fkine(theta) - goal)),
            "obstacle_gap": float(task.clearance_among(theta, obstacles) - task.obstacle_radius),
            "recorded": {
                "runs": len(self.runs),
                "outcomes": {name: outcomes.count(code) for code, name in enumerate(OUTCOMES)},
                "samples": int(sum(len(r.thetas) - 1 for r in self.runs if r.outcome == 0)),
            },
        }
        if task.variant:
            state["world"] = {"obstacles": obstacles.tolist(), "goal": goal.tolist()}
        return state


def scenario_json(scenario: Scenarios, source: str, task: Task = KELLY1996) -> dict[str, Any]:
    """The scenario as the page shows it; in a variant, its file entry (TASK.md) without the id."""
    if task.variant:
        entry = scenario.to_json(task)["scenarios"][0]
        del entry["id"]
        return {**entry, "source": source}
    return {
        "theta0": scenario.theta0[0].tolist(),
        "obstacle": scenario.obstacle[0].tolist(),
        "goal": scenario.goal[0].tolist(),
        "source": source,
    }


def task_json(task: Task = KELLY1996) -> dict[str, Any]:
    """The task's constants, so the page can draw to scale and label the limits; in a variant, its world."""
    constants = {
        "name": task.name,
        "link_lengths": list(task.link_lengths),
        "qlim": task.qlim.tolist(),
        "obstacle_radius": task.obstacle_radius,
        "goal_tolerance": task.goal_tolerance,
        "max_step": task.max_step,
        "max_steps": task.max_steps,
        "reach": task.reach,
    }
    if task.variant:  # the page draws every obstacle, and offers no paper protocol (one still obstacle)
        constants["variant"] = {"obstacle_counts": list(task.obstacle_counts), "max_speed": task.max_speed}
    return constants


class SessionStore:
    """Live sessions by id, each issued by the server on a page load; thread-safe."""

    def __init__(self, max_sessions: int = MAX_SESSIONS):
        self.max_sessions = max_sessions
        self._sessions: OrderedDict[str, TeleopSession] = OrderedDict()
        self.lock = threading.RLock()

    def create(self, scenario: Scenarios, source: str, task: Task = KELLY1996) -> TeleopSession:
        with self.lock:
            session = TeleopSession(secrets.token_urlsafe(16), scenario, source, task)
            self._sessions[session.id] = session
            while len(self._sessions) > self.max_sessions:
                self._sessions.popitem(last=False)
            return session

    def get(self, session_id: str | None) -> TeleopSession:
        with self.lock:
            if not session_id or session_id not in self._sessions:
                raise UnknownSession("unknown or expired session; reload the page")
            self._sessions.move_to_end(session_id)
            return self._sessions[session_id]


def parse_scenario_text(text: str, index: int = 0, task: Task = KELLY1996) -> Scenarios:
    """One scenario from typed or uploaded JSON: a scenario file (TASK.md), or one entry without its id.

    The start must be a legal one: clear of every obstacle and not already at the goal.
    """
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"scenario: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise InputError("scenario: JSON nested too deeply") from None
    if isinstance(data, dict) and "scenarios" not in data and "task" not in data:
        data = {"task": task.name, "scenarios": [{"id": 0, **data} if "id" not in data else data]}
    scenarios = parse_scenarios(data, "scenario", task)
    if not scenarios:
        raise InputError("scenario: the file holds no scenarios")
    if index >= len(scenarios):
        raise InputError(f"scenario: index {index} is past the last of {len(scenarios)} scenarios")
    scenario = scenarios[index]
    obstacles, goal = scenario.world(0, 0)
    if task.clearance_among(scenario.theta0[0], obstacles) < task.obstacle_radius:
        which = "an obstacle" if task.several else "the obstacle"
        raise InputError(f"scenario {index}: the arm touches {which} at theta0")
    if task.at_goal(scenario.theta0[0], goal):
        raise InputError(f"scenario {index}: the arm starts at the goal")
    return scenario


def _reject_constant(name: str) -> None:
    raise InputError(f"scenario: non-standard JSON constant {name}")


def safe_name(text: str) -> str:
    """A file stem from the page, reduced to letters, digits, '.', '_' and '-': it cannot leave its folder."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "-", text.strip())
    stem = re.sub(r"\.{2,}", ".", stem).strip(".-")[:NAME_LENGTH].strip(".-")
    if stem.lower().endswith(".npz"):
        stem = stem[:-4]
    if not stem:
        raise InputError(f"name {text[:NAME_LENGTH]!r} holds no usable characters (letters, digits, . _ -)")
    return stem


def file_in(folder: Path, name: str, suffix: str = ".npz") -> Path:
    """``folder / (safe_name(name) + suffix)``, checked to lie inside ``folder``."""
    path = (folder / f"{safe_name(name)}{suffix}").resolve()
    if path.parent != folder.resolve():
        raise InputError(f"name {name!r} would leave the data folder")
    return path
