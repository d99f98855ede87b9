import dataclasses

import numpy as np
import pytest
from contract import judge_file

from nfarm.control.controllers import Greedy
from nfarm.control.heuristics import (
    HEURISTICS,
    LAYERS,
    check_heuristics,
    drive,
    guard,
    start_runs,
)
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import COLLISION, JOINT_LIMIT, SUCCESS, TIMEOUT
from nfarm.world.task import KELLY1996 as T


class Guarded:
    def __init__(self, act, names):
        self.name, self._act, self.names = "guarded", act, names

    def act(self, obs):
        return guard(self._act, obs, self.names)


def sweep(obs):
    """Joint 1 at full speed, counter-clockwise: runs into the limit or the obstacle."""
    return np.tile([0.05, 0.0, 0.0], (len(obs), 1))


def one(theta0, obstacle, goal):
    return Scenarios(np.arange(1), np.array([theta0]), np.array([obstacle]), np.array([goal]))


def sc_obs(sc):
    return T.observe(sc.theta0, sc.obstacle, sc.goal)


def test_limits_keep_runs_inside_the_joint_limits():
    sc = one([3.0, 0.0, 0.0], [0.0, -2.2], [0.0, -1.0])
    assert rollout(Guarded(sweep, ()), sc).outcome[0] == JOINT_LIMIT
    runs = rollout(Guarded(sweep, ("limits",)), sc)
    assert runs.outcome[0] != JOINT_LIMIT
    assert np.all(T.within_limits(runs.thetas[0]))


def test_collisions_stop_short_of_the_obstacle():
    sc = one([0.0, 0.0, 0.0], [1.8 * np.cos(0.5), 1.8 * np.sin(0.5)], [-2.0, 0.5])
    assert rollout(Guarded(sweep, ()), sc).outcome[0] == COLLISION
    runs = rollout(Guarded(sweep, ("collisions",)), sc)
    assert runs.outcome[0] != COLLISION
    assert np.all(T.clearance(runs.thetas[0], sc.obstacle[0]) >= T.obstacle_radius)


def test_oscillation_is_left_by_a_reactive_step():
    def bouncing(obs):  # joint 1 flips around theta1 = 1 and nothing else moves: a two-point cycle
        return np.stack([np.where(obs[:, 0] < 1.0, 0.05, -0.05), np.zeros(len(obs)), np.zeros(len(obs))], axis=1)

    goal = T.fkine(np.array([1.0, 0.6, 0.4]))  # reached by moving joints 2 and 3
    sc = one([0.98, 0.0, 0.0], [-2.0, 0.5], goal)
    plain = rollout(Guarded(bouncing, ()), sc)
    steps = np.diff(plain.thetas[0], axis=0)[:, 0]
    assert plain.outcome[0] == TIMEOUT and np.mean(steps[1:] * steps[:-1] < 0) > 0.9
    assert rollout(Guarded(bouncing, ("oscillation",)), sc).outcome[0] == SUCCESS


def test_guarded_runs_obey_the_rules(rng):
    sc = sample_scenarios(40, rng=rng)
    runs = rollout(Guarded(sweep, HEURISTICS), sc)
    judge_file(sc.to_json(), runs.to_json())
    assert runs.counts()["collision"] == 0 and runs.counts()["joint_limit"] == 0


def test_unknown_heuristic():
    with pytest.raises(ValueError, match="unknown heuristic"):
        check_heuristics(("limits", "magic"))


def test_approach_steps_onto_a_near_goal_past_a_held_joint():
    theta0 = np.array([np.pi - 0.02, 0.5, 0.3])
    goal = T.fkine(np.array([np.pi - 0.02, 0.6, 0.4]))  # 0.2 m away, reached by joints 2 and 3
    sc = one(theta0, [2.0, 0.3], goal)
    assert rollout(Guarded(sweep, ("limits",)), sc).outcome[0] == TIMEOUT  # joint 1 pressed on its limit
    runs = rollout(Guarded(sweep, ("limits", "approach")), sc)
    assert runs.outcome[0] == SUCCESS and len(runs.thetas[0]) < 10


def test_slide_takes_a_blocked_arm_around_the_obstacle():
    greedy = Greedy()  # straight for the goal, blind to the obstacle
    theta0 = [0.3251105395937401, 0.07221810821606445, -2.200175333681557]
    sc = one(theta0, [0.15144334901211104, 1.2898945528804873], [0.06458246192681893, 1.8743642091838095])
    assert rollout(Guarded(greedy.act, ("limits", "collisions")), sc).outcome[0] == TIMEOUT
    runs = rollout(Guarded(greedy.act, ("limits", "collisions", "slide")), sc)
    assert runs.outcome[0] == SUCCESS
    assert np.all(T.clearance(runs.thetas[0], sc.obstacle[0]) >= T.obstacle_radius)


