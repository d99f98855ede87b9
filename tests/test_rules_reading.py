"""Reading the rules: rule usage over seeded runs, one decision explained, control surfaces; their commands."""

import json

import numpy as np
import pytest

from nfarm.apps.cli import main
from nfarm.control.controllers import PotentialField, load_policy
from nfarm.rules import reading
from nfarm.rules.base import INPUTS
from nfarm.rules.distill import DistillSettings, distill
from nfarm.rules.fll import save_fll
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import CLUTTER, KELLY1996, MOVING


@pytest.fixture(scope="module")
def fll(tmp_path_factory):
    """A real rule base: the potential field distilled (one round, small), as an FLL file."""
    rules, _ = distill(PotentialField(), DistillSettings(rounds=1, scenarios=40, max_rules=32))
    path = tmp_path_factory.mktemp("rules") / "field.fll"
    save_fll(path, rules)
    return path


@pytest.fixture(scope="module")
def rules(fll):
    return load_policy(str(fll))


def run(*argv):
    """The command's exit status, a usage error's (argparse exits) included."""
    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:
        return exc.code


def seeded_decisions(policy, seed, n):
    scenarios = sample_scenarios(n, rng=np.random.default_rng(seed))
    runs = rollout(policy, scenarios)
    return scenarios, runs, reading.decisions(runs, scenarios)


def test_decisions_are_the_states_each_run_acted_from(rules):
    scenarios, runs, obs = seeded_decisions(rules, 4, 5)
    assert len(obs) == sum(len(t) - 1 for t in runs.thetas)
    first = runs.thetas[0]
    assert obs[0] == pytest.approx(KELLY1996.observe(first[0], scenarios.obstacle[0], scenarios.goal[0]))
    k = len(first) - 1  # the second run's first decision follows the first run's last
    assert obs[k] == pytest.approx(KELLY1996.observe(runs.thetas[1][0], scenarios.obstacle[1], scenarios.goal[1]))
    # the rule base replays its own run from these states
    assert rules.act(obs[: len(first) - 1]) == pytest.approx(np.diff(first, axis=0), abs=1e-12)


def test_usage_shares_sum_to_one_and_the_top_rule_is_the_hand_summed_firing(rules):
    scenarios = sample_scenarios(30, rng=np.random.default_rng(2))
    usage = reading.rule_usage(rules, scenarios)
    assert usage.share.sum() == pytest.approx(1.0)
    _, runs, obs = seeded_decisions(rules, 2, 30)
    assert usage.decisions == len(obs) and usage.runs == 30
    by_hand = rules.firing(obs).sum(axis=0)
    top = usage.order()[0]
    assert usage.firing[top] == pytest.approx(by_hand[top]) and by_hand[top] == pytest.approx(by_hand.max())
    assert usage.firing == pytest.approx(by_hand)
    assert np.all(np.diff(usage.firing[usage.order()]) <= 0)
    assert usage.outcomes == runs.counts()
    # another policy's runs: the firing is the rule base's over the states that policy visited
    other = reading.rule_usage(rules, scenarios, PotentialField())
    _, _, field_obs = seeded_decisions(PotentialField(), 2, 30)
    assert other.policy == "field" and other.firing == pytest.approx(rules.firing(field_obs).sum(axis=0))


def test_rules_show_prints_sentences_by_share_with_a_header(fll, rules, tmp_path, capsys):
    assert run("rules", "show", fll, "--top", 5, "--n", 20, "--seed", 3, "--json", tmp_path / "u.json") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{rules.name}: {len(rules)} rules, {rules.mean_antecedents():.2f} antecedents")
    assert "goal_dx 7" in lines[0] and f"dtheta1 {len(rules.outputs[0].terms)}" in lines[0]
    assert "decisions of 20 runs" in lines[1]
    rows = lines[3:]
    assert len(rows) == 5
    usage = reading.rule_usage(rules, sample_scenarios(20, rng=np.random.default_rng(3)))
    for row, r in zip(rows, usage.order()[:5], strict=True):
        rank, index, share, sentence = row.split(maxsplit=3)
        assert int(index) == r and sentence == rules.rule_text(r) and sentence.startswith("IF ")
        assert float(share.rstrip("%")) == pytest.approx(100 * usage.share[r], abs=0.006)
    saved = json.loads((tmp_path / "u.json").read_text())
    assert saved["rules"] == len(rules) and len(saved["usage"]) == len(rules) and saved["seed"] == 3
    assert sum(u["share"] for u in saved["usage"]) == pytest.approx(1.0)
    assert saved["usage"][0]["rule"] == int(usage.order()[0])


