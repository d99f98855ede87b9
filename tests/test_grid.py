"""Study grids: spec validation, resumable runs, failing cells, every recipe, and local == Ray."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nfarm.apps.cli import main
from nfarm.errors import InputError, NfarmError
from nfarm.experiments import engine
from nfarm.experiments.engine import Cell, load_spec, run_study, spec_from_dict

STUDIES = Path(__file__).resolve().parents[1] / "studies"

TINY = """
name = "tiny"
[grid]
presets = ["fnn1", "fnn2"]
samples = [40]
seeds = [0, 1]
[train]
epochs = 5
[evaluation]
scenarios = 3
scenario_seed = 7
[[figures]]
file = "lines.png"
x = "preset"
y = ["success", "final_rms"]
[[figures]]
file = "outcomes.png"
kind = "outcomes"
"""


def tiny(tmp_path, text=TINY):
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return load_spec(path)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_shipped_specs_load_with_their_grids():
    paper = load_spec(STUDIES / "paper.toml")
    assert len(paper.cells()) == 8 * 10 and paper.demo_seed == 0 and paper.n_scenarios == 1000
    assert set(paper.presets) == {"fnn1", "fnn2", "fnn3", "fnn4", "fnn5", "fnn6", "fnn7", "mlp"}
    from nfarm.experiments.reproduce import ReproduceSettings

    reproduced = ReproduceSettings(seeds=tuple(range(10))).to_spec()  # nfarm reproduce --seeds 10
    assert [c.key(paper) for c in paper.cells()] == [c.key(reproduced) for c in reproduced.cells()]
    assert paper.keep_models and reproduced.keep_models and paper.name == reproduced.name
    samples = load_spec(STUDIES / "samples.toml")
    from nfarm.experiments.study import SampleStudySettings

    quick = SampleStudySettings().to_spec()
    assert (samples.presets, samples.samples, samples.seeds, samples.train, samples.n_scenarios) == (
        quick.presets,
        quick.samples,
        quick.seeds,
        quick.train,
        quick.n_scenarios,
    )
    assert [c.key(samples) for c in samples.cells()] == [c.key(quick) for c in quick.cells()]
    assert len(load_spec(STUDIES / "smoke.toml").cells()) == 16


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[grid\npresets = 1", "invalid TOML"),
        ('name = "x"', "[grid]: missing table"),
        ('[grid]\npresets = ["fnn9"]\nsamples = [10]', "[grid] presets: unknown preset 'fnn9'"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [0]', "[grid] samples: sample counts must be at least 1"),
        ('[grid]\npresets = ["fnn1"]\nsamples = ["10"]', "[grid] samples: must be a non-empty list of ints"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\nsizes = [1]', "[grid] sizes: unknown key"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\nrecipes = ["magic"]', "unknown recipe 'magic'"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[train]\nepochs = "many"', "[train] epochs: expected int"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[train]\nepochs = 0', "[train]: epochs must be >= 1"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[dagger]\nheuristics = ["x"]', "unknown heuristic"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[evaluation]\nscenarios = -1', "[evaluation] scenarios"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[[figures]]\nfile = "../x.png"', "[[figures]] 1 file"),
        ('task = "mars"\n[grid]\npresets = ["fnn1"]\nsamples = [10]', "task: unknown task 'mars'"),
        ('keep_models = 1\n[grid]\npresets = ["fnn1"]\nsamples = [10]', "keep_models: must be true or false"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[data]\nteacher = "person"', "unknown teacher 'person'"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[evaluation]\nnoise = [0.01]', "[evaluation] noise"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[evaluation]\nnoise_seed = 0.5', "[evaluation] noise_seed"),
        ('[grid]\npresets = ["fnn1"]\nsamples = [10]\n[[figures]]\nfile = "a.png"\ny = ["speed"]', "1 y: must be"),
    ],
)
def test_bad_specs_name_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_spec(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)


def test_bad_spec_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "bad.toml").write_text('[grid]\npresets = ["fnn9"]\nsamples = [10]\n')
    argv = ["study", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "out")]
    proc = subprocess.run([sys.executable, "-m", "nfarm.apps.cli", *argv], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and "unknown preset 'fnn9'" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_cell_keys_change_with_any_setting():
    spec = spec_from_dict({"grid": {"presets": ["fnn1"], "samples": [10]}})
    other = spec_from_dict({"grid": {"presets": ["fnn1"], "samples": [10]}, "train": {"epochs": 3}})
    cell = Cell("fnn1", "plain", 10, 0)
    assert cell.key(spec).startswith("fnn1-plain-n10-s0-") and cell.key(spec) != cell.key(other)
    grid_only = {"grid": {"presets": ["fnn1"], "samples": [10]}}
    defaults = spec_from_dict({**grid_only, "task": "kelly1996", "data": {"teacher": "expert"}})
    assert cell.key(defaults) == cell.key(spec), "a setting at its default leaves the key as it was"
    worlds = [
        {**grid_only, "task": "kelly1996-clutter"},
        {**grid_only, "data": {"teacher": "keyboard"}},
        {**grid_only, "evaluation": {"noise": [0.01, 0.02]}},
        {**grid_only, "evaluation": {"noise": [0.01, 0.02], "noise_seed": 1}},
    ]
    keys = {cell.key(spec_from_dict(world)) for world in worlds}
    assert len(keys) == len(worlds) and cell.key(spec) not in keys


def test_a_grid_that_keeps_its_models_writes_them_and_redoes_a_cell_whose_files_changed(tmp_path):
    text = "keep_models = true" + TINY.replace("scenario_seed = 7", "scenario_seed = 7\nnoise = [0.01, 0.02]")
    text = text.replace("[train]", '[data]\nteacher = "field"\n[train]')
    spec, out = tiny(tmp_path, text), tmp_path / "out"
    assert spec.keep_models and spec.noise == (0.01, 0.02) and spec.teacher == "field"
    run_study(spec, out, workers=1, progress=False)
    from nfarm.learning.demos import Demonstrations

    for seed in (0, 1):  # each cell's own seed draws its set, from the teacher's successful runs
        assert Demonstrations.load(out / "demos" / f"seed{seed}-40-field.npz").settings["teacher"] == "field"
    models = sorted(p.name for p in (out / "models").iterdir())
    assert models == ["fnn1-seed1.npz", "fnn1.npz", "fnn2-seed1.npz", "fnn2.npz"]
    assert sorted(p.name for p in (out / "trajectories").iterdir()) == ["fnn1.json", "fnn2.json"]
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    card = NeuroFuzzyController.load(out / "models" / "fnn2.npz").card["evaluation"]
    assert card["scenarios"] == {"seed": 7, "n": 3, "noise": [0.01, 0.02], "noise_seed": 0}
    (out / "trajectories" / "fnn1.json").write_text("{}")
    redo = run_study(spec, out, workers=1, progress=False)
    assert (redo.ran, redo.skipped) == (1, 3) and (out / "trajectories" / "fnn1.json").stat().st_size > 2


def test_a_study_writes_one_row_per_cell_and_a_rerun_skips_finished_cells(tmp_path):
    spec, out = tiny(tmp_path), tmp_path / "out"
    first = run_study(spec, out, workers=1, progress=False)
    assert (first.ran, first.skipped, first.failed) == (4, 0, [])
    rows = read_csv(out / "results.csv")
    assert [(r["preset"], r["seed"], r["status"]) for r in rows] == [
        ("fnn1", "0", "ok"),
        ("fnn1", "1", "ok"),
        ("fnn2", "0", "ok"),
        ("fnn2", "1", "ok"),
    ]
    for r in rows:
        rates = [float(r[k]) for k in ("success", "collision", "joint_limit", "timeout")]
        assert abs(sum(rates) - 1) < 1e-12 and int(r["n"]) == 3 and float(r["final_rms"]) > 0
    cell = json.loads(next((out / "cells").glob("fnn1-plain-n40-s0-*.json")).read_text())
    assert cell["settings"]["resolved"]["epochs"] == 5 and "torch" in cell["versions"] and cell["host"]
    table = {(t["preset"], t["seeds"]) for t in json.loads((out / "study.json").read_text())["table"]}
    assert table == {("fnn1", 2), ("fnn2", 2)}
    assert "| fnn2 | plain | 40 | 2 |" in (out / "TABLE.md").read_text()
    for name in ("lines.png", "outcomes.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    before = (out / "results.csv").read_bytes()

    again = run_study(spec, out, workers=1, progress=False)
    assert (again.ran, again.skipped) == (0, 4) and (out / "results.csv").read_bytes() == before

    # an interrupted cell leaves no file (or a damaged one): only it is run again, with the same numbers
    files = sorted((out / "cells").glob("*.json"))
    files[0].unlink()
    files[3].write_text('{"status": "ok", "preset"')
    redo = run_study(spec, out, workers=2, progress=False)
    assert (redo.ran, redo.skipped) == (2, 2) and (out / "results.csv").read_bytes() == before


def test_a_failing_cell_is_reported_and_the_others_finish(tmp_path, monkeypatch):
    spec, out = tiny(tmp_path), tmp_path / "out"
    real = engine.run_cell

    def flaky(cell, spec, shared):
        if cell.preset == "fnn2" and cell.seed == 1:
            raise RuntimeError("out of memory\non this node")
        return real(cell, spec, shared)

    monkeypatch.setattr(engine, "run_cell", flaky)
    result = run_study(spec, out, workers=1, progress=False)
    assert [r["cell"].split("-")[0] + r["cell"].split("-")[3] for r in result.failed] == ["fnn2s1"]
    assert result.failed[0]["error"] == "RuntimeError: out of memory on this node"
    rows = read_csv(out / "results.csv")
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "failed"] and rows[3]["success"] == ""
    assert {t["preset"]: t["seeds"] for t in result.table} == {"fnn1": 2, "fnn2": 1}
    assert "## Failed cells" in (out / "TABLE.md").read_text()

    monkeypatch.setattr(engine, "run_cell", real)
    retry = run_study(spec, out, workers=1, progress=False)
    assert (retry.ran, retry.skipped, retry.failed) == (1, 3, [])


def test_every_recipe_in_one_tiny_grid(tmp_path):
    text = """
