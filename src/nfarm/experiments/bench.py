"""Speed, measured side by side in one process: the real-time controller against what a user
would pick instead (a torch forward, a bare NumPy MLP, scikit-fuzzy, simpful), the flagship
(with its memory, against a bare NumPy forward of its rule bases and ONNX Runtime), plus the
rollout, the expert and training. Each decision row states its floor: the multiply-adds and
weight bytes a decision needs, and the time they take at the machine's measured float32
matrix-product speed. Sits at the end of the data flow, beside ``reproduce``.

Timings are medians of repeated loops; absolute numbers drift with the machine and its
load (recorded with the result), the ratios within one run are what to compare.
The peers come with the ``bench`` extra and are imported only here.
"""

from __future__ import annotations

import contextlib
import io
import os
import platform
import re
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

from nfarm.control.fuzzy import preset
from nfarm.control.heuristics import HEURISTICS, LAYERS, start_runs
from nfarm.control.network import encode_inputs
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.learning.demos import DEFAULT_SAMPLES, make_demos
from nfarm.learning.train import DEFAULT_EPOCHS, TrainSettings, train_preset
from nfarm.world.scenarios import EVALUATION_SEED, sample_scenarios, save_scenarios
from nfarm.world.task import KELLY1996

PEER_SETS = 3  # triangular terms per variable of the scikit-fuzzy and simpful peers
PEER_RULES = 27


@dataclass(frozen=True)
class BenchSettings:
    """What ``nfarm bench`` measures; ``quick`` trades precision for a run of a minute or two."""

    quick: bool = False
    seed: int = 0
    """Random seed of the inputs timed and of the fnn7 trained when no model is given."""
    rollout_scenarios: int = 1000
    expert_scenarios: int = 20
    train_epochs: int = DEFAULT_EPOCHS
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
            "flagship, batch 100000: with memory decisions/s / bare NumPy forward": (
                "flagship + 6 heuristics and memory, batch 100000",
                "NumPy float32 forward of the flagship's rule bases, batch 100000",
            ),
            "flagship, batch 1: ONNX Runtime time / ours": (
                "ONNX Runtime, flagship, batch 1",
                "flagship + 6 heuristics and memory, batch 1",
            ),
            "flagship, batch 1000: ours decisions/s / ONNX Runtime": (
                "flagship + 6 heuristics and memory, batch 1000",
                "ONNX Runtime, flagship, batch 1000",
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
    flagship: NeuroFuzzyController | None = None,
    say: Callable[[str], None] = print,
) -> BenchResult:
    """Measure every row; ``model`` is benched as given, else FNN7 is trained (the training row);
    a linguistic rule base (``rules``) and a flagship (``nfarm train-flagship``'s model) get their rows
    beside the model's."""
    result = BenchResult(asdict(settings), _machine())
    rng = np.random.default_rng(settings.seed)
    timer = Timer(settings)
    peak = _peak_rows(result, timer)
    if model is None:
        model = _train_row(result, settings, rng, say)
    say(f"benching {model.name} ({model.spec.hidden_text})")
    obs = _observations(max(settings.batches), rng)
    _ours_rows(result, model, obs, settings.batches, timer, peak)
    if rules is not None:
        _rules_rows(result, rules, obs, settings.batches, timer)
    _torch_rows(result, model, obs, settings.batches, timer)
    _numpy_rows(result, model, obs, settings.batches, timer)
    if flagship is not None:
        say(f"flagship: {flagship.spec.hidden_text}, {', '.join(flagship.heuristics)}")
        _flagship_rows(result, flagship, obs, settings, timer, peak)
    say("peers: scikit-fuzzy and simpful")
    peer_rows(result, rng, timer)
    for policy in (model, flagship) if flagship is not None else (model,):
        say(f"rollout of {policy.name} over {settings.rollout_scenarios} scenarios")
        _rollout_rows(result, policy, settings)
    say(f"expert: planning {settings.expert_scenarios} scenarios")
    _expert_row(result, settings)
    return result


