import numpy as np
from contract import judge_file

from nfarm.control.controllers import Greedy, PotentialField
from nfarm.running.rollout import load_trajectories, rollout, save_trajectories
from nfarm.world.scenarios import Scenarios, sample_scenarios
from nfarm.world.task import COLLISION, JOINT_LIMIT, SUCCESS, TIMEOUT


class Constant:
    """Always the same command: drives runs into each outcome on constructed scenarios."""

    def __init__(self, action):
        self.name = "constant"
        self.action = np.asarray(action, float)

    def act(self, obs):
        return np.tile(self.action, (len(obs), 1))


def scenario(theta0, obstacle, goal):
    return Scenarios(np.arange(1), np.array([theta0], float), np.array([obstacle], float), np.array([goal], float))


def test_each_outcome_on_constructed_runs():
    far = [0.0, -2.2]  # below the base, out of the way of a stretched arm
    # theta1 rises from 0.02 by 0.05 per step until it passes pi: joint_limit
    runs = rollout(Constant([0.05, 0, 0]), scenario([0.02, 0.0, 0.0], far, [0.0, -1.0]))
    assert runs.outcome[0] == JOINT_LIMIT and runs.thetas[0][-1][0] > np.pi
    # a stretched arm sweeping into an obstacle at angle 0.5 rad: collision
    runs = rollout(Constant([0.05, 0, 0]), scenario([0.0, 0.0, 0.0], [1.8 * np.cos(0.5), 1.8 * np.sin(0.5)], far))
    assert runs.outcome[0] == COLLISION
    # sweeping onto a goal on the circle of radius 2.4: success after 20 steps
    runs = rollout(Constant([0.05, 0, 0]), scenario([0.0, 0.0, 0.0], far, [2.4 * np.cos(1.0), 2.4 * np.sin(1.0)]))
    assert runs.outcome[0] == SUCCESS and len(runs.thetas[0]) == 21
    # standing still: timeout after 400 steps
    runs = rollout(Constant([0, 0, 0]), scenario([1.0, 0.0, 0.0], far, [0.0, 0.5]))
    assert runs.outcome[0] == TIMEOUT and len(runs.thetas[0]) == 401


def test_rollout_clips_commands_to_the_step_bound():
    runs = rollout(Constant([1.0, -1.0, 0.0]), scenario([1.0, 0.0, 0.0], [-2.0, 0.3], [0.0, 0.5]))
    steps = np.abs(np.diff(runs.thetas[0], axis=0))
    assert steps.max() <= 0.05


def test_batch_equals_single_and_file_round_trip(tmp_path, rng):
    sc = sample_scenarios(30, rng=rng)
    batch = rollout(PotentialField(), sc)
    for k in (0, 11, 29):
        single = rollout(PotentialField(), sc[k])
        np.testing.assert_array_equal(single.thetas[0], batch.thetas[k])
    chunked = rollout(PotentialField(), sc, chunk_size=7)
    assert all(np.array_equal(a, b) for a, b in zip(chunked.thetas, batch.thetas, strict=True))
    path = tmp_path / "runs.json"
    save_trajectories(path, batch)
    back = load_trajectories(path)
    assert back.policy == "field"
    for a, b in zip(back.thetas, batch.thetas, strict=True):
        np.testing.assert_array_equal(a, b)  # floats keep full precision


def test_baselines_obey_the_rules(rng):
    sc = sample_scenarios(60, rng=rng)
    for policy in (Greedy(), PotentialField()):
        runs = rollout(policy, sc)
        judge_file(sc.to_json(), runs.to_json())
        assert runs.counts()["joint_limit"] == 0  # they stop at the limits
        assert runs.counts()["success"] > 30


def test_streamed_trajectory_file_is_the_same_file(tmp_path, rng):
    import json

    from nfarm.running.rollout import rollout_chunks

    sc = sample_scenarios(9, rng=rng)
    whole = rollout(PotentialField(), sc)
    save_trajectories(tmp_path / "whole.json", whole)
    counts = save_trajectories(
        tmp_path / "streamed.json", rollout_chunks(PotentialField(), sc, chunk_size=4), policy="field"
    )
    assert (tmp_path / "streamed.json").read_bytes() == (tmp_path / "whole.json").read_bytes()
    assert (tmp_path / "whole.json").read_text() == json.dumps(whole.to_json()) + "\n"
    assert counts == whole.counts()
    save_trajectories(tmp_path / "none.json", rollout_chunks(PotentialField(), sc[:0]), policy="field")
    assert json.loads((tmp_path / "none.json").read_text()) == {"task": "kelly1996", "policy": "field", "runs": []}
