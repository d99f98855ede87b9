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

from dataclasses import replace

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
    import torch

    if epochs < 1:
        return rules
    if not all(all(out.linear) for out in rules.outputs):
        raise ValueError("tuning needs linear consequents (order 1)")
    if rules.conjunction != "AlgebraicProduct" or not all(
        v.is_triangle(k) for v in rules.inputs for k in range(len(v.terms))
    ):
        raise ValueError("tuning needs triangular terms and product conjunction")
    generator = torch.Generator().manual_seed(seed)
    low = torch.tensor([v.low for v in rules.inputs], dtype=torch.float64)
    high = torch.tensor([v.high for v in rules.inputs], dtype=torch.float64)
    x = torch.minimum(torch.maximum(torch.as_tensor(obs, dtype=torch.float64), low), high)
    y = torch.as_tensor(labels, dtype=torch.float64)
    u = (x - low) / (high - low)
    features = torch.cat([x, torch.ones(len(x), 1, dtype=torch.float64)], dim=1)
    antecedents = torch.as_tensor(rules.antecedents)
    spacing = [
        torch.log(torch.as_tensor(np.diff(v.shapes[:, 1]) / (v.high - v.low))).requires_grad_(True)
        for v in rules.inputs
    ]
    consequents = torch.as_tensor(
        np.stack([out.coefficients[rules.consequents[:, j]] for j, out in enumerate(rules.outputs)], axis=-1)
    ).requires_grad_(True)  # (rules, 8, 3)
    bound = max(abs(rules.outputs[0].low), abs(rules.outputs[0].high))
    at_high, at_low = y >= bound * (1 - AT_BOUND), y <= -bound * (1 - AT_BOUND)

    def centres(i: int):
        return torch.cat([torch.zeros(1, dtype=torch.float64), torch.cumsum(torch.softmax(spacing[i], 0), 0)])

    def predict(rows):
        firing = torch.ones(len(rows), len(antecedents), dtype=torch.float64)
        for i in range(len(INPUTS)):
            if not (antecedents[:, i] >= 0).any():
                continue
            c = centres(i)
            k = torch.clamp(torch.searchsorted(c.detach(), u[rows, i].contiguous(), right=True) - 1, 0, len(c) - 2)
            t = torch.clamp((u[rows, i] - c[k]) / (c[k + 1] - c[k]), 0.0, 1.0)
            mu = torch.zeros(len(rows), len(c) + 1, dtype=torch.float64)
            mu[:, -1] = 1.0  # term -1: the rule does not look at this input
            mu = mu.scatter(1, k[:, None], (1 - t)[:, None]).scatter_add(1, (k + 1)[:, None], t[:, None])
            firing = firing * mu[:, antecedents[:, i]]
        weights = firing / firing.sum(dim=1, keepdim=True).clamp_min(1e-300)
        return torch.einsum("nl,np,lpj->nj", weights, features[rows], consequents)

    optimiser = torch.optim.Adam([*spacing, consequents], lr=LEARNING_RATE)
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        for start in range(0, len(x), batch):
            rows = order[start : start + batch]
            error = predict(rows) - y[rows]
            past = (at_high[rows] & (error > 0)) | (at_low[rows] & (error < 0))
            loss = torch.where(past, torch.zeros_like(error), error).pow(2).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    with torch.no_grad():
        inputs = tuple(partition(v.name, v.low, v.high, centres(i).numpy()) for i, v in enumerate(rules.inputs))
        coefficients = consequents.numpy()
    outputs = tuple(linear_terms(out, coefficients[:, :, j]) for j, out in enumerate(rules.outputs))
    n = len(rules.antecedents)
    return replace(rules, inputs=inputs, outputs=outputs, consequents=np.tile(np.arange(n)[:, None], (1, 3)))