def _ours_rows(
    result: BenchResult,
    model: NeuroFuzzyController,
    obs: np.ndarray,
    batches: tuple[int, ...],
    timer: Timer,
    peak: Peaks,
) -> None:
    """Our controller: the plain network at batch 1 and each batch, then with the heuristics and their memory."""
    plain, guarded = model.with_(heuristics=()), model.with_(heuristics=HEURISTICS)
    plain.act(obs), guarded.act(obs[:1]), guarded.act(obs)  # load the kernels
    fresh, last, everyone = guarded.start_runs(1), guarded.start_runs(1), guarded.start_runs(len(obs))
    last[:, 2] = len(guarded.drivers) - 1  # a run escape has handed to its last driver, the reactive step
    latency = timer(lambda: plain.act(obs[:1]))
    result.rows.append(
        Row("ours, batch 1", 1e6 * latency, "us/decision", "fuzzify, network, defuzzify, clip; " + _floor(plain, peak))
    )
    result.rows.append(Row("ours, batch 1, throughput", 1 / latency, "decisions/s"))
    for n in batches:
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


def _flagship_rows(
    result: BenchResult,
    flagship: NeuroFuzzyController,
    obs: np.ndarray,
    settings: BenchSettings,
    timer: Timer,
    peak: Peaks,
) -> None:
    """The deployed controller (``nfarm train-flagship``'s): batch 1 and the large batch, with and without its
    memory, and with its sensor filter where it has one, beside a bare NumPy forward of its rule
    bases and ONNX Runtime on its export."""
    big = max(settings.batches)
    filtering, flagship = flagship.sensor_filter, flagship.with_(sensor_filter=False)
    flagship.act(obs[:1]), flagship.act(obs)  # load the kernels
    layers = f"flagship + {sum(h in LAYERS for h in flagship.heuristics)} layers"
    sizes = tuple(dict.fromkeys((1, min(1000, big), big)))
    runs = {n: flagship.start_runs(n) for n in sizes}
    note = _floor(flagship, peak)
    result.rows.append(Row(f"{layers}, batch 1", 1e6 * timer(lambda: flagship.act(obs[:1])), "us/decision", note))
    what = f"flagship + {len(flagship.heuristics)} heuristics and memory"
    for n in sizes:
        seconds = timer(lambda n=n: flagship.act_with_memory(obs[:n], runs[n]))
        result.rows.append(
            Row(f"{what}, batch {n}", 1e6 * seconds, "us/decision", note)
            if n == 1
            else Row(f"{what}, batch {n}", n / seconds, "decisions/s")
        )
    if filtering:
        filtered = flagship.with_(sensor_filter=True)
        for n in sizes:
            memory = filtered.start_runs(n)
            seconds = timer(lambda n=n, memory=memory: filtered.act_with_memory(obs[:n], memory))
            name = f"{what} behind its sensor filter, batch {n}"
            result.rows.append(
                Row(name, 1e6 * seconds, "us/decision") if n == 1 else Row(name, n / seconds, "decisions/s")
            )
    result.rows.append(Row(f"{layers}, batch {big}", big / timer(lambda: flagship.act(obs)), "decisions/s"))
    forward, x, size = numpy_forward(flagship, obs)
    result.rows.append(
        Row(
            f"NumPy float32 forward of the flagship's rule bases, batch {big}",
            big / timer(lambda: forward(x)),
            "decisions/s",
            f"{size}, one pass, no fuzzifier, defuzzifier or heuristics; "
            f"floor {2 * multiply_adds(flagship) * big / peak.flops:.2f} s at the machine's peak",
        )
    )
    _onnx_rows(result, flagship, obs, timer)


