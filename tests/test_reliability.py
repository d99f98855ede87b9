"""Hostile input, faults and determinism at nfarm's boundaries (see docs/reliability.md).

The central check: every hostile scenario or model file fed to ``nfarm rollout``
gets a non-zero exit with one short line and no traceback, writes nothing and
leaves an existing output untouched; a pickled payload never runs; two identical
runs write byte-identical trajectories.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from hostile import MARKER, valid_model, valid_scenarios, write_hostile_models, write_hostile_scenarios

from nfarm.apps.cli import main
from nfarm.control.controllers import load_policy
from nfarm.errors import InputError, NfarmError
from nfarm.world.files import atomic_write, write_json

PRECIOUS = "precious results, not to be clobbered\n"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hostile")
    valid_model().save(folder / "model-ok.npz")
    (folder / "scenarios-ok.json").write_text(json.dumps(valid_scenarios()))
    return {
        "folder": folder,
        "scenarios": write_hostile_scenarios(folder / "scenarios"),
        "models": write_hostile_models(folder / "models"),
        "model": folder / "model-ok.npz",
        "scenario_file": folder / "scenarios-ok.json",
    }


def _rollout_refuses(capsys, tmp_path, policy, scenarios, named):
    out_dir = tmp_path / "out"
    out_dir.mkdir(exist_ok=True)
    out = out_dir / "runs.json"
    out.write_text(PRECIOUS)
    code = main(["rollout", "--policy", str(policy), "--scenarios", str(scenarios), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nfarm: error: ") and len(lines[0]) <= 420, err
    assert str(named) in lines[0], lines[0]
    assert out.read_text() == PRECIOUS
    assert [p.name for p in out_dir.iterdir()] == ["runs.json"], "a temporary file was left behind"


def test_every_hostile_scenario_file_is_refused_in_one_line(corpus, capsys, tmp_path):
    for name, path in corpus["scenarios"].items():
        try:
            _rollout_refuses(capsys, tmp_path, corpus["model"], path, path)
        except AssertionError as exc:
            raise AssertionError(f"hostile scenario file {name!r}: {exc}") from None
    assert not (corpus["scenarios"]["pickle_payload"].parent / MARKER).exists()


def test_every_hostile_model_file_is_refused_in_one_line(corpus, capsys, tmp_path):
    for name, path in corpus["models"].items():
        try:
            _rollout_refuses(capsys, tmp_path, path, corpus["scenario_file"], path)
        except AssertionError as exc:
            raise AssertionError(f"hostile model file {name!r}: {exc}") from None
    assert not (corpus["models"]["pickle_payload"].parent / MARKER).exists()


@pytest.mark.parametrize("kind", ["scenarios", "models"])
def test_hostile_files_through_the_installed_command(corpus, tmp_path, kind):
    """The same refusals from a real process: exit 2, one line, no traceback, payloads never run."""
    names = {
        "scenarios": ["pickle_payload", "nested_top", "nan_constant", "huge_integer", "device"],
        "models": ["pickle_payload", "torch_save_payload", "object_array_payload", "zip_pickle_as_npy", "nan_weight"],
    }[kind]
    out = tmp_path / "runs.json"
    out.write_text(PRECIOUS)
    script = (
        "import sys\nfrom nfarm.apps.cli import main\ncodes = []\n"
        "for policy, scenarios in zip(sys.argv[1::2], sys.argv[2::2]):\n"
        f"    codes.append(main(['rollout', '--policy', policy, '--scenarios', scenarios, '--out', {str(out)!r}]))\n"
        "print(codes)\n"
    )
    argv = []
    for name in names:
        path = corpus[kind][name]
        argv += [str(corpus["model"]), str(path)] if kind == "scenarios" else [str(path), str(corpus["scenario_file"])]
    proc = subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == str([2] * len(names)), proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == len(names) and all(line.startswith("nfarm: error: ") for line in lines), proc.stderr
    assert "Traceback" not in proc.stderr
    assert out.read_text() == PRECIOUS
    assert not (corpus[kind]["pickle_payload"].parent / MARKER).exists()
    single = subprocess.run(
        [
            sys.executable,
            "-m",
            "nfarm.apps.cli",
            "rollout",
            "--policy",
            argv[0],
            "--scenarios",
            argv[1],
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert single.returncode == 2 and single.stderr.count("\n") == 1 and "Traceback" not in single.stderr


def test_two_identical_runs_write_identical_trajectories(corpus, tmp_path):
    outs = [tmp_path / f"runs{k}.json" for k in (1, 2)]
    for out in outs:
        argv = ["rollout", "--policy", corpus["model"], "--scenarios", corpus["scenario_file"], "--out", out]
        proc = subprocess.run(
            [sys.executable, "-m", "nfarm.apps.cli", *map(str, argv), "--quiet"], capture_output=True, timeout=120
        )
        assert proc.returncode == 0, proc.stderr
    assert outs[0].read_bytes() == outs[1].read_bytes()
    assert len(json.loads(outs[0].read_text())["runs"]) == 3


def test_a_valid_output_replaces_the_old_one_only_when_complete(corpus, tmp_path, capsys):
    out = tmp_path / "runs.json"
    out.write_text(PRECIOUS)
    assert main(["rollout", "--policy", "greedy", "--scenarios", str(corpus["scenario_file"]), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["policy"] == "greedy"


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((4, 6)),
        np.zeros((2, 7, 1)),
        np.zeros(8),
        np.full((2, 7), np.nan),
        np.full((1, 7), np.inf),
        np.array([["a"] * 7]),
        np.zeros((2, 7), complex),
        np.zeros((2, 7), bool),
        [[0.0] * 7, [0.0] * 6],
        None,
    ],
)
@pytest.mark.parametrize("policy", ["expert", "greedy", "field", "model"])
def test_act_refuses_bad_observations(corpus, policy, bad):
    """Every policy's act raises InputError (a ValueError) on a wrong shape, NaN, inf or non-numbers."""
    p = load_policy(str(corpus["model"]) if policy == "model" else policy)
    with pytest.raises(InputError, match="observations"):
        p.act(bad)


