import numpy as np
import pytest

from nfarm.control.fuzzy import PRESETS, FuzzySpec, centroid, concentrated_centres, preset, triangular, uniform_centres
from nfarm.errors import InputError


def test_presets_match_the_paper():
    expected = {
        "fnn1": (3, 35, False),
        "fnn2": (7, 65, False),
        "fnn3": (7, 65, True),
        "fnn4": (11, 85, False),
        "fnn5": (11, 85, True),
        "fnn6": (15, 100, False),
        "fnn7": (15, 100, True),
    }
    for name, (sets, hidden, concentrated) in expected.items():
        spec = preset(name)
        assert (spec.n_sets, spec.hidden, spec.concentrated) == (sets, hidden, concentrated)
    assert preset("mlp").n_sets == 0 and not preset("mlp").fuzzy
    with pytest.raises(InputError, match="unknown preset"):
        preset("fnn9")


def test_breakpoints():
    np.testing.assert_allclose(uniform_centres(3), [0, 0.5, 1])
    np.testing.assert_allclose(concentrated_centres(7), [0, 5 / 18, 4 / 9, 0.5, 5 / 9, 13 / 18, 1])
    c = concentrated_centres(15)
    gaps = np.diff(c)
    assert np.all(gaps[:7] > 0) and np.all(np.diff(gaps[:7]) < 0)  # packed toward the middle
    spec = PRESETS["fnn7"]
    np.testing.assert_allclose(spec.input_centres()[0], uniform_centres(15))  # joint angles stay uniform
    np.testing.assert_allclose(spec.input_centres()[3], c)  # relative positions are concentrated


@pytest.mark.parametrize("name", [n for n in PRESETS if n != "mlp"])
def test_partition_of_unity_and_centroid_inverse(name, rng):
    spec = PRESETS[name]
    centres = spec.input_centres()
    x = rng.uniform(0, 1, size=(500, 7))
    mu = triangular(x, centres)
    assert mu.shape == (500, 7, spec.n_sets)
    np.testing.assert_allclose(mu.sum(-1), 1.0)
    assert np.all((mu >= 0) & (mu <= 1))
    assert np.all((mu > 0).sum(-1) <= 2)  # at most two neighbouring sets fire
    np.testing.assert_allclose(centroid(mu, centres), x, atol=1e-12)


def test_memberships_hand_worked():
    centres = np.array([[0.0, 0.5, 1.0]])
    np.testing.assert_allclose(triangular(np.array([[0.25]]), centres), [[[0.5, 0.5, 0.0]]])
    np.testing.assert_allclose(triangular(np.array([[0.5]]), centres), [[[0.0, 1.0, 0.0]]])
    np.testing.assert_allclose(triangular(np.array([[1.7]]), centres), [[[0.0, 0.0, 1.0]]])  # shoulder
    np.testing.assert_allclose(centroid(np.array([[[1.0, 0.0, 1.0]]]), centres), [[0.5]])
    np.testing.assert_allclose(centroid(np.zeros((1, 1, 3)), centres), [[0.5]])


def test_spec_validation():
    with pytest.raises(InputError):
        FuzzySpec("x", 1, 10)


def test_local_centroid_follows_the_stronger_of_two_peaks():
    from nfarm.control.fuzzy import local_centroid

    centres = np.array([uniform_centres(7)])
    mu = np.array([[[0.9, 0.3, 0.0, 0.0, 0.0, 0.2, 0.8]]])  # two strategies: far left and far right
    assert centroid(mu, centres)[0, 0] == pytest.approx(0.5, abs=0.05)  # the plain centroid lands between
    assert local_centroid(mu, centres)[0, 0] == pytest.approx(0.3 / 1.2 / 6)
    x = np.random.default_rng(0).uniform(0, 1, (200, 1))
    np.testing.assert_allclose(local_centroid(triangular(x, centres), centres), x, atol=1e-12)