def _onnx_rows(result: BenchResult, model: NeuroFuzzyController, obs: np.ndarray, timer: Timer) -> None:
    """ONNX Runtime on the model's export (``nfarm export --onnx``), batch 1 and 1000, on as many threads
    as nfarm's own call of the model takes there (a committee's rule bases shared out between the
    cores, ``shares``; one thread below ``PARALLEL_ROWS`` otherwise); a note where a package is missing."""
    try:
        import onnxruntime

        from nfarm.control.export import INPUT, MEMORY_IN, OUTPUT, export_onnx
    except ImportError:
        result.notes.append("ONNX Runtime rows skipped: not installed (pip install 'nfarm[onnx]')")
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(model, Path(tmp) / "model.onnx")
        options = onnxruntime.SessionOptions()
        threads = model.compiled.shares()
        options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
        session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    for n in (1, min(1000, len(obs))):
        feed = {INPUT: obs[:n]}
        if "escape" in model.heuristics:
            feed[MEMORY_IN] = start_runs(n)  # escape's memory: the graph holds no sensor filter
        seconds = timer(lambda feed=feed: session.run([OUTPUT], feed))
        name = f"ONNX Runtime, {model.name}, batch {n}"
        result.rows.append(
            Row(
                name,
                1e6 * seconds,
                "us/decision",
                f"the exported graph, memory included, {threads} thread{'s' * (threads > 1)}",
            )
            if n == 1
            else Row(name, n / seconds, "decisions/s")
        )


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
    say(f"recording {DEFAULT_SAMPLES} demonstration samples")
    demos = make_demos(DEFAULT_SAMPLES, rng=rng)
    say(f"training fnn7 for {settings.train_epochs} epochs")
    model, report = train_preset(preset("fnn7"), demos, TrainSettings(epochs=settings.train_epochs, seed=settings.seed))
    note = "full-batch Adam, float32"
    if settings.train_epochs != DEFAULT_EPOCHS:
        note += f" (quick: not the {DEFAULT_EPOCHS} epochs)"
    row = f"training fnn7, {DEFAULT_SAMPLES} samples, {settings.train_epochs} epochs"
    result.rows.append(Row(row, report.seconds, "s", note))
    return model


def _torch_rows(
    result: BenchResult, model: NeuroFuzzyController, obs: np.ndarray, batches: tuple[int, ...], timer: Timer
) -> None:
    import torch

    net = model.network.module()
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
    forward, x, size = numpy_forward(model, obs)
    result.rows.append(Row("NumPy float32 MLP, batch 1", 1e6 * timer(lambda: forward(x[:1])), "us/decision", size))
    for n in batches:
        result.rows.append(Row(f"NumPy float32 MLP, batch {n}", n / timer(lambda n=n: forward(x[:n])), "decisions/s"))


def numpy_forward(model: NeuroFuzzyController, obs: np.ndarray) -> tuple[Callable, np.ndarray, str]:
    """A bare float32 forward of the model's rule bases (a committee's members as matrix products
    side by side, each its own blocks), the fuzzified inputs it takes, and its size."""
    x = encode_inputs(model.spec, obs, centres=model.input_centres).astype(np.float32)
    w1, b1, wh, bh, w2, b2 = model.compiled.blocks()
    members, per, width = w2.shape
    middle = [
        (np.ascontiguousarray(w.transpose(0, 2, 1)), b.reshape(members, 1, width)) for w, b in zip(wh, bh, strict=True)
    ]
    w2, b2 = np.ascontiguousarray(w2.transpose(0, 2, 1)), b2.reshape(members, 1, per)

    def forward(rows: np.ndarray) -> np.ndarray:
        hidden = 1.0 / (1.0 + np.exp(-(rows @ w1 + b1)))
        hidden = hidden.reshape(len(rows), members, width).transpose(1, 0, 2)
        for w, b in middle:
            hidden = 1.0 / (1.0 + np.exp(-(hidden @ w + b)))
        return 1.0 / (1.0 + np.exp(-(hidden @ w2 + b2)))

    sizes = (w1.shape[0], width, *(width for _ in middle), per)
    size = ("" if members == 1 else f"{members} x ") + "-".join(str(n) for n in sizes) + " sigmoid"
    return forward, x, size


