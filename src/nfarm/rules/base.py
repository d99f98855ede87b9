"""A linguistic rule base: zero-order Takagi-Sugeno rules over named terms of the task's variables.

Data flow: the seven crisp inputs (TASK.md's units: radians and metres) -> each clipped to its
variable's range -> the memberships of its terms (triangles or trapezoids) -> each rule's firing,
the product (or minimum) of the memberships its antecedents name -> per output, the firing-weighted
mean of the constants its consequents name (no rule firing: the output's default) -> clipped to the
output's range. This is fuzzylite's Takagi-Sugeno engine (``WeightedAverage``, aggregation none,
``lock-range`` on), so a file loaded there gives the same numbers.

A :class:`RuleBase` is a policy: ``act(obs (n, 7)) -> (n, 3)``, the rules alone, batched in a
compiled kernel (NumPy in :meth:`RuleBase.numpy_act`, the readable reference).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numba
import numpy as np

from nfarm.errors import InputError
from nfarm.world.task import KELLY1996, Task, check_obs

INPUTS = ("theta1", "theta2", "theta3", "obstacle_dx", "obstacle_dy", "goal_dx", "goal_dy")
"""The controller's inputs (TASK.md, Table 1), in observation order: [rad] x 3, then [m] x 4."""
OUTPUTS = ("dtheta1", "dtheta2", "dtheta3")
"""Its outputs, delta theta per joint [rad]."""
CONJUNCTIONS = ("AlgebraicProduct", "Minimum")
PARALLEL_ROWS = 16384  # batches at least this large run on all cores
ORDER_REACTIVE_FIRST, ORDER_BESIDE_FIRST = "reactive step first", "beside the goal first"
"""The two orders of ``escape``'s drivers after a rule base's own, as its header note names them."""
BESIDE_FIRST = f"escape: {ORDER_BESIDE_FIRST}"
"""The header note (a comment line of the file) that puts a rule base's rules aimed beside the goal
before the reactive step in ``escape``'s order (:class:`nfarm.control.controllers.Guarded`);
distillation writes it where that order succeeded more often in its check."""
BESIDE_GOAL = (20.0, 40.0)
"""[degrees] ``escape``'s virtual goals for a rule base (:attr:`RuleBase.escape_views`): after its
rules stall, the same rules shown the goal's offset turned by +a, then -a degrees, for each a in
turn (a network's committee members play that part for it). After the reactive step, so that a rule
base that needs it (fnn7's) gets it at once; before it where the rule base's header says so
(:data:`BESIDE_FIRST`: distillation measures both orders and keeps the better). Not a field of
``LayerSettings``: no compiled kernel and no network reads it."""


@dataclass(frozen=True)
class InputVariable:
    """An input and its terms: trapezoids (a, b, c, d) over [low, high]; a triangle has b == c."""

    name: str
    low: float
    high: float
    terms: tuple[str, ...]
    shapes: np.ndarray
    """Term corners (a, b, c, d), of shape (n_terms, 4), each within [low, high]."""

    def memberships(self, x: np.ndarray) -> np.ndarray:
        """Memberships of x (n,) clipped to the range, in every term: (n, n_terms)."""
        x = np.clip(np.asarray(x, dtype=float), self.low, self.high)[:, None]
        a, b, c, d = self.shapes.T
        with np.errstate(divide="ignore", invalid="ignore"):
            rise = np.where(b > a, (x - a) / np.where(b > a, b - a, 1.0), 1.0)
            fall = np.where(d > c, (d - x) / np.where(d > c, d - c, 1.0), 1.0)
        inside = (x >= a) & (x <= d)
        return np.where(inside, np.clip(np.minimum(rise, fall), 0.0, 1.0), 0.0)

    def is_triangle(self, k: int) -> bool:
        return bool(self.shapes[k, 1] == self.shapes[k, 2])


