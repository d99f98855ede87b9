"""DAgger in the variants (issue 21): labels planned in the true world of each visited state, the
observation what the controller sees there, and ``nfarm fit --task``."""

import json

import numpy as np
import pytest

from nfarm.apps.cli import main
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.errors import InputError
from nfarm.expert.planner import REPLAN_EVERY, Expert
from nfarm.learning.dagger import (
    LABEL_HORIZON,
    STATES_PER_RUN,
    _label_chunk,
    label_visited,
    states_to_label,
    visited_states,
)
from nfarm.learning.demos import samples_from_runs
from nfarm.running.rollout import Trajectories, rollout
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import CLUTTER, COLLISION, KELLY1996, MOVING, Task


def test_default_task_labels_are_the_one_obstacle_worlds_as_before(rng):
    """The default task labels as it did: the observation's own world (``Expert.smoothed_moves``)."""
    sc = sample_scenarios(3, rng=rng)
    runs = rollout(Expert(), sc)
    assert all(chunk.obstacles is None for chunk in states_to_label(runs.thetas, sc))
    obs, moves = label_visited(runs, sc)
    before = np.concatenate([KELLY1996.observe(t[:-1], sc.obstacle[k], sc.goal[k]) for k, t in enumerate(runs.thetas)])
    want, cost = Expert(cache_size=1).smoothed_moves(before, LABEL_HORIZON)
    np.testing.assert_array_equal(obs, before[np.isfinite(cost)])
    np.testing.assert_array_equal(moves, want[np.isfinite(cost)])
    # the world version, given the one obstacle, answers the same
    run = np.repeat(np.arange(3), [len(t) - 1 for t in runs.thetas])
    same, _ = Expert().smoothed_moves_in(before[:, :3], sc.obstacles[run], sc.goal[run], LABEL_HORIZON)
    np.testing.assert_allclose(same, want, atol=1e-12)


def test_smoothing_over_one_step_is_the_best_move_in_the_world(rng):
    sc = sample_scenarios(2, rng=rng, task=CLUTTER)
    theta = np.repeat(sc.theta0, 3, 0)
    obstacles, goal = np.repeat(sc.obstacles, 3, 0), np.repeat(sc.goal, 3, 0)
    moves, costs = Expert(CLUTTER).smoothed_moves_in(theta, obstacles, goal, 1)
    best = Expert(CLUTTER).best_moves_in(theta, obstacles, goal)
    np.testing.assert_array_equal(moves, best[0])
    np.testing.assert_array_equal(costs, best[1])


def test_a_clutter_label_steers_clear_of_an_obstacle_the_first_one_does_not_show():
    """A run that met the second obstacle (the one-obstacle expert's path, blind to it): at the state
    before it touched, the label is planned among all obstacles and keeps clear of every one, where
    planning with the first obstacle alone (what the default task's labelling would do) runs into it."""
    sc = sample_scenarios(14, rng=np.random.default_rng(7), task=CLUTTER)[13:]
    blind = rollout(Expert(), Scenarios(sc.ids, sc.theta0, sc.obstacle, sc.goal))
    path = blind.thetas[0]
    code = CLUTTER.judge_among(
        path[1:], np.repeat(sc.obstacles, len(path) - 1, 0), np.repeat(sc.goal, len(path) - 1, 0)
    )
    hit = int(np.flatnonzero(code == COLLISION)[0])  # path[hit + 1] touches an obstacle other than the first
    assert CLUTTER.clearance(path[hit + 1], sc.obstacle[0]) > CLUTTER.obstacle_radius
    run = Trajectories("learner", sc.ids, np.array([COLLISION], np.int8), (path[: hit + 2],))
    obs, moves = label_visited(run, sc, task=CLUTTER)
    assert len(obs) == hit + 1
    theta = obs[:, :3]
    np.testing.assert_array_equal(theta, path[: hit + 1])
    # the controller saw the nearest obstacle: at the last state, not the first
    seen = obs[-1, 3:5] + CLUTTER.fkine(theta[-1])
    np.testing.assert_allclose(seen, CLUTTER.nearest_obstacle(theta[-1], sc.obstacles[0]), atol=1e-12)
    assert not np.allclose(seen, sc.obstacle[0])
    world = np.repeat(sc.obstacles, hit + 1, 0), np.repeat(sc.goal, hit + 1, 0)
    want, _ = Expert(CLUTTER).smoothed_moves_in(theta, *world, LABEL_HORIZON)
    np.testing.assert_array_equal(moves, want)
    surface = CLUTTER.clearance_among(theta[-1] + moves[-1], sc.obstacles[0]) - CLUTTER.obstacle_radius
    old, _ = Expert().smoothed_moves(KELLY1996.observe(theta[-1:], sc.obstacle, sc.goal), LABEL_HORIZON)
    assert surface > 0.02 and CLUTTER.clearance_among(theta[-1] + old[0], sc.obstacles[0]) < CLUTTER.obstacle_radius


