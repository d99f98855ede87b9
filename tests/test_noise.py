"""Sensor noise as a run condition, and the clearance and path-length figures of an evaluation."""

import json

import numpy as np
import pytest
from contract import judge_file

from nfarm.apps.cli import main
from nfarm.control.controllers import Greedy, PotentialField
from nfarm.errors import InputError, NfarmError
from nfarm.running.evaluate import evaluate, expert_verdicts, path_length_ratios, run_clearances
from nfarm.running.rollout import Trajectories, load_trajectories, rollout, save_trajectories
from nfarm.world.noise import REFERENCE, Noise, noise_stream, parse_noise
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996, SUCCESS


@pytest.fixture(scope="module")
def scenarios():
    return sample_scenarios(12, rng=np.random.default_rng(7))


def run(*argv):
    return main([str(a) for a in argv])


def same(a: Trajectories, b: Trajectories) -> bool:
    return (
        np.array_equal(a.ids, b.ids)
        and np.array_equal(a.outcome, b.outcome)
        and len(a.thetas) == len(b.thetas)
        and all(np.array_equal(x, y) for x, y in zip(a.thetas, b.thetas, strict=True))
    )


class Recorder(Greedy):
    """Greedy, keeping every observation it was given."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def act(self, obs):
        self.seen.append(np.array(obs))
        return super().act(obs)


def test_noise_settings_are_validated():
    assert parse_noise("reference") == REFERENCE == Noise(0.01, 0.02)
    assert parse_noise("0.05,0") == Noise(0.05, 0.0)
    for bad in ((-0.01, 0.0), (float("nan"), 0.0), (0.0, float("inf")), (1.5, 0.0), (0.0, 2.0), ("a", 0.0)):
        with pytest.raises(InputError):
            Noise(*bad)
    for text in ("0.1", "a,b", "1,2,3", ""):
        with pytest.raises(InputError):
            parse_noise(text)


def test_same_seed_same_bytes_other_seed_other_runs(scenarios, tmp_path):
    a = rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=3)
    b = rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=3)
    c = rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=4)
    save_trajectories(tmp_path / "a.json", a)
    save_trajectories(tmp_path / "b.json", b)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert not same(a, c)
    assert not same(a, rollout(Greedy(), scenarios))


def test_zero_noise_is_no_noise(scenarios):
    clean = rollout(PotentialField(), scenarios)
    assert clean.noise is None
    assert same(rollout(PotentialField(), scenarios, noise=Noise(0.0, 0.0), noise_seed=5), clean)


def test_policy_sees_noisy_observations_and_runs_are_judged_on_the_truth(scenarios):
    policy = Recorder()
    runs = rollout(policy, scenarios[:3], noise=Noise(0.02, 0.03), noise_seed=1)
    # the observations seen at step t are the true ones plus the noise streams' row t, scaled
    for t, seen in enumerate(policy.seen[:5]):
        assert seen.shape == (3, 7)  # no run ends within 5 steps here (each starts 0.3 m from its goal)
        theta = np.stack([thetas[t] for thetas in runs.thetas])
        true = KELLY1996.observe(theta, scenarios.obstacle[:3], scenarios.goal[:3])
        expected = np.stack(
            [true[k] + noise_stream(1, k).standard_normal((t + 1, 7))[t] * Noise(0.02, 0.03).scale for k in range(3)]
        )
        np.testing.assert_array_equal(seen, expected)
        assert np.abs(seen - true).max() > 1e-4
    # judged on the true state: the file passes the independent checker of TASK.md's rules
    judge_file(scenarios[:3].to_json(), runs.to_json())


def test_chunks_and_workers_do_not_change_noisy_runs(scenarios):
    whole = rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=2)
    assert same(rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=2, chunk_size=5), whole)
    assert same(rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=2, chunk_size=4, workers=2), whole)
    # a slice run with its position in the batch is that part of the batch's run
    part = rollout(Greedy(), scenarios[5:8], noise=REFERENCE, noise_seed=2, start=5)
    assert all(np.array_equal(x, y) for x, y in zip(part.thetas, whole.thetas[5:8], strict=True))


def test_noisy_trajectory_file_says_so_and_reads_back(scenarios, tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(scenarios.to_json()))
    out = tmp_path / "r.json"
    assert run("rollout", "--policy", "greedy", "--scenarios", tmp_path / "s.json", "--out", out, "--quiet",
               "--noise", "reference", "--noise-seed", 9) == 0  # fmt: skip
    data = json.loads(out.read_text())
    assert list(data) == ["task", "policy", "noise", "runs"] and data["noise"] == [0.01, 0.02]
    judge_file(scenarios.to_json(), data)
    loaded = load_trajectories(out)
    assert loaded.noise == REFERENCE
    assert same(loaded, rollout(Greedy(), scenarios, noise=REFERENCE, noise_seed=9))
    assert run("check", "--scenarios", tmp_path / "s.json", "--trajectories", out, "--quiet") == 0
    save_trajectories(tmp_path / "again.json", loaded)
    assert (tmp_path / "again.json").read_bytes() == out.read_bytes()
    data["noise"] = [-1, 0]
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="sigma_theta"):
        load_trajectories(tmp_path / "bad.json")


@pytest.mark.parametrize("command", ["rollout", "evaluate", "animate"])
@pytest.mark.parametrize("value", ["-0.1,0", "nan,0.02", "0.01,inf", "5,0", "0.01", "x,y"])
def test_bad_noise_exits_2_with_one_line(command, value, tmp_path, capsys):
    extra = {
        "rollout": ["--scenarios", tmp_path / "s.json", "--out", tmp_path / "r.json"],
        "evaluate": ["--n", 2],
        "animate": ["--out", tmp_path / "a.gif"],
    }[command]
    with pytest.raises(SystemExit) as exit_:
        run(command, "--policy", "greedy", *extra, f"--noise={value}")
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--noise" in err, err


def test_clearance_figures_are_the_hand_computation(scenarios):
    runs = rollout(PotentialField(), scenarios[:4])
    clearance = run_clearances(runs, scenarios[:4])
    for k, thetas in enumerate(runs.thetas):
        o = scenarios.obstacle[k]
        hand = np.inf
        for theta in thetas:
            p = KELLY1996.fkine_all(theta)
            for a, b in zip(p[:-1], p[1:], strict=True):
                u = np.clip(np.dot(o - a, b - a) / np.dot(b - a, b - a), 0, 1)
                hand = min(hand, float(np.linalg.norm(o - (a + u * (b - a)))))
        assert clearance[k] == pytest.approx(hand - 0.2, abs=1e-12)
        assert (clearance[k] < 0) == (runs.outcome[k] == 1)  # below 0 exactly when it collided


def test_evaluation_reports_clearance_and_path_length_ratios(scenarios):
    sub = scenarios[:6]
    solvable, expert = expert_verdicts(sub, workers=1)
    result, runs = evaluate(Greedy(), sub, solvable, expert=expert)
    clearance = run_clearances(runs, sub)
    assert result.clearances == tuple(clearance)
    figures = result.to_json()
    assert figures["clearance"]["min"] == clearance.min()
    assert figures["clearance"]["p5"] == pytest.approx(np.percentile(clearance, 5))
    both = [k for k in range(len(sub)) if runs.outcome[k] == SUCCESS and expert.outcome[k] == SUCCESS]
    assert both, "the test needs scenarios both solve"

    def joint(t):
        return sum(np.sqrt(np.sum((t[i + 1] - t[i]) ** 2)) for i in range(len(t) - 1))

    def ee(t):
        e = [KELLY1996.fkine(x) for x in t]
        return sum(np.hypot(*(e[i + 1] - e[i])) for i in range(len(e) - 1))

    hand_joint = [joint(runs.thetas[k]) / joint(expert.thetas[k]) for k in both]
    hand_ee = [ee(runs.thetas[k]) / ee(expert.thetas[k]) for k in both]
    np.testing.assert_allclose(result.joint_ratios, hand_joint, rtol=1e-12)
    np.testing.assert_allclose(result.end_effector_ratios, hand_ee, rtol=1e-12)
    lengths = figures["path_length_ratio"]
    assert lengths["n"] == len(both)
    assert lengths["joint"]["median"] == pytest.approx(np.median(hand_joint))
    assert lengths["end_effector"]["p90"] == pytest.approx(np.percentile(hand_ee, 90))
    assert "clearance" in result.table() and "path length" in result.table()
    # without the expert's runs the result is what it was: rates only
    plain, _ = evaluate(Greedy(), sub, solvable)
    assert plain.clearances is None and set(plain.to_json()) == set(figures) - {"clearance", "path_length_ratio"}
    assert plain.to_json() == {k: v for k, v in figures.items() if k in plain.to_json()}
    fewer = Trajectories(expert.policy, expert.ids[:2], expert.outcome[:2], expert.thetas[:2])
    with pytest.raises(NfarmError, match="same scenarios"):
        path_length_ratios(runs, fewer)


def test_evaluate_json_with_noise(tmp_path, capsys):
    out = tmp_path / "e.json"
    assert run("evaluate", "--policy", "greedy", "--n", 4, "--seed", 2, "--json", out, "--quiet", "--workers", 1,
               "--noise", "0.01,0.02") == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "sensor noise 0.01 rad, 0.02 m" in text and "clearance" in text
    data = json.loads(out.read_text())
    assert data["noise"] == [0.01, 0.02] and len(data["clearance"]["per_run"]) == 4


def test_env_observation_is_noisy_and_info_holds_the_truth():
    pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from nfarm.apps.env import ArmEnv

    check_env(ArmEnv(noise=REFERENCE), skip_render_check=True)
    env = ArmEnv(noise=REFERENCE)
    obs, info = env.reset(seed=11)
    assert not np.array_equal(obs, info["true_obs"])
    scenario = sample_scenarios(1, rng=np.random.default_rng(11))
    np.testing.assert_array_equal(info["true_obs"], KELLY1996.observe(scenario.theta0[0], scenario.obstacle[0],
                                                                      scenario.goal[0]))  # fmt: skip
    # with the same policy, the episode is the noisy rollout with that noise seed
    policy, path, done = Greedy(), [info["theta"]], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs[None])[0])
        path.append(info["theta"])
        done = terminated or truncated
    expected = rollout(Greedy(), scenario, noise=REFERENCE, noise_seed=11)
    np.testing.assert_array_equal(np.array(path), expected.thetas[0])
    assert info["outcome"] == ["success", "collision", "joint_limit", "timeout"][int(expected.outcome[0])]
    assert "true_obs" not in ArmEnv().reset(seed=11)[1]


def test_native_vector_env_gives_the_sync_vector_envs_noisy_episodes():
    gym = pytest.importorskip("gymnasium")
    import nfarm

    native = gym.make_vec(nfarm.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", noise=REFERENCE)
    sync = gym.make_vec(nfarm.ENV_ID, num_envs=3, vectorization_mode="sync", noise=REFERENCE)
    a, info_a = native.reset(seed=7)
    b, info_b = sync.reset(seed=7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(info_a["true_obs"], info_b["true_obs"])
    assert not np.array_equal(a, info_a["true_obs"])
    drift = np.array([[0.05, 0.05, 0.05], [-0.05, 0.0, 0.0], [0.0, 0.05, -0.05]])  # ends some runs early
    ended = 0
    for _ in range(120):
        out_a, out_b = native.step(drift), sync.step(drift)
        for x, y in zip(out_a[:4], out_b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(out_a[4]["true_obs"], out_b[4]["true_obs"])
        ended += int(np.sum(out_a[2] | out_a[3]))
    assert ended >= 2  # episodes ended and restarted (new noise seeds), in the same way in both


def test_a_noise_seed_without_noise_is_refused(capsys):
    from nfarm.apps.cli import main

    with pytest.raises(SystemExit) as usage:
        main(["evaluate", "--policy", "greedy", "--n", "3", "--noise-seed", "4"])
    err = capsys.readouterr().err
    assert usage.value.code == 2 and err.count("\n") == 1 and "--noise-seed needs --noise" in err


# -- the sensor filter ----------------------------------------------------------


def test_filter_changes_nothing_without_noise(scenarios):
    """Exact readings: the filter's estimate is the state itself, so the runs are the policy's own."""
    from nfarm.world.noise import SensorFilter

    plain = rollout(PotentialField(), scenarios)
    filtered = rollout(SensorFilter(PotentialField()), scenarios)
    assert np.array_equal(plain.outcome, filtered.outcome)
    for a, b in zip(plain.thetas, filtered.thetas, strict=True):
        assert a.shape == b.shape and np.allclose(a, b, atol=1e-9)


def test_filter_estimate_converges_to_the_true_state():
    """A still arm read 400 times at the reference noise: the estimate's error shrinks toward
    sigma / sqrt(t), far below one reading's."""
    from nfarm.world.noise import SensorFilter

    rng = np.random.default_rng(0)
    theta = np.tile([1.0, 0.5, -0.4], (200, 1))
    obstacle, goal = np.tile([1.2, 1.5], (200, 1)), np.tile([-1.0, 1.0], (200, 1))
    truth = KELLY1996.observe(theta, obstacle, goal)
    policy = SensorFilter(Greedy())
    memory = policy.start_runs(200)
    for _ in range(400):
        seen = truth + rng.standard_normal(truth.shape) * REFERENCE.scale
        estimate, memory = policy.estimate(seen, memory)
        memory[:, 3:6] = 0.0  # the arm stands still
    error = np.abs(estimate - truth)
    assert error[:, :3].max() < 0.004 and error[:, 3:].max() < 0.008  # one reading: 0.01 rad, 0.02 m
    sigma = np.sqrt(memory[:, 11] / (3 * 399) / (1 + 1 / 399))
    assert np.allclose(sigma, REFERENCE.sigma_theta, rtol=0.1)  # the noise it estimates