def test_act_takes_one_row_or_a_batch(corpus):
    obs = np.array(valid_scenarios()["scenarios"][0]["theta0"] + [1.0, 1.0, 0.5, 0.5])
    model = load_policy(str(corpus["model"]))
    np.testing.assert_array_equal(model.act(obs), model.act(obs[None]))
    np.testing.assert_array_equal(model.act(obs.tolist()), model.act(obs[None]))


def test_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.json"
    path.write_text(PRECIOUS)

    def half_then_interrupt(f):
        f.write('{"task": "kelly1996", "runs": [')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, half_then_interrupt)
    assert path.read_text() == PRECIOUS and [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_unwritable_outputs_are_one_line_errors(tmp_path, capsys, corpus):
    (tmp_path / "a_file").write_text("x")
    for out in (tmp_path / "a_dir", tmp_path / "a_file" / "below.json"):
        if out.name == "a_dir":
            out.mkdir()
        argv = ["rollout", "--policy", "greedy", "--scenarios", str(corpus["scenario_file"]), "--out", str(out)]
        assert main([*argv, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"nfarm: error: {out}: cannot write") and err.count("\n") == 1
    with pytest.raises(NfarmError):
        write_json(tmp_path / "a_file" / "x.json", {})


@pytest.mark.parametrize(
    "argv",
    [
        ["scenarios", "--n", "abc", "--seed", "1", "--out", "x.json"],
        ["scenarios", "--n", "0", "--seed", "1", "--out", "x.json"],
        ["scenarios", "--n", "3", "--seed", "-1", "--out", "x.json"],
        ["scenarios", "--n", "3", "--seed", str(2**64), "--out", "x.json"],
        ["demos", "--out", "d.npz", "--samples", "-5"],
        ["rollout", "--policy", "greedy"],
        ["fit", "--out", "f.npz", "--heuristics", "limits,teleport"],
        ["evaluate", "--policy", "greedy", "--heuristics", "teleport"],
        ["nosuchcommand"],
    ],
)
def test_bad_arguments_are_one_line_exit_2(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "error:" in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "--preset", "fnn9", "--data", "d.npz", "--out", "m.npz"], "unknown preset"),
        (["plot-mf", "--preset", "mlp", "--out", "mf.png"], "no membership functions"),
        (["reproduce", "--presets", "fnn1,nope"], "unknown preset"),
        (["study-samples", "--sizes", "10,x"], "--sizes"),
        (["evaluate", "--policy", "nosuch.npz"], "no such model file"),
    ],
)
def test_bad_values_are_one_line_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nfarm: error: ") and err.count("\n") == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


def test_fit_and_evaluate_twice_with_the_same_seed_write_identical_bytes(tmp_path, corpus):
    """Timings stay out of the files (the CLI prints them), so the same command writes the same bytes."""
    for k in (1, 2):
        w = tmp_path / str(k)
        argv = ["fit", "--out", w / "f.npz", "--iterations", 1, "--scenarios", 1, "--samples", 20, "--runs", 1]
        assert main([*map(str, argv), "--expert-scenarios", "1", "--workers", "1", "--seed", "3", "--quiet"]) == 0
        argv = ["evaluate", "--policy", w / "f.npz", "--scenarios", corpus["scenario_file"], "--json", w / "e.json"]
        assert main([*map(str, argv), "--quiet"]) == 0
    for name in ("f.npz", "e.json"):
        assert (tmp_path / "1" / name).read_bytes() == (tmp_path / "2" / name).read_bytes(), name


def _fails_on_two(x):
    if x == 2:
        raise ValueError("worker failed")
    return x


def _slow(x):
    import time

    time.sleep(0.5)
    return x


def test_worker_pools_stop_at_once_on_an_error_or_an_interrupt():
    import multiprocessing
    import time

    from nfarm.running.parallel import process_map

    assert list(process_map(_fails_on_two, [0, 1], workers=2)) == [0, 1]
    with pytest.raises(ValueError, match="worker failed"):
        list(process_map(_fails_on_two, range(6), workers=2))
    assert multiprocessing.active_children() == []
    start = time.monotonic()
    jobs = process_map(_slow, range(40), workers=2)
    assert next(jobs) == 0
    jobs.close()  # what a KeyboardInterrupt in the consumer does: the 38 queued jobs never run
    assert time.monotonic() - start < 5 and multiprocessing.active_children() == []
