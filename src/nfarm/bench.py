"""Speed, measured side by side in one process: the real-time controller against what a user
would pick instead (a torch forward, a bare NumPy MLP, scikit-fuzzy, simpful), plus the
rollout, the expert and training. Sits at the end of the data flow, beside ``reproduce``.

Timings are medians of repeated loops; absolute numbers drift with the machine and its
load (recorded with the result), the ratios within one run are what to compare.
The peers come with the ``bench`` extra and are imported only here.
"""

from __future__ import annotations

import contextlib
import io
import os
import platform
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.fuzzy import preset
from nfarm.heuristics import HEURISTICS
from nfarm.network import NeuroFuzzyController, encode_inputs
from nfarm.scenarios import sample_scenarios, save_scenarios
from nfarm.task import KELLY1996

PEER_SETS = 3  # triangular terms per variable of the scikit-fuzzy and simpful peers
PEER_RULES = 27
SCENARIO_SEED = 2026  # the scenarios of the README's evaluations


@dataclass(frozen=True)
class BenchSettings:
    """What ``nfarm bench`` measures; ``quick`` trades precision for a run of a minute or two."""

    quick: bool = False
    seed: int = 0
    rollout_scenarios: int = 1000
    expert_scenarios: int = 20
    train_epochs: int = 2000
    repeats: int = 5
    """Timed repeats of each loop; the median is reported."""
    min_seconds: float = 0.2
    """Each repeat loops until it has run at least this long."""
    batches: tuple[int, ...] = (1000, 100_000)
    """Batch sizes timed beside batch 1."""

    @classmethod
    def make(cls, quick: bool, seed: int = 0) -> BenchSettings:
        if quick:
            return cls(True, seed, expert_scenarios=5, train_epochs=200, repeats=3, min_seconds=0.05)
        return cls(False, seed)


@dataclass
class Row:
    name: str
    value: float
    unit: str
    note: str = ""


@dataclass
class BenchResult:
    settings: dict
    machine: dict
    rows: list[Row] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def value(self, name: str) -> float | None:
        return next((r.value for r in self.rows if r.name == name), None)

    def ratios(self) -> dict[str, float]:
        """The issue's targets as ratios of rows measured in this run (where both were measured)."""
        pairs = {
            "batch 1: scikit-fuzzy time / ours": ("scikit-fuzzy ControlSystemSimulation", "ours, batch 1"),
            "batch 1: torch eager time / ours": ("torch eager forward, batch 1", "ours, batch 1"),
            "batch 100000: ours decisions/s / bare NumPy MLP": (
                "ours, batch 100000",
                "NumPy float32 MLP, batch 100000",
            ),
        }
        out = {}
        for label, (a, b) in pairs.items():
            x, y = self.value(a), self.value(b)
            if x is not None and y is not None and y > 0:
                out[label] = x / y
        return out

    def to_json(self) -> dict:
        return {
            "settings": self.settings,
            "machine": self.machine,
            "rows": [asdict(r) for r in self.rows],
            "ratios": self.ratios(),
            "notes": self.notes,
        }

    def table(self) -> str:
        lines = ["| what | value | unit | note |", "|---|---|---|---|"]
        lines += [f"| {r.name} | {_fmt(r.value)} | {r.unit} | {r.note} |" for r in self.rows]
        lines += ["", "| ratio | value |", "|---|---|"]
        lines += [f"| {k} | {v:,.1f} |" for k, v in self.ratios().items()]
        return "\n".join(lines + [""] + [f"note: {n}" for n in self.notes])