@dataclass(frozen=True)
class OutputVariable:
    """An output and its terms: constants (zero-order Takagi-Sugeno) or linear functions of the
    inputs (first-order), each ``c + a . x`` with x the seven inputs clipped to their ranges."""

    name: str
    low: float
    high: float
    terms: tuple[str, ...]
    coefficients: np.ndarray
    """Per term a_theta1 .. a_goal_dy, then c: of shape (n_terms, 8); a constant term has a == 0."""
    linear: tuple[bool, ...]
    """Per term: written as ``Linear`` (True) or ``Constant`` (False)."""
    default: float = 0.0
    """The output where no rule that names it fires."""

    def formula(self, k: int) -> str:
        """Term ``k``'s value as text: '0.0123' or '0.0123 + 0.031 goal_dx - 0.0042 goal_dy'."""
        *slopes, constant = self.coefficients[k]
        text = f"{constant:.4g}"
        for name, a in zip(INPUTS, slopes, strict=True):
            if a:
                text += f" {'-' if a < 0 else '+'} {abs(a):.4g} {name}"
        return text

    def values(self, x: np.ndarray) -> np.ndarray:
        """Every term's value at the clipped inputs x (n, 7): (n, n_terms)."""
        return x @ self.coefficients[:, :-1].T + self.coefficients[:, -1]


class AimedBeside:
    """A policy shown the goal's offset turned by ``degrees`` about the end-effector: it drives
    toward a virtual goal beside the real one."""

    def __init__(self, policy: Any, degrees: float):
        self.policy, self.name = policy, policy.name
        a = np.radians(degrees)
        self.turn = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])  # row vectors @ turn

    def act(self, obs: np.ndarray) -> np.ndarray:
        turned = obs.copy()
        turned[:, 5:7] = obs[:, 5:7] @ self.turn
        return self.policy.act(turned)


