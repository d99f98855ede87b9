"""Distilled rule bases measured: per teacher and rule budget, size, open-loop agreement and closed-loop
outcomes without and with the six safety layers, beside the teacher's own (``nfarm.rules.study``).

    python benchmarks/rules_distill.py --teachers results/models/flagship.npz results/models/fnn7.npz \
        --out benchmarks/results/rules.json --figure docs/rules_success.png

Teachers measured apart (one process each, on two cores) join with
``--combine a.json b.json --out rules.json --figure ...``.

1000 scenarios drawn with ``--seed`` (default 2026, the README's); the expert's verdicts say which are
solvable. About 3 minutes a distillation on 2 cores at the default settings.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from nfarm.control.controllers import load_policy
from nfarm.learning.train import versions
from nfarm.rules.study import BUDGETS, rules_study, study_markdown
from nfarm.running.evaluate import expert_verdicts
from nfarm.running.plots import plot_rule_study
from nfarm.world.files import write_json
from nfarm.world.scenarios import sample_scenarios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teachers", nargs="+", help="model files (or policy names) to distil")
    parser.add_argument("--combine", nargs="+", help="join the teachers of earlier reports instead")
    parser.add_argument("--budgets", default=",".join(map(str, BUDGETS)), help="comma-separated rule budgets")
    parser.add_argument("--n", type=int, default=1000, help="evaluation scenarios")
    parser.add_argument("--seed", type=int, default=2026, help="scenario seed")
    parser.add_argument("--out", required=True, help="JSON file to write")
    parser.add_argument("--figure", help="PNG of success against rule count")
    parser.add_argument("--rules-dir", help="folder to write each rule base to, as <teacher>_<budget>.fll")
    args = parser.parse_args()
    report = combine([json.loads(Path(p).read_text()) for p in args.combine]) if args.combine else measure(args)
    write_json(args.out, report, indent=1)
    if args.figure:
        plot_rule_study(report, args.figure)
    print(study_markdown(report))


def combine(reports: list[dict]) -> dict:
    """One report holding every teacher of ``reports`` (measured on the same scenarios)."""
    first = reports[0]
    if any(r["scenarios"] != first["scenarios"] or r["settings"] != first["settings"] for r in reports):
        raise SystemExit("the reports were measured on other scenarios or settings")
    teachers = {name: found for r in reports for name, found in r["teachers"].items()}
    files = [f for r in reports for f in r["teachers_files"]]
    return {**first, "teachers": teachers, "teachers_files": files, "seconds": sum(r["seconds"] for r in reports)}


def measure(args: argparse.Namespace) -> dict:
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed))
    solvable, _ = expert_verdicts(scenarios, progress=True)
    teachers = {}
    for name in args.teachers:
        policy = load_policy(name)
        teachers[policy.name] = policy
    start = time.perf_counter()
    budgets = tuple(int(b) for b in args.budgets.split(","))
    report = rules_study(teachers, scenarios, solvable, budgets=budgets, progress=True, save_to=args.rules_dir)
    report.update(
        scenarios={"seed": args.seed, "n": args.n, "solvable": int(solvable.sum())},
        teachers_files=args.teachers,
        seconds=time.perf_counter() - start,
        versions=versions(),
    )
    return report


if __name__ == "__main__":
    main()
