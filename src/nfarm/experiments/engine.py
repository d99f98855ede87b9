"""Experiment grids: presets x sample counts x recipes x seeds, on local processes or on Ray.

A study spec (TOML, :func:`load_spec`) names the axes, the training and
evaluation settings and the figures. Every cell of the grid trains one
controller and evaluates it; a cell is a pure function of its settings and
seed, so the numbers are the same whatever the backend, the worker count or
the order. Each finished cell is written atomically as its own file under
``DIR/cells/``, so a rerun skips it; a cell that fails is recorded with its
error and retried on the next run, without stopping the others. A spec that
keeps its models also writes each cell's model (its evaluation in its card)
under ``DIR/models/`` and its first seed's runs under ``DIR/trajectories/``, as
``nfarm reproduce`` does: its controllers are this grid (``studies/paper.toml``).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import platform
import time
import tomllib
import traceback
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.fuzzy import PRESETS, FuzzySpec, preset
from nfarm.errors import InputError, NfarmError
from nfarm.learning.teachers import DEFAULT_TEACHER, TEACHERS
from nfarm.running.parallel import process_map_unordered
from nfarm.world.files import atomic_write, read_json, write_json
from nfarm.world.scenarios import EVALUATION_SCENARIOS, EVALUATION_SEED
from nfarm.world.task import KELLY1996, OUTCOMES, TASKS

RECIPES = ("plain", "heuristics", "learned", "dagger")
"""plain: the paper's training; heuristics: the same model run with all the heuristics;
learned: input centres trained with the network (ANFIS); dagger: the flagship's recipe."""
AXES = ("preset", "recipe", "samples", "seed")
METRICS = ("success", "collision", "joint_limit", "timeout", "success_solvable", "final_rms")
FIGURE_KINDS = ("lines", "outcomes")
CSV_COLUMNS = (
    "cell",
    *AXES,
    "demo_seed",
    "status",
    "error",
    "n",
    "n_solvable",
    *METRICS,
    "expert_labels",
    "decisions",
)
"""results.csv holds only what the settings and seed fix; timings and hosts are in timings.csv."""


@dataclass(frozen=True)
class Figure:
    file: str
    kind: str = "lines"
    """lines: metrics against one axis, one line per combination of the other varying axes;
    outcomes: the four outcome rates of every group of cells."""
    x: str = "samples"
    y: tuple[str, ...] = ("success",)
    log_x: bool = False


@dataclass(frozen=True)
class StudySpec:
    """One study: the grid's axes and everything else that fixes its numbers."""

    name: str
    presets: tuple[str, ...]
    samples: tuple[int, ...]
    recipes: tuple[str, ...] = ("plain",)
    seeds: tuple[int, ...] = (0,)
    demo_seed: int | None = None
    """Seed of the demonstration set; None: each cell's own seed."""
    train: dict[str, Any] = field(default_factory=dict)
    """TrainSettings fields (epochs, lr, batch_size) for every recipe but dagger."""
    dagger: dict[str, Any] = field(default_factory=dict)
    """DaggerSettings fields (iterations, scenarios_per_iteration, ...) for the dagger recipe."""
    n_scenarios: int = EVALUATION_SCENARIOS
    scenario_seed: int = EVALUATION_SEED
    figures: tuple[Figure, ...] = ()
    description: str = ""
    task: str = KELLY1996.name
    """The task (:data:`nfarm.world.task.TASKS`) the cells learn and are evaluated in."""
    teacher: str = DEFAULT_TEACHER
    """Whose runs are the demonstrations (:data:`nfarm.learning.teachers.TEACHERS`; not the dagger recipe's)."""
    noise: tuple[float, float] | None = None
    """Sensor noise (sigma_theta [rad], sigma_p [m]) of the evaluations; None: exact sensors."""
    noise_seed: int = 0
    keep_models: bool = False
    """Keep each cell's model in models/ and its first seed's runs in trajectories/."""

    @property
    def max_samples(self) -> int:
        """Each demonstration set is recorded this large; a cell trains on its first ``samples``."""
        return max(self.samples)

    def cells(self) -> list[Cell]:
        return [Cell(p, r, n, s) for p in self.presets for r in self.recipes for n in self.samples for s in self.seeds]

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "figures": [asdict(f) for f in self.figures]}

    def sensors(self) -> dict[str, Any]:
        """``evaluate``'s sensor options: the noise and its seed."""
        from nfarm.world.noise import Noise

        return {"noise": None if self.noise is None else Noise(*self.noise), "noise_seed": self.noise_seed}

    def drawn(self) -> dict[str, Any]:
        """The evaluation scenarios as a model's card records them: their seed, number and sensor noise."""
        noise = {} if self.noise is None else {"noise": list(self.noise), "noise_seed": self.noise_seed}
        return {"seed": self.scenario_seed, "n": self.n_scenarios, **noise}

    def model_name(self, cell: Cell) -> str:
        """A kept model's name: the preset, the recipe and sample count where the grid has several, then the
        seed but for the first's (its runs are kept under the name without the seed)."""
        parts = [cell.preset, *[cell.recipe] * (len(self.recipes) > 1), *[f"n{cell.samples}"] * (len(self.samples) > 1)]
        return "-".join(parts) + ("" if cell.seed == self.seeds[0] else f"-seed{cell.seed}")