@dataclass(frozen=True)
class Peaks:
    """The machine's speeds the floors are stated against, measured in the run."""

    flops: float
    """float32 matrix product, NumPy's BLAS on all cores [FLOP/s]."""
    read: float
    """float32 read from one core's cache, 1 MB read again and again [bytes/s]."""


READ_BYTES = 1_000_000  # the array the cache read speed is measured on (in a core's L2 on the development machine)


def _peak_rows(result: BenchResult, timer: Timer) -> Peaks:
    """The machine's float32 matrix-product speed and one core's float32 read speed from its cache."""
    import numba

    @numba.njit(fastmath=True)
    def read(a: np.ndarray) -> float:  # every element once, in SIMD lanes (an indexed loop: numba vectorises it)
        total = np.float32(0.0)
        for i in range(a.shape[0]):
            total += a[i]
        return total

    a, b = np.ones((4096, 512), np.float32), np.ones((512, 512), np.float32)
    flops = 2 * a.shape[0] * a.shape[1] * b.shape[1] / timer(lambda: a @ b)
    result.rows.append(Row(PEAK, flops / 1e9, "GFLOP/s", "4096x512 @ 512x512"))
    room = np.ones(READ_BYTES // 4 + 16, np.float32)  # NumPy aligns to 16 bytes: start it on a cache line
    block = room[(-room.ctypes.data % 64) // 4 :][: READ_BYTES // 4]
    speed = READ_BYTES / timer(lambda: read(block))
    result.rows.append(Row(READ, speed / 1e9, "GB/s", f"{READ_BYTES / 1e6:g} MB of float32 summed again and again"))
    return Peaks(flops, speed)


def multiply_adds(model: NeuroFuzzyController) -> int:
    """Multiply-adds of one pass of the rule bases: the first layer sums two weight rows per input
    (one for the plain network), a committee's later layers are its members' blocks."""
    members, width, per = model.spec.members, model.spec.hidden, model.network.n_outputs
    rows = 14 if model.spec.fuzzy else 7
    return members * width * (rows + (model.spec.layers - 1) * width + per)


def _floor(model: NeuroFuzzyController, peak: Peaks) -> str:
    """What one decision must at least compute and read, and the time each takes at the machine's peaks;
    a committee's weights read by the cores it is shared out between (``CompiledController.shares``)."""
    passes = 2 if "oscillation" in model.heuristics else 1  # the look-ahead runs the rule bases again
    macs = passes * multiply_adds(model)
    weights = 4 * multiply_adds(model)  # float32 weights one pass reads (batch 1: each once)
    cores = model.compiled.shares()
    text = f"floor: {macs:,} multiply-adds ({passes} pass{'es' if passes > 1 else ''}), "
    text += f"{weights / 1e3:,.0f} kB of weights, {1e6 * 2 * macs / peak.flops:.2f} us at the machine's peak, "
    reading = 1e6 * passes * weights / (cores * peak.read)
    return text + f"{reading:.2f} us to read them ({cores} core{'s' * (cores > 1)})"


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
    from nfarm.running.rollout import rollout

    scenarios = sample_scenarios(settings.rollout_scenarios, rng=np.random.default_rng(EVALUATION_SEED))
    start = time.perf_counter()
    rollout(model, scenarios)
    n = settings.rollout_scenarios
    result.rows.append(Row(f"rollout {model.name}, {n} scenarios, in process", time.perf_counter() - start, "s"))
    with tempfile.TemporaryDirectory() as tmp:
        model_path, scenario_path = Path(tmp) / "model.npz", Path(tmp) / "scenarios.json"
        model.save(model_path)
        save_scenarios(scenario_path, scenarios)
        command = [sys.executable, "-m", "nfarm.apps.cli", "rollout", "--quiet", "--policy", str(model_path)]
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
    """The expert's plan of one scenario, a new world each time: with fresh arrays (the cache still
    filling: the memory's first touch included) and with the arrays of the world before reused (a full
    cache, or DAgger's labellers, ``cache_size=1``); the same plans."""
    from nfarm.expert.planner import Expert

    scenarios = sample_scenarios(settings.expert_scenarios + 1, rng=np.random.default_rng(EVALUATION_SEED))
    obs = KELLY1996.observe(scenarios.theta0, scenarios.obstacle, scenarios.goal)
    for expert, name in ((Expert(), EXPERT), (Expert(cache_size=1), EXPERT_REUSED)):
        expert.best_moves(obs[:1])  # load the kernels
        times = []
        for k in range(1, len(obs)):
            start = time.perf_counter()
            expert.best_moves(obs[k : k + 1])
            times.append(time.perf_counter() - start)
        result.rows.append(Row(name, 1e3 * float(np.median(times)), "ms", f"{len(times)} scenarios"))


UNITS = {"us/decision": "µs", "decisions/s": "/s", "GFLOP/s": "GFLOP/s", "GB/s": "GB/s", "s": "s", "ms": "ms"}
FLOOR = re.compile(
    r"floor: (?P<work>.+?), (?P<time>[\d.]+) us at the machine's peak(?:, (?P<read>[\d.]+) us to read them)?"
)
PEAK = "machine: NumPy float32 matrix product"
READ = "machine: float32 read from one core's cache"
FLAGSHIP = "flagship + 6 heuristics and memory, batch "  # + 1, 1000, 100000
BARE = "NumPy float32 forward of the flagship's rule bases, batch 100000"
ONNX = "ONNX Runtime, flagship, batch "  # + 1, 1000
ROLLOUT = "nfarm rollout flagship, 1000 scenarios"
EXPERT = "expert, plan one scenario (median)"
EXPERT_REUSED = "expert, plan one scenario, the arrays of the world before reused (median)"
MEMORY_VS_BARE = "flagship, batch 100000: with memory decisions/s / bare NumPy forward"
OURS_VS_MLP = "batch 100000: ours decisions/s / bare NumPy MLP"
ONNX_1 = "flagship, batch 1: ONNX Runtime time / ours"
ONNX_1000 = "flagship, batch 1000: ours decisions/s / ONNX Runtime"  # = ONNX Runtime's time / ours
TARGETS: dict[str, tuple[str, Callable[[float], bool]]] = {  # issue 22's: on a row's value, or on a ratio
    FLAGSHIP + "1": ("at most 20 µs", lambda v: v <= 20),
    FLAGSHIP + "100000": ("at least 500,000 /s", lambda v: v >= 500_000),
    ROLLOUT: ("at most 3 s", lambda v: v <= 3),
    EXPERT: ("at most 5 ms", lambda v: v <= 5),
    MEMORY_VS_BARE: ("with memory within 2x of it", lambda r: r >= 0.5),
    OURS_VS_MLP: ("at least the bare MLP", lambda r: r >= 1),
    ONNX_1: ("within 2x", lambda r: r <= 2),
    ONNX_1000: ("within 2x", lambda r: r <= 2),
}


def targets_markdown(data: dict) -> str:
    """The flagship's rows of ``nfarm bench``'s JSON (``to_json``) against issue 22's targets, as Markdown: a row
    per measurement with its floor at the run's measured matrix-product peak and its target, met or not (rows the
    run did not measure are left out). The docs site renders docs/performance.md's main table with it
    (docs/hooks.py)."""
    rows, ratios = {r["name"]: r for r in data["rows"]}, data["ratios"]

    def value(name: str) -> str:
        return f"{_fmt(rows[name]['value'])} {UNITS.get(rows[name]['unit'], rows[name]['unit'])}"

    def floor(name: str, work: bool = True) -> str:
        found = FLOOR.search(rows[name]["note"])
        if found is None:
            return ""
        times = f"{found['time']} µs" + ("" if found["read"] is None else f" computing, {found['read']} µs reading")
        return f"{found['work']}: {times}" if work else times

    def target(name: str, ratio: bool = False) -> str:
        text, holds = TARGETS[name]
        met = holds(ratios[name] if ratio else rows[name]["value"])
        return f"{text}: **{'met' if met else 'not met'}**"

    rule = next((n.removesuffix(", batch 1") for n in rows if n.startswith("rule base (")), "rule base")
    table: list[tuple[str, list[str], Callable[[], list[str]]]] = [  # label, the rows it needs, its cells
        (PEAK, [PEAK], lambda: [value(PEAK), "", ""]),
        (READ, [READ], lambda: [value(READ), "", ""]),
        (
            FLAGSHIP + "1",
            [FLAGSHIP + "1"],
            lambda: [value(FLAGSHIP + "1"), floor(FLAGSHIP + "1"), target(FLAGSHIP + "1")],
        ),
        (
            "flagship + 5 layers, batch 1",
            ["flagship + 5 layers, batch 1"],
            lambda: [value("flagship + 5 layers, batch 1"), floor("flagship + 5 layers, batch 1", work=False), ""],
        ),
        (
            FLAGSHIP + "100000",
            [FLAGSHIP + "100000"],
            lambda: [value(FLAGSHIP + "100000"), "", target(FLAGSHIP + "100000")],
        ),
        (
            "NumPy float32 forward of its rule bases (one pass, nothing else), batch 100000",
            [BARE, FLAGSHIP + "100000"],
            lambda: [value(BARE), "", f"{target(MEMORY_VS_BARE, True)} ({ratios[MEMORY_VS_BARE]:.1f}x)"],
        ),
        (
            "fnn7, batch 100000",
            ["ours, batch 100000", "ours, batch 1", "NumPy float32 MLP, batch 100000"],
            lambda: [
                value("ours, batch 100000"),
                floor("ours, batch 1"),
                f"{target(OURS_VS_MLP, True)} ({ratios[OURS_VS_MLP]:.1f}x)",
            ],
        ),
        (
            "NumPy float32 MLP of fnn7's size, batch 100000",
            ["NumPy float32 MLP, batch 100000"],
            lambda: [value("NumPy float32 MLP, batch 100000"), "", ""],
        ),
        (
            "ONNX Runtime on the exported flagship, batch 1",
            [ONNX + "1", FLAGSHIP + "1"],
            lambda: [
                f"{value(ONNX + '1')} (nfarm {value(FLAGSHIP + '1')}: {ratios[ONNX_1]:.1f}x)",
                "",
                target(ONNX_1, True),
            ],
        ),
        (
            "ONNX Runtime, batch 1000",
            [ONNX + "1000", FLAGSHIP + "1000"],
            lambda: [
                f"{value(ONNX + '1000')} (nfarm {value(FLAGSHIP + '1000')}: {ratios[ONNX_1000]:.1f}x the time)",
                "",
                target(ONNX_1000, True),
            ],
        ),
        (
            "`nfarm rollout` flagship, 1000 scenarios, fresh process",
            [ROLLOUT],
            lambda: [value(ROLLOUT), "", target(ROLLOUT)],
        ),
        (
            f"the flagship's {rule}, batch 1 / 100000",
            [f"{rule}, batch 1", f"{rule}, batch 100000"],
            lambda: [f"{value(rule + ', batch 1')} / {value(rule + ', batch 100000')}", "", ""],
        ),
        (
            f"expert, plan one scenario (median of {data['settings'].get('expert_scenarios', '?')})",
            [EXPERT],
            lambda: [value(EXPERT), "", target(EXPERT)],
        ),
        (
            "... the arrays of the world before reused (a full cache, DAgger's labellers)",
            [EXPERT_REUSED],
            lambda: [value(EXPERT_REUSED), "", ""],
        ),
    ]
    lines = ["| what | value | floor at the run's measured peak | issue 22's target |", "|---|---|---|---|"]
    lines += ["| " + " | ".join([label, *cells()]) + " |" for label, needs, cells in table if set(needs) <= rows.keys()]
    return "\n".join(lines)
