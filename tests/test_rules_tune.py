"""Tuning a grown rule base (ANFIS's recipe): the error falls, the rules keep their antecedents and
readable, ordered terms inside their ranges, the file still round-trips, and it is seeded."""

import numpy as np
import pytest

from nfarm.rules.distill import DistillSettings, grow, variables
from nfarm.rules.fll import fll_text, parse_fll
from nfarm.rules.tune import tune


@pytest.fixture(scope="module")
def data():
    """A target whose switch lies between the default terms of goal_dx, so moving a centre pays."""
    rng = np.random.default_rng(0)
    obs = np.column_stack([rng.uniform(0, 3, (6000, 3)), rng.uniform(-3, 3, (6000, 4))])
    target = np.column_stack(
        [0.05 * np.tanh(8 * (obs[:, 5] - 0.9)), 0.03 * np.sign(obs[:, 6] + 0.3), np.full(6000, 0.05)]
    )
    inputs, outputs = variables(DistillSettings())
    rules = grow(obs, target, inputs, outputs, max_rules=14, max_antecedents=2, linear=tuple(range(7)))
    return obs, target, rules


def _error(rules, obs, target):
    return float(np.sqrt(np.mean((rules.numpy_act(obs) - target) ** 2)))


def test_tuning_lowers_the_error_and_keeps_the_rules_readable(data):
    obs, target, rules = data
    tuned = tune(rules, obs, target, epochs=10, seed=0, batch=200)
    assert _error(tuned, obs, target) < 0.9 * _error(rules, obs, target)
    assert np.array_equal(tuned.antecedents, rules.antecedents)
    for before, after in zip(rules.inputs, tuned.inputs, strict=True):
        assert after.terms == before.terms
        centres = after.shapes[:, 1]
        assert centres[0] == after.low and centres[-1] == after.high and np.all(np.diff(centres) > 0)
    moved = [
        i
        for i, (b, a) in enumerate(zip(rules.inputs, tuned.inputs, strict=True))
        if not np.array_equal(b.shapes, a.shapes)
    ]
    assert 5 in moved  # goal_dx, where the switch is
    assert parse_fll(fll_text(tuned)).antecedents.tolist() == tuned.antecedents.tolist()
    np.testing.assert_allclose(parse_fll(fll_text(tuned)).numpy_act(obs), tuned.numpy_act(obs), atol=1e-9)


def test_an_output_past_the_bound_where_the_label_is_at_it_costs_nothing(data):
    """dtheta3's label is the bound everywhere: the clipped output is exact, whatever the consequent."""
    obs, target, rules = data
    tuned = tune(rules, obs, target, epochs=3, seed=0, batch=200)
    np.testing.assert_allclose(tuned.numpy_act(obs)[:, 2], 0.05, atol=1e-3)


def test_tuning_is_seeded(data):
    obs, target, rules = data
    a, b = (tune(rules, obs, target, epochs=1, seed=1, batch=500) for _ in range(2))
    assert fll_text(a) == fll_text(b)
    assert fll_text(tune(rules, obs, target, epochs=1, seed=2, batch=500)) != fll_text(a)
    assert tune(rules, obs, target, epochs=0) is rules


def test_tuning_refuses_constant_consequents():
    with pytest.raises(ValueError, match="order 1"):
        DistillSettings(order=0, tune=3)