def test_filter_keeps_baselines_safe_under_noise():
    """At the reference noise the filtered field baseline ends (almost) no run at a joint limit or in
    collision where the unfiltered one loses about half its runs at the limits (1000 runs: 47% and 0.5%)."""
    from nfarm.world.noise import SensorFilter

    scenarios = sample_scenarios(100, rng=np.random.default_rng(11))
    solvable = np.ones(len(scenarios), dtype=bool)
    raw, _ = evaluate(PotentialField(), scenarios, solvable, noise=REFERENCE)
    kept, _ = evaluate(SensorFilter(PotentialField()), scenarios, solvable, noise=REFERENCE)
    assert raw.counts["joint_limit"] >= 25
    assert kept.counts["joint_limit"] + kept.counts["collision"] <= 2
    assert kept.counts["success"] >= raw.counts["success"] + 15


@pytest.mark.parametrize("noise", [REFERENCE, Noise(0.04, 0.06)])
def test_the_compiled_filter_runs_as_the_numpy_filter(tiny_model, noise):
    """Noisy runs behind the filter, of a controller with every heuristic (filter and controller
    one kernel) and of the field baseline (the filter's kernels around a Python policy): the same
    runs as the filter written in NumPy (tests/reference_filter.py), to the bit."""
    from reference_filter import NumpyFilter

    from nfarm.world.noise import SensorFilter

    scenarios = sample_scenarios(200, rng=np.random.default_rng(21))
    for policy, plain in ((tiny_model.with_(sensor_filter=True), tiny_model), (None, PotentialField())):
        compiled = rollout(policy or SensorFilter(plain), scenarios, noise=noise, noise_seed=6)
        reference = rollout(NumpyFilter(plain), scenarios, noise=noise, noise_seed=6)
        assert np.array_equal(compiled.outcome, reference.outcome)
        assert all(np.array_equal(a, b) for a, b in zip(compiled.thetas, reference.thetas, strict=True))


