"""Rule bases: the compiled decision against its NumPy reference, FLL round trips, distillation
(budgets, determinism, the DAgger rounds), any policy under chosen heuristics, and the CLI."""

import json
from dataclasses import replace

import numpy as np
import pytest
from contract import judge_file

from nfarm.apps.cli import main
from nfarm.control.controllers import Guarded, load_policy, with_heuristics
from nfarm.control.heuristics import HEURISTICS, guard, parse_heuristics
from nfarm.errors import InputError
from nfarm.rules.base import BESIDE_FIRST, BESIDE_GOAL, INPUTS, RuleBase
from nfarm.rules.distill import DistillSettings, distill, escape_order, grow, refit, variables
from nfarm.rules.fll import fll_text, load_fll, parse_fll, save_fll
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996

TINY = DistillSettings(rounds=1, scenarios=60, labelled=30, max_rules=40, seed=3)


@pytest.fixture(scope="module")
def linear():
    return distill(load_policy("field"), TINY)[0]


@pytest.fixture(scope="module")
def constant():
    return distill(load_policy("field"), replace(TINY, order=0))[0]


@pytest.fixture(scope="module")
def obs():
    scenarios = sample_scenarios(300, rng=np.random.default_rng(11))
    return KELLY1996.observe(scenarios.theta0, scenarios.obstacle, scenarios.goal)


def test_the_compiled_decision_is_the_numpy_reference_batched_and_single(linear, constant, obs):
    for rules in (linear, constant, replace(linear, conjunction="Minimum")):
        batch = rules.act(obs)
        np.testing.assert_allclose(batch, rules.numpy_act(obs), rtol=0, atol=1e-15)
        np.testing.assert_array_equal(np.concatenate([rules.act(row) for row in obs[:20]]), batch[:20])
        assert np.all(np.abs(batch) <= KELLY1996.max_step)


def test_a_decision_is_the_firing_weighted_mean_of_the_named_terms(linear, obs):
    firing = linear.firing(obs[:5])
    x = linear.clipped(obs[:5])
    for j, output in enumerate(linear.outputs):
        values = output.values(x)[:, linear.consequents[:, j]]  # every rule names every output here
        by_hand = np.sum(firing * values, axis=1) / firing.sum(axis=1)
        np.testing.assert_allclose(linear.defuzzify(firing, obs[:5])[:, j], np.clip(by_hand, -0.05, 0.05))


def test_rules_partition_unity_where_no_child_was_dropped(constant, obs):
    """A tree's leaves fire, together, at most as much as the root: at most 1 (product conjunction)."""
    total = constant.firing(obs).sum(axis=1)
    assert np.all(total <= 1 + 1e-12) and np.median(total) > 0.9


def test_fll_round_trip_is_exact(linear, constant, tmp_path, obs):
    for rules in (linear, constant):
        path = save_fll(tmp_path / "r.fll", rules)
        back = load_fll(path)
        np.testing.assert_array_equal(back.antecedents, rules.antecedents)
        np.testing.assert_array_equal(back.consequents, rules.consequents)
        np.testing.assert_array_equal(back.act(obs), rules.act(obs))
        assert fll_text(back) == path.read_text()
        assert back.notes == rules.notes and back.order == rules.order


def test_linear_coefficients_follow_the_files_input_order(linear, obs):
    """FLL's Linear coefficients go with the inputs in the order the file declares them."""
    text = fll_text(linear)
    blocks = text.split("InputVariable: ")
    head, inputs = blocks[0], blocks[1:]
    tail = inputs[-1][inputs[-1].index("OutputVariable: ") :]
    inputs[-1] = inputs[-1][: inputs[-1].index("OutputVariable: ")]
    order = [0, 1, 2, 3, 4, 6, 5]  # goal_dy before goal_dx
    swapped = head + "".join("InputVariable: " + inputs[i] for i in order) + tail
    lines = []
    for line in swapped.splitlines():
        if " Linear " in line:
            name, kind, *numbers = line.split()[1:]
            numbers[5], numbers[6] = numbers[6], numbers[5]
            line = f"  term: {name} {kind} {' '.join(numbers)}"
        lines.append(line)
    back = parse_fll("\n".join(lines) + "\n")
    np.testing.assert_array_equal(back.act(obs), linear.act(obs))


def test_distillation_keeps_its_budgets_and_names_real_terms(linear, constant):
    for rules in (linear, constant):
        assert len(rules) <= TINY.max_rules
        assert np.all(np.sum(rules.antecedents >= 0, axis=1) <= TINY.max_antecedents)
    assert constant.order == 0 and linear.order == 1
    assert {t for v in constant.outputs for t in v.terms} <= {"NL", "NM", "NS", "NVS", "ZE", "PVS", "PS", "PM", "PL"}
    # order 1: each rule's consequents are linear functions of the inputs, written out in its sentence
    slopes = np.concatenate([v.coefficients[:, :-1] for v in linear.outputs])
    assert np.all(np.any(slopes != 0, axis=0))
    assert "dtheta1 = " in linear.rule_text(0) and "goal_dx" in linear.rule_text(0).split("THEN")[1]


