"""The variants of TASK.md ("Worlds beyond the paper"): sampling, files, rollouts, judging, clearance."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from contract import judge_file, world_at

from nfarm.apps.cli import main
from nfarm.control.controllers import Greedy, PotentialField, with_heuristics
from nfarm.errors import InputError
from nfarm.running.check import check_runs
from nfarm.running.evaluate import evaluate, run_clearances
from nfarm.running.rollout import load_trajectories, mind_every_obstacle, rollout, save_trajectories
from nfarm.world.scenarios import Scenarios, load_scenarios, parse_scenarios, sample_scenarios, save_scenarios
from nfarm.world.task import CLUTTER, COLLISION, KELLY1996, MOVING, SUCCESS, TASKS, TIMEOUT, task_named

VARIANTS = (CLUTTER, MOVING)


class Still:
    """Never moves; records what it saw."""

    name = "still"

    def __init__(self):
        self.seen = []

    def act(self, obs):
        self.seen.append(np.array(obs))
        return np.zeros((len(obs), 3))


def test_registry_names_every_task():
    assert list(TASKS) == ["kelly1996", "kelly1996-clutter", "kelly1996-moving"]
    assert task_named("kelly1996") is KELLY1996
    with pytest.raises(InputError, match="unknown task 'kelly1997'"):
        task_named("kelly1997")
    assert not KELLY1996.several and not KELLY1996.moving
    assert CLUTTER.several and not CLUTTER.moving and MOVING.moving and not MOVING.several


def test_clutter_sampler_obeys_task_md(rng):
    sc = sample_scenarios(300, rng=rng, task=CLUTTER)
    assert set(sc.obstacle_count.tolist()) == {2, 3}
    assert 0.4 < np.mean(sc.obstacle_count == 2) < 0.6
    for k in range(len(sc)):
        centres = sc.obstacles[k, : sc.obstacle_count[k]]
        assert np.all(sc.obstacles[k, sc.obstacle_count[k] :] == centres[-1])  # padding repeats the last
        rho = np.linalg.norm(centres, axis=-1)
        assert np.all((rho >= 1.25) & (rho <= 2.2) & (centres[:, 1] >= 0))
        gaps = [np.linalg.norm(a - b) for i, a in enumerate(centres) for b in centres[:i]]
        assert min(gaps) >= 0.5
        assert np.linalg.norm(sc.goal[k] - centres, axis=-1).min() >= 0.35
        assert not any(KELLY1996.touches(sc.theta0[k], o) for o in centres)
        assert np.linalg.norm(KELLY1996.fkine(sc.theta0[k]) - sc.goal[k]) >= 0.3
    np.testing.assert_array_equal(sc.obstacle, sc.obstacles[:, 0])


def test_moving_sampler_obeys_task_md(rng):
    sc = sample_scenarios(300, rng=rng, task=MOVING)
    for v in (sc.obstacle_velocity, sc.goal_velocity):
        speed = np.linalg.norm(v, axis=-1)
        assert speed.max() <= 0.002 and speed.max() > 0.0018 and speed.min() < 0.0002
    end = np.linalg.norm(sc.goal + 400 * sc.goal_velocity, axis=-1)
    assert np.all((end >= 0.4) & (end <= 2.3))
    assert sc.obstacles.shape == (300, 1, 2)


@pytest.mark.parametrize("task", VARIANTS, ids=lambda t: t.name)
def test_variant_files_round_trip_and_same_seed_same_scenarios(tmp_path, task):
    sc = sample_scenarios(20, rng=np.random.default_rng(4), task=task)
    save_scenarios(tmp_path / "s.json", sc, task)
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["task"] == task.name
    back = load_scenarios(tmp_path / "s.json", task)
    assert back.to_json(task) == data == sample_scenarios(20, rng=np.random.default_rng(4), task=task).to_json(task)
    for name in ("theta0", "obstacles", "goal", "obstacle_count"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sc, name))
    keys = {"kelly1996-clutter": "obstacles", "kelly1996-moving": "goal_velocity"}[task.name]
    assert keys in data["scenarios"][0]


def test_the_default_task_draws_as_before():
    """The default task's first scenario from seed 1, written down before the variants came: unchanged."""
    sc = sample_scenarios(2, rng=np.random.default_rng(1))
    assert sc.obstacle_velocity is None and sc.obstacles.shape == (2, 1, 2)
    assert sc.to_json()["scenarios"][0] == {
        "id": 0,
        "theta0": [0.9796473987943792, -0.401461774387331, 1.7158467688476997],
        "obstacle": [-1.7782460505522493, 0.2789916820452173],
        "goal": [-0.9361253857167346, 0.15234196883464385],
    }
    # the moving world draws o, g and theta(0) as the default task does, then the velocities
    moving = sample_scenarios(1, rng=np.random.default_rng(1), task=MOVING)
    for name in ("theta0", "obstacle", "goal"):
        np.testing.assert_array_equal(getattr(moving, name), getattr(sc, name)[:1])


