"""ONNX export: ONNX Runtime's output equals ``act`` (heuristics included) to 1e-5."""

import json

import numpy as np
import onnx
import onnxruntime
import pytest

from nfarm.demos import Demonstrations
from nfarm.export import export_onnx, random_observations
from nfarm.fuzzy import preset
from nfarm.heuristics import HEURISTICS, LAYERS
from nfarm.train import TrainSettings, fit


def run_onnx(path, obs):
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {"obs": obs})[0]


@pytest.fixture(scope="module")
def plain_models():
    rng = np.random.default_rng(3)
    obs = rng.uniform(-2, 2, (200, 7))
    actions = rng.uniform(-0.05, 0.05, (200, 3))
    demos = Demonstrations(obs, actions, np.arange(200) // 20)
    return {name: fit(preset(name), demos, TrainSettings(epochs=20))[0] for name in ("fnn2", "mlp")}


def test_onnx_matches_act_with_every_heuristic(tiny_model, tmp_path):
    path = export_onnx(tiny_model, tmp_path / "tiny.onnx")
    obs = random_observations(3000, rng=np.random.default_rng(0))
    expected = tiny_model.act(obs)
    # the heuristics do change many of these commands, so the test covers them
    assert np.mean(np.any(np.abs(expected - tiny_model.raw_act(obs)) > 1e-6, axis=1)) > 0.2
    np.testing.assert_allclose(run_onnx(path, obs), expected, rtol=0, atol=1e-5)
    np.testing.assert_allclose(run_onnx(path, obs[:1]), expected[:1], rtol=0, atol=1e-5)  # any batch size
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    # the graph holds the stateless layers; escape, which remembers each run, cannot be in it
    assert meta["heuristics"] == ",".join(LAYERS) and json.loads(meta["card"]) == tiny_model.card


@pytest.mark.parametrize("name", ["fnn2", "mlp"])
def test_onnx_matches_act_without_heuristics(plain_models, name, tmp_path):
    model = plain_models[name]
    path = export_onnx(model, tmp_path / f"{name}.onnx")
    obs = random_observations(1000, rng=np.random.default_rng(1))
    out = run_onnx(path, obs)
    assert out.shape == (1000, 3) and out.dtype == np.float64
    np.testing.assert_allclose(out, model.act(obs), rtol=0, atol=1e-5)


def test_onnx_matches_act_for_a_committee(plain_models, tmp_path):
    from nfarm.network import committee

    rng = np.random.default_rng(5)
    other = plain_models["fnn2"].with_(w2=plain_models["fnn2"].w2 + rng.normal(0, 0.5, plain_models["fnn2"].w2.shape))
    model = committee([plain_models["fnn2"], other]).with_(heuristics=HEURISTICS)
    path = export_onnx(model, tmp_path / "committee.onnx")
    obs = random_observations(1000, rng=np.random.default_rng(2))
    np.testing.assert_allclose(run_onnx(path, obs), model.act(obs), rtol=0, atol=1e-5)


def test_onnx_matches_act_for_a_committee_of_deep_rule_bases(tmp_path):
    import dataclasses

    rng = np.random.default_rng(6)
    obs = rng.uniform(-2, 2, (200, 7))
    demos = Demonstrations(obs, rng.uniform(-0.05, 0.05, (200, 3)), np.arange(200) // 20)
    spec = dataclasses.replace(preset("fnn2"), layers=3, members=2)
    model = fit(spec, demos, TrainSettings(epochs=5))[0].with_(heuristics=HEURISTICS)
    assert model.wh.shape == (2, 2 * spec.hidden, 2 * spec.hidden)
    path = export_onnx(model, tmp_path / "deep.onnx")
    obs = random_observations(1000, rng=np.random.default_rng(2))
    np.testing.assert_allclose(run_onnx(path, obs), model.act(obs), rtol=0, atol=1e-5)
