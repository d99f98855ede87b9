"""Membership functions, the fuzzifier and defuzzifier, and the paper's seven presets.

Data flow: crisp inputs -> normalised to [0, 1] -> triangular memberships (the
fuzzifier) -> neural rule base -> output memberships -> centroid (the defuzzifier).

Sets are triangles whose feet sit on the neighbouring centres, with shoulders at
both ends, so over [0, 1] the memberships of a value always sum to one (a
Ruspini partition), and the centroid of a fuzzified value returns the value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nfarm.errors import InputError
from nfarm.world.task import KELLY1996, Task

CONCENTRATION_POWER = 2.0  # concentrated centres: c = 0.5 + 0.5 * sign(u) * |u|**2


@dataclass(frozen=True)
class FuzzySpec:
    """One controller definition: sets per variable and hidden nodes.

    ``n_sets == 0`` is the plain network: crisp normalised inputs and outputs.
    ``concentrated`` packs the sets of the relative-position inputs and of the
    outputs near zero (0.5 normalised), where the obstacle and goal matter most;
    the joint angles keep a uniform partition.
    """

    name: str
    n_sets: int
    hidden: int
    """Nodes per hidden layer of a rule base."""
    concentrated: bool = False
    defuzzifier: str = "centroid"
    """``centroid`` (the paper's) or ``local``: the centroid of the strongest output set
    and its two neighbours, which does not average two distant strategies."""
    members: int = 1
    """Rule bases of ``hidden`` nodes each, trained apart, whose output memberships are
    averaged before defuzzification (a committee); 1 is the paper's single network."""
    layers: int = 1
    """Sigmoid hidden layers of ``hidden`` nodes each in a rule base; 1 is the paper's."""

    def __post_init__(self) -> None:
        if self.members < 1:
            raise InputError(f"{self.name}: members must be at least 1")
        if self.defuzzifier not in ("centroid", "local"):
            raise InputError(f"{self.name}: defuzzifier must be 'centroid' or 'local'")
        if self.n_sets == 1 or self.n_sets < 0:
            raise InputError(f"{self.name}: n_sets must be 0 (plain network) or at least 2")
        if self.hidden < 1 or self.layers < 1:
            raise InputError(f"{self.name}: hidden and layers must be at least 1")

    @property
    def fuzzy(self) -> bool:
        return self.n_sets > 0

    @property
    def hidden_text(self) -> str:
        return hidden_words(self.hidden, self.layers)

    def input_centres(self) -> np.ndarray:
        """Set centres of the seven inputs, of shape (7, n_sets)."""
        uniform = uniform_centres(self.n_sets)
        distance = concentrated_centres(self.n_sets) if self.concentrated else uniform
        return np.stack([uniform] * 3 + [distance] * 4)

    def output_centres(self) -> np.ndarray:
        """Set centres of the three outputs, of shape (3, n_sets)."""
        centres = concentrated_centres(self.n_sets) if self.concentrated else uniform_centres(self.n_sets)
        return np.stack([centres] * 3)


def hidden_words(hidden: int, layers: int) -> str:
    """A rule base's hidden layers in words: '100 hidden nodes', '2 hidden layers of 256 nodes'."""
    return f"{hidden} hidden nodes" if layers == 1 else f"{layers} hidden layers of {hidden} nodes"


def uniform_centres(n: int) -> np.ndarray:
    """n evenly spaced centres over [0, 1]."""
    return np.linspace(0.0, 1.0, n)


def concentrated_centres(n: int) -> np.ndarray:
    """n centres over [0, 1] packed around 0.5 (quadratic spacing from the middle)."""
    u = np.linspace(-1.0, 1.0, n)
    return 0.5 + 0.5 * np.sign(u) * np.abs(u) ** CONCENTRATION_POWER


PRESETS: dict[str, FuzzySpec] = {
    spec.name: spec
    for spec in (
        FuzzySpec("fnn1", 3, 35),
        FuzzySpec("fnn2", 7, 65),
        FuzzySpec("fnn3", 7, 65, concentrated=True),
        FuzzySpec("fnn4", 11, 85),
        FuzzySpec("fnn5", 11, 85, concentrated=True),
        FuzzySpec("fnn6", 15, 100),
        FuzzySpec("fnn7", 15, 100, concentrated=True),
        FuzzySpec("mlp", 0, 100),
    )
}


def preset(name: str) -> FuzzySpec:
    """A named preset: fnn1 .. fnn7 or mlp."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None


def triangular(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Memberships of x (..., d) in triangular sets centred at ``centres`` (d, n): (..., d, n).

    Set k rises from centre k-1 to centre k and falls to centre k+1; the first
    and last sets are shoulders, and x is clipped to [centres[:, 0], centres[:, -1]].
    """
    x = np.clip(np.asarray(x, dtype=float), centres[:, 0], centres[:, -1])[..., None]
    left = np.concatenate([centres[:, :1] - 1.0, centres[:, :-1]], axis=1)
    right = np.concatenate([centres[:, 1:], centres[:, -1:] + 1.0], axis=1)
    rise = (x - left) / (centres - left)
    fall = (right - x) / (right - centres)
    rise[..., 0] = 1.0
    fall[..., -1] = 1.0
    return np.clip(np.minimum(rise, fall), 0.0, 1.0)


def centroid(mu: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Centroid defuzzification: the membership-weighted mean of the set centres.

    mu (..., d, n), centres (d, n) -> (..., d). A variable with no membership at
    all gets the middle of the range, 0.5.
    """
    total = mu.sum(axis=-1)
    weighted = (mu * centres).sum(axis=-1)
    return np.where(total > 0, weighted / np.where(total > 0, total, 1.0), 0.5)


def local_centroid(mu: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """The centroid of the strongest set and its neighbours only; (..., d, n) -> (..., d).

    Where the memberships have two separate peaks (two strategies), this follows
    the stronger one instead of landing between them.
    """
    n = mu.shape[-1]
    peak = np.argmax(mu, axis=-1)[..., None]
    index = np.clip(peak + np.arange(-1, 2), 0, n - 1)
    inside = (peak + np.arange(-1, 2) >= 0) & (peak + np.arange(-1, 2) < n)
    weight = np.take_along_axis(mu, index, axis=-1) * inside
    at = np.take_along_axis(np.broadcast_to(centres, mu.shape), index, axis=-1)
    total = weight.sum(axis=-1)
    return np.where(total > 0, (weight * at).sum(axis=-1) / np.where(total > 0, total, 1.0), 0.5)


DEFUZZIFIERS = {"centroid": centroid, "local": local_centroid}


@dataclass(frozen=True)
class Normalizer:
    """Affine map of crisp values onto [0, 1] per variable (clipped)."""

    low: np.ndarray  # (d,)
    high: np.ndarray  # (d,)

    def transform(self, x: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(x, dtype=float) - self.low) / (self.high - self.low), 0.0, 1.0)

    def inverse(self, u: np.ndarray) -> np.ndarray:
        return self.low + np.asarray(u, dtype=float) * (self.high - self.low)


def input_normalizer(task: Task = KELLY1996) -> Normalizer:
    """Joint angles over their limits; relative positions over [-2R, 2R], R the reach."""
    span = 2 * task.reach
    low = np.concatenate([task.qlim[:, 0], np.full(4, -span)])
    high = np.concatenate([task.qlim[:, 1], np.full(4, span)])
    return Normalizer(low, high)


def output_normalizer(task: Task = KELLY1996) -> Normalizer:
    """Delta theta over [-max_step, max_step]."""
    return Normalizer(np.full(3, -task.max_step), np.full(3, task.max_step))
