"""Fitting a controller to a dataset: backpropagation on the output memberships' RMS error."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfarm.control.fuzzy import FuzzySpec, input_normalizer
from nfarm.control.network import RuleNetwork, committee, encode_inputs, encode_outputs, n_inputs, n_outputs, rule_base
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.learning.demos import Demonstrations
from nfarm.world.task import KELLY1996, Task

DEFAULT_EPOCHS = 2000
DEFAULT_LR = 0.01
TRAIN_THREADS = 1  # PyTorch threads while fitting
PART = 65_536  # rows encoded, or scored, at a time


@dataclass(frozen=True)
class TrainSettings:
    """How a rule base is fitted: full-batch Adam on the mean squared membership error."""

    epochs: int = DEFAULT_EPOCHS
    """Training epochs: passes over the data."""
    lr: float = DEFAULT_LR
    """Adam's learning rate."""
    seed: int = 0
    """Seed of the network's initialisation and of the minibatches' order (a committee's members take seed,
    seed + 1, ...)."""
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


def train_preset(
    spec: FuzzySpec,
    demos: Demonstrations,
    settings: TrainSettings = TrainSettings(),
    *,
    task: Task = KELLY1996,
    init: NeuroFuzzyController | None = None,
    progress: bool = False,
    on_epoch: Callable[[int, float], None] | None = None,
) -> tuple[NeuroFuzzyController, TrainReport]:
    """Train ``spec``'s rule base (a preset's, as ``nfarm train-preset``; any :class:`FuzzySpec`) on ``demos``;
    returns the controller and its training curve.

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
            train_preset(
                single, demos, dataclasses.replace(settings, seed=settings.seed + i), task=task, progress=progress
            )
            for i in range(spec.members)
        ]
        first = trained[0][0]
        joined = committee([m.network for m, _ in trained])
        model = first.with_(network=joined, card={**first.card, "members": spec.members})
        history = np.mean([r.rms_history for _, r in trained], axis=0)
        return model, TrainReport(history, sum(r.seconds for _, r in trained))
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
    start = time.perf_counter()
    data = _Data.of(spec, demos, settings, task, init)
    net = _start_net(spec, settings, init)
    history = _descend(net, data, settings, _epochs(spec, settings, progress), on_epoch)
    history[-1] = _mean_squared_error(net, data)  # the error of the weights kept
    history = np.sqrt(history)
    seconds = time.perf_counter() - start
    return _model(spec, demos, settings, task, init, net, data, float(history[-1])), TrainReport(history, seconds)


@dataclass(frozen=True)
class _Data:
    """The training pairs as tensors: network inputs ``x`` (or, learning the centres, normalised inputs) and targets."""

    x: Any
    y: Any
    gaps: Any = None
    """The input centres' log gaps, learned (a torch Parameter); None: ``x`` is fuzzified already."""

    @classmethod
    def of(
        cls,
        spec: FuzzySpec,
        demos: Demonstrations,
        settings: TrainSettings,
        task: Task,
        init: NeuroFuzzyController | None,
    ) -> _Data:
        import torch

        y = torch.from_numpy(_in_parts(lambda part: encode_outputs(spec, part, task), demos.actions))
        if not (settings.learn_centres and spec.fuzzy):
            centres = init.input_centres if init is not None else None
            return cls(torch.from_numpy(_in_parts(lambda part: encode_inputs(spec, part, task, centres), demos.obs)), y)
        # fuzzify inside the graph, so gradients reach the centres
        x = torch.from_numpy(input_normalizer(task).transform(demos.obs)).float()
        start = init.input_centres if init is not None and init.input_centres is not None else spec.input_centres()
        return cls(x, y, torch.nn.Parameter(torch.from_numpy(np.log(np.diff(start, axis=1))).float()))

    def predict(self, net: Any, rows: Any) -> Any:
        """The network's output memberships for ``rows`` of the data."""
        if self.gaps is None:
            return net(self.x[rows])
        x = self.x[rows]
        return net(torch_triangular(x, centres_from(self.gaps)).reshape(len(x), -1))


