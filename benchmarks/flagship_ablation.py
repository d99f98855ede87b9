"""What each part of the flagship buys: every variant trained and evaluated on the same scenarios.

    python benchmarks/flagship_ablation.py --out benchmarks/results/ablation.json

Variants (all on the 1000 scenarios `nfarm reproduce` uses, seed 2026):
  fnn7                      the paper's preset, plain imitation of 2150 demonstrations
  fnn7 + heuristics         the same model with the safety layers
  flagship, imitation       the flagship network (15 concentrated sets, 400 hidden, local centroid), no DAgger
  flagship, imitation + h.  the same with the safety layers
  DAgger                    DAgger rounds, collected and deployed without heuristics
  DAgger + heuristics       the flagship (`nfarm fit` defaults)
  ... with centroid         the flagship trained with the paper's centroid defuzzifier
  ... with learned centres  the flagship with input centres trained jointly (ANFIS)
  ... without mining        DAgger labelling the first 250 of 250 learner runs instead of the
                            failures first among 1000
and the flagship with each heuristic removed at run time. It also measures how often the
flagship's output memberships have two separate peaks, and what each defuzzifier makes of
those decisions. Takes about an hour and a half on 2 cores; ``--flagship M --runtime-only``
evaluates a trained flagship and its heuristics alone (about a minute).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from nfarm.control.fuzzy import centroid, local_centroid, preset
from nfarm.control.heuristics import HEURISTICS
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.expert.planner import Expert
from nfarm.learning.dagger import FLAGSHIP, DaggerSettings, train_flagship
from nfarm.learning.demos import make_demos
from nfarm.learning.train import TrainSettings, train_preset
from nfarm.running.evaluate import evaluate, expert_verdicts
from nfarm.world.files import write_json
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996 as T


def bimodality(model, runs, scenarios, limit=20000):
    """How often an output variable has two separate peaks, and each defuzzifier's error there
    (against the expert's move), over ``limit`` decisions drawn at random from the runs."""
    obs = np.concatenate(
        [T.observe(t[:-1], scenarios.obstacle[k], scenarios.goal[k]) for k, t in enumerate(runs.thetas)]
    )
    obs = obs[np.random.default_rng(0).permutation(len(obs))[:limit]]
    y = model.network.memberships(obs, model.task).reshape(len(obs), 3, -1)
    peak = y.argmax(-1)
    far = np.abs(np.arange(y.shape[-1]) - peak[..., None]) >= 3
    second = np.where(far, y, 0).max(-1)
    two_peaks = second >= 0.5 * y.max(-1)
    expert = Expert().best_moves(obs)[0]
    centres = model.spec.output_centres()
    scale = 2 * T.max_step
    error = {}
    for name, rule in (("centroid", centroid), ("local", local_centroid)):
        command = (rule(y, centres) - 0.5) * scale
        error[name] = float(np.abs(command - expert)[two_peaks].mean()) if two_peaks.any() else 0.0
    return {
        "decisions": int(len(obs)),
        "two_peak_fraction": float(two_peaks.any(-1).mean()),
        "mean_abs_error_at_two_peaks_rad": error,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/ablation.json")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--flagship", help="a trained flagship model to reuse instead of training one")
    parser.add_argument(
        "--runtime-only", action="store_true", help="with --flagship: only the flagship and its heuristics"
    )
    args = parser.parse_args()
    if args.runtime_only and not args.flagship:
        parser.error("--runtime-only needs --flagship")
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(2026))
    solvable, _ = expert_verdicts(scenarios, progress=True)
    rows = []

    def record(name, model, seconds, labels=0):
        result, runs = evaluate(model, scenarios, solvable)
        rows.append(
            {
                "variant": name,
                "train_seconds": None if seconds is None else round(seconds, 1),
                "expert_labels": labels,
                **{k: v / result.n for k, v in result.counts.items()},
            }
        )
        print(json.dumps(rows[-1]), flush=True)
        return runs

    variants = [("DAgger + heuristics (flagship)", None if args.flagship else DaggerSettings())]
    if not args.runtime_only:
        start = time.perf_counter()
        demos = make_demos(2150, rng=np.random.default_rng(0), workers=2)
        fnn7, _ = train_preset(preset("fnn7"), demos, TrainSettings())
        seconds = time.perf_counter() - start
        record("fnn7 (paper, imitation)", fnn7, seconds)
        record("fnn7 + heuristics", fnn7.with_(heuristics=HEURISTICS), seconds)
        variants = [
            ("flagship net, imitation only", DaggerSettings(iterations=0, heuristics=())),
            ("flagship net, imitation + heuristics", DaggerSettings(iterations=0)),
            ("DAgger, no heuristics", DaggerSettings(heuristics=())),
            *variants,
            ("flagship without mining", DaggerSettings(candidates_per_iteration=250)),
            (
                "flagship with centroid defuzzifier",
                DaggerSettings(spec=dataclasses.replace(FLAGSHIP, defuzzifier="centroid")),
            ),
            (
                "flagship with learned centres",
                DaggerSettings(spec=dataclasses.replace(FLAGSHIP, members=1), learn_centres=True),
            ),
        ]
    for name, settings in variants:
        if settings is None:
            model = NeuroFuzzyController.load(args.flagship)
            seconds, labels = model.card.get("train_seconds"), model.card["expert_labels"]  # older files only
        else:
            model, report = train_flagship(settings)
            seconds, labels = report.seconds, report.expert_labels
        runs = record(name, model, seconds, labels)
        if name.startswith("DAgger + heuristics"):
            flagship, flagship_runs = model, runs
            for dropped in HEURISTICS:
                kept = tuple(h for h in HEURISTICS if h != dropped)
                record(f"flagship without '{dropped}'", model.with_(heuristics=kept), seconds, labels)
    summary = {"rows": rows, "bimodality": bimodality(flagship, flagship_runs, scenarios)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, summary, indent=2)
    print(json.dumps(summary["bimodality"]))


if __name__ == "__main__":
    main()
