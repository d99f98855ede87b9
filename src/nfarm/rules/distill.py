"""Distillation: any policy turned into a small linguistic rule base that still drives the arm.

The rules are a fuzzy regression tree. Every input has a fixed partition of named terms (the
paper's NL .. PL); the tree starts from one rule that looks at nothing and, best first, splits the
rule whose split lowers the squared error most into one rule per term of one more input, until
the next split would pass the rule budget or a rule would look at more than ``max_antecedents``
inputs. With product conjunction the children of a rule fire, together, exactly as much as it
did, so the rules cover every state and the output is a smooth blend of theirs. Each rule's
consequents are then refitted together by least squares and snapped to the outputs' terms.

The data are collected DAgger-style: the teacher's own runs first, then, round after round, the
states the rule base itself visits (with the safety layers and without), each labelled by the
teacher (:func:`teacher_labels`). The tree grows again in each of the first rounds; after them
the rules stay and only their consequents are refitted (:func:`refit`). Last, ``escape``'s order
for the finished rules is checked on fresh scenarios and noted in the file (:func:`escape_order`).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from nfarm import __version__
from nfarm.control.fuzzy import concentrated_centres, input_normalizer, uniform_centres
from nfarm.control.heuristics import HEURISTICS
from nfarm.rules.base import (
    BESIDE_FIRST,
    INPUTS,
    ORDER_BESIDE_FIRST,
    ORDER_REACTIVE_FIRST,
    OUTPUTS,
    OutputVariable,
    RuleBase,
    constants,
    partition,
)
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996, Task

RIDGE = 0.1  # shrinkage of a rule's consequent toward its parent's, relative to its firing mass
MIN_SUPPORT = 1.0  # a child rule must fire, summed over the data, at least this much to be kept
SEARCH_ROWS = 20_000  # a split is judged on at most this many of the rule's rows (drawn at random)


@dataclass(frozen=True)
class DistillSettings:
    """How a policy is distilled; the defaults are ``nfarm rules distill``'s.

    The first sentence of a field's docstring is the help of its option there (:mod:`nfarm.apps.options`)."""

    max_rules: int = 256
    """The rule budget."""
    max_antecedents: int = 4
    """Most inputs one rule looks at."""
    angle_terms: int = 5
    """Terms of each joint angle, uniform over its limits."""
    position_terms: int = 7
    """Terms of each relative position, packed near zero (fnn7's concentrated partition)."""
    output_terms: int = 9
    """Constant terms of each delta theta, uniform over the step bound (order 0)."""
    order: int = 1
    """0: constant consequents, each one of the output terms NL .. PL; 1: consequents linear in the inputs
    (first-order Takagi-Sugeno, as ANFIS and LOLIMOT fit). An order-1 rule has a linear function of the
    ``linear_inputs`` of its own."""
    linear_inputs: tuple[str, ...] = INPUTS
    """What an order-1 consequent is linear in (every input by default: linear in the goal's offset
    alone, the flagship's rules succeed about half as often)."""
    rounds: int = 30
    """DAgger rounds after the teacher's own runs."""
    grow_rounds: int = 5
    """Rounds after which the rules stop growing: each later round keeps them and refits only their
    consequents on all the data, so that the rule base moves little from one round to the next."""
    scenarios: int = 2000
    """Fresh scenarios the rules run per round. A share of them (``layered``) run with the safety layers."""
    layered: float = 0.75
    """Share of each round's runs made with the six safety layers (the rest without any)."""
    labelled: int = 400
    """Of those runs, how many (at most) the teacher labels: the failed ones first, then successes."""
    tune: int = 0
    """Epochs of gradient descent on the terms' centres and the consequents over all the data after the
    last round (the ANFIS recipe; order 1 only). 0: none; see :mod:`nfarm.rules.tune`."""
    seed: int = 0
    """Random seed of each round's scenarios and of the tuning."""

    @property
    def linear(self) -> tuple[int, ...]:
        """The input numbers an order-1 consequent is linear in."""
        return tuple(INPUTS.index(name) for name in self.linear_inputs)

    def __post_init__(self) -> None:
        if self.max_rules < 1 or not 1 <= self.max_antecedents <= len(INPUTS):
            raise ValueError(f"max_rules must be at least 1 and max_antecedents in 1..{len(INPUTS)}")
        if min(self.angle_terms, self.position_terms, self.output_terms) < 2:
            raise ValueError("every variable needs at least 2 terms")
        if not 0 <= self.layered <= 1:
            raise ValueError("layered must be a share in [0, 1]")
        if self.order not in (0, 1):
            raise ValueError("order must be 0 (constant consequents) or 1 (linear)")
        if not set(self.linear_inputs) <= set(INPUTS):
            raise ValueError(f"linear_inputs must name inputs among {', '.join(INPUTS)}")
        if min(self.rounds, self.grow_rounds) < 0 or self.scenarios < 1 or self.labelled < 1:
            raise ValueError("rounds and grow_rounds must be >= 0, scenarios and labelled >= 1")
        if self.tune < 0 or (self.tune and self.order != 1):
            raise ValueError("tune must be >= 0 epochs, and needs linear consequents (order 1)")


