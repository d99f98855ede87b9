"""FLL, fuzzylite's language: the rule base's file format, read and written by nfarm.

The writer emits what fuzzylite's own exporter does for a Takagi-Sugeno engine; the reader takes
that subset of FLL (triangle and trapezoid input terms, constant or linear output terms,
``and``-joined rules, weighted-average outputs) and refuses everything else with one line that says what and
where. Reading parses text only: nothing in a file is ever executed.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.rules.base import CONJUNCTIONS, INPUTS, OUTPUTS, InputVariable, OutputVariable, RuleBase
from nfarm.world.files import atomic_write, read_bytes, short
from nfarm.world.task import KELLY1996, Task

MAX_FLL_BYTES = 16 * 1024 * 1024
MAX_RULES = 100_000
MAX_TERMS = 1_000
RANGE_TOLERANCE = 1e-9  # [units of the variable] a term corner may lie this far outside its range
DESCRIPTIONS = {
    "theta1": "joint 1 angle from the base's x axis [rad]",
    "theta2": "joint 2 angle from link 1's axis [rad]",
    "theta3": "joint 3 angle from link 2's axis [rad]",
    "obstacle_dx": "obstacle centre minus end-effector, x [m]",
    "obstacle_dy": "obstacle centre minus end-effector, y [m]",
    "goal_dx": "goal minus end-effector, x [m]",
    "goal_dy": "goal minus end-effector, y [m]",
    "dtheta1": "step of joint 1 [rad]",
    "dtheta2": "step of joint 2 [rad]",
    "dtheta3": "step of joint 3 [rad]",
}
RULE_FORM = "a rule reads 'if VARIABLE is TERM [and ...] then OUTPUT is TERM [and ...]'"
UNSUPPORTED_WORDS = {"or", "with", "not", "any", "very", "somewhat", "seldom", "extremely"}
RULE_WORDS = UNSUPPORTED_WORDS | {"if", "then", "is", "and"}
TERM_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
"""A term's name: an ASCII identifier, as fuzzylite (which drops other characters) and FIS and FCL need."""


def number(x: float) -> str:
    """A float as FLL text that reads back to the same float."""
    return repr(float(x))


def fll_text(rules: RuleBase) -> str:
    """The rule base as FLL text."""
    lines = [f"# {note}" for note in rules.notes]
    lines += [f"Engine: {rules.name}", f"description: {rules.description}"]
    for v in rules.inputs:
        lines += _variable_head("InputVariable", v)
        for name, (a, b, c, d) in zip(v.terms, v.shapes, strict=True):
            corners = (a, b, d) if b == c else (a, b, c, d)
            kind = "Triangle" if b == c else "Trapezoid"
            lines.append(f"  term: {name} {kind} {' '.join(number(x) for x in corners)}")
    for v in rules.outputs:
        lines += _variable_head("OutputVariable", v)
        lines += [
            "  aggregation: none",
            "  defuzzifier: WeightedAverage TakagiSugeno",
            f"  default: {number(v.default)}",
            "  lock-previous: false",
        ]
        for name, coefficients, linear in zip(v.terms, v.coefficients, v.linear, strict=True):
            kind, numbers = ("Linear", coefficients) if linear else ("Constant", coefficients[-1:])
            lines.append(f"  term: {name} {kind} {' '.join(number(x) for x in numbers)}")
    lines += [
        "RuleBlock: rules",
        "  enabled: true",
        f"  conjunction: {rules.conjunction}",
        "  disjunction: none",
        "  implication: AlgebraicProduct",
        "  activation: General",
    ]
    lines += [f"  rule: {_rule_fll(rules, r)}" for r in range(len(rules))]
    return "\n".join(lines) + "\n"


def _variable_head(kind: str, v: InputVariable | OutputVariable) -> list[str]:
    return [
        f"{kind}: {v.name}",
        f"  description: {DESCRIPTIONS.get(v.name, '')}",
        "  enabled: true",
        f"  range: {number(v.low)} {number(v.high)}",
        "  lock-range: true",
    ]