WORLD_DEFAULTS = {"task": KELLY1996.name, "teacher": DEFAULT_TEACHER, "noise": None, "noise_seed": 0}
"""Settings a cell's key holds only where they differ from these, so a key stays what it was before they existed."""


@dataclass(frozen=True)
class Cell:
    preset: str
    recipe: str
    samples: int
    seed: int

    def settings(self, spec: StudySpec) -> dict[str, Any]:
        """Everything that fixes this cell's numbers.

        DAgger records its own demonstrations from the cell's seed, as ``nfarm train-flagship`` does.
        """
        dagger = self.recipe == "dagger"
        world = {k: getattr(spec, k) for k, default in WORLD_DEFAULTS.items() if getattr(spec, k) != default}
        return {
            **asdict(self),
            "demo_seed": self.seed if dagger or spec.demo_seed is None else spec.demo_seed,
            "demo_samples": self.samples if dagger else spec.max_samples,
            "train": spec.dagger if self.recipe == "dagger" else spec.train,
            "n_scenarios": spec.n_scenarios,
            "scenario_seed": spec.scenario_seed,
            **{k: list(v) if isinstance(v, tuple) else v for k, v in world.items()},
        }

    def key(self, spec: StudySpec) -> str:
        """A readable, stable file name: the axes plus a digest of every setting."""
        return f"{self.preset}-{self.recipe}-n{self.samples}-s{self.seed}-{_digest(self.settings(spec))}"


def _digest(settings: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]


def checkpoint(out: Path, name: str, settings: dict[str, Any]) -> Path:
    """The record of a finished piece of a run in ``out`` (a cell, or a driver's own step such as
    ``nfarm reproduce``'s demonstrations): cells/NAME-DIGEST.json, DIGEST of every setting that fixes it."""
    return out / "cells" / f"{name}-{_digest(settings)}.json"


def finished(path: Path) -> dict[str, Any] | None:
    """A piece's saved record if it finished; failed, damaged or missing pieces are made again."""
    if not path.exists():
        return None
    try:
        row = read_json(path)
    except InputError:
        return None
    return row if isinstance(row, dict) and row.get("status") == "ok" else None


# --- the spec file -------------------------------------------------------------------------------------------------


def load_spec(path: str | Path) -> StudySpec:
    """Read and validate a study spec; every defect is one InputError naming the file and key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the spec ({type(exc).__name__})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None
    return spec_from_dict(data, where=str(path), default_name=path.stem)


def _grid(grid: dict[str, Any], fail: Any) -> dict[str, Any]:
    """``[grid]``: the presets, sample counts, recipes and seeds, as StudySpec fields."""
    _known(grid, {"presets", "samples", "recipes", "seeds"}, "[grid]", fail)
    presets = _list(grid, "presets", str, "[grid]", fail, required=True)
    for name in presets:
        if name != "flagship" and name not in PRESETS:
            raise fail("[grid] presets", f"unknown preset {name!r}; choose from {', '.join([*PRESETS, 'flagship'])}")
    samples = _list(grid, "samples", int, "[grid]", fail, required=True)
    if min(samples) < 1:
        raise fail("[grid] samples", "sample counts must be at least 1")
    recipes = _list(grid, "recipes", str, "[grid]", fail) or ("plain",)
    for name in recipes:
        if name not in RECIPES:
            raise fail("[grid] recipes", f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    if "flagship" in presets and set(recipes) != {"dagger"}:
        raise fail("[grid] presets", "the flagship preset is trained only with the dagger recipe")
    seeds = _list(grid, "seeds", int, "[grid]", fail) or (0,)
    return {"presets": presets, "samples": samples, "recipes": recipes, "seeds": seeds}


def _data(table: dict[str, Any], fail: Any) -> dict[str, Any]:
    """``[data]``: the demonstration set's seed (or None) and its teacher, as StudySpec fields."""
    _known(table, {"demo_seed", "teacher"}, "[data]", fail)
    demo_seed = table.get("demo_seed")
    if demo_seed is not None and not _is(demo_seed, int):
        raise fail("[data] demo_seed", f"must be an integer, got {demo_seed!r}")
    teacher = table.get("teacher", DEFAULT_TEACHER)
    if teacher not in TEACHERS:
        raise fail("[data] teacher", f"unknown teacher {teacher!r}; choose from {', '.join(TEACHERS)}")
    return {"demo_seed": demo_seed, "teacher": teacher}


