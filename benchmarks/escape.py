"""What the ``escape`` heuristic does for a model: outcomes with and without it, how often it
acts, who drives, which drivers matter, and its two constants.

    python benchmarks/escape.py --model results/models/flagship.npz --out benchmarks/results/escape.json \
        --others results/models/fnn7.npz results/models/fnn3.npz results/models/mlp.npz

Runs on the scenario sets drawn with ``--seeds`` (1000 each by default); about 5 minutes for
the flagship on 2 cores with the default sweep.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from nfarm.control import heuristics, reactive
from nfarm.control.heuristics import LAYERS
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.running.rollout import rollout
from nfarm.world.files import atomic_write
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import SUCCESS

SWEEP = [{"stuck_steps": s} for s in (25, 30, 50)] + [{"progress": p} for p in (0.01, 0.04)]
"""Changes to the layers' settings (nfarm.control.reactive.LayerSettings), one run each."""


class Counting:
    """The model with escape, counting the decisions each driver makes."""

    def __init__(self, model: NeuroFuzzyController):
        self.model, self.name = model, model.name
        self.decisions = np.zeros(len(model.drivers), np.int64)

    def start_runs(self, n: int) -> np.ndarray:
        return self.model.start_runs(n)

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        action, memory = self.model.act_with_memory(obs, memory)
        self.decisions += np.bincount(memory[:, 2].astype(np.int64), minlength=len(self.decisions))
        return action, memory


def with_drivers(model: NeuroFuzzyController, keep: list[int]) -> NeuroFuzzyController:
    """A copy whose escape hands over among the kept drivers only."""
    copy = replace(model)
    copy.__dict__["drivers"] = [model.drivers[i] for i in keep]  # drivers is a cached property
    return copy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[99, 2026, 7])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--others", nargs="*", default=[], help="models run with five and six heuristics (first seed)")
    parser.add_argument("--out")
    args = parser.parse_args()
    model = NeuroFuzzyController.load(args.model).with_(heuristics=heuristics.HEURISTICS)
    stateless = model.with_(heuristics=LAYERS)
    sets = {seed: sample_scenarios(args.n, rng=np.random.default_rng(seed)) for seed in args.seeds}
    report: dict = {"model": args.model, "n": args.n, "seeds": args.seeds, "per_seed": {}}
    counting = Counting(model)
    for seed, scenarios in sets.items():
        without, with_ = rollout(stateless, scenarios), rollout(counting, scenarios)
        acted = np.array(
            [len(a) != len(b) or not np.array_equal(a, b) for a, b in zip(without.thetas, with_.thetas, strict=True)]
        )
        won, lost = with_.outcome == SUCCESS, without.outcome == SUCCESS
        steps = np.array([len(t) - 1 for t in with_.thetas])
        report["per_seed"][seed] = {
            "with_escape": with_.counts(),
            "without_escape": without.counts(),
            "runs_escape_acted_in": int(acted.sum()),
            "of_them_successes": int((acted & won).sum()),
            "successes_lost": int((lost & ~won).sum()),
            "median_steps_of_rescued_runs": float(np.median(steps[acted & won])) if (acted & won).any() else None,
        }
        print(seed, report["per_seed"][seed], flush=True)
    report["decision_share_per_driver"] = (counting.decisions / counting.decisions.sum()).round(4).tolist()

    def successes(policy) -> list[int]:
        return [int(rollout(policy, scenarios).counts()["success"]) for scenarios in sets.values()]

    last = len(model.drivers) - 1
    report["drivers"] = {"all": successes(model)}
    if last > 1:  # a committee: its rule bases alone, and the reactive step alone
        report["drivers"]["without the reactive step"] = successes(with_drivers(model, list(range(last))))
        report["drivers"]["without the rule bases alone"] = successes(with_drivers(model, [0, last]))
    print("drivers", report["drivers"], flush=True)
    report["sweep"] = {}
    for change in SWEEP:
        saved = reactive.LAYER_SETTINGS
        reactive.LAYER_SETTINGS = replace(saved, **change)
        try:  # the model packed anew for its kernels, with the changed settings
            swept = model.with_(heuristics=model.heuristics)
            report["sweep"][", ".join(f"{k.upper()}={v}" for k, v in change.items())] = successes(swept)
        finally:
            reactive.LAYER_SETTINGS = saved
        print("sweep", change, list(report["sweep"].values())[-1], flush=True)
    first = sets[args.seeds[0]]
    report["others"] = {}
    for path in args.others:
        other = NeuroFuzzyController.load(path)
        report["others"][path] = {
            label: rollout(other.with_(heuristics=names), first).counts()
            for label, names in (("five stateless layers", LAYERS), ("all six", heuristics.HEURISTICS))
        }
        print(path, report["others"][path], flush=True)
    if args.out:
        atomic_write(args.out, lambda f: json.dump(report, f, indent=1))


if __name__ == "__main__":
    main()
