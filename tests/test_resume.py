"""Interrupted long commands: nothing half-written, and a rerun reuses what was finished."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nfarm.apps.cli import main
from nfarm.experiments import engine
from nfarm.experiments.reproduce import ReproduceSettings, reproduce

TINY = ReproduceSettings(seeds=(0, 1), n_scenarios=3, samples=30, epochs=5, presets=("fnn1", "mlp"), workers=1)
TIMING_KEYS = {"timings_seconds", "train_seconds_mean", "decisions_per_second", "seconds", "train_seconds"}


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _counting_cells(monkeypatch, fail_at=None):
    calls = []
    real = engine.run_cell

    def cell(cell, spec, shared):
        calls.append((cell.preset, cell.seed))
        if len(calls) == fail_at:
            raise KeyboardInterrupt
        return real(cell, spec, shared)

    monkeypatch.setattr(engine, "run_cell", cell)
    return calls


def _records(out):
    """The grid's checkpoints of a run, each without its settings' digest."""
    return {p.name.rsplit("-", 1)[0] for p in (out / "cells").iterdir()}


def test_interrupted_reproduce_resumes_to_the_same_results(tmp_path, monkeypatch):
    reference = tmp_path / "reference"
    reproduce(reference, TINY, progress=False)

    out = tmp_path / "resumed"
    calls = _counting_cells(monkeypatch, fail_at=3)
    with pytest.raises(KeyboardInterrupt):
        reproduce(out, TINY, progress=False)
    assert calls == [("fnn1", 0), ("fnn1", 1), ("mlp", 0)]
    assert not list(out.rglob("*.tmp")) and not (out / "summary.json").exists()
    assert _records(out) == {"demos", "fnn1-plain-n30-s0", "fnn1-plain-n30-s1"}

    calls = _counting_cells(monkeypatch)
    summary = reproduce(out, TINY, progress=False)
    assert calls == [("mlp", 0), ("mlp", 1)], "finished controllers must be reused, not trained again"
    assert _without_timings(summary) == _without_timings(json.loads((reference / "summary.json").read_text()))
    done, ref = _files(out), _files(reference)
    for name in ref:
        if name.startswith(("models/", "trajectories/", "demos", "scenarios")):
            assert done[name] == ref[name], name

    calls = _counting_cells(monkeypatch)
    reproduce(
        out, ReproduceSettings(**{**TINY.__dict__, "epochs": 6, "seeds": (0,), "presets": ("fnn1",)}), progress=False
    )
    assert calls == [("fnn1", 0)], "a finished controller trained with other settings must be trained again"

    calls = _counting_cells(monkeypatch)
    assert _without_timings(reproduce(out, TINY, progress=False)) == _without_timings(summary)
    assert calls == [("fnn1", 0)], "a kept model that another run overwrote must be made again"
    assert (out / "models" / "fnn1.npz").read_bytes() == ref["models/fnn1.npz"]


def test_a_damaged_checkpoint_is_recomputed(tmp_path, monkeypatch):
    out = tmp_path / "results"
    settings = ReproduceSettings(**{**TINY.__dict__, "seeds": (0,), "presets": ("fnn1",)})
    reproduce(out, settings, progress=False)
    (record,) = (out / "cells").glob("fnn1-plain-*-s0-*.json")
    record.write_text("{ truncated")
    (out / "trajectories" / "fnn1.json").unlink()
    calls = _counting_cells(monkeypatch)
    reproduce(out, settings, progress=False)
    assert calls == [("fnn1", 0)] and (out / "trajectories" / "fnn1.json").exists()


def test_sigterm_stops_reproduce_cleanly_and_a_rerun_finishes(tmp_path):
    out = tmp_path / "results"
    argv = ["reproduce", "--out", out, "--n", 4, "--seeds", 3, "--presets", "fnn1,fnn2", "--epochs", 200]
    argv += ["--samples", 60, "--workers", 1, "--quiet"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "nfarm.apps.cli", *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ},
    )
    deadline = time.monotonic() + 240
    while not list(out.glob("cells/fnn1-plain-*-s0-*.json")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "reproduce ended before it could be interrupted: " + proc.stderr.read()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("nfarm: terminated")
    assert not list(out.rglob("*.tmp")) and not (out / "summary.json").exists()
    assert main([str(a) for a in argv]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["controllers"]["fnn2"]["final_rms"]["per_seed"]) == 3


def test_the_flagship_checkpoint_changes_with_the_safety_layers(monkeypatch):
    """A rerun after a change to a layer's constant trains the flagship again, not reuses it."""
    from nfarm.control import reactive
    from nfarm.experiments.reproduce import flagship_settings
    from nfarm.learning.dagger import DaggerSettings

    spec = TINY.to_spec()

    def key(dagger):
        return engine.checkpoint(Path("out"), "flagship", flagship_settings(dagger, spec))

    before = key(DaggerSettings())
    assert key(DaggerSettings(workers=7)) == before
    layers = reactive.LAYER_SETTINGS
    monkeypatch.setattr(
        reactive, "LAYER_SETTINGS", dataclasses.replace(layers, slide_clearance=layers.slide_clearance * 2)
    )
    changed = key(DaggerSettings())
    assert changed != before
    layers = reactive.LAYER_SETTINGS  # then the layers' reactive step
    monkeypatch.setattr(
        reactive, "LAYER_SETTINGS", dataclasses.replace(layers, repulsion_gain=layers.repulsion_gain * 2)
    )
    assert key(DaggerSettings()) != changed
