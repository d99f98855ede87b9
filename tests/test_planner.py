import numpy as np
import pytest
from contract import judge_file
from reference_planner import reference_moves, whole_field

from nfarm.expert import astar
from nfarm.expert.planner import Expert, Grid, _geometry
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import KELLY1996 as T
from nfarm.world.task import SUCCESS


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


def test_the_search_answers_like_a_dijkstra_over_the_whole_grid(rng):
    """Same moves and costs, bit for bit, however the questions come: the start of a fresh
    world, many worlds in one batch (with a cache of one field, each world planned in the last
    one's arrays), one state at a time in reverse order (the search resumes)."""
    sc = sample_scenarios(16, rng=np.random.default_rng(12))
    # the README's scenario 527, where the earlier bucket (Dial) search left nodes unexpanded
    extra = sample_scenarios(528, rng=np.random.default_rng(2026))[527]
    sc = Scenarios(
        *(np.concatenate([getattr(sc, f), getattr(extra, f)]) for f in ("ids", "theta0", "obstacle", "goal"))
    )
    runs = rollout(Expert(), sc)
    obs, want = [], []
    for k in range(len(sc)):
        obstacle, goal = sc.obstacle[k], sc.goal[k]
        anywhere = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], size=(12, 3))
        along = np.concatenate([runs.thetas[k][1:3], runs.thetas[k][:: max(1, len(runs.thetas[k]) // 4)]])
        theta = np.concatenate([sc.theta0[k : k + 1], anywhere[~T.touches(anywhere, obstacle)], along])
        obs.append(T.observe(theta, obstacle, goal))
        want.append(reference_moves(Expert(), theta, obstacle, goal))
        fresh = Expert().best_moves(obs[-1][:1])
        np.testing.assert_array_equal(fresh[0], want[-1][0][:1])
        np.testing.assert_array_equal(fresh[1], want[-1][1][:1])
    batched = Expert().best_moves(np.concatenate(obs))
    recycled = Expert(cache_size=1).best_moves(np.concatenate(obs))  # each world takes the last one's arrays
    one_expert = Expert()
    one_by_one = [one_expert.best_moves(o[None]) for o in np.concatenate(obs)[::-1]][::-1]
    for got in (batched, recycled, tuple(np.concatenate(a) for a in zip(*one_by_one, strict=True))):
        np.testing.assert_array_equal(got[0], np.concatenate([w[0] for w in want]))
        np.testing.assert_array_equal(got[1], np.concatenate([w[1] for w in want]))


def test_goal_nodes_are_every_node_one_step_from_the_goal():
    """The squares ``goal_nodes`` looks in hold every node a brute-force scan finds, each once (as an
    index into the grid padded with its border)."""
    grid = Expert().grid
    g = _geometry(T, grid)
    for goal in ([0.5, 0.5], [2.38, 0.1], [-0.3, 2.35], [0.0, 0.05], [-2.3, -0.6]):
        nodes = astar.goal_nodes(g.cells, T.goal_tolerance, *goal)
        d = g.end_effector - goal
        d = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        want = np.flatnonzero(d <= g.reach + T.goal_tolerance)
        padded = np.ravel_multi_index(tuple(np.add(np.unravel_index(want, grid.shape), 1)), np.add(grid.shape, 2))
        np.testing.assert_array_equal(np.sort(nodes), padded)
        assert len(nodes) > 0


def test_the_final_step_onto_the_goal_is_the_tasks_own_checks_row_by_row(rng):
    """``Expert._finish`` (the search's own final step, row by row) gives, bit for bit, the task's array functions' verdict on
    the damped-least-squares step: reaching the goal, clear of the obstacles, inside limits and bound."""
    from nfarm.expert.astar import FINISH_ITERATIONS, _dls_step
    from nfarm.expert.planner import EDGE_MARGIN, GOAL_SLACK

    expert = Expert()
    goal, obstacles = np.array([1.2, 0.9]), np.array([[1.2, 0.48], [0.2, 1.0]])  # the first 0.22 m from the goal
    theta = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], (40000, 3))
    near = np.linalg.norm(T.fkine(theta) - goal, axis=-1) < 0.15  # some reach it, some do not
    theta = np.ascontiguousarray(theta[near])
    step, cost = expert._finish(theta, obstacles, goal)

    low, high = T.qlim[:, 0] + EDGE_MARGIN, T.qlim[:, 1] - EDGE_MARGIN
    lengths, bound = np.asarray(T.link_lengths), T.max_step * (1 - 1e-9)
    want = np.array([_dls_step(*row, *goal, lengths, bound, low, high, FINISH_ITERATIONS) for row in theta])
    q = theta + want
    surface = T.clearance_among(q, obstacles) - T.obstacle_radius
    ok = (np.linalg.norm(T.fkine(q) - goal, axis=-1) <= GOAL_SLACK * T.goal_tolerance) & (
        surface >= astar.CLEARANCE_SLACK
    )
    ok &= np.all(np.abs(want) <= T.max_step, axis=-1) & T.within_limits(q)
    factor = np.where(surface < expert.margin, 1.0 + astar.MARGIN_WEIGHT, 1.0)
    np.testing.assert_array_equal(step, want)
    np.testing.assert_array_equal(cost, np.where(ok, np.linalg.norm(want, axis=-1) * factor, np.inf))
    assert 0 < ok.sum() < len(ok) and np.any(ok & (factor > 1))


def test_a_field_pushed_out_of_the_cache_gives_its_arrays_away():
    sc = sample_scenarios(2, rng=np.random.default_rng(13))
    expert = Expert(cache_size=1)
    first = expert.field(sc.obstacle[0], sc.goal[0])
    dist = first.dist
    second = expert.field(sc.obstacle[1], sc.goal[1])
    assert second.dist is dist and first.dist is None and first.status is None


def test_a_question_searches_a_small_part_of_the_grid():
    sc = sample_scenarios(4, rng=np.random.default_rng(11))
    expert = Expert()
    for k in range(len(sc)):
        cost = expert.best_moves(T.observe(sc.theta0[k : k + 1], sc.obstacle[k], sc.goal[k]))[1][0]
        field = expert.field(sc.obstacle[k], sc.goal[k])
        closed = np.sum((field.status & astar.STATE) == astar.CLOSED)
        dijkstra = np.sum(whole_field(expert, np.round(sc.obstacle[k], 6), np.round(sc.goal[k], 6))[0] < cost)
        assert 0 < closed < dijkstra / 2  # A* closes 3 to 600 times fewer nodes here