def _file(task, **fields):
    entry = {"id": 0, "theta0": [1.0, 0.0, 0.0], "goal": [0.5, 1.0]}
    entry.update(fields)
    return {"task": task, "scenarios": [entry]}


CLUTTER_OK = [[1.5, 0.5], [-1.5, 0.5]]
MOVING_OK = {"obstacle": [1.5, 0.5], "obstacle_velocity": [0.001, 0.0], "goal_velocity": [0.0, -0.001]}
BAD_FILES = [
    (_file("kelly1996-clutter", obstacles=[[1.5, 0.5]]), "'obstacles' must be a list of 2 or 3"),
    (_file("kelly1996-clutter", obstacles=[[1.5, 0.5]] * 4), "'obstacles' must be a list of 2 or 3"),
    (_file("kelly1996-clutter", obstacles=[1.5, 0.5]), r"'obstacles'\[0\] must be a list of 2 numbers"),
    (_file("kelly1996-clutter", obstacles=[[1.5, 0.5, 0.0], [0, 2]]), r"'obstacles'\[0\] must be a list of 2"),
    (_file("kelly1996-clutter", obstacles=[[1.5, 0.5], [1.5, 0.8]]), r"\[0\] and \[1\] are 0.3 m apart, closer"),
    (_file("kelly1996-clutter", obstacles=[[1.5, 0.5], ["x", 2]]), "must hold numbers only"),
    (_file("kelly1996-clutter", obstacle=[1.5, 0.5]), "'obstacle' is a field of task 'kelly1996'"),
    (_file("kelly1996-clutter", obstacles=CLUTTER_OK, goal_velocity=[0, 0]), "field of task 'kelly1996-moving'"),
    (_file("kelly1996", obstacles=CLUTTER_OK), "'obstacles' is a field of task 'kelly1996-clutter'"),
    (_file("kelly1996", obstacle=[1.5, 0.5], obstacle_velocity=[0, 0]), "field of task 'kelly1996-moving'"),
    (_file("kelly1996-moving", **{**MOVING_OK, "goal_velocity": [0.001]}), "'goal_velocity' must be a list of 2"),
    (_file("kelly1996-moving", **{**MOVING_OK, "goal_velocity": [0.0, 1e999]}), "must be finite"),
    (_file("kelly1996-moving", **{**MOVING_OK, "obstacle_velocity": [True, 0]}), "must hold numbers only"),
    (_file("kelly1996-moving", **{**MOVING_OK, "obstacle_velocity": None}), "must be a list of 2 numbers"),
    (_file("kelly1996-moving", obstacle=[1.5, 0.5], goal_velocity=[0, 0]), r"missing key\(s\) \['obstacle_velocity'"),
    (_file("kelly1996-moving", obstacles=CLUTTER_OK, obstacle_velocity=[0, 0], goal_velocity=[0, 0]), "clutter"),
    ({"task": "kelly1996-windy", "scenarios": []}, "'task' must be"),
]