def run_bench(
    settings: BenchSettings,
    *,
    model: NeuroFuzzyController | None = None,
    rules: Any = None,
    say: Callable[[str], None] = print,
) -> BenchResult:
    """Measure every row; ``model`` is benched as given, else FNN7 is trained (the training row);
    a linguistic rule base (``rules``) gets its rows beside the model's."""
    result = BenchResult(asdict(settings), _machine())
    rng = np.random.default_rng(settings.seed)
    timer = Timer(settings)
    if model is None:
        model = _train_row(result, settings, rng, say)
    say(f"benching {model.name} ({model.spec.hidden_text})")
    obs = _observations(max(settings.batches), rng)
    plain, guarded = model.with_(heuristics=()), model.with_(heuristics=HEURISTICS)
    plain.act(obs), guarded.act(obs[:1]), guarded.act(obs)  # load the kernels
    fresh, last, everyone = guarded.start_runs(1), guarded.start_runs(1), guarded.start_runs(len(obs))
    last[:, 2] = len(guarded.drivers) - 1  # a run escape has handed to its last driver, the reactive step
    latency = timer(lambda: plain.act(obs[:1]))
    result.rows.append(Row("ours, batch 1", 1e6 * latency, "us/decision", "fuzzify, network, defuzzify, clip"))
    result.rows.append(Row("ours, batch 1, throughput", 1 / latency, "decisions/s"))
    for n in settings.batches:
        result.rows.append(Row(f"ours, batch {n}", n / timer(lambda n=n: plain.act(obs[:n])), "decisions/s"))
    result.rows.append(
        Row(
            f"ours + {len(HEURISTICS)} heuristics, batch 1",
            1e6 * timer(lambda: guarded.act_with_memory(obs[:1], fresh)),
            "us/decision",
            ", ".join(HEURISTICS),
        )
    )
    result.rows.append(
        Row(
            "escape's reactive step, batch 1",
            1e6 * timer(lambda: guarded.act_with_memory(obs[:1], last)),
            "us/decision",
            "the last driver of a stuck run, through the stateless layers",
        )
    )
    result.rows.append(
        Row(
            f"ours + {len(HEURISTICS)} heuristics, batch {len(obs)}",
            len(obs) / timer(lambda: guarded.act_with_memory(obs, everyone)),
            "decisions/s",
        )
    )
    if rules is not None:
        _rules_rows(result, rules, obs, settings.batches, timer)
    _torch_rows(result, model, obs, settings.batches, timer)
    _numpy_rows(result, model, obs, settings.batches, timer)
    say("peers: scikit-fuzzy and simpful")
    peer_rows(result, rng, timer)
    say(f"rollout of {model.name} over {settings.rollout_scenarios} scenarios")
    _rollout_rows(result, model, settings)
    say(f"expert: planning {settings.expert_scenarios} scenarios")
    _expert_row(result, settings)
    return result


def _rules_rows(result: BenchResult, rules: Any, obs: np.ndarray, batches: tuple[int, ...], timer: Timer) -> None:
    """The rule base alone, compiled: batch 1 and the larger batches."""
    rules.act(obs[:1]), rules.act(obs)  # load the kernels
    what = f"rule base ({len(rules)} rules, {rules.mean_antecedents():.1f} antecedents)"
    note = "clip, memberships, firing, weighted average"
    result.rows.append(Row(f"{what}, batch 1", 1e6 * timer(lambda: rules.act(obs[:1])), "us/decision", note))
    for n in batches:
        result.rows.append(Row(f"{what}, batch {n}", n / timer(lambda n=n: rules.act(obs[:n])), "decisions/s"))


def _fmt(value: float) -> str:
    return f"{value:,.0f}" if value >= 100 else f"{value:.3g}"


