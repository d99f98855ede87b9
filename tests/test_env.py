"""The Gymnasium environment: the env checker, TASK.md's rules, the same runs as `nfarm rollout`,
and the native vector env giving the same episodes as Gymnasium's SyncVectorEnv."""

import gymnasium as gym
import numpy as np
import pytest
from contract import judge_run
from gymnasium.utils.env_checker import check_env

import nfarm
from nfarm.apps.env import ArmEnv
from nfarm.errors import InputError
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios


def drive(env, policy, seed=None, options=None):
    """One episode of ``policy`` through ``env``: (thetas visited, rewards, last info, steps)."""
    obs, info = env.reset(seed=seed, options=options)
    thetas, rewards = [info["theta"]], []
    memory = policy.start_runs(1) if hasattr(policy, "start_runs") else None  # as the README shows
    while True:
        if memory is None:
            action = policy.act(obs[None])
        else:
            action, memory = policy.act_with_memory(obs[None], memory)
        obs, reward, terminated, truncated, info = env.step(action[0])
        thetas.append(info["theta"])
        rewards.append(reward)
        if terminated or truncated:
            assert terminated != truncated and info["outcome"] != "running"
            return np.array(thetas), np.array(rewards), info


@pytest.mark.parametrize("env_id", nfarm.ENV_IDS.values())
def test_registered_on_import_and_passes_the_env_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)
    assert env.observation_space.dtype == np.float64 and env.observation_space.shape == (7,)
    assert env.action_space == gym.spaces.Box(-0.05, 0.05, (3,), np.float64)
    assert env.unwrapped.task.name == {v: k for k, v in nfarm.ENV_IDS.items()}[env_id]


@pytest.mark.parametrize("task", ["kelly1996-clutter", "kelly1996-moving"])
def test_variant_episodes_are_the_rollout_runs(task):
    """In the variants too an episode is the run `nfarm rollout --task` makes."""
    variant = nfarm.world.task.task_named(task)
    policy = nfarm.load_policy("field")
    scenarios = sample_scenarios(6, rng=np.random.default_rng(5), task=variant)
    env = ArmEnv(task=task)
    for k, entry in enumerate(scenarios.to_json(variant)["scenarios"]):
        obs, info = env.reset(options={"scenario": entry})
        assert info["scenario"] == entry
        thetas, _, info = drive(env, policy, options={"scenario": entry})
        alone = rollout(policy, scenarios[k], task=variant)
        np.testing.assert_array_equal(thetas, alone.thetas[0])
        assert info["outcome"] == nfarm.OUTCOMES[alone.outcome[0]]
        judge_run(entry, {"id": entry["id"], "outcome": info["outcome"], "thetas": thetas.tolist()})
    far = {"id": 0, "theta0": [1.0, 0.0, 0.0], "goal": [0.5, 1.0], "obstacles": [[1.5, 0.5], [9.0, 0.0]]}
    with pytest.raises(InputError, match="'obstacles' lies beyond"):
        ArmEnv(task="kelly1996-clutter").reset(options={"scenario": far})


def test_import_nfarm_works_without_gymnasium():
    import subprocess
    import sys

    code = "import sys; sys.modules['gymnasium'] = None; import nfarm; print(nfarm.ENV_ID)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == nfarm.ENV_ID, proc.stderr


def test_seeded_reset_draws_the_scenario_file_generators_scenario():
    env = ArmEnv()
    _, info = env.reset(seed=11)
    expected = sample_scenarios(1, rng=np.random.default_rng(11))
    assert info["scenario"] == expected.to_json()["scenarios"][0]
    _, again = env.reset(seed=11)
    assert again["scenario"] == info["scenario"]
    _, other = env.reset()
    assert other["scenario"] != info["scenario"]


@pytest.mark.parametrize("name", ["greedy", "field", "tiny"])
def test_episode_is_the_rollout_run_and_obeys_task_md(name, tiny_model):
    policy = tiny_model if name == "tiny" else nfarm.load_policy(name)
    scenarios = sample_scenarios(6, rng=np.random.default_rng(4))
    together = rollout(policy, scenarios)
    env = ArmEnv()
    scenario_json = scenarios.to_json()["scenarios"]
    for k, entry in enumerate(scenario_json):
        thetas, rewards, info = drive(env, policy, options={"scenario": entry})
        alone = rollout(policy, scenarios[k])
        np.testing.assert_array_equal(thetas, alone.thetas[0])  # bit for bit, as the batch sizes agree
        assert info["outcome"] == nfarm.OUTCOMES[alone.outcome[0]] == nfarm.OUTCOMES[together.outcome[k]]
        # in a batch of runs the network's matrix products may round differently in the last bits
        np.testing.assert_allclose(thetas, together.thetas[k], rtol=0, atol=1e-9)
        assert info["is_success"] == (info["outcome"] == "success")
        judge_run(entry, {"id": entry["id"], "outcome": info["outcome"], "thetas": thetas.tolist()})
        # the documented reward: progress toward the goal, a step cost, and the outcome's bonus or penalty
        distance = np.linalg.norm(nfarm.KELLY1996.fkine(thetas) - entry["goal"], axis=-1)
        bonus = {"success": 10.0, "collision": -10.0, "joint_limit": -10.0, "timeout": 0.0}[info["outcome"]]
        expected = 10 * (distance[0] - distance[-1]) - 0.01 * len(rewards) + bonus
        assert rewards.sum() == pytest.approx(expected)


