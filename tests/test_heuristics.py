import numpy as np
import pytest
from contract import judge_file

from nfarm.controllers import Greedy
from nfarm.heuristics import HEURISTICS, check_heuristics, guard
from nfarm.rollout import rollout
from nfarm.scenarios import Scenarios, sample_scenarios
from nfarm.task import COLLISION, JOINT_LIMIT, SUCCESS, TIMEOUT
from nfarm.task import KELLY1996 as T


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


def test_the_layers_let_the_expert_through_its_narrowest_passages():
    """Seed-99 scenarios whose expert path passes 0.002-0.009 m from the obstacle: the five
    layers must not block the expert there (a 1 cm margin made all three time out)."""
    from nfarm.planner import Expert

    scenarios = sample_scenarios(300, rng=np.random.default_rng(99))[[133, 149, 203]]
    expert = Expert(T)
    plain = rollout(expert, scenarios)
    paths = zip(plain.thetas, scenarios.obstacle, strict=True)
    closest = [np.min(T.clearance(t, o)) for t, o in paths]
    assert np.all(np.array(closest) - T.obstacle_radius < 0.01)
    guarded = rollout(Guarded(expert.act, HEURISTICS), scenarios)
    assert np.all(plain.outcome == SUCCESS) and np.all(guarded.outcome == SUCCESS)
