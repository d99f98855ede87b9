"""The model file: a :class:`NeuroFuzzyController` as ``.npz`` arrays (the weights, the learned
input sets) plus a JSON record (the spec, the task, the card, the heuristics, the margin, the
sensor filter). Reading it never unpickles anything, and every defect is an :class:`InputError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.fuzzy import FuzzySpec
from nfarm.control.network import RuleNetwork
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.errors import InputError
from nfarm.world.files import read_npz, short, write_npz
from nfarm.world.task import KELLY1996, TASKS, Task

FORMAT = "nfarm-model-1"
WEIGHTS = ("w1", "b1", "w2", "b2")
DEEP_WEIGHTS = ("wh", "bh")  # the hidden layers after the first; files of one-layer rule bases may lack them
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


def save_model(model: NeuroFuzzyController, path: str | os.PathLike) -> Path:
    """Write the model as ``.npz`` (arrays only) atomically."""
    network = model.network
    meta = {
        "format": FORMAT,
        "spec": {key: getattr(network.spec, key) for key in SPEC_FIELDS},
        "task": model.task.name,
        "card": model.card,
        "heuristics": list(model.heuristics),
        "margin": model.margin,
        "sensor_filter": model.sensor_filter,
    }
    arrays = {k: getattr(network, k) for k in (*WEIGHTS, *DEEP_WEIGHTS)}
    if network.input_centres is not None:
        arrays["input_centres"] = network.input_centres
    return write_npz(path, arrays, meta)


def load_model(path: str | os.PathLike, task: Task = KELLY1996) -> NeuroFuzzyController:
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
        network = RuleNetwork(
            spec,
            *(np.asarray(arrays[k], dtype=float) for k in WEIGHTS),
            input_centres=arrays.get("input_centres"),
            **{k: np.asarray(arrays[k], dtype=float) for k in DEEP_WEIGHTS if k in arrays},
        )
        model = NeuroFuzzyController(
            network,
            task=trained,
            card=card,
            heuristics=tuple(heuristics),
            margin=meta.get("margin", LAYER_SETTINGS.margin),
            sensor_filter=meta.get("sensor_filter", False),
        )
    except (ValueError, TypeError) as exc:
        raise InputError(f"{path}: {_first_line(exc)}") from None
    _check_weights(network, path)
    return model


def _check_weights(network: RuleNetwork, path: str | os.PathLike) -> None:
    """Every weight of the shape the spec makes, finite, and a committee's members kept apart."""
    spec = network.spec
    hidden, outputs, deep = spec.hidden * spec.members, network.n_outputs * spec.members, spec.layers - 1
    expected = {
        "w1": (hidden, network.n_inputs),
        "b1": (hidden,),
        "wh": (deep, hidden, hidden),
        "bh": (deep, hidden),
        "w2": (outputs, hidden),
        "b2": (outputs,),
    }
    for k, shape in expected.items():
        value = getattr(network, k)
        if value.shape != shape:
            raise InputError(f"{path}: weight {k} has shape {value.shape}, expected {shape}")
        if not np.all(np.isfinite(value)):
            raise InputError(f"{path}: weight {k} holds NaN or infinity")
    crossed = network.crossed_links()
    if "w2" in crossed:
        raise InputError(f"{path}: weight w2 links one committee member's hidden nodes to another's outputs")
    if "wh" in crossed:
        raise InputError(f"{path}: weight wh links one committee member's hidden nodes to another's")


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


def _first_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0][:200]