def _machine() -> dict:
    return {
        "cpus": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


class Timer:
    """Median seconds per call of ``f`` over repeats of loops of at least ``min_seconds``."""

    def __init__(self, settings: BenchSettings):
        self.repeats, self.min_seconds = settings.repeats, settings.min_seconds

    def __call__(self, f: Callable[[], Any]) -> float:
        f()
        times = []
        for _ in range(self.repeats):
            calls, start = 0, time.perf_counter()
            while True:
                f()
                calls += 1
                elapsed = time.perf_counter() - start
                if elapsed >= self.min_seconds:
                    break
            times.append(elapsed / calls)
        return float(np.median(times))


def _observations(n: int, rng: np.random.Generator) -> np.ndarray:
    sc = sample_scenarios(n, rng=rng)
    return KELLY1996.observe(sc.theta0, sc.obstacle, sc.goal)


def _train_row(
    result: BenchResult, settings: BenchSettings, rng: np.random.Generator, say: Callable[[str], None]
) -> NeuroFuzzyController:
    from nfarm.demos import make_demos
    from nfarm.train import TrainSettings, fit

    say("recording 2150 demonstration samples")
    demos = make_demos(2150, rng=rng)
    say(f"training fnn7 for {settings.train_epochs} epochs")
    model, report = fit(preset("fnn7"), demos, TrainSettings(epochs=settings.train_epochs, seed=settings.seed))
    note = "full-batch Adam, float32" + ("" if settings.train_epochs == 2000 else " (quick: not the 2000 epochs)")
    result.rows.append(Row(f"training fnn7, 2150 samples, {settings.train_epochs} epochs", report.seconds, "s", note))
    return model


def _torch_rows(
    result: BenchResult, model: NeuroFuzzyController, obs: np.ndarray, batches: tuple[int, ...], timer: Timer
) -> None:
    import torch

    net = model.module()
    x = torch.from_numpy(encode_inputs(model.spec, obs, centres=model.input_centres))
    with torch.no_grad():
        result.rows.append(
            Row("torch eager forward, batch 1", 1e6 * timer(lambda: net(x[:1])), "us/decision", "network only")
        )
        for n in batches:
            result.rows.append(Row(f"torch eager forward, batch {n}", n / timer(lambda n=n: net(x[:n])), "decisions/s"))


def _numpy_rows(
    result: BenchResult, model: NeuroFuzzyController, obs: np.ndarray, batches: tuple[int, ...], timer: Timer
) -> None:
    """A bare MLP of the network's size in NumPy float32: what a hand-rolled forward costs."""
    x = encode_inputs(model.spec, obs, centres=model.input_centres).astype(np.float32)
    w1, b1 = model.w1.T.astype(np.float32).copy(), model.b1.astype(np.float32)
    w2, b2 = model.w2.T.astype(np.float32).copy(), model.b2.astype(np.float32)
    middle = [(w.T.astype(np.float32).copy(), b.astype(np.float32)) for w, b in zip(model.wh, model.bh, strict=True)]

    def forward(rows: np.ndarray) -> np.ndarray:
        hidden = 1.0 / (1.0 + np.exp(-(rows @ w1 + b1)))
        for w, b in middle:
            hidden = 1.0 / (1.0 + np.exp(-(hidden @ w + b)))
        return 1.0 / (1.0 + np.exp(-(hidden @ w2 + b2)))

    size = "-".join(str(n) for n in (w1.shape[0], w1.shape[1], *(w.shape[1] for w, _ in middle), w2.shape[1]))
    size += " sigmoid"
    result.rows.append(Row("NumPy float32 MLP, batch 1", 1e6 * timer(lambda: forward(x[:1])), "us/decision", size))
    for n in batches:
        result.rows.append(Row(f"NumPy float32 MLP, batch {n}", n / timer(lambda n=n: forward(x[:n])), "decisions/s"))


def peer_rules() -> list[tuple[tuple[int, int, int], tuple[int, int, int], int, int]]:
    """27 rules over 7 inputs and 3 outputs, 9 per output: IF (x_p IS a AND x_q IS b) OR x_r IS c
    THEN y IS t, as (inputs (p, q, r), terms (a, b, c), output, its term). The AND parts cover
    every pair of terms, so some rule fires for every input (no empty output)."""
    rules = []
    for out, inputs in enumerate(((0, 1, 6), (2, 3, 6), (4, 5, 6))):
        for a in range(PEER_SETS):
            for b in range(PEER_SETS):
                rules.append((inputs, (a, b, (a + b) % PEER_SETS), out, min(a, b)))
    return rules


TERMS = ("low", "mid", "high")


def peer_rows(result: BenchResult, rng: np.random.Generator, timer: Timer) -> None:
    """The scikit-fuzzy and simpful rows, or a note where a package is missing."""
    rules = peer_rules()
    x = rng.uniform(0.0, 1.0, (1000, 7))
    try:
        sim, array_sim = _skfuzzy_controller(rules), _skfuzzy_controller(rules)
    except ImportError:
        result.notes.append("scikit-fuzzy rows skipped: not installed (pip install 'nfarm[bench]')")
    else:
        result.rows.append(
            Row("scikit-fuzzy ControlSystemSimulation", 1e6 * timer(lambda: _skfuzzy_decide(sim, x[0])), "us/decision")
        )
        rows = x[:100]
        result.rows.append(
            Row(
                "scikit-fuzzy, array inputs (100)",
                1e6 * timer(lambda: _skfuzzy_decide(array_sim, rows)) / len(rows),
                "us/decision",
            )
        )
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # simpful prints what it detects
            systems = {kind: _simpful_system(rules, kind) for kind in ("Sugeno", "Mamdani")}
    except ImportError:
        result.notes.append("simpful rows skipped: not installed (pip install 'nfarm[bench]')")
    else:
        for kind, fs in systems.items():
            result.rows.append(
                Row(
                    f"simpful {kind}",
                    1e6 * timer(lambda fs=fs, kind=kind: _simpful_decide(fs, kind, x[0])),
                    "us/decision",
                )
            )


def _skfuzzy_controller(rules: list) -> Any:
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    universe = np.linspace(0.0, 1.0, 101)
    corners = ([0.0, 0.0, 0.5], [0.0, 0.5, 1.0], [0.5, 1.0, 1.0])
    inputs = [ctrl.Antecedent(universe, f"x{i}") for i in range(7)]
    outputs = [ctrl.Consequent(universe, f"y{j}") for j in range(3)]
    for variable in inputs + outputs:
        for term, abc in zip(TERMS, corners, strict=True):
            variable[term] = fuzz.trimf(universe, abc)
    made = []
    for ins, terms, out, term in rules:
        a, b, c = (inputs[i][TERMS[t]] for i, t in zip(ins, terms, strict=True))
        made.append(ctrl.Rule((a & b) | c, outputs[out][TERMS[term]]))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(made))


