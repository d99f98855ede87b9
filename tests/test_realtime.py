"""The compiled real-time path against its sources of truth: the PyTorch module and the NumPy heuristics.

The compiled rule bases run in float32: their commands agree with the float64 sources to FLOAT32;
the compiled heuristics agree with the NumPy layers over the same commands to 1e-9.
"""

import dataclasses
from dataclasses import fields, replace

import numba
import numpy as np
import pytest
import torch

from nfarm.control import reactive, realtime
from nfarm.control.controllers import PotentialField
from nfarm.control.export import random_memories
from nfarm.control.fuzzy import FuzzySpec, input_normalizer, preset
from nfarm.control.heuristics import HEURISTICS, drive, guard, start_runs
from nfarm.control.network import RuleNetwork, committee, decode_outputs, n_inputs, n_outputs
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.control.reactive import LAYER_SETTINGS, LayerSettings
from nfarm.control.realtime import PARALLEL_ROWS
from nfarm.learning.train import torch_triangular
from nfarm.world.task import KELLY1996 as T

FLOAT32 = {"rtol": 0, "atol": 1e-6}  # [rad] commands of float32 rule bases (measured: 2e-8; the step bound is 0.05)


def random_controller(rng, spec, learned_centres=False, heuristics=()):
    return NeuroFuzzyController(random_network(rng, spec, learned_centres), heuristics=heuristics)


def random_network(rng, spec, learned_centres=False):
    centres = None
    if learned_centres:
        gaps = rng.uniform(0.2, 1.0, (7, spec.n_sets - 1))
        centres = np.concatenate([np.zeros((7, 1)), np.cumsum(gaps / gaps.sum(1, keepdims=True), axis=1)], axis=1)
        centres[:, -1] = 1.0
    deep = spec.layers - 1
    return RuleNetwork(
        spec,
        rng.normal(0, 1.5, (spec.hidden, n_inputs(spec))),
        rng.normal(0, 0.5, spec.hidden),
        rng.normal(0, 1.5, (n_outputs(spec), spec.hidden)),
        rng.normal(0, 0.5, n_outputs(spec)),
        input_centres=centres,
        wh=rng.normal(0, 3 / np.sqrt(spec.hidden), (deep, spec.hidden, spec.hidden)),
        bh=rng.normal(0, 0.5, (deep, spec.hidden)),
    )


