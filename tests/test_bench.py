import dataclasses
import json
import sys

import numba
import numpy as np
import pytest

from nfarm.apps.cli import main
from nfarm.control.fuzzy import preset
from nfarm.control.heuristics import HEURISTICS
from nfarm.control.network import RuleNetwork, n_inputs, n_outputs
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.experiments.bench import BenchResult, BenchSettings, Timer, peer_rows, peer_rules, run_bench

TINY = BenchSettings(rollout_scenarios=4, expert_scenarios=1, repeats=1, min_seconds=0.0, batches=(10, 100))


@pytest.fixture(scope="module")
def fnn1():
    rng = np.random.default_rng(3)
    spec = preset("fnn1")
    return NeuroFuzzyController(
        RuleNetwork(
            spec,
            rng.normal(0, 1, (spec.hidden, n_inputs(spec))),
            rng.normal(0, 1, spec.hidden),
            rng.normal(0, 1, (n_outputs(spec), spec.hidden)),
            rng.normal(0, 1, n_outputs(spec)),
        )
    )


def test_peer_rule_base_has_the_issue_shape():
    rules = peer_rules()
    assert len(rules) == 27
    assert {i for inputs, _, _, _ in rules for i in inputs} == set(range(7))
    assert {(out, term) for _, _, out, term in rules} == {(j, t) for j in range(3) for t in range(3)}


def test_peers_decide(rng):
    from nfarm.experiments.bench import _simpful_decide, _simpful_system, _skfuzzy_controller, _skfuzzy_decide

    x = rng.uniform(0, 1, (20, 7))
    out = np.array(_skfuzzy_decide(_skfuzzy_controller(peer_rules()), x))
    assert out.shape == (3, 20) and np.all((out >= 0) & (out <= 1))
    for kind in ("Sugeno", "Mamdani"):
        y = _simpful_decide(_simpful_system(peer_rules(), kind), kind, x[0])
        assert set(y) == {"y0", "y1", "y2"} and all(0 <= v <= 1 for v in y.values())


def test_bench_measures_every_row(fnn1):  # a few seconds: one `nfarm rollout` process
    result = run_bench(TINY, model=fnn1, say=lambda m: None)
    names = [r.name for r in result.rows]
    for want in (
        "ours, batch 1",
        "ours, batch 100",
        "torch eager forward, batch 1",
        "NumPy float32 MLP, batch 100",
    ):
        assert want in names
    assert "simpful Mamdani" in names and "nfarm rollout fnn1, 4 scenarios" in names
    assert "expert, plan one scenario, the arrays of the world before reused (median)" in names
    assert all(r.value > 0 and np.isfinite(r.value) for r in result.rows)
    assert set(result.ratios()) == {
        "batch 1: scikit-fuzzy time / ours",
        "batch 1: torch eager time / ours",
    }  # the batch-100000 ratio needs that batch
    rows = json.loads(json.dumps(result.to_json()))["rows"]
    assert [r["name"] for r in rows[:3]] == [
        "machine: NumPy float32 matrix product",
        "machine: float32 read from one core's cache",
        "ours, batch 1",
    ]
    assert "floor: 805 multiply-adds (1 pass)" in rows[2]["note"]  # 35 hidden x (14 input rows + 9 outputs)
    assert "us to read them (1 core)" in rows[2]["note"]
    assert "| ours, batch 1 |" in result.table()


def test_bench_without_the_peers_says_so(monkeypatch, rng):
    monkeypatch.setitem(sys.modules, "skfuzzy", None)  # import fails as if not installed
    monkeypatch.setitem(sys.modules, "simpful", None)
    result = BenchResult({}, {})
    peer_rows(result, rng, Timer(TINY))
    assert result.rows == []
    assert any("nfarm[bench]" in note for note in result.notes)


def test_bench_cli_rejects_a_missing_model(tmp_path, capsys):
    assert main(["bench", "--quick", "--model", str(tmp_path / "none.npz"), "--out", str(tmp_path / "b.json")]) == 2
    assert "none.npz" in capsys.readouterr().err and not (tmp_path / "b.json").exists()