def variables(settings: DistillSettings, task: Task = KELLY1996) -> tuple[tuple, tuple]:
    """The inputs' and outputs' terms: angles uniform over their limits, positions concentrated
    over [-2R, 2R] (R the reach), delta theta uniform over the step bound."""
    norm = input_normalizer(task)
    inputs = tuple(
        partition(
            name,
            float(norm.low[i]),
            float(norm.high[i]),
            uniform_centres(settings.angle_terms) if i < 3 else concentrated_centres(settings.position_terms),
        )
        for i, name in enumerate(INPUTS)
    )
    outputs = tuple(
        constants(name, -task.max_step, task.max_step, uniform_centres(settings.output_terms)) for name in OUTPUTS
    )
    return inputs, outputs


# -- the tree -----------------------------------------------------------------


@dataclass
class _Leaf:
    antecedents: tuple[int, ...]
    rows: np.ndarray
    firing: np.ndarray
    value: np.ndarray
    """The rule's consequent coefficients over the features, (p, 3)."""


def features(obs: np.ndarray, inputs: tuple, linear: tuple[int, ...]) -> np.ndarray:
    """What a consequent is a function of: the clipped inputs numbered in ``linear`` and 1; (n, p)."""
    clipped = np.clip(obs, [v.low for v in inputs], [v.high for v in inputs])
    return np.concatenate([clipped[:, list(linear)], np.ones((len(obs), 1))], axis=1)


def grow(
    obs: np.ndarray,
    targets: np.ndarray,
    inputs: tuple,
    outputs: tuple,
    *,
    max_rules: int,
    max_antecedents: int,
    linear: tuple[int, ...] = (),
    rng: np.random.Generator | None = None,
    name: str = "rules",
    task: Task = KELLY1996,
) -> RuleBase:
    """A rule base fitted to ``targets`` (n, 3) at ``obs`` (n, 7) within the budgets; its consequents are
    constants (the outputs' terms) or, with ``linear`` naming input numbers, linear in those inputs."""
    rng = rng or np.random.default_rng(0)
    mu = [v.memberships(obs[:, i]) for i, v in enumerate(inputs)]
    x = features(obs, inputs, linear)
    root_value = np.linalg.lstsq(x, targets, rcond=None)[0]
    root = _Leaf((-1,) * len(INPUTS), np.arange(len(obs)), np.ones(len(obs)), root_value)
    prediction = x @ root_value
    leaves = {0: root}
    heap: list[tuple[float, int, int, int]] = []
    counter = 1

    def push(key: int) -> None:
        best = _best_split(leaves[key], mu, x, targets, prediction, max_antecedents, rng)
        if best is not None:
            heapq.heappush(heap, (-best[0], key, best[1], len(inputs[best[1]].terms)))

    push(0)
    while heap:
        _, key, var, n_children = heapq.heappop(heap)
        if len(leaves) - 1 + n_children > max_rules:
            continue  # a split of an input with fewer terms may still fit
        leaf = leaves.pop(key)
        for child in _split(leaf, var, mu, x, targets, prediction):
            leaves[counter] = child
            push(counter)
            counter += 1
    rules = list(leaves.values())
    if len(rules) == 1:
        raise ValueError(f"max_rules={max_rules} is below the smallest split (one rule per term of an input)")
    return _fitted(rules, x, targets, inputs, outputs, linear, name, task)


