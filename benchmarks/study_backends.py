"""Wall time of a study on the local pool and on Ray, and of a rerun that skips every cell.

    python benchmarks/study_backends.py --spec studies/smoke.toml --out benchmarks/results/study_backends.json

Runs ``nfarm study`` four times as a user would (fresh processes, into fresh folders):
local, local again (every cell skipped), Ray (a local instance), Ray again; checks that
both backends wrote the same results.csv. The expert's verdicts are warmed first, so every
run times the cells, not the planner's one-off work on the scenarios.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from nfarm.experiments.engine import load_spec
from nfarm.world.files import write_json


def nfarm_study(spec: str, out: Path, *extra: str) -> float:
    start = time.perf_counter()
    command = [sys.executable, "-m", "nfarm.apps.cli", "study", spec, "--out", str(out), "--quiet", *extra]
    subprocess.run(command, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default="studies/smoke.toml")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default="benchmarks/results/study_backends.json")
    args = parser.parse_args()
    spec = load_spec(args.spec)
    workers = ["--workers", str(args.workers)]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        import numpy as np

        from nfarm.running.evaluate import expert_verdicts
        from nfarm.world.scenarios import sample_scenarios

        expert_verdicts(sample_scenarios(spec.n_scenarios, rng=np.random.default_rng(spec.scenario_seed)))
        seconds = {
            "local": nfarm_study(args.spec, root / "local", *workers),
            "local_rerun": nfarm_study(args.spec, root / "local", *workers),
            "ray": nfarm_study(args.spec, root / "ray", "--backend", "ray", *workers),
            "ray_rerun": nfarm_study(args.spec, root / "ray", "--backend", "ray", *workers),
        }
        same = (root / "local" / "results.csv").read_bytes() == (root / "ray" / "results.csv").read_bytes()
    record = {
        "spec": args.spec,
        "cells": len(spec.cells()),
        "workers": args.workers,
        "seconds": seconds,
        "same_results_csv": same,
        "load_average": os.getloadavg(),
    }
    write_json(args.out, record, indent=2)
    print(record)


if __name__ == "__main__":
    main()
