"""The paper's future work: how many demonstration samples are enough?

Success, collision and RMS training error against the number of samples, for a
uniform and a concentrated partition of the same size, over several seeds. Each
seed records one demonstration set as large as the largest size, and every size
trains on its first n samples, so the sizes are nested.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from nfarm.experiments.engine import Figure, StudySpec, run_study
from nfarm.learning.train import DEFAULT_EPOCHS, versions
from nfarm.world.files import atomic_write, write_json
from nfarm.world.scenarios import EVALUATION_SCENARIOS, EVALUATION_SEED

QUICK_SIZES = (250, 500, 1000, 2150, 5000)
FULL_SIZES = (250, 500, 1000, 2150, 5000, 10000, 20000)


@dataclass(frozen=True)
class SampleStudySettings:
    sizes: tuple[int, ...] = QUICK_SIZES
    presets: tuple[str, ...] = ("fnn6", "fnn7")
    """A uniform and a concentrated partition of the same size (15 sets, 100 hidden)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds of each preset and size: each seed records its own demonstrations and trains its own model."""
    n_scenarios: int = 300
    """Evaluation scenarios of each model."""
    scenario_seed: int = EVALUATION_SEED
    epochs: int = DEFAULT_EPOCHS
    """Training epochs of each model."""

    @classmethod
    def full(cls) -> SampleStudySettings:
        return cls(sizes=FULL_SIZES, seeds=(0, 1, 2, 3, 4), n_scenarios=EVALUATION_SCENARIOS)

    def to_spec(self) -> StudySpec:
        """The study as a grid (``studies/samples.toml`` is the same grid): each seed's demonstrations are nested."""
        return StudySpec(
            name="samples",
            presets=self.presets,
            samples=tuple(sorted(self.sizes)),
            seeds=self.seeds,
            train={"epochs": self.epochs},
            n_scenarios=self.n_scenarios,
            scenario_seed=self.scenario_seed,
            figures=(Figure("samples.png", x="samples", y=("success", "final_rms"), log_x=True),),
            description="How many demonstration samples are enough? Each seed records one demonstration set "
            "as large as the largest size; every size trains on its first n samples.",
        )


def sample_study(
    out: str | Path,
    settings: SampleStudySettings = SampleStudySettings(),
    *,
    progress: bool = True,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
) -> dict[str, Any]:
    """Run the study's grid; writes the grid's outputs and ``out``/samples.json, SAMPLES.md, samples.png."""
    out = Path(out)
    result = run_study(settings.to_spec(), out, backend=backend, workers=workers, address=address, progress=progress)
    if result.failed:
        first = result.failed[0]
        from nfarm.errors import NfarmError

        raise NfarmError(f"{len(result.failed)} cell(s) failed, first {first['cell']}: {first['error']}")
    summary = {
        "settings": {**asdict(settings)},
        "versions": versions(),
        "table": result.table,
        "cells": [
            {
                k: r[k]
                for k in ("preset", "samples", "seed", "final_rms", "success", "collision", "joint_limit", "timeout")
            }
            for r in result.rows
        ],
        "answer": _answer(result.table, settings),
        "seconds": result.seconds,
    }
    write_json(out / "samples.json", summary, indent=2)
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


def samples_table(summary: dict[str, Any]) -> list[str]:
    """SAMPLES.md's table: a row per preset and sample count, mean ± 95% interval over seeds (percent of runs);
    docs/studies.md renders its tables from the committed summaries with it (docs/hooks.py)."""
    lines = [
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
            + f" | {r['final_rms']:.4f} ± {r['final_rms_ci']:.4f} |"
        )
    return lines


def _markdown(summary: dict[str, Any]) -> str:
    s = summary["settings"]
    lines = [
        "# How many demonstration samples are enough?",
        "",
        f"{s['n_scenarios']} evaluation scenarios (seed {s['scenario_seed']}), seeds {s['seeds']}, "
        f"{s['epochs']} full-batch epochs; mean ± 95% interval over seeds (percent of runs).",
        "",
        *samples_table(summary),
        "",
        "## Answer",
        "",
    ]
    for name, a in summary["answer"].items():
        lines.append(
            f"- {name}: success stops improving (within the 95% interval of the best, "
            f"{100 * a['best_success']:.1f}% at {a['best_size']}) from **{a['enough']} samples** on."
        )
    return "\n".join(lines) + "\n"
