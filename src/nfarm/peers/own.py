"""nfarm's own entries beside the peers: the expert (the planner every label comes from) and the
flagship's recipe, ``nfarm train-flagship`` (DAgger with the expert), at the run's budget."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from nfarm.peers.common import Context, success_rate

SHAPE_KEYS = ("hidden", "layers", "members", "n_sets")


def run(peer: str, settings: dict[str, Any], context: Context) -> dict[str, Any]:
    if peer == "expert":
        return _expert(context)
    return _dagger(peer, settings, context)


def _expert(context: Context) -> dict[str, Any]:
    from nfarm.running.evaluate import expert_verdicts
    from nfarm.running.rollout import default_workers

    start = time.perf_counter()
    _, runs = expert_verdicts(context.scenarios, task=context.task, workers=default_workers(), cache=False)
    seconds = time.perf_counter() - start
    return {
        "files": [context.save(runs)],
        "used": {"expert_labels": 0},
        "planning_seconds_per_scenario": seconds / max(1, len(context.scenarios)),
        "note": "the complete grid planner (nfarm.expert.planner), planned afresh (not from the verdict cache) on "
        f"{default_workers()} processes",
    }


def _dagger(peer: str, settings: dict[str, Any], context: Context) -> dict[str, Any]:
    """``nfarm train-flagship``'s recipe, one training per seed; ``nfarm-dagger-crisp`` is the same with the
    plain network's crisp inputs and outputs in place of the fuzzy encoding (``n_sets=0``)."""
    from nfarm.learning.dagger import DaggerSettings, train_flagship
    from nfarm.running.rollout import rollout

    defaults = DaggerSettings()
    shape = {k: settings[k] for k in SHAPE_KEYS if k in settings}
    if peer == "nfarm-dagger-crisp":
        shape["n_sets"] = 0
    recipe = {k: v for k, v in settings.items() if k not in (*SHAPE_KEYS, "curve_scenarios", "seeds")}
    final_set = context.curve_scenarios(settings["curve_scenarios"])
    files, curve, per_seed = [], [], []
    for index in range(settings.get("seeds", 1)):
        seed = context.seed + index
        spec = dataclasses.replace(defaults.spec, name=peer, **shape)
        dagger = DaggerSettings(spec=spec, seed=seed, **recipe)
        context.say(f"nfarm fit's recipe, {dagger.iterations} DAgger rounds, seed {seed}")
        model, report = train_flagship(dagger, task=context.task)
        runs = dataclasses.replace(rollout(model, context.scenarios, task=context.task), policy=peer)
        labels = dagger.initial_samples + report.expert_labels
        first = labels - sum(r["labels_added"] for r in report.rounds)
        for j, r in enumerate(report.rounds):  # round j's learner was trained on the labels of rounds < j - 1
            seen = first + sum(q["labels_added"] for q in report.rounds[: max(0, j - 1)])
            curve.append({"x": seen, "success": r["learner_success"], "seed": seed, "on": "round's candidates"})
        rate = success_rate(model, final_set, context.task)
        curve.append({"x": labels, "success": rate, "seed": seed, "on": "curve"})
        files.append(context.save(runs, index))
        per_seed.append({"seed": seed, "expert_labels": labels, "training_seconds": report.seconds})
    return {
        "files": files,
        "used": {"expert_labels": per_seed[0]["expert_labels"], "training_seconds": per_seed[0]["training_seconds"]},
        "seeds": per_seed,
        "curve_axis": "expert_labels",
        "curve": curve,
        "note": "round points: each round's learner on that round's fresh scenarios (nfarm's own report); "
        "the last point of each seed: the deployed controller on the run's curve scenarios",
    }