def refit(
    rules: RuleBase, obs: np.ndarray, targets: np.ndarray, outputs: tuple, linear: tuple[int, ...] = ()
) -> RuleBase:
    """``rules`` (grown by :func:`grow` with the same ``outputs`` and ``linear``) with the same
    antecedents and every consequent fitted again, together, to ``targets`` (n, 3) at ``obs`` (n, 7),
    each shrunk toward its present value."""
    mu = [v.memberships(obs[:, i]) for i, v in enumerate(rules.inputs)]
    columns = [*linear, len(INPUTS)]
    leaves = []
    for k, antecedents in enumerate(rules.antecedents):  # RuleBase.firing, one rule at a time: no dense (n, L) array
        firing = np.ones(len(obs))
        for i in np.flatnonzero(antecedents >= 0):
            firing = firing * mu[i][:, antecedents[i]]
        fires = np.flatnonzero(firing > 0)
        value = np.stack([out.coefficients[rules.consequents[k, j], columns] for j, out in enumerate(rules.outputs)], 1)
        leaves.append(_Leaf(tuple(int(a) for a in antecedents), fires, firing[fires], value))
    x = features(obs, rules.inputs, linear)
    return _fitted(leaves, x, targets, rules.inputs, outputs, linear, rules.name, rules.task)


def _fitted(
    rules: list[_Leaf],
    x: np.ndarray,
    targets: np.ndarray,
    inputs: tuple,
    outputs: tuple,
    linear: tuple[int, ...],
    name: str,
    task: Task,
) -> RuleBase:
    """The rule base of ``rules`` with every consequent refitted together (:func:`_refit`)."""
    values = _refit(rules, x, targets, len(x))
    antecedents = np.array([r.antecedents for r in rules], dtype=np.int64)
    if not linear:
        consequents = _snap(rules, values[:, 0], targets, outputs, len(x))
        return RuleBase(name, inputs, outputs, antecedents, consequents, task=task)
    coefficients = np.zeros((len(rules), len(INPUTS) + 1, len(OUTPUTS)))
    coefficients[:, [*linear, len(INPUTS)]] = values
    own = tuple(linear_terms(out, coefficients[:, :, j]) for j, out in enumerate(outputs))
    consequents = np.tile(np.arange(len(rules))[:, None], (1, len(OUTPUTS)))
    return RuleBase(name, inputs, own, antecedents, consequents, task=task)


def linear_terms(output: OutputVariable, coefficients: np.ndarray) -> OutputVariable:
    """One linear term per rule (R1, R2, ...), its coefficients (p=8) kept to 6 significant digits."""
    rounded = np.array([[float(f"{c:.6g}") for c in row] for row in coefficients])
    names = tuple(f"R{k + 1}" for k in range(len(rounded)))
    return OutputVariable(output.name, output.low, output.high, names, rounded, (True,) * len(rounded), output.default)


