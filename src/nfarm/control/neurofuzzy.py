"""The neuro-fuzzy controller: a trained :class:`nfarm.control.network.RuleNetwork` run with the
safety heuristics (:mod:`nfarm.control.heuristics`), their clearance margin and, optionally, the
sensor filter.

``act`` runs the network and the heuristics as compiled kernels (:mod:`nfarm.control.realtime`, the
rule bases in float32), ``numpy_act`` in plain NumPy (the readable reference). Its file is
:mod:`nfarm.control.model_file` (``save``, ``load``).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.fuzzy import FuzzySpec
from nfarm.control.heuristics import check_heuristics, check_margin, guard, start_runs
from nfarm.control.network import RuleNetwork, decode_outputs
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.control.realtime import CompiledController, compile_controller
from nfarm.world.task import KELLY1996, Task, check_obs


@dataclass(frozen=True)
class NeuroFuzzyController:
    """A trained controller; ``act`` maps (n, 7) observations to (n, 3) delta theta.

    Commands are clipped to the step bound and, as in the paper, not to the joint
    limits, unless ``heuristics`` names the safety layers to apply (see
    :mod:`nfarm.control.heuristics`), which keep ``margin`` [m] of clearance from the obstacle.
    """

    network: RuleNetwork
    """The rule base: its spec and weights."""
    task: Task = KELLY1996
    """The task the model was made for (its inputs' ranges, its arm and obstacle)."""
    card: dict[str, Any] = field(default_factory=dict)
    """What made the model: preset, data, seed, training figures, versions."""
    heuristics: tuple[str, ...] = ()
    margin: float = LAYER_SETTINGS.margin
    sensor_filter: bool = False
    """Filter the sensors over each run before deciding (:class:`nfarm.world.noise.SensorFilter`), in
    ``start_runs`` / ``act_with_memory``; a single decision (``act``) has one reading and is unchanged."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "heuristics", check_heuristics(tuple(self.heuristics)))
        object.__setattr__(self, "margin", check_margin(self.margin))
        if not isinstance(self.sensor_filter, bool):
            raise ValueError(f"sensor_filter must be true or false, not {self.sensor_filter!r}")

    @property
    def name(self) -> str:
        return self.network.spec.name

    @property
    def spec(self) -> FuzzySpec:
        """The network's spec."""
        return self.network.spec

    @property
    def input_centres(self) -> np.ndarray | None:
        """The network's learned input sets (None: the preset's)."""
        return self.network.input_centres

    # -- acting ---------------------------------------------------------------

    def act(self, obs: np.ndarray) -> np.ndarray:
        """One decision (the first driver's, as a fresh run's: see :meth:`act_with_memory`)."""
        return self.compiled.act(check_obs(obs))

    def start_runs(self, n: int) -> np.ndarray:
        """The memory of ``n`` runs about to start, for :meth:`act_with_memory`."""
        return self._filtered.start_runs(n) if self.sensor_filter else start_runs(n)

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One decision of each run with the memory of the run so far (the sensor filter's, the
        ``escape`` heuristic's): ``action, memory = act_with_memory(obs, memory)``, starting from
        ``start_runs(n)``."""
        if self.sensor_filter:
            return self._filtered.act_with_memory(obs, memory)  # which checks obs
        obs = check_obs(obs)
        if "escape" not in self.heuristics:
            return self.act(obs), memory
        return self.compiled.act_with_memory(obs, memory)  # heuristics.drive over self.drivers, compiled

    @cached_property
    def _filtered(self) -> Any:
        from nfarm.world.noise import SensorFilter

        return SensorFilter(self.with_(sensor_filter=False), self.task)

    @cached_property
    def drivers(self) -> list[Any]:
        """Who acts, in the order ``escape`` hands control on: this controller, each rule base of a
        committee alone, then the reactive step, every one through the stateless layers."""
        members = range(self.spec.members if self.spec.members > 1 else 0)
        return [self.act, *(self.with_(network=self.network.member(i)).act for i in members), self.reactive_act]

    def reactive_act(self, obs: np.ndarray) -> np.ndarray:
        """The reactive step (toward the goal, pushed off the obstacle) through this controller's
        stateless layers, compiled (``guard(PotentialField().act, obs, heuristics)``): escape's last driver."""
        return self.compiled.act(check_obs(obs), reactive=True)

    def raw_act(self, obs: np.ndarray) -> np.ndarray:
        """The network's command alone, before any heuristic."""
        return self.compiled.act(check_obs(obs), guarded=False)

    def numpy_act(self, obs: np.ndarray) -> np.ndarray:
        """``act`` in plain NumPy: the reference the compiled path is tested against."""
        return guard(self.numpy_raw_act, check_obs(obs), self.heuristics, self.task, self.margin)

    def numpy_raw_act(self, obs: np.ndarray) -> np.ndarray:
        """``raw_act`` in plain NumPy: the network's memberships, defuzzified and clipped."""
        return decode_outputs(self.spec, self.network.memberships(obs, self.task), self.task)

    @cached_property
    def compiled(self) -> CompiledController:
        """The controller packed for the real-time kernels (built on first use)."""
        network = self.network
        return compile_controller(
            self.spec.input_centres() if network.input_centres is None else network.input_centres,
            self.spec.output_centres(),
            (network.w1, network.b1, network.w2, network.b2, network.wh, network.bh),
            defuzzifier=self.spec.defuzzifier,
            heuristics=self.heuristics,
            margin=self.margin,
            task=self.task,
        )

    def with_(self, **changes: Any) -> NeuroFuzzyController:
        """A copy with some fields replaced (heuristics, margin, card, network)."""
        return dataclasses.replace(self, **changes)

    # -- files (nfarm.control.model_file) ---------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model file (:func:`nfarm.control.model_file.save_model`)."""
        from nfarm.control.model_file import save_model

        return save_model(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike, task: Task = KELLY1996) -> NeuroFuzzyController:
        """Read a model file that runs in ``task`` (:func:`nfarm.control.model_file.load_model`)."""
        from nfarm.control.model_file import load_model

        return load_model(path, task)