def test_explain_prints_the_strengths_that_firing_computes(fll, rules, tmp_path, capsys):
    seed, step = 3, 2
    assert run("explain", "--policy", fll, "--seed", seed, "--step", step, "--json", tmp_path / "e.json") == 0
    text = capsys.readouterr().out
    scenario = sample_scenarios(1, rng=np.random.default_rng(seed))  # nfarm animate --seed's scenario
    thetas = rollout(rules, scenario).thetas[0]
    obs = KELLY1996.observe(thetas[step], scenario.obstacle[0], scenario.goal[0])
    strength = rules.firing(obs[None])[0]
    fired = np.flatnonzero(strength > 0)
    report = json.loads((tmp_path / "e.json").read_text())
    assert report["fired"] == len(fired) > 0
    assert [x["rule"] for x in report["rules"]] == sorted(fired, key=lambda r: -strength[r])[:10]
    for x in report["rules"]:
        assert x["strength"] == pytest.approx(strength[x["rule"]], rel=1e-12)
        assert f"{x['strength']:.4f}" in text and f": {rules.rule_text(x['rule'])}" in text
        says = rules.consequent_values(obs[None])[0, x["rule"]]
        assert x["says"] == pytest.approx(says.tolist()) and f"rule {x['rule']} [dtheta1 {says[0]:+.5f}" in text
    assert report["output"] == pytest.approx(rules.act(obs[None])[0])
    assert report["applied"] == pytest.approx(thetas[step + 1] - thetas[step])
    for i, v in enumerate(report["inputs"]):
        assert v["value"] == pytest.approx(obs[i])
        mu = rules.inputs[i].memberships(obs[i : i + 1])[0]
        assert {t["term"]: t["membership"] for t in v["terms"]} == pytest.approx(
            {rules.inputs[i].terms[k]: mu[k] for k in np.flatnonzero(mu > 0)}
        )
    assert f"{INPUTS[5]:<12} {obs[5]:>+9.4f} m" in text


def test_explain_a_neural_controller_names_the_papers_sets(tiny_model, tmp_path, capsys):
    path = tmp_path / "tiny.npz"
    tiny_model.save(path)
    assert run("explain", "--policy", path, "--seed", 1, "--step", 0, "--top", 3, "--json", tmp_path / "e.json") == 0
    text = capsys.readouterr().out
    report = json.loads((tmp_path / "e.json").read_text())
    assert report["kind"] == "neural rule base"
    scenario = sample_scenarios(1, rng=np.random.default_rng(1))
    obs = KELLY1996.observe(scenario.theta0[0], scenario.obstacle[0], scenario.goal[0])
    from nfarm.control.network import encode_inputs

    mu = encode_inputs(tiny_model.spec, obs[None], KELLY1996, tiny_model.input_centres).reshape(7, -1)
    names = reading.network_labels(5)
    assert names == ("NL", "NS", "ZE", "PS", "PL")
    for i, v in enumerate(report["inputs"]):
        assert sum(t["membership"] for t in v["terms"]) == pytest.approx(1.0)  # a Ruspini partition
        assert {t["term"]: t["membership"] for t in v["terms"]} == pytest.approx(
            {names[k]: mu[i, k] for k in np.flatnonzero(mu[i] > 0)}
        )
    out = tiny_model.network.memberships(obs[None], KELLY1996).reshape(3, -1)
    for j, joint in enumerate(report["output_memberships"]):
        assert len(joint["terms"]) == 3
        assert sorted(t["membership"] for t in joint["terms"]) == pytest.approx(sorted(out[j])[-3:])
    assert report["output"] == pytest.approx(tiny_model.act(obs[None])[0])
    assert "output memberships" in text and "heuristics: limits" in text
    assert reading.network_labels(3) == ("NEG", "ZERO", "POS") and len(reading.network_labels(15)) == 15