def _training(data: dict[str, Any], fail: Any) -> dict[str, Any]:
    """``[train]`` and ``[dagger]``, checked against TrainSettings and DaggerSettings, as StudySpec fields."""
    from nfarm.learning.dagger import DaggerSettings
    from nfarm.learning.train import TrainSettings

    train = _settings(TrainSettings, _table(data, "train", fail), {"seed", "learn_centres"}, "[train]", fail)
    dagger = _settings(
        DaggerSettings, _table(data, "dagger", fail), {"spec", "initial_samples", "seed", "workers"}, "[dagger]", fail
    )
    return {"train": train, "dagger": dagger}


def _evaluation(evaluation: dict[str, Any], fail: Any) -> dict[str, Any]:
    """``[evaluation]``: the number of scenarios, their seed and the sensor noise, as StudySpec fields."""
    _known(evaluation, {"scenarios", "scenario_seed", "noise", "noise_seed"}, "[evaluation]", fail)
    n_scenarios = evaluation.get("scenarios", EVALUATION_SCENARIOS)
    if not _is(n_scenarios, int) or n_scenarios < 1:
        raise fail("[evaluation] scenarios", f"must be a positive integer, got {n_scenarios!r}")
    for key in ("scenario_seed", "noise_seed"):
        if not _is(evaluation.get(key, 0), int):
            raise fail(f"[evaluation] {key}", f"must be an integer, got {evaluation[key]!r}")
    noise = evaluation.get("noise")
    if noise is not None and not (
        isinstance(noise, list) and len(noise) == 2 and all(_is(x, float) and x >= 0 for x in noise)
    ):
        raise fail("[evaluation] noise", f"must be [sigma_theta, sigma_p], two numbers >= 0, got {noise!r}")
    return {
        "n_scenarios": n_scenarios,
        "scenario_seed": evaluation.get("scenario_seed", EVALUATION_SEED),
        "noise": None if noise is None else (float(noise[0]), float(noise[1])),
        "noise_seed": evaluation.get("noise_seed", 0),
    }


def _figure_tables(data: dict[str, Any], fail: Any) -> list[dict[str, Any]]:
    """``[[figures]]`` as a list of tables; :func:`_figure` checks each one."""
    figures = data.get("figures", [])
    if not isinstance(figures, list) or not all(isinstance(f, dict) for f in figures):
        raise fail("[[figures]]", "must be an array of tables")
    return figures


def _top(data: dict[str, Any], default_name: str, fail: Any) -> dict[str, Any]:
    """The study's ``name`` (``default_name`` when absent), ``description``, ``task`` and ``keep_models``."""
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_." for c in name):
        raise fail("name", f"must be a non-empty name of letters, digits, '-', '_' or '.', got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise fail("description", "must be a string")
    task = data.get("task", KELLY1996.name)
    if task not in TASKS:
        raise fail("task", f"unknown task {task!r}; choose from {', '.join(TASKS)}")
    keep_models = data.get("keep_models", False)
    if not isinstance(keep_models, bool):
        raise fail("keep_models", "must be true or false")
    return {"name": name, "description": description, "task": task, "keep_models": keep_models}


def spec_from_dict(data: dict[str, Any], *, where: str = "spec", default_name: str = "study") -> StudySpec:
    """A StudySpec from the parsed TOML tables (see ``studies/*.toml``)."""

    def fail(key: str, message: str) -> InputError:
        return InputError(f"{where}: {key}: {message}")

    tables = {"grid", "data", "train", "dagger", "evaluation", "figures"}
    _known(data, {"name", "description", "task", "keep_models", *tables}, "", fail)
    grid = _grid(_table(data, "grid", fail, required=True), fail)
    demos = _data(_table(data, "data", fail), fail)
    training = _training(data, fail)
    figures = _figure_tables(data, fail)  # in this order, then StudySpec's arguments: the first defect is reported
    return StudySpec(
        **grid,
        **demos,
        **training,
        **_evaluation(_table(data, "evaluation", fail), fail),
        figures=tuple(_figure(f, k, fail) for k, f in enumerate(figures)),
        **_top(data, default_name, fail),
    )


def _is(value: Any, kind: type) -> bool:
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, kind) and not (kind is int and isinstance(value, bool))


