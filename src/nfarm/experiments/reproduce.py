"""The paper's whole experiment, regenerated: demonstrations, the seven FNNs and the
plain network over several training seeds, each evaluated on the same random
scenarios beside the expert and the reactive baselines; a summary, a report and
the figures. The controllers are a study grid (:meth:`ReproduceSettings.to_spec`,
``studies/paper.toml`` over ten seeds), run and resumed by :mod:`nfarm.experiments.engine`; this
module adds the expert, the baselines, the flagship and the report."""

from __future__ import annotations

import contextlib
import platform
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control import heuristics, reactive
from nfarm.control.controllers import Greedy, PotentialField
from nfarm.control.fuzzy import PRESETS, hidden_words, preset
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.errors import NfarmError
from nfarm.experiments.engine import Shared, StudySpec, checkpoint, demonstrations, finished, mean_ci, run_cells
from nfarm.learning.card import with_evaluation
from nfarm.learning.demos import DEFAULT_SAMPLES, Demonstrations
from nfarm.learning.teachers import DEFAULT_TEACHER, check_teacher, make_teacher
from nfarm.learning.train import DEFAULT_EPOCHS, versions
from nfarm.running.evaluate import EvalResult, evaluate, expert_verdicts, heuristics_ablation
from nfarm.running.rollout import default_workers, load_trajectories, save_trajectories
from nfarm.world.files import atomic_write, write_json
from nfarm.world.scenarios import EVALUATION_SCENARIOS, EVALUATION_SEED, Scenarios, sample_scenarios, save_scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, SUCCESS, Task

PAPER_PRESETS = tuple(PRESETS)  # fnn1 .. fnn7, mlp


@dataclass(frozen=True)
class ReproduceSettings:
    """Everything that fixes the numbers of one ``nfarm reproduce`` run.

    The first sentence of a field's docstring is the help of its option there (:mod:`nfarm.apps.options`)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds (network initialisation) per controller."""
    n_scenarios: int = EVALUATION_SCENARIOS
    """Random evaluation scenarios, shared by every controller."""
    scenario_seed: int = EVALUATION_SEED
    samples: int = DEFAULT_SAMPLES
    """Demonstration samples (the paper's protocol) every controller is trained on."""
    demo_seed: int = 0
    epochs: int = DEFAULT_EPOCHS
    """Training epochs of every controller."""
    presets: tuple[str, ...] = PAPER_PRESETS
    """The presets trained and compared."""
    workers: int = field(default_factory=default_workers)
    flagship: bool = False
    """Also train the flagship (``nfarm train-flagship``'s defaults) and evaluate it on the same scenarios."""
    rules: bool = False
    """Also distil fnn7 (its first seed), and the flagship where it is trained, into rule bases at each
    budget and measure them. The budgets are ``nfarm.rules.study.BUDGETS``; the distillation has
    ``nfarm rules distill``'s defaults."""
    noise: tuple[float, float] | None = None
    """Sensor noise (sigma_theta [rad], sigma_p [m]) of the evaluations of the controllers, the
    baselines and the flagship (not of the expert's verdicts, the ablation or the rules study);
    None: exact sensors."""
    noise_seed: int = 0
    teacher: str = DEFAULT_TEACHER
    """Whose runs are the demonstrations: the planner (expert), key presses of its intent (keyboard), the
    reactive field, or a hesitant variant (pauses, repeated keys, jitter; seeded). The teachers are
    :data:`nfarm.learning.teachers.TEACHERS`, their runs under the paper's protocol; a hesitant one is seeded
    with ``demo_seed``. Only the default's files and report are those of a run before teachers existed:
    another teacher is recorded in the settings, the demonstrations, the summary and the report."""

    def __post_init__(self) -> None:
        if not self.seeds:
            raise ValueError("at least one training seed is needed")
        for name in self.presets:
            preset(name)
        check_teacher(self.teacher)

    def to_spec(self, task: Task = KELLY1996) -> StudySpec:
        """The controllers as a study grid, keeping their models and runs (``studies/paper.toml`` is this
        grid over ten seeds): every preset x seed trained on the same demonstrations."""
        return StudySpec(
            name="paper",
            presets=self.presets,
            samples=(self.samples,),
            seeds=self.seeds,
            demo_seed=self.demo_seed,
            train={"epochs": self.epochs},
            n_scenarios=self.n_scenarios,
            scenario_seed=self.scenario_seed,
            task=task.name,
            teacher=self.teacher,
            noise=self.noise,
            noise_seed=self.noise_seed,
            keep_models=True,
        )


