"""ONNX export of a whole controller: normalisation, fuzzification, rule base,
defuzzification, clipping and the model's heuristics, as one graph (n, 7) -> (n, 3);
with ``escape``, (obs (n, 7), memory (n, 3)) -> (dtheta (n, 3), next_memory (n, 3)), every
driver computed for every row and each row's taken.

The graph is a PyTorch re-statement of :meth:`NeuroFuzzyController.act` (of ``nfarm.control.fuzzy``
and of the safety layers' row kernels in ``nfarm.control.realtime``; its geometry is
``nfarm.world.task``'s array functions on torch): every branch the NumPy code takes row by row is
computed for all rows and chosen with ``where``, and a layer that changes no row of a batch (the
goal out of ``approach``'s reach, every step safe, no reversal) is skipped by an ``If`` node, as the
kernels skip it row by row. It runs in
float64 but for the rule bases, which run in float32 as in :mod:`nfarm.control.realtime`, so ONNX
Runtime's output matches ``act`` to float32 rounding (the tests hold it to 1e-5).
PyTorch and onnxscript are needed to export; running the file needs only
``onnxruntime`` and NumPy.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.heuristics import MEMORY
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.errors import NfarmError
from nfarm.world.files import atomic_write
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996, Task

OPSET = 18
INPUT, OUTPUT = "obs", "dtheta"
MEMORY_IN, MEMORY_OUT = "memory", "next_memory"  # escape's memory, in and out, when the model has it


def export_onnx(model: NeuroFuzzyController, path: str | os.PathLike) -> Path:
    """Write ``model`` (with its heuristics) as an ONNX graph, atomically; returns the path. With
    ``escape`` the graph also takes and returns each run's memory: (obs, memory) -> (dtheta,
    next_memory), as ``act_with_memory``."""
    try:
        import onnx
        import torch
    except ImportError as exc:
        raise NfarmError(f"{exc.name} is missing: ONNX export needs pip install 'nfarm[onnx]'") from None
    graph = controller_module(model)
    batch = torch.export.Dim("n", min=1)
    example, inputs, outputs = (torch.zeros((4, 7), dtype=torch.float64),), [INPUT], [OUTPUT]
    if "escape" in model.heuristics:
        example += (torch.zeros((4, len(MEMORY)), dtype=torch.float64),)
        inputs, outputs = [INPUT, MEMORY_IN], [OUTPUT, MEMORY_OUT]
    try:
        with _quiet_exporter():
            program = torch.onnx.export(
                graph,
                example,
                dynamo=True,
                input_names=inputs,
                output_names=outputs,
                dynamic_shapes=tuple({0: batch} for _ in example),
                opset_version=OPSET,
                optimize=True,
                verbose=False,
            )
    except ImportError as exc:
        raise NfarmError(f"{exc.name} is missing: ONNX export needs pip install 'nfarm[onnx]'") from None
    proto = program.model_proto
    proto.doc_string = f"nfarm controller {model.name}: {', '.join(inputs)} -> {', '.join(outputs)}"
    onnx.helper.set_model_props(proto, onnx_metadata(model))
    onnx.checker.check_model(proto)
    return atomic_write(path, lambda f: f.write(proto.SerializeToString()), mode="wb")


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporter's notes on optional packages (torchvision) and its deprecation warnings."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def onnx_metadata(model: NeuroFuzzyController) -> dict[str, str]:
    """What the ONNX file says about itself (``metadata_props``)."""
    from nfarm import __version__

    return {
        "nfarm_version": __version__,
        "preset": model.spec.name,
        "heuristics": ",".join(model.heuristics) or "none",
        "margin": repr(model.margin),
        "task": model.task.name,
        "inputs": "theta1, theta2, theta3, xo - xe, yo - ye, xg - xe, yg - ye",
        "outputs": "dtheta1, dtheta2, dtheta3 [rad], each within +-max_step",
        "card": json.dumps(model.card, sort_keys=True),
        **(
            {
                "memory": f"one row per run: {', '.join(MEMORY)}; a run starts at (inf, 0, 0) and passes "
                f"{MEMORY_OUT} back as {MEMORY_IN} at its next step"
            }
            if "escape" in model.heuristics
            else {}
        ),
        **(
            {
                "sensor_filter": "not in this graph: in nfarm the model filters its sensors over each run "
                "(nfarm.world.noise.SensorFilter); filter the observations before they reach it"
            }
            if model.sensor_filter
            else {}
        ),
    }


def controller_module(model: NeuroFuzzyController) -> Any:
    """``model.act`` as a ``torch.nn.Module`` on float64 tensors (n, 7) -> (n, 3); with ``escape``,
    ``model.act_with_memory``: (obs (n, 7), memory (n, 3)) -> (dtheta (n, 3), memory (n, 3))."""
    from nfarm.control.export_graph import Controller

    return Controller(model).eval()


def check_onnx(model: NeuroFuzzyController, path: str | os.PathLike, n: int = 1000, *, seed: int = 0) -> float:
    """Largest |ONNX Runtime - model.act| over ``n`` random observations [rad]; with ``escape``,
    against ``act_with_memory`` with random memories (every driver), the memories included."""
    try:
        import onnxruntime
    except ImportError:
        raise NfarmError("onnxruntime is missing: checking the export needs pip install 'nfarm[onnx]'") from None
    model = model.with_(sensor_filter=False)  # the graph holds the controller, not its sensor filter
    rng = np.random.default_rng(seed)
    obs = random_observations(n, rng=rng, task=model.task)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    if "escape" not in model.heuristics:
        (dtheta,) = session.run([OUTPUT], {INPUT: obs})
        return float(np.max(np.abs(dtheta - model.act(obs)))) if n else 0.0
    memory = random_memories(n, len(model.drivers), rng=rng)
    dtheta, after = session.run([OUTPUT, MEMORY_OUT], {INPUT: obs, MEMORY_IN: memory})
    expected, expected_after = model.act_with_memory(obs, memory)
    return float(max(np.max(np.abs(dtheta - expected)), np.max(np.abs(after - expected_after)))) if n else 0.0


def random_memories(n: int, drivers: int, *, rng: np.random.Generator) -> np.ndarray:
    """escape's memories (n, 3): closest distances so far (a tenth of them not yet set), decisions
    since, drivers, some of them about to hand over."""
    best = np.where(rng.random(n) < 0.1, np.inf, rng.uniform(0.0, 3.0, n))
    since = rng.integers(0, LAYER_SETTINGS.stuck_steps + 1, n).astype(float)
    return np.column_stack([best, since, rng.integers(0, drivers, n).astype(float)])


def random_observations(n: int, *, rng: np.random.Generator, task: Task = KELLY1996) -> np.ndarray:
    """Observations (n, 7) of random scenarios at random configurations within the limits,
    half of them with the obstacle moved next to the arm and a quarter with the goal moved
    near the end-effector, where the heuristics act."""
    scenarios = sample_scenarios(n, rng=rng, task=task)
    theta = rng.uniform(task.qlim[:, 0], task.qlim[:, 1], (n, 3))
    points = task.fkine_all(theta)
    link = rng.integers(0, 3, n)
    along = rng.uniform(0, 1, (n, 1))
    on_arm = points[np.arange(n), link] + along * (points[np.arange(n), link + 1] - points[np.arange(n), link])
    angle = rng.uniform(0, 2 * np.pi, n)
    offset = (task.obstacle_radius + rng.uniform(0.0, 0.1, n))[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    near = rng.uniform(size=n) < 0.5
    obstacle = np.where(near[:, None], on_arm + offset, scenarios.obstacle)
    close = rng.uniform(size=n) < 0.25
    goal = np.where(close[:, None], points[:, 3] + rng.uniform(-0.2, 0.2, (n, 2)), scenarios.goal)
    return task.observe(theta, obstacle, goal)
