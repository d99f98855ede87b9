"""The expert in every world (issue 21): several obstacles, a moving world, and the planner's verdicts."""

import json

import numpy as np
import pytest
from contract import judge_file
from reference_planner import reference_moves

from nfarm.apps.cli import main
from nfarm.expert import astar
from nfarm.expert.planner import Expert, _geometry
from nfarm.running.evaluate import _digest, expert_verdicts, path_lengths, planner_verdicts
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import CLUTTER, KELLY1996, MOVING, SUCCESS


class Spy(Expert):
    """The expert, recording the worlds the rollout gives it."""

    def __init__(self, task):
        super().__init__(task)
        self.worlds = []

    def act_in_world(self, obs, world, t):
        self.worlds.append(world(t + 1))
        return super().act_in_world(obs, world, t)


def test_a_node_among_obstacles_costs_what_the_nearest_alone_makes_it_cost(rng):
    """Free where every obstacle alone leaves it free; the factor is the largest of the single-obstacle
    factors (the nearest obstacle's: the factor falls with the distance)."""
    expert = Expert(CLUTTER)
    g = _geometry(CLUTTER, expert.grid)
    obstacles = np.array([[1.2, 0.9], [-0.8, 1.3], [0.1, 1.9]])
    for n in rng.integers(0, len(g.nodes), 3000):
        args = (CLUTTER.obstacle_radius, expert.margin, g.limit_term)
        alone = [astar.factor_at(g.points, n, o[None], *args) for o in obstacles]
        assert astar.factor_at(g.points, n, obstacles, *args) == max(alone)


