import dataclasses

import numpy as np
import pytest
from contract import judge_file

from nfarm.control.fuzzy import FuzzySpec
from nfarm.control.heuristics import HEURISTICS
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.expert.planner import Expert
from nfarm.learning.dagger import DaggerSettings, label_visited, train_flagship
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996 as T

TINY = FuzzySpec("tiny", 5, 20, concentrated=True, defuzzifier="local")


def test_labels_are_the_experts_moves_at_visited_states(rng):
    sc = sample_scenarios(2, rng=rng)
    runs = rollout(Expert(), sc)
    obs, moves = label_visited(runs, sc)
    assert len(obs) == sum(len(t) - 1 for t in runs.thetas)
    assert np.all(np.abs(moves) <= T.max_step)
    np.testing.assert_allclose(obs[0, :3], sc.theta0[0])


def test_rounds_can_label_every_other_visited_state(rng):
    from nfarm.learning.dagger import STATES_PER_RUN, visited_states

    sc = sample_scenarios(2, rng=rng)
    thetas = [rng.uniform(-1, 1, (n, 3)) for n in (7, STATES_PER_RUN + 20)]
    every, other = (np.concatenate(visited_states(thetas, sc, every=k)) for k in (1, 2))
    assert DaggerSettings().label_every == 1 and len(every) == 6 + STATES_PER_RUN
    np.testing.assert_array_equal(other, np.concatenate([every[:6:2], every[6::2]]))
    with pytest.raises(ValueError, match="label_every"):
        DaggerSettings(label_every=0)


def test_labels_read_off_the_experts_path_equal_its_smoothed_moves(rng):
    from nfarm.learning.dagger import LABEL_HORIZON
    from nfarm.learning.demos import samples_from_runs

    sc = sample_scenarios(2, rng=rng)
    runs = rollout(Expert(), sc)
    read = samples_from_runs(runs, sc, horizon=LABEL_HORIZON)
    planned, _ = Expert().smoothed_moves(read.obs, LABEL_HORIZON)
    np.testing.assert_allclose(read.actions, planned, atol=1e-12)
    single = samples_from_runs(runs, sc)
    np.testing.assert_array_equal(single.actions, np.concatenate([np.diff(t, axis=0) for t in runs.thetas]))


def tiny_dagger(**changes):
    """DAgger on a budget of seconds: two rounds of a few runs."""
    settings = dict(
        spec=TINY,
        initial_samples=80,
        expert_scenarios=2,
        iterations=2,
        scenarios_per_iteration=3,
        candidates_per_iteration=6,
        first_epochs=3,
        epochs=2,
        workers=1,
    )
    return DaggerSettings(**{**settings, **changes})


def test_dagger_rounds_add_expert_labels_and_the_model_keeps_its_recipe(tmp_path):
    settings = tiny_dagger(spec=dataclasses.replace(TINY, members=2), member_epochs=4, label_every=2)
    model, report = train_flagship(settings)
    assert len(report.rounds) == 2 and report.expert_labels > 0
    assert report.rounds[1]["samples"] > report.rounds[0]["samples"] > 80
    assert model.heuristics == HEURISTICS and model.spec.members == 2
    first, second = model.network.member(0), model.network.member(1)  # the DAgger rule base and a fresh one
    assert not np.array_equal(first.w1, second.w1)
    model.save(tmp_path / "f.npz")
    back = NeuroFuzzyController.load(tmp_path / "f.npz")
    assert back.heuristics == model.heuristics and back.card["expert_labels"] == report.expert_labels
    from nfarm.learning.card import card_text

    assert f"{report.expert_labels} expert labels (one visited state in 2)" in card_text(back)
    sc = sample_scenarios(10, rng=np.random.default_rng(4))
    runs = rollout(back, sc)
    judge_file(sc.to_json(), runs.to_json())
    assert runs.counts()["collision"] == 0 and runs.counts()["joint_limit"] == 0