def _skfuzzy_decide(sim: Any, x: np.ndarray) -> list:
    """One decision for x (7,), or one per row of x (m, 7)."""
    for i in range(7):
        sim.input[f"x{i}"] = x[..., i]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the first array input replaces the scalar ones
        sim.compute()
    return [sim.output[f"y{j}"] for j in range(3)]


def _simpful_system(rules: list, kind: str) -> Any:
    import simpful as sf

    fs = sf.FuzzySystem(show_banner=False, verbose=False)
    corners = ([0.0, 0.0, 0.5], [0.0, 0.5, 1.0], [0.5, 1.0, 1.0])

    def variable() -> Any:
        sets = [sf.TriangleFuzzySet(*abc, term=t) for t, abc in zip(TERMS, corners, strict=True)]
        return sf.LinguisticVariable(sets, universe_of_discourse=[0.0, 1.0])

    for i in range(7):
        fs.add_linguistic_variable(f"x{i}", variable())
    if kind == "Sugeno":
        for t, value in zip(TERMS, (0.0, 0.5, 1.0), strict=True):
            fs.set_crisp_output_value(f"out_{t}", value)
    else:
        for j in range(3):
            fs.add_linguistic_variable(f"y{j}", variable())
    text = []
    for ins, terms, out, term in rules:
        (p, q, r), (a, b, c) = ins, terms
        condition = f"((x{p} IS {TERMS[a]}) AND (x{q} IS {TERMS[b]})) OR (x{r} IS {TERMS[c]})"
        consequent = f"out_{TERMS[term]}" if kind == "Sugeno" else TERMS[term]
        text.append(f"IF {condition} THEN (y{out} IS {consequent})")
    fs.add_rules(text)
    return fs


def _simpful_decide(fs: Any, kind: str, x: np.ndarray) -> dict:
    for i in range(7):
        fs.set_variable(f"x{i}", float(x[i]))
    names = [f"y{j}" for j in range(3)]
    return fs.Sugeno_inference(names) if kind == "Sugeno" else fs.Mamdani_inference(names)


def _rollout_rows(result: BenchResult, model: NeuroFuzzyController, settings: BenchSettings) -> None:
    from nfarm.rollout import rollout

    scenarios = sample_scenarios(settings.rollout_scenarios, rng=np.random.default_rng(SCENARIO_SEED))
    start = time.perf_counter()
    rollout(model, scenarios)
    n = settings.rollout_scenarios
    result.rows.append(Row(f"rollout {model.name}, {n} scenarios, in process", time.perf_counter() - start, "s"))
    with tempfile.TemporaryDirectory() as tmp:
        model_path, scenario_path = Path(tmp) / "model.npz", Path(tmp) / "scenarios.json"
        model.save(model_path)
        save_scenarios(scenario_path, scenarios)
        command = [sys.executable, "-m", "nfarm.cli", "rollout", "--quiet", "--policy", str(model_path)]
        command += ["--scenarios", str(scenario_path), "--out", str(Path(tmp) / "runs.json")]
        start = time.perf_counter()
        subprocess.run(command, check=True)
        result.rows.append(
            Row(
                f"nfarm rollout {model.name}, {n} scenarios",
                time.perf_counter() - start,
                "s",
                "a fresh process: start-up and the trajectory file included",
            )
        )


def _expert_row(result: BenchResult, settings: BenchSettings) -> None:
    from nfarm.planner import Expert

    scenarios = sample_scenarios(settings.expert_scenarios + 1, rng=np.random.default_rng(SCENARIO_SEED))
    obs = KELLY1996.observe(scenarios.theta0, scenarios.obstacle, scenarios.goal)
    expert = Expert()
    expert.best_moves(obs[:1])  # load the kernels
    times = []
    for k in range(1, len(obs)):
        start = time.perf_counter()
        expert.best_moves(obs[k : k + 1])
        times.append(time.perf_counter() - start)
    result.rows.append(
        Row("expert, plan one scenario (median)", 1e3 * float(np.median(times)), "ms", f"{len(times)} scenarios")
    )
