"""Demonstrations as Minari datasets: written by ``nfarm demos --format minari`` (and by ``nfarm fit --save-data``,
the data DAgger trained on), opened by minari, read back by ``nfarm train --data`` as the samples of the native
file; bad datasets get one line and exit 2."""

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nfarm import ENV_IDS
from nfarm.apps.cli import main
from nfarm.errors import InputError, NfarmError
from nfarm.learning.demos import Demonstrations, load_data
from nfarm.world.task import CLUTTER, MOVING, TASKS

if os.environ.get("CI") or os.environ.get("NFARM_REQUIRE_PEERS") == "1":  # .ci/run installs nfarm[minari]
    import minari
else:
    minari = pytest.importorskip("minari")

from nfarm.learning.minari_format import load_minari, save_minari  # noqa: E402

SAMPLES = 150  # a few expert runs, the last one cut short in the native file
DATASET = "nfarm/kelly1996/expert-v0"


def run(*argv):
    return main([str(a) for a in argv])


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The same demonstrations written natively and as a Minari dataset by the CLI."""
    w = tmp_path_factory.mktemp("minari")
    common = ("--samples", SAMPLES, "--seed", 3, "--workers", 1, "--quiet")
    assert run("demos", "--out", w / "d.npz", *common) == 0
    assert run("demos", "--format", "minari", "--out", w / "root", *common) == 0
    return w


@pytest.fixture
def root(made, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(made / "root"))
    return made / "root"


def test_minari_opens_it_with_the_spec_of_the_nfarm_environment(made, root):
    dataset = minari.load_dataset(DATASET)
    assert dataset.spec.env_spec.id == ENV_IDS["kelly1996"] == "nfarm/Kelly1996-v0"
    assert dataset.spec.observation_space.shape == (7,) and dataset.spec.action_space.shape == (3,)
    native = Demonstrations.load(made / "d.npz")
    assert dataset.total_episodes == native.settings["runs"] >= 2
    assert dataset.total_steps >= SAMPLES  # whole episodes: the native file cuts the last one
    assert DATASET in minari.list_local_datasets()
    assert not list(root.glob(".nfarm-minari-*"))  # no scratch left behind


def test_episodes_are_the_environments_own(root):
    """Each episode replays in the environment from its options: same observations, rewards and ends."""
    gym = pytest.importorskip("gymnasium")
    dataset = minari.load_dataset(DATASET)
    meta = {m["id"]: m for m in dataset.storage.get_episode_metadata(dataset.episode_indices)}
    for episode in dataset.iterate_episodes():
        assert episode.terminations[-1] and not episode.terminations[:-1].any()  # expert demos: successes
        assert not episode.truncations.any()
        env = gym.make(dataset.spec.env_spec.id)
        _replay(env, episode, meta[episode.id]["options"])


def _replay(env, episode, options, actions=None):
    obs, _ = env.reset(options=options)
    np.testing.assert_allclose(obs, episode.observations[0], atol=1e-12)
    for t, action in enumerate(episode.actions if actions is None else actions):
        obs, reward, terminated, truncated, info = env.step(action)
        np.testing.assert_allclose(obs, episode.observations[t + 1], atol=1e-9)
        assert reward == pytest.approx(episode.rewards[t], abs=1e-9)
        assert (terminated, truncated) == (episode.terminations[t], episode.truncations[t])
    return info


def test_read_back_gives_the_native_samples(made, root):
    native = Demonstrations.load(made / "d.npz")
    for source in (DATASET, root / DATASET, root / DATASET / "data"):
        back = load_data(str(source))
        np.testing.assert_array_equal(back.obs, native.obs)
        np.testing.assert_array_equal(back.actions, native.actions)
        np.testing.assert_array_equal(back.episode, native.episode)
        assert back.settings == {**native.settings, "minari": DATASET}


def test_a_relative_datasets_root(tmp_path, monkeypatch):
    """minari 0.5.4 sizes a dataset by joining its data path to itself: a relative root once failed there."""
    monkeypatch.chdir(tmp_path)
    assert run("demos", "--format", "minari", "--out", "datasets", "--samples", 5, "--workers", 1, "--quiet") == 0
    monkeypatch.setenv("MINARI_DATASETS_PATH", "datasets")
    assert minari.load_dataset(DATASET).total_steps >= 5 and not list(Path("datasets").glob(".nfarm-minari-*"))


def test_train_on_a_minari_dataset(made, root, capsys):
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    for data, out in ((DATASET, "m.npz"), (made / "d.npz", "n.npz")):
        assert run("train", "--preset", "fnn1", "--data", data, "--out", made / out, "--epochs", 2, "--quiet") == 0
    a, b = (NeuroFuzzyController.load(made / name) for name in ("m.npz", "n.npz"))
    assert a.card["data_sha256"] == b.card["data_sha256"]  # the same training samples
    assert a.card["data"]["minari"] == DATASET


@pytest.mark.parametrize("task", [CLUTTER, MOVING], ids=lambda t: t.name)
def test_variants_name_their_environment_and_replay(tmp_path, monkeypatch, task):
    """Runs in a variant's world (greedy's, a quicker stand-in for the expert) as a dataset of its env."""
    gym = pytest.importorskip("gymnasium")
    from nfarm.control.controllers import load_policy
    from nfarm.running.rollout import rollout
    from nfarm.world.scenarios import sample_scenarios

    scenarios = sample_scenarios(6, rng=np.random.default_rng(1), task=task)
    runs = rollout(load_policy("greedy", task), scenarios, task=task)
    save_minari(tmp_path, "nfarm/variant-v0", scenarios, runs, task, {"task": task.name})
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = minari.load_dataset("nfarm/variant-v0")
    assert dataset.spec.env_spec.id == ENV_IDS[task.name]
    meta = {m["id"]: m for m in dataset.storage.get_episode_metadata(dataset.episode_indices)}
    for k, episode in enumerate(dataset.iterate_episodes()):
        info = _replay(gym.make(ENV_IDS[task.name]), episode, meta[episode.id]["options"])
        assert info["outcome"] == ("success", "collision", "joint_limit", "timeout")[runs.outcome[k]]
    back = load_minari("nfarm/variant-v0")
    assert back.settings["task"] == task.name and len(back) == sum(len(t) - 1 for t in runs.thetas)


def test_a_studio_session_saved_as_a_minari_dataset(tmp_path, monkeypatch):
    pytest.importorskip("fastapi")
    from fastapi.testclient import TestClient
    from test_studio import BASE, HIT, REACH, open_session, step

    from nfarm.studio.app import create_app

    data = tmp_path / "data"
    with TestClient(create_app(data), base_url=BASE, raise_server_exceptions=False) as client:
        h = open_session(client, HIT)
        step(client, h, [0.05, 0, 0], times=4)  # a collision: no sample unless every run is kept
        client.post("/api/scenario/json", json={"text": json.dumps(REACH)}, headers=h)
        step(client, h, [0.05, 0, 0], times=4)  # a success
        body = {"name": "first.try", "format": "minari"}
        saved = client.post("/api/save", json=body, headers=h).json()
        assert saved == {"dataset": "nfarm/kelly1996/first-try-v0", "root": "minari", "samples": 4, "runs": 2}
        assert client.post("/api/save", json=body, headers=h).status_code == 409
        client.post("/api/save", json={"name": "first.try"}, headers=h)  # the native file beside it
        every = {"name": "all", "format": "minari", "successful_only": False}
        assert client.post("/api/save", json=every, headers=h).json()["samples"] == 8
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(data / "minari"))
    dataset = minari.load_dataset("nfarm/kelly1996/first-try-v0")
    assert dataset.spec.env_spec.id == "nfarm/Kelly1996-v0" and dataset.total_episodes == 1
    native, back = Demonstrations.load(data / "first.try.npz"), load_data("nfarm/kelly1996/first-try-v0")
    for name in ("obs", "actions", "episode"):
        np.testing.assert_array_equal(getattr(back, name), getattr(native, name))
    episodes = list(minari.load_dataset("nfarm/kelly1996/all-v0").iterate_episodes())
    assert [bool(e.terminations[-1]) for e in episodes] == [True, True] and episodes[0].rewards[-1] < -5  # collision


def test_demos_in_a_variant_are_its_world(tmp_path, monkeypatch):
    """record_demos draws the variant's scenarios (greedy stands in for the expert, quicker)."""
    from nfarm.control.controllers import load_policy
    from nfarm.learning.demos import record_demos

    recording = record_demos(40, rng=np.random.default_rng(0), expert=load_policy("greedy", CLUTTER), task=CLUTTER)
    assert recording.demos.settings["protocol"] == "random" and min(recording.scenarios.obstacle_count) >= 2
    save_minari(tmp_path, "nfarm/c-v0", *recording.used_runs(), CLUTTER, recording.demos.settings, samples=40)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    back = load_data("nfarm/c-v0")
    np.testing.assert_array_equal(back.obs, recording.demos.obs)
    np.testing.assert_array_equal(back.episode, recording.demos.episode)


