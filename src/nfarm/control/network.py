"""The neural rule base: fuzzifier -> sigmoid hidden layer(s) -> sigmoid output memberships.

A :class:`RuleNetwork` is a spec and its trained weights: :meth:`RuleNetwork.memberships` is its
forward pass in NumPy (the readable reference), :meth:`RuleNetwork.module` the same weights in
PyTorch for training, :func:`committee` joins rule bases trained apart and
:meth:`RuleNetwork.member` gives one back. :func:`decode_outputs` (the spec's defuzzifier, then
the clip to the step bound) turns memberships into a command. The controller that runs a network
with the heuristics is :class:`nfarm.control.neurofuzzy.NeuroFuzzyController`; its file,
:mod:`nfarm.control.model_file`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfarm.control.fuzzy import DEFUZZIFIERS, FuzzySpec, input_normalizer, output_normalizer, triangular
from nfarm.world.task import KELLY1996, Task


@dataclass(frozen=True)
class RuleNetwork:
    """A trained rule base: ``spec`` and its weights (a committee's members side by side)."""

    spec: FuzzySpec
    w1: np.ndarray  # (hidden, n_inputs)
    b1: np.ndarray  # (hidden,)
    w2: np.ndarray  # (n_outputs, hidden)
    b2: np.ndarray  # (n_outputs,)
    input_centres: np.ndarray | None = None
    """Learned set centres of the inputs, of shape (7, n_sets); None keeps the preset's."""
    wh: np.ndarray | None = None
    """Weights of the hidden layers after the first, (layers - 1, hidden, hidden); None: none."""
    bh: np.ndarray | None = None
    """Their biases, (layers - 1, hidden)."""

    def __post_init__(self) -> None:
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
    def n_inputs(self) -> int:
        return n_inputs(self.spec)

    @property
    def n_outputs(self) -> int:
        return n_outputs(self.spec)

    def memberships(self, obs: np.ndarray, task: Task) -> np.ndarray:
        """The output memberships (n, n_outputs) of observations (n, 7) of ``task``, a committee's averaged."""
        hidden = _sigmoid(encode_inputs(self.spec, obs, task, self.input_centres) @ self.w1.T + self.b1)
        for w, b in zip(self.wh, self.bh, strict=True):
            hidden = _sigmoid(hidden @ w.T + b)
        y = _sigmoid(hidden @ self.w2.T + self.b2)
        return y.reshape(len(y), self.spec.members, -1).mean(axis=1)

    def member(self, index: int) -> RuleNetwork:
        """One rule base of a committee, as a network of its own."""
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

    def crossed_links(self) -> list[str]:
        """The layers (``w2``, ``wh``) that link one committee member's hidden nodes to another's."""
        members, width = self.spec.members, self.spec.hidden
        return [
            name
            for name, weights, outputs in (("w2", self.w2, self.n_outputs), ("wh", self.wh, width))
            if np.any(weights * (1 - np.kron(np.eye(members), np.ones((outputs, width)))))
        ]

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
    def from_module(cls, spec: FuzzySpec, net: Any, input_centres: np.ndarray | None = None) -> RuleNetwork:
        """The weights of a trained ``torch.nn.Sequential`` (:func:`rule_base`), in float64."""
        first, *middle, last = [
            (lin.weight.detach().cpu().double().numpy().copy(), lin.bias.detach().cpu().double().numpy().copy())
            for lin in _linears(net)
        ]
        width = len(first[1])
        wh = np.array([w for w, _ in middle]).reshape(-1, width, width)
        bh = np.array([b for _, b in middle]).reshape(-1, width)
        return cls(spec, *first, *last, input_centres=input_centres, wh=wh, bh=bh)


def committee(members: list[RuleNetwork]) -> RuleNetwork:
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


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))
