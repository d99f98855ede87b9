"""Fitting a controller to a dataset: backpropagation on the output memberships' RMS error."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfarm.demos import Demonstrations
from nfarm.fuzzy import FuzzySpec, input_normalizer
from nfarm.network import (
    NeuroFuzzyController,
    committee,
    encode_inputs,
    encode_outputs,
    n_inputs,
    n_outputs,
    rule_base,
)
from nfarm.task import KELLY1996, Task

DEFAULT_EPOCHS = 2000
DEFAULT_LR = 0.01
TRAIN_THREADS = 1  # PyTorch threads while fitting
PART = 65_536  # rows encoded, or scored, at a time


@dataclass(frozen=True)
class TrainSettings:
    """How a rule base is fitted: full-batch Adam on the mean squared membership error."""

    epochs: int = DEFAULT_EPOCHS
    lr: float = DEFAULT_LR
    seed: int = 0
    batch_size: int | None = None
    """Samples per Adam step; None is full batch (the paper's setting)."""
    learn_centres: bool = False
    """Train the input sets' centres jointly with the network (the ANFIS idea)."""

    def __post_init__(self) -> None:
        if self.epochs < 1 or not self.lr > 0 or (self.batch_size is not None and self.batch_size < 1):
            raise ValueError("epochs must be >= 1, lr > 0 and batch_size >= 1")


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
    init: NeuroFuzzyController | None = None,
    progress: bool = False,
    on_epoch: Callable[[int, float], None] | None = None,
) -> tuple[NeuroFuzzyController, TrainReport]:
    """Train ``spec``'s rule base on ``demos``; returns the controller and its training curve.

    ``init`` starts from a trained model's weights (DAgger's warm start) instead of
    a seeded random initialisation. A committee spec (``members > 1``) trains that many
    rule bases apart, with seeds ``seed``, ``seed + 1``, ..., and averages their
    memberships; its curve is their mean. An epoch is one pass over the data;
    ``on_epoch(epochs done, RMS error)`` is called after each. PyTorch runs
    on one thread meanwhile: the matrices are small, and on a busy 2-core machine two
    threads took 3 to 9 times as long; one thread also makes the weights independent
    of the machine's core count (more threads sum in another order).
    """
    import torch

    if spec.members > 1 and init is None:  # a committee: its rule bases trained apart (seeds seed, seed + 1, ...)
        if settings.learn_centres:
            raise ValueError("learned input centres need a single rule base (members=1)")
        single = dataclasses.replace(spec, members=1)
        trained = [
            fit(single, demos, dataclasses.replace(settings, seed=settings.seed + i), task=task, progress=progress)
            for i in range(spec.members)
        ]
        model = committee([m for m, _ in trained])
        history = np.mean([r.rms_history for _, r in trained], axis=0)
        return model.with_(card={**model.card, "members": spec.members}), TrainReport(
            history, sum(r.seconds for _, r in trained)
        )
    threads = torch.get_num_threads()
    torch.set_num_threads(TRAIN_THREADS)
    try:
        return _fit(spec, demos, settings, task, init, progress, on_epoch)
    finally:
        torch.set_num_threads(threads)