@dataclass(frozen=True)
class RuleBase:
    """Rules ``IF x_i IS T AND ... THEN y_j IS C AND ...`` over the task's seven inputs and three outputs.

    ``antecedents[r, i]`` is the term of input ``i`` that rule ``r`` names, or -1 where the rule
    does not look at that input; ``consequents[r, j]`` likewise for output ``j``.
    """

    name: str
    inputs: tuple[InputVariable, ...]
    """The seven inputs, in the order of ``INPUTS``."""
    outputs: tuple[OutputVariable, ...]
    """The three outputs, in the order of ``OUTPUTS``."""
    antecedents: np.ndarray
    """Term index per rule and input, of shape (n_rules, 7); -1: not in the rule."""
    consequents: np.ndarray
    """Term index per rule and output, of shape (n_rules, 3); -1: not in the rule."""
    conjunction: str = "AlgebraicProduct"
    description: str = ""
    notes: tuple[str, ...] = ()
    """Comment lines of the file (provenance: what made it)."""
    task: Task = field(default=KELLY1996, compare=False)

    def __post_init__(self) -> None:
        if tuple(v.name for v in self.inputs) != INPUTS or tuple(v.name for v in self.outputs) != OUTPUTS:
            raise InputError(f"a rule base has the inputs {', '.join(INPUTS)} and the outputs {', '.join(OUTPUTS)}")
        if self.conjunction not in CONJUNCTIONS:
            raise InputError(f"conjunction must be one of {', '.join(CONJUNCTIONS)}, not {self.conjunction!r}")
        ante = np.asarray(self.antecedents, dtype=np.int64).reshape(-1, len(INPUTS))
        cons = np.asarray(self.consequents, dtype=np.int64).reshape(-1, len(OUTPUTS))
        if len(ante) != len(cons) or len(ante) == 0:
            raise InputError("a rule base needs at least one rule, each with antecedents and consequents")
        for k, variables, table in ((0, self.inputs, ante), (1, self.outputs, cons)):
            for j, v in enumerate(variables):
                if np.any((table[:, j] < -1) | (table[:, j] >= len(v.terms))):
                    raise InputError(f"a rule names a term of {v.name} that does not exist")
            if np.any(np.all(table < 0, axis=1)):
                raise InputError(f"a rule has no {'consequent' if k else 'antecedent'}")
        object.__setattr__(self, "antecedents", ante)
        object.__setattr__(self, "consequents", cons)

    def __len__(self) -> int:
        return len(self.antecedents)

    @property
    def escape_views_first(self) -> bool:
        """Whether ``escape`` hands a stalled run to these rules aimed beside the goal before the
        reactive step (a header note, :data:`BESIDE_FIRST`); else after it."""
        return any(note.startswith(BESIDE_FIRST) for note in self.notes)

    @property
    def escape_views(self) -> tuple[Callable[[np.ndarray], np.ndarray], ...]:
        """``escape``'s drivers of these rules besides their own decision (``Guarded`` runs each through
        the layers, which see the real goal): the rules aiming beside the goal, :data:`BESIDE_GOAL`."""
        return tuple(AimedBeside(self, sign * degrees).act for degrees in BESIDE_GOAL for sign in (1, -1))

    # -- acting ---------------------------------------------------------------

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(n, 7) observations -> (n, 3) delta theta, the rules alone, compiled."""
        obs = np.ascontiguousarray(check_obs(obs), dtype=np.float64)
        out = np.empty((len(obs), 3))
        kernel = _act_parallel if len(obs) >= PARALLEL_ROWS else _act_serial
        kernel(obs, *self._packed, out)  # clipped to the outputs' ranges within the step bound
        return out

    def numpy_act(self, obs: np.ndarray) -> np.ndarray:
        """``act`` in plain NumPy: the reference the kernel is tested against."""
        obs = check_obs(obs)
        return np.clip(self.defuzzify(self.firing(obs), obs), -self.task.max_step, self.task.max_step)

    def firing(self, obs: np.ndarray) -> np.ndarray:
        """Each rule's firing strength, of shape (n, n_rules)."""
        obs = np.asarray(obs, dtype=float)
        firing = np.ones((len(obs), len(self)))
        for i, variable in enumerate(self.inputs):
            used = self.antecedents[:, i] >= 0
            if not used.any():
                continue
            mu = variable.memberships(obs[:, i])[:, self.antecedents[used, i]]
            firing[:, used] = (
                firing[:, used] * mu if self.conjunction == "AlgebraicProduct" else np.minimum(firing[:, used], mu)
            )
        return firing

    def clipped(self, obs: np.ndarray) -> np.ndarray:
        """The inputs (n, 7) clipped to their variables' ranges, as the engine sees them."""
        return np.clip(obs, [v.low for v in self.inputs], [v.high for v in self.inputs])

    def defuzzify(self, firing: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Outputs (n, 3) from the rules' firing (n, n_rules) at ``obs`` (n, 7): per output, the
        firing-weighted mean of the named terms' values."""
        x = self.clipped(np.asarray(obs, dtype=float))
        out = np.empty((len(firing), len(self.outputs)))
        for j, variable in enumerate(self.outputs):
            named = self.consequents[:, j] >= 0
            weight = firing[:, named]
            total = weight.sum(axis=1)
            values = variable.values(x)[:, self.consequents[named, j]]
            mean = np.sum(weight * values, axis=1) / np.where(total > 0, total, 1.0)
            out[:, j] = np.clip(np.where(total > 0, mean, variable.default), variable.low, variable.high)
        return out

    def consequent_values(self, obs: np.ndarray) -> np.ndarray:
        """What each rule says each output should be at ``obs`` (n, 7): (n, n_rules, 3), NaN where a
        rule names no term of that output."""
        x = self.clipped(np.asarray(obs, dtype=float))
        out = np.full((len(x), len(self), len(self.outputs)), np.nan)
        for j, variable in enumerate(self.outputs):
            named = self.consequents[:, j] >= 0
            out[:, named, j] = variable.values(x)[:, self.consequents[named, j]]
        return out

    @property
    def order(self) -> int:
        """0: every output term a constant; 1: some are linear functions of the inputs."""
        return int(any(any(v.linear) for v in self.outputs))

    @cached_property
    def _packed(self) -> tuple[np.ndarray, ...]:
        """The arrays the kernel takes (built on first use)."""
        return _pack(self)

    # -- reading --------------------------------------------------------------

    def rule_text(self, r: int) -> str:
        """Rule ``r`` as a sentence: 'IF goal_dx IS PS AND obstacle_dy IS NM THEN dtheta1 IS PS ...', a
        linear consequent as its formula ('THEN dtheta1 = 0.012 + 0.031 goal_dx - 0.004 goal_dy ...')."""
        ifs = [f"{v.name} IS {v.terms[t]}" for v, t in zip(self.inputs, self.antecedents[r], strict=True) if t >= 0]
        thens = [
            f"{v.name} = {v.formula(t)}" if v.linear[t] else f"{v.name} IS {v.terms[t]}"
            for v, t in zip(self.outputs, self.consequents[r], strict=True)
            if t >= 0
        ]
        return f"IF {' AND '.join(ifs)} THEN {' AND '.join(thens)}"

    def mean_antecedents(self) -> float:
        return float(np.mean(np.sum(self.antecedents >= 0, axis=1)))

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rules": len(self),
            "mean_antecedents": self.mean_antecedents(),
            "terms": {v.name: list(v.terms) for v in (*self.inputs, *self.outputs)},
        }