def fast_world():
    """A moving scenario whose obstacle and goal move at the top speed, so that worlds of different steps differ."""
    sc = sample_scenarios(1, rng=np.random.default_rng(3), task=MOVING)
    velocity = np.array([[MOVING.max_speed, 0.0]])
    return Scenarios(sc.ids, sc.theta0, sc.obstacle, sc.goal, None, None, velocity, -velocity)


@pytest.mark.parametrize("replan_every", (REPLAN_EVERY, 1))
def test_moving_labels_are_planned_in_the_world_the_expert_plans_the_step_on(replan_every):
    """The observation at step t shows the obstacle and the goal at t; its label is the expert's plan on
    the world it plans step t on (``act_in_world``: the world of step t0 + 1, t0 the last replan step;
    t + 1 with ``replan_every=1``), not on the world of step 0."""
    sc = fast_world()
    path = rollout(Expert(MOVING), sc, task=MOVING).thetas[0]
    (chunk,) = states_to_label([path], sc, task=MOVING, every=5, replan_every=replan_every)  # steps 0, 5, 10, ...
    t = np.arange(len(path) - 1)[::5]
    theta, e = path[t], MOVING.fkine(path[t])
    np.testing.assert_allclose(chunk.obs[:, 3:5] + e, sc.obstacle + t[:, None] * sc.obstacle_velocity, atol=1e-12)
    np.testing.assert_allclose(chunk.obs[:, 5:7] + e, sc.goal + t[:, None] * sc.goal_velocity, atol=1e-12)
    planned = t - t % replan_every + 1
    np.testing.assert_array_equal(chunk.obstacles[:, 0], sc.obstacle + planned[:, None] * sc.obstacle_velocity)
    np.testing.assert_array_equal(chunk.goal, sc.goal + planned[:, None] * sc.goal_velocity)
    _, moves, cost = _label_chunk(chunk, MOVING, 0.02)
    assert np.all(np.isfinite(cost))
    expert = Expert(MOVING)
    world = sc.world(planned, np.zeros(len(t), int))
    np.testing.assert_array_equal(moves, expert.smoothed_moves_in(theta, *world, LABEL_HORIZON)[0])
    if replan_every == REPLAN_EVERY:  # at each replan step the expert's own first move: it planned there too
        first = expert.smoothed_moves_in(theta, *world, 1)[0]
        replanned = t % REPLAN_EVERY == 0
        np.testing.assert_allclose(first[replanned], (path[t + 1] - path[t])[replanned], atol=1e-12)
    late = t >= 30  # the world has moved 0.06 m and more: another plan than on the world of step 0
    still = sc.world(np.zeros(late.sum()), np.zeros(late.sum(), int))
    assert not np.allclose(moves[late], expert.smoothed_moves_in(theta[late], *still, LABEL_HORIZON)[0])


