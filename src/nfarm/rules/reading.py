"""Reading a controller: which rules it uses, why it took one decision, and its control surfaces.

- :func:`rule_usage`: each rule's total firing over the decisions of seeded runs, and its share.
- :func:`explain`: one decision of a seeded run, input by input (the terms each value is in, and
  how much), then the rules that fired (a rule base) or the output memberships (a neural rule base).
- :func:`control_surface`: one output over a grid of two inputs, the others held at a state
  (MATLAB's ``gensurf``).

The seeded scenario of ``seed`` is ``sample_scenarios(1, rng=np.random.default_rng(seed), task=task)``,
the one ``nfarm animate --seed --task`` runs. In every world a decision's observation is what the
policy was shown there (:meth:`nfarm.world.scenarios.Scenarios.observe`): among several obstacles the one
nearest the arm, in a moving world the obstacle and the goal where they stand at that step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.rules.base import INPUTS, OUTPUTS, RuleBase, labels
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, TASKS, Task

UNITS = {name: "rad" for name in (*INPUTS[:3], *OUTPUTS)} | {name: "m" for name in INPUTS[3:]}
CHUNK_ROWS = 20_000  # decisions whose firing is summed at once (memory: rows x rules floats)
EXPLAIN_TOP = 10  # fired rules, or output sets per joint, an explanation shows
SURFACE_POINTS = 41  # grid points per axis of a control surface
SURFACE_RUNS = 200  # seeded runs whose visited states give a surface's observed range
PAPER_LABELS = {
    3: ("NEG", "ZERO", "POS"),
    7: ("NL", "NM", "NS", "ZERO", "PS", "PM", "PL"),
    11: ("NVL", "NL", "NM", "NS", "NVS", "ZERO", "PVS", "PS", "PM", "PL", "PVL"),
}
"""The labels the paper's Figures 3-9 print over a partition of 3, 7 and 11 sets (its 15-set figure is
not legible in the text we have: those get N7 .. ZERO .. P7)."""


def seeded_scenario(seed: int, task: Task = KELLY1996) -> Scenarios:
    """The scenario ``nfarm animate --seed SEED`` runs."""
    return sample_scenarios(1, rng=np.random.default_rng(seed), task=task)


def decisions(runs: Any, scenarios: Scenarios, task: Task = KELLY1996) -> np.ndarray:
    """The observation (m, 7) of every decision the runs took (each run's states but its last), as the
    policy was shown it at that step."""
    parts = [
        scenarios.observe(task, t[:-1], np.arange(len(t) - 1), np.full(len(t) - 1, i))
        for i, t in enumerate(runs.thetas)
        if len(t) > 1
    ]
    return np.concatenate(parts) if parts else np.zeros((0, len(INPUTS)))


# -- rule usage -------------------------------------------------------------------


@dataclass(frozen=True)
class RuleUsage:
    """Each rule's firing summed over the decisions of ``runs`` runs of ``policy``."""

    policy: str
    runs: int
    decisions: int
    firing: np.ndarray
    """Total firing per rule, of shape (n_rules,)."""
    share: np.ndarray
    """firing / firing.sum() (zeros where nothing fired), of shape (n_rules,)."""
    outcomes: dict[str, int] = field(default_factory=dict)
    task: str = KELLY1996.name
    """The world the runs were made in."""

    def order(self) -> np.ndarray:
        """Rule indices, most fired first (ties: lower index first)."""
        return np.argsort(-self.firing, kind="stable")


def firing_totals(rules: RuleBase, obs: np.ndarray) -> np.ndarray:
    """Each rule's firing summed over observations (m, 7), a chunk at a time."""
    total = np.zeros(len(rules))
    for start in range(0, len(obs), CHUNK_ROWS):
        total += rules.firing(obs[start : start + CHUNK_ROWS]).sum(axis=0)
    return total


def rule_usage(
    rules: RuleBase, scenarios: Scenarios, policy: Any = None, task: Task = KELLY1996, progress: bool = False
) -> RuleUsage:
    """Run ``policy`` (default: the rule base itself) on ``scenarios`` and sum each rule's firing over
    every decision the runs took."""
    from nfarm.running.rollout import rollout

    policy = rules if policy is None else policy
    runs = rollout(policy, scenarios, task=task, progress=progress)
    total = firing_totals(rules, decisions(runs, scenarios, task))
    whole = total.sum()
    share = total / whole if whole > 0 else np.zeros_like(total)
    n_decisions = sum(len(t) - 1 for t in runs.thetas)
    return RuleUsage(policy.name, len(scenarios), n_decisions, total, share, runs.counts(), task.name)


def summary_line(rules: RuleBase) -> str:
    """'NAME: 62 rules, 2.4 antecedents per rule on average; terms per variable: theta1 5, ...'."""
    terms = ", ".join(f"{v.name} {len(v.terms)}" for v in (*rules.inputs, *rules.outputs))
    return (
        f"{rules.name}: {len(rules)} rules, {rules.mean_antecedents():.2f} antecedents per rule on average; "
        f"terms per variable: {terms}"
    )


def usage_lines(rules: RuleBase, usage: RuleUsage, top: int) -> list[str]:
    """The header, then the ``top`` most fired rules as sentences with their share of all firing."""
    outcomes = ", ".join(f"{k} {v}" for k, v in usage.outcomes.items())
    never = int(np.sum(usage.firing == 0))
    lines = [
        summary_line(rules),
        f"firing over {usage.decisions} decisions of {usage.runs} runs of {usage.policy}{_in_world(usage.task)}"
        f" ({outcomes}); "
        f"{never} rule(s) never fired; the {min(top, len(rules))} most fired:",
        f"{'rank':>4} {'rule':>5} {'share':>7}  sentence",
    ]
    for rank, r in enumerate(usage.order()[:top], 1):
        lines.append(f"{rank:>4} {r:>5} {100 * usage.share[r]:>6.2f}%  {rules.rule_text(r)}")
    return lines


def _in_world(task: str) -> str:
    """' in TASK' for a variant, nothing for the default task."""
    return "" if task == KELLY1996.name else f" in {task}"


def usage_json(rules: RuleBase, usage: RuleUsage) -> dict[str, Any]:
    return {
        **rules.summary(),
        "policy": usage.policy,
        **({} if usage.task == KELLY1996.name else {"task": usage.task}),
        "runs": usage.runs,
        "decisions": usage.decisions,
        "outcomes": usage.outcomes,
        "usage": [
            {
                "rule": int(r),
                "text": rules.rule_text(r),
                "firing": float(usage.firing[r]),
                "share": float(usage.share[r]),
            }
            for r in usage.order()
        ],
    }


# -- one decision ------------------------------------------------------------------


def run_to_step(policy: Any, scenario: Scenarios, step: int, task: Task = KELLY1996) -> tuple[np.ndarray, Any]:
    """The observation (7,) at decision ``step`` of the run of ``policy`` on ``scenario`` (one), and the run."""
    from nfarm.running.rollout import rollout

    if step < 0:
        raise InputError(f"--step must be >= 0, got {step}")
    runs = rollout(policy, scenario, task=task)
    thetas = runs.thetas[0]
    taken = len(thetas) - 1
    if step >= taken:
        outcome = OUTCOMES[int(runs.outcome[0])]
        raise InputError(
            f"the run of {policy.name} ended ({outcome}) after {taken} steps, so it took no decision at step {step}"
            f" (steps 0 .. {taken - 1})"
        )
    return scenario.observe(task, thetas[step], step, 0), runs


def network_labels(n: int) -> tuple[str, ...]:
    """Labels of a neural controller's ``n`` sets, low to high: the paper's where it prints them."""
    if n in PAPER_LABELS:
        return PAPER_LABELS[n]
    if n % 2 == 1 and n not in (5, 9):
        half = n // 2
        return (*(f"N{k}" for k in range(half, 0, -1)), "ZERO", *(f"P{k}" for k in range(1, half + 1)))
    return labels(n)


def input_terms(policy: Any, obs: np.ndarray, task: Task = KELLY1996) -> list[list[dict[str, Any]]] | None:
    """Per input, its terms with membership > 0 ({term, membership}), in the policy's own partition
    (a rule base's terms, a neural controller's sets); None for a policy without one."""
    from nfarm.control.network import encode_inputs
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    obs = np.asarray(obs, dtype=float).reshape(1, len(INPUTS))
    if isinstance(policy, RuleBase):
        mus = [v.memberships(obs[:, i])[0] for i, v in enumerate(policy.inputs)]
        names = [v.terms for v in policy.inputs]
    elif isinstance(policy, NeuroFuzzyController) and policy.spec.fuzzy:
        mu = encode_inputs(policy.spec, obs, task, policy.input_centres).reshape(len(INPUTS), -1)
        mus, names = list(mu), [network_labels(mu.shape[1])] * len(INPUTS)
    else:
        return None
    return [
        [{"term": t, "membership": float(m)} for t, m in zip(n, mu, strict=True) if m > 0]
        for n, mu in zip(names, mus, strict=True)
    ]


def explain(policy: Any, seed: int, step: int, top: int = EXPLAIN_TOP, task: Task = KELLY1996) -> dict[str, Any]:
    """Decision ``step`` of ``policy``'s run on the seeded scenario ``seed`` of ``task``, as a JSON-ready
    dict (naming the task where it is a variant)."""
    scenario = seeded_scenario(seed, task)
    obs, runs = run_to_step(policy, scenario, step, task)
    thetas = runs.thetas[0]
    terms = input_terms(policy, obs, task)
    return {
        "policy": policy.name,
        **({"task": task.name} if task.variant else {}),
        "seed": int(seed),
        "step": int(step),
        "run": {"outcome": OUTCOMES[int(runs.outcome[0])], "steps": len(thetas) - 1},
        "inputs": [
            {"name": name, "value": float(obs[i]), "unit": UNITS[name], **({"terms": terms[i]} if terms else {})}
            for i, name in enumerate(INPUTS)
        ],
        "applied": (thetas[step + 1] - thetas[step]).tolist(),
        **_decision(policy, obs[None, :], scenario, step, top, task),
    }


def _decision(policy: Any, x: np.ndarray, scenario: Scenarios, step: int, top: int, task: Task) -> dict[str, Any]:
    """How ``policy`` decides on the observation ``x`` (1, 7): its kind, what fired in it and its output."""
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    if isinstance(policy, RuleBase):
        return _rule_base_decision(policy, x, top)
    if isinstance(policy, NeuroFuzzyController) and policy.spec.fuzzy:
        return _network_decision(policy, x, top, task)
    return {"kind": "policy", "output": _policy_output(policy, x, scenario, step, task)}


def _rule_base_decision(rules: RuleBase, x: np.ndarray, top: int) -> dict[str, Any]:
    """The rules that fired, strongest first (the ``top`` of them), and the output."""
    strength = rules.firing(x)[0]
    fired = np.flatnonzero(strength > 0)
    fired = fired[np.argsort(-strength[fired], kind="stable")]
    total = float(strength.sum())
    says = rules.consequent_values(x)[0]
    return {
        "kind": "rule base",
        "fired": int(len(fired)),
        "rules": [
            {
                "rule": int(r),
                "text": rules.rule_text(r),
                "strength": float(strength[r]),
                "share": float(strength[r] / total),
                "says": [None if np.isnan(z) else float(z) for z in says[r]],
            }
            for r in fired[:top]
        ],
        "output": rules.act(x)[0].tolist(),
    }


def _network_decision(policy: Any, x: np.ndarray, top: int, task: Task) -> dict[str, Any]:
    """A neural rule base's strongest output sets per joint (the ``top`` of them, low to high) and its output."""
    from nfarm.control.network import decode_outputs

    mu = policy.network.memberships(x, policy.task)
    n_sets = policy.spec.n_sets
    names = network_labels(n_sets)
    per_joint = mu.reshape(len(OUTPUTS), n_sets)
    return {
        "kind": "neural rule base",
        "output_memberships": [
            {
                "name": name,
                "terms": [
                    {"term": names[k], "membership": float(per_joint[j, k])}
                    for k in sorted(np.argsort(-per_joint[j], kind="stable")[:top])
                ],
            }
            for j, name in enumerate(OUTPUTS)
        ],
        "network_output": decode_outputs(policy.spec, mu, task)[0].tolist(),
        "output": policy.act(x)[0].tolist(),
        "heuristics": list(policy.heuristics),
    }


def _policy_output(policy: Any, x: np.ndarray, scenario: Scenarios, step: int, task: Task) -> list[float]:
    """Any other policy's command on ``x``; the expert plans in the scenario's whole world, as in the run."""
    from nfarm.running.rollout import sees_world

    if sees_world(policy, task):
        world = partial(scenario.world, rows=np.zeros(1, dtype=np.int64))
        return np.asarray(policy.act_in_world(x, world, step), dtype=float)[0].tolist()
    return np.asarray(policy.act(x), dtype=float)[0].tolist()


def _terms_text(terms: list[dict[str, Any]]) -> str:
    return ", ".join(f"{t['term']} {t['membership']:.3f}" for t in terms)


def explain_lines(report: dict[str, Any]) -> list[str]:
    """The report of :func:`explain` as text."""
    run = report["run"]
    world = _in_world(report.get("task", KELLY1996.name))
    lines = [
        f"{report['policy']} ({report['kind']}), scenario of seed {report['seed']}{world}, decision at step"
        f" {report['step']} of {run['steps']} (the run: {run['outcome']})",
        "inputs:",
    ]
    for v in report["inputs"]:
        where = f"  {_terms_text(v['terms'])}" if "terms" in v else ""
        lines.append(f"  {v['name']:<12} {v['value']:>+9.4f} {v['unit']:<3}{where}".rstrip())
    if report["kind"] == "rule base":
        shown = len(report["rules"])
        heading = "strength, share of all firing, each one's command here"
        lines.append(f"rules fired: {report['fired']}; the {shown} strongest ({heading}):")
        for x in report["rules"]:
            says = "  ".join(f"{name} {z:+.5f}" for name, z in zip(OUTPUTS, x["says"], strict=True) if z is not None)
            lines.append(f"  {x['strength']:.4f} {100 * x['share']:5.1f}%  rule {x['rule']} [{says}]: {x['text']}")
    elif report["kind"] == "neural rule base":
        lines.append("output memberships (strongest sets per joint, low to high):")
        lines += [f"  {j['name']:<12} {_terms_text(j['terms'])}" for j in report["output_memberships"]]
        lines.append(f"network output (centroid): {_vector(report['network_output'])} rad")
        if report["heuristics"]:
            lines.append(f"heuristics: {', '.join(report['heuristics'])}")
    lines.append(f"output: {_vector(report['output'])} rad")
    lines.append(f"applied in the run: {_vector(report['applied'])} rad")
    if not np.allclose(report["applied"], report["output"], rtol=0, atol=1e-12):
        among = "task" in report and TASKS[report["task"]].several
        lines.append(
            "(the run applied another command: a policy with memory, such as the escape heuristic, handed this step"
            " to another driver"
            + (", or the collisions layer asked again showing another of the obstacles" if among else "")
            + ")"
        )
    return lines


def fired_rules(rules: RuleBase, obs: np.ndarray, top: int = 5) -> tuple[list[list[dict[str, Any]]], dict[str, str]]:
    """Per observation (m, 7), its ``top`` strongest fired rules ({rule, strength}, strongest first), and
    the sentence of every rule named there, by rule index (as a string, for JSON)."""
    strength = rules.firing(obs)
    order = np.argsort(-strength, axis=1, kind="stable")[:, :top]
    steps = [
        [{"rule": int(r), "strength": float(strength[k, r])} for r in row if strength[k, r] > 0]
        for k, row in enumerate(order)
    ]
    named = sorted({x["rule"] for step in steps for x in step})
    return steps, {str(r): rules.rule_text(r) for r in named}


def _vector(values: list[float]) -> str:
    return "  ".join(f"{name} {v:+.5f}" for name, v in zip(OUTPUTS, values, strict=True))


# -- control surfaces ---------------------------------------------------------------


@dataclass(frozen=True)
class Surface:
    """``values[k, l]``: the output at ``x = xs[l]``, ``y = ys[k]``, the other inputs at ``state``."""

    x: str
    y: str
    output: str
    xs: np.ndarray
    ys: np.ndarray
    values: np.ndarray
    state: np.ndarray
    policy: str

    def grid_obs(self) -> np.ndarray:
        """The observations (len(ys) * len(xs), 7) the values were computed at, row-major."""
        return grid_observations(self.state, INPUTS.index(self.x), INPUTS.index(self.y), self.xs, self.ys)


def check_variables(x: str, y: str, output: str) -> None:
    for name, allowed in ((x, INPUTS), (y, INPUTS), (output, OUTPUTS)):
        if name not in allowed:
            raise InputError(f"unknown variable {name!r}: choose one of {', '.join(allowed)}")
    if x == y:
        raise InputError(f"--x and --y must be two different inputs, got {x!r} twice")


def full_range(policy: Any, name: str, task: Task = KELLY1996) -> tuple[float, float]:
    """An input's whole range: a rule base's variable range, else the neural controllers' normaliser's."""
    from nfarm.control.fuzzy import input_normalizer

    i = INPUTS.index(name)
    if isinstance(policy, RuleBase):
        return policy.inputs[i].low, policy.inputs[i].high
    norm = input_normalizer(task)
    return float(norm.low[i]), float(norm.high[i])


def grid_observations(state: np.ndarray, i: int, j: int, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    gx, gy = np.meshgrid(xs, ys)
    obs = np.repeat(np.asarray(state, dtype=float)[None, :], gx.size, axis=0)
    obs[:, i], obs[:, j] = gx.ravel(), gy.ravel()
    return obs


def control_surface(
    policy: Any,
    x: str,
    y: str,
    output: str,
    state: np.ndarray,
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    points: int = SURFACE_POINTS,
) -> Surface:
    """``output`` of ``policy.act`` over a ``points`` x ``points`` grid of inputs ``x`` and ``y``, the
    other inputs held at ``state`` (7,)."""
    check_variables(x, y, output)
    xs, ys = np.linspace(*x_range, points), np.linspace(*y_range, points)
    obs = grid_observations(state, INPUTS.index(x), INPUTS.index(y), xs, ys)
    values = np.asarray(policy.act(obs), dtype=float)[:, OUTPUTS.index(output)].reshape(points, points)
    return Surface(x, y, output, xs, ys, values, np.asarray(state, dtype=float), policy.name)


def observed_ranges(policy: Any, scenarios: Scenarios, task: Task = KELLY1996) -> np.ndarray:
    """Each input's (min, max) over the decisions of ``policy``'s runs on ``scenarios``: (7, 2)."""
    from nfarm.running.rollout import rollout

    obs = decisions(rollout(policy, scenarios, task=task), scenarios, task)
    return np.stack([obs.min(axis=0), obs.max(axis=0)], axis=1)


def seeded_surface(
    policy: Any,
    x: str,
    y: str,
    output: str,
    seed: int,
    step: int = 0,
    *,
    observed: bool = True,
    n: int = SURFACE_RUNS,
    points: int = SURFACE_POINTS,
    task: Task = KELLY1996,
) -> Surface:
    """:func:`control_surface` with the other inputs held at decision ``step`` of the seeded run ``seed``;
    x and y span what ``policy`` visits over ``n`` runs seeded with ``seed`` (``observed``, widened to
    take in the held state) or the inputs' whole ranges."""
    check_variables(x, y, output)
    state, _ = run_to_step(policy, seeded_scenario(seed, task), step, task)
    ranges = [full_range(policy, name, task) for name in (x, y)]
    if observed:
        seen = observed_ranges(policy, sample_scenarios(n, rng=np.random.default_rng(seed), task=task), task)
        for k, name in enumerate((x, y)):
            i = INPUTS.index(name)
            low, high = min(seen[i, 0], state[i]), max(seen[i, 1], state[i])
            if high - low > 1e-9:
                ranges[k] = (float(low), float(high))
    return control_surface(policy, x, y, output, state, ranges[0], ranges[1], points)
