"""Tuning: a grown rule base's term centres and linear consequents refined together by gradient
descent on the distillation data (the ANFIS recipe, Jang 1993; MATLAB's ``tunefis``).

The rules keep their antecedents and their names: each input's terms stay a Ruspini partition of
triangles over its range (the first and last centres fixed at the range's ends, the others free
but in order), and each rule keeps one linear consequent per output. The loss is the squared
error of the weighted-average output, except where the label sits at the step bound and the
output goes past it: the engine clips the output to its range (``lock-range``), so that error is
not an error.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from nfarm.rules.base import INPUTS, RuleBase, partition
from nfarm.rules.distill import linear_terms

BATCH = 8192  # rows per gradient step
LEARNING_RATE = 3e-3  # Adam's step size
AT_BOUND = 1e-3  # a label within this share of the step bound from it counts as at the bound


def tune(
    rules: RuleBase, obs: np.ndarray, labels: np.ndarray, *, epochs: int, seed: int = 0, batch: int = BATCH
) -> RuleBase:
    """``rules`` (first order, triangles) with centres and consequents tuned for ``epochs`` passes
    over ``obs`` (n, 7) and ``labels`` (n, 3) in shuffled batches of ``batch`` rows; seeded."""
    if epochs < 1:
        return rules
    _check_tunable(rules)
    problem = _Problem.of(rules, obs, labels)
    problem.descend(epochs, seed, batch)
    return problem.tuned(rules)


def _check_tunable(rules: RuleBase) -> None:
    if not all(all(out.linear) for out in rules.outputs):
        raise ValueError("tuning needs linear consequents (order 1)")
    if rules.conjunction != "AlgebraicProduct" or not all(
        v.is_triangle(k) for v in rules.inputs for k in range(len(v.terms))
    ):
        raise ValueError("tuning needs triangular terms and product conjunction")


@dataclass(frozen=True)
class _Problem:
    """The data as tensors and the parameters tuned: each input's log spacing of centres and the consequents."""

    u: Any
    """The clipped inputs scaled to [0, 1] over their ranges, (n, 7)."""
    features: Any
    """What a consequent is linear in: the clipped inputs and 1, (n, 8)."""
    y: Any
    at_high: Any
    at_low: Any
    """Which labels sit at the step bound (above, below)."""
    antecedents: Any
    spacing: list[Any]
    consequents: Any
    """(rules, 8, 3)."""

    @classmethod
    def of(cls, rules: RuleBase, obs: np.ndarray, labels: np.ndarray) -> _Problem:
        import torch

        low = torch.tensor([v.low for v in rules.inputs], dtype=torch.float64)
        high = torch.tensor([v.high for v in rules.inputs], dtype=torch.float64)
        x = torch.minimum(torch.maximum(torch.as_tensor(obs, dtype=torch.float64), low), high)
        y = torch.as_tensor(labels, dtype=torch.float64)
        spacing = [
            torch.log(torch.as_tensor(np.diff(v.shapes[:, 1]) / (v.high - v.low))).requires_grad_(True)
            for v in rules.inputs
        ]
        consequents = torch.as_tensor(
            np.stack([out.coefficients[rules.consequents[:, j]] for j, out in enumerate(rules.outputs)], axis=-1)
        ).requires_grad_(True)
        bound = max(abs(rules.outputs[0].low), abs(rules.outputs[0].high))
        return cls(
            u=(x - low) / (high - low),
            features=torch.cat([x, torch.ones(len(x), 1, dtype=torch.float64)], dim=1),
            y=y,
            at_high=y >= bound * (1 - AT_BOUND),
            at_low=y <= -bound * (1 - AT_BOUND),
            antecedents=torch.as_tensor(rules.antecedents),
            spacing=spacing,
            consequents=consequents,
        )

    def centres(self, i: int) -> Any:
        """Input ``i``'s centres on [0, 1]: the cumulative softmax of its spacing, from 0."""
        import torch

        return torch.cat([torch.zeros(1, dtype=torch.float64), torch.cumsum(torch.softmax(self.spacing[i], 0), 0)])

    def predict(self, rows: Any) -> Any:
        """The rules' weighted-average output for ``rows``, (len(rows), 3)."""
        import torch

        u, antecedents = self.u, self.antecedents
        firing = torch.ones(len(rows), len(antecedents), dtype=torch.float64)
        for i in range(len(INPUTS)):
            if not (antecedents[:, i] >= 0).any():
                continue
            c = self.centres(i)
            k = torch.clamp(torch.searchsorted(c.detach(), u[rows, i].contiguous(), right=True) - 1, 0, len(c) - 2)
            t = torch.clamp((u[rows, i] - c[k]) / (c[k + 1] - c[k]), 0.0, 1.0)
            mu = torch.zeros(len(rows), len(c) + 1, dtype=torch.float64)
            mu[:, -1] = 1.0  # term -1: the rule does not look at this input
            mu = mu.scatter(1, k[:, None], (1 - t)[:, None]).scatter_add(1, (k + 1)[:, None], t[:, None])
            firing = firing * mu[:, antecedents[:, i]]
        weights = firing / firing.sum(dim=1, keepdim=True).clamp_min(1e-300)
        return torch.einsum("nl,np,lpj->nj", weights, self.features[rows], self.consequents)

    def loss(self, rows: Any) -> Any:
        """The mean squared error on ``rows``, not counting an output past the bound its label sits at."""
        import torch

        error = self.predict(rows) - self.y[rows]
        past = (self.at_high[rows] & (error > 0)) | (self.at_low[rows] & (error < 0))
        return torch.where(past, torch.zeros_like(error), error).pow(2).mean()

    def descend(self, epochs: int, seed: int, batch: int) -> None:
        """Adam on the loss, ``epochs`` passes over the data in shuffled batches of ``batch`` rows."""
        import torch

        generator = torch.Generator().manual_seed(seed)
        optimiser = torch.optim.Adam([*self.spacing, self.consequents], lr=LEARNING_RATE)
        for _ in range(epochs):
            order = torch.randperm(len(self.y), generator=generator)
            for start in range(0, len(self.y), batch):
                loss = self.loss(order[start : start + batch])
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()

    def tuned(self, rules: RuleBase) -> RuleBase:
        """``rules`` with the tuned centres, and one linear consequent of its own per rule and output."""
        import torch

        with torch.no_grad():
            inputs = tuple(
                partition(v.name, v.low, v.high, self.centres(i).numpy()) for i, v in enumerate(rules.inputs)
            )
            coefficients = self.consequents.numpy()
        outputs = tuple(linear_terms(out, coefficients[:, :, j]) for j, out in enumerate(rules.outputs))
        n = len(rules.antecedents)
        return replace(rules, inputs=inputs, outputs=outputs, consequents=np.tile(np.arange(n)[:, None], (1, 3)))