@pytest.mark.parametrize(("data", "message"), BAD_FILES)
def test_malformed_variant_files_name_the_problem(data, message):
    task = TASKS.get(data["task"], MOVING)
    with pytest.raises(InputError, match=message):
        parse_scenarios(data, "f.json", task)


def test_a_file_of_another_task_is_refused_naming_it():
    with pytest.raises(InputError, match="got 'kelly1996-clutter' .a kelly1996-clutter file"):
        parse_scenarios(_file("kelly1996-clutter", obstacles=CLUTTER_OK), "f.json", KELLY1996)


@pytest.mark.parametrize(("data", "message"), BAD_FILES[:16:3])
def test_cli_refuses_malformed_variant_files_in_one_line_writing_nothing(tmp_path, data, message):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data).replace("Infinity", "1e999"))
    out = tmp_path / "out.json"
    for command in ("rollout", "evaluate"):
        argv = [command, "--policy", "field", "--scenarios", bad, "--task", data["task"]]
        argv += ["--out", out] if command == "rollout" else ["--json", out]
        proc = subprocess.run([sys.executable, "-m", "nfarm.apps.cli", *map(str, argv)], capture_output=True, text=True)
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("nfarm: error:")
        assert "Traceback" not in proc.stderr and not out.exists()


@pytest.mark.parametrize("task", VARIANTS, ids=lambda t: t.name)
@pytest.mark.parametrize("policy", [Greedy, PotentialField])
def test_variant_runs_pass_the_independent_reading(tmp_path, task, policy):
    sc = sample_scenarios(40, rng=np.random.default_rng(7), task=task)
    runs = rollout(policy(), sc, task=task, chunk_size=16)
    save_trajectories(tmp_path / "r.json", runs, task)
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["task"] == task.name
    judge_file(sc.to_json(task), data, task.name)
    assert check_runs(sc, load_trajectories(tmp_path / "r.json", task), task) == []
    with pytest.raises(InputError, match="'task' must be 'kelly1996'"):
        load_trajectories(tmp_path / "r.json")


def test_a_batch_of_clutter_runs_equals_the_runs_one_by_one(rng):
    sc = sample_scenarios(12, rng=rng, task=CLUTTER)
    together = rollout(PotentialField(), sc, task=CLUTTER)
    for k in range(len(sc)):
        alone = rollout(PotentialField(), sc[k], task=CLUTTER)
        assert alone.outcome[0] == together.outcome[k]
        np.testing.assert_array_equal(alone.thetas[0], together.thetas[k])


def _scenario(theta0, obstacles, goal, velocities=None):
    k = len(obstacles)
    return Scenarios(
        np.arange(1),
        np.array([theta0], float),
        np.array([obstacles[0]], float),
        np.array([goal], float),
        np.array([obstacles], float),
        np.array([k]),
        *(np.array([v], float) for v in velocities or ()),
    )


def test_policies_see_the_obstacle_nearest_to_the_arm():
    theta0 = [np.pi / 2, 0.0, 0.0]  # straight up: links along x = 0
    far, near = [2.0, 0.4], [0.45, 1.2]
    still = Still()
    runs = rollout(still, _scenario(theta0, [far, near], [-1.0, 1.0]), task=CLUTTER)
    assert runs.outcome[0] == TIMEOUT
    e = KELLY1996.fkine(np.array(theta0))
    np.testing.assert_allclose(still.seen[0][0, 3:5] + e, near)