def test_learned_centres_lower_the_error_and_survive_saving(tmp_path):
    from nfarm.control.fuzzy import preset
    from nfarm.learning.demos import Demonstrations
    from nfarm.learning.train import TrainSettings, train_preset

    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.uniform([0, -2, -2], [3, 2, 2], (300, 3)), rng.uniform(-1, 1, (300, 4))], axis=1)
    actions = 0.05 * np.tanh(8 * obs[:, 5:8].clip(-1, 1))[:, [0, 1, 0]]  # sharp near zero distance
    demos = Demonstrations(obs, actions, np.zeros(300, np.int64))
    fixed, a = train_preset(preset("fnn2"), demos, TrainSettings(epochs=200))
    learned, b = train_preset(preset("fnn2"), demos, TrainSettings(epochs=200, learn_centres=True))
    assert b.final_rms < a.final_rms
    assert not np.allclose(learned.input_centres, preset("fnn2").input_centres())
    learned.save(tmp_path / "m.npz")
    back = NeuroFuzzyController.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.input_centres, learned.input_centres)
    np.testing.assert_array_equal(back.act(obs), learned.act(obs))


def test_a_rounds_draw_keeps_every_new_label_and_caps_the_rest():
    from nfarm.learning.dagger import _draw
    from nfarm.learning.demos import Demonstrations

    n = 50
    obs = np.zeros((n, 7))
    obs[:, 0] = np.arange(n)
    data = Demonstrations(obs, np.zeros((n, 3)), np.zeros(n, np.int64))
    drawn = _draw(data, 10, 25, np.random.default_rng(0))
    index = drawn.obs[:, 0].astype(int)
    assert len(drawn) == 25 and len(set(index)) == 25
    assert set(range(40, 50)) <= set(index)  # the newest labels are all in
    assert _draw(data, 10, 0, np.random.default_rng(0)) is data  # 0: everything
    assert _draw(data, 10, 60, np.random.default_rng(0)) is data


def test_background_pool_works_while_the_caller_goes_on():
    from nfarm.running.parallel import background_pool, submit

    with background_pool(2) as pool:
        pending = submit(pool, pow, [2, 3, 4], [2, 2, 2])
        here = sum(range(10))  # the caller's own work meanwhile
        assert pending.get() == [4, 9, 16] and here == 45


def test_a_one_worker_pool_takes_job_after_job():
    """Each job's worker exits after it (maxtasksperchild=1): a job submitted just then still runs."""
    from nfarm.running.parallel import background_pool, submit

    with background_pool(1) as pool:
        answers = [submit(pool, pow, [k, k], [2, 3]).get() for k in range(100)]
    assert answers == [[k**2, k**3] for k in range(100)]


def test_dagger_gives_the_same_model_whatever_the_worker_count():
    """Labels, and a committee's further member, are made in forked workers when there are two."""
    spec = dataclasses.replace(TINY, members=2, layers=2)
    one, _ = train_flagship(tiny_dagger(spec=spec, round_samples=100, member_epochs=4, workers=1))
    two, _ = train_flagship(tiny_dagger(spec=spec, round_samples=100, member_epochs=4, workers=2))
    assert one.spec.members == 2 and one.network.wh.shape == (1, 40, 40)
    for name in ("w1", "b1", "wh", "bh", "w2", "b2"):
        np.testing.assert_array_equal(getattr(one.network, name), getattr(two.network, name))


def test_learned_centres_need_a_single_rule_base():
    with pytest.raises(ValueError, match="single rule base"):
        train_flagship(tiny_dagger(spec=dataclasses.replace(TINY, members=2), learn_centres=True))


