"""How the cost grows: `nfarm rollout` time and peak memory against the number of scenarios, and
decision latency against the preset's size (fnn1 .. fnn7, plain and with every heuristic).

    python benchmarks/scaling.py --model fnn7.npz --out benchmarks/results/scaling.json

Each rollout runs as a fresh `nfarm rollout` process (start-up and the streamed trajectory file
included, the file deleted afterwards), which reports its own peak RSS (ru_maxrss). Latencies are
medians of repeated loops on controllers of each preset's shape (random weights: the arithmetic
does not depend on them). Timings drift with the machine's load, which is recorded.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nfarm.control.fuzzy import PRESETS
from nfarm.control.heuristics import HEURISTICS
from nfarm.control.network import RuleNetwork, n_inputs, n_outputs
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.experiments.bench import BenchSettings, Timer
from nfarm.world.files import write_json
from nfarm.world.scenarios import sample_scenarios, save_scenarios
from nfarm.world.task import KELLY1996

# `nfarm ...` that reports its own peak RSS [KiB] as the last line of stderr
CHILD = (
    "import resource, sys; from nfarm.apps.cli import main; code = main(sys.argv[1:]); "
    "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(code)"
)


def rollout_scaling(model: str, sizes: list[int]) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            scenarios, runs = Path(tmp) / f"s{n}.json", Path(tmp) / f"r{n}.json"
            save_scenarios(scenarios, sample_scenarios(n, rng=np.random.default_rng(2026)))
            command = [sys.executable, "-c", CHILD, "rollout", "--quiet", "--policy", model]
            command += ["--scenarios", str(scenarios), "--out", str(runs)]
            start = time.perf_counter()
            child = subprocess.run(command, check=True, capture_output=True, text=True)
            seconds = time.perf_counter() - start
            peak_kib = int(child.stderr.strip().splitlines()[-1])
            size = runs.stat().st_size
            runs.unlink()
            rows.append({"scenarios": n, "seconds": seconds, "peak_rss_mb": peak_kib / 1024, "file_mb": size / 1e6})
            print(rows[-1], flush=True)
    return rows


def latency_by_preset(quick: bool) -> list[dict]:
    rng = np.random.default_rng(0)
    timer = Timer(BenchSettings.make(quick))
    sc = sample_scenarios(1000, rng=rng)
    obs = KELLY1996.observe(sc.theta0, sc.obstacle, sc.goal)
    rows = []
    for name, spec in PRESETS.items():
        network = RuleNetwork(
            spec,
            rng.normal(0, 1, (spec.hidden, n_inputs(spec))),
            rng.normal(0, 1, spec.hidden),
            rng.normal(0, 1, (n_outputs(spec), spec.hidden)),
            rng.normal(0, 1, n_outputs(spec)),
        )
        model = NeuroFuzzyController(network)
        guarded = model.with_(heuristics=HEURISTICS)
        rows.append(
            {
                "preset": name,
                "inputs": n_inputs(spec),
                "hidden": spec.hidden,
                "outputs": n_outputs(spec),
                "batch1_us": 1e6 * timer(lambda m=model: m.act(obs[:1])),
                "batch1_heuristics_us": 1e6 * timer(lambda m=guarded: m.act(obs[:1])),
                "batch1000_per_s": 1000 / timer(lambda m=model: m.act(obs)),
            }
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="model file to roll out (e.g. a trained fnn7)")
    parser.add_argument("--sizes", default="10,100,1000,10000,100000", help="comma-separated scenario counts")
    parser.add_argument("--out", default="benchmarks/results/scaling.json")
    parser.add_argument("--quick", action="store_true", help="fewer timing repeats")
    args = parser.parse_args()
    result = {
        "load_average": list(os.getloadavg()),
        "cpus": os.cpu_count(),
        "latency_by_preset": latency_by_preset(args.quick),
        "rollout": rollout_scaling(args.model, [int(n) for n in args.sizes.split(",")]),
    }
    result["load_average_after"] = list(os.getloadavg())
    write_json(args.out, result, indent=1)


if __name__ == "__main__":
    main()