def reproduce(
    out: str | Path = "results",
    settings: ReproduceSettings = ReproduceSettings(),
    *,
    task: Task = KELLY1996,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the experiment and write ``out``: summary.json, REPORT.md, figures, models/."""
    run = _Experiment(Path(out), settings, task, progress)
    scenarios, solvable, expert_runs = run.expert_on_scenarios()
    demos = run.demonstrations()
    per_seed = run.controllers(Shared(scenarios, solvable, {settings.demo_seed: demos}, task))
    baselines = run.baselines(scenarios, solvable, expert_runs)
    flagship_card = None
    if settings.flagship:
        result, flagship_card = run.flagship(scenarios, solvable)
        baselines = {"flagship": result, **baselines}

    summary = _summary(settings, per_seed, baselines, demos, solvable)
    if run.taught:
        summary["teacher"] = _teacher_record(settings.teacher, demos, baselines[settings.teacher])
    if flagship_card is not None:
        summary["flagship"] = flagship_card
    if settings.rules:
        with run.timed("rules"):
            summary["rules"] = _rules_section(run.out, settings, scenarios, solvable, task, run.log, progress)
    run.timings["total"] = time.perf_counter() - run.started
    summary["timings_seconds"] = run.timings
    run.write(summary, scenarios, expert_runs)
    return summary


class _Experiment:
    """One :func:`reproduce` run's folder, settings, task and grid, its progress lines and clock, and its
    steps, each writing its own files and recording itself with the grid's checkpoints."""

    def __init__(self, out: Path, settings: ReproduceSettings, task: Task, progress: bool):
        self.out, self.settings, self.task, self.progress = out, settings, task, progress
        self.spec = settings.to_spec(task)
        self.started = time.perf_counter()
        self.timings: dict[str, float] = {}
        self.taught = settings.teacher != DEFAULT_TEACHER  # the default's key, files and report are as before teachers

    def log(self, message: str) -> None:
        if self.progress:
            print(f"[{time.perf_counter() - self.started:6.1f}s] {message}", flush=True)

    @contextlib.contextmanager
    def timed(self, name: str) -> Iterator[None]:
        """The block's wall time, as ``timings[name]``."""
        start = time.perf_counter()
        yield
        self.timings[name] = time.perf_counter() - start

    def expert_on_scenarios(self) -> tuple[Scenarios, np.ndarray, Any]:
        """The evaluation scenarios and the expert's runs on them, both saved; which of them it solves."""
        s, task = self.settings, self.task
        scenarios = sample_scenarios(s.n_scenarios, rng=np.random.default_rng(s.scenario_seed), task=task)
        save_scenarios(self.out / "scenarios.json", scenarios, task)
        self.log(f"planning {len(scenarios)} scenarios with the expert")
        with self.timed("expert"):
            solvable, expert_runs = expert_verdicts(scenarios, task=task, workers=s.workers, progress=self.progress)
        save_trajectories(self.out / "trajectories" / "expert.json", expert_runs, task)
        return scenarios, solvable, expert_runs

    def demonstrations(self) -> Demonstrations:
        """An earlier run's demonstrations with the same settings, or new ones (the expert's, the teacher's), saved."""
        s, path = self.settings, self.out / "demos.npz"
        with self.timed("demos"):
            teacher = {"teacher": s.teacher} if self.taught else {}
            record = checkpoint(
                self.out, "demos", {"samples": s.samples, "seed": s.demo_seed, "task": self.task.name, **teacher}
            )
            if finished(record) is not None and path.exists():
                self.log("reusing the demonstrations of an earlier run with the same settings")
                return Demonstrations.load(path)
            self.log(
                f"recording {s.samples} demonstration samples"
                + (f" from the teacher {s.teacher}" if self.taught else "")
            )
            demos = demonstrations(s.samples, s.demo_seed, self.task, s.teacher, s.workers, self.progress)
            demos.save(path)
            write_json(record, {"status": "ok"}, indent=2)
            return demos

    def controllers(self, shared: Shared) -> dict[str, list[dict[str, Any]]]:
        """Every preset trained with every seed and evaluated, as the grid's cells (those an earlier run
        finished reused): per preset, its cells' rows in seed order."""
        s = self.settings
        self.log(f"training and evaluating {len(s.presets)} presets x {len(s.seeds)} seeds")
        with self.timed("controllers"):
            result = run_cells(self.spec, self.out, shared=shared, workers=s.workers, progress=self.progress)
        if result.skipped:
            self.log(f"{result.skipped} of them reused from an earlier run with the same settings")
        if result.failed:
            first = result.failed[0]
            raise NfarmError(f"{len(result.failed)} controller(s) failed, first {first['cell']}: {first['error']}")
        rows = {(row["preset"], row["seed"]): row for row in result.rows}
        return {name: [rows[name, seed] for seed in s.seeds] for name in s.presets}

    def baselines(self, scenarios: Scenarios, solvable: np.ndarray, expert_runs: Any) -> dict[str, EvalResult]:
        """The expert's result (from its verdicts), the reactive baselines' and another teacher's own, on the
        same scenarios; their runs saved."""
        self.log("evaluating the expert and the reactive baselines")
        steps = int(sum(len(x) - 1 for x in expert_runs.thetas))
        counts = expert_runs.counts(), expert_runs.counts(solvable)
        baselines = {"expert": EvalResult("expert", *counts, self.timings["expert"], steps)}
        for policy in (Greedy(self.task), PotentialField(self.task)):
            baselines[policy.name] = self.evaluated(policy, scenarios, solvable)
        teacher = self.settings.teacher
        if self.taught and teacher not in baselines:  # the teacher's own success on the same scenarios
            self.log(f"evaluating the teacher {teacher}")
            with self.timed("teacher"):
                policy = make_teacher(teacher, self.task, seed=self.settings.demo_seed)
                baselines[policy.name] = self.evaluated(policy, scenarios, solvable, workers=self.settings.workers)
        return baselines

    def evaluated(
        self, policy: Any, scenarios: Scenarios, solvable: np.ndarray, name: str | None = None, **options
    ) -> EvalResult:
        """``policy`` evaluated on the scenarios with the run's sensors; its runs saved as trajectories/NAME.json
        (NAME: ``policy.name`` unless given)."""
        result, runs = evaluate(policy, scenarios, solvable, task=self.task, **options, **self.spec.sensors())
        save_trajectories(self.out / "trajectories" / f"{name or policy.name}.json", runs, self.task)
        return result

    def flagship(self, scenarios: Scenarios, solvable: np.ndarray) -> tuple[EvalResult, dict[str, Any]]:
        """An earlier run's flagship with the same settings, or a new one trained, evaluated and saved: its
        result and its card."""
        from nfarm.learning.dagger import DaggerSettings, default_runs, train_flagship

        dagger, runs = DaggerSettings(workers=self.settings.workers), default_runs(self.task)
        record = checkpoint(self.out, "flagship", flagship_settings(dagger, self.spec, runs))
        model = self.out / "models" / "flagship.npz"
        with self.timed("flagship"):
            done = finished(record)
            if done is not None and model.exists() and (self.out / "trajectories" / "flagship.json").exists():
                self.log("reusing the flagship of an earlier run with the same settings")
                return EvalResult(**done["result"]), done["card"]
            self.log("training the flagship (demonstrations + DAgger + heuristics)")
            flagship, report = train_flagship(dagger, task=self.task, progress=self.progress, runs=runs)
            result = self.evaluated(flagship, scenarios, solvable, name="flagship")
            with_evaluation(flagship, result, self.spec.drawn()).save(model)
            card = {
                "train_seconds": report.seconds,
                "expert_labels": report.expert_labels,
                "rounds": report.rounds,
                "heuristics": list(flagship.heuristics),
                "spec": asdict(flagship.spec),
                "decisions_per_second": result.steps / max(result.seconds, 1e-9),
                "runtime_ablation": heuristics_ablation(flagship, scenarios, solvable, task=self.task),
            }
            kept = {k: v for k, v in asdict(result).items() if v is not None}  # EvalResult(**kept) is result
            write_json(record, {"status": "ok", "result": kept, "card": card}, indent=2)
            return result, card

    def write(self, summary: dict[str, Any], scenarios: Scenarios, expert_runs: Any) -> None:
        """summary.json, the figures and REPORT.md."""
        write_json(self.out / "summary.json", summary, indent=2)
        _figures(self.out, summary, scenarios, expert_runs, self.task)
        atomic_write(self.out / "REPORT.md", lambda f: f.write(report_markdown(summary)))
        self.log(f"done: {self.out}/REPORT.md")


def flagship_settings(dagger: Any, spec: StudySpec, runs: int = 1) -> dict[str, Any]:
    """What fixes the flagship's checkpoint: its recipe (not its worker count; the DAgger runs it joins,
    where more than one), its safety layers (their names, escape's memory and their settings), the task
    and the scenarios and sensors it is evaluated on."""
    scenarios = {k: getattr(spec, k) for k in ("task", "n_scenarios", "scenario_seed", "noise", "noise_seed")}
    dagger = {**asdict(dagger), "workers": None, **({"runs": runs} if runs > 1 else {})}
    # the settings' fields under the upper-case names they had as module constants, so that an
    # earlier run's flagship checkpoint keeps its digest
    layers = {name.upper(): value for name, value in asdict(reactive.LAYER_SETTINGS).items()}
    names = {"HEURISTICS": heuristics.HEURISTICS, "LAYERS": heuristics.LAYERS, "MEMORY": heuristics.MEMORY}
    return {"dagger": dagger, "layers": {**layers, **names}, **scenarios}


def _teacher_record(name: str, demos: Demonstrations, result: EvalResult) -> dict[str, Any]:
    """The teacher's own success: over its runs under the paper's protocol and on the evaluation scenarios."""
    outcomes = demos.settings.get("teacher_outcomes", {})
    tried = sum(outcomes.values())
    evaluation = result.to_json()
    return {
        "name": name,
        "protocol": {
            "runs": tried,
            "outcomes": outcomes,
            "success": outcomes.get("success", 0) / tried if tried else None,
            "used_runs": demos.settings.get("runs"),
        },
        "evaluation": {"success": evaluation["rates"]["success"], "n": evaluation["n"]},
    }


def _stats(values: list[float]) -> dict[str, Any]:
    """Mean over seeds, the half-width of its 95% t interval (:func:`nfarm.experiments.engine.mean_ci`), the sample std
    (the spread the report and the figures show) and the values."""
    mean, ci95 = mean_ci(values)
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return {"mean": mean, "std": std, "ci95": ci95, "per_seed": values}


def _rate_stats(rows: list[dict[str, Any]], counts: str = "counts") -> dict[str, dict[str, Any]]:
    """:func:`_stats` of each outcome rate over the cells' rows, over all scenarios (or ``solvable_counts``)."""
    totals = [(row[counts], sum(row[counts].values())) for row in rows]
    return {o: _stats([c[o] / n if n else 0.0 for c, n in totals]) for o in OUTCOMES}


def _summary(
    settings: ReproduceSettings,
    per_seed: dict[str, list[dict[str, Any]]],
    baselines: dict[str, EvalResult],
    demos: Demonstrations,
    solvable: np.ndarray,
) -> dict[str, Any]:
    controllers = {}
    for name, rows in per_seed.items():
        spec = preset(name)
        controllers[name] = {
            "n_sets": spec.n_sets,
            "hidden": spec.hidden,
            "concentrated": spec.concentrated,
            "final_rms": _stats([row["final_rms"] for row in rows]),
            "rates": _rate_stats(rows),
            "solvable_rates": _rate_stats(rows, "solvable_counts"),
            "train_seconds_mean": float(np.mean([row["train_seconds"] for row in rows])),
            "decisions_per_second": float(
                sum(row["decisions"] for row in rows) / max(sum(row["eval_seconds"] for row in rows), 1e-9)
            ),
        }
    return {
        "task": KELLY1996.name,
        "settings": _settings_record(settings),
        "versions": {**versions(), "python": platform.python_version()},
        "scenarios": {"n": int(len(solvable)), "solvable": int(solvable.sum())},
        "demos": {"samples": len(demos), **demos.settings},
        "controllers": controllers,
        "baselines": {name: r.to_json() for name, r in baselines.items()},
        "claims": _claims(controllers),
    }


def _settings_record(settings: ReproduceSettings) -> dict[str, Any]:
    """The settings as summary.json records them; the default teacher is left out, as before teachers."""
    record = {**asdict(settings), "seeds": list(settings.seeds), "presets": list(settings.presets)}
    if record["teacher"] == DEFAULT_TEACHER:
        del record["teacher"]
    return record


def _claims(c: dict[str, Any]) -> dict[str, Any]:
    """The paper's findings, checked against this run's numbers."""

    def success(name: str) -> float:
        return c[name]["rates"]["success"]["mean"]

    def collision(name: str) -> float:
        return c[name]["rates"]["collision"]["mean"]

    out: dict[str, Any] = {}
    fnns = [n for n in c if n.startswith("fnn")]
    if fnns:
        best = max(fnns, key=success)
        out["best_controller"] = {
            "name": best,
            "success": success(best),
            "collision": collision(best),
            "paper_collision": 0.17,
        }
    if "fnn1" in c and any(n in c for n in ("fnn6", "fnn7")):
        fine = min(c[n]["final_rms"]["mean"] for n in ("fnn6", "fnn7") if n in c)
        coarse = c["fnn1"]["final_rms"]["mean"]
        out["more_sets_lower_rms"] = {
            "fnn1": coarse,
            "best_15_sets": fine,
            "reduction": 1 - fine / coarse,
            "paper_reduction": 0.5,
            "holds": bool(1 - fine / coarse >= 0.4),
        }
    pairs = [(u, k) for u, k in (("fnn2", "fnn3"), ("fnn4", "fnn5"), ("fnn6", "fnn7")) if u in c and k in c]
    if pairs:
        gains = {k: (success(k) - success(u)) / max(success(u), 1e-9) for u, k in pairs}
        out["concentrated_sets_gain"] = {
            "relative_success_gain": gains,
            "paper_gain": 0.25,
            "holds": bool(all(g > 0.25 for g in gains.values())),
        }
    if "mlp" in c and fnns:
        best = max(fnns, key=success)
        out["fuzzification_helps"] = {
            "mlp_success": success("mlp"),
            "best_fnn_success": success(best),
            "holds": bool(success(best) > success("mlp")),
        }
    return out


def _figures(
    out: Path,
    summary: dict[str, Any],
    scenarios: Scenarios,
    expert_runs: Any,
    task: Task,
) -> None:
    """The figures; Figure 11 draws successful runs of the best preset's first seed (the saved model)."""
    from nfarm.running import plots

    figures = out / "figures"
    c = summary["controllers"]
    names = list(c)
    plots.plot_rms(
        names,
        [c[n]["final_rms"]["mean"] for n in names],
        [c[n]["final_rms"]["std"] for n in names],
        figures / "fig10_rms_error.png",
    )
    plots.plot_outcomes(
        names + list(summary["baselines"]),
        *_outcome_rates(summary),
        figures / "fig12_outcomes.png",
        f"Outcomes over {summary['scenarios']['n']} random runs (mean ± std over seeds)",
    )
    for name in (n for n in names if preset(n).fuzzy):
        plots.plot_memberships(preset(name), figures / f"mf_{name}.png")
    best = summary["claims"].get("best_controller", {}).get("name")
    best_runs = [(best, load_trajectories(out / "trajectories" / f"{best}.json", task))] if best else []
    shown = _shown_runs(best_runs, expert_runs, scenarios)
    if shown:
        plots.plot_runs(shown, figures / "fig11_runs.png", task)


def _outcome_rates(summary: dict[str, Any]) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Figure 12's bars, per outcome: each controller's mean rate over seeds (its std the spread), then each
    baseline's rate (no spread)."""
    c, b = summary["controllers"], summary["baselines"]
    rates = {o: [c[n]["rates"][o]["mean"] for n in c] + [b[n]["rates"][o]["rate"] for n in b] for o in OUTCOMES}
    spread = {o: [c[n]["rates"][o]["std"] for n in c] + [0.0] * len(b) for o in OUTCOMES}
    return rates, spread


def _shown_runs(best: list[tuple[str, Any]], expert_runs: Any, scenarios: Scenarios) -> list[tuple]:
    """Figure 11's runs: the first two successful ones of the best preset (``best``: its name and runs, or
    nothing), the expert's making up the two."""
    shown: list[tuple] = []
    for who, runs in [*best, ("expert", expert_runs)]:
        for k in np.flatnonzero(runs.outcome == SUCCESS)[: 2 - len(shown)]:
            steps = len(runs.thetas[k]) - 1
            title = f"{who}, scenario {int(scenarios.ids[k])}: success in {steps} steps"
            shown.append((runs.thetas[k], scenarios.obstacle[k], scenarios.goal[k], title))
    return shown


def _rules_section(
    out: Path, settings: ReproduceSettings, scenarios: Scenarios, solvable: np.ndarray, task: Task, log, progress: bool
) -> dict[str, Any]:
    """Distil fnn7 and the flagship into rule bases at each budget; the study, its figure and the rule
    bases (``rules/<teacher>_<budget>.fll``)."""
    from nfarm.rules.study import rules_study
    from nfarm.running.plots import plot_rule_study

    names = [n for n in ("fnn7",) if n in settings.presets] + (["flagship"] if settings.flagship else [])
    teachers = {name: NeuroFuzzyController.load(out / "models" / f"{name}.npz", task) for name in names}
    log(f"distilling {', '.join(names) or 'nothing'} into rule bases")
    study = rules_study(teachers, scenarios, solvable, task=task, progress=progress, save_to=out / "rules")
    plot_rule_study(study, out / "figures" / "rules_success.png")
    return study


def _noise_sentence(noise: list[float] | None, seed: int | None) -> str:
    if noise is None:
        return ""
    return (
        f" Every controller and baseline sees noisy sensors ({noise[0]:g} rad, {noise[1]:g} m, noise seed {seed});"
        " the expert's verdicts are on exact sensors."
    )


def report_markdown(summary: dict[str, Any]) -> str:
    """REPORT.md: tables of every controller and the paper's claims checked."""
    teacher = summary.get("teacher")
    lines = [*_report_opening(summary), *report_table(summary)]
    if teacher is not None:
        lines += ["", *_teacher_lines(teacher)]
    lines += ["", "## The paper's findings, checked" + (f" (teacher: {teacher['name']})" if teacher else ""), ""]
    lines += _claim_lines(summary["claims"])
    if "flagship" in summary:
        lines.append(_flagship_line(summary["flagship"], summary["baselines"]["flagship"]["rates"]))
    lines += _ablation_lines(summary.get("flagship", {}).get("runtime_ablation"))
    if summary.get("rules"):
        from nfarm.rules.study import study_markdown

        lines += [
            "",
            "## Readable rules: the controllers distilled into rule bases",
            "",
            study_markdown(summary["rules"]),
        ]
        lines += ["Figure: `figures/rules_success.png`."]
    return "\n".join(lines + _timing_lines(summary["timings_seconds"]))


def _report_opening(summary: dict[str, Any]) -> list[str]:
    """REPORT.md's title and the run in one paragraph: scenarios, demonstrations, seeds, sensors."""
    s, settings, demos, teacher = summary["scenarios"], summary["settings"], summary["demos"], summary.get("teacher")
    runs = f"{demos.get('runs', '?')} expert runs"
    if teacher is not None:
        runs = f"{demos.get('runs', '?')} successful runs of the teacher {teacher['name']}"
    return [
        "# nfarm reproduce: Kelly, Challoo et al. (1996) on the TASK.md task",
        "",
        f"{s['n']} random scenarios (seed {settings['scenario_seed']}); the expert solves "
        f"{s['solvable']} of them. {demos['samples']} demonstration samples from "
        f"{runs} under the paper's protocol. Training seeds {settings['seeds']}; "
        "rates are mean ± std over seeds, in percent of all scenarios (summary.json adds each mean's "
        "95% t interval over seeds, `ci95`, as `nfarm study` reports it)."
        + _noise_sentence(settings.get("noise"), settings.get("noise_seed")),
        "",
    ]


def report_table(summary: dict[str, Any], solvable: bool = True, baselines: Sequence[str] | None = None) -> list[str]:
    """REPORT.md's table: a row per controller (mean ± std over seeds), then a row per baseline.

    ``solvable=False`` leaves out the last column (success over the expert-solvable scenarios), ``baselines``
    names the baseline rows to show, in the summary's order (default: all); the docs site's results page renders
    its table from a committed summary.json with these (docs/hooks.py).
    """
    lines = [
        "| controller | sets | hidden | final RMS | success | collision | joint_limit | timeout "
        + ("| success (solvable) |" if solvable else "|"),
        "|---|---|---|---|---|---|---|---|" + ("---|" if solvable else ""),
    ]
    for name, row in summary["controllers"].items():
        r, rs = row["rates"], row["solvable_rates"]
        lines.append(
            f"| {name} | {row['n_sets'] or 'crisp'}{' conc.' if row['concentrated'] else ''} | "
            f"{row['hidden']} | {row['final_rms']['mean']:.4f} ± {row['final_rms']['std']:.4f} | "
            + " | ".join(_pm(r[o]) for o in OUTCOMES)
            + (f" | {_pm(rs['success'])} |" if solvable else " |")
        )
    for name, row in summary["baselines"].items():
        if baselines is not None and name not in baselines:
            continue
        r, rs = row["rates"], row["solvable_rates"]
        lines.append(
            f"| {name} | - | - | - | "
            + " | ".join(f"{100 * r[o]['rate']:.1f}" for o in OUTCOMES)
            + (f" | {100 * rs['success']['rate']:.1f} |" if solvable else " |")
        )
    return lines


def _claim_lines(claims: dict[str, Any]) -> list[str]:
    """A bullet per finding of the paper this run's presets can test, with its verdict."""
    lines = []
    if "best_controller" in claims:
        x = claims["best_controller"]
        lines.append(
            f"- **Best controller collides in 17% of runs (paper).** Our best FNN by success is "
            f"{x['name']}: {100 * x['success']:.1f}% success, {100 * x['collision']:.1f}% collisions. "
            + ("Comparable." if collision_comparable(x) else "Not the same figure.")
            + " The rest of its runs end at a joint limit or stall, as the paper reports for its failures."
        )
    if "more_sets_lower_rms" in claims:
        x = claims["more_sets_lower_rms"]
        found = f"fnn1 {x['fnn1']:.4f} -> best 15-set {x['best_15_sets']:.4f}: {100 * x['reduction']:.0f}% lower."
        lines.append(_verdict("More fuzzy sets lower the RMS training error by ~50% (paper).", found, x["holds"]))
    if "concentrated_sets_gain" in claims:
        x = claims["concentrated_sets_gain"]
        gains = ", ".join(f"{k} {100 * v:+.0f}%" for k, v in x["relative_success_gain"].items())
        found = f"Relative success gain over the uniform preset of the same size: {gains}."
        claim = "Problem-aware (concentrated) sets improve performance by >25% (paper)."
        lines.append(_verdict(claim, found, x["holds"], "Not confirmed on every pair."))
    if "fuzzification_helps" in claims:
        x = claims["fuzzification_helps"]
        found = f"mlp {100 * x['mlp_success']:.1f}% success vs best FNN {100 * x['best_fnn_success']:.1f}%."
        lines.append(_verdict("A plain network without fuzzification fails to generalise (paper).", found, x["holds"]))
    return lines


def _verdict(claim: str, found: str, holds: bool, otherwise: str = "Not confirmed.") -> str:
    """A findings bullet: the paper's ``claim`` in bold, what this run ``found``, and whether it ``holds``."""
    return f"- **{claim}** {found} " + ("Confirmed." if holds else otherwise)


def _flagship_line(f: dict[str, Any], r: dict[str, Any]) -> str:
    """The findings' last bullet: the flagship (its summary record ``f``, its rates ``r``)."""
    return (
        f"- **Beyond the paper: the flagship** ({_network_words(f.get('spec', {}))}, "
        f"DAgger with {f['expert_labels']} expert labels, the heuristics "
        f"{', '.join(f.get('heuristics', []))}): {100 * r['success']['rate']:.1f}% success, "
        f"{100 * r['collision']['rate']:.1f}% "
        f"collisions, {100 * r['joint_limit']['rate']:.1f}% at a joint limit; "
        f"trained in {f['train_seconds']:.0f} s."
    )


def _ablation_lines(ablation: dict[str, dict[str, float]] | None) -> list[str]:
    """The flagship's heuristics, each removed at run time: a table, or nothing without an ablation."""
    if not ablation:
        return []
    lines = [
        "",
        "## The flagship's heuristics, each removed at run time",
        "",
        "| heuristics | success | collision | joint_limit | timeout |",
        "|---|---|---|---|---|",
    ]
    for label, fractions in ablation.items():
        cells = " | ".join(f"{100 * fractions[k]:.1f}" for k in ("success", "collision", "joint_limit", "timeout"))
        lines.append(f"| {label} | {cells} |")
    return lines


def _timing_lines(t: dict[str, float]) -> list[str]:
    """REPORT.md's end: the wall time of each part, and where the figures and models are."""
    return [
        "",
        "## Timings",
        "",
        f"expert on all scenarios {t['expert']:.1f} s, demonstrations {t['demos']:.1f} s, "
        f"training and evaluating every controller {t['controllers']:.1f} s"
        + (f", the teacher on all scenarios {t['teacher']:.1f} s" if "teacher" in t else "")
        + (f", the flagship {t['flagship']:.1f} s" if "flagship" in t else "")
        + f", total {t['total']:.1f} s.",
        "",
        "Figures: `figures/fig10_rms_error.png`, `figures/fig12_outcomes.png`, "
        "`figures/fig11_runs.png`, `figures/mf_*.png`. Models: `models/`.",
        "",
    ]


def _teacher_lines(teacher: dict[str, Any]) -> list[str]:
    """REPORT.md's section on a teacher other than the planner: what it is and its own success."""
    from nfarm.learning.teachers import describe

    p, e = teacher["protocol"], teacher["evaluation"]["success"]
    low, high = e["ci95"]
    counts = ", ".join(f"{k} {p['outcomes'][k]}" for k in OUTCOMES if k in p["outcomes"])
    own = (
        f"{100 * p['success']:.1f}% of its {p['runs']} runs under the paper's protocol ({counts})"
        if p["runs"]
        else "no protocol runs recorded"
    )
    return [
        f"## The teacher: {teacher['name']}",
        "",
        f"{describe(teacher['name'])} Its own success: {own}; only its successful runs are samples "
        f"(the first {p['used_runs']} of them fill the sample budget). On the evaluation scenarios it succeeds in "
        f"{100 * e['rate']:.1f}% [{100 * low:.1f}, {100 * high:.1f}] (its row above).",
    ]


COLLISION_TOLERANCE = 0.07  # the best FNN's collision rate within this of the paper's 17% is "comparable"


def collision_comparable(best: dict[str, Any]) -> bool:
    """The claims' ``best_controller`` record: does it collide about as often as the paper's (17%)?"""
    return abs(best["collision"] - best["paper_collision"]) < COLLISION_TOLERANCE


def claim_verdicts(claims: dict[str, Any]) -> dict[str, bool | None]:
    """Each of the paper's four findings, as REPORT.md judges it: True, False, or None where this run's
    presets cannot test it."""
    return {
        "more_sets_lower_rms": claims.get("more_sets_lower_rms", {}).get("holds"),
        "concentrated_sets_gain": claims.get("concentrated_sets_gain", {}).get("holds"),
        "fuzzification_helps": claims.get("fuzzification_helps", {}).get("holds"),
        "best_collides_like_paper": collision_comparable(claims["best_controller"])
        if "best_controller" in claims
        else None,
    }


def _pm(rate: dict[str, float]) -> str:
    return f"{100 * rate['mean']:.1f} ± {100 * rate['std']:.1f}"


def _network_words(spec: dict[str, Any]) -> str:
    """The flagship's network in words, from its spec (as recorded in the summary)."""
    words = f"{spec.get('n_sets', 15)} concentrated sets, local-centroid defuzzifier, "
    members, nodes = spec.get("members", 1), hidden_words(spec.get("hidden", 400), spec.get("layers", 1))
    if members > 1:
        return words + f"a committee of {members} rule bases of {nodes}"
    return words + nodes