def _rule_fll(rules: RuleBase, r: int) -> str:
    ifs = [f"{v.name} is {v.terms[t]}" for v, t in zip(rules.inputs, rules.antecedents[r], strict=True) if t >= 0]
    thens = [f"{v.name} is {v.terms[t]}" for v, t in zip(rules.outputs, rules.consequents[r], strict=True) if t >= 0]
    return f"if {' and '.join(ifs)} then {' and '.join(thens)}"


def save_fll(path: str | os.PathLike, rules: RuleBase) -> Path:
    """Write the rule base as an FLL file, atomically."""
    text = fll_text(rules)
    return atomic_write(path, lambda f: f.write(text))


def load_fll(path: str | os.PathLike, task: Task = KELLY1996) -> RuleBase:
    """Read an FLL rule base; every defect is an InputError naming the file and the line."""
    raw = read_bytes(path, MAX_FLL_BYTES, "rule base")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    try:
        return parse_fll(text, task)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


class _Section:
    def __init__(self, kind: str, name: str, line: int):
        self.kind, self.name, self.line = kind, name, line
        self.props: dict[str, tuple[str, int]] = {}
        self.terms: list[tuple[str, str, list[str], int]] = []
        self.rules: list[tuple[str, int]] = []


SECTION_KEYS = {
    "Engine": {"description"},
    "InputVariable": {"description", "enabled", "range", "lock-range", "term"},
    "OutputVariable": {
        "description",
        "enabled",
        "range",
        "lock-range",
        "term",
        "aggregation",
        "defuzzifier",
        "default",
        "lock-previous",
    },
    "RuleBlock": {"description", "enabled", "conjunction", "disjunction", "implication", "activation", "rule"},
}


def parse_fll(text: str, task: Task = KELLY1996) -> RuleBase:
    """Parse FLL text into a :class:`RuleBase` (errors name the line)."""
    notes: list[str] = []
    sections: list[_Section] = []
    for number_, raw in enumerate(text.splitlines(), start=1):
        line, _, comment = raw.partition("#")
        if not line.strip():
            if comment.strip() and not sections:
                notes.append(comment.strip())
            continue
        key, colon, value = line.strip().partition(":")
        key, value = key.strip(), value.strip()
        if not colon:
            raise InputError(f"line {number_}: expected 'key: value', got {short(line.strip())}")
        if key in SECTION_KEYS:
            sections.append(_Section(key, value, number_))
            continue
        if not sections:
            raise InputError(f"line {number_}: {short(key)} before any Engine, variable or RuleBlock")
        section = sections[-1]
        if key not in SECTION_KEYS[section.kind]:
            raise InputError(f"line {number_}: unknown key {short(key)} in {section.kind} {short(section.name)}")
        if key == "term":
            parts = value.split()
            if len(parts) < 2:
                raise InputError(f"line {number_}: a term needs a name, a kind and its parameters")
            section.terms.append((parts[0], parts[1], parts[2:], number_))
        elif key == "rule":
            section.rules.append((value, number_))
        elif key in section.props:
            raise InputError(f"line {number_}: {key} given twice in {section.kind} {short(section.name)}")
        else:
            section.props[key] = (value, number_)
    return _build(sections, notes, task)