def test_the_filter_decides_alike_at_every_batch_size(tiny_model):
    """Step by step over noisy runs, each run alone (batch 1), all together, and as many as the
    kernels spread over the cores: the NumPy filter's commands and memories, to the bit."""
    from reference_filter import NumpyFilter

    from nfarm.control.realtime import PARALLEL_ROWS
    from nfarm.world.noise import NoisySensor

    model, reference = tiny_model.with_(sensor_filter=True), NumpyFilter(tiny_model)
    scenarios = sample_scenarios(40, rng=np.random.default_rng(4))
    sensor = NoisySensor(Noise(0.03, 0.05), 3, np.arange(len(scenarios)))
    theta, memory = scenarios.theta0.copy(), model.start_runs(len(scenarios))
    for t in range(30):
        obs = sensor.read(KELLY1996.observe(theta, scenarios.obstacle, scenarios.goal), np.arange(len(theta)), t)
        action, after = reference.act_with_memory(obs, memory)
        alone = [model.act_with_memory(obs[i], memory[i : i + 1]) for i in range(len(obs))]
        assert np.array_equal(np.concatenate([a for a, _ in alone]), action)
        assert np.array_equal(np.concatenate([m for _, m in alone]), after)
        together = model.act_with_memory(obs, memory)
        assert np.array_equal(together[0], action) and np.array_equal(together[1], after)
        theta, memory = theta + action, after
    many = -(-PARALLEL_ROWS // len(obs))  # repeats of the batch: the controller on all cores
    wide = model.act_with_memory(np.tile(obs, (many, 1)), np.tile(memory, (many, 1)))
    expected = reference.act_with_memory(np.tile(obs, (many, 1)), np.tile(memory, (many, 1)))
    assert np.array_equal(wide[0], expected[0]) and np.array_equal(wide[1], expected[1])


def test_a_filtered_model_that_has_decided_still_goes_to_worker_processes(tiny_model):
    model = tiny_model.with_(sensor_filter=True)
    scenarios = sample_scenarios(8, rng=np.random.default_rng(2))
    alone = rollout(model, scenarios, noise=REFERENCE, noise_seed=2)  # the filter now holds its kernels' inputs
    assert same(rollout(model, scenarios, noise=REFERENCE, noise_seed=2, chunk_size=4, workers=2), alone)


def test_the_filter_refuses_a_memory_that_is_not_its_own(tiny_model):
    model = tiny_model.with_(sensor_filter=True)
    obs = KELLY1996.observe(np.array([[1.0, 0.5, -0.4]] * 2), np.array([[1.2, 1.5]] * 2), np.array([[-1.0, 1.0]] * 2))
    memory = model.start_runs(2)
    for bad, says in (
        (memory[:, :10], "filter's memory must be"),
        (memory[:1], "filter's memory must be"),
        (np.where(np.arange(16) == 11, np.nan, memory), "finite numbers"),
        (memory[:, :14], "memory must be a"),  # escape's memory cut short
        (np.where(np.arange(16) == 15, 7.0, memory), "driver column"),  # no such driver
    ):
        with pytest.raises(ValueError, match=says):
            model.act_with_memory(obs, bad)
    with pytest.raises(InputError):
        model.act_with_memory(np.full((2, 7), np.nan), memory)


def test_filter_cli(tmp_path, scenarios):
    from nfarm.world.scenarios import save_scenarios

    path = tmp_path / "s.json"
    save_scenarios(path, scenarios)
    out = tmp_path / "runs.json"
    assert (
        run(
            "rollout",
            "--policy",
            "field",
            "--scenarios",
            str(path),
            "--out",
            str(out),
            "--noise",
            "reference",
            "--filter",
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["policy"] == "field_filtered" and data["noise"] == [0.01, 0.02]
    judge_file(json.loads(path.read_text()), data)


# -- the safety margin -------------------------------------------------------------


@pytest.mark.parametrize("command", ["rollout", "evaluate", "animate", "fit"])
@pytest.mark.parametrize("value", ["-0.01", "nan", "inf", "0.5", "x"])
def test_bad_margin_exits_2_with_one_line(command, value, tmp_path, capsys):
    extra = {
        "rollout": ["--policy", "greedy", "--scenarios", tmp_path / "s.json", "--out", tmp_path / "r.json"],
        "evaluate": ["--policy", "greedy", "--n", 2],
        "animate": ["--policy", "greedy", "--out", tmp_path / "a.gif"],
        "fit": ["--out", tmp_path / "m.npz"],
    }[command]
    with pytest.raises(SystemExit) as exit_:
        run(command, *extra, f"--margin={value}")
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--margin" in err, err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("margin", [0.02, 0.05])
def test_the_layers_keep_the_margin_from_every_start_outside_it(margin):
    """The field baseline behind the stateless layers: every run whose start keeps the margin keeps
    it to the end (clearance as TASK.md measures it), and no run collides."""
    from nfarm.control.controllers import with_heuristics
    from nfarm.control.heuristics import LAYERS

    scenarios = sample_scenarios(60, rng=np.random.default_rng(5))
    runs = rollout(with_heuristics(PotentialField(), LAYERS, margin), scenarios)
    start = KELLY1996.clearance(scenarios.theta0, scenarios.obstacle) - KELLY1996.obstacle_radius
    clearance = np.array(run_clearances(runs, scenarios))
    assert np.all(clearance[start >= margin] >= margin - 1e-12)
    assert np.all(runs.outcome != 1) and np.sum(runs.outcome == SUCCESS) >= 30


def test_the_expert_plans_with_the_margin_it_is_given():
    """A wider margin makes the planner keep farther from the obstacle where it passed close."""
    from nfarm.expert.planner import Expert

    scenarios = sample_scenarios(300, rng=np.random.default_rng(99))[[117, 133, 203]]
    narrow = run_clearances(rollout(Expert(margin=0.0), scenarios), scenarios)
    wide = run_clearances(rollout(Expert(margin=0.05), scenarios), scenarios)
    assert np.min(narrow) < 0.02 and np.all(np.array(wide)[1:] >= 0.05)


def test_a_model_keeps_its_margin_and_its_filter_in_its_file(tiny_model, tmp_path):
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.world.noise import SensorFilter

    model = tiny_model.with_(margin=0.04, sensor_filter=True)
    back = NeuroFuzzyController.load(model.save(tmp_path / "m.npz"))
    assert back.margin == 0.04 and back.sensor_filter
    scenarios = sample_scenarios(20, rng=np.random.default_rng(3))
    own = rollout(back, scenarios, noise=REFERENCE)
    wrapped = rollout(SensorFilter(back.with_(sensor_filter=False)), scenarios, noise=REFERENCE)
    unfiltered = rollout(back.with_(sensor_filter=False), scenarios, noise=REFERENCE)
    assert own.policy == back.name and np.array_equal(own.outcome, wrapped.outcome)
    assert all(np.array_equal(a, b) for a, b in zip(own.thetas, wrapped.thetas, strict=True))
    assert not same(own, unfiltered)


def test_reproduce_with_noise_evaluates_every_controller_on_noisy_sensors(tmp_path):
    out = tmp_path / "results"
    argv = ["reproduce", "--out", out, "--n", 3, "--seeds", 1, "--presets", "fnn1", "--epochs", 3, "--samples", 40]
    assert run(*argv, "--workers", 1, "--quiet", "--noise", "reference", "--noise-seed", 4) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["noise"] == [0.01, 0.02] and summary["settings"]["noise_seed"] == 4
    for name in ("fnn1", "field", "greedy"):
        runs = json.loads((out / "trajectories" / f"{name}.json").read_text())
        assert runs["noise"] == [0.01, 0.02]
        judge_file(json.loads((out / "scenarios.json").read_text()), runs)
    assert "noise" not in json.loads((out / "trajectories" / "expert.json").read_text())
    assert "noisy sensors (0.01 rad, 0.02 m, noise seed 4)" in (out / "REPORT.md").read_text()
