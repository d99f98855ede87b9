"""Linguistic rule bases: readable fuzzy rules that drive the arm, and the files fuzzy tools load.

- :mod:`nfarm.rules.base`: the rule base (terms, rules, the compiled Takagi-Sugeno decision);
- :mod:`nfarm.rules.fll`: fuzzylite's FLL, the rule base's file format;
- :mod:`nfarm.rules.distill`: any policy distilled into a rule base, DAgger-style.
"""

from nfarm.rules.base import INPUTS, OUTPUTS, InputVariable, OutputVariable, RuleBase
from nfarm.rules.fll import load_fll, save_fll

__all__ = ["INPUTS", "OUTPUTS", "InputVariable", "OutputVariable", "RuleBase", "load_fll", "save_fll"]