def _fit(
    spec: FuzzySpec,
    demos: Demonstrations,
    settings: TrainSettings,
    task: Task,
    init: NeuroFuzzyController | None,
    progress: bool,
    on_epoch: Callable[[int, float], None] | None,
) -> tuple[NeuroFuzzyController, TrainReport]:
    import torch

    start = time.perf_counter()
    learn = settings.learn_centres and spec.fuzzy
    if learn:  # fuzzify inside the graph, so gradients reach the centres
        x = torch.from_numpy(input_normalizer(task).transform(demos.obs)).float()
        start_centres = (
            init.input_centres if init is not None and init.input_centres is not None else spec.input_centres()
        )
        gaps = torch.nn.Parameter(torch.from_numpy(np.log(np.diff(start_centres, axis=1))).float())
    else:
        centres = init.input_centres if init is not None else None
        x = torch.from_numpy(_in_parts(lambda part: encode_inputs(spec, part, task, centres), demos.obs))
    y = torch.from_numpy(_in_parts(lambda part: encode_outputs(spec, part, task), demos.actions))
    generator = torch.Generator().manual_seed(settings.seed)
    if init is not None:
        if init.spec.members > 1:
            raise ValueError("a committee's rule bases are trained one by one (model.member(i))")
        net = init.module()
    else:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(settings.seed)
            net = rule_base(n_inputs(spec), spec.hidden, n_outputs(spec), spec.layers)
    net = net.float()  # trained in float32 (twice as fast); the model keeps the weights in float64
    parameters = [*net.parameters(), gaps] if learn else list(net.parameters())
    optimiser = torch.optim.Adam(parameters, lr=settings.lr)
    batch = settings.batch_size or len(x)

    def forward(rows: Any) -> Any:
        if not learn:
            return net(x[rows])
        return net(torch_triangular(x[rows], centres_from(gaps)).reshape(len(x[rows]), -1))

    history = np.empty(settings.epochs)
    epochs = range(settings.epochs)
    if progress:
        from tqdm import tqdm

        epochs = tqdm(epochs, desc=f"train {spec.name}", unit="epoch", leave=False, miniters=100)
    for epoch in epochs:
        order = torch.randperm(len(x), generator=generator) if batch < len(x) else None
        total = 0.0
        for first in range(0, len(x), batch):
            rows = slice(first, first + batch) if order is None else order[first : first + batch]
            optimiser.zero_grad()
            loss = torch.mean((forward(rows) - y[rows]) ** 2)
            loss.backward()
            optimiser.step()
            total += loss.item() * (min(first + batch, len(x)) - first)
        history[epoch] = total / len(x)
        if on_epoch is not None:
            on_epoch(epoch + 1, float(np.sqrt(history[epoch])))
    with torch.no_grad():  # the error of the weights kept
        parts = range(0, len(x), PART)
        history[-1] = sum(torch.sum((forward(slice(i, i + PART)) - y[i : i + PART]) ** 2).item() for i in parts)
        history[-1] /= y.numel()
    history = np.sqrt(history)
    seconds = time.perf_counter() - start
    card = {
        "preset": spec.name,
        "samples": len(demos),
        "data": demos.settings,
        "data_sha256": demos_digest(demos),
        "seed": settings.seed,
        "epochs": settings.epochs,
        "lr": settings.lr,
        "batch_size": settings.batch_size,
        "final_rms": float(history[-1]),
        "versions": versions(),
    }
    model = NeuroFuzzyController.from_module(spec, net, task, card)
    if learn:
        card["learned_centres"] = True
        model = model.with_(input_centres=centres_from(gaps).detach().numpy().copy(), card=card)
    elif init is not None and init.input_centres is not None:
        model = model.with_(input_centres=init.input_centres)
    return model, TrainReport(history, seconds)


def _in_parts(encode: Callable[[np.ndarray], np.ndarray], values: np.ndarray) -> np.ndarray:
    """``encode(values)`` as float32, computed ``PART`` rows at a time (a bounded peak memory)."""
    starts = range(0, max(len(values), 1), PART)
    return np.concatenate([encode(values[i : i + PART]).astype(np.float32) for i in starts])


def centres_from(log_gaps: Any) -> Any:
    """Increasing centres from 0 to 1 whose gaps are the softmax of ``log_gaps`` (7, n-1)."""
    import torch

    gaps = torch.softmax(log_gaps, dim=1)
    return torch.cat([torch.zeros_like(gaps[:, :1]), torch.cumsum(gaps, dim=1)], dim=1)


def torch_triangular(u: Any, centres: Any) -> Any:
    """:func:`nfarm.fuzzy.triangular` in PyTorch, differentiable in the centres; u (b, d) in [0, 1]."""
    import torch

    x = u[..., None]
    left = torch.cat([centres[:, :1] - 1.0, centres[:, :-1]], dim=1)
    right = torch.cat([centres[:, 1:], centres[:, -1:] + 1.0], dim=1)
    rise = (x - left) / (centres - left)
    fall = (right - x) / (right - centres)
    rise = torch.cat([torch.ones_like(rise[..., :1]), rise[..., 1:]], dim=-1)
    fall = torch.cat([fall[..., :-1], torch.ones_like(fall[..., -1:])], dim=-1)
    return torch.clamp(torch.minimum(rise, fall), 0.0, 1.0)


def demos_digest(demos: Demonstrations) -> str:
    """SHA-256 of a dataset's arrays: which data trained a model."""
    h = hashlib.sha256()
    for array in (demos.obs, demos.actions, demos.episode):
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()


def versions() -> dict[str, str]:
    import platform

    import numpy
    import scipy
    import torch

    from nfarm import __version__

    return {
        "nfarm": __version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "torch": torch.__version__,
    }
