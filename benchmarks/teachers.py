"""The teacher behind the paper's numbers (issue 20, item 3): `nfarm reproduce` once per teacher, then one
table of every controller's success under each teacher (pooled over the training seeds, Wilson 95%
interval), the teacher's own success (under the paper's protocol, and on the evaluation scenarios) and
the paper's four findings as each run's REPORT.md judges them.

    python benchmarks/teachers.py --seeds 3 --epochs 2000 --n 1000 --out results/teachers

Each teacher's run is `OUT/TEACHER/` (summary.json, REPORT.md, models, figures), resumable as
`nfarm reproduce` is: run again with the same arguments and finished controllers are reused. The
table is written to `OUT/teachers.md` (for docs/peers.md) and `OUT/teachers.json`, and printed.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.experiments.engine import teacher_demos
from nfarm.experiments.reproduce import PAPER_PRESETS, ReproduceSettings, claim_verdicts, reproduce
from nfarm.learning.teachers import DEFAULT_TEACHER, TEACHERS, check_teacher
from nfarm.learning.train import DEFAULT_EPOCHS, versions
from nfarm.running.evaluate import wilson
from nfarm.running.rollout import default_workers
from nfarm.world.files import atomic_write, read_json, write_json
from nfarm.world.task import KELLY1996

CLAIMS = {
    "more_sets_lower_rms": "15 sets: RMS -50%",
    "concentrated_sets_gain": "conc. sets: +25%",
    "fuzzification_helps": "plain net worse",
    "best_collides_like_paper": "best collides ~17%",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="training seeds per controller (default 3)")
    parser.add_argument(
        "--epochs", type=int, default=DEFAULT_EPOCHS, help=f"training epochs (default {DEFAULT_EPOCHS})"
    )
    parser.add_argument("--n", type=int, default=1000, help="evaluation scenarios (default 1000)")
    parser.add_argument("--out", required=True, help="folder to write: one reproduce run per teacher, and the table")
    parser.add_argument("--presets", default=",".join(PAPER_PRESETS), help="comma-separated presets (default all)")
    parser.add_argument("--teachers", default=",".join(TEACHERS), help="comma-separated teachers (default all)")
    parser.add_argument("--workers", type=int, default=default_workers(), help="processes (default: all cores)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    args = parser.parse_args()
    teachers = [check_teacher(name.strip()) for name in args.teachers.split(",")]
    presets = tuple(name.strip() for name in args.presets.split(","))
    out = Path(args.out)
    rows = []
    for teacher in teachers:
        settings = ReproduceSettings(
            seeds=tuple(range(args.seeds)),
            n_scenarios=args.n,
            epochs=args.epochs,
            presets=presets,
            workers=args.workers,
            teacher=teacher,
        )
        summary = reproduce(out / teacher, settings, progress=not args.quiet)
        rows.append(row(teacher, summary, settings, out / teacher))
    table = markdown(rows, presets)
    settings = {"seeds": args.seeds, "epochs": args.epochs, "n": args.n, "presets": list(presets)}
    write_json(out / "teachers.json", {"settings": settings, "rows": rows, "versions": versions()}, indent=1)
    atomic_write(out / "teachers.md", lambda f: f.write(table))
    print(table)


def row(teacher: str, summary: dict[str, Any], settings: ReproduceSettings, folder: Path) -> dict[str, Any]:
    """One teacher's line: its own success, each controller's pooled success, the claims' verdicts."""
    n, seeds = summary["scenarios"]["n"], len(summary["settings"]["seeds"])
    controllers = {}
    for name, c in summary["controllers"].items():
        successes = int(round(sum(rate * n for rate in c["rates"]["success"]["per_seed"])))
        controllers[name] = {"success": successes / (n * seeds), "ci95": list(wilson(successes, n * seeds))}
    if teacher == DEFAULT_TEACHER:
        protocol = expert_protocol(settings, folder)
        evaluation = summary["baselines"]["expert"]["rates"]["success"]
    else:
        protocol = summary["teacher"]["protocol"]
        evaluation = summary["teacher"]["evaluation"]["success"]
    return {
        "teacher": teacher,
        "protocol": protocol,
        "evaluation": {"success": evaluation["rate"], "ci95": evaluation["ci95"], "n": n},
        "samples": summary["demos"]["samples"],
        "controllers": controllers,
        "claims": claim_verdicts(summary["claims"]),
    }


def expert_protocol(settings: ReproduceSettings, folder: Path) -> dict[str, Any]:
    """The planner's own outcomes under the paper's protocol, which the default run does not record
    (its files stay as they were): its demonstrations drawn again, checked to be the run's."""
    cache = folder / "expert_protocol.json"
    if cache.exists():
        return read_json(cache)
    demos = teacher_demos(DEFAULT_TEACHER, settings.samples, settings.demo_seed, KELLY1996, settings.workers)
    from nfarm.learning.demos import Demonstrations

    recorded = Demonstrations.load(folder / "demos.npz")
    if not (np.array_equal(demos.obs, recorded.obs) and np.array_equal(demos.actions, recorded.actions)):
        raise RuntimeError("the expert's demonstrations drawn again differ from the run's")
    outcomes = demos.settings["teacher_outcomes"]
    tried = sum(outcomes.values())
    protocol = {
        "runs": tried,
        "outcomes": outcomes,
        "success": outcomes["success"] / tried,
        "used_runs": demos.settings["runs"],
    }
    write_json(cache, protocol, indent=1)
    return protocol


def markdown(rows: list[dict[str, Any]], presets: tuple[str, ...]) -> str:
    """The table for docs/peers.md: success in percent [95% interval]."""
    head = ["teacher", "own success: protocol runs", "own success: evaluation", *presets, *CLAIMS.values()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        p, e = r["protocol"], r["evaluation"]
        cells = [
            f"`{r['teacher']}`",
            f"{100 * p['success']:.1f} ({p['outcomes']['success']} of {p['runs']})",
            _pct(e["success"], e["ci95"]),
        ]
        cells += [_pct(**r["controllers"][name]) if name in r["controllers"] else "—" for name in presets]
        cells += [{True: "holds", False: "fails", None: "—"}[r["claims"][key]] for key in CLAIMS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pct(success: float, ci95: list[float]) -> str:
    return f"{100 * success:.1f} [{100 * ci95[0]:.1f}, {100 * ci95[1]:.1f}]"


if __name__ == "__main__":
    main()