# -- nfarm fit --save-data: the data DAgger trained on -------------------------------------------------------

FIT = ("fit", "--iterations", 2, "--scenarios", 2, "--candidates", 2, "--samples", 30, "--expert-scenarios", 1)
FIT += ("--hidden", 12, "--layers", 1, "--members", 1, "--runs", 1, "--workers", 1, "--quiet")
DAGGER = "nfarm/kelly1996/dagger-v0"


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """One tiny fit three times: without its data, with it as the native file, with it as a Minari dataset."""
    w = tmp_path_factory.mktemp("dagger")
    assert run(*FIT, "--out", w / "m.npz") == 0
    assert run(*FIT, "--out", w / "a.npz", "--save-data", w / "d.npz") == 0
    assert run(*FIT, "--out", w / "b.npz", "--save-data", w / "root", "--data-format", "minari") == 0
    return w


@pytest.fixture
def dagger_root(fitted, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(fitted / "root"))
    return fitted / "root"


def test_fit_writes_the_data_it_trained_on_and_the_same_model(fitted, dagger_root):
    model = (fitted / "m.npz").read_bytes()
    assert (fitted / "a.npz").read_bytes() == model == (fitted / "b.npz").read_bytes()  # saving changes nothing
    dataset = minari.load_dataset(DAGGER)
    assert dataset.spec.env_spec.id == ENV_IDS["kelly1996"]
    native = Demonstrations.load(fitted / "d.npz")
    assert native.settings["protocol"] == "dagger" and native.settings["task"] == "kelly1996"
    assert dataset.total_episodes == native.settings["runs"] == len(np.unique(native.episode))
    meta = dataset.storage.metadata["nfarm"]
    assert (meta["protocol"], meta["actions"], meta["samples"]) == ("dagger", "expert labels", len(native))
    runs = [m["nfarm"] for m in dataset.storage.get_episode_metadata(dataset.episode_indices)]
    assert [(r["source"], r["round"]) for r in runs if r["source"] == "learner"] == [("learner", 1)] * 2 + [
        ("learner", 2)
    ] * 2  # each round's two labelled runs of the learner, after the demonstrations and the expert's runs
    assert {r["source"] for r in runs[:-4]} == {"demonstration", "expert"}
    for source in (DAGGER, dagger_root / DAGGER):
        back = load_data(str(source))
        for name in ("obs", "actions", "episode"):
            np.testing.assert_array_equal(getattr(back, name), getattr(native, name))
        assert back.settings == {**native.settings, "minari": DAGGER}
    assert not list(dagger_root.glob(".nfarm-minari-*"))