def _start_net(spec: FuzzySpec, settings: TrainSettings, init: NeuroFuzzyController | None) -> Any:
    """The rule base to train, in float32: ``init``'s weights, else a seeded random initialisation."""
    import torch

    if init is not None:
        if init.spec.members > 1:
            raise ValueError("a committee's rule bases are trained one by one (model.network.member(i))")
        net = init.network.module()
    else:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(settings.seed)
            net = rule_base(n_inputs(spec), spec.hidden, n_outputs(spec), spec.layers)
    return net.float()  # trained in float32 (twice as fast); the model keeps the weights in float64


def _epochs(spec: FuzzySpec, settings: TrainSettings, progress: bool) -> Iterable[int]:
    epochs = range(settings.epochs)
    if not progress:
        return epochs
    from tqdm import tqdm

    return tqdm(epochs, desc=f"train {spec.name}", unit="epoch", leave=False, miniters=100)


def _descend(
    net: Any,
    data: _Data,
    settings: TrainSettings,
    epochs: Iterable[int],
    on_epoch: Callable[[int, float], None] | None,
) -> np.ndarray:
    """Adam on the mean squared error; returns each epoch's mean over its batches, of shape (epochs,)."""
    import torch

    generator = torch.Generator().manual_seed(settings.seed)
    parameters = [*net.parameters(), *([] if data.gaps is None else [data.gaps])]
    optimiser = torch.optim.Adam(parameters, lr=settings.lr)
    n = len(data.x)
    batch = settings.batch_size or n
    history = np.empty(settings.epochs)
    for epoch in epochs:
        order = torch.randperm(n, generator=generator) if batch < n else None
        total = 0.0
        for first in range(0, n, batch):
            rows = slice(first, first + batch) if order is None else order[first : first + batch]
            optimiser.zero_grad()
            loss = torch.mean((data.predict(net, rows) - data.y[rows]) ** 2)
            loss.backward()
            optimiser.step()
            total += loss.item() * (min(first + batch, n) - first)
        history[epoch] = total / n
        if on_epoch is not None:
            on_epoch(epoch + 1, float(np.sqrt(history[epoch])))
    return history


def _mean_squared_error(net: Any, data: _Data) -> float:
    """The mean squared membership error of ``net`` on all the data, scored ``PART`` rows at a time."""
    import torch

    with torch.no_grad():
        parts = range(0, len(data.x), PART)
        total = sum(
            torch.sum((data.predict(net, slice(i, i + PART)) - data.y[i : i + PART]) ** 2).item() for i in parts
        )
    return total / data.y.numel()


def _model(
    spec: FuzzySpec,
    demos: Demonstrations,
    settings: TrainSettings,
    task: Task,
    init: NeuroFuzzyController | None,
    net: Any,
    data: _Data,
    final_rms: float,
) -> NeuroFuzzyController:
    """The trained controller, with its card and its input centres (learned, or ``init``'s)."""
    card = {
        "preset": spec.name,
        "samples": len(demos),
        "data": demos.settings,
        "data_sha256": demos_digest(demos),
        "seed": settings.seed,
        "epochs": settings.epochs,
        "lr": settings.lr,
        "batch_size": settings.batch_size,
        "final_rms": final_rms,
        "versions": versions(),
    }
    if data.gaps is not None:
        card["learned_centres"] = True
        centres = centres_from(data.gaps).detach().numpy().copy()
    else:
        centres = init.input_centres if init is not None else None
    return NeuroFuzzyController(RuleNetwork.from_module(spec, net, centres), task, card)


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
    """:func:`nfarm.control.fuzzy.triangular` in PyTorch, differentiable in the centres; u (b, d) in [0, 1]."""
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
