"""How well distilled rule bases drive: per teacher and rule budget, the rules' size, their agreement
with the teacher on the states they visit, and closed-loop outcomes with and without the safety layers,
beside the teacher's own under the same conditions.

``nfarm reproduce --rules`` runs it on the experiment's scenarios (fnn7, and the flagship with
``--flagship``); ``benchmarks/rules_distill.py`` runs it on saved models.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.controllers import with_heuristics
from nfarm.control.heuristics import HEURISTICS
from nfarm.rules.distill import DistillSettings, distill, teacher_labels
from nfarm.rules.fll import save_fll
from nfarm.running.evaluate import evaluate
from nfarm.world.scenarios import Scenarios
from nfarm.world.task import KELLY1996, Task

BUDGETS = (32, 64, 128, 256, 512)
CONDITIONS = {"none": (), "all": HEURISTICS}
"""The safety layers each policy runs with: none, and the flagship's six."""


def agreement(rules: Any, teacher: Any, runs: Any, scenarios: Scenarios, task: Task = KELLY1996) -> dict[str, Any]:
    """Open-loop agreement on the states the rules' runs visited: RMS of delta theta and the share of
    decisions whose sign matches the teacher's, per joint."""
    from nfarm.learning.dagger import visited_states

    obs = np.concatenate(visited_states(runs.thetas, scenarios, task=task))
    kept, labels = teacher_labels(teacher, obs, task)
    mine = rules.act(kept)
    return {
        "states": int(len(kept)),
        "rms": np.sqrt(np.mean((mine - labels) ** 2, axis=0)).tolist(),
        "sign_agreement": np.mean(np.sign(mine) == np.sign(labels), axis=0).tolist(),
    }


def outcomes(policy: Any, scenarios: Scenarios, solvable: np.ndarray, task: Task = KELLY1996) -> dict[str, Any]:
    """Outcome rates with 95% intervals under each condition of ``CONDITIONS``, and the runs without layers."""
    found, bare = {}, None
    for label, names in CONDITIONS.items():
        result, runs = evaluate(with_heuristics(policy, names), scenarios, solvable, task=task)
        found[label] = {"rates": result.rates(), "solvable_rates": result.rates(solvable=True), "n": result.n}
        bare = runs if not names else bare
    return {"conditions": found, "runs": bare}


def rules_study(
    teachers: dict[str, Any],
    scenarios: Scenarios,
    solvable: np.ndarray,
    *,
    budgets: tuple[int, ...] = BUDGETS,
    settings: DistillSettings | None = None,
    task: Task = KELLY1996,
    progress: bool = False,
    save_to: Path | None = None,
) -> dict[str, Any]:
    """Distil each teacher at each budget and measure (see the module's docstring); JSON-ready.
    ``save_to``: a folder where each rule base is written, as ``<teacher>_<budget>.fll``."""
    settings = settings or DistillSettings()
    report: dict[str, Any] = {"settings": asdict(settings), "budgets": list(budgets), "teachers": {}}
    if save_to is not None:
        Path(save_to).mkdir(parents=True, exist_ok=True)
    for name, teacher in teachers.items():
        own = outcomes(teacher, scenarios, solvable, task)
        rows = []
        for budget in budgets:
            start = time.perf_counter()
            rules, distilled = distill(teacher, replace(settings, max_rules=budget), task=task)
            seconds = time.perf_counter() - start
            if save_to is not None:
                save_fll(Path(save_to) / f"{name}_{budget}.fll", rules)
            measured = outcomes(rules, scenarios, solvable, task)
            rows.append(
                {
                    "budget": budget,
                    "rules": len(rules),
                    "mean_antecedents": rules.mean_antecedents(),
                    "samples": distilled.samples,
                    "distill_seconds": seconds,
                    "escape": distilled.escape,
                    "agreement": agreement(rules, teacher, measured["runs"], scenarios, task),
                    "conditions": measured["conditions"],
                }
            )
            if progress:
                rates = {k: v["rates"]["success"]["rate"] for k, v in measured["conditions"].items()}
                print(
                    f"{name}, {budget} rules: {len(rules)} rules, success without layers "
                    f"{100 * rates['none']:.1f}%, with all {100 * rates['all']:.1f}% ({seconds:.0f} s)",
                    flush=True,
                )
        report["teachers"][name] = {"teacher": own["conditions"], "rows": rows}
    return report


def study_markdown(report: dict[str, Any]) -> str:
    """The study as Markdown tables, one per teacher."""
    lines = []
    for name, found in report["teachers"].items():
        lines += [
            f"### Distilled from {name}",
            "",
            "| rules | antecedents / rule | RMS dtheta (rad) | sign agreement | success, no layers | "
            "collision | joint_limit | timeout | success, all six layers | collision | timeout |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for row in found["rows"]:
            lines.append(_row(str(row["rules"]), f"{row['mean_antecedents']:.2f}", row["agreement"], row["conditions"]))
        lines.append(_row(f"{name} itself", "—", None, found["teacher"]))
        lines.append("")
    return "\n".join(lines)


def _row(label: str, antecedents: str, agreement_: dict | None, conditions: dict) -> str:
    def pct(c: str, outcome: str) -> str:
        rate = conditions[c]["rates"][outcome]
        return f"{100 * rate['rate']:.1f}"

    def ci(c: str) -> str:
        rate = conditions[c]["rates"]["success"]
        low, high = rate["ci95"]
        return f"**{100 * rate['rate']:.1f}** [{100 * low:.1f}, {100 * high:.1f}]"

    rms = " / ".join(f"{x:.4f}" for x in agreement_["rms"]) if agreement_ else "—"
    sign = " / ".join(f"{x:.2f}" for x in agreement_["sign_agreement"]) if agreement_ else "—"
    return (
        f"| {label} | {antecedents} | {rms} | {sign} | {ci('none')} | {pct('none', 'collision')} | "
        f"{pct('none', 'joint_limit')} | {pct('none', 'timeout')} | {ci('all')} | {pct('all', 'collision')} | "
        f"{pct('all', 'timeout')} |"
    )