def test_distillation_is_seeded_byte_for_byte(linear, tmp_path):
    again = distill(load_policy("field"), TINY)[0]
    assert fll_text(again) == fll_text(linear)
    other = distill(load_policy("field"), replace(TINY, seed=4))[0]
    assert fll_text(other) != fll_text(linear)


def test_grow_fits_a_function_of_one_input_with_its_terms():
    """A step in goal_dx is learned by splitting on goal_dx alone, and the error falls as rules grow."""
    rng = np.random.default_rng(0)
    obs = np.column_stack([rng.uniform(0, 3, (4000, 3)), rng.uniform(-3, 3, (4000, 4))])
    target = np.column_stack([0.04 * np.tanh(3 * obs[:, 5]), np.zeros(4000), -0.02 * np.sign(obs[:, 6])])
    inputs, outputs = variables(DistillSettings())
    errors = []
    for budget in (7, 13, 19):
        rules = grow(obs, target, inputs, outputs, max_rules=budget, max_antecedents=2, linear=(5, 6))
        errors.append(float(np.sqrt(np.mean((rules.numpy_act(obs) - target) ** 2))))
        used = np.flatnonzero(np.any(rules.antecedents >= 0, axis=0))
        assert set(used) <= {5, 6}
        slopes = np.concatenate([v.coefficients[:, :-1] for v in rules.outputs])
        assert np.all(slopes[:, :5] == 0)  # linear in goal_dx and goal_dy only, as asked
    assert errors[0] > errors[1] > errors[2]
    with pytest.raises(ValueError, match="below the smallest split"):
        grow(obs, target, inputs, outputs, max_rules=2, max_antecedents=2, linear=(5, 6))


@pytest.mark.parametrize("linear", [(5, 6), ()])
def test_refit_keeps_the_rules_and_fits_new_targets(linear):
    """A refit changes the consequents only, and fits targets the rules were not grown on."""
    rng = np.random.default_rng(1)
    obs = np.column_stack([rng.uniform(0, 3, (4000, 3)), rng.uniform(-3, 3, (4000, 4))])
    first = np.column_stack([0.04 * np.tanh(3 * obs[:, 5]), np.zeros(4000), -0.02 * np.sign(obs[:, 6])])
    second = -first
    inputs, outputs = variables(DistillSettings())
    rules = grow(obs, first, inputs, outputs, max_rules=19, max_antecedents=2, linear=linear)
    again = refit(rules, obs, second, outputs, linear)
    np.testing.assert_array_equal(again.antecedents, rules.antecedents)

    def error(r, target):
        return float(np.sqrt(np.mean((r.numpy_act(obs) - target) ** 2)))

    assert error(again, second) < 0.5 * error(rules, second)
    assert abs(error(refit(rules, obs, first, outputs, linear), first) - error(rules, first)) < 1e-3


def test_rounds_after_grow_rounds_keep_the_rules_grown():
    grown = distill(load_policy("field"), TINY)[0]
    kept = distill(load_policy("field"), replace(TINY, rounds=2, grow_rounds=1))[0]
    np.testing.assert_array_equal(kept.antecedents, grown.antecedents)
    assert fll_text(kept) != fll_text(grown)  # the consequents refitted on the second round's data too
    regrown = distill(load_policy("field"), replace(TINY, rounds=2, grow_rounds=2))[0]
    assert not np.array_equal(regrown.antecedents, grown.antecedents)
    with pytest.raises(ValueError, match="grow_rounds"):
        DistillSettings(grow_rounds=-1)


def test_the_layered_share_sets_which_runs_have_the_layers(tmp_path, capsys):
    """--layered: the share of each round's runs made with the six layers; the rules learn from those runs'
    states, so the share changes the rules, and the file's notes record it."""
    argv = ["rules", "distill", "field", "--rounds", "1", "--scenarios", "40", "--labelled", "20", "--max-rules", "24"]
    for share in ("0", "1"):
        assert main([*argv, "--layered", share, "--out", str(tmp_path / f"{share}.fll"), "--quiet"]) == 0
    texts = [(tmp_path / f"{share}.fll").read_text() for share in ("0", "1")]
    assert texts[0] != texts[1] and "layered=0.0," in texts[0] and "layered=1.0," in texts[1]
    for bad in ("1.5", "-0.1", "nan"):
        with pytest.raises(SystemExit) as usage:
            main([*argv, "--layered", bad, "--out", str(tmp_path / "bad.fll")])
        assert usage.value.code == 2 and "share in [0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "bad.fll").exists()