def _known(table: dict[str, Any], keys: set[str], where: str, fail: Any) -> None:
    for key in table:
        if key not in keys:
            raise fail(f"{where} {key}".strip(), f"unknown key; expected one of {', '.join(sorted(keys))}")


def _table(data: dict[str, Any], key: str, fail: Any, required: bool = False) -> dict[str, Any]:
    if key not in data:
        if required:
            raise fail(f"[{key}]", "missing table")
        return {}
    if not isinstance(data[key], dict):
        raise fail(f"[{key}]", "must be a table")
    return data[key]


def _list(table: dict[str, Any], key: str, kind: type, where: str, fail: Any, required: bool = False) -> tuple:
    if key not in table:
        if required:
            raise fail(f"{where} {key}", "missing")
        return ()
    values = table[key]
    if not isinstance(values, list) or not values or not all(_is(v, kind) for v in values):
        raise fail(f"{where} {key}", f"must be a non-empty list of {kind.__name__}s, got {values!r}")
    if len(set(values)) != len(values):
        raise fail(f"{where} {key}", f"holds duplicates: {values!r}")
    return tuple(values)


def _settings(cls: type, table: dict[str, Any], excluded: set[str], where: str, fail: Any) -> dict[str, Any]:
    """Check ``table`` against the fields of the settings dataclass ``cls``: names, types and its own checks."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in excluded}
    _known(table, set(fields), where, fail)
    out: dict[str, Any] = {}
    for key, value in table.items():
        default = getattr(cls(), key)
        if isinstance(default, tuple):
            ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
            value = tuple(value) if ok else value
        elif default is None:  # optional integer (batch_size)
            ok = _is(value, int)
        else:
            ok = _is(value, type(default))
        if not ok:
            raise fail(f"{where} {key}", f"expected {type(default).__name__}, got {value!r}")
        out[key] = value
    try:
        cls(**out)
    except (ValueError, InputError) as exc:
        raise fail(where, str(exc)) from None
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def _figure(table: dict[str, Any], index: int, fail: Any) -> Figure:
    where = f"[[figures]] {index + 1}"
    _known(table, {f.name for f in dataclasses.fields(Figure)}, where, fail)
    file = table.get("file")
    if not isinstance(file, str) or not file.endswith(".png") or "/" in file or file.startswith("."):
        raise fail(f"{where} file", f"must be a PNG file name inside the study folder, got {file!r}")
    kind = table.get("kind", "lines")
    if kind not in FIGURE_KINDS:
        raise fail(f"{where} kind", f"must be one of {', '.join(FIGURE_KINDS)}, got {kind!r}")
    x = table.get("x", "samples")
    if x not in AXES or x == "seed":
        raise fail(f"{where} x", f"must be one of preset, recipe, samples, got {x!r}")
    y = table.get("y", ["success"])
    y = [y] if isinstance(y, str) else y
    if not isinstance(y, list) or not y or any(m not in METRICS for m in y):
        raise fail(f"{where} y", f"must be metrics among {', '.join(METRICS)}, got {y!r}")
    log_x = table.get("log_x", False)
    if not isinstance(log_x, bool):
        raise fail(f"{where} log_x", "must be true or false")
    return Figure(file, kind, x, tuple(y), log_x)


# --- one cell ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shared:
    """What the cells share, made once by the driver: each a pure function of the spec."""

    scenarios: Any
    """The evaluation scenarios (``[evaluation]``)."""
    solvable: np.ndarray
    """Which of them the expert solves, of shape (n_scenarios,)."""
    demos: dict[int, Any]
    """Demonstration set of ``max_samples`` per demonstration seed the cells use."""
    task: Any = KELLY1996
    """The spec's task."""


def prepare(spec: StudySpec, cells: list[Cell], out: Path, workers: int, progress: bool) -> Shared:
    """Scenarios, the expert's verdicts (cached) and the demonstration sets (kept in ``out``/demos/)."""
    from nfarm.learning.demos import Demonstrations
    from nfarm.running.evaluate import expert_verdicts
    from nfarm.world.scenarios import sample_scenarios
    from nfarm.world.task import task_named

    task = task_named(spec.task)
    scenarios = sample_scenarios(spec.n_scenarios, rng=np.random.default_rng(spec.scenario_seed), task=task)
    solvable, _ = expert_verdicts(scenarios, task=task, workers=workers, progress=progress)
    demos = {}
    teacher = "" if spec.teacher == DEFAULT_TEACHER else f"-{spec.teacher}"
    for seed in dict.fromkeys(c.settings(spec)["demo_seed"] for c in cells if c.recipe != "dagger"):
        path = out / "demos" / f"seed{seed}-{spec.max_samples}{teacher}.npz"
        try:
            demos[seed] = Demonstrations.load(path)
        except InputError:  # missing or damaged: record it again
            demos[seed] = demonstrations(spec.max_samples, seed, task, spec.teacher, workers, progress)
            demos[seed].save(path)
    return Shared(scenarios, solvable, demos, task)


