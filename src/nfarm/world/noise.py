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
from functools import cached_property
from typing import Any

import numpy as np

from nfarm.control.heuristics import MEMORY as ESCAPE_MEMORY
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.errors import InputError
from nfarm.world.files import short
from nfarm.world.task import KELLY1996, Task, check_obs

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
the obstacle's squared position readings (the layout of nfarm.control.realtime's filter kernels)."""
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
    surface (without noise: not at all): the commands, shortened (by the layers' ``shorter``
    fractions, then to no move) where they would bring a link closer than the policy's margin plus
    LIMIT_SIGMAS standard errors of the obstacle's estimated position to its surface, unless they
    move away from it (after SETTLE_READINGS readings: before, too few tell away from toward, and
    such a command waits); at the first reading, which tells nothing of the noise, the noise is
    taken as PRIOR's (its sigma_p, and its sigma_theta over the arm's reach). A single decision
    (``act``) has seen one reading and passes it on unchanged.

    The arithmetic is compiled (:mod:`nfarm.control.realtime`'s filter kernels, on its geometry); behind
    a neuro-fuzzy controller, filter and controller are one kernel call below ``PARALLEL_ROWS``
    runs."""

    def __init__(self, policy, task: Task = KELLY1996) -> None:
        self.policy, self.task = policy, task
        self.margin = getattr(policy, "margin", LAYER_SETTINGS.margin)  # the policy's own safety margin [m]
        if hasattr(policy, "chunk_size"):  # the expert: as many runs at once as it caches worlds for
            self.chunk_size = policy.chunk_size
        self.name = f"{policy.name}_filtered"

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.act(obs)

    def start_runs(self, n: int) -> np.ndarray:
        inner = self.policy.start_runs(n) if hasattr(self.policy, "start_runs") else np.zeros((n, 0))
        return np.concatenate([np.zeros((n, FILTER_COLUMNS)), inner], axis=1)

    def estimate(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The filtered observations (n, 7) and the filter's memory (n, FILTER_COLUMNS) after this reading."""
        obs = check_obs(obs)
        return self._estimate(obs, self._memory(memory, len(obs)))

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = check_obs(obs)
        memory = self._memory(memory, len(obs))
        kernels, controller = _realtime(), self._controller
        if controller is not None and len(obs) < kernels.PARALLEL_ROWS:
            compiled, escape = controller
            if not escape or memory.shape[1] == FILTER_COLUMNS + len(ESCAPE_MEMORY):
                done = compiled.act_filtered(obs, memory, self.settings, escape=escape)
                if done is not None:
                    return done
        filtered, state = self._estimate(obs, memory)  # (and below, the reason a fused call failed)
        inner = memory[:, FILTER_COLUMNS:]
        if hasattr(self.policy, "act_with_memory"):
            command, inner = self.policy.act_with_memory(filtered, inner)
        else:
            command = self.policy.act(filtered)
        command = np.ascontiguousarray(np.broadcast_to(np.asarray(command, dtype=float), (len(obs), 3)))
        action = np.empty((len(obs), 3))
        kernels._filter_settle(state, command, self.settings, action)  # also state's last command
        return action, np.concatenate([state, np.asarray(inner, dtype=float)], axis=1)

    @cached_property
    def settings(self) -> np.ndarray:
        """The filter's numbers for its kernels (nfarm.control.realtime.filter_settings)."""
        return _realtime().filter_settings(
            self.task,
            columns=FILTER_COLUMNS,
            keep=self.task.obstacle_radius + self.margin,
            limit_sigmas=LIMIT_SIGMAS,
            prior_variance=PRIOR.sigma_p**2 + (self.task.reach * PRIOR.sigma_theta) ** 2,
            settle_readings=SETTLE_READINGS,
        )

    @cached_property
    def _controller(self) -> tuple[Any, bool] | None:
        """A neuro-fuzzy policy's compiled form and whether it keeps escape's memory (filter and
        policy then run as one kernel), or None."""
        from nfarm.control.neurofuzzy import NeuroFuzzyController

        policy = self.policy
        if isinstance(policy, NeuroFuzzyController) and not policy.sensor_filter and policy.task is self.task:
            return policy.compiled, "escape" in policy.heuristics
        return None

    def _memory(self, memory: np.ndarray, n: int) -> np.ndarray:
        memory = np.ascontiguousarray(memory, dtype=float)
        if memory.ndim != 2 or memory.shape[0] != n or memory.shape[1] < FILTER_COLUMNS:
            raise ValueError(f"the filter's memory must be ({n}, {FILTER_COLUMNS} or more)")
        return memory

    def _estimate(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        filtered, state = np.empty((len(obs), 7)), np.empty((len(obs), FILTER_COLUMNS))
        if not _realtime()._filter_estimate(np.ascontiguousarray(obs), memory, self.settings, filtered, state):
            raise ValueError(f"the filter's memory must hold finite numbers in its first {FILTER_COLUMNS} columns")
        return filtered, state


def _realtime() -> Any:
    """nfarm.control.realtime, the filter's kernels, imported on first use (numba is slow to import)."""
    from nfarm.control import realtime

    return realtime