@pytest.mark.parametrize("task", (CLUTTER, MOVING), ids=lambda t: t.name)
def test_visited_states_are_what_the_controller_saw(task, rng):
    sc = sample_scenarios(2, rng=rng, task=task)
    thetas = [rng.uniform(task.qlim[:, 0], task.qlim[:, 1], (n, 3)) for n in (7, STATES_PER_RUN + 20)]
    obs = np.concatenate(visited_states(thetas, sc, task=task, every=2))
    want = []
    for k, t in enumerate(thetas):
        steps = np.arange(len(t) - 1)[:STATES_PER_RUN:2]
        want.append(sc.observe(task, t[steps], steps, np.full(len(steps), k)))
    np.testing.assert_array_equal(obs, np.concatenate(want))


def test_the_experts_own_runs_in_clutter_are_labelled_among_every_obstacle(rng):
    """The first data set's expert runs (``samples_from_runs``): their moves are the expert's in the true
    world, read off its path, and their smoothed labels are its smoothed plan there."""
    sc = sample_scenarios(3, rng=rng, task=CLUTTER)
    runs = rollout(Expert(CLUTTER), sc, task=CLUTTER)
    read = samples_from_runs(runs, sc, CLUTTER, horizon=LABEL_HORIZON)
    world = sc.obstacles[read.episode], sc.goal[read.episode]
    planned, _ = Expert(CLUTTER).smoothed_moves_in(read.obs[:, :3], *world, LABEL_HORIZON)
    np.testing.assert_allclose(read.actions, planned, atol=1e-12)


def test_a_model_of_a_variant_runs_in_every_world_of_its_arm_and_keeps_its_task(tiny_model, tmp_path):
    path = tiny_model.with_(task=CLUTTER).save(tmp_path / "m.npz")
    for task in (KELLY1996, CLUTTER, MOVING):
        assert NeuroFuzzyController.load(path, task).task is CLUTTER
    with pytest.raises(InputError, match="model is for task 'kelly1996-clutter'"):
        NeuroFuzzyController.load(path, Task(name="longer", link_lengths=(1.0, 0.8, 0.7)))
    from nfarm.learning.card import card_text

    assert "task: kelly1996-clutter (trained there; runs in kelly1996, kelly1996-moving too)" in card_text(
        NeuroFuzzyController.load(path)
    )


@pytest.mark.parametrize(("task", "runs"), ((CLUTTER, 2), (MOVING, 1)), ids=lambda x: getattr(x, "name", x))
def test_fit_trains_for_a_variant_and_evaluate_reads_it(task, runs, tmp_path, capsys):
    out, rates = tmp_path / "m.npz", tmp_path / "e.json"
    budget = ["--iterations", "1", "--scenarios", str(runs), "--candidates", str(2 * runs), "--samples", "30"]
    shape = ["--expert-scenarios", "1", "--hidden", "12", "--layers", "1", "--members", "1", "--workers", "1"]
    assert main(["fit", "--task", task.name, *budget, *shape, "--out", str(out)]) == 0
    assert f"trained the flagship for {task.name}" in capsys.readouterr().out
    model = NeuroFuzzyController.load(out, task)
    assert model.task is task and not model.sensor_filter
    assert model.card["task"] == task.name and model.card["expert_labels"] > 0
    argv = ["evaluate", "--policy", str(out), "--n", "3", "--workers", "1", "--json", str(rates)]
    assert main([*argv, "--task", task.name, "--quiet"]) == 0
    assert json.loads(rates.read_text())["task"] == task.name
    assert main(argv) == 0  # in the default task too, with a note
    assert f"trained for {task.name}; it runs in kelly1996" in capsys.readouterr().out
    assert main(["info", str(out)]) == 0
    assert f"task: {task.name} (trained there" in capsys.readouterr().out


def test_fit_refuses_the_sensor_filter_in_a_variant(tmp_path, capsys):
    assert main(["fit", "--task", CLUTTER.name, "--filter", "--out", str(tmp_path / "m.npz")]) == 2
    assert "--filter" in capsys.readouterr().err and not list(tmp_path.iterdir())


def test_the_learner_filter_is_refused_in_a_variant_with_noise():
    from nfarm.learning.dagger import DaggerSettings, train_flagship

    with pytest.raises(ValueError, match="sensor_filter=False"):
        train_flagship(DaggerSettings(learner_noise=(0.01, 0.02)), task=MOVING)
