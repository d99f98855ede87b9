"""A rule base as MATLAB's FIS and as IEC 61131-7 FCL, for engines nfarm did not write.

Beside :mod:`nfarm.rules.fll` (fuzzylite's own language, which nfarm also reads), these writers
put a :class:`~nfarm.rules.base.RuleBase` into the two other formats fuzzylite imports, in the
dialect of fuzzylite's own exporters: a Takagi-Sugeno (``sugeno``) engine with constant outputs,
the rule base's conjunction (``prod`` or ``min``) as AND, weighted-average outputs, each output's
default value where no rule fires, the variables' ranges, and the same triangles and trapezoids
(shoulders included) as the FLL file. Numbers are written at full precision (``repr``), so an
engine that loads a file reproduces nfarm's outputs.

What the formats cannot say: fuzzylite 6.0 imports neither format's inputs with ``lock-range``,
so an input outside its range is clipped by nfarm (and by fuzzylite reading the FLL file) but not
by an engine reading FIS or FCL. The task's observations stay within the ranges distillation
gives (the joint limits; twice the reach for the relative positions). fuzzylite 6.0 also leaves
out rules that fire at most 1e-6 (its tolerance), a difference of about 1e-8 rad on real states.
The writers are one-way: nfarm reads rule bases from FLL only.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from nfarm.rules.base import InputVariable, RuleBase
from nfarm.rules.fll import DESCRIPTIONS, _rule_fll, number
from nfarm.world.files import atomic_write

FIS_AND = {"AlgebraicProduct": "prod", "Minimum": "min"}
FCL_AND = {"AlgebraicProduct": "PROD", "Minimum": "MIN"}


def plain_name(name: str) -> str:
    """A name both formats take as it is: letters, digits and underscores ('rules' if none)."""
    return re.sub(r"\W", "_", name, flags=re.ASCII) or "rules"


def _shape(shape: tuple[float, ...]) -> tuple[str, tuple[float, ...]]:
    """('triangle' | 'trapezoid', corners) of a term (a, b, c, d), as FLL writes it."""
    a, b, c, d = shape
    return ("triangle", (a, b, d)) if b == c else ("trapezoid", (a, b, c, d))


def _numbers(values: tuple[float, ...]) -> str:
    return " ".join(number(x) for x in values)


# -- FIS (MATLAB's Fuzzy Logic Toolbox) -----------------------------------------------------------

FIS_MF = {"triangle": "trimf", "trapezoid": "trapmf"}


def fis_text(rules: RuleBase) -> str:
    """The rule base as a MATLAB FIS file, the Takagi-Sugeno dialect fuzzylite imports."""
    lines = [f"# {note}" for note in rules.notes]
    lines += [f"# {rules.description}"] if rules.description else []
    lines += [
        "[System]",
        f"Name='{plain_name(rules.name)}'",
        "Type='sugeno'",
        "Version=2.0",
        f"NumInputs={len(rules.inputs)}",
        f"NumOutputs={len(rules.outputs)}",
        f"NumRules={len(rules)}",
        f"AndMethod='{FIS_AND[rules.conjunction]}'",
        "OrMethod='max'",
        "ImpMethod='prod'",
        "AggMethod='max'",
        "DefuzzMethod='wtaver'",
    ]
    for k, v in enumerate(rules.inputs, start=1):
        lines += ["", f"# {v.name}: {DESCRIPTIONS.get(v.name, '')}", f"[Input{k}]"]
        lines += [f"Name='{v.name}'", f"Range=[{number(v.low)} {number(v.high)}]", f"NumMFs={len(v.terms)}"]
        lines += [f"MF{t}='{name}':{_fis_mf(v, t - 1)}" for t, name in enumerate(v.terms, start=1)]
    for k, v in enumerate(rules.outputs, start=1):
        lines += ["", f"# {v.name}: {DESCRIPTIONS.get(v.name, '')}", f"[Output{k}]"]
        lines += [f"Name='{v.name}'", f"Range=[{number(v.low)} {number(v.high)}]"]
        lines += [f"Default={number(v.default)}", "LockRange=1", f"NumMFs={len(v.terms)}"]
        for t, (name, coefficients, linear) in enumerate(zip(v.terms, v.coefficients, v.linear, strict=True), start=1):
            kind, numbers = ("linear", coefficients) if linear else ("constant", coefficients[-1:])
            lines.append(f"MF{t}='{name}':'{kind}',[{_numbers(numbers)}]")
    lines += ["", "[Rules]"]
    lines += [_fis_rule(rules, r) for r in range(len(rules))]
    return "\n".join(lines) + "\n"


def _fis_mf(v: InputVariable, t: int) -> str:
    kind, corners = _shape(tuple(v.shapes[t]))
    return f"'{FIS_MF[kind]}',[{_numbers(corners)}]"


def _fis_rule(rules: RuleBase, r: int) -> str:
    """'i1 ... i7, o1 o2 o3 (weight) : 1': 1-based term numbers, 0 where the rule does not look; 1 is AND."""
    ifs = " ".join(str(t + 1) for t in rules.antecedents[r])
    thens = " ".join(str(t + 1) for t in rules.consequents[r])
    return f"{ifs}, {thens} (1) : 1"


def save_fis(path: str | os.PathLike, rules: RuleBase) -> Path:
    """Write the rule base as a FIS file, atomically."""
    text = fis_text(rules)
    return atomic_write(path, lambda f: f.write(text))


# -- FCL (IEC 61131-7 Fuzzy Control Language) -----------------------------------------------------

FCL_TERM = {"triangle": "Triangle", "trapezoid": "Trapezoid"}


def fcl_text(rules: RuleBase) -> str:
    """The rule base as an FCL function block, the dialect of fuzzylite's FCL exporter."""
    lines = [f"// {note}" for note in rules.notes]
    lines += [f"// {rules.description}"] if rules.description else []
    lines += [f"FUNCTION_BLOCK {plain_name(rules.name)}", ""]
    for kind, variables in (("VAR_INPUT", rules.inputs), ("VAR_OUTPUT", rules.outputs)):
        lines.append(kind)
        lines += [f"  {v.name}: REAL; // {DESCRIPTIONS.get(v.name, '')}" for v in variables]
        lines += ["END_VAR", ""]
    for v in rules.inputs:
        lines += [f"FUZZIFY {v.name}", f"  RANGE := ({number(v.low)} .. {number(v.high)});"]
        for name, shape in zip(v.terms, v.shapes, strict=True):
            kind, corners = _shape(tuple(shape))
            lines.append(f"  TERM {name} := {FCL_TERM[kind]} {_numbers(corners)};")
        lines += ["END_FUZZIFY", ""]
    for v in rules.outputs:
        lines += [f"DEFUZZIFY {v.name}", f"  RANGE := ({number(v.low)} .. {number(v.high)});"]
        for name, coefficients, linear in zip(v.terms, v.coefficients, v.linear, strict=True):
            value = f"Linear {_numbers(coefficients)}" if linear else number(coefficients[-1])
            lines.append(f"  TERM {name} := {value};")
        lines += ["  METHOD : COGS;", f"  DEFAULT := {number(v.default)};", "  LOCK : RANGE;", "END_DEFUZZIFY", ""]
    lines += ["RULEBLOCK rules", f"  AND : {FCL_AND[rules.conjunction]};", "  ACT : PROD;"]
    lines += [f"  RULE {r + 1} : {_rule_fll(rules, r)};" for r in range(len(rules))]
    lines += ["END_RULEBLOCK", "", "END_FUNCTION_BLOCK"]
    return "\n".join(lines) + "\n"


def save_fcl(path: str | os.PathLike, rules: RuleBase) -> Path:
    """Write the rule base as an FCL file, atomically."""
    text = fcl_text(rules)
    return atomic_write(path, lambda f: f.write(text))