def test_surface_values_are_act_at_the_grid_states(rules):
    scenario = sample_scenarios(1, rng=np.random.default_rng(5))
    state = KELLY1996.observe(scenario.theta0[0], scenario.obstacle[0], scenario.goal[0])
    s = reading.control_surface(rules, "goal_dx", "obstacle_dy", "dtheta2", state, (-2, 2), (-1, 1.5), points=7)
    assert s.values.shape == (7, 7)
    for k, col in ((0, 0), (3, 5), (6, 2)):
        at = state.copy()
        at[INPUTS.index("goal_dx")], at[INPUTS.index("obstacle_dy")] = s.xs[col], s.ys[k]
        assert s.values[k, col] == pytest.approx(rules.act(at[None])[0, 1], abs=1e-15)
    assert s.xs[0] == -2 and s.ys[-1] == 1.5
    seeded = reading.seeded_surface(rules, "goal_dx", "goal_dy", "dtheta1", 5, 0, n=10, points=5)
    assert seeded.state == pytest.approx(state)
    seen = reading.observed_ranges(rules, sample_scenarios(10, rng=np.random.default_rng(5)))
    assert seeded.xs[0] == pytest.approx(min(seen[5, 0], state[5])) and seeded.xs[-1] == pytest.approx(seen[5, 1])
    full = reading.seeded_surface(rules, "theta1", "goal_dy", "dtheta1", 5, observed=False, points=5)
    assert (full.xs[0], full.xs[-1]) == (rules.inputs[0].low, rules.inputs[0].high)