class Lean:
    """Turns joint 1 by +0.05 rad (toward x < 0), or by -0.01 where ``yields`` and the obstacle it is
    shown lies on that side; ``layered``: it claims the collisions layer, as a guarded policy does."""

    name = "lean"
    margin = 0.02

    def __init__(self, yields: bool, layered: bool = True):
        self.yields, self.seen = yields, []
        self.heuristics = ("collisions",) if layered else ()

    def act(self, obs):
        self.seen.append(np.array(obs))
        shown = obs[:, 3:5] + CLUTTER.fkine(obs[:, :3])
        step = np.zeros((len(obs), 3))
        step[:, 0] = np.where(self.yields & (shown[:, 0] < 0), -0.01, 0.05)
        return step


# the arm straight up; A (clearance 0.05, the nearest) to its right, B (0.10) to its left, in reach of
# a turn of joint 1 by 0.05 rad
UPRIGHT, A, B = [np.pi / 2, 0.0, 0.0], [0.25, 1.0], [-0.3, 2.2]


def test_a_command_toward_an_obstacle_not_shown_is_asked_again_showing_it():
    theta, obstacles = np.array([UPRIGHT]), np.array([[A, B]])
    obs = CLUTTER.observe(theta, CLUTTER.nearest_obstacle(theta, obstacles), np.array([[-1.0, 1.0]]))
    np.testing.assert_allclose(obs[0, 3:5] + CLUTTER.fkine(theta[0]), A)  # shown: A
    lean = Lean(yields=True)
    action, _ = mind_every_obstacle(lean, obs, None, lean.act(obs), None, obstacles, obstacles[:, 0], CLUTTER)
    np.testing.assert_allclose(lean.seen[-1][0, 3:5] + CLUTTER.fkine(theta[0]), B)  # then shown B
    np.testing.assert_array_equal(action, [[-0.01, 0.0, 0.0]])
    stubborn = Lean(yields=False)
    action, _ = mind_every_obstacle(stubborn, obs, None, stubborn.act(obs), None, obstacles, obstacles[:, 0], CLUTTER)
    np.testing.assert_array_equal(action, np.zeros((1, 3)))  # still unsafe: no move


def test_in_clutter_the_collisions_layer_keeps_every_obstacle_at_the_margin():
    scenario = _scenario(UPRIGHT, [A, B], [-1.0, 1.0])
    assert rollout(Lean(yields=False, layered=False), scenario, task=CLUTTER).outcome[0] == COLLISION
    runs = rollout(Lean(yields=False), scenario, task=CLUTTER)
    assert runs.outcome[0] == TIMEOUT and len(runs.thetas[0]) == CLUTTER.max_steps + 1
    sc = sample_scenarios(60, rng=np.random.default_rng(3), task=CLUTTER)
    runs = rollout(with_heuristics(Greedy(CLUTTER), ("collisions",)), sc, task=CLUTTER)
    clearance = run_clearances(runs, sc, CLUTTER)
    assert COLLISION not in runs.outcome and clearance.min() >= 0.02 - 1e-9


def test_a_still_arm_is_judged_against_the_world_moving_with_the_step_count():
    theta0 = np.array([np.pi / 2, 0.0, 0.0])
    e = KELLY1996.fkine(theta0)  # (0, 2.4)
    goal0, goal_velocity = e + [0.0, -0.201], [0.0, 0.002]
    still = Still()
    sc = _scenario(theta0, [[1.8, 0.6]], goal0, ([0.0, 0.0], goal_velocity))
    runs = rollout(still, sc, task=MOVING)
    first = next(t for t in range(1, 401) if math.dist(e, goal0 + t * np.array(goal_velocity)) <= 0.05)
    assert runs.outcome[0] == SUCCESS and len(runs.thetas[0]) - 1 == first == 76
    for t, obs in enumerate(still.seen):  # the decision at step t sees the goal of step t
        np.testing.assert_allclose(obs[0, 5:7] + e, goal0 + t * np.array(goal_velocity), atol=1e-12)
    judge_file(sc.to_json(MOVING), runs.to_json(MOVING), MOVING.name)
    # an obstacle drifting onto the arm: collision at the first step its centre is within 0.2 of a link
    sc = _scenario(theta0, [[0.501, 1.0]], [1.5, 0.5], ([-0.002, 0.0], [0.0, 0.0]))
    runs = rollout(Still(), sc, task=MOVING)
    assert runs.outcome[0] == COLLISION and len(runs.thetas[0]) - 1 == 151
    assert world_at(sc.to_json(MOVING)["scenarios"][0], 151)[0][0][0] == pytest.approx(0.199)