[grid]
presets = ["fnn2"]
samples = [40]
recipes = ["plain", "heuristics", "learned", "dagger"]
[train]
epochs = 5
[dagger]
iterations = 1
scenarios_per_iteration = 2
candidates_per_iteration = 4
expert_scenarios = 1
first_epochs = 2
epochs = 1
polish_epochs = 1
[evaluation]
scenarios = 3
"""
    result = run_study(tiny(tmp_path, text), tmp_path / "out", workers=1, progress=False)
    assert result.failed == []
    rows = {r["recipe"]: r for r in result.rows}
    assert rows["plain"]["final_rms"] == rows["heuristics"]["final_rms"]  # the same model, run with its layers
    assert rows["heuristics"]["collision"] == rows["heuristics"]["joint_limit"] == 0.0
    assert rows["learned"]["final_rms"] != rows["plain"]["final_rms"]
    assert rows["dagger"]["expert_labels"] > 0 and rows["plain"]["expert_labels"] == 0
    assert rows["dagger"]["settings"]["resolved"]["iterations"] == 1


def test_parquet_holds_the_csv_rows(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    spec, out = tiny(tmp_path), tmp_path / "out"
    run_study(spec, out, workers=1, progress=False)
    table = pq.read_table(out / "results.parquet").to_pylist()
    rows = read_csv(out / "results.csv")
    assert [t["cell"] for t in table] == [r["cell"] for r in rows]
    assert [repr(t["success"]) for t in table] == [r["success"] for r in rows]


def test_ray_missing_says_which_extra_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(NfarmError, match=r"nfarm\[ray\]"):
        run_study(tiny(tmp_path), tmp_path / "out", backend="ray", workers=1, progress=False)


def test_local_and_ray_write_the_same_results(tmp_path):
    """The same tiny grid on one local process and on a local Ray instance of two workers."""
    spec = tiny(tmp_path)
    assert (
        main(["study", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "local"), "--workers", "1", "--quiet"]) == 0
    )
    ray_result = run_study(spec, tmp_path / "ray", backend="ray", workers=2, progress=False)
    assert ray_result.ran == 4 and ray_result.failed == []
    assert (tmp_path / "local" / "results.csv").read_bytes() == (tmp_path / "ray" / "results.csv").read_bytes()


def test_mean_ci_is_students_t_interval_for_any_number_of_seeds():
    """The half-width is t(0.975, n-1) s / sqrt(n): 12.706 for two seeds, 2.228 for eleven (not 1.96)."""
    from nfarm.experiments.engine import mean_ci

    assert mean_ci([0.5]) == (0.5, 0.0)
    mean, half = mean_ci([0.0, 1.0])
    assert mean == 0.5 and abs(half - 12.7062047 * np.std([0.0, 1.0], ddof=1) / np.sqrt(2)) < 1e-6
    values = list(np.linspace(0.0, 1.0, 11))
    _, half = mean_ci(values)
    assert abs(half - 2.2281389 * np.std(values, ddof=1) / np.sqrt(11)) < 1e-6