def test_plot_surface_writes_a_png(fll, tmp_path):
    for style in ("heatmap", "3d"):
        out = tmp_path / f"{style}.png"
        argv = ["plot-surface", "--policy", fll, "--out", out, "--n", 5, "--points", 9, "--style", style, "--quiet"]
        assert run(*argv) == 0
        assert out.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "argv",
    [
        ["plot-surface", "--policy", "FLL", "--x", "goal_x", "--out", "OUT"],
        ["plot-surface", "--policy", "FLL", "--y", "goal_dx", "--out", "OUT"],  # x and y the same input
        ["plot-surface", "--policy", "FLL", "--output", "dtheta4", "--out", "OUT"],
        ["plot-surface", "--policy", "FLL", "--step", "100000", "--out", "OUT"],
        ["plot-surface", "--policy", "expert", "--out", "OUT"],
        ["explain", "--policy", "FLL", "--seed", "3", "--step", "100000"],
        ["explain", "--policy", "missing.fll"],
        ["rules", "show", "missing.fll"],
        ["rules", "show", "FLL", "--top", "0"],
        ["rules"],
        ["explain", "--policy", "FLL", "--task", "kelly1997"],  # an unknown world
        ["plot-surface", "--policy", "FLL", "--out", "OUT", "--task", "clutter"],
        ["rules", "show", "FLL", "--task", "kelly1996-crowd"],
        ["rules", "distill", "greedy", "--out", "OUT", "--task", "moving"],
    ],
)
def test_bad_input_exits_2_with_one_line(fll, tmp_path, capsys, argv):
    out = tmp_path / "x.png"
    argv = [str(fll) if a == "FLL" else str(out) if a == "OUT" else a for a in argv]
    assert run(*argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_a_step_past_the_end_of_the_run_says_when_it_ended(fll, rules, capsys):
    scenario = sample_scenarios(1, rng=np.random.default_rng(3))
    steps = len(rollout(rules, scenario).thetas[0]) - 1
    assert run("explain", "--policy", fll, "--seed", 3, "--step", steps - 1) == 0
    capsys.readouterr()
    assert run("explain", "--policy", fll, "--seed", 3, "--step", steps) == 2
    err = capsys.readouterr().err
    assert err.startswith("nfarm: error:") and f"after {steps} steps" in err and f"0 .. {steps - 1}" in err


# -- in the variants ----------------------------------------------------------------


class Shown:
    """The rule base, recording the observations (n, 7) it was shown at each step of a rollout."""

    def __init__(self, policy):
        self.policy, self.name, self.seen = policy, policy.name, []

    def act(self, obs):
        self.seen.append(np.array(obs))
        return self.policy.act(obs)


def shown_per_run(seen, runs):
    """The recorded observations regrouped run by run, in step order: (decisions, 7)."""
    steps = [len(t) - 1 for t in runs.thetas]
    rows = [[i for i, n in enumerate(steps) if n > t] for t in range(max(steps))]  # runs going at step t
    return np.concatenate([np.stack([seen[t][rows[t].index(i)] for t in range(n)]) for i, n in enumerate(steps)])


def a_step_the_old_formula_missed(rules, task):
    """(seed, step, what the policy was shown there) of the first seeded run where the shown observation
    is not the first obstacle and the goal of step 0 (what a still, one-obstacle reading would give)."""
    for seed in range(20):
        scenario, shown = reading.seeded_scenario(seed, task), Shown(rules)
        thetas = rollout(shown, scenario, task=task).thetas[0]
        for t in range(len(thetas) - 1):
            still = task.observe(thetas[t], scenario.obstacle[0], scenario.goal[0])
            if np.abs(still - shown.seen[t][0]).max() > 1e-3:
                return seed, t, shown.seen[t][0]
    raise AssertionError("no seeded run shows another obstacle or a moved world")


@pytest.mark.parametrize("task", [CLUTTER, MOVING], ids=lambda t: t.name)
def test_explain_in_a_variant_is_the_decision_the_run_took_there(fll, rules, tmp_path, capsys, task):
    seed, step, seen = a_step_the_old_formula_missed(rules, task)
    argv = ["explain", "--policy", fll, "--seed", seed, "--step", step, "--task", task.name]
    assert run(*argv, "--json", tmp_path / "e.json") == 0
    text = capsys.readouterr().out
    report = json.loads((tmp_path / "e.json").read_text())
    assert report["task"] == task.name and f"scenario of seed {seed} in {task.name}, decision" in text
    # the inputs are what the rollout showed the rule base at that step (in clutter the nearest
    # obstacle, in the moving world the obstacle and goal where they stand then), to the last bit
    np.testing.assert_array_equal([v["value"] for v in report["inputs"]], seen)
    assert report["output"] == pytest.approx(rules.act(seen[None])[0], abs=1e-15)
    assert report["applied"] == pytest.approx(report["output"], abs=1e-15)  # so the run applied its command
    assert report["fired"] == int(np.sum(rules.firing(seen[None])[0] > 0))
    default = tmp_path / "default.json"  # the default world's report names no task
    assert run("explain", "--policy", fll, "--seed", seed, "--json", default) == 0
    assert "task" not in json.loads(default.read_text()) and " in " not in capsys.readouterr().out.splitlines()[0]


@pytest.mark.parametrize("task", [CLUTTER, MOVING], ids=lambda t: t.name)
def test_decisions_and_rule_usage_in_a_variant_are_over_what_the_runs_were_shown(fll, rules, tmp_path, task):
    scenarios, shown = sample_scenarios(8, rng=np.random.default_rng(4), task=task), Shown(rules)
    runs = rollout(shown, scenarios, task=task)
    obs = reading.decisions(runs, scenarios, task)
    np.testing.assert_array_equal(obs, shown_per_run(shown.seen, runs))
    usage = reading.rule_usage(rules, scenarios, task=task)
    assert usage.task == task.name and usage.firing == pytest.approx(rules.firing(obs).sum(axis=0))
    out = tmp_path / "u.json"
    assert run("rules", "show", fll, "--n", 8, "--seed", 4, "--task", task.name, "--json", out, "--quiet") == 0
    saved = json.loads(out.read_text())
    assert saved["task"] == task.name and saved["decisions"] == len(obs)
    assert {u["rule"]: u["firing"] for u in saved["usage"]} == pytest.approx(dict(enumerate(usage.firing)))
    assert reading.usage_lines(rules, usage, 3)[1].startswith(f"firing over {len(obs)} decisions of 8 runs of ")
    assert f"runs of {rules.name} in {task.name} (" in reading.usage_lines(rules, usage, 3)[1]


@pytest.mark.parametrize("task", [CLUTTER, MOVING], ids=lambda t: t.name)
def test_a_surface_in_a_variant_holds_the_state_the_run_was_shown(fll, rules, tmp_path, task):
    seed, step, seen = a_step_the_old_formula_missed(rules, task)
    surface = reading.seeded_surface(rules, "goal_dx", "goal_dy", "dtheta1", seed, step, n=6, points=5, task=task)
    np.testing.assert_array_equal(surface.state, seen)
    scenarios = sample_scenarios(6, rng=np.random.default_rng(seed), task=task)
    seen_range = reading.observed_ranges(rules, scenarios, task)
    shown = Shown(rules)
    rollout(shown, scenarios, task=task)
    every = np.concatenate(shown.seen)
    np.testing.assert_array_equal(seen_range, np.stack([every.min(axis=0), every.max(axis=0)], axis=1))
    out = tmp_path / "s.png"
    argv = ["plot-surface", "--policy", fll, "--out", out, "--seed", seed, "--step", step, "--task", task.name]
    assert run(*argv, "--n", 6, "--points", 5, "--quiet") == 0 and out.read_bytes()[:4] == b"\x89PNG"
