import json
import sys

import numpy as np
import pytest

from nfarm.bench import BenchResult, BenchSettings, Timer, peer_rows, peer_rules, run_bench
from nfarm.cli import main
from nfarm.fuzzy import preset
from nfarm.network import NeuroFuzzyController, n_inputs, n_outputs

TINY = BenchSettings(rollout_scenarios=4, expert_scenarios=1, repeats=1, min_seconds=0.0, batches=(10, 100))


@pytest.fixture(scope="module")
def fnn1():
    rng = np.random.default_rng(3)
    spec = preset("fnn1")
    return NeuroFuzzyController(
        spec,
        rng.normal(0, 1, (spec.hidden, n_inputs(spec))),
        rng.normal(0, 1, spec.hidden),
        rng.normal(0, 1, (n_outputs(spec), spec.hidden)),
        rng.normal(0, 1, n_outputs(spec)),
    )


def test_peer_rule_base_has_the_issue_shape():
    rules = peer_rules()
    assert len(rules) == 27
    assert {i for inputs, _, _, _ in rules for i in inputs} == set(range(7))
    assert {(out, term) for _, _, out, term in rules} == {(j, t) for j in range(3) for t in range(3)}


def test_peers_decide(rng):
    from nfarm.bench import _simpful_decide, _simpful_system, _skfuzzy_controller, _skfuzzy_decide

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
    assert all(r.value > 0 and np.isfinite(r.value) for r in result.rows)
    assert set(result.ratios()) == {
        "batch 1: scikit-fuzzy time / ours",
        "batch 1: torch eager time / ours",
    }  # the batch-100000 ratio needs that batch
    assert json.loads(json.dumps(result.to_json()))["rows"][0]["name"] == "ours, batch 1"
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