def test_keeping_the_data_leaves_the_model_as_it_is_and_gives_the_samples_trained_on(tmp_path):
    from nfarm.learning.dagger import STATES_PER_RUN
    from nfarm.learning.demos import Demonstrations
    from nfarm.learning.train import demos_digest

    settings = tiny_dagger(label_every=2)
    plain, plain_report = train_flagship(settings)
    kept, report = train_flagship(settings, keep_data=True)
    assert plain_report.data is None
    assert plain.save(tmp_path / "a.npz").read_bytes() == kept.save(tmp_path / "b.npz").read_bytes()
    samples, runs = report.data.samples, report.data.runs
    zeros = np.zeros(len(samples), np.int64)  # DAgger's own copy numbers no runs
    assert demos_digest(Demonstrations(samples.obs, samples.actions, zeros)) == kept.card["data_sha256"]  # polished on
    assert [r.source for r in runs] == sorted(
        (r.source for r in runs), key=("demonstration", "expert", "learner").index
    )
    assert [r.round for r in runs if r.source == "learner"] == [1] * 3 + [2] * 3
    np.testing.assert_array_equal(samples.episode, np.repeat(np.arange(len(runs)), [len(r.steps) for r in runs]))
    for i, run in enumerate(runs):
        rows = samples.episode == i
        seen = run.scenario.observe(T, run.thetas[run.steps], run.steps, np.zeros(len(run.steps), np.int64))
        np.testing.assert_array_equal(samples.obs[rows], seen)  # the states the run visited at those steps
        np.testing.assert_array_equal(samples.actions[rows], run.labels)
        if run.source == "learner":  # one state in two of its first STATES_PER_RUN, the reachable ones
            assert set(run.steps) <= set(range(0, min(STATES_PER_RUN, len(run.thetas) - 1), 2))
        else:
            np.testing.assert_array_equal(run.steps, np.arange(len(run.steps)))
    assert samples.settings["runs"] == len(runs) and samples.settings["sources"]["learner"] == 6
    assert samples.settings["protocol"] == "dagger" and samples.settings["dagger"]["label_every"] == 2


def test_a_rounds_kept_runs_leave_out_the_unreachable_states_as_training_does(rng):
    from nfarm.learning.dagger import _learner_runs, _reachable
    from nfarm.running.rollout import Trajectories

    sc = sample_scenarios(3, rng=rng)
    tried = Trajectories("learner", sc.ids, np.array([3, 0, 1], np.int8), (np.zeros((5, 3)),) * 3)
    cost = np.array([1, np.inf, 2, 3, np.inf, np.inf, 1.0, 2])  # runs 0 and 2, four states each
    moves, obs = np.arange(24.0).reshape(8, 3), np.zeros((8, 7))
    answers = [(obs[:5], moves[:5], cost[:5]), (obs[5:], moves[5:], cost[5:])]  # chunks cut across runs
    runs = _learner_runs(1, answers, tried, np.array([0, 2]), sc, every=1)
    assert [list(r.steps) for r in runs] == [[0, 2, 3], [2, 3]] and [r.outcome for r in runs] == [3, 1]
    np.testing.assert_array_equal(np.concatenate([r.labels for r in runs]), _reachable(answers)[1])
    np.testing.assert_array_equal(runs[1].scenario.goal, sc[2].goal)


def test_joined_runs_are_the_committee_of_each_runs_rule_bases(tmp_path):
    from nfarm.control.network import committee

    settings = tiny_dagger(spec=dataclasses.replace(TINY, members=2), member_epochs=4, label_every=2)
    joined, report = train_flagship(settings, runs=2, keep_data=True)
    alone = [train_flagship(dataclasses.replace(settings, seed=seed))[0] for seed in (0, 1)]
    expected = committee([model.network.member(i) for model in alone for i in range(2)])
    assert joined.spec.members == 4 and joined.heuristics == alone[0].heuristics
    for name in ("w1", "b1", "wh", "bh", "w2", "b2"):
        np.testing.assert_array_equal(getattr(joined.network, name), getattr(expected, name))
    card = joined.card
    assert card["dagger"]["runs"] == 2 and card["dagger"]["seed"] == 0
    assert [(r["run"], r["round"]) for r in card["rounds"]] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert card["expert_labels"] == report.expert_labels == sum(m.card["expert_labels"] for m in alone)
    again = NeuroFuzzyController.load(joined.save(tmp_path / "joined.npz"))
    np.testing.assert_array_equal(again.act(np.zeros((2, 7)) + 0.5), joined.act(np.zeros((2, 7)) + 0.5))
    data = report.data
    assert data.samples.settings["dagger_runs"] == [0, 1] and data.samples.settings["runs"] == len(data.runs)
    np.testing.assert_array_equal(
        data.samples.episode, np.repeat(np.arange(len(data.runs)), [len(r.steps) for r in data.runs])
    )
    with pytest.raises(ValueError, match="runs must be at least 1"):
        train_flagship(settings, runs=0)