def _pack(rules: RuleBase) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rule base in four flat arrays for the kernel (three array arguments and one switch vector
    cost less to pass at batch 1 than a dozen).

    ``floats``: per input its range (7 x 2), per input term its corners (T x 4), per output term its
    coefficients (U x 8), per output its bounds (the range within the step bound) and default (3 x 3).
    ``terms``: per input term the input it belongs to (T). ``rules``: per rule where its antecedents
    start in ``antecedents`` (R + 1), then per rule and output the flat output term or -1 (R x 3).
    ``antecedents``: the flat input terms of every rule's antecedents, rule after rule.
    """
    offsets = np.cumsum([0] + [len(v.terms) for v in rules.inputs])
    out_offsets = np.cumsum([0] + [len(v.terms) for v in rules.outputs])
    step = rules.task.max_step
    bounds = [[max(v.low, -step), min(v.high, step), v.default] for v in rules.outputs]
    floats = np.concatenate(
        [
            np.array([[v.low, v.high] for v in rules.inputs]).ravel(),
            np.concatenate([v.shapes for v in rules.inputs]).ravel(),
            np.concatenate([v.coefficients for v in rules.outputs]).ravel(),
            np.array(bounds).ravel(),
        ]
    ).astype(np.float64)
    terms = np.concatenate([np.full(len(v.terms), i) for i, v in enumerate(rules.inputs)]).astype(np.int64)
    used = rules.antecedents >= 0
    antecedents = (rules.antecedents + offsets[:-1])[used].astype(np.int64)  # row by row: rule order
    starts = np.concatenate([[0], np.cumsum(used.sum(axis=1))]).astype(np.int64)
    consequents = np.where(rules.consequents >= 0, rules.consequents + out_offsets[:-1], -1).astype(np.int64)
    layout = np.concatenate([[int(rules.conjunction == "AlgebraicProduct")], starts, consequents.ravel()])
    return floats, terms, layout.astype(np.int64), antecedents


@numba.njit(cache=True)
def _decide(x, floats, terms, layout, antecedents, mu, out):  # pragma: no cover
    """One observation (7,) -> the three outputs, written into out (3,); mu is scratch (T,)."""
    n_terms, n_rules = terms.shape[0], (layout.shape[0] - 2) // 4
    product = layout[0] == 1
    starts, consequents = layout[1 : n_rules + 2], layout[n_rules + 2 :]
    shapes = floats[14 : 14 + 4 * n_terms]
    coefficients = floats[14 + 4 * n_terms : floats.shape[0] - 9]
    bounds = floats[floats.shape[0] - 9 :]
    xc = np.empty(7)
    for i in range(7):
        xc[i] = min(max(x[i], floats[2 * i]), floats[2 * i + 1])
    for t in range(n_terms):
        v = xc[terms[t]]
        a, b, c, d = shapes[4 * t], shapes[4 * t + 1], shapes[4 * t + 2], shapes[4 * t + 3]
        if v < a or v > d:
            mu[t] = 0.0
            continue
        rise = (v - a) / (b - a) if b > a else 1.0
        fall = (d - v) / (d - c) if d > c else 1.0
        mu[t] = min(max(min(rise, fall), 0.0), 1.0)
    num = np.zeros(3)
    den = np.zeros(3)
    for r in range(n_rules):
        w = 1.0
        for k in range(starts[r], starts[r + 1]):
            m = mu[antecedents[k]]
            w = w * m if product else min(w, m)
            if w == 0.0:
                break
        if w == 0.0:
            continue
        for j in range(3):
            u = consequents[3 * r + j]
            if u >= 0:
                z = coefficients[8 * u + 7]
                for i in range(7):
                    z += coefficients[8 * u + i] * xc[i]
                num[j] += w * z
                den[j] += w
    for j in range(3):
        y = num[j] / den[j] if den[j] > 0.0 else bounds[3 * j + 2]
        out[j] = min(max(y, bounds[3 * j]), bounds[3 * j + 1])


@numba.njit(cache=True)
def _act_serial(obs, floats, terms, layout, antecedents, out):  # pragma: no cover
    mu = np.empty(terms.shape[0])
    for n in range(obs.shape[0]):
        _decide(obs[n], floats, terms, layout, antecedents, mu, out[n])


@numba.njit(cache=True, parallel=True)
def _act_parallel(obs, floats, terms, layout, antecedents, out):  # pragma: no cover
    for n in numba.prange(obs.shape[0]):
        mu = np.empty(terms.shape[0])
        _decide(obs[n], floats, terms, layout, antecedents, mu, out[n])


LABELS = {
    3: ("N", "ZE", "P"),
    5: ("NL", "NS", "ZE", "PS", "PL"),
    7: ("NL", "NM", "NS", "ZE", "PS", "PM", "PL"),
    9: ("NL", "NM", "NS", "NVS", "ZE", "PVS", "PS", "PM", "PL"),
}
"""The paper's linguistic labels (negative large ... zero ... positive large) by number of terms,
over each variable's range from low to high (for the joint angles: from one limit to the other)."""
DIGITS = 6  # term corners and constants are rounded to this many decimals, so a file says them exactly