def test_actions_are_clipped_and_episodes_end_at_400_steps():
    env = ArmEnv()
    env.reset(seed=2)
    obs, _, _, _, info = env.step([1.0, -1.0, 0.0])
    np.testing.assert_allclose(info["theta"] - info["scenario"]["theta0"], [0.05, -0.05, 0.0])
    env.reset(seed=2)
    for step in range(1, 401):
        _, _, terminated, truncated, info = env.step(np.zeros(3))
        assert not terminated
        assert truncated == (step == 400)
    assert info["outcome"] == "timeout" and info["steps"] == 400
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(3))


def test_bad_scenario_options_are_input_errors():
    env = ArmEnv()
    good = {"id": 0, "theta0": [0.1, 0.2, 0.3], "obstacle": [1.5, 0.5], "goal": [0.0, 1.5]}
    env.reset(options={"scenario": good})
    for bad, message in (
        ({**good, "theta0": [0.1, 0.2]}, "theta0"),
        ({**good, "goal": [float("nan"), 0.0]}, "finite"),
        ({**good, "obstacle": [9.0, 0.0]}, "reach"),
        ({k: v for k, v in good.items() if k != "id"}, "missing"),
    ):
        with pytest.raises(InputError, match=message):
            env.reset(options={"scenario": bad})
    with pytest.raises(InputError, match="unknown"):
        env.reset(options={"scenarios": [good]})
    env.reset(seed=0)
    with pytest.raises(InputError, match="finite"):
        env.step([np.nan, 0.0, 0.0])


@pytest.mark.parametrize("env_id", nfarm.ENV_IDS.values())
def test_native_vector_env_gives_the_sync_vector_envs_episodes(env_id):
    native = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    sync = gym.make_vec(env_id, num_envs=3, vectorization_mode="sync")
    assert type(native.unwrapped).__name__ == "ArmVectorEnv"
    a, info_a = native.reset(seed=7)
    b, info_b = sync.reset(seed=7)
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    drift = np.array([[0.05, 0.05, 0.05], [-0.05, 0.0, 0.0], [0.0, 0.05, -0.05]])  # ends some runs early
    ended = 0
    for _ in range(450):
        actions = rng.uniform(-0.05, 0.05, (3, 3)) * 0.5 + 0.5 * drift
        out_a, out_b = native.step(actions), sync.step(actions)
        for x, y in zip(out_a[:4], out_b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        for key in ("outcome", "is_success", "theta", "steps"):
            np.testing.assert_array_equal(out_a[4][key], out_b[4][key])
        ended += int(np.sum(out_a[2] | out_a[3]))
    assert ended >= 4  # episodes ended and restarted, in the same way in both


def test_render_draws_the_run_so_far():
    env = ArmEnv(render_mode="rgb_array")
    env.reset(seed=1)
    first = env.render()
    for _ in range(10):
        env.step([0.05, 0.0, 0.0])
    later = env.render()
    assert first.shape == later.shape and first.shape[2] == 3 and first.dtype == np.uint8
    assert np.mean(first != later) > 0.001  # the arm moved and left a trail


def test_stable_baselines3_trains_on_it(tmp_path, monkeypatch):
    sb3 = pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))  # its logger would make a folder in /tmp
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.env_util import make_vec_env

    sb3_check_env(ArmEnv(), warn=False)
    env = make_vec_env(nfarm.ENV_ID, n_envs=2, seed=0)
    agent = sb3.PPO("MlpPolicy", env, n_steps=256, batch_size=128, n_epochs=2, seed=0, device="cpu")
    agent.learn(total_timesteps=2048)
    action, _ = agent.predict(env.reset(), deterministic=True)
    assert action.shape == (2, 3) and np.all(np.abs(action) <= 0.05)


def test_render_draws_every_obstacle_of_clutter_where_it_stands():
    env = ArmEnv(render_mode="rgb_array", task="kelly1996-clutter")
    entry = {"id": 0, "theta0": [1.0, 0.0, 0.0], "goal": [0.5, 1.0], "obstacles": [[1.5, 0.5], [-1.5, 0.5]]}
    env.reset(options={"scenario": entry})
    both = env.render()
    env.reset(options={"scenario": {**entry, "obstacles": [[1.5, 0.5], [1.5, 1.5]]}})
    assert np.mean(both != env.render()) > 0.001  # the second disk is drawn where it stands