def _design(firing: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Each child's firing times each feature, (m, k p), from firing (m, k) and features (m, p)."""
    return (firing[:, :, None] * x[:, None, :]).reshape(len(x), -1)


def _fit_children(
    leaf: _Leaf,
    memberships: np.ndarray,
    x: np.ndarray,
    targets: np.ndarray,
    prediction: np.ndarray,
    rows: np.ndarray | None = None,
):
    """The children's firing (m, k), their design and least-squares values (k, p, 3) over the leaf's
    rows (or the given subset of positions in them), and what they are fitted to."""
    at = slice(None) if rows is None else rows
    firing, index = leaf.firing[at], leaf.rows[at]
    a = firing[:, None] * memberships[index]
    own = x[index] @ leaf.value * firing[:, None]
    t = targets[index] - prediction[index] + own
    design = _design(a, x[index])
    prior = np.tile(leaf.value, (a.shape[1], 1))  # every child starts from its parent's consequent
    ridge = np.full(len(prior), RIDGE * max(firing.sum(), 1.0))
    values = _ridge(design.T @ design, design.T @ t, prior, ridge).reshape(a.shape[1], x.shape[1], -1)
    return a, design, values, t, own


def _ridge(gram: np.ndarray, moment: np.ndarray, prior: np.ndarray, ridge: np.ndarray) -> np.ndarray:
    """Least squares shrunk toward ``prior``: argmin |A v - t|^2 + sum ridge (v - prior)^2, from
    gram = A^T A and moment = A^T t."""
    lhs = gram + np.diag(ridge)
    return prior + np.linalg.solve(lhs, moment - gram @ prior)


def _best_split(
    leaf: _Leaf,
    mu: list[np.ndarray],
    x: np.ndarray,
    targets: np.ndarray,
    prediction: np.ndarray,
    max_antecedents: int,
    rng: np.random.Generator,
) -> tuple[float, int] | None:
    """(error reduction, input) of the leaf's best split, or None; judged on at most
    ``SEARCH_ROWS`` of its rows."""
    used = [i for i, t in enumerate(leaf.antecedents) if t >= 0]
    if len(used) >= max_antecedents or len(leaf.rows) < 2:
        return None
    rows = np.sort(rng.choice(len(leaf.rows), SEARCH_ROWS, replace=False)) if len(leaf.rows) > SEARCH_ROWS else None
    best: tuple[float, int] | None = None
    for var in range(len(mu)):
        if var in used:
            continue
        _, design, values, t, own = _fit_children(leaf, mu[var], x, targets, prediction, rows)
        gain = float(np.sum((t - own) ** 2) - np.sum((t - design @ values.reshape(len(design.T), -1)) ** 2))
        if best is None or gain > best[0]:
            best = (gain, var)
    return best if best is not None and best[0] > 0 else None


def _split(
    leaf: _Leaf, var: int, mu: list[np.ndarray], x: np.ndarray, targets: np.ndarray, prediction: np.ndarray
) -> list[_Leaf]:
    a, design, values, _, own = _fit_children(leaf, mu[var], x, targets, prediction)
    prediction[leaf.rows] += design @ values.reshape(len(design.T), -1) - own
    children = []
    for k in range(a.shape[1]):
        fires = a[:, k] > 0
        if a[fires, k].sum() < MIN_SUPPORT:
            continue
        antecedents = list(leaf.antecedents)
        antecedents[var] = k
        children.append(_Leaf(tuple(antecedents), leaf.rows[fires], a[fires, k], values[k]))
    return children


def _normalised(rules: list[_Leaf], n: int) -> Any:
    """The rules' firing over the data, each row divided by its sum (the weighted average), sparse (n, L)."""
    from scipy import sparse

    rows = np.concatenate([r.rows for r in rules])
    cols = np.concatenate([np.full(len(r.rows), k) for k, r in enumerate(rules)])
    firing = sparse.csr_matrix((np.concatenate([r.firing for r in rules]), (rows, cols)), shape=(n, len(rules)))
    total = np.asarray(firing.sum(axis=1)).ravel()
    return sparse.diags(1.0 / np.where(total > 0, total, 1.0)) @ firing


def _refit(rules: list[_Leaf], x: np.ndarray, targets: np.ndarray, n: int) -> np.ndarray:
    """Every rule's consequent coefficients (L, p, 3) fitted together to the weighted-average output."""
    from scipy import sparse

    weights = _normalised(rules, n).tocoo()
    p = x.shape[1]
    design = sparse.csr_matrix(
        (
            (weights.data[:, None] * x[weights.row]).ravel(),
            (np.repeat(weights.row, p), (weights.col[:, None] * p + np.arange(p)).ravel()),
        ),
        shape=(n, len(rules) * p),
    )
    gram = (design.T @ design).toarray()
    mass = np.repeat(np.maximum(np.asarray(weights.tocsr().sum(axis=0)).ravel(), 1.0), p)
    prior = np.concatenate([r.value for r in rules])  # the consequents the tree grew
    return _ridge(gram, design.T @ targets, prior, RIDGE * mass).reshape(len(rules), p, -1)


def _snap(rules: list[_Leaf], values: np.ndarray, targets: np.ndarray, outputs: tuple, n: int) -> np.ndarray:
    """Each rule's consequent terms (L, 3): the nearest constants, then improved one rule at a time."""
    weights = _normalised(rules, n).tocsc()
    consequents = np.empty(values.shape, dtype=np.int64)
    for j, out in enumerate(outputs):
        terms = out.coefficients[:, -1]
        pick = np.argmin(np.abs(values[:, j, None] - terms), axis=1)
        residual = targets[:, j] - weights @ terms[pick]
        for _ in range(3):  # coordinate descent on the squared error
            changed = False
            for k in range(len(rules)):
                lo, hi = weights.indptr[k], weights.indptr[k + 1]
                idx, w = weights.indices[lo:hi], weights.data[lo:hi]
                a, b = float(w @ residual[idx]), float(w @ w)
                delta = terms - terms[pick[k]]
                best = int(np.argmin(delta * delta * b - 2 * delta * a))
                if best != pick[k]:
                    residual[idx] -= w * (terms[best] - terms[pick[k]])
                    pick[k] = best
                    changed = True
            if not changed:
                break
        consequents[:, j] = pick
    return consequents


# -- the teacher and the rounds -------------------------------------------------


def teacher_labels(
    teacher: Any, obs: np.ndarray, task: Task = KELLY1996, world: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The teacher's commands at ``obs``: the expert's smoothed best move (the states it cannot solve
    left out), any other policy's single decision ``act`` (a model's own stateless safety layers
    included, so the rules learn the guarded command). Returns the kept observations and their labels.

    ``world``: every obstacle (m, K, 2) and the goal (m, 2) of each state's true world, in a variant
    (:func:`nfarm.learning.dagger.states_to_label`); the expert plans its labels there, and among several
    obstacles the command of a teacher with the ``collisions`` layer is checked against every one
    of them, as its own runs check it (:func:`nfarm.running.rollout.mind_every_obstacle`). None: the world
    each observation shows."""
    from nfarm.expert.planner import Expert
    from nfarm.running.rollout import mind_every_obstacle, minds_every_obstacle

    if isinstance(teacher, Expert):
        from nfarm.learning.dagger import LABEL_HORIZON

        if world is None:
            moves, cost = teacher.smoothed_moves(obs, LABEL_HORIZON)
        else:
            moves, cost = teacher.smoothed_moves_in(obs[:, :3], *world, LABEL_HORIZON)
        keep = np.isfinite(cost)
        return obs[keep], moves[keep]
    action = np.asarray(teacher.act(obs), dtype=float)
    if world is not None and minds_every_obstacle(teacher, task):
        shown = task.world_from_obs(obs)[1]  # exact sensors: the obstacle the observation shows
        action, _ = mind_every_obstacle(teacher, obs, None, action, None, world[0], shown, task)
    return obs, action


@dataclass(frozen=True)
class DistillReport:
    rounds: list[dict[str, Any]]
    """Per round: samples, rules, the rule base's success on that round's runs."""
    samples: int
    seconds: float
    escape: dict[str, Any] = field(default_factory=dict)
    """The check of ``escape``'s order (:func:`escape_order`): both success rates and the order kept."""


def distill(
    teacher: Any, settings: DistillSettings = DistillSettings(), *, task: Task = KELLY1996, progress: bool = False
) -> tuple[RuleBase, DistillReport]:
    """Distil ``teacher`` (any policy) into a rule base; seeded, so the same settings give the same rules.

    ``task``: the world the scenarios are drawn in, the teacher and the rules run in and the teacher
    labels in (:func:`teacher_labels`, each state in its true world)."""
    start = time.perf_counter()
    inputs, outputs = variables(settings, task)
    *streams, check = np.random.SeedSequence(settings.seed).spawn(settings.rounds + 2)
    samples: list[tuple[np.ndarray, np.ndarray]] = []
    rounds: list[dict[str, Any]] = []
    rules = None
    for r, stream in enumerate(streams):
        scenarios = sample_scenarios(settings.scenarios, rng=np.random.default_rng(stream), task=task)
        successes = _run_and_label(teacher, _drivers(teacher, rules), scenarios, settings, task, samples)
        obs, labels = np.concatenate([o for o, _ in samples]), np.concatenate([a for _, a in samples])
        linear = settings.linear if settings.order else ()
        if rules is not None and r > settings.grow_rounds:
            rules = refit(rules, obs, labels, outputs, linear)
        else:
            rules = grow(
                obs,
                labels,
                inputs,
                outputs,
                max_rules=settings.max_rules,
                max_antecedents=settings.max_antecedents,
                linear=linear,
                rng=np.random.default_rng(stream.spawn(1)[0]),
                name=f"{teacher.name}_rules",
                task=task,
            )
        rounds.append(
            {"round": r, "runs_success": float(np.mean(successes)), "samples": int(len(obs)), "rules": len(rules)}
        )
        if progress:
            print(
                f"distill round {r}: {'teacher' if r == 0 else 'rules'} success "
                f"{100 * rounds[-1]['runs_success']:.1f}% on {len(scenarios)} runs, {len(obs)} samples, "
                f"{len(rules)} rules",
                flush=True,
            )
    if settings.tune:
        rules = _tuned(rules, obs, labels, settings, streams[-1], progress)
    rules = _described(rules, teacher, settings, task)
    fresh = sample_scenarios(settings.scenarios, rng=np.random.default_rng(check), task=task)
    escape = escape_order(rules, fresh, task)
    if progress:
        print(f"distill: {escape['note']}", flush=True)
    rules = replace(rules, notes=(*rules.notes, escape["note"]))
    return rules, DistillReport(rounds, int(len(obs)), time.perf_counter() - start, escape)


def escape_order(rules: RuleBase, scenarios: Any, task: Task = KELLY1996) -> dict[str, Any]:
    """Which order of ``escape``'s drivers after the rules succeeds more often with the six layers on
    ``scenarios`` (fresh ones, the distillation's check): the reactive step first, as for any policy,
    or the rules aimed beside the goal first (kept only where it succeeds strictly more often).
    Returns both success rates, the order kept and the header note that says so
    (:data:`nfarm.rules.base.BESIDE_FIRST` for the second)."""
    from nfarm.control.controllers import with_heuristics
    from nfarm.running.rollout import rollout

    orders = {ORDER_REACTIVE_FIRST: replace(rules, notes=()), ORDER_BESIDE_FIRST: replace(rules, notes=(BESIDE_FIRST,))}
    success = {
        order: float(np.mean(rollout(with_heuristics(policy, HEURISTICS), scenarios, task=task).outcome == 0))
        for order, policy in orders.items()
    }
    chosen, other = orders if success[ORDER_REACTIVE_FIRST] >= success[ORDER_BESIDE_FIRST] else reversed(orders)
    note = (
        f"escape: {chosen} (success with the six layers on {len(scenarios)} fresh scenarios: "
        f"{100 * success[chosen]:.1f}%, {other} {100 * success[other]:.1f}%)"
    )
    return {"success": success, "chosen": chosen, "note": note}


def _drivers(teacher: Any, rules: RuleBase | None) -> tuple[Any, Any]:
    """Who drives a round's runs, without the safety layers and with: the teacher at first, then the rules."""
    from nfarm.control.controllers import with_heuristics

    if rules is None:  # the teacher's own runs, with its safety layers and without
        return with_heuristics(teacher, ()), teacher
    return rules, with_heuristics(rules, HEURISTICS)


def _run_and_label(
    teacher: Any,
    drivers: tuple[Any, Any],
    scenarios: Any,
    settings: DistillSettings,
    task: Task,
    samples: list[tuple[np.ndarray, np.ndarray]],
) -> np.ndarray:
    """Run the scenarios (the first ``1 - layered`` of them with ``drivers[0]``, the rest with ``drivers[1]``),
    append the teacher's labels of the chosen runs' states to ``samples``; returns which runs succeeded."""
    from nfarm.learning.dagger import failures_first, states_to_label
    from nfarm.running.rollout import rollout

    bare = round(len(scenarios) * (1 - settings.layered))  # runs without the layers
    successes = []
    for policy, part in zip(drivers, (scenarios[:bare], scenarios[bare:]), strict=True):
        if len(part) == 0:
            continue
        runs = rollout(policy, part, task=task)
        successes.append(runs.outcome == 0)
        pick = failures_first(
            runs, max(1, len(part) * min(settings.labelled, settings.scenarios) // settings.scenarios)
        )
        for chunk in states_to_label([runs.thetas[i] for i in pick], part[pick], task=task):
            world = None if chunk.obstacles is None else (chunk.obstacles, chunk.goal)
            samples.append(teacher_labels(teacher, chunk.obs, task, world))
    return np.concatenate(successes)


def _tuned(
    rules: RuleBase,
    obs: np.ndarray,
    labels: np.ndarray,
    settings: DistillSettings,
    stream: np.random.SeedSequence,
    progress: bool,
) -> RuleBase:
    """``rules`` with the terms' centres and the consequents tuned by gradient descent on all the data."""
    from nfarm.rules.tune import tune

    rules = tune(rules, obs, labels, epochs=settings.tune, seed=int(stream.generate_state(1)[0]))
    if progress:
        print(f"distill: tuned the terms and consequents for {settings.tune} epochs", flush=True)
    return rules


def _described(rules: RuleBase, teacher: Any, settings: DistillSettings, task: Task) -> RuleBase:
    """``rules`` with a description and notes that say where they came from."""
    notes = (
        f"nfarm {__version__}: {len(rules)} rules distilled from {teacher.name}",
        f"settings {', '.join(f'{k}={v}' for k, v in asdict(settings).items())}",
        *((f"task {task.name}: scenarios, runs and labels in that world",) if task.variant else ()),
    )
    description = f"{teacher.name} distilled into {len(rules)} Takagi-Sugeno rules by nfarm"
    return replace(rules, description=description, notes=notes)
