import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """The expert's verdict cache lives in each test's own folder."""
    monkeypatch.setenv("NFARM_CACHE", str(tmp_path / "cache"))
