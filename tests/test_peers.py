"""``nfarm peers``: every peer's adapter end to end on the tiny budget, its files read by the independent
TASK.md reader (tests/contract.py), results.json's rates against those files, resuming, and the errors.

Where ``CI`` is set or ``NFARM_REQUIRE_PEERS=1`` (as .ci/run sets it), a peer whose library is missing
(stable-baselines3, OMPL, the imitation environment) fails its test; elsewhere it skips, saying why.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from contract import MAX_STEP, judge_file

from nfarm.apps.cli import main
from nfarm.peers import BUDGETS, PEERS
from nfarm.peers.common import cut_path
from nfarm.world.task import OUTCOMES

N = 4
SEED = 3


def _strict() -> bool:
    ci = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
    return ci or os.environ.get("NFARM_REQUIRE_PEERS") == "1"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One tiny run of every peer: (folder, results.json, exit status, output)."""
    folder = tmp_path_factory.mktemp("peers") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NFARM_CACHE", str(folder.parent / "cache"))
        status = main(["peers", "--budget", "tiny", "--n", str(N), "--seed", str(SEED), "--out", str(folder)])
    return folder, json.loads((folder / "results.json").read_text()), status


@pytest.mark.parametrize("name", list(PEERS))
def test_every_peer_end_to_end(tiny, name):
    folder, results, status = tiny
    entry = results["peers"][name]
    if entry["status"] == "missing":
        if _strict():
            pytest.fail(f"{name}: {entry['reason']}; under CI a missing peer fails (.ci/run installs every one)")
        pytest.skip(f"{name}: {entry['reason']}")
    assert entry["status"] == "done", entry
    scenarios = json.loads((folder / "scenarios.json").read_text())
    meta = json.loads((folder / f"{name}.meta.json").read_text())
    assert entry["trajectories"] == f"{name}.json" == meta["files"][0]
    for file in meta["files"]:
        runs = json.loads((folder / file).read_text())
        assert runs["policy"] == name
        judge_file(scenarios, runs)  # every run legal and every label the rules' verdict
    first = json.loads((folder / f"{name}.json").read_text())["runs"]
    for outcome in OUTCOMES:
        assert entry["rates"][outcome] == sum(r["outcome"] == outcome for r in first) / N
        low, high = entry["ci95"][outcome]
        assert 0 <= low <= entry["rates"][outcome] <= high <= 1
    assert entry["budget"]["name"] == "tiny" and entry["budget"]["settings"] == BUDGETS["tiny"][name]
    assert entry["seconds"] > 0
    assert set(entry["clearance"]) == {"p5", "min"}
    assert "path_length_ratio" in entry
    if PEERS[name].family in ("rl", "labels"):
        assert entry["curve"] and all(0 <= p["success"] <= 1 for p in entry["curve"])
        used = "env_steps" if PEERS[name].family == "rl" else "expert_labels"
        assert entry["budget"]["used"][used] > 0


def test_results_name_the_run_and_the_figures_exist(tiny):
    folder, results, status = tiny
    assert status == 0
    assert results["run"] == {"task": "kelly1996", "budget": "tiny", "n": N, "seed": SEED}
    assert set(results["peers"]) == set(PEERS)
    assert results["peers"]["expert"]["rates"]["success"] == 1.0
    for figure in results["figures"]:
        assert (folder / figure).read_bytes()[:4] == b"\x89PNG"


def test_a_rerun_skips_complete_peers_and_an_interrupted_one_resumes(tiny, capsys, monkeypatch):
    folder, results, _ = tiny
    done = [n for n, e in results["peers"].items() if e["status"] == "done"]
    stamps = {n: (folder / f"{n}.meta.json").stat().st_mtime_ns for n in done}
    monkeypatch.setenv("NFARM_CACHE", str(folder.parent / "cache"))
    (folder / "expert.meta.json").unlink()  # as if interrupted before the expert's meta file was written
    capsys.readouterr()
    assert main(["peers", "--budget", "tiny", "--n", str(N), "--seed", str(SEED), "--out", str(folder)]) == 0
    out = capsys.readouterr().out
    for name in done:
        if name != "expert":
            assert f"{name}: complete" in out
            assert (folder / f"{name}.meta.json").stat().st_mtime_ns == stamps[name]
    assert "expert: running" in out and (folder / "expert.meta.json").is_file()
    again = json.loads((folder / "results.json").read_text())
    for name in done:
        assert again["peers"][name]["rates"] == results["peers"][name]["rates"]


def test_a_missing_library_is_reported_not_raised(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["peers", "--budget", "tiny", "--n", "2", "--only", "imitation-bc", "--out", str(out)]
    assert main([*argv, "--imitation-python", str(tmp_path / "no-python")]) == 0
    entry = json.loads((out / "results.json").read_text())["peers"]["imitation-bc"]
    assert entry["status"] == "missing" and "no-python" in entry["reason"]
    assert "imitation-bc" in capsys.readouterr().out


def test_a_bad_budget_exits_2_with_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as caught:
        main(["peers", "--budget", "huge", "--out", str(tmp_path / "run")])
    assert caught.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "invalid choice" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("only", ["ppo,nope", ","])
def test_an_unknown_peer_exits_2_with_one_line(tmp_path, capsys, only):
    assert main(["peers", "--budget", "tiny", "--only", only, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown peer" in err
    assert not (tmp_path / "run").exists()


def test_a_folder_holding_another_run_exits_2(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json").write_text(json.dumps({"run": {"task": "kelly1996", "budget": "tiny", "n": 9, "seed": 1}}))
    assert main(["peers", "--budget", "tiny", "--n", "2", "--only", "expert", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "holds another run" in err
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["peers", "--budget", "tiny", "--n", "2", "--only", "expert", "--out", str(other)]) == 2
    assert "holds files of something else" in capsys.readouterr().err
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]


def test_cut_paths_step_at_most_the_bound_and_keep_the_vertices():
    rng = np.random.default_rng(0)
    vertices = rng.uniform(-2, 2, (6, 3))
    path = cut_path(vertices, MAX_STEP)
    assert np.abs(np.diff(path, axis=0)).max() <= MAX_STEP
    assert np.array_equal(path[0], vertices[0]) and np.allclose(path[-1], vertices[-1])
    for v in vertices:
        assert np.min(np.abs(path - v).max(axis=1)) < 1e-12


def test_goal_configurations_reach_the_goal_clear_of_the_obstacle():
    from contract import GOAL_TOL, outcome_of

    from nfarm.peers.ompl_peer import goal_configurations
    from nfarm.world.task import KELLY1996

    obstacle, goal = np.array([1.2, 1.0]), np.array([-0.8, 1.1])
    q = goal_configurations(KELLY1996, obstacle, goal)
    assert len(q) > 10
    assert all(outcome_of(list(row), list(obstacle), list(goal)) == "success" for row in q)
    assert GOAL_TOL > 0
