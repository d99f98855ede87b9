"""The teachers behind the demonstrations (issue 20, item 3): key presses, hesitation, `reproduce --teacher`."""

import json

import numpy as np
import pytest

from nfarm.apps.cli import main
from nfarm.experiments.engine import checkpoint, teacher_demos
from nfarm.experiments.reproduce import ReproduceSettings, reproduce
from nfarm.learning.demos import make_demos, paper_scenarios, record_demos
from nfarm.learning.teachers import PAUSE, REPEAT, TEACHERS, Hesitant, Keyboard, key_press, make_teacher
from nfarm.running.rollout import rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996

STEP = KELLY1996.max_step
TINY = ["--seeds", "1", "--n", "3", "--samples", "30", "--epochs", "5", "--presets", "fnn1", "--workers", "1"]


def _one_key_or_none(moves: np.ndarray, step: float = STEP) -> None:
    """Every move is a pause (no joint moves) or one key: one joint, by exactly the step (an ulp of rounding)."""
    moved = np.abs(moves) > 1e-12
    assert np.all(moved.sum(axis=1) <= 1), "a key press moves one joint"
    assert np.allclose(np.abs(moves[moved]), step, rtol=0, atol=1e-12), "by exactly the key step"


def test_key_press_keeps_the_largest_joint_by_the_full_step_with_its_sign():
    moves = np.array([[0.01, -0.03, 0.02], [0.0, 0.0, 0.0], [0.05, 0.0, -0.049], [-1e-6, 0.0, 0.0]])
    np.testing.assert_array_equal(
        key_press(moves, 0.05), [[0, -0.05, 0], [0, 0, 0], [0.05, 0, 0], [-0.05, 0, 0]]
    )  # no move: no key
    _one_key_or_none(key_press(np.random.default_rng(0).normal(size=(200, 3)), 0.025), 0.025)


def test_keyboard_runs_move_one_joint_by_the_step_or_pause():
    scenarios = paper_scenarios(1, rng=np.random.default_rng(0))[:3]
    for name in ("keyboard", "keyboard-hesitant"):
        runs = rollout(make_teacher(name, seed=1), scenarios)
        assert runs.policy == name
        for thetas in runs.thetas:
            _one_key_or_none(np.diff(thetas, axis=0))
    with pytest.raises(ValueError):
        Keyboard(step=0.06)


def test_hesitant_is_seeded_per_run_whatever_the_chunks():
    scenarios = sample_scenarios(12, rng=np.random.default_rng(3))
    teacher = make_teacher("field-hesitant", seed=5)
    runs = rollout(teacher, scenarios)
    again = rollout(make_teacher("field-hesitant", seed=5), scenarios, chunk_size=5)
    other = rollout(make_teacher("field-hesitant", seed=6), scenarios)
    assert all(np.array_equal(a, b) for a, b in zip(runs.thetas, again.thetas, strict=True))
    assert not all(len(a) == len(b) and np.array_equal(a, b) for a, b in zip(runs.thetas, other.thetas, strict=True))

    first = record_demos(60, rng=np.random.default_rng(0), expert=make_teacher("field-hesitant", seed=2)).demos
    second = record_demos(60, rng=np.random.default_rng(0), expert=make_teacher("field-hesitant", seed=2)).demos
    np.testing.assert_array_equal(first.obs, second.obs)
    np.testing.assert_array_equal(first.actions, second.actions)


class _Constant:
    """A stand-in teacher: the same move from every state."""

    name, task = "constant", KELLY1996

    def act(self, obs):
        return np.tile([0.02, -0.01, 0.0], (len(obs), 1))


