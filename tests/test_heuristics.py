import numpy as np
import pytest
from contract import judge_file

from nfarm.heuristics import check_heuristics, guard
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
    runs = rollout(Guarded(sweep, ("limits", "collisions", "oscillation")), sc)
    judge_file(sc.to_json(), runs.to_json())
    assert runs.counts()["collision"] == 0 and runs.counts()["joint_limit"] == 0


def test_unknown_heuristic():
    with pytest.raises(ValueError, match="unknown heuristic"):
        check_heuristics(("limits", "magic"))