def bouncing_controller(rng, spec, heuristics):
    """Joint 1 at full speed toward theta1 = 1.5 from either side (a two-point cycle around it),
    joints 2 and 3 still, under small random weights."""
    network = random_network(rng, spec)
    w1, b1, w2, b2 = network.w1 * 0.1, network.b1 * 0.1, network.w2 * 0.1, network.b2 * 0.1
    n, sharp, middle = spec.n_sets, 400.0, 1.5 / np.pi
    w1[0] = 0.0
    w1[0, :n] = sharp * spec.input_centres()[0]  # memberships' centroid is the normalised theta1
    b1[0] = -sharp * middle  # hidden node 0: theta1 above 1.5
    w2[:, 0], b2[:] = 0.0, -30.0
    w2[n - 1, 0], b2[n - 1] = -60.0, 30.0  # the largest step while below
    w2[0, 0], b2[0] = 60.0, -30.0  # the most negative step while above
    b2[n + n // 2], b2[2 * n + n // 2] = 30.0, 30.0  # joints 2 and 3: the middle set, no move
    return NeuroFuzzyController(dataclasses.replace(network, w1=w1, b1=b1, w2=w2, b2=b2), heuristics=heuristics)


def near_obstacle_states(rng, n):
    """Random arms, a third of them at a joint limit, with the obstacle just off a link and goals
    anywhere: every heuristic has work."""
    theta = rng.uniform(T.qlim[:, 0], T.qlim[:, 1], (n, 3))
    rows, joints = np.arange(0, n, 3), rng.integers(0, 3, len(range(0, n, 3)))
    side = rng.integers(0, 2, len(rows))
    theta[rows, joints] = T.qlim[joints, side] + np.where(side == 0, 1, -1) * rng.uniform(0, 0.03, len(rows))
    points = T.fkine_all(theta)
    link = rng.integers(0, 3, n)
    t = rng.uniform(0, 1, n)[:, None]
    along = points[np.arange(n), link] * (1 - t) + points[np.arange(n), link + 1] * t
    direction = rng.normal(size=(n, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    obstacle = along + direction * rng.uniform(0.2, 0.35, (n, 1))
    goal = rng.uniform(-2.4, 2.4, (n, 2))
    return T.observe(theta, obstacle, goal)


def torch_act(model, obs):
    """The source of truth: the torch fuzzifier of learning/train.py, the torch module, then the defuzzifier."""
    u = torch.from_numpy(input_normalizer().transform(obs))
    centres = model.input_centres if model.input_centres is not None else model.spec.input_centres()
    x = u if not model.spec.fuzzy else torch_triangular(u, torch.from_numpy(centres)).reshape(len(obs), -1)
    with torch.no_grad():
        y = model.network.module()(x).numpy()
    return decode_outputs(model.spec, y.reshape(len(y), model.spec.members, -1).mean(axis=1))


def test_the_vectorised_sigmoid_is_within_float32_rounding_of_the_true_one(rng):
    """The hidden layers' sigmoid (float32 in and out) against float64's, saturated inputs and the
    clamp at +-87 included; a vector of any length, its scratch longer than it."""
    x = np.concatenate([rng.normal(0, 10, 100_000), np.linspace(-100, 100, 2001), [0.0, 87.0, -87.0, 1e30, -1e30]])
    v = x.astype(np.float32)
    realtime._sigmoids(v, np.empty(len(v) + 3, np.float32))
    truth = 1 / (1 + np.exp(-np.clip(x.astype(np.float32).astype(np.float64), -700, 700)))
    assert np.abs(v - truth).max() <= 2e-7
    assert np.all((v >= 0) & (v <= 1)) and v[-2] == 1 and v[-1] < 1e-37


@pytest.mark.parametrize(
    "spec, learned",
    [
        (preset("fnn1"), False),
        (preset("fnn7"), False),
        (FuzzySpec("fnn7-local", 15, 100, concentrated=True, defuzzifier="local"), False),
        (FuzzySpec("fnn4-local", 11, 85, defuzzifier="local"), True),
        (preset("fnn5"), True),
        (preset("mlp"), False),
        (FuzzySpec("deep", 7, 30, concentrated=True, defuzzifier="local", layers=3), True),
        (FuzzySpec("deep-mlp", 0, 20, layers=2), False),
    ],
)
def test_network_matches_the_torch_model(rng, spec, learned):
    model = random_controller(rng, spec, learned)
    obs = np.concatenate([near_obstacle_states(rng, 300), rng.uniform(-6, 6, (20, 7))])  # some outside the ranges
    expected = torch_act(model, obs)
    np.testing.assert_allclose(model.raw_act(obs), expected, **FLOAT32)
    np.testing.assert_allclose(model.act(obs), expected, **FLOAT32)  # no heuristics: the same


@pytest.mark.parametrize("defuzzifier", ["centroid", "local"])
@pytest.mark.parametrize(
    "names",
    [HEURISTICS, ("limits",), ("collisions",), ("oscillation",), ("limits", "collisions"), ("approach",), ("slide",)],
)
def test_heuristics_match_the_numpy_layer(rng, defuzzifier, names):
    spec = FuzzySpec("x", 7, 40, concentrated=True, defuzzifier=defuzzifier)
    model = (
        bouncing_controller(rng, spec, names) if "oscillation" in names else random_controller(rng, spec, False, names)
    )
    obs = near_obstacle_states(rng, 400)
    obs[::2, 0] = 1.5 + rng.uniform(-0.05, 0.05, 200)  # within a step of the cycle
    obs[1::4, 5:7] = rng.uniform(-0.2, 0.2, (100, 2))  # the goal within the approach radius
    obs = T.observe(*T.world_from_obs(obs))
    fast, reference = model.act(obs), model.numpy_act(obs)
    np.testing.assert_allclose(fast, guard(model.raw_act, obs, names), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast, reference, **FLOAT32)
    acted = np.any(np.abs(reference - model.numpy_raw_act(obs)) > 1e-9, axis=1)
    assert acted.sum() >= 8  # the layers changed commands
    # escape's last driver: the reactive step in the network's place, through the same layers
    reactive = guard(PotentialField().act, obs, names)
    np.testing.assert_allclose(model.reactive_act(obs), reactive, rtol=1e-9, atol=1e-12)
    if names == HEURISTICS:  # and the layers changed some of its steps
        assert np.any(np.abs(reactive - PotentialField().act(obs)) > 1e-9, axis=1).sum() >= 8


@pytest.mark.parametrize(
    "spec",
    [
        FuzzySpec("c", 7, 30, concentrated=True, defuzzifier="local"),
        FuzzySpec("deep", 7, 30, concentrated=True, defuzzifier="local", layers=2),
        preset("mlp"),
    ],
)
def test_a_committee_matches_the_torch_model_and_the_numpy_layer(rng, spec):
    network = committee([random_network(rng, spec) for _ in range(3)])
    model = NeuroFuzzyController(network, heuristics=HEURISTICS)
    assert model.spec.members == 3 and network.w2.shape == (3 * n_outputs(spec), 3 * spec.hidden)
    assert network.wh.shape == (spec.layers - 1, 3 * spec.hidden, 3 * spec.hidden)
    obs = near_obstacle_states(rng, 300)
    np.testing.assert_allclose(model.raw_act(obs), torch_act(model, obs), **FLOAT32)
    np.testing.assert_allclose(model.act(obs), model.numpy_act(obs), **FLOAT32)
    one = model.with_(network=network.member(1))
    assert one.spec.members == 1 and one.spec.hidden == spec.hidden
    alone = model.with_(network=committee([one.network] * 2))  # a committee of one rule base twice is that rule base
    np.testing.assert_allclose(alone.raw_act(obs), one.raw_act(obs), **FLOAT32)
    # escape's drivers: the committee, each rule base alone with the same layers, then the reactive step
    assert len(model.drivers) == 5 and len(one.with_(heuristics=HEURISTICS).drivers) == 2
    np.testing.assert_array_equal(model.drivers[2](obs), one.act(obs))


def test_a_committee_shared_out_between_the_cores_decides_as_one_core_does(rng, monkeypatch):
    """_act_split gives each core its own rule bases: the same numbers as the serial kernel, for
    every driver of escape's memory, at any batch size; a forked worker runs on one core."""
    from nfarm.running import parallel

    spec = FuzzySpec("deep", 7, 24, concentrated=True, defuzzifier="local", layers=2)
    members = [random_network(rng, spec) for _ in range(3)]
    model = NeuroFuzzyController(committee(members), heuristics=HEURISTICS)
    compiled = model.compiled
    obs = near_obstacle_states(rng, realtime.SPLIT_BLOCK + 37)
    memory = random_memories(len(obs), len(model.drivers), rng=rng)
    which = np.empty(len(obs), np.int64)
    assert realtime._remember(obs, memory.copy(), compiled.layers, compiled.layout, which)
    assert set(which) == {realtime.REACTIVE, 0, 1, 2, 3}
    alone = np.empty((len(obs), 3))
    realtime._act_serial(obs, which, compiled.params, compiled.layers, compiled.weights, compiled.layout, True, alone)
    shared = np.empty((len(obs), 3))
    args = compiled.params, compiled.layers, compiled.weights, compiled.layout
    realtime._act_split(obs, which, *args, True, shared, 2)
    np.testing.assert_array_equal(shared, alone)
    np.testing.assert_array_equal(compiled.act_with_memory(obs, memory)[0], alone)
    np.testing.assert_array_equal(compiled.act_with_memory(obs[7:8], memory[7:8])[0], alone[7:8])
    assert compiled._kernel(1, all_cores=False) == (realtime._act_split, (min(3, numba.get_num_threads()),))
    assert compiled.shares() == min(3, numba.get_num_threads())
    monkeypatch.setattr(parallel, "_forked", True)
    assert compiled._kernel(PARALLEL_ROWS, all_cores=True) == (realtime._act_serial, ())
    assert compiled.shares() == 1


def test_a_committee_on_the_cores_still_rolls_out_in_forked_workers(rng):
    """GNU OpenMP's threads, started here by the committee's kernel, do not survive a fork: the
    workers run on one core, with the same runs."""
    from nfarm.running.rollout import rollout
    from nfarm.world.scenarios import sample_scenarios

    spec = FuzzySpec("c", 7, 24, concentrated=True, defuzzifier="local")
    model = NeuroFuzzyController(committee([random_network(rng, spec) for _ in range(2)]), heuristics=HEURISTICS)
    scenarios = sample_scenarios(6, rng=np.random.default_rng(4))
    here = rollout(model, scenarios)
    there = rollout(model, scenarios, chunk_size=3, workers=2)
    assert all(np.array_equal(a, b) for a, b in zip(here.thetas, there.thetas, strict=True))


def test_batches_rows_and_threads_agree(rng):
    model = random_controller(rng, preset("fnn3"), heuristics=HEURISTICS)
    obs = near_obstacle_states(rng, PARALLEL_ROWS + 17)
    batch = model.act(obs)  # the parallel kernel
    np.testing.assert_array_equal(model.act(obs[:100]), batch[:100])  # the serial kernel
    np.testing.assert_array_equal(model.compiled.act(obs[:100], all_cores=True), batch[:100])
    np.testing.assert_array_equal(model.act(obs[5]), batch[5:6])
    assert batch.dtype == np.float64 and batch.shape == (len(obs), 3)
    assert np.all(np.abs(batch) <= T.max_step + 1e-15)


def test_a_flagship_sized_row_decides_alone_as_in_any_batch(rng):
    """Rule bases of the flagship's width (two hidden layers of 256): a row's decision has the same
    bits alone, in a short tile and in full tiles (the two loops of ``realtime._layer``)."""
    spec = FuzzySpec("wide", 7, 256, concentrated=True, defuzzifier="local", layers=2)
    model = NeuroFuzzyController(committee([random_network(rng, spec) for _ in range(2)]), heuristics=HEURISTICS)
    obs = near_obstacle_states(rng, 41)
    batch = model.act(obs)
    for n in (1, 2, 3, 5, 6, 9):
        np.testing.assert_array_equal(model.act(obs[:n]), batch[:n])
    np.testing.assert_array_equal(model.act(obs[38]), batch[38:39])


def test_the_kernels_take_the_layers_settings_as_they_are_now(rng, monkeypatch):
    """The settings travel in the parameter vector: a changed one reaches the cached kernels."""
    model = random_controller(rng, preset("fnn3"), heuristics=HEURISTICS)
    obs = near_obstacle_states(rng, 300)
    before = model.act(obs)
    monkeypatch.setattr(reactive, "LAYER_SETTINGS", replace(LAYER_SETTINGS, slide_clearance=0.02, repulsion_gain=0.3))
    changed = model.with_(heuristics=HEURISTICS)  # packed anew, with the settings of now
    after = changed.act(obs)
    np.testing.assert_allclose(after, guard(changed.raw_act, obs, HEURISTICS), rtol=1e-9, atol=1e-12)
    assert np.any(np.abs(after - before) > 1e-6, axis=1).sum() >= 10
    np.testing.assert_allclose(
        changed.reactive_act(obs), guard(PotentialField().act, obs, HEURISTICS), rtol=1e-9, atol=1e-12
    )


def test_the_kernels_read_the_layers_settings_by_name():
    """The kernels take LayerSettings as a record with a field per setting (no positions to keep in
    step), the controller's margin in ``margin``; another set of fields is another record type, so a
    cached kernel is never reused for it."""
    record = realtime.layer_record(0.03)[0]
    assert record.dtype.names == tuple(f.name for f in fields(LayerSettings))
    for f in fields(LayerSettings):
        expected = 0.03 if f.name == "margin" else getattr(LAYER_SETTINGS, f.name)
        np.testing.assert_array_equal(record[f.name], expected)
    before, original = realtime.layer_record(0.03).dtype, reactive.LAYER_SETTINGS
    try:
        reactive.LAYER_SETTINGS = replace(original, shorter=(0.5, 0.25, 0.125))
        assert realtime.layer_record(0.03).dtype != before
    finally:
        reactive.LAYER_SETTINGS = original


def test_a_controller_keeps_its_own_margin_in_the_kernels_as_in_numpy(rng):
    model = random_controller(rng, preset("fnn3"), heuristics=HEURISTICS)
    obs = near_obstacle_states(rng, 300)
    wide = model.with_(margin=0.06)
    np.testing.assert_allclose(wide.act(obs), guard(wide.raw_act, obs, HEURISTICS, margin=0.06), rtol=1e-9, atol=1e-12)
    assert np.any(np.abs(wide.act(obs) - model.act(obs)) > 1e-6, axis=1).sum() >= 10


@pytest.mark.parametrize("members", [1, 3])
def test_act_with_memory_is_escape_over_the_drivers(rng, members):
    """One compiled call does heuristics.drive over the controller's drivers, at any batch size."""
    spec = FuzzySpec("c", 7, 30, concentrated=True, defuzzifier="local", layers=2)
    model = NeuroFuzzyController(committee([random_network(rng, spec) for _ in range(members)]), heuristics=HEURISTICS)
    obs = near_obstacle_states(rng, 300)
    memory = random_memories(len(obs), len(model.drivers), rng=rng)
    memory[:10, 0] = 0.0  # no progress possible: about to hand over, or just handed over
    expected, expected_memory = drive(model.drivers, obs, memory)
    assert set(expected_memory[:, 2]) == set(range(len(model.drivers)))  # every driver acted
    for rows in (slice(None), slice(7, 8)):
        step, after = model.act_with_memory(obs[rows], memory[rows])
        np.testing.assert_array_equal(after, expected_memory[rows])
        np.testing.assert_allclose(step, expected[rows], **FLOAT32)
    many = PARALLEL_ROWS // len(obs) + 1  # the parallel kernel
    step, after = model.act_with_memory(np.repeat(obs, many, axis=0), np.repeat(memory, many, axis=0))
    np.testing.assert_array_equal(after[::many], expected_memory)
    np.testing.assert_array_equal(step[::many], model.act_with_memory(obs, memory)[0])
    fresh, _ = model.act_with_memory(obs, start_runs(len(obs)))
    np.testing.assert_array_equal(fresh, model.act(obs))
    with pytest.raises(ValueError, match="memory must be"):
        model.act_with_memory(obs[:2], start_runs(3))
    with pytest.raises(ValueError, match="memory must be"):
        model.act_with_memory(obs[:1], np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=f"driver numbers 0..{len(model.drivers) - 1}"):
        model.act_with_memory(obs[:1], np.array([[1.0, 0.0, len(model.drivers)]]))
