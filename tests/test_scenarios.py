import json

import numpy as np
import pytest

from nfarm.errors import InputError
from nfarm.world.scenarios import load_scenarios, sample_scenarios, save_scenarios
from nfarm.world.task import KELLY1996 as T


def test_sampler_obeys_task_md(rng):
    sc = sample_scenarios(300, rng=rng)
    rho_o = np.linalg.norm(sc.obstacle, axis=1)
    rho_g = np.linalg.norm(sc.goal, axis=1)
    assert np.all((rho_o >= 1.25) & (rho_o <= 2.2)) and np.all(sc.obstacle[:, 1] >= 0)
    assert np.all((rho_g >= 0.4) & (rho_g <= 2.3)) and np.all(sc.goal[:, 1] >= 0)
    assert np.all(np.linalg.norm(sc.goal - sc.obstacle, axis=1) >= 0.35)
    assert np.all(T.within_limits(sc.theta0))
    assert not np.any(T.touches(sc.theta0, sc.obstacle))
    assert np.all(np.linalg.norm(T.fkine(sc.theta0) - sc.goal, axis=1) >= 0.3)
    # uniform by area: about (1.7^2 - 1.25^2) / (2.2^2 - 1.25^2) of obstacles lie inside radius 1.7
    inside = np.mean(rho_o < 1.7)
    assert abs(inside - (1.7**2 - 1.25**2) / (2.2**2 - 1.25**2)) < 0.1


def test_same_seed_same_scenarios():
    a = sample_scenarios(20, rng=np.random.default_rng(3))
    b = sample_scenarios(20, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a.theta0, b.theta0)
    np.testing.assert_array_equal(a.goal, b.goal)


def test_file_round_trip_keeps_full_precision(tmp_path, rng):
    sc = sample_scenarios(5, rng=rng)
    path = tmp_path / "s.json"
    save_scenarios(path, sc)
    data = json.loads(path.read_text())
    assert data["task"] == "kelly1996" and data["scenarios"][0]["id"] == 0
    back = load_scenarios(path)
    np.testing.assert_array_equal(back.theta0, sc.theta0)
    np.testing.assert_array_equal(back.obstacle, sc.obstacle)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "empty"),
        ("{not json", "invalid JSON"),
        ('{"task": "other", "scenarios": []}', "'task' must be"),
        ('{"task": "kelly1996"}', r"missing key\(s\) \['scenarios'\]"),
        (
            '{"task": "kelly1996", "scenarios": [{"id": 0, "theta0": [0, 0], "obstacle": [1, 1], "goal": [1, 0]}]}',
            "theta0",
        ),
        (
            '{"task": "kelly1996", "scenarios": [{"id": 0, "theta0": [0, 0, NaN], "obstacle": [1, 1], "goal": [1, 0]}]}',
            "NaN",
        ),
        (
            '{"task": "kelly1996", "scenarios": [{"id": 0, "theta0": [0, 0, 9], "obstacle": [1, 1], "goal": [1, 0]}]}',
            "outside the joint limits",
        ),
        ('{"task": "kelly1996", "scenarios": [{"id": 0, "theta0": [0, 0, 0], "goal": [1, 0]}]}', "missing"),
        (
            '{"task": "kelly1996", "scenarios": [{"id": 0, "theta0": [0, 0, 0], "obstacle": [1, "x"], "goal": [1, 0]}]}',
            "numbers",
        ),
        ("[" * 100000 + "]" * 100000, "nested"),
    ],
)
def test_bad_scenario_files_name_the_problem(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as info:
        load_scenarios(path)
    assert str(path) in str(info.value)


def test_non_utf8_and_missing_files(tmp_path):
    path = tmp_path / "bin.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="UTF-8"):
        load_scenarios(path)
    with pytest.raises(InputError, match="no such file"):
        load_scenarios(tmp_path / "missing.json")
