"""The paper's future work: how many demonstration samples are enough?

Success, collision and RMS training error against the number of samples, for a
uniform and a concentrated partition of the same size, over several seeds. Each
seed records one demonstration set as large as the largest size, and every size
trains on its first n samples, so the sizes are nested.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.demos import Demonstrations, make_demos
from nfarm.evaluate import evaluate, expert_verdicts
from nfarm.files import atomic_write, write_json
from nfarm.fuzzy import preset
from nfarm.rollout import default_workers
from nfarm.scenarios import sample_scenarios
from nfarm.task import KELLY1996, Task
from nfarm.train import TrainSettings, fit, versions

QUICK_SIZES = (250, 500, 1000, 2150, 5000)
FULL_SIZES = (250, 500, 1000, 2150, 5000, 10000, 20000)
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


@dataclass(frozen=True)
class SampleStudySettings:
    sizes: tuple[int, ...] = QUICK_SIZES
    presets: tuple[str, ...] = ("fnn6", "fnn7")
    """A uniform and a concentrated partition of the same size (15 sets, 100 hidden)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    n_scenarios: int = 300
    scenario_seed: int = 2026
    epochs: int = 2000

    @classmethod
    def full(cls) -> SampleStudySettings:
        return cls(sizes=FULL_SIZES, seeds=(0, 1, 2, 3, 4), n_scenarios=1000)


def _ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t interval over seeds."""
    mean = float(np.mean(values))
    if len(values) < 2:
        return mean, 0.0
    t = T95.get(len(values) - 1, 1.96)
    return mean, float(t * np.std(values, ddof=1) / math.sqrt(len(values)))


def sample_study(
    out: str | Path,
    settings: SampleStudySettings = SampleStudySettings(),
    *,
    task: Task = KELLY1996,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the study; writes ``out``/samples.json, SAMPLES.md and samples.png."""
    from tqdm import tqdm

    out = Path(out)
    start = time.perf_counter()
    scenarios = sample_scenarios(settings.n_scenarios, rng=np.random.default_rng(settings.scenario_seed), task=task)
    solvable, _ = expert_verdicts(scenarios, task=task, progress=progress)
    cells = []
    bar = tqdm(
        total=len(settings.seeds) * len(settings.sizes) * len(settings.presets),
        desc="sample study",
        unit="model",
        disable=not progress,
    )
    for seed in settings.seeds:
        demos = make_demos(max(settings.sizes), rng=np.random.default_rng(seed), task=task, workers=default_workers())
        for n in settings.sizes:
            subset = Demonstrations(demos.obs[:n], demos.actions[:n], demos.episode[:n], demos.settings)
            for name in settings.presets:
                model, report = fit(preset(name), subset, TrainSettings(epochs=settings.epochs, seed=seed), task=task)
                result, _ = evaluate(model, scenarios, solvable, task=task)
                cells.append(
                    {
                        "preset": name,
                        "samples": n,
                        "seed": seed,
                        "rms": report.final_rms,
                        **{k: v / result.n for k, v in result.counts.items()},
                    }
                )
                bar.update()
    bar.close()
    table = []
    for name in settings.presets:
        for n in settings.sizes:
            rows = [c for c in cells if c["preset"] == name and c["samples"] == n]
            row: dict[str, Any] = {"preset": name, "samples": n, "seeds": len(rows)}
            for key in ("success", "collision", "joint_limit", "timeout", "rms"):
                row[key], row[f"{key}_ci"] = _ci([r[key] for r in rows])
            table.append(row)
    summary = {
        "settings": {**asdict(settings)},
        "versions": versions(),
        "table": table,
        "cells": cells,
        "answer": _answer(table, settings),
        "seconds": time.perf_counter() - start,
    }
    write_json(out / "samples.json", summary, indent=2)
    from nfarm.plots import plot_sample_study

    plot_sample_study(table, out / "samples.png")
    atomic_write(out / "SAMPLES.md", lambda f: f.write(_markdown(summary)))
    return summary


def _answer(table: list[dict[str, Any]], settings: SampleStudySettings) -> dict[str, Any]:
    """Per preset, the smallest size whose mean success is within the 95% interval of the best size's."""
    answer = {}
    for name in settings.presets:
        rows = [r for r in table if r["preset"] == name]
        best = max(rows, key=lambda r: r["success"])
        enough = min(
            (r for r in rows if r["success"] >= best["success"] - best["success_ci"]), key=lambda r: r["samples"]
        )
        answer[name] = {"enough": enough["samples"], "best_size": best["samples"], "best_success": best["success"]}
    return answer


def _markdown(summary: dict[str, Any]) -> str:
    s = summary["settings"]
    lines = [
        "# How many demonstration samples are enough?",
        "",
        f"{s['n_scenarios']} evaluation scenarios (seed {s['scenario_seed']}), seeds {s['seeds']}, "
        f"{s['epochs']} full-batch epochs; mean ± 95% interval over seeds (percent of runs).",
        "",
        "| preset | samples | success | collision | joint_limit | timeout | final RMS |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary["table"]:
        lines.append(
            f"| {r['preset']} | {r['samples']} | "
            + " | ".join(
                f"{100 * r[k]:.1f} ± {100 * r[k + '_ci']:.1f}"
                for k in ("success", "collision", "joint_limit", "timeout")
            )
            + f" | {r['rms']:.4f} ± {r['rms_ci']:.4f} |"
        )
    lines += ["", "## Answer", ""]
    for name, a in summary["answer"].items():
        lines.append(
            f"- {name}: success stops improving (within the 95% interval of the best, "
            f"{100 * a['best_success']:.1f}% at {a['best_size']}) from **{a['enough']} samples** on."
        )
    return "\n".join(lines) + "\n"