def test_the_layers_let_the_expert_through_where_it_keeps_the_margin_and_hold_it_where_it_cannot():
    """Seed-99 scenarios whose expert path passed 0.002-0.009 m from the obstacle before the planner
    kept the margin: now it keeps it in two (the layers let it through) and passes 0.002 m away in
    the third, its only way, where the layers hold the margin and the run times out."""
    from nfarm.expert.planner import Expert

    scenarios = sample_scenarios(300, rng=np.random.default_rng(99))[[133, 203, 149]]
    expert = Expert(T)
    plain = rollout(expert, scenarios)
    paths = zip(plain.thetas, scenarios.obstacle, strict=True)
    closest = np.array([np.min(T.clearance(t, o)) for t, o in paths]) - T.obstacle_radius
    assert np.all(closest[:2] >= LAYER_SETTINGS.margin) and closest[2] < 0.005
    guarded = rollout(Guarded(expert.act, HEURISTICS), scenarios)
    assert np.all(plain.outcome == SUCCESS)
    np.testing.assert_array_equal(guarded.outcome, [SUCCESS, SUCCESS, TIMEOUT])
    held = [np.min(T.clearance(t, o)) for t, o in zip(guarded.thetas, scenarios.obstacle, strict=True)]
    assert np.min(held) - T.obstacle_radius >= LAYER_SETTINGS.margin


def test_from_inside_the_margin_a_command_may_only_move_away():
    """A start 5 mm from the obstacle: the layers let no command come closer, and lead the arm out."""
    greedy = Greedy()
    theta0 = np.array([[1.2, 0.7, -0.5]])
    obstacle = T.fkine_all(theta0)[0, 2] + np.array([0.0, T.obstacle_radius + 0.005])
    obs = T.observe(theta0, obstacle[None], np.array([[1.6, 0.2]]))
    before = T.clearance(theta0, obstacle[None])
    step = guard(greedy.act, obs, ("limits", "collisions"))
    assert T.clearance(theta0 + step, obstacle[None]) >= before
    assert np.any(step != 0)


def test_escape_hands_a_run_that_stops_getting_closer_to_the_next_driver_in_turn():
    drivers = [lambda obs, k=k: np.full((len(obs), 3), float(k)) for k in range(3)]
    obs = np.zeros((2, 7))
    obs[:, 5] = 3.0  # both 3 m from the goal
    memory = start_runs(2)
    acted = []
    for t in range(3 * LAYER_SETTINGS.stuck_steps + 1):
        obs[1, 5] = 3.0 - LAYER_SETTINGS.progress * 1.01 * t  # run 1 comes closer at every decision
        step, memory = drive(drivers, obs, memory)
        acted.append(step[:, 0].copy())
    acted = np.array(acted)
    # run 0 never gets closer after its first decision: each LAYER_SETTINGS.stuck_steps decisions the next driver takes over
    expected = (
        [0] * LAYER_SETTINGS.stuck_steps + [1] * LAYER_SETTINGS.stuck_steps + [2] * LAYER_SETTINGS.stuck_steps + [0]
    )
    np.testing.assert_array_equal(acted[:, 0], expected)
    np.testing.assert_array_equal(acted[:, 1], 0)  # run 1 keeps the first driver
    assert memory[0, 0] == 3.0 and memory[1, 0] == pytest.approx(
        3.0 - LAYER_SETTINGS.progress * 1.01 * 3 * LAYER_SETTINGS.stuck_steps
    )
    with pytest.raises(ValueError, match="memory must be"):
        drive(drivers, obs, start_runs(3))
    with pytest.raises(ValueError, match="driver numbers 0..2"):
        drive(drivers, obs, np.array([[1.0, 0.0, 3.0], [1.0, 0.0, 0.5]]))


def test_escape_frees_a_controller_that_stands_still(tiny_model):
    network = tiny_model.network
    flat = {"w2": np.zeros_like(network.w2), "b2": np.zeros_like(network.b2)}  # every output set at 0.5
    centroid = dataclasses.replace(network.spec, defuzzifier="centroid")
    still = tiny_model.with_(network=dataclasses.replace(network, spec=centroid, **flat))
    sc = one([1.0, 0.5, 0.5], [-2.0, 0.5], [0.5, 1.2])  # free space, the goal 0.9 m away
    assert np.all(still.with_(heuristics=LAYERS).act(sc_obs(sc)) == 0)
    stuck = rollout(still.with_(heuristics=LAYERS), sc)
    assert stuck.outcome[0] == TIMEOUT and np.all(stuck.thetas[0] == sc.theta0[0])
    freed = rollout(still, sc)  # the reactive step takes over after LAYER_SETTINGS.stuck_steps decisions standing still
    assert freed.outcome[0] == SUCCESS
    assert np.all(freed.thetas[0][: LAYER_SETTINGS.stuck_steps + 1] == sc.theta0[0]) and np.any(
        freed.thetas[0][LAYER_SETTINGS.stuck_steps + 1] != sc.theta0[0]
    )


def test_a_batch_of_runs_with_escape_is_each_run_alone(tiny_model):
    sc = sample_scenarios(12, rng=np.random.default_rng(8))
    together = rollout(tiny_model, sc)
    assert len(set(map(len, together.thetas))) > 1  # runs end at different steps and leave the batch
    for k in range(len(sc)):
        alone = rollout(tiny_model, sc[k])
        assert alone.outcome[0] == together.outcome[k]
        np.testing.assert_allclose(alone.thetas[0], together.thetas[k], rtol=0, atol=1e-9)