def labels(n: int) -> tuple[str, ...]:
    """Names of ``n`` terms ordered from low to high."""
    if n in LABELS:
        return LABELS[n]
    return tuple(f"T{k}" for k in range(n))


def partition(name: str, low: float, high: float, centres: np.ndarray) -> InputVariable:
    """A Ruspini partition of [low, high]: triangles whose feet sit on the neighbouring centres, the
    first and last ones shoulders; ``centres`` (n,) increase from 0 to 1 over the range."""
    at = np.round(low + np.asarray(centres, dtype=float) * (high - low), DIGITS)
    at[0], at[-1] = low, high
    shapes = np.stack([np.r_[at[0], at[:-1]], at, at, np.r_[at[1:], at[-1]]], axis=1)
    return InputVariable(name, float(low), float(high), labels(len(at)), shapes)


def constants(name: str, low: float, high: float, centres: np.ndarray, default: float = 0.0) -> OutputVariable:
    """An output whose terms are constants at ``centres`` (n,), from 0 to 1 over [low, high]."""
    values = np.round(low + np.asarray(centres, dtype=float) * (high - low), DIGITS)
    coefficients = np.zeros((len(values), len(INPUTS) + 1))
    coefficients[:, -1] = values
    return OutputVariable(
        name, float(low), float(high), labels(len(values)), coefficients, (False,) * len(values), default
    )