def test_the_search_among_obstacles_answers_like_a_dijkstra_over_the_whole_grid(rng):
    sc = sample_scenarios(3, rng=np.random.default_rng(5), task=CLUTTER)
    runs = rollout(Expert(CLUTTER), sc, task=CLUTTER)
    expert = Expert(CLUTTER)
    for k in range(len(sc)):
        obstacles, goal = sc.obstacles[k], sc.goal[k]
        anywhere = rng.uniform(CLUTTER.qlim[:, 0], CLUTTER.qlim[:, 1], size=(12, 3))
        anywhere = anywhere[CLUTTER.clearance_among(anywhere, obstacles) >= CLUTTER.obstacle_radius]
        theta = np.concatenate([anywhere, runs.thetas[k][:: max(1, len(runs.thetas[k]) // 4)]])
        want = reference_moves(expert, theta, obstacles, goal)
        got = expert.best_moves_in(
            theta, np.repeat(obstacles[None], len(theta), 0), np.repeat(goal[None], len(theta), 0)
        )
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_the_expert_passes_every_obstacle_in_clutter():
    sc = sample_scenarios(10, rng=np.random.default_rng(6), task=CLUTTER)
    spy = Spy(CLUTTER)
    runs = rollout(spy, sc, task=CLUTTER)
    judge_file(sc.to_json(CLUTTER), runs.to_json(CLUTTER), CLUTTER.name)
    assert np.all(runs.outcome == SUCCESS)
    assert spy.worlds[0][0].shape == (10, 3, 2)  # every obstacle, not the nearest alone


def test_in_a_moving_world_the_rollout_shows_the_expert_the_world_at_any_step():
    sc = sample_scenarios(6, rng=np.random.default_rng(7), task=MOVING)
    spy = Spy(MOVING)
    runs = rollout(spy, sc, task=MOVING)
    judge_file(sc.to_json(MOVING), runs.to_json(MOVING), MOVING.name)
    assert np.all(runs.outcome == SUCCESS)
    obstacles, goal = spy.worlds[5]  # the world judging the decision at step 5, of the runs going then
    going = np.flatnonzero([len(t) > 6 for t in runs.thetas])
    want = sc.world(6, going)
    np.testing.assert_array_equal(obstacles, want[0])
    np.testing.assert_array_equal(goal, want[1])


def test_a_held_plan_is_made_again_where_the_world_moved_onto_its_move():
    expert = Expert(MOVING, replan_every=10)
    theta = np.array([[1.2, 0.4, 0.3]])
    goal = np.array([[-1.2, 1.0]])
    far = np.array([[[2.0, -1.5]]])  # the obstacle where the plan of step 1 saw it
    held = expert.best_moves_in(theta, far, goal)[0]
    e0, e1 = MOVING.fkine(theta[0]), MOVING.fkine(theta[0] + held[0])
    onto = e1 + 0.199 * (e1 - e0) / np.linalg.norm(e1 - e0)  # where it stands at step 4: the held move touches it
    assert MOVING.touches(theta[0] + held[0], onto) and not MOVING.touches(theta[0], onto)

    def world(step):
        return (far if step == 1 else onto[None, None]), goal

    obs = MOVING.observe(theta, far[:, 0], goal)
    np.testing.assert_array_equal(expert.act_in_world(obs, world, 0), held)  # planned at step 0, for step 1
    moves = expert.act_in_world(obs, world, 3)  # held from step 0, but judged in world(4)
    np.testing.assert_array_equal(moves, expert.best_moves_in(theta, onto[None, None], goal)[0])
    assert not MOVING.touches(theta[0] + moves[0], onto)
    with pytest.raises(ValueError, match="replan_every"):
        Expert(MOVING, replan_every=0)


def test_the_default_task_keeps_the_observation_path():
    sc = sample_scenarios(2, rng=np.random.default_rng(8))
    spy = Spy(KELLY1996)
    runs = rollout(spy, sc)
    assert spy.worlds == [] and np.all(runs.outcome == SUCCESS)


def test_verdicts_say_solvable_cost_and_the_expert_path_lengths():
    sc = sample_scenarios(3, rng=np.random.default_rng(9), task=CLUTTER)
    beyond = Scenarios(  # the goal out of reach
        np.array([99]), np.array([[np.pi / 2, 0.0, 0.0]]), sc.obstacle[:1], np.array([[2.45, 0.0]]), sc.obstacles[:1]
    )
    sc = Scenarios.concatenate([sc, beyond])
    data = planner_verdicts(sc, task=CLUTTER, workers=1)
    assert data["task"] == CLUTTER.name and [v["id"] for v in data["verdicts"]] == sc.ids.tolist()
    solvable, runs = expert_verdicts(sc, task=CLUTTER, workers=1)
    joint, end_effector = path_lengths(runs, CLUTTER)
    for k, v in enumerate(data["verdicts"]):
        assert v["solvable"] == bool(solvable[k]) == (v["cost"] is not None)
        if v["solvable"]:
            assert v["steps"] == len(runs.thetas[k]) - 1 and v["cost"] >= v["joint_length"] == joint[k] > 0
            assert v["end_effector_length"] == end_effector[k]
    assert data["verdicts"][-1] == {
        "id": 99,
        "solvable": False,
        "cost": None,
        "steps": None,
        "joint_length": None,
        "end_effector_length": None,
    }


def test_variant_verdicts_are_cached_by_every_obstacle_and_velocity():
    sc = sample_scenarios(2, rng=np.random.default_rng(10), task=CLUTTER)
    moved = sc.obstacles.copy()
    moved[:, 1] += 0.01
    other = Scenarios(sc.ids, sc.theta0, sc.obstacle, sc.goal, moved, sc.obstacle_count)
    assert _digest(sc, CLUTTER) != _digest(other, CLUTTER)
    sc = sample_scenarios(2, rng=np.random.default_rng(10), task=MOVING)
    other = Scenarios(sc.ids, sc.theta0, sc.obstacle, sc.goal, None, None, -sc.obstacle_velocity, sc.goal_velocity)
    assert _digest(sc, MOVING) != _digest(other, MOVING)


@pytest.mark.parametrize("task", (CLUTTER, MOVING), ids=lambda t: t.name)
def test_cli_ships_verdicts_and_evaluates_against_the_planner(task, tmp_path, capsys):
    s, v, e = (tmp_path / f"{x}.json" for x in "sve")
    argv = ["--n", "3", "--seed", "4", "--task", task.name, "--quiet", "--workers", "1"]
    assert main(["scenarios", *argv, "--out", str(s), "--verdicts", str(v)]) == 0
    verdicts = json.loads(v.read_text())
    assert verdicts["task"] == task.name and len(verdicts["verdicts"]) == 3
    assert verdicts.get("replan_every") == (10 if task.moving else None)
    assert main(["evaluate", "--policy", "expert", "--scenarios", str(s), *argv[4:], "--json", str(e)]) == 0
    result = json.loads(e.read_text())
    assert result["n_solvable"] == sum(x["solvable"] for x in verdicts["verdicts"])
    assert result["solvable_counts"]["success"] == result["n_solvable"]
    assert result["path_length_ratio"]["joint"]["median"] == 1.0
    assert f"{result['n_solvable']} solvable by the expert" in capsys.readouterr().out
    # the shipped verdicts stand in for planning, and give the same evaluation
    shipped = tmp_path / "shipped.json"
    assert main(["evaluate", "--policy", "greedy", "--scenarios", str(s), *argv[4:], "--json", str(e)]) == 0
    argv_shipped = ["--verdicts", str(v), "--json", str(shipped)]
    assert main(["evaluate", "--policy", "greedy", "--scenarios", str(s), *argv[4:], *argv_shipped]) == 0
    assert json.loads(shipped.read_text()) == json.loads(e.read_text())


def test_a_verdict_file_of_other_scenarios_or_malformed_is_refused_in_one_line(tmp_path, capsys):
    s, other, v = (tmp_path / f"{x}.json" for x in ("s", "other", "v"))
    argv = ["--n", "2", "--task", CLUTTER.name, "--quiet", "--workers", "1"]
    assert main(["scenarios", *argv, "--seed", "4", "--out", str(s), "--verdicts", str(v)]) == 0
    assert main(["scenarios", *argv, "--seed", "5", "--out", str(other)]) == 0
    good = json.loads(v.read_text())
    bad = json.loads(v.read_text())
    bad["verdicts"][1]["solvable"] = "yes"
    capsys.readouterr()
    for scenarios, data, message in (
        (other, good, "verdicts on other scenarios"),
        (s, bad, "verdict 1: 'solvable' must be true or false"),
        (s, {**good, "verdicts": good["verdicts"][:1]}, "one verdict per scenario (2)"),
    ):
        v.write_text(json.dumps(data))
        out = tmp_path / "e.json"
        evaluate = ["evaluate", "--policy", "greedy", "--scenarios", str(scenarios), "--verdicts", str(v)]
        assert main([*evaluate, "--task", CLUTTER.name, "--quiet", "--json", str(out)]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1 and not out.exists()


@pytest.mark.parametrize("task", (CLUTTER, MOVING), ids=lambda t: t.name)
def test_demos_in_a_variant_are_the_experts_runs_in_that_world(task, tmp_path):
    from nfarm.learning.demos import Demonstrations

    out = tmp_path / "demos.npz"
    assert main(["demos", "--task", task.name, "--samples", "5", "--workers", "1", "--quiet", "--out", str(out)]) == 0
    demos = Demonstrations.load(out)
    assert demos.settings["task"] == task.name and demos.settings["expert"] == "expert" and len(demos) >= 5