def test_dagger_episodes_are_the_runs_with_the_labels_trained_on(dagger_root):
    """A demonstration replays its actions; every episode replays the moves its observations show."""
    gym = pytest.importorskip("gymnasium")
    dataset = minari.load_dataset(DAGGER)
    native = load_data(DAGGER)
    meta = {m["id"]: m for m in dataset.storage.get_episode_metadata(dataset.episode_indices)}
    for episode in dataset.iterate_episodes():
        source = meta[episode.id]["nfarm"]["source"]
        trained = episode.infos["trained"]
        moves = np.diff(episode.observations[:, :3], axis=0)
        assert trained.dtype == bool and trained.shape == (len(episode.actions) + 1,) and not trained[-1]
        assert trained.sum() == np.sum(native.episode == episode.id) > 0
        np.testing.assert_array_equal(episode.actions[~trained[:-1]], moves[~trained[:-1]])
        if source == "demonstration":
            np.testing.assert_array_equal(episode.actions, moves)
        elif source == "learner":
            assert not np.allclose(episode.actions[trained[:-1]], moves[trained[:-1]])  # the expert's labels
            assert trained[:150].all() and not trained[150:].any()  # a run's first 150 states are labelled
        _replay(gym.make(ENV_IDS["kelly1996"]), episode, meta[episode.id]["options"], actions=moves)


