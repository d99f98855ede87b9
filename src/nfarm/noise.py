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