def test_any_policy_runs_with_exactly_the_named_heuristics(linear):
    scenarios = sample_scenarios(30, rng=np.random.default_rng(2))
    assert with_heuristics(linear, ()) is linear
    guarded = with_heuristics(linear, HEURISTICS)
    assert isinstance(guarded, Guarded) and guarded.heuristics == HEURISTICS
    assert with_heuristics(guarded, ()) is linear
    bare, safe = rollout(linear, scenarios), rollout(guarded, scenarios)
    assert safe.counts()["collision"] == 0 and safe.counts()["joint_limit"] == 0
    assert safe.counts()["success"] >= bare.counts()["success"]
    model = load_policy("field")
    assert with_heuristics(model, ("limits",)).act(np.zeros((1, 7)) + 0.1).shape == (1, 3)


@pytest.mark.parametrize("beside_first", [False, True])
def test_a_stalled_rule_base_hands_over_to_its_rules_aiming_beside_the_goal(linear, obs, beside_first):
    """escape's drivers for a rule base: the rules, the reactive step, then the same rules shown the
    goal's offset turned by +a, then -a degrees for each angle of BESIDE_GOAL (the layers seeing the
    real goal); with the header note BESIDE_FIRST the turned rules before the reactive step. A
    baseline has itself and the reactive step."""
    rules = replace(linear, notes=(BESIDE_FIRST,) if beside_first else ())
    assert rules.escape_views_first == beside_first
    guarded = with_heuristics(rules, HEURISTICS)
    turns = [sign * degrees for degrees in BESIDE_GOAL for sign in (1, -1)]
    assert len(turns) == 4 and len(guarded.drivers) == 2 + len(turns)
    assert len(with_heuristics(load_policy("greedy"), HEURISTICS).drivers) == 2
    reactive = len(turns) + 1 if beside_first else 1
    turned = [k for k in range(1, len(turns) + 2) if k != reactive]

    def aimed(o, degrees):
        goal = (o[:, 5] + 1j * o[:, 6]) * np.exp(1j * np.radians(degrees))
        return linear.act(np.column_stack([o[:, :5], goal.real, goal.imag]))

    def on(driver):
        memory = np.column_stack([np.full(len(obs), 10.0), np.zeros(len(obs)), np.full(len(obs), driver)])
        return guarded.act_with_memory(obs, memory)

    np.testing.assert_array_equal(on(reactive)[0], guarded.reactive_act(obs))
    for driver, degrees in zip(turned, turns, strict=True):
        step, after = on(driver)
        expected = guard(lambda o, d=degrees: aimed(o, d), obs, guarded.layers, KELLY1996, guarded.margin)
        np.testing.assert_allclose(step, expected, atol=1e-12)
        assert not np.allclose(step, guarded.act(obs), atol=1e-3)  # another command than the rules' own
        np.testing.assert_array_equal(after[:, 2], driver)


def test_any_policy_that_declares_escape_views_gets_them_as_drivers(obs):
    """``Guarded`` asks the policy, not its type: a policy with ``escape_views`` drives with them after
    the reactive step, or before it where its ``escape_views_first`` says so."""

    class Viewed:
        name, escape_views_first = "viewed", False

        def act(self, o):
            return np.full((len(o), 3), 0.01)

        @property
        def escape_views(self):
            return (lambda o: np.full((len(o), 3), -0.01),)

    for first in (False, True):
        policy = Viewed()
        policy.escape_views_first = first
        guarded = with_heuristics(policy, HEURISTICS)
        assert len(guarded.drivers) == 3
        view = guarded.drivers[1 if first else 2](obs)
        expected = guard(policy.escape_views[0], obs, guarded.layers, KELLY1996, guarded.margin)
        np.testing.assert_array_equal(view, expected)
        np.testing.assert_array_equal(guarded.drivers[2 if first else 1](obs), guarded.reactive_act(obs))


def test_distillation_keeps_the_escape_order_that_succeeds_more_often(linear, tmp_path):
    """The last header note is the check of escape's order on fresh scenarios: the order kept is the
    one whose runs with the six layers succeed more often (the reactive step first on a tie), the
    rates those of the runs, and a saved file keeps the order."""
    scenarios = sample_scenarios(40, rng=np.random.default_rng(8))
    found = escape_order(linear, scenarios)
    for order, first in (("reactive step first", False), ("beside the goal first", True)):
        runs = rollout(with_heuristics(replace(linear, notes=(BESIDE_FIRST,) if first else ()), HEURISTICS), scenarios)
        assert found["success"][order] == np.mean(runs.outcome == 0)
    beside = found["success"]["beside the goal first"] > found["success"]["reactive step first"]
    assert found["chosen"] == ("beside the goal first" if beside else "reactive step first")
    assert found["note"].startswith(f"escape: {found['chosen']} (success with the six layers on 40 fresh scenarios")
    assert linear.notes[-1].startswith("escape: ")  # distil's own check, on scenarios of its seed
    for note in (BESIDE_FIRST + " (measured)", "escape: reactive step first (measured)"):
        saved = load_fll(save_fll(tmp_path / "e.fll", replace(linear, notes=(*linear.notes[:-1], note))))
        assert saved.escape_views_first == note.startswith(BESIDE_FIRST) and saved.notes[-1] == note