def test_train_on_the_dagger_dataset(fitted, dagger_root):
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    for data, out in ((DAGGER, "t.npz"), (fitted / "d.npz", "u.npz")):
        assert run("train", "--preset", "fnn1", "--data", data, "--out", fitted / out, "--epochs", 1, "--quiet") == 0
    a, b = (NeuroFuzzyController.load(fitted / name) for name in ("t.npz", "u.npz"))
    assert a.card["data_sha256"] == b.card["data_sha256"] and a.card["data"]["protocol"] == "dagger"
    from nfarm.learning.card import card_text

    data_line = next(line for line in card_text(a).splitlines() if line.startswith("  data: "))
    assert "protocol dagger" in data_line and "{" not in data_line  # the recipe stays in the file


@pytest.mark.parametrize("task", [CLUTTER, MOVING], ids=lambda t: t.name)
def test_dagger_data_of_a_variant(tmp_path, monkeypatch, task):
    from test_dagger import tiny_dagger

    from nfarm.learning.dagger import train_flagship
    from nfarm.learning.minari_format import save_dagger_minari

    settings = tiny_dagger(initial_samples=30, expert_scenarios=1, iterations=1, scenarios_per_iteration=2)
    _, report = train_flagship(
        replace(settings, candidates_per_iteration=2, sensor_filter=False), task=task, keep_data=True
    )
    save_dagger_minari(tmp_path, "nfarm/d-v0", report.data, task)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert minari.load_dataset("nfarm/d-v0").spec.env_spec.id == ENV_IDS[task.name]
    back, samples = load_data("nfarm/d-v0"), report.data.samples
    for name in ("obs", "actions", "episode"):
        np.testing.assert_array_equal(getattr(back, name), getattr(samples, name))
    assert back.settings["task"] == task.name


def test_fit_refuses_a_data_target_before_training(fitted, tmp_path, capsys, monkeypatch):
    import sys

    out = tmp_path / "m.npz"
    fit = (*FIT, "--out", out)
    minari_to = ("--data-format", "minari", "--save-data")
    _fails(capsys, *fit, *minari_to, fitted / "root", says="exists there already")
    _fails(capsys, *fit, *minari_to, tmp_path / "r", "--dataset-id", "../up-v0", says="not a Minari dataset id")
    _fails(capsys, *fit, *minari_to, tmp_path / "r", "--dataset-id", "nfarm/x", says="not a Minari dataset id")
    _fails(capsys, *fit, *minari_to, fitted / "d.npz", says="not a folder")
    _fails(capsys, *fit, "--save-data", tmp_path / "d.npz", "--dataset-id", "x-v0", says="add --data-format minari")
    _fails(capsys, *fit, "--data-format", "minari", says="add --save-data")
    _fails(capsys, *fit, "--dataset-id", "nfarm/x-v0", says="add --save-data")
    _fails(capsys, *fit, "--save-data", tmp_path, says="is a directory")
    _fails(capsys, *fit, "--save-data", out, says="name the same path")
    _fails(capsys, *fit, *minari_to, out, says="name the same path")
    monkeypatch.setitem(sys.modules, "minari", None)
    _fails(capsys, *fit, *minari_to, tmp_path / "r", says="pip install 'nfarm[minari]'")
    assert not list(tmp_path.iterdir())  # no model, no data


# -- bad input: one line, exit 2, nothing written ------------------------------------------------------------