def demonstrations(samples: int, seed: int, task: Any, teacher: str, workers: int, progress: bool) -> Any:
    """``samples`` moves under the paper's protocol, drawn with ``seed``: the expert's, or another teacher's."""
    from nfarm.learning.demos import make_demos

    if teacher != DEFAULT_TEACHER:
        return teacher_demos(teacher, samples, seed, task, workers, progress)
    return make_demos(samples, rng=np.random.default_rng(seed), task=task, workers=workers, progress=progress)


def teacher_demos(teacher: str, samples: int, seed: int, task: Any, workers: int = 1, progress: bool = False) -> Any:
    """The demonstrations of ``teacher`` (seeded with ``seed``), drawn as the expert's are: every move of its
    successful runs, as a person's recording holds the runs they brought to the goal (the studio's default).
    The settings record the teacher and the outcomes of every protocol run it made, the failed ones too."""
    from nfarm.learning.demos import Demonstrations, record_demos
    from nfarm.learning.teachers import make_teacher

    policy = make_teacher(teacher, task, seed=seed)
    rng = np.random.default_rng(seed)
    recording = record_demos(samples, rng=rng, expert=policy, task=task, workers=workers, progress=progress)
    demos = recording.demos
    record = {**demos.settings, "teacher": policy.name, "teacher_outcomes": recording.runs.counts()}
    return Demonstrations(demos.obs, demos.actions, demos.episode, record)


def _spec_of(name: str) -> FuzzySpec:
    if name == "flagship":
        from nfarm.learning.dagger import FLAGSHIP

        return FLAGSHIP
    return preset(name)


def run_cell(cell: Cell, spec: StudySpec, shared: Shared) -> tuple[dict[str, Any], Any, Any]:
    """Train and evaluate one cell with one torch thread: a pure function of its arguments. Its row, and with
    ``keep_models`` its model (its evaluation in its card) and, for the first seed, its runs (else None)."""
    import torch

    from nfarm.running.evaluate import evaluate

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        started = time.perf_counter()
        settings = cell.settings(spec)
        if cell.recipe == "dagger":
            model, expert_labels, resolved = _train_dagger(cell, spec, shared.task)
        else:
            model, resolved = _train_on_demos(cell, spec, shared.demos[settings["demo_seed"]], shared.task)
            expert_labels = 0
        if not math.isfinite(model.card["final_rms"]):
            raise ValueError("training diverged: the final RMS error is not finite")
        trained = time.perf_counter()
        result, runs = evaluate(model, shared.scenarios, shared.solvable, task=shared.task, **spec.sensors())
        row = {
            **_cell_row(cell, spec, settings, model, result, expert_labels, resolved),
            "train_seconds": trained - started,
            "eval_seconds": time.perf_counter() - trained,
            "host": platform.node(),
            "versions": _versions(),
        }
    finally:
        torch.set_num_threads(threads)
    if not spec.keep_models:
        return row, None, None
    from nfarm.learning.card import with_evaluation

    return row, with_evaluation(model, result, spec.drawn()), runs if cell.seed == spec.seeds[0] else None


def _train_dagger(cell: Cell, spec: StudySpec, task: Any) -> tuple[Any, int, dict[str, Any]]:
    """The dagger recipe: the model, the expert labels it asked for and its resolved settings."""
    from nfarm.learning.dagger import DaggerSettings, train_flagship

    dagger = DaggerSettings(
        **_tuples(spec.dagger),
        spec=_spec_of(cell.preset),
        initial_samples=cell.samples,
        seed=cell.seed,
        workers=1,
    )
    model, report = train_flagship(dagger, task=task)
    return model, report.expert_labels, {**asdict(dagger), "spec": asdict(dagger.spec)}