def _build(sections: list[_Section], notes: list[str], task: Task) -> RuleBase:
    if not sections:
        raise InputError("empty rule base (no Engine, variables or RuleBlock)")
    engines = [s for s in sections if s.kind == "Engine"]
    blocks = [s for s in sections if s.kind == "RuleBlock"]
    if len(engines) > 1 or len(blocks) > 1:
        raise InputError("a rule base file holds one Engine and one RuleBlock")
    inputs = _variables(sections, "InputVariable", INPUTS, _input)
    order = [s.name for s in sections if s.kind == "InputVariable"]
    outputs = _variables(sections, "OutputVariable", OUTPUTS, lambda s: _output(s, order))
    if not blocks:
        raise InputError("no RuleBlock (truncated file?)")
    block = blocks[0]
    _expect(block, "enabled", "true")
    conjunction = block.props.get("conjunction", ("AlgebraicProduct", block.line))
    if conjunction[0] not in CONJUNCTIONS:
        raise InputError(f"line {conjunction[1]}: conjunction must be one of {', '.join(CONJUNCTIONS)}")
    _expect(block, "activation", "General")
    if not block.rules:
        raise InputError(f"line {block.line}: the RuleBlock holds no rule")
    if len(block.rules) > MAX_RULES:
        raise InputError(f"line {block.line}: more than {MAX_RULES} rules")
    ante = np.full((len(block.rules), len(INPUTS)), -1, dtype=np.int64)
    cons = np.full((len(block.rules), len(OUTPUTS)), -1, dtype=np.int64)
    for r, (text, line) in enumerate(block.rules):
        _parse_rule(text, line, inputs, outputs, ante[r], cons[r])
    engine = engines[0] if engines else None
    return RuleBase(
        name=(engine.name if engine else "") or "rules",
        inputs=tuple(inputs[name] for name in INPUTS),
        outputs=tuple(outputs[name] for name in OUTPUTS),
        antecedents=ante,
        consequents=cons,
        conjunction=conjunction[0],
        description=engine.props.get("description", ("", 0))[0] if engine else "",
        notes=tuple(notes),
        task=task,
    )


def _variables(sections: list[_Section], kind: str, names: tuple[str, ...], make: Any) -> dict[str, Any]:
    found: dict[str, Any] = {}
    for s in sections:
        if s.kind != kind:
            continue
        if s.name not in names:
            raise InputError(f"line {s.line}: unknown {kind} {short(s.name)}; the variables are {', '.join(names)}")
        if s.name in found:
            raise InputError(f"line {s.line}: {kind} {s.name} defined twice")
        found[s.name] = make(s)
    missing = [n for n in names if n not in found]
    if missing:
        raise InputError(f"no {kind} {', '.join(missing)} (truncated file?)")
    return found


def _range(s: _Section) -> tuple[float, float]:
    if "range" not in s.props:
        raise InputError(f"line {s.line}: {s.kind} {s.name} has no range")
    value, line = s.props["range"]
    parts = value.split()
    low, high = (_float(p, line, f"the range of {s.name}") for p in parts) if len(parts) == 2 else (0.0, -1.0)
    if len(parts) != 2 or not low < high:
        raise InputError(f"line {line}: the range of {s.name} must be two numbers, low < high")
    _expect(s, "enabled", "true")
    return low, high


def _expect(s: _Section, key: str, wanted: str) -> None:
    value, line = s.props.get(key, (wanted, s.line))
    if value != wanted:
        raise InputError(f"line {line}: {s.kind} {short(s.name)}: nfarm reads {key}: {wanted}, not {short(value)}")


def _terms(s: _Section) -> list[tuple[str, str, list[str], int]]:
    if not s.terms:
        raise InputError(f"line {s.line}: {s.kind} {s.name} has no term")
    if len(s.terms) > MAX_TERMS:
        raise InputError(f"line {s.line}: {s.name} has more than {MAX_TERMS} terms")
    seen: set[str] = set()
    for name, _, _, line in s.terms:
        if not TERM_NAME.match(name) or name in RULE_WORDS:
            raise InputError(
                f"line {line}: term {short(name)} of {s.name}: a term's name is letters, digits and _ (no rule word)"
            )
        if name in seen:
            raise InputError(f"line {line}: term {short(name)} of {s.name} defined twice")
        seen.add(name)
    return s.terms


