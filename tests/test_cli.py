"""A smoke test of every command on a tiny budget, and the CLI's handling of bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest
from contract import judge_file

from nfarm.apps.cli import main
from nfarm.control.heuristics import HEURISTICS


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


def run(*argv):
    return main([str(a) for a in argv])


def test_every_command_end_to_end(workdir, capsys):
    w = workdir
    assert run("scenarios", "--n", 4, "--seed", 3, "--out", w / "s.json") == 0
    assert len(json.loads((w / "s.json").read_text())["scenarios"]) == 4
    assert run("demos", "--out", w / "d.npz", "--samples", 60, "--seed", 1, "--workers", 1, "--quiet") == 0
    assert np.load(w / "d.npz")["obs"].shape == (60, 7)
    assert run("train", "--preset", "fnn2", "--data", w / "d.npz", "--out", w / "m.npz", "--epochs", 20, "--quiet") == 0
    for policy in ("expert", w / "m.npz", "greedy"):
        assert run("rollout", "--policy", policy, "--scenarios", w / "s.json", "--out", w / "r.json", "--quiet") == 0
        judge_file(json.loads((w / "s.json").read_text()), json.loads((w / "r.json").read_text()))
        assert run("check", "--scenarios", w / "s.json", "--trajectories", w / "r.json") == 0
    capsys.readouterr()
    assert run("evaluate", "--policy", w / "m.npz", "--n", 3, "--seed", 2, "--json", w / "e.json", "--quiet") == 0
    assert "success" in capsys.readouterr().out
    assert json.loads((w / "e.json").read_text())["n"] == 3
    assert run("plot-mf", "--preset", "fnn7", "--out", w / "mf.png", "--quiet") == 0
    assert (w / "mf.png").read_bytes()[:4] == b"\x89PNG"


def test_export_animate_info_and_record(workdir, capsys):
    from PIL import Image

    w = workdir
    assert run("export", w / "m.npz", "--onnx", w / "m.onnx", "--check", 200) == 0
    assert "max difference" in capsys.readouterr().out and (w / "m.onnx").stat().st_size > 0
    assert run("animate", "--policy", w / "m.npz", "--seed", 3, "--out", w / "run.gif", "--frames", 12, "--quiet") == 0
    gif = Image.open(w / "run.gif")
    assert gif.format == "GIF" and gif.n_frames > 1
    argv = ["animate", "--policy", "greedy", "--scenario", w / "s.json", "--index", 2, "--out", w / "g.gif", "--quiet"]
    assert run(*argv) == 0 and Image.open(w / "g.gif").n_frames > 1
    capsys.readouterr()
    assert run("info", w / "m.npz") == 0
    text = capsys.readouterr().out
    assert "preset: fnn2" in text and "60 samples" in text and "torch" in text and "none recorded" in text
    assert run("evaluate", "--policy", w / "m.npz", "--n", 3, "--seed", 2, "--record", "--quiet") == 0
    capsys.readouterr()
    assert run("info", w / "m.npz") == 0
    text = capsys.readouterr().out
    assert "evaluation: 3 scenarios drawn with seed 2" in text and "success" in text
    assert run("info", w / "m.npz", "--json") == 0
    assert json.loads(capsys.readouterr().out)["evaluation"]["n"] == 3


def test_reading_commands_end_to_end(workdir, capsys):
    from nfarm.control.controllers import Greedy
    from nfarm.rules.distill import DistillSettings, distill
    from nfarm.rules.fll import save_fll

    w = workdir
    rules, _ = distill(Greedy(), DistillSettings(rounds=0, scenarios=5, max_rules=8))
    save_fll(w / "r.fll", rules)
    capsys.readouterr()
    assert run("rules", "show", w / "r.fll", "--n", 3, "--top", 4, "--quiet") == 0
    out = capsys.readouterr().out
    assert f"{len(rules)} rules" in out and "IF " in out and "%" in out
    for policy in (w / "r.fll", w / "m.npz", "greedy"):
        assert run("explain", "--policy", policy, "--seed", 3, "--step", 0, "--json", w / "x.json") == 0
        assert "output:" in capsys.readouterr().out and json.loads((w / "x.json").read_text())["step"] == 0
        argv = ["plot-surface", "--policy", policy, "--out", w / "s.png", "--n", 2, "--points", 5, "--quiet"]
        assert run(*argv) == 0 and (w / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_new_commands_reject_bad_input(workdir, tmp_path, capsys):
    w = workdir
    for argv in (
        ["animate", "--policy", "greedy", "--scenario", w / "s.json", "--index", 9, "--out", tmp_path / "x.gif"],
        ["export", tmp_path / "missing.npz", "--onnx", tmp_path / "x.onnx"],
        ["info", w / "s.json"],
        ["evaluate", "--policy", "greedy", "--n", 2, "--record", "--quiet"],
    ):
        assert run(*argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("nfarm: error:") and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.gif").exists() and not (tmp_path / "x.onnx").exists()


def test_fit_and_sample_study_tiny(workdir, capsys):
    w = workdir
    argv = [
        "fit",
        "--out",
        w / "f.npz",
        "--iterations",
        1,
        "--scenarios",
        2,
        "--candidates",
        4,
        "--samples",
        60,
        "--expert-scenarios",
        1,
        "--round-samples",
        50,
        "--hidden",
        30,
        "--layers",
        2,
        "--members",
        2,
        "--workers",
        1,
        "--quiet",
    ]
    assert run(*argv) == 0
    from nfarm import load_policy

    policy = load_policy(str(w / "f.npz"))
    assert policy.heuristics == HEURISTICS and policy.card["expert_labels"] > 0
    assert policy.card["dagger"]["round_samples"] == 50
    # the paper's world joins three DAgger runs by default (dagger.PAPER_WORLD_RUNS), each a committee of two
    assert (policy.spec.hidden, policy.spec.layers, policy.spec.members) == (30, 2, 6)
    assert policy.card["dagger"]["runs"] == 3
    argv = ["study-samples", "--out", w / "study", "--sizes", "20,40", "--seeds", 2, "--n", 3, "--epochs", 5, "--quiet"]
    assert run(*argv) == 0
    summary = json.loads((w / "study" / "samples.json").read_text())
    assert {(r["preset"], r["samples"]) for r in summary["table"]} == {
        (p, n) for p in ("fnn6", "fnn7") for n in (20, 40)
    }
    assert (w / "study" / "samples.png").exists() and "Answer" in (w / "study" / "SAMPLES.md").read_text()


def test_reproduce_tiny(workdir):
    out = workdir / "results"
    argv = [
        "reproduce",
        "--out",
        out,
        "--n",
        4,
        "--seeds",
        2,
        "--presets",
        "fnn1,fnn7,mlp",
        "--epochs",
        5,
        "--samples",
        60,
        "--workers",
        1,
        "--quiet",
    ]
    assert run(*argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["controllers"]) == {"fnn1", "fnn7", "mlp"}
    assert len(summary["controllers"]["fnn1"]["final_rms"]["per_seed"]) == 2
    assert summary["scenarios"]["n"] == 4
    from nfarm import load_policy

    for name in ("fnn1", "fnn7", "mlp"):
        card = load_policy(str(out / "models" / f"{name}.npz")).card
        assert card["evaluation"]["scenarios"] == {"n": 4, "seed": 2026} and card["evaluation"]["n"] == 4
        judge_file(
            json.loads((out / "scenarios.json").read_text()),
            json.loads((out / "trajectories" / f"{name}.json").read_text()),
        )
    for figure in ("fig10_rms_error", "fig12_outcomes", "fig11_runs", "mf_fnn7"):
        assert (out / "figures" / f"{figure}.png").exists()
    assert "paper" in (out / "REPORT.md").read_text()


def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"task": "kelly1996", "scenarios": [{"id": 0}]}')
    out = tmp_path / "out.json"
    for argv in (
        ["rollout", "--policy", "greedy", "--scenarios", bad, "--out", out],
        ["rollout", "--policy", tmp_path / "missing.npz", "--scenarios", bad, "--out", out],
    ):
        proc = subprocess.run([sys.executable, "-m", "nfarm.apps.cli", *map(str, argv)], capture_output=True, text=True)
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("nfarm: error:")
        assert not out.exists()


def test_existing_output_is_kept_when_input_is_bad(tmp_path):
    out = tmp_path / "out.json"
    out.write_text("precious")
    (tmp_path / "bad.json").write_text("{")
    assert run("rollout", "--policy", "greedy", "--scenarios", tmp_path / "bad.json", "--out", out) == 2
    assert out.read_text() == "precious"
    assert list(tmp_path.iterdir()) == sorted(tmp_path.iterdir()) and len(list(tmp_path.iterdir())) == 2


def test_same_seed_same_bytes(tmp_path):
    """Every sampling command, run twice with the same seed, writes byte-identical files."""
    for k in (1, 2):
        w = tmp_path / str(k)
        assert run("scenarios", "--n", 3, "--seed", 5, "--out", w / "s.json", "--quiet") == 0
        assert run("demos", "--out", w / "d.npz", "--samples", 50, "--seed", 2, "--workers", 1, "--quiet") == 0
        assert (
            run(
                "train",
                "--preset",
                "fnn3",
                "--data",
                w / "d.npz",
                "--out",
                w / "m.npz",
                "--epochs",
                10,
                "--seed",
                3,
                "--quiet",
            )
            == 0
        )
        assert (
            run("rollout", "--policy", w / "m.npz", "--scenarios", w / "s.json", "--out", w / "r.json", "--quiet") == 0
        )
    for name in ("s.json", "d.npz", "m.npz", "r.json"):
        assert (tmp_path / "1" / name).read_bytes() == (tmp_path / "2" / name).read_bytes(), name


def test_a_closed_pipe_ends_a_command_quietly(tiny_model, tmp_path):
    """`nfarm info M | head -0`: the reader is gone before the command prints; no traceback, exit 141."""
    import subprocess
    import sys

    path = tmp_path / "m.npz"
    tiny_model.save(path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "nfarm.apps.cli", "info", str(path), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # before the child has even imported nfarm
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141
    assert b"Traceback" not in err and b"Exception ignored" not in err


def test_reproduce_report_shows_the_flagships_heuristics_ablation(workdir, tiny_model, rng):
    from nfarm.experiments.reproduce import report_markdown
    from nfarm.running.evaluate import heuristics_ablation
    from nfarm.world.scenarios import sample_scenarios

    out = workdir / "results"
    argv = ["reproduce", "--out", out, "--n", 3, "--seeds", 1, "--presets", "fnn1", "--epochs", 3, "--samples", 40]
    assert run(*argv, "--workers", 1, "--quiet") == 0
    summary = json.loads((out / "summary.json").read_text())
    scenarios = sample_scenarios(6, rng=rng)
    ablation = heuristics_ablation(tiny_model, scenarios, np.ones(6, bool))
    assert list(ablation) == ["all", *(f"without {h}" for h in HEURISTICS), "none"]
    assert all(abs(sum(f.values()) - 1) < 1e-12 for f in ablation.values())
    summary["baselines"]["flagship"] = summary["baselines"]["greedy"]
    spec = {"n_sets": 15, "hidden": 256, "members": 2, "layers": 2}
    summary["flagship"] = {"expert_labels": 1, "train_seconds": 1.0, "heuristics": list(HEURISTICS), "spec": spec}
    summary["flagship"]["runtime_ablation"] = ablation
    report = report_markdown(summary)
    assert "a committee of 2 rule bases of 2 hidden layers of 256 nodes" in report
    assert "## The flagship's heuristics, each removed at run time" in report
    assert f"| without approach | {100 * ablation['without approach']['success']:.1f} |" in report