def test_the_flagship_rows_state_their_floor(tiny_model, monkeypatch):
    """A committee with memory gets its batch-1 and large-batch rows, the bare forward of its rule
    bases and, without ONNX Runtime, a note saying so; the floors count its multiply-adds."""
    from nfarm.control.network import committee
    from nfarm.experiments import bench

    preset_sets = dataclasses.replace(tiny_model.network, input_centres=None)
    flagship = tiny_model.with_(network=committee([preset_sets] * 2), heuristics=HEURISTICS)
    assert bench.multiply_adds(flagship) == 2 * 16 * (14 + 0 + 15)  # two members: 14 input rows, 15 outputs
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    result = BenchResult({}, {})
    obs = bench._observations(100, np.random.default_rng(0))
    bench._flagship_rows(result, flagship, obs, TINY, Timer(TINY), peak=bench.Peaks(1e11, 5e10))
    names = [r.name for r in result.rows]
    assert names == [
        "flagship + 5 layers, batch 1",
        "flagship + 6 heuristics and memory, batch 1",
        "flagship + 6 heuristics and memory, batch 100",
        "flagship + 5 layers, batch 100",
        "NumPy float32 forward of the flagship's rule bases, batch 100",
    ]
    assert all(r.value > 0 and np.isfinite(r.value) for r in result.rows)
    cores = min(2, numba.get_num_threads())  # the committee's two rule bases shared out between the cores
    reading = 2 * 4 * 928 / (cores * 5e10)  # two passes of 3,712 bytes of float32 weights
    assert (
        "floor: 1,856 multiply-adds (2 passes), 4 kB of weights, 0.04 us at the machine's peak, "
        f"{1e6 * reading:.2f} us to read them ({cores} core{'s' * (cores > 1)})"
    ) in result.rows[0].note
    assert any("ONNX Runtime rows skipped" in note for note in result.notes)
    forward, x, size = bench.numpy_forward(flagship, obs)
    assert size == "2 x 35-16-15 sigmoid" and forward(x).shape == (2, 100, 15)
    filtering = BenchResult({}, {})
    bench._flagship_rows(
        filtering, flagship.with_(sensor_filter=True), obs, TINY, Timer(TINY), peak=bench.Peaks(1e11, 5e10)
    )
    behind = [r.name for r in filtering.rows if "sensor filter" in r.name]
    assert behind == [f"flagship + 6 heuristics and memory behind its sensor filter, batch {n}" for n in (1, 100)]


def test_the_targets_table_leaves_out_what_a_run_did_not_measure():
    from nfarm.experiments.bench import targets_markdown

    peak = {"name": "machine: NumPy float32 matrix product", "value": 250.0, "unit": "GFLOP/s", "note": ""}
    read = {"name": "machine: float32 read from one core's cache", "value": 80.0, "unit": "GB/s", "note": ""}
    one = {
        "name": "flagship + 6 heuristics and memory, batch 1",
        "value": 19.5,
        "unit": "us/decision",
        "note": "floor: 10 multiply-adds (2 passes), 1 kB of weights, 0.01 us at the machine's peak, "
        "0.02 us to read them (2 cores)",
    }
    expert = {"name": "expert, plan one scenario (median)", "value": 4.2, "unit": "ms", "note": "20 scenarios"}
    rows = [peak, read, one, expert]
    table = targets_markdown({"settings": {"expert_scenarios": 20}, "rows": rows, "ratios": {}})
    assert table.splitlines()[2:] == [
        "| machine: NumPy float32 matrix product | 250 GFLOP/s |  |  |",
        "| machine: float32 read from one core's cache | 80 GB/s |  |  |",
        "| flagship + 6 heuristics and memory, batch 1 | 19.5 µs | 10 multiply-adds (2 passes), 1 kB of weights: "
        "0.01 µs computing, 0.02 µs reading | at most 20 µs: **met** |",
        "| expert, plan one scenario (median of 20) | 4.2 ms |  | at most 5 ms: **met** |",
    ]