def _input(s: _Section) -> InputVariable:
    low, high = _range(s)
    shapes = []
    for name, kind, params, line in _terms(s):
        counts = {"Triangle": 3, "Trapezoid": 4}
        if kind not in counts or len(params) != counts[kind]:
            raise InputError(
                f"line {line}: term {short(name)} of {s.name}: input terms are 'Triangle a b c' or 'Trapezoid a b c d'"
            )
        x = [_float(p, line, f"term {name} of {s.name}") for p in params]
        corners = (x[0], x[1], x[1], x[2]) if kind == "Triangle" else tuple(x)
        if not all(p <= q for p, q in zip(corners, corners[1:], strict=False)):
            raise InputError(f"line {line}: term {short(name)} of {s.name}: its corners must not decrease")
        if corners[0] < low - RANGE_TOLERANCE or corners[-1] > high + RANGE_TOLERANCE:
            raise InputError(f"line {line}: term {short(name)} of {s.name} lies outside its range [{low}, {high}]")
        shapes.append(corners)
    return InputVariable(s.name, low, high, tuple(t[0] for t in s.terms), np.array(shapes, dtype=float))


def _output(s: _Section, order: list[str]) -> OutputVariable:
    low, high = _range(s)
    _expect(s, "aggregation", "none")
    _expect(s, "lock-previous", "false")
    defuzzifier, line = s.props.get("defuzzifier", ("", s.line))
    if defuzzifier.split()[:1] != ["WeightedAverage"]:
        raise InputError(f"line {line}: {s.name}: nfarm reads Takagi-Sugeno outputs (defuzzifier: WeightedAverage)")
    value, line = s.props.get("default", ("0.0", s.line))
    default = _float(value, line, f"the default of {s.name}")
    rows, linear = [], []
    for name, kind, params, line in _terms(s):
        x = [_float(p, line, f"term {name} of {s.name}") for p in params]
        row = np.zeros(len(INPUTS) + 1)
        if kind == "Constant" and len(x) == 1:
            row[-1] = x[0]
            if not low - RANGE_TOLERANCE <= x[0] <= high + RANGE_TOLERANCE:
                raise InputError(f"line {line}: term {short(name)} of {s.name} lies outside its range [{low}, {high}]")
        elif kind == "Linear" and len(x) in (len(INPUTS), len(INPUTS) + 1):
            for variable, a in zip(order, x, strict=False):  # the coefficients follow the file's input order
                row[INPUTS.index(variable)] = a
            row[-1] = x[len(INPUTS)] if len(x) > len(INPUTS) else 0.0
        else:
            raise InputError(
                f"line {line}: term {short(name)} of {s.name}: output terms are 'Constant c' or 'Linear a1 .. a7 c'"
            )
        rows.append(row)
        linear.append(kind == "Linear")
    return OutputVariable(s.name, low, high, tuple(t[0] for t in s.terms), np.array(rows), tuple(linear), default)


def _float(text: str, line: int, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise InputError(f"line {line}: {what}: {short(text)} is not a number") from None
    if not math.isfinite(x):
        raise InputError(f"line {line}: {what} is NaN or infinite")
    return x


def _parse_rule(
    text: str, line: int, inputs: dict[str, InputVariable], outputs: dict[str, OutputVariable], ante: Any, cons: Any
) -> None:
    words = text.split()
    if UNSUPPORTED_WORDS & set(words):
        raise InputError(
            f"line {line}: nfarm reads rules of 'and'-joined 'VARIABLE is TERM' parts (no or, hedges, with)"
        )
    if len(words) < 8 or words[0] != "if" or words.count("then") != 1:
        raise InputError(f"line {line}: {RULE_FORM}")
    split = words.index("then")
    for part, variables, row, side in (
        (words[1:split], inputs, ante, "input"),
        (words[split + 1 :], outputs, cons, "output"),
    ):
        if len(part) % 4 != 3 or any(w != "and" for w in part[3::4]) or any(w != "is" for w in part[1::4]):
            raise InputError(f"line {line}: {RULE_FORM}")
        for name, term in zip(part[0::4], part[2::4], strict=True):
            if name not in variables:
                raise InputError(f"line {line}: the rule names {short(name)}, which is no {side} variable")
            variable = variables[name]
            if term not in variable.terms:
                raise InputError(f"line {line}: the rule names {short(term)}, which is no term of {name}")
            j = (INPUTS if side == "input" else OUTPUTS).index(name)
            if row[j] >= 0:
                raise InputError(f"line {line}: the rule names {name} twice")
            row[j] = variable.terms.index(term)