def test_hesitant_pauses_repeats_and_jitters_at_its_rates():
    hesitant = Hesitant(_Constant(), seed=0)
    obs = np.random.default_rng(1).uniform(0.5, 1.0, (4000, 7))
    memory = hesitant.start_runs(len(obs))
    first, memory = hesitant.act_with_memory(obs, memory)
    second, memory = hesitant.act_with_memory(obs, memory)
    paused = np.all(second == 0, axis=1)
    repeated = np.all(second == first, axis=1) & ~paused & ~np.all(first == 0, axis=1)
    assert abs(paused.mean() - PAUSE) < 0.02 and abs(repeated.mean() - REPEAT) < 0.02
    moved = second[~paused & ~repeated]
    assert 0.15 < np.std(moved[:, 0] / 0.02 - 1) < 0.25 and np.all(moved[:, 2] == 0)  # jitter scales the command
    keys = Hesitant(Keyboard(), seed=0)
    assert keys.jitter == 0 and keys.name == "keyboard-hesitant"  # a key press is not jittered


def test_the_teacher_path_gives_the_default_demonstrations_for_the_expert():
    demos = teacher_demos("expert", 40, 0, KELLY1996)
    default = make_demos(40, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(demos.obs, default.obs)
    np.testing.assert_array_equal(demos.actions, default.actions)
    assert demos.settings["teacher_outcomes"]["success"] >= demos.settings["runs"]


def test_reproduce_with_a_teacher_end_to_end(tmp_path, capsys):
    out = tmp_path / "keys"
    assert main(["reproduce", "--out", str(out), *TINY, "--teacher", "keyboard-hesitant", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["teacher"] == "keyboard-hesitant"
    assert summary["demos"]["teacher"] == "keyboard-hesitant"
    teacher = summary["teacher"]
    assert teacher["protocol"]["runs"] == sum(teacher["protocol"]["outcomes"].values()) > 0
    assert "keyboard-hesitant" in summary["baselines"] and (out / "trajectories" / "keyboard-hesitant.json").exists()
    report = (out / "REPORT.md").read_text()
    assert "## The teacher: keyboard-hesitant" in report
    assert "## The paper's findings, checked (teacher: keyboard-hesitant)" in report
    assert "successful runs of the teacher keyboard-hesitant" in report


def test_an_unknown_teacher_is_one_line_and_status_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["reproduce", "--out", str(tmp_path / "x"), *TINY, "--teacher", "person"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--teacher" in err and "person" in err
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="unknown teacher"):
        ReproduceSettings(teacher="person")
    assert set(TEACHERS) == {"expert", "keyboard", "field", "expert-hesitant", "keyboard-hesitant", "field-hesitant"}


# The settings summary.json recorded before teachers existed, in their order.
SETTINGS_BEFORE = [
    "seeds",
    "n_scenarios",
    "scenario_seed",
    "samples",
    "demo_seed",
    "epochs",
    "presets",
    "workers",
    "flagship",
    "rules",
    "noise",
    "noise_seed",
]


def test_the_default_teacher_writes_what_reproduce_wrote_before(tmp_path):
    settings = ReproduceSettings(seeds=(0,), n_scenarios=3, samples=30, epochs=5, presets=("fnn1",), workers=1)
    summary = reproduce(tmp_path / "default", settings, progress=False)
    assert list(summary["settings"]) == SETTINGS_BEFORE and "teacher" not in summary
    assert set(summary["demos"]) == {"samples", "protocol", "expert", "runs", "task"}
    assert set(summary["baselines"]) == {"expert", "greedy", "field"}
    record = checkpoint(tmp_path / "default", "demos", {"samples": 30, "seed": 0, "task": KELLY1996.name})
    assert list((tmp_path / "default" / "cells").glob("demos-*")) == [record]  # no teacher in the key
    report = (tmp_path / "default" / "REPORT.md").read_text()
    assert "teacher" not in report and "30 demonstration samples from" in report and "expert runs under" in report
    explicit = reproduce(
        tmp_path / "explicit", ReproduceSettings(**{**settings.__dict__, "teacher": "expert"}), progress=False
    )
    for name in ("demos.npz", "models/fnn1.npz", "trajectories/fnn1.json", "scenarios.json"):
        assert (tmp_path / "default" / name).read_bytes() == (tmp_path / "explicit" / name).read_bytes()
    assert explicit["settings"] == summary["settings"]
