"""The neural rule base and the whole neuro-fuzzy controller built around it.

A :class:`NeuroFuzzyController` is fuzzifier -> sigmoid hidden layer(s) ->
sigmoid output memberships -> centroid defuzzifier -> clip to the step bound.
Its weights live in PyTorch for training (:meth:`module`); ``act`` runs the same
arithmetic, heuristics included, as compiled kernels (:mod:`nfarm.control.realtime`, the rule bases in
float32), and
``numpy_act`` in plain NumPy (the readable reference). Models are saved as ``.npz`` arrays plus a JSON
card and load without unpickling anything.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.fuzzy import DEFUZZIFIERS, FuzzySpec, input_normalizer, output_normalizer, triangular
from nfarm.control.heuristics import check_heuristics, check_margin, guard, start_runs
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.control.realtime import CompiledController, compile_controller
from nfarm.errors import InputError
from nfarm.world.files import read_npz, short, write_npz
from nfarm.world.task import KELLY1996, TASKS, Task, check_obs

FORMAT = "nfarm-model-1"
WEIGHTS = ("w1", "b1", "w2", "b2")
DEEP_WEIGHTS = ("wh", "bh")  # the hidden layers after the first; files of one-layer rule bases may lack them


@dataclass(frozen=True)
class NeuroFuzzyController:
    """A trained controller; ``act`` maps (n, 7) observations to (n, 3) delta theta.

    Commands are clipped to the step bound and, as in the paper, not to the joint
    limits, unless ``heuristics`` names the safety layers to apply (see
    :mod:`nfarm.control.heuristics`), which keep ``margin`` [m] of clearance from the obstacle.
    """

    spec: FuzzySpec
    w1: np.ndarray  # (hidden, n_inputs)
    b1: np.ndarray  # (hidden,)
    w2: np.ndarray  # (n_outputs, hidden)
    b2: np.ndarray  # (n_outputs,)
    task: Task = KELLY1996
    card: dict[str, Any] = field(default_factory=dict)
    """What made the model: preset, data, seed, training figures, versions."""
    heuristics: tuple[str, ...] = ()
    margin: float = LAYER_SETTINGS.margin
    sensor_filter: bool = False
    """Filter the sensors over each run before deciding (:class:`nfarm.world.noise.SensorFilter`), in
    ``start_runs`` / ``act_with_memory``; a single decision (``act``) has one reading and is unchanged."""
    input_centres: np.ndarray | None = None
    """Learned set centres of the inputs, of shape (7, n_sets); None keeps the preset's."""
    wh: np.ndarray | None = None
    """Weights of the hidden layers after the first, (layers - 1, hidden, hidden); None: none."""
    bh: np.ndarray | None = None
    """Their biases, (layers - 1, hidden)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "heuristics", check_heuristics(tuple(self.heuristics)))
        object.__setattr__(self, "margin", check_margin(self.margin))
        if not isinstance(self.sensor_filter, bool):
            raise ValueError(f"sensor_filter must be true or false, not {self.sensor_filter!r}")
        width = len(self.b1)
        for name, empty in (("wh", (0, width, width)), ("bh", (0, width))):
            value = getattr(self, name)
            object.__setattr__(self, name, np.zeros(empty) if value is None else np.asarray(value, dtype=float))
        if self.input_centres is not None:
            centres = np.asarray(self.input_centres, dtype=float)
            if (
                centres.shape != (7, self.spec.n_sets)
                or not np.all(np.isfinite(centres))
                or not np.all(np.diff(centres, axis=1) > 0)
                or not np.allclose(centres[:, [0, -1]], [0.0, 1.0])
            ):
                raise ValueError("input_centres must be (7, n_sets), increasing from 0 to 1")
            object.__setattr__(self, "input_centres", centres)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def n_inputs(self) -> int:
        return n_inputs(self.spec)

    @property
    def n_outputs(self) -> int:
        return n_outputs(self.spec)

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
        members = [self.member(i) for i in range(self.spec.members)] if self.spec.members > 1 else []
        return [self.act, *(m.act for m in members), self.reactive_act]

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
        return decode_outputs(self.spec, self.memberships(obs), self.task)

    def memberships(self, obs: np.ndarray) -> np.ndarray:
        """The rule base's output memberships (n, n_outputs), a committee's averaged (NumPy)."""
        hidden = _sigmoid(encode_inputs(self.spec, obs, self.task, self.input_centres) @ self.w1.T + self.b1)
        for w, b in zip(self.wh, self.bh, strict=True):
            hidden = _sigmoid(hidden @ w.T + b)
        y = _sigmoid(hidden @ self.w2.T + self.b2)
        return y.reshape(len(y), self.spec.members, -1).mean(axis=1)

    def member(self, index: int) -> NeuroFuzzyController:
        """One rule base of a committee, as a single-network controller."""
        width, outputs = self.spec.hidden, self.n_outputs
        rows, cols = slice(index * width, (index + 1) * width), slice(index * outputs, (index + 1) * outputs)
        return dataclasses.replace(
            self,
            spec=dataclasses.replace(self.spec, members=1),
            w1=self.w1[rows],
            b1=self.b1[rows],
            w2=self.w2[cols, rows],
            b2=self.b2[cols],
            wh=self.wh[:, rows, rows],
            bh=self.bh[:, rows],
        )

    @cached_property
    def compiled(self) -> CompiledController:
        """The controller packed for the real-time kernels (built on first use)."""
        return compile_controller(
            self.spec.input_centres() if self.input_centres is None else self.input_centres,
            self.spec.output_centres(),
            (self.w1, self.b1, self.w2, self.b2, self.wh, self.bh),
            defuzzifier=self.spec.defuzzifier,
            heuristics=self.heuristics,
            margin=self.margin,
            task=self.task,
        )

    def with_(self, **changes: Any) -> NeuroFuzzyController:
        """A copy with some fields replaced (heuristics, margin, card)."""
        return dataclasses.replace(self, **changes)

    def module(self) -> Any:
        """The rule base as a ``torch.nn.Sequential`` holding these weights (a committee's side by
        side: its outputs are every member's memberships, not yet averaged)."""
        import torch

        members = self.spec.members
        net = rule_base(self.n_inputs, self.spec.hidden * members, self.n_outputs * members, self.spec.layers)
        weights = [(self.w1, self.b1), *zip(self.wh, self.bh, strict=True), (self.w2, self.b2)]
        with torch.no_grad():
            for linear, (w, b) in zip(_linears(net), weights, strict=True):
                linear.weight.copy_(torch.from_numpy(w))
                linear.bias.copy_(torch.from_numpy(b))
        return net

    @classmethod
    def from_module(
        cls, spec: FuzzySpec, net: Any, task: Task = KELLY1996, card: dict | None = None
    ) -> NeuroFuzzyController:
        first, *middle, last = [
            (lin.weight.detach().cpu().double().numpy().copy(), lin.bias.detach().cpu().double().numpy().copy())
            for lin in _linears(net)
        ]
        width = len(first[1])
        wh = np.array([w for w, _ in middle]).reshape(-1, width, width)
        bh = np.array([b for _, b in middle]).reshape(-1, width)
        return cls(spec, *first, *last, task=task, card=card or {}, wh=wh, bh=bh)

    # -- files ----------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as ``.npz`` (arrays only) atomically."""
        meta = {
            "format": FORMAT,
            "spec": {
                "name": self.spec.name,
                "n_sets": self.spec.n_sets,
                "hidden": self.spec.hidden,
                "concentrated": self.spec.concentrated,
                "defuzzifier": self.spec.defuzzifier,
                "members": self.spec.members,
                "layers": self.spec.layers,
            },
            "task": self.task.name,
            "card": self.card,
            "heuristics": list(self.heuristics),
            "margin": self.margin,
            "sensor_filter": self.sensor_filter,
        }
        arrays = {k: getattr(self, k) for k in (*WEIGHTS, *DEEP_WEIGHTS)}
        if self.input_centres is not None:
            arrays["input_centres"] = self.input_centres
        return write_npz(path, arrays, meta)

    @classmethod
    def load(cls, path: str | os.PathLike, task: Task = KELLY1996) -> NeuroFuzzyController:
        """Read a model file; never unpickles; every defect is an InputError.

        A model runs in ``task`` or in any task of :data:`nfarm.world.task.TASKS` with the same arm (the
        default task and its variants: the same inputs, the nearest obstacle standing for all); it
        keeps the task it was made for (``model.task``, saved again as it was)."""
        arrays, meta = read_npz(path, "model", frozenset((*WEIGHTS, *DEEP_WEIGHTS, "input_centres")))
        missing = [k for k in WEIGHTS if k not in arrays]
        if missing:
            raise InputError(f"{path}: model file lacks {missing}")
        if meta.get("format") != FORMAT:
            raise InputError(f"{path}: unknown model format {short(meta.get('format'))}")
        trained = _trained_task(meta.get("task"), task)
        if trained is None:
            raise InputError(f"{path}: model is for task {short(meta.get('task'))}, not {task.name!r}")
        spec = _spec_from_meta(meta.get("spec"), path)
        heuristics, card = meta.get("heuristics", []), meta.get("card", {})
        if not isinstance(heuristics, list) or not all(isinstance(h, str) for h in heuristics):
            raise InputError(f"{path}: 'heuristics' must be a list of names")
        if not isinstance(card, dict):
            raise InputError(f"{path}: 'card' must be a JSON object")
        try:
            model = cls(
                spec,
                *(np.asarray(arrays[k], dtype=float) for k in WEIGHTS),
                task=trained,
                card=card,
                heuristics=tuple(heuristics),
                margin=meta.get("margin", LAYER_SETTINGS.margin),
                sensor_filter=meta.get("sensor_filter", False),
                input_centres=arrays.get("input_centres"),
                **{k: np.asarray(arrays[k], dtype=float) for k in DEEP_WEIGHTS if k in arrays},
            )
        except (ValueError, TypeError) as exc:
            raise InputError(f"{path}: {_first_line(exc)}") from None
        hidden, outputs, deep = spec.hidden * spec.members, model.n_outputs * spec.members, spec.layers - 1
        expected = {
            "w1": (hidden, model.n_inputs),
            "b1": (hidden,),
            "wh": (deep, hidden, hidden),
            "bh": (deep, hidden),
            "w2": (outputs, hidden),
            "b2": (outputs,),
        }
        for k, shape in expected.items():
            value = getattr(model, k)
            if value.shape != shape:
                raise InputError(f"{path}: weight {k} has shape {value.shape}, expected {shape}")
            if not np.all(np.isfinite(value)):
                raise InputError(f"{path}: weight {k} holds NaN or infinity")
        if np.any(model.w2 * (1 - _blocks(spec.members, model.n_outputs, spec.hidden))):
            raise InputError(f"{path}: weight w2 links one committee member's hidden nodes to another's outputs")
        if np.any(model.wh * (1 - _blocks(spec.members, spec.hidden, spec.hidden))):
            raise InputError(f"{path}: weight wh links one committee member's hidden nodes to another's")
        return model


def committee(members: list[NeuroFuzzyController]) -> NeuroFuzzyController:
    """Rule bases of one spec, trained apart, as one controller that averages their output
    memberships: the hidden layers side by side, the output layers block-diagonal."""
    first = members[0]
    if any(m.spec != first.spec or m.spec.members != 1 or m.input_centres is not None for m in members):
        raise ValueError("a committee is made of single rule bases of one spec, with the spec's input sets")
    from scipy.linalg import block_diag  # imported here: loading a single model needs no SciPy

    width = len(members) * len(first.b1)
    return dataclasses.replace(
        first,
        spec=dataclasses.replace(first.spec, members=len(members)),
        w1=np.concatenate([m.w1 for m in members]),
        b1=np.concatenate([m.b1 for m in members]),
        w2=block_diag(*(m.w2 for m in members)),
        b2=np.concatenate([m.b2 for m in members]),
        wh=np.array([block_diag(*layer) for layer in zip(*(m.wh for m in members), strict=True)]).reshape(
            first.spec.layers - 1, width, width
        ),
        bh=np.concatenate([m.bh for m in members], axis=1),
    )


def _blocks(members: int, outputs: int, hidden: int) -> np.ndarray:
    """1 where a committee's output layer may be non-zero (its diagonal blocks), else 0."""
    return np.kron(np.eye(members), np.ones((outputs, hidden)))


def n_inputs(spec: FuzzySpec) -> int:
    return 7 * max(spec.n_sets, 1)


def n_outputs(spec: FuzzySpec) -> int:
    return 3 * max(spec.n_sets, 1)


def encode_inputs(
    spec: FuzzySpec, obs: np.ndarray, task: Task = KELLY1996, centres: np.ndarray | None = None
) -> np.ndarray:
    """Fuzzifier: (n, 7) observations -> (n, n_inputs) memberships (preset or given centres)."""
    u = input_normalizer(task).transform(obs)
    if not spec.fuzzy:
        return u
    return triangular(u, spec.input_centres() if centres is None else centres).reshape(len(u), -1)


def encode_outputs(spec: FuzzySpec, dtheta: np.ndarray, task: Task = KELLY1996) -> np.ndarray:
    """Fuzzify delta theta (n, 3) into the network's targets (n, n_outputs)."""
    u = output_normalizer(task).transform(dtheta)
    if not spec.fuzzy:
        return u
    return triangular(u, spec.output_centres()).reshape(len(u), -1)


def decode_outputs(spec: FuzzySpec, y: np.ndarray, task: Task = KELLY1996) -> np.ndarray:
    """Defuzzifier: (n, n_outputs) memberships -> (n, 3) delta theta, clipped to the step bound."""
    if spec.fuzzy:
        y = DEFUZZIFIERS[spec.defuzzifier](y.reshape(len(y), 3, -1), spec.output_centres())
    step = output_normalizer(task).inverse(y)
    return np.clip(step, -task.max_step, task.max_step)


def rule_base(n_inputs: int, hidden: int, n_outputs: int, layers: int = 1) -> Any:
    """Input memberships -> ``layers`` sigmoid hidden layers -> sigmoid output memberships."""
    from torch import nn

    sizes = [n_inputs] + [hidden] * layers + [n_outputs]
    parts = [part for a, b in zip(sizes[:-1], sizes[1:], strict=True) for part in (nn.Linear(a, b), nn.Sigmoid())]
    return nn.Sequential(*parts).double()


def _linears(net: Any) -> list[Any]:
    """A rule base's linear layers, first to last."""
    from torch import nn

    return [m for m in net if isinstance(m, nn.Linear)]


SPEC_FIELDS = {
    "name": str,
    "n_sets": int,
    "hidden": int,
    "concentrated": bool,
    "defuzzifier": str,
    "members": int,
    "layers": int,
}
OPTIONAL_SPEC = {"defuzzifier": "centroid", "members": 1, "layers": 1}  # fields older model files lack
MAX_SETS, MAX_HIDDEN, MAX_MEMBERS, MAX_LAYERS = 1000, 100_000, 64, 16


def _trained_task(name: Any, task: Task) -> Task | None:
    """The task a model file names, where a model of it runs in ``task`` (the same arm); else None."""
    if name == task.name:
        return task
    if isinstance(name, str) and name in TASKS and TASKS[name].same_arm(task):
        return TASKS[name]
    return None


def _spec_from_meta(s: Any, path: str | os.PathLike) -> FuzzySpec:
    """The FuzzySpec a model file records, every field type-checked (bool is not an int here)."""
    if not isinstance(s, dict):
        raise InputError(f"{path}: model metadata 'spec' must be an object")
    missing = [k for k in SPEC_FIELDS if k not in s and k not in OPTIONAL_SPEC]
    unknown = sorted(set(s) - set(SPEC_FIELDS))
    if missing or unknown:
        raise InputError(f"{path}: model metadata 'spec': missing {missing}, unknown {short(unknown)}")
    values = {**OPTIONAL_SPEC, **s}
    for key, kind in SPEC_FIELDS.items():
        value = values[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise InputError(f"{path}: model metadata 'spec'.{key} must be {kind.__name__}, got {short(value)}")
    if not (
        0 <= values["n_sets"] <= MAX_SETS
        and 1 <= values["hidden"] <= MAX_HIDDEN
        and 1 <= values["members"] <= MAX_MEMBERS
        and 1 <= values["layers"] <= MAX_LAYERS
    ):
        raise InputError(f"{path}: model metadata 'spec': n_sets, hidden, members or layers out of range")
    try:
        return FuzzySpec(**values)
    except InputError as exc:
        raise InputError(f"{path}: model metadata 'spec': {exc}") from None


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _first_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0][:200]