def _train_on_demos(cell: Cell, spec: StudySpec, demos: Any, task: Any) -> tuple[Any, dict[str, Any]]:
    """The other recipes: fit on the first ``cell.samples`` demonstrations; the model and its resolved settings."""
    from nfarm.learning.demos import Demonstrations
    from nfarm.learning.train import TrainSettings, train_preset

    subset = Demonstrations(
        demos.obs[: cell.samples], demos.actions[: cell.samples], demos.episode[: cell.samples], demos.settings
    )
    train = TrainSettings(**spec.train, seed=cell.seed, learn_centres=cell.recipe == "learned")
    model, _ = train_preset(_spec_of(cell.preset), subset, train, task=task)
    if cell.recipe == "heuristics":
        from nfarm.control.heuristics import HEURISTICS

        model = model.with_(heuristics=HEURISTICS)
    return model, asdict(train)


def _cell_row(
    cell: Cell,
    spec: StudySpec,
    settings: dict[str, Any],
    model: Any,
    result: Any,
    expert_labels: int,
    resolved: dict[str, Any],
) -> dict[str, Any]:
    """A finished cell's row, up to its timings: the settings fix every value in it."""
    return {
        "cell": cell.key(spec),
        **asdict(cell),
        "demo_seed": settings["demo_seed"],
        "status": "ok",
        "error": "",
        "n": result.n,
        "n_solvable": result.n_solvable,
        **{o: result.counts[o] / result.n for o in OUTCOMES},
        "success_solvable": result.rates(solvable=True)["success"]["rate"],
        "final_rms": float(model.card["final_rms"]),
        "expert_labels": expert_labels,
        "decisions": result.steps,
        "counts": result.counts,
        "solvable_counts": result.solvable_counts,
        "settings": {**settings, "resolved": resolved},
    }


def _versions() -> dict[str, str]:
    """The library versions and Python that a result records."""
    from nfarm.learning.train import versions

    return {**versions(), "python": platform.python_version()}


def _tuples(table: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}


def guarded_cell(cell: Cell, spec: StudySpec, shared: Shared) -> tuple[dict[str, Any], Any, Any]:
    """:func:`run_cell`, with any exception turned into a failed row that carries the error."""
    started = time.perf_counter()
    try:
        return run_cell(cell, spec, shared)
    except Exception as exc:  # a failing cell is reported, the others go on
        message = " ".join(str(exc).split()) or type(exc).__name__
        row = {
            "cell": cell.key(spec),
            **asdict(cell),
            "demo_seed": cell.settings(spec)["demo_seed"],
            "status": "failed",
            "error": f"{type(exc).__name__}: {message}",
            "traceback": traceback.format_exc(),
            "settings": cell.settings(spec),
            "train_seconds": time.perf_counter() - started,
            "eval_seconds": 0.0,
            "host": platform.node(),
        }
        return row, None, None


# --- running a study -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyResult:
    rows: list[dict[str, Any]]
    """One per cell, in grid order."""
    table: list[dict[str, Any]]
    """Mean and 95% t-interval over seeds of each metric, per (preset, recipe, samples)."""
    ran: int
    skipped: int
    seconds: float

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] != "ok"]


def run_study(spec: StudySpec, out: str | Path, **options: Any) -> StudyResult:
    """:func:`run_cells` (``options`` are its own), then write ``out``: results.csv, the table and the figures."""
    result = run_cells(spec, out, **options)
    write_outputs(spec, Path(out), result)
    return result


def run_cells(
    spec: StudySpec,
    out: str | Path,
    *,
    shared: Shared | None = None,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
) -> StudyResult:
    """Run every unfinished cell of ``spec``, each recorded in ``out``/cells/ (and its kept files written);
    ``shared``: what the cells share when the driver made it (it must be what the spec names), else prepared."""
    from nfarm.running.rollout import default_workers

    if backend not in ("local", "ray"):
        raise InputError(f"--backend must be local or ray, got {backend!r}")
    if address and backend != "ray":
        raise InputError("--address needs --backend ray")
    out = Path(out)
    started = time.perf_counter()
    workers = workers or default_workers()
    cells = spec.cells()
    done = {cell: row for cell in cells if (row := _finished_cell(out, spec, cell)) is not None}
    todo = [c for c in cells if c not in done]
    skipped = len(done)
    if todo:
        shared = shared or prepare(spec, todo, out, workers, progress)
        runner = _ray_rows if backend == "ray" else _local_rows
        for cell, (row, model, runs) in _with_progress(
            runner(todo, spec, shared, workers, address), todo, spec, skipped, workers, progress
        ):
            if model is not None:
                row["files"] = _keep(out, spec, cell, model, runs, shared.task)
            write_json(out / "cells" / f"{cell.key(spec)}.json", row, indent=2)  # last: its files are complete
            done[cell] = row
    rows = [done[c] for c in cells]
    return StudyResult(rows, aggregate(rows), len(todo), skipped, time.perf_counter() - started)


