import numpy as np
import pytest
from contract import judge_file

from nfarm.planner import Expert, Grid
from nfarm.rollout import rollout
from nfarm.scenarios import Scenarios, sample_scenarios
from nfarm.task import KELLY1996 as T
from nfarm.task import SUCCESS


@pytest.fixture(scope="module")
def expert():
    return Expert()


def test_grid_is_no_coarser_than_the_step_bound_and_inside_the_limits():
    grid = Grid.for_task(T)
    assert np.all(grid.step <= T.max_step)
    assert grid.shape == (64, 106, 106)
    nodes = grid.nodes.reshape(-1, 3)
    assert np.all(T.within_limits(nodes))


def test_expert_runs_are_legal_and_reach_the_goal(expert):
    sc = sample_scenarios(12, rng=np.random.default_rng(7))
    runs = rollout(expert, sc)
    judge_file(sc.to_json(), runs.to_json())  # the independent reading of TASK.md agrees
    assert np.all(runs.outcome == SUCCESS)


def test_expert_is_deterministic(expert):
    sc = sample_scenarios(3, rng=np.random.default_rng(8))
    a = rollout(expert, sc)
    b = rollout(Expert(), sc)
    for x, y in zip(a.thetas, b.thetas, strict=True):
        np.testing.assert_array_equal(x, y)


def test_expert_tells_the_best_move_from_any_state(expert, rng):
    sc = sample_scenarios(1, rng=np.random.default_rng(9))
    theta = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], size=(40, 3))
    theta = theta[~T.touches(theta, sc.obstacle[0])]
    obs = T.observe(theta, sc.obstacle[0], sc.goal[0])
    moves, cost = expert.best_moves(obs)
    assert np.all(np.abs(moves) <= T.max_step)
    finite = np.isfinite(cost)
    assert finite.mean() > 0.9
    # following the expert from a random state reaches the goal
    start = Scenarios(np.arange(3), theta[finite][:3], np.repeat(sc.obstacle, 3, 0), np.repeat(sc.goal, 3, 0))
    assert np.all(rollout(expert, start).outcome == SUCCESS)
    # and the cost-to-go falls along the way
    runs = rollout(expert, start[:1])
    costs = expert.best_moves(T.observe(runs.thetas[0][:-1], sc.obstacle[0], sc.goal[0]))[1]
    assert np.all(np.diff(costs) < 0)


def test_expert_says_when_the_goal_cannot_be_reached(expert):
    theta0 = np.array([[np.pi / 2, 0.0, 0.0]])
    beyond = Scenarios(np.arange(1), theta0, np.array([[-2.0, 0.5]]), np.array([[2.45, 0.0]]))  # out of reach
    obs = T.observe(beyond.theta0, beyond.obstacle, beyond.goal)
    assert not expert.solvable(obs)[0]
    np.testing.assert_array_equal(expert.act(obs), np.zeros((1, 3)))


def test_a_search_stopped_early_answers_like_the_whole_grid(rng):
    sc = sample_scenarios(4, rng=np.random.default_rng(11))
    early, whole = Expert(), Expert()
    for k in range(len(sc)):
        obstacle, goal = sc.obstacle[k], sc.goal[k]
        start = T.observe(sc.theta0[k : k + 1], obstacle, goal)
        first = early.best_moves(start)
        assert early.field(obstacle, goal, sc.theta0[k : k + 1]).limit < np.inf  # it did stop early
        anywhere = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], size=(30, 3))
        anywhere = T.observe(anywhere[~T.touches(anywhere, obstacle)], obstacle, goal)
        later = early.best_moves(anywhere)  # states beyond the planned part make it plan the whole grid
        whole.field(np.round(obstacle, 6), np.round(goal, 6))
        for got, obs in ((first, start), (later, anywhere)):
            want = whole.best_moves(obs)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
