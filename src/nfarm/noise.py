"""Sensor noise as a condition of a run (TASK.md, "Sensor noise").

The controller sees theta + n_theta (n_theta ~ N(0, sigma_theta^2) per joint) and the
relative positions + n_p (n_p ~ N(0, sigma_p^2) per coordinate), drawn afresh at every
step; outcomes are judged on the true state. Each scenario has its own stream, made from
the noise seed and the scenario's position in the batch, so the numbers do not depend on
how the runs are cut into chunks or spread over workers: the noise of the run at position
``k`` at step ``t`` is row ``t`` of ``noise_stream(seed, k).standard_normal((T, 7))``, scaled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.files import short
from nfarm.heuristics import MARGIN, SHORTER, within_limits
from nfarm.task import KELLY1996, Task, check_obs

MAX_SIGMA_THETA = 1.0  # [rad] a larger sigma is not a sensor, it is a mistake
MAX_SIGMA_P = 1.0  # [m]
BLOCK = 32  # steps of noise drawn at once per run (the numbers do not depend on it)


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the sensor noise: of each joint angle [rad] and of each relative coordinate [m]."""

    sigma_theta: float
    sigma_p: float

    def __post_init__(self) -> None:
        for name, value, bound, unit in (
            ("sigma_theta", self.sigma_theta, MAX_SIGMA_THETA, "rad"),
            ("sigma_p", self.sigma_p, MAX_SIGMA_P, "m"),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise InputError(f"noise {name} must be a number, got {short(value)}")
            if not math.isfinite(value) or not 0 <= value <= bound:
                raise InputError(f"noise {name} must be in [0, {bound:g}] {unit}, got {short(float(value))}")
            object.__setattr__(self, name, float(value))

    @property
    def scale(self) -> np.ndarray:
        """The standard deviation of each of the seven inputs, of shape (7,)."""
        return np.array([self.sigma_theta] * 3 + [self.sigma_p] * 4)

    def to_json(self) -> list[float]:
        """The trajectory file's ``"noise": [sigma_theta, sigma_p]``."""
        return [self.sigma_theta, self.sigma_p]

    @staticmethod
    def from_json(value: Any, where: str) -> Noise:
        if not isinstance(value, list) or len(value) != 2:
            raise InputError(f"{where}: 'noise' must be [sigma_theta, sigma_p], got {short(value)}")
        try:
            return Noise(*value)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None


REFERENCE = Noise(0.01, 0.02)
"""TASK.md's reference level: 0.01 rad per joint, 0.02 m per coordinate."""


def parse_noise(text: str) -> Noise:
    """``"reference"`` or ``"SIGMA_THETA,SIGMA_P"`` (the CLI's ``--noise``); anything else is an InputError."""
    if text.strip().lower() == "reference":
        return REFERENCE
    parts = text.split(",")
    if len(parts) != 2:
        raise InputError(f"noise must be 'reference' or SIGMA_THETA,SIGMA_P, got {short(text)}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"noise must be 'reference' or two numbers SIGMA_THETA,SIGMA_P, got {short(text)}") from None
    return Noise(*values)


def noise_stream(seed: int, position: int) -> np.random.Generator:
    """The generator of the noise of the scenario at ``position`` (from 0) of a batch."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(position),)))


class NoisySensor:
    """The noise of a chunk of runs, step after step; ``positions`` are the runs' places in the batch."""

    def __init__(self, noise: Noise, seed: int, positions: np.ndarray) -> None:
        self.scale = noise.scale
        self.streams = [noise_stream(seed, k) for k in positions]
        self.block = np.zeros((len(self.streams), BLOCK, 7))
        self.blocks = 0  # blocks drawn so far, for every run still going

    def read(self, obs: np.ndarray, active: np.ndarray, t: int) -> np.ndarray:
        """``obs`` (rows of the runs ``active``, indices into the chunk) as seen at step ``t``.

        Steps come in order, and a run once left out of ``active`` never comes back."""
        if t // BLOCK >= self.blocks:
            for i in active:
                self.block[i] = self.streams[i].standard_normal((BLOCK, 7))
            self.blocks += 1
        return obs + self.block[active, t % BLOCK] * self.scale


FILTER_COLUMNS = 13
"""The filter's memory per run: its estimate of theta (3), the last command (3), the sums of the
obstacle's and the goal's estimated positions (2 + 2), how many observations it has seen, and the
sum of the squared differences between the angles read and the angles predicted, and the sum of
the obstacle's squared position readings."""
LIMIT_SIGMAS = 4.0  # the commands keep this many standard errors of the estimate from the limits, the obstacle
PRIOR = REFERENCE  # the noise the filter assumes at its first reading, which tells nothing of it
SETTLE_READINGS = 8  # before this many readings, a command inside the obstacle's margin waits


class SensorFilter:
    """A policy that filters its sensors over the run before it decides (``--filter``).

    The arm moves exactly as commanded, and in this task the obstacle and the goal stand still, so
    the filter keeps the running mean of every observation so far brought forward to now: theta is
    the last estimate plus the last command, corrected by 1 / (t + 1) of what the new reading says
    (clipped to the joint limits); the obstacle's and the goal's positions are the mean of their
    readings placed at the estimated end-effector. The policy sees the observation of that state,
    so its error shrinks as 1 / sqrt(t + 1) and its safety layers work from it. The filter also
    estimates the noise from the readings and keeps the commands ``LIMIT_SIGMAS`` standard errors of
    its estimate from the joint limits (without noise: stopped at them) and from the obstacle's
    surface (:meth:`keep_clear`; without noise: not at all). A single decision (``act``) has seen
    one reading and passes it on unchanged."""

    def __init__(self, policy, task: Task = KELLY1996) -> None:
        self.policy, self.task = policy, task
        self.margin = getattr(policy, "margin", MARGIN)  # the policy's own safety margin [m]
        if hasattr(policy, "chunk_size"):  # the expert: as many runs at once as it caches worlds for
            self.chunk_size = policy.chunk_size
        self.name = f"{policy.name}_filtered"

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.act(obs)

    def start_runs(self, n: int) -> np.ndarray:
        inner = self.policy.start_runs(n) if hasattr(self.policy, "start_runs") else np.zeros((n, 0))
        return np.concatenate([np.zeros((n, FILTER_COLUMNS)), inner], axis=1)

    def estimate(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The filtered observations (n, 7) and the filter's memory after this reading."""
        obs, memory = check_obs(obs), np.asarray(memory, dtype=float)
        if memory.ndim != 2 or memory.shape[0] != len(obs) or memory.shape[1] < FILTER_COLUMNS:
            raise ValueError(f"the filter's memory must be ({len(obs)}, {FILTER_COLUMNS} or more)")
        count = memory[:, 10:11]
        predicted = memory[:, 0:3] + memory[:, 3:6]
        surprise = memory[:, 11:12] + np.where(
            count > 0, np.sum((obs[:, :3] - predicted) ** 2, axis=1, keepdims=True), 0
        )
        theta = np.where(count > 0, predicted + (obs[:, :3] - predicted) / (count + 1), obs[:, :3])
        theta = np.clip(theta, self.task.qlim[:, 0], self.task.qlim[:, 1])
        end = self.task.fkine(theta)
        obstacle_sum = memory[:, 6:8] + obs[:, 3:5] + end
        goal_sum = memory[:, 8:10] + obs[:, 5:7] + end
        seen = count + 1
        filtered = self.task.observe(theta, obstacle_sum / seen, goal_sum / seen)
        reading = obs[:, 3:5] + end
        squares = memory[:, 12:13] + np.sum(reading**2, axis=1, keepdims=True)
        after = np.concatenate([theta, np.zeros_like(theta), obstacle_sum, goal_sum, seen, surprise, squares], axis=1)
        return filtered, after

    def limit_margin(self, state: np.ndarray) -> np.ndarray:
        """How far (n, 1) [rad] the filtered commands stay from the joint limits: LIMIT_SIGMAS standard
        errors of the angle estimate."""
        return LIMIT_SIGMAS * _angle_sigma(state) / np.sqrt(state[:, 10:11])

    def keep_clear(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The commands, shortened (by the layers' ``SHORTER`` fractions, then to no move) where they
        would bring a link closer than the policy's margin plus LIMIT_SIGMAS standard errors of the
        obstacle's estimated position to its surface, unless they move away from it (after
        SETTLE_READINGS readings: before, too few tell away from toward, and such a command waits);
        at the first reading, which tells nothing of the noise, the noise is taken as PRIOR's (its
        sigma_p, and its sigma_theta over the arm's reach)."""
        seen, theta = state[:, 10:11], state[:, 0:3]
        obstacle = state[:, 6:8] / seen
        spread = (state[:, 12:13] - np.sum(state[:, 6:8] ** 2, axis=1, keepdims=True) / seen) / np.maximum(
            2 * (seen - 1), 1
        )
        variance = np.maximum(spread, 0.0)
        variance[seen[:, 0] == 1] = PRIOR.sigma_p**2 + (self.task.reach * PRIOR.sigma_theta) ** 2
        unsure = seen[:, 0] < SETTLE_READINGS  # too few readings to tell away from toward
        margin = (LIMIT_SIGMAS * np.sqrt(variance / seen))[:, 0]
        radius = self.task.obstacle_radius + self.margin
        fractions = np.array([0.0, 1.0, *SHORTER, 0.0])  # now, then the command and its shorter versions
        probes = theta[:, None, :] + fractions[None, :, None] * action[:, None, :]
        clear = self.task.clearance(probes, obstacle[:, None, :])  # (n, 1 + tries)
        now, after = clear[:, :1], clear[:, 1:]
        fine = (after >= radius + margin[:, None]) | ((after >= now) & ~unsure[:, None]) | (margin[:, None] == 0)
        fine[:, -1] = True  # no move always passes: it does not come closer
        return fractions[1:][np.argmax(fine, axis=1)][:, None] * action

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        filtered, state = self.estimate(obs, memory)
        inner = np.asarray(memory, dtype=float)[:, FILTER_COLUMNS:]
        if hasattr(self.policy, "act_with_memory"):
            action, inner = self.policy.act_with_memory(filtered, inner)
        else:
            action = self.policy.act(filtered)
        action = np.clip(np.asarray(action, dtype=float), -self.task.max_step, self.task.max_step)
        action = within_limits(state[:, 0:3], action, self.task, margin=self.limit_margin(state))
        action = self.keep_clear(state, action)
        state[:, 3:6] = action  # what the arm will do
        return action, np.concatenate([state, np.asarray(inner, dtype=float)], axis=1)


def _angle_sigma(state: np.ndarray) -> np.ndarray:
    """The angles' noise (n, 1) [rad] as the filter's memory estimates it from the readings' surprise
    (a prediction after t readings is off by sigma^2 (1 + 1/t) in variance, per joint)."""
    seen, surprise = state[:, 10:11], state[:, 11:12]
    return np.sqrt(surprise / np.maximum(3 * (seen - 1), 1) / (1 + 1 / np.maximum(seen - 1, 1)))
