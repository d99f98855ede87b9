import dataclasses

import numpy as np
import pytest

from nfarm.control.heuristics import HEURISTICS


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """The expert's verdict cache lives in each test's own folder."""
    monkeypatch.setenv("NFARM_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="session")
def tiny_model():
    """A small trained controller with every heuristic, learned-looking input sets and the local centroid."""
    from nfarm.control.fuzzy import FuzzySpec
    from nfarm.learning.demos import Demonstrations
    from nfarm.learning.train import TrainSettings, train_preset

    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.uniform([0, -2, -2], [3, 2, 2], (300, 3)), rng.uniform(-2, 2, (300, 4))], axis=1)
    actions = 0.05 * np.tanh(np.stack([obs[:, 5], obs[:, 6], obs[:, 5] - obs[:, 6]], axis=1))
    spec = FuzzySpec("tiny", 5, 16, concentrated=True, defuzzifier="local")
    model, _ = train_preset(spec, Demonstrations(obs, actions, np.arange(300) // 30), TrainSettings(epochs=40, seed=1))
    centres = np.tile([0.0, 0.2, 0.45, 0.7, 1.0], (7, 1))
    return model.with_(heuristics=HEURISTICS, network=dataclasses.replace(model.network, input_centres=centres))