def _fails(capsys, *argv, says):
    capsys.readouterr()
    assert run(*argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("nfarm: error: ") and says in err, err
    return err


def _copy(made, tmp_path):
    import shutil

    shutil.copytree(made / "root", tmp_path / "root")
    return tmp_path / "root" / DATASET / "data"


def _edit_metadata(data, change):
    meta = json.loads((data / "metadata.json").read_text())
    change(meta)
    (data / "metadata.json").write_text(json.dumps(meta))


def test_a_missing_dataset_id(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "none"))
    out = tmp_path / "m.npz"
    _fails(capsys, "train", "--preset", "fnn1", "--data", "nfarm/nope-v0", "--out", out, says="no dataset file")
    _fails(capsys, "train", "--preset", "fnn1", "--data", "no/such.npz", "--out", out, says="no such dataset file")
    assert not out.exists() and not (tmp_path / "none").exists()  # minari would have made its root


def _spec(meta, **changes):
    spec = json.loads(meta["env_spec"])
    spec.update(changes)
    meta["env_spec"] = json.dumps(spec)


@pytest.mark.parametrize(
    "change, says",
    [
        (lambda m: _spec(m, id="CartPole-v1"), "not of an nfarm environment"),
        (lambda m: _spec(m, entry_point="os:system"), "entry point"),
        (lambda m: m.pop("observation_space"), "lacks 'observation_space'"),  # minari would gym.make the spec
        (lambda m: m.update(env_spec="{not json"), "not JSON"),
        (lambda m: m.update(data_format="pickle"), "malformed Minari dataset"),
        (lambda m: m["nfarm"].update(trained="infos"), "needs infos['trained']"),  # DAgger's marks, missing
    ],
    ids=["other-env", "entry-point", "no-space", "spec-not-json", "format", "no-marks"],
)
def test_a_dataset_of_another_environment_or_malformed(made, tmp_path, capsys, change, says):
    data = _copy(made, tmp_path)
    _edit_metadata(data, change)
    out = tmp_path / "m.npz"
    _fails(capsys, "train", "--preset", "fnn1", "--data", data.parent, "--out", out, says=says)
    assert not out.exists()


def test_a_dataset_written_before_the_layout(made, tmp_path):
    """A dataset that records the environment's entry point before the package's layout is still read."""
    data = _copy(made, tmp_path)
    _edit_metadata(data, lambda m: _spec(m, entry_point="nfarm.env:ArmEnv"))
    out = tmp_path / "m.npz"
    assert run("train", "--preset", "fnn1", "--data", data.parent, "--epochs", 2, "--out", out, "--quiet") == 0
    assert out.exists()


def test_broken_episode_files(made, tmp_path, capsys):
    data = _copy(made, tmp_path)
    part = data / "0" / "part-0.arrow"
    part.write_bytes(part.read_bytes()[:100])
    _fails(capsys, "train", "--preset", "fnn1", "--data", data.parent, "--out", tmp_path / "m.npz", says="malformed")
    (data / "metadata.json").write_text("[1, 2")
    _fails(capsys, "train", "--preset", "fnn1", "--data", data.parent, "--out", tmp_path / "m.npz", says="invalid JSON")
    (data / "metadata.json").unlink()
    _fails(capsys, "train", "--preset", "fnn1", "--data", data.parent, "--out", tmp_path / "m.npz", says="not a Minari")


def test_demos_refuses_before_writing(made, tmp_path, capsys):
    before = sorted(p.relative_to(made) for p in (made / "root").rglob("*"))
    demos = ("demos", "--format", "minari", "--samples", 5, "--workers", 1, "--quiet", "--out")
    _fails(capsys, *demos, made / "root", says="exists there already")
    assert sorted(p.relative_to(made) for p in (made / "root").rglob("*")) == before
    _fails(capsys, *demos, tmp_path / "a", "--dataset-id", "../up-v0", says="not a Minari dataset id")
    _fails(capsys, *demos, tmp_path / "a", "--dataset-id", "nfarm/no-version", says="not a Minari dataset id")
    _fails(capsys, "demos", "--out", tmp_path / "a", "--dataset-id", "x-v0", says="add --format minari")
    assert not (tmp_path / "a").exists()
    assert set(TASKS) == set(ENV_IDS)


def test_without_the_extra(monkeypatch, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "minari", None)
    with pytest.raises(NfarmError, match=r"pip install 'nfarm\[minari\]'"):
        load_data(str(tmp_path))
    with pytest.raises(InputError):  # a native file needs no minari
        load_data(str(tmp_path / "missing.npz"))