def test_parse_heuristics():
    assert parse_heuristics("all") == HEURISTICS and parse_heuristics("none") == ()
    assert parse_heuristics("slide, limits") == ("limits", "slide")
    with pytest.raises(ValueError, match="unknown heuristic"):
        parse_heuristics("limits,teleport")


def test_a_rule_base_is_a_policy(linear, tmp_path):
    path = save_fll(tmp_path / "p.fll", linear)
    policy = load_policy(str(path))
    assert isinstance(policy, RuleBase) and policy.name == linear.name


def test_rule_base_needs_the_tasks_variables(linear):
    with pytest.raises(InputError, match="inputs"):
        RuleBase("x", linear.inputs[::-1], linear.outputs, linear.antecedents, linear.consequents)
    with pytest.raises(InputError, match="at least one rule"):
        RuleBase("x", linear.inputs, linear.outputs, np.zeros((0, 7)), np.zeros((0, 3)))
    assert tuple(v.name for v in linear.inputs) == INPUTS


def test_cli_distills_evaluates_and_rolls_out_under_heuristics(tmp_path, capsys):
    argv = ["rules", "distill", "field", "--out", tmp_path / "a.fll", "--rounds", "1", "--scenarios", "40"]
    argv += ["--max-rules", "24", "--seed", "5", "--quiet"]
    assert main([str(a) for a in argv]) == 0
    assert main([str(a) for a in argv[:4]] + [str(tmp_path / "b.fll")] + [str(a) for a in argv[5:]]) == 0
    assert (tmp_path / "a.fll").read_bytes() == (tmp_path / "b.fll").read_bytes()
    assert main(["scenarios", "--n", "6", "--seed", "1", "--out", str(tmp_path / "s.json")]) == 0
    for heuristics in ("none", "all", "limits,collisions"):
        out = tmp_path / f"r-{heuristics}.json"
        argv = ["rollout", "--policy", tmp_path / "a.fll", "--scenarios", tmp_path / "s.json", "--out", out]
        assert main([str(a) for a in [*argv, "--heuristics", heuristics, "--quiet"]]) == 0
        judge_file(json.loads((tmp_path / "s.json").read_text()), json.loads(out.read_text()))
    capsys.readouterr()
    argv = ["evaluate", "--policy", tmp_path / "a.fll", "--n", "5", "--heuristics", "all", "--quiet"]
    assert main([str(a) for a in argv]) == 0
    assert "success" in capsys.readouterr().out
    with pytest.raises(SystemExit) as usage:
        main(["evaluate", "--policy", "greedy", "--n", "3", "--heuristics", "warp"])
    assert usage.value.code == 2 and "unknown heuristic" in capsys.readouterr().err
    argv = ["rules", "distill", "field", "--out", str(tmp_path / "c.fll"), "--max-antecedents", "9"]
    assert main(argv) == 2 and not (tmp_path / "c.fll").exists()


def test_reproduce_reports_the_distilled_rule_bases(tmp_path, monkeypatch):
    from nfarm.experiments.reproduce import ReproduceSettings, reproduce
    from nfarm.rules import study

    real = study.rules_study
    tiny = replace(TINY, scenarios=20, labelled=10)
    monkeypatch.setattr(study, "rules_study", lambda *a, **k: real(*a, **{**k, "budgets": (32,), "settings": tiny}))
    settings = ReproduceSettings(seeds=(0,), n_scenarios=4, samples=30, epochs=5, presets=("fnn7",), workers=1)
    summary = reproduce(tmp_path, replace(settings, rules=True), progress=False)
    row = summary["rules"]["teachers"]["fnn7"]["rows"][0]
    assert row["rules"] <= 32 and set(row["conditions"]) == {"none", "all"}
    assert sum(r["rate"] for r in row["conditions"]["all"]["rates"].values()) == pytest.approx(1.0)
    report = (tmp_path / "REPORT.md").read_text()
    assert "Distilled from fnn7" in report and (tmp_path / "figures" / "rules_success.png").exists()
    kept = load_fll(tmp_path / "rules" / "fnn7_32.fll")  # the study's rule base, as it was measured
    assert len(kept) == row["rules"] and kept.notes[-1].startswith("escape: " + row["escape"]["chosen"])
    assert json.loads((tmp_path / "summary.json").read_text())["rules"]["budgets"] == [32]
