"""Fitting a controller to a dataset: backpropagation on the output memberships' RMS error."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from nfarm.demos import Demonstrations
from nfarm.fuzzy import FuzzySpec
from nfarm.network import (
    NeuroFuzzyController,
    encode_inputs,
    encode_outputs,
    n_inputs,
    n_outputs,
    rule_base,
)
from nfarm.task import KELLY1996, Task

DEFAULT_EPOCHS = 2000
DEFAULT_LR = 0.01


@dataclass(frozen=True)
class TrainSettings:
    """How a rule base is fitted: full-batch Adam on the mean squared membership error."""

    epochs: int = DEFAULT_EPOCHS
    lr: float = DEFAULT_LR
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or not self.lr > 0:
            raise ValueError("epochs must be >= 1 and lr > 0")


@dataclass(frozen=True)
class TrainReport:
    rms_history: np.ndarray
    """RMS training error of the output memberships after each epoch, of shape (epochs,)."""
    seconds: float

    @property
    def final_rms(self) -> float:
        return float(self.rms_history[-1])


def fit(
    spec: FuzzySpec,
    demos: Demonstrations,
    settings: TrainSettings = TrainSettings(),
    *,
    task: Task = KELLY1996,
    progress: bool = False,
) -> tuple[NeuroFuzzyController, TrainReport]:
    """Train ``spec``'s rule base on ``demos``; returns the controller and its training curve."""
    import torch

    start = time.perf_counter()
    x = torch.from_numpy(encode_inputs(spec, demos.obs, task))
    y = torch.from_numpy(encode_outputs(spec, demos.actions, task))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed)
        net = rule_base(n_inputs(spec), spec.hidden, n_outputs(spec))
    optimiser = torch.optim.Adam(net.parameters(), lr=settings.lr)
    history = np.empty(settings.epochs)
    epochs = range(settings.epochs)
    if progress:
        from tqdm import tqdm

        epochs = tqdm(epochs, desc=f"train {spec.name}", unit="epoch", leave=False, miniters=100)
    for epoch in epochs:
        optimiser.zero_grad()
        loss = torch.mean((net(x) - y) ** 2)
        loss.backward()
        optimiser.step()
        history[epoch] = loss.item()
    with torch.no_grad():
        history[-1] = torch.mean((net(x) - y) ** 2).item()  # the error of the weights kept
    history = np.sqrt(history)
    seconds = time.perf_counter() - start
    card = {
        "preset": spec.name,
        "samples": len(demos),
        "data": demos.settings,
        "seed": settings.seed,
        "epochs": settings.epochs,
        "lr": settings.lr,
        "final_rms": float(history[-1]),
        "versions": versions(),
    }
    return NeuroFuzzyController.from_module(spec, net, task, card), TrainReport(history, seconds)


def versions() -> dict[str, str]:
    import numpy
    import torch

    from nfarm import __version__

    return {"nfarm": __version__, "numpy": numpy.__version__, "torch": torch.__version__}
