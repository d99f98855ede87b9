import dataclasses
import pickle

import numpy as np
import pytest

from nfarm.control.fuzzy import preset
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.errors import InputError
from nfarm.learning.demos import Demonstrations
from nfarm.learning.train import TrainSettings, train_preset
from nfarm.world.task import KELLY1996


@pytest.fixture(scope="module")
def demos():
    """A small synthetic dataset: move toward the goal, a smooth function of the inputs."""
    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.uniform([0, -2, -2], [3, 2, 2], (400, 3)), rng.uniform(-2, 2, (400, 4))], axis=1)
    actions = 0.05 * np.tanh(np.stack([obs[:, 5], obs[:, 6], obs[:, 5] - obs[:, 6]], axis=1))
    return Demonstrations(obs, actions, np.arange(400) // 40)


@pytest.mark.parametrize("name", ["fnn1", "fnn7", "mlp"])
def test_training_lowers_the_error(demos, name):
    model, report = train_preset(preset(name), demos, TrainSettings(epochs=150, lr=0.01))
    assert report.rms_history.shape == (150,)
    assert report.final_rms < 0.6 * report.rms_history[0]
    assert model.card["final_rms"] == pytest.approx(report.final_rms)


def test_same_seed_same_weights(demos):
    a, _ = train_preset(preset("fnn2"), demos, TrainSettings(epochs=20, seed=4))
    b, _ = train_preset(preset("fnn2"), demos, TrainSettings(epochs=20, seed=4))
    c, _ = train_preset(preset("fnn2"), demos, TrainSettings(epochs=20, seed=5))
    np.testing.assert_array_equal(a.network.w1, b.network.w1)
    assert not np.array_equal(a.network.w1, c.network.w1)


def test_act_is_bounded_and_matches_the_torch_model(demos):
    import torch

    model, _ = train_preset(preset("fnn3"), demos, TrainSettings(epochs=30))
    obs = demos.obs[:64]
    action = model.act(obs)
    assert action.shape == (64, 3) and np.all(np.abs(action) <= 0.05)
    from nfarm.control.network import decode_outputs, encode_inputs

    with torch.no_grad():
        y = model.network.module()(torch.from_numpy(encode_inputs(model.spec, obs))).numpy()
    np.testing.assert_allclose(action, decode_outputs(model.spec, y), rtol=0, atol=1e-6)  # float32 rule bases
    np.testing.assert_allclose(model.act(obs[3]), action[3:4], rtol=0, atol=1e-6)  # a row is a batch of one


def test_act_rejects_bad_observations(demos):
    model, _ = train_preset(preset("fnn1"), demos, TrainSettings(epochs=2))
    with pytest.raises(InputError, match="shape"):
        model.act(np.zeros((4, 6)))
    with pytest.raises(InputError, match="finite"):
        model.act(np.full((2, 7), np.nan))


def test_save_load_round_trip(tmp_path, demos):
    model, _ = train_preset(preset("fnn5"), demos, TrainSettings(epochs=5))
    path = tmp_path / "m.npz"
    model.save(path)
    back = NeuroFuzzyController.load(path)
    assert back.spec == model.spec and back.card["preset"] == "fnn5"
    np.testing.assert_array_equal(back.act(demos.obs), model.act(demos.obs))


class Payload:
    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(MARKER),))


MARKER = ""


def test_pickled_model_is_refused_and_never_runs(tmp_path):
    global MARKER
    MARKER = str(tmp_path / "payload-ran")
    path = tmp_path / "evil.npz"
    np.savez(
        path,
        w1=np.array([Payload()], dtype=object),
        b1=np.zeros(1),
        w2=np.zeros(1),
        b2=np.zeros(1),
        meta=np.zeros(1, np.uint8),
    )
    raw = tmp_path / "evil.pkl"
    raw.write_bytes(pickle.dumps(Payload()))
    for bad in (path, raw):
        with pytest.raises(InputError):
            NeuroFuzzyController.load(bad)
    assert not (tmp_path / "payload-ran").exists()


@pytest.mark.parametrize("content", [b"", b"garbage", b"PK\x03\x04truncated"])
def test_corrupt_model_files(tmp_path, content):
    path = tmp_path / "m.npz"
    path.write_bytes(content)
    with pytest.raises(InputError, match="not an nfarm model"):
        NeuroFuzzyController.load(path)


def test_model_with_wrong_shapes(tmp_path, demos):
    model, _ = train_preset(preset("fnn1"), demos, TrainSettings(epochs=2))
    bad = model.with_(network=dataclasses.replace(model.network, w1=model.network.w1[:, :5]))
    bad.save(tmp_path / "m.npz")
    with pytest.raises(InputError, match="shape"):
        NeuroFuzzyController.load(tmp_path / "m.npz")