def _keep(out: Path, spec: StudySpec, cell: Cell, model: Any, runs: Any, task: Any) -> dict[str, str]:
    """A cell's kept model (and its first seed's runs) written; each file's path in ``out`` and its digest."""
    from nfarm.running.rollout import save_trajectories

    name = spec.model_name(cell)
    model.save(out / "models" / f"{name}.npz")
    files = [f"models/{name}.npz"]
    if runs is not None:  # the first seed's runs: written out, and drawn by nfarm reproduce's Figure 11
        save_trajectories(out / "trajectories" / f"{name}.json", runs, task)
        files.append(f"trajectories/{name}.json")
    return {file: _file_digest(out / file) for file in files}


def _file_digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def _finished_cell(out: Path, spec: StudySpec, cell: Cell) -> dict[str, Any] | None:
    """A cell's saved row if it finished and the files it kept are still the ones it wrote, else None."""
    row = finished(out / "cells" / f"{cell.key(spec)}.json")
    if row is None or (spec.keep_models and not isinstance(row.get("files"), dict)):
        return None
    files = row.get("files", {})
    return row if all(_file_digest(out / file) == digest for file, digest in files.items()) else None


def _with_progress(
    rows: Iterator[tuple[Cell, tuple]], todo: list[Cell], spec: StudySpec, skipped: int, workers: int, progress: bool
) -> Iterator[tuple[Cell, tuple]]:
    from tqdm import tqdm

    total = skipped + len(todo)
    bar = tqdm(total=total, initial=skipped, desc=f"study {spec.name}", unit="cell", disable=not progress)
    failed = 0
    bar.set_postfix(running=min(workers, len(todo)), failed=0, skipped=skipped)
    for finished_cells, (cell, outcome) in enumerate(rows, start=1):
        row = outcome[0]
        failed += row["status"] != "ok"
        if row["status"] != "ok":
            bar.write(f"cell {row['cell']} failed: {row['error']}")
        bar.update()
        bar.set_postfix(running=min(workers, len(todo) - finished_cells), failed=failed, skipped=skipped)
        yield cell, outcome
    bar.close()


def _local_rows(
    todo: list[Cell], spec: StudySpec, shared: Shared, workers: int, address: str | None
) -> Iterator[tuple[Cell, tuple]]:
    if workers <= 1 or len(todo) <= 1:
        for cell in todo:
            yield cell, guarded_cell(cell, spec, shared)
        return
    import torch  # noqa: F401  (imported once here, so the forked workers start with it)

    yield from process_map_unordered(partial(guarded_cell, spec=spec, shared=shared), todo, workers=workers)


