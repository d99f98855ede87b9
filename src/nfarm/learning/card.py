"""The model card: what made a saved model and how it did, kept in the model file's ``card``
and shown by ``nfarm info``. Training writes the first part (preset, data, seed, versions);
``nfarm evaluate --record`` and ``nfarm reproduce`` add the evaluation figures."""

from __future__ import annotations

from typing import Any

from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.running.evaluate import EvalResult
from nfarm.world.task import OUTCOMES, TASKS


def with_evaluation(model: NeuroFuzzyController, result: EvalResult, scenarios: dict[str, Any]) -> NeuroFuzzyController:
    """The model with ``result`` recorded in its card; ``scenarios`` says which ones (seed and n, or file)."""
    return model.with_(card={**model.card, "evaluation": {**result.to_json(), "scenarios": scenarios}})


def card_text(model: NeuroFuzzyController, source: str = "") -> str:
    """The card as plain text, one fact a line."""
    card, spec = model.card, model.spec
    if spec.fuzzy:
        kind = "concentrated" if spec.concentrated else "uniform"
        network = f"{spec.n_sets} fuzzy sets per variable ({kind}), {spec.hidden_text}, "
        network += f"{spec.defuzzifier} defuzzifier"
    else:
        network = f"plain network, crisp inputs and outputs, {spec.hidden_text}"
    if spec.members > 1:
        network = f"a committee of {spec.members} rule bases, memberships averaged; each: {network}"
    lines = [
        f"model {source or spec.name}",
        f"  preset: {card.get('preset', spec.name)}: {network}",
        "  input sets: " + ("learned" if model.input_centres is not None else "the preset's"),
        f"  heuristics: {', '.join(model.heuristics) or 'none'}",
        f"  task: {_task_line(model)}",
        "training",
    ]
    lines += _training(card) or ["  (not recorded)"]
    versions = card.get("versions")
    lines.append("versions: " + (", ".join(f"{k} {v}" for k, v in versions.items()) if versions else "(not recorded)"))
    lines += _evaluation(card.get("evaluation"))
    return "\n".join(lines)


def _task_line(model: NeuroFuzzyController) -> str:
    """The task the model was made for, and the others it runs in (the same arm and inputs)."""
    others = [name for name, task in TASKS.items() if name != model.task.name and task.same_arm(model.task)]
    return model.task.name + (f" (trained there; runs in {', '.join(others)} too)" if others else "")


def _training(card: dict[str, Any]) -> list[str]:
    dagger = card.get("dagger") if card.get("recipe") == "dagger" else None
    if isinstance(dagger, dict):
        return _dagger(card, dagger)
    lines = ["  recipe: backpropagation on demonstrations"] if "epochs" in card else []
    if "samples" in card:
        data = card.get("data")
        line = f"  data: {card['samples']} samples"
        data = data if isinstance(data, dict) else {}
        shown = [f"{k} {v}" for k, v in data.items() if k != "samples" and not isinstance(v, (dict, list))]
        if shown:  # a nested record (a DAgger set's recipe) stays in the file
            line += " (" + ", ".join(shown) + ")"
        if "data_sha256" in card:
            line += f", sha256 {card['data_sha256'][:16]}"
        lines.append(line)
    settings = [f"{k} {card[k]}" for k in ("seed", "epochs", "lr", "batch_size") if k in card]
    if settings:
        lines.append("  settings: " + ", ".join(settings))
    if "final_rms" in card:
        lines.append(f"  final RMS training error: {card['final_rms']:.4f}")
    return lines


def _committee(dagger: dict[str, Any]) -> str:
    members = (dagger.get("spec") or {}).get("members", 1)
    if members < 2:
        return ""
    epochs = dagger.get("member_epochs")
    joined = dagger.get("runs", 1)
    line = f"; then {members - 1} more rule base(s) from scratch on all the data, {epochs} epochs each"
    return line + (f"; the {joined} runs' {joined * members} rule bases joined" if joined > 1 else "")


def _draw_size(dagger: dict[str, Any]) -> str:
    size = dagger.get("round_samples")
    return f" over at most {size} samples" if size else ""


def _dagger(card: dict[str, Any], dagger: dict[str, Any]) -> list[str]:
    rounds = card.get("rounds") or []
    runs = dagger.get("scenarios_per_iteration")
    joined = dagger.get("runs", 1)  # independent DAgger runs joined in one committee (train_flagship's runs)
    seeds = f" (seeds {dagger.get('seed')} to {dagger.get('seed', 0) + joined - 1})" if joined > 1 else ""
    each = f"{joined} independent runs{seeds}, each of " if joined > 1 else ""
    line = f"  recipe: DAgger, {each}{dagger.get('iterations')} rounds of {runs} learner runs"
    if "candidates_per_iteration" in dagger:
        line += f" (failures first among {dagger['candidates_per_iteration']})"
    every = dagger.get("label_every", 1)
    line += f", {card.get('expert_labels', '?')} expert labels"
    line += f" (one visited state in {every})" if every > 1 else ""
    last = {r.get("run"): r for r in rounds}.values()  # each run's last round (one run's rounds carry no "run")
    if last:
        shares = " / ".join(f"{100 * r['learner_success']:.1f}%" for r in last)
        line += f"; learner success in the last round {shares}"
    lines = [
        line,
        f"  data: {dagger.get('initial_samples')} demonstrations and the expert's runs from "
        f"{dagger.get('expert_scenarios')} scenarios, then the labels; {card.get('samples', '?')} samples in the end",
        f"  settings: seed {dagger.get('seed')}, epochs {dagger.get('first_epochs')} first, "
        f"{dagger.get('epochs')} a round{_draw_size(dagger)}, {dagger.get('polish_epochs')} polish; "
        f"lr {dagger.get('lr')}, batch_size {dagger.get('batch_size')}{_committee(dagger)}",
    ]
    if "train_seconds" in card:
        lines.append(f"  training time: {card['train_seconds']:.0f} s")
    return lines


def _evaluation(evaluation: Any) -> list[str]:
    if not isinstance(evaluation, dict) or "rates" not in evaluation:
        return ["evaluation: none recorded (nfarm evaluate --policy MODEL --record adds it)"]
    scenarios = evaluation.get("scenarios") or {}
    if "file" in scenarios:
        where = f" from {scenarios['file']}"
    elif "seed" in scenarios:
        where = f" drawn with seed {scenarios['seed']}"
    else:
        where = ""
    lines = [
        f"evaluation: {evaluation['n']} scenarios{where}, {evaluation['n_solvable']} solvable by the expert",
        f"  {'outcome':<12}{'all':>24}{'solvable':>24}",
    ]
    for name in OUTCOMES:
        cells = [_rate(evaluation[key][name]) for key in ("rates", "solvable_rates")]
        lines.append(f"  {name:<12}{cells[0]:>24}{cells[1]:>24}")
    return lines


def _rate(rate: dict[str, Any]) -> str:
    low, high = rate["ci95"]
    return f"{100 * rate['rate']:.1f}% [{100 * low:.1f}, {100 * high:.1f}]"