@pytest.mark.parametrize("task", VARIANTS, ids=lambda t: t.name)
def test_clearance_is_the_smallest_over_every_obstacle_where_it_stands(task):
    from contract import joints, point_segment

    sc = sample_scenarios(15, rng=np.random.default_rng(2), task=task)
    runs = rollout(Greedy(), sc, task=task)
    entries = sc.to_json(task)["scenarios"]
    for k, clearance in enumerate(run_clearances(runs, sc, task)):
        smallest = math.inf
        for t, theta in enumerate(runs.thetas[k].tolist()):
            pts = joints(theta)
            for o in world_at(entries[k], t)[0]:
                smallest = min(smallest, *(point_segment(o, pts[i], pts[i + 1]) for i in range(3)))
        assert clearance == pytest.approx(smallest - 0.2, abs=1e-12)
    result, _ = evaluate(Greedy(), sc, None, task=task, clearance=True)
    assert result.n_solvable is None and "no expert verdicts" in result.table()
    assert result.clearance_figures()["min"] == pytest.approx(run_clearances(runs, sc, task).min())


def test_cli_samples_rolls_out_evaluates_and_checks_each_variant(tmp_path, capsys):
    for task in VARIANTS:
        s, r, e = (tmp_path / f"{task.name}.{x}.json" for x in "sre")
        assert main(["scenarios", "--n", "5", "--seed", "3", "--task", task.name, "--out", str(s)]) == 0
        assert json.loads(s.read_text())["task"] == task.name
        argv = ["--policy", "field", "--scenarios", str(s), "--task", task.name, "--quiet"]
        assert main(["rollout", *argv, "--out", str(r)]) == 0
        judge_file(json.loads(s.read_text()), json.loads(r.read_text()), task.name)
        assert main(["check", "--scenarios", str(s), "--trajectories", str(r), "--task", task.name]) == 0
        assert main(["evaluate", *argv, "--json", str(e)]) == 0
        assert json.loads(e.read_text())["task"] == task.name and json.loads(e.read_text())["n_solvable"] == 5
        assert main(["check", "--scenarios", str(s), "--trajectories", str(r)]) == 2  # read as the default task
        assert main(["rollout", *argv, "--filter", "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "--filter averages one still obstacle" in err
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("task", [CLUTTER, MOVING], ids=lambda t: t.name)
def test_animate_draws_every_obstacle_where_it_stands(tmp_path, task):
    from PIL import Image

    from nfarm.running.plots import RunCanvas, animate_run

    out = tmp_path / "run.gif"
    assert (
        main(
            [
                "animate",
                "--policy",
                "field",
                "--task",
                task.name,
                "--seed",
                "3",
                "--frames",
                "4",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert Image.open(out).n_frames >= 2
    sc = sample_scenarios(1, rng=np.random.default_rng(3), task=task)
    asked = []

    def world(t):
        asked.append(t)
        return sc.world_of(0, t)

    animate_run(np.repeat(sc.theta0, 11, axis=0), world, "timeout", tmp_path / "still.gif", task=task, max_frames=3)
    assert {0, 5, 10} <= set(asked)  # every frame's world is asked for, at its own step
    canvas = RunCanvas(task)
    obstacles, goal = world(10)
    path = np.array([world(t)[0][0] for t in range(11)])
    canvas.frame(np.repeat(sc.theta0, 11, axis=0), obstacles, goal, trails=(path, path))
    drawn = [canvas.obstacle, *canvas.more_obstacles][: len(obstacles)]
    np.testing.assert_allclose([d.center for d in drawn], obstacles)
    assert all(d.get_visible() for d in drawn) and not any(
        d.get_visible() for d in canvas.more_obstacles[len(obstacles) - 1 :]
    )
    np.testing.assert_allclose(np.c_[canvas.obstacle_trail.get_data()], path)


def test_train_on_a_variant_dataset_makes_a_model_of_that_world(tmp_path):
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.learning.demos import Demonstrations

    data, model = tmp_path / "clutter.npz", tmp_path / "m.npz"
    assert main(["demos", "--task", CLUTTER.name, "--samples", "60", "--out", str(data), "--quiet"]) == 0
    assert (
        main(["train", "--data", str(data), "--preset", "fnn1", "--epochs", "1", "--out", str(model), "--quiet"]) == 0
    )
    assert NeuroFuzzyController.load(model).task is CLUTTER
    demos = Demonstrations.load(data)
    Demonstrations(demos.obs, demos.actions, demos.episode, {**demos.settings, "task": "mars"}).save(
        tmp_path / "bad.npz"
    )
    argv = ["train", "--data", tmp_path / "bad.npz", "--preset", "fnn1", "--out", tmp_path / "x.npz", "--quiet"]
    proc = subprocess.run([sys.executable, "-m", "nfarm.apps.cli", *map(str, argv)], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.startswith("nfarm: error:") and "unknown task 'mars'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.npz").exists()


# -- distillation in a variant ------------------------------------------------------


def test_a_teachers_label_in_clutter_is_the_command_its_own_runs_apply():
    from nfarm.rules.distill import teacher_labels

    theta, obstacles, goal = np.array([UPRIGHT]), np.array([[A, B]]), np.array([[-1.0, 1.0]])
    obs = CLUTTER.observe(theta, CLUTTER.nearest_obstacle(theta, obstacles), goal)
    lean = Lean(yields=True)  # shown A, it turns toward B; shown B, it yields
    _, alone = teacher_labels(lean, obs, CLUTTER)  # the one-obstacle world the observation shows
    _, among = teacher_labels(lean, obs, CLUTTER, (obstacles, goal))
    np.testing.assert_array_equal(alone, [[0.05, 0.0, 0.0]])
    np.testing.assert_array_equal(among, [[-0.01, 0.0, 0.0]])
    first = rollout(Lean(True), _scenario(UPRIGHT, [A, B], goal[0]), task=CLUTTER).thetas[0][:2]
    np.testing.assert_allclose(among, np.diff(first, axis=0), rtol=0, atol=1e-15)  # what its run applied

    _, bare = teacher_labels(Lean(yields=True, layered=False), obs, CLUTTER, (obstacles, goal))
    np.testing.assert_array_equal(bare, [[0.05, 0.0, 0.0]])  # no collisions layer: its command as it is


def test_the_experts_labels_in_clutter_are_planned_as_daggers_in_each_states_true_world():
    from nfarm.expert.planner import Expert
    from nfarm.learning.dagger import label_visited, states_to_label
    from nfarm.rules.distill import teacher_labels

    sc = sample_scenarios(1, rng=np.random.default_rng(0), task=CLUTTER)
    runs = rollout(Greedy(CLUTTER), sc, task=CLUTTER)  # a collision within a step or two
    (chunk,) = states_to_label(runs.thetas, sc, task=CLUTTER)
    kept, labels = teacher_labels(Expert(CLUTTER), chunk.obs, CLUTTER, (chunk.obstacles, chunk.goal))
    dagger_obs, dagger_labels = label_visited(runs, sc, task=CLUTTER)
    np.testing.assert_array_equal(kept, dagger_obs)
    np.testing.assert_allclose(labels, dagger_labels, rtol=0, atol=1e-15)
    _, shown_only = teacher_labels(Expert(CLUTTER), chunk.obs, CLUTTER)  # planned past the obstacle shown alone
    assert runs.outcome[0] == COLLISION and np.abs(shown_only - labels).max() > 0.005


def test_distill_in_clutter_is_seeded_and_runs_and_labels_there(tmp_path, monkeypatch):
    import nfarm.rules.distill as distilling
    import nfarm.running.rollout

    worlds, labelled = [], []
    run, label = nfarm.running.rollout.rollout, distilling.teacher_labels

    def spy_run(policy, scenarios, **kw):
        worlds.append((kw["task"], scenarios))
        return run(policy, scenarios, **kw)

    def spy_label(teacher, obs, task, world=None):
        labelled.append((task, obs, world))
        return label(teacher, obs, task, world)

    monkeypatch.setattr(nfarm.running.rollout, "rollout", spy_run)
    monkeypatch.setattr(distilling, "teacher_labels", spy_label)
    argv = ["rules", "distill", "greedy", "--rounds", "1", "--scenarios", "10", "--labelled", "4", "--max-rules", "12"]
    argv += ["--task", CLUTTER.name, "--quiet"]
    for name in ("a", "b"):
        assert main([*argv, "--out", str(tmp_path / f"{name}.fll")]) == 0
    assert (tmp_path / "a.fll").read_bytes() == (tmp_path / "b.fll").read_bytes()
    assert "# task kelly1996-clutter: scenarios, runs and labels in that world" in (tmp_path / "a.fll").read_text()
    # 2 rounds x 2 halves, then escape's check (both orders), twice: all in the task's world
    assert len(worlds) == 12 and all(task is CLUTTER for task, _ in worlds)
    assert all(set(sc.obstacle_count) <= {2, 3} and sc.obstacles.shape[1] == 3 for _, sc in worlds)
    assert labelled and all(task is CLUTTER and world[0].shape == (len(obs), 3, 2) for task, obs, world in labelled)
    for _, obs, (obstacles, goal) in labelled:  # each state's label world is the one it was shown from
        np.testing.assert_allclose(
            obs[:, 3:5] + CLUTTER.fkine(obs[:, :3]), CLUTTER.nearest_obstacle(obs[:, :3], obstacles), atol=1e-12
        )
        np.testing.assert_allclose(obs[:, 5:7] + CLUTTER.fkine(obs[:, :3]), goal, atol=1e-12)
    assert main([*argv[:-3], "--quiet", "--out", str(tmp_path / "default.fll")]) == 0
    assert "# task" not in (tmp_path / "default.fll").read_text()


def test_a_model_is_distilled_in_its_own_world_unless_told_otherwise(tiny_model, tmp_path, capsys):
    model = tmp_path / "clutter.npz"
    tiny_model.with_(task=CLUTTER).save(model)
    argv = ["rules", "distill", str(model), "--rounds", "0", "--scenarios", "6", "--labelled", "3", "--max-rules", "8"]
    assert main([*argv, "--out", str(tmp_path / "own.fll")]) == 0
    assert "labelled states in kelly1996-clutter" in capsys.readouterr().out
    assert "# task kelly1996-clutter" in (tmp_path / "own.fll").read_text()
    assert main([*argv, "--task", CLUTTER.name, "--quiet", "--out", str(tmp_path / "said.fll")]) == 0
    assert (tmp_path / "said.fll").read_bytes() == (tmp_path / "own.fll").read_bytes()
    assert main([*argv, "--task", KELLY1996.name, "--out", str(tmp_path / "default.fll")]) == 0
    out = capsys.readouterr().out  # as nfarm evaluate: a note, then the world asked for
    assert f"note: {model} was trained for kelly1996-clutter; it runs in kelly1996 on the same inputs" in out
    assert "# task" not in (tmp_path / "default.fll").read_text()