def _ray_rows(
    todo: list[Cell], spec: StudySpec, shared: Shared, workers: int, address: str | None
) -> Iterator[tuple[Cell, tuple]]:
    """Cells as Ray tasks of one CPU each: a local instance of ``workers`` CPUs, or the cluster at ``address``."""
    try:
        import ray
    except ImportError:
        raise NfarmError("--backend ray needs Ray: pip install 'nfarm[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        options: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, **options)
    try:
        remote = ray.remote(num_cpus=1)(guarded_cell)
        shared_ref = ray.put(shared)
        spec_ref = ray.put(spec)
        pending = {remote.remote(cell, spec_ref, shared_ref): cell for cell in todo}
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                yield pending.pop(ref), ray.get(ref)
    finally:
        if started_here:
            ray.shutdown()


# --- results -------------------------------------------------------------------------------------------------------


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t interval over seeds (0 for one seed)."""
    mean = float(np.mean(values))
    if len(values) < 2:
        return mean, 0.0
    from scipy.stats import t as student

    return mean, float(student.ppf(0.975, len(values) - 1) * np.std(values, ddof=1) / math.sqrt(len(values)))


def aggregate(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (preset, recipe, samples), in grid order: seeds that finished and mean ± CI of every metric."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["preset"], row["recipe"], row["samples"]), []).append(row)
    table = []
    for (name, recipe, samples), members in groups.items():
        ok = [r for r in members if r["status"] == "ok"]
        entry: dict[str, Any] = {"preset": name, "recipe": recipe, "samples": samples, "seeds": len(ok)}
        entry["failed"] = len(members) - len(ok)
        for metric in METRICS:
            entry[metric], entry[f"{metric}_ci"] = mean_ci([r[metric] for r in ok]) if ok else (math.nan, math.nan)
        table.append(entry)
    return table


def write_outputs(spec: StudySpec, out: Path, result: StudyResult) -> None:
    """results.csv (+ .parquet), timings.csv, table.csv, TABLE.md, study.json and the spec's figures."""
    _write_csv(out / "results.csv", [{k: r.get(k, "") for k in CSV_COLUMNS} for r in result.rows], CSV_COLUMNS)
    _write_csv(
        out / "timings.csv",
        [{k: r.get(k, "") for k in ("cell", "train_seconds", "eval_seconds", "host")} for r in result.rows],
        ("cell", "train_seconds", "eval_seconds", "host"),
    )
    table_columns = tuple(result.table[0]) if result.table else ()
    _write_csv(out / "table.csv", result.table, table_columns)
    _write_parquet(out / "results.parquet", result.rows)
    write_json(
        out / "study.json",
        {
            "spec": spec.to_json(),
            "versions": _versions(),
            "cells": len(result.rows),
            "failed": [{"cell": r["cell"], "error": r["error"]} for r in result.failed],
            "table": [
                {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in t.items()} for t in result.table
            ],
            "seconds": result.seconds,
        },
        indent=2,
    )
    atomic_write(out / "TABLE.md", lambda f: f.write(table_markdown(spec, result)))
    ok = [t for t in result.table if t["seeds"]]
    if ok:
        from nfarm.running import plots

        for figure in spec.figures:
            if figure.kind == "lines":
                plots.plot_metric_lines(
                    ok, figure.x, figure.y, _varying(spec, figure.x), out / figure.file, figure.log_x
                )
            else:
                names = [_label(t, _varying(spec)) for t in ok]
                rates = {o: [t[o] for t in ok] for o in OUTCOMES}
                spread = {o: [t[f"{o}_ci"] for t in ok] for o in OUTCOMES}
                title = f"{spec.name}: outcomes over {spec.n_scenarios} runs (mean ± 95% CI over seeds)"
                plots.plot_outcomes(names, rates, spread, out / figure.file, title)


def _varying(spec: StudySpec, *excluded: str) -> tuple[str, ...]:
    """The grid axes (but seed) with more than one value, that label a group of cells."""
    values = {"preset": spec.presets, "recipe": spec.recipes, "samples": spec.samples}
    axes = tuple(a for a in ("preset", "recipe", "samples") if len(values[a]) > 1 and a not in excluded)
    return axes or (("preset",) if "preset" not in excluded else ())


def _label(row: dict[str, Any], axes: tuple[str, ...]) -> str:
    return "\n".join(f"n={row[a]}" if a == "samples" else str(row[a]) for a in axes)


def _write_csv(path: Path, rows: list[dict[str, Any]], columns: tuple[str, ...]) -> None:
    def write(f: Any) -> None:
        writer = csv.DictWriter(f, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})

    atomic_write(path, write)


def _write_parquet(path: Path, rows: list[dict[str, Any]]) -> None:
    """results.parquet beside results.csv when pyarrow is installed (the ``parquet`` extra)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return
    columns = {k: [r.get(k) for r in rows] for k in CSV_COLUMNS}
    table = pa.table(columns)
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    atomic_write(path, lambda f: f.write(buffer.getvalue()), mode="wb")


def table_markdown(spec: StudySpec, result: StudyResult) -> str:
    lines = [
        f"# Study {spec.name}",
        "",
        *([spec.description, ""] if spec.description else []),
        f"{len(result.rows)} cells ({len(result.failed)} failed), seeds {list(spec.seeds)}, "
        f"{spec.n_scenarios} evaluation scenarios (seed {spec.scenario_seed}). "
        "Mean ± 95% t-interval over seeds, percent of runs.",
        "",
        "| preset | recipe | samples | seeds | success | collision | joint_limit | timeout | success (solvable) "
        "| final RMS |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in result.table:
        if not t["seeds"]:
            lines.append(f"| {t['preset']} | {t['recipe']} | {t['samples']} | 0 | " + " | ".join(["failed"] * 6) + " |")
            continue
        rates = " | ".join(f"{100 * t[k]:.1f} ± {100 * t[k + '_ci']:.1f}" for k in METRICS[:-1])
        lines.append(
            f"| {t['preset']} | {t['recipe']} | {t['samples']} | {t['seeds']} | {rates} | "
            f"{t['final_rms']:.4f} ± {t['final_rms_ci']:.4f} |"
        )
    if result.failed:
        lines += ["", "## Failed cells", ""] + [f"- `{r['cell']}`: {r['error']}" for r in result.failed]
    return "\n".join(lines) + "\n"