def test_a_committee_trains_apart_saves_and_loads(tmp_path, demos):
    spec = dataclasses.replace(preset("fnn3"), members=2)
    model, report = train_preset(spec, demos, TrainSettings(epochs=30, seed=3))
    first, _ = train_preset(preset("fnn3"), demos, TrainSettings(epochs=30, seed=3))
    second, _ = train_preset(preset("fnn3"), demos, TrainSettings(epochs=30, seed=4))
    network = model.network
    np.testing.assert_array_equal(network.member(0).w1, first.network.w1)  # member i has seed + i
    np.testing.assert_array_equal(network.member(1).w2, second.network.w2)
    mean = (first.network.memberships(demos.obs, KELLY1996) + second.network.memberships(demos.obs, KELLY1996)) / 2
    np.testing.assert_allclose(network.memberships(demos.obs, KELLY1996), mean, rtol=1e-12)
    assert report.rms_history.shape == (30,) and report.final_rms < report.rms_history[0]
    model.save(tmp_path / "c.npz")
    back = NeuroFuzzyController.load(tmp_path / "c.npz")
    assert back.spec == spec
    np.testing.assert_array_equal(back.act(demos.obs), model.act(demos.obs))
    with pytest.raises(ValueError, match="one by one"):
        train_preset(spec, demos, TrainSettings(epochs=1), init=model)
    crossed = network.w2.copy()
    crossed[0, -1] = 0.5  # member 1's hidden node feeding member 0's output
    model.with_(network=dataclasses.replace(network, w2=crossed)).save(tmp_path / "x.npz")
    with pytest.raises(InputError, match="committee member"):
        NeuroFuzzyController.load(tmp_path / "x.npz")


def test_dataset_round_trip_and_bad_files(tmp_path, demos):
    demos.save(tmp_path / "d.npz")
    back = Demonstrations.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(back.obs, demos.obs)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not an nfarm dataset"):
        Demonstrations.load(tmp_path / "bad.npz")
    np.savez(
        tmp_path / "nan.npz",
        obs=np.full((2, 7), np.nan),
        actions=np.zeros((2, 3)),
        episode=np.zeros(2, int),
        meta=np.frombuffer(b'{"format": "nfarm-demos-1"}', np.uint8),
    )
    with pytest.raises(InputError, match="NaN"):
        Demonstrations.load(tmp_path / "nan.npz")


def test_a_deep_rule_base_trains_saves_and_loads(tmp_path, demos):
    spec = dataclasses.replace(preset("fnn3"), layers=2, members=2)
    model, report = train_preset(spec, demos, TrainSettings(epochs=30, seed=3))
    network = model.network
    assert network.wh.shape == (1, 2 * spec.hidden, 2 * spec.hidden) and network.bh.shape == (1, 2 * spec.hidden)
    assert report.final_rms < report.rms_history[0]
    np.testing.assert_allclose(model.act(demos.obs), model.numpy_act(demos.obs), rtol=0, atol=1e-6)  # float32
    model.save(tmp_path / "d.npz")
    back = NeuroFuzzyController.load(tmp_path / "d.npz")
    assert back.spec == spec
    np.testing.assert_array_equal(back.network.wh, network.wh)
    np.testing.assert_array_equal(back.act(demos.obs), model.act(demos.obs))
    crossed = network.wh.copy()
    crossed[0, 0, -1] = 0.5  # member 1's first layer feeding member 0's second
    model.with_(network=dataclasses.replace(network, wh=crossed)).save(tmp_path / "x.npz")
    with pytest.raises(InputError, match="wh links"):
        NeuroFuzzyController.load(tmp_path / "x.npz")
    model.with_(network=dataclasses.replace(network, wh=network.wh[:, :, :5])).save(tmp_path / "s.npz")
    with pytest.raises(InputError, match="weight wh has shape"):
        NeuroFuzzyController.load(tmp_path / "s.npz")


def test_a_model_file_from_before_deep_rule_bases_loads(tmp_path, demos):
    """Files written before ``layers`` existed have no wh, bh or spec.layers: a one-layer rule base."""
    from nfarm.world.files import read_npz, write_npz

    model, _ = train_preset(preset("fnn1"), demos, TrainSettings(epochs=2))
    model.save(tmp_path / "new.npz")
    arrays, meta = read_npz(tmp_path / "new.npz", "model")
    del arrays["wh"], arrays["bh"], meta["spec"]["layers"]
    write_npz(tmp_path / "old.npz", arrays, meta)
    old = NeuroFuzzyController.load(tmp_path / "old.npz")
    assert old.spec == model.spec and old.network.wh.shape == (0, model.spec.hidden, model.spec.hidden)
    np.testing.assert_array_equal(old.act(demos.obs), model.act(demos.obs))
