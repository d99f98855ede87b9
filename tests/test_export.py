"""ONNX export: ONNX Runtime's output equals ``act`` (heuristics included) to 1e-5."""

import dataclasses
import functools
import json

import numpy as np
import onnx
import onnxruntime
import pytest

from nfarm.control.export import export_onnx, random_memories, random_observations
from nfarm.control.fuzzy import preset
from nfarm.control.heuristics import HEURISTICS, LAYERS
from nfarm.learning.demos import Demonstrations
from nfarm.learning.train import TrainSettings, train_preset
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996 as T
from nfarm.world.task import RUNNING, TIMEOUT


@functools.cache
def session_of(path):
    return onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def run_onnx(path, obs, memory=None):
    """dtheta, or with escape's memory (dtheta, next_memory)."""
    session = session_of(path)
    if memory is None:
        return session.run(None, {"obs": obs})[0]
    return tuple(session.run(["dtheta", "next_memory"], {"obs": obs, "memory": memory}))


def assert_matches_act_with_memory(path, model, obs, rng):
    """ONNX Runtime equals act_with_memory, memories included, for every driver; a fresh run's
    first decision is act's."""
    memory = random_memories(len(obs), len(model.drivers), rng=rng)
    dtheta, after = run_onnx(path, obs, memory)
    expected, expected_after = model.act_with_memory(obs, memory)
    assert set(expected_after[:, 2]) == set(range(len(model.drivers)))  # every driver acted
    np.testing.assert_allclose(dtheta, expected, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(after[:, 1:], expected_after[:, 1:])
    np.testing.assert_allclose(after[:, 0], expected_after[:, 0], rtol=1e-12)
    fresh, _ = run_onnx(path, obs, model.start_runs(len(obs)))
    np.testing.assert_allclose(fresh, model.act(obs), rtol=0, atol=1e-5)
    assert_each_row_alone_matches(path, obs[:60], expected, memory, expected_after)


def assert_each_row_alone_matches(path, obs, expected, memory=None, expected_after=None):
    """Each row decided alone (batch 1: the graph skips the layers no row calls for) equals the batch's
    ``expected``; with escape's ``memory``, the memory after it equals ``expected_after`` too."""
    for i in range(len(obs)):
        row = slice(i, i + 1)
        if memory is None:
            alone = run_onnx(path, obs[row])
        else:
            alone, after = run_onnx(path, obs[row], memory[row])
            np.testing.assert_array_equal(after[:, 1:], expected_after[row, 1:])
        np.testing.assert_allclose(alone, expected[row], rtol=0, atol=1e-5)


@pytest.fixture(scope="module")
def plain_models():
    rng = np.random.default_rng(3)
    obs = rng.uniform(-2, 2, (200, 7))
    actions = rng.uniform(-0.05, 0.05, (200, 3))
    demos = Demonstrations(obs, actions, np.arange(200) // 20)
    return {name: train_preset(preset(name), demos, TrainSettings(epochs=20))[0] for name in ("fnn2", "mlp")}


def test_onnx_matches_act_with_every_heuristic(tiny_model, tmp_path):
    path = export_onnx(tiny_model.with_(heuristics=LAYERS), tmp_path / "tiny.onnx")
    obs = random_observations(3000, rng=np.random.default_rng(0))
    expected = tiny_model.act(obs)
    # the heuristics do change many of these commands, so the test covers them
    assert np.mean(np.any(np.abs(expected - tiny_model.raw_act(obs)) > 1e-6, axis=1)) > 0.2
    np.testing.assert_allclose(run_onnx(path, obs), expected, rtol=0, atol=1e-5)
    # any batch size, over rows some of whose commands the layers change and some not
    changed = np.any(np.abs(expected[:60] - tiny_model.raw_act(obs[:60])) > 1e-6, axis=1)
    assert changed.any() and not changed.all()
    assert_each_row_alone_matches(path, obs[:60], expected)
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["heuristics"] == ",".join(LAYERS) and json.loads(meta["card"]) == tiny_model.card
    assert "memory" not in meta


def test_onnx_keeps_the_models_own_margin(tiny_model, tmp_path):
    model = tiny_model.with_(heuristics=LAYERS, margin=0.06)
    path = export_onnx(model, tmp_path / "wide.onnx")
    obs = random_observations(3000, rng=np.random.default_rng(1))
    expected = model.act(obs)
    assert np.any(np.abs(expected - tiny_model.with_(heuristics=LAYERS).act(obs)) > 1e-6)
    np.testing.assert_allclose(run_onnx(path, obs), expected, rtol=0, atol=1e-5)
    assert {p.key: p.value for p in onnx.load(str(path)).metadata_props}["margin"] == "0.06"


def test_onnx_with_escape_carries_the_memory_and_runs_as_nfarm_does(tiny_model, tmp_path):
    path = export_onnx(tiny_model, tmp_path / "tiny.onnx")
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["heuristics"] == ",".join(HEURISTICS) and "best, since, driver" in meta["memory"]
    assert_matches_act_with_memory(
        path, tiny_model, random_observations(2000, rng=np.random.default_rng(0)), np.random.default_rng(1)
    )
    # a closed loop through ONNX Runtime: the runs nfarm rollout makes
    sc = sample_scenarios(8, rng=np.random.default_rng(4))
    runs = rollout(tiny_model, sc)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    theta, memory, outcome = sc.theta0.copy(), tiny_model.start_runs(len(sc)), np.full(len(sc), RUNNING)
    paths = [[t.copy()] for t in theta]
    for _ in range(T.max_steps):
        going = np.flatnonzero(outcome == RUNNING)
        if not len(going):
            break
        obs = T.observe(theta[going], sc.obstacle[going], sc.goal[going])
        dtheta, memory[going] = session.run(["dtheta", "next_memory"], {"obs": obs, "memory": memory[going]})
        theta[going] += dtheta
        outcome[going] = T.judge(theta[going], sc.obstacle[going], sc.goal[going])
        for k in going:
            paths[k].append(theta[k].copy())
    np.testing.assert_array_equal(np.where(outcome == RUNNING, TIMEOUT, outcome), runs.outcome)
    assert memory[:, 2].max() > 0  # escape handed some run over
    for k in range(len(sc)):
        np.testing.assert_allclose(np.array(paths[k]), runs.thetas[k], rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", ["fnn2", "mlp"])
def test_onnx_matches_act_without_heuristics(plain_models, name, tmp_path):
    model = plain_models[name]
    path = export_onnx(model, tmp_path / f"{name}.onnx")
    obs = random_observations(1000, rng=np.random.default_rng(1))
    out = run_onnx(path, obs)
    assert out.shape == (1000, 3) and out.dtype == np.float64
    np.testing.assert_allclose(out, model.act(obs), rtol=0, atol=1e-5)


def test_onnx_matches_act_for_a_committee(plain_models, tmp_path):
    from nfarm.control.network import committee

    rng = np.random.default_rng(5)
    plain = plain_models["fnn2"]
    other = dataclasses.replace(plain.network, w2=plain.network.w2 + rng.normal(0, 0.5, plain.network.w2.shape))
    model = plain.with_(network=committee([plain.network, other]), heuristics=HEURISTICS)
    path = export_onnx(model, tmp_path / "committee.onnx")
    assert_matches_act_with_memory(path, model, random_observations(1000, rng=np.random.default_rng(2)), rng)


def test_onnx_matches_act_for_a_committee_of_deep_rule_bases(tmp_path):
    rng = np.random.default_rng(6)
    obs = rng.uniform(-2, 2, (200, 7))
    demos = Demonstrations(obs, rng.uniform(-0.05, 0.05, (200, 3)), np.arange(200) // 20)
    spec = dataclasses.replace(preset("fnn2"), layers=3, members=2)
    model = train_preset(spec, demos, TrainSettings(epochs=5))[0].with_(heuristics=HEURISTICS)
    assert model.network.wh.shape == (2, 2 * spec.hidden, 2 * spec.hidden)
    path = export_onnx(model, tmp_path / "deep.onnx")
    assert_matches_act_with_memory(path, model, random_observations(1000, rng=np.random.default_rng(2)), rng)


def test_a_model_that_filters_its_sensors_exports_its_controller_and_says_so(tiny_model, tmp_path):
    from nfarm.control.export import check_onnx

    model = tiny_model.with_(heuristics=HEURISTICS, sensor_filter=True)
    path = export_onnx(model, tmp_path / "filtering.onnx")
    assert check_onnx(model, path, 200) < 1e-5
    assert "not in this graph" in {p.key: p.value for p in onnx.load(str(path)).metadata_props}["sensor_filter"]
