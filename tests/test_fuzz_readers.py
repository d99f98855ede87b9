"""A short fuzz run over the file readers: random bytes, byte mutations and structured mutations
of valid files. Whatever the input, a reader returns a valid object or raises InputError; nothing
else escapes. (A longer coverage-guided run: ``benchmarks/fuzz_readers.py`` with atheris.)"""

import io
import json

import numpy as np
import pytest
from hostile import valid_model, valid_rule_base
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.errors import InputError
from nfarm.learning.demos import Demonstrations
from nfarm.rules.fll import fll_text, load_fll
from nfarm.running.rollout import load_trajectories, rollout
from nfarm.world.scenarios import load_scenarios, sample_scenarios, save_scenarios
from nfarm.world.task import KELLY1996

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _model_ok(m):
    return np.all(np.isfinite(m.network.w1)) and m.network.w1.shape == (m.spec.hidden, m.network.n_inputs)


def _scenarios_ok(s):
    return len(s) > 0 and np.all(KELLY1996.within_limits(s.theta0)) and np.all(np.isfinite(s.goal))


def _rules_ok(r):
    shapes_ok = all(np.all(np.isfinite(v.shapes)) and np.all(np.diff(v.shapes, axis=1) >= 0) for v in r.inputs)
    return len(r) > 0 and shapes_ok and np.all(np.isfinite(r.act(np.zeros((1, 7)))))


READERS = {
    "scenarios": (load_scenarios, _scenarios_ok),
    "trajectories": (load_trajectories, lambda t: all(np.all(np.isfinite(x)) for x in t.thetas)),
    "model": (NeuroFuzzyController.load, _model_ok),
    "dataset": (Demonstrations.load, lambda d: len(d) > 0 and np.all(np.isfinite(d.obs))),
    "rules": (load_fll, _rules_ok),
}


def _only_documented_errors(reader: str, path):
    load, valid = READERS[reader]
    try:
        result = load(path)
    except InputError as exc:
        message = str(exc)
        assert str(path) in message and "\n" not in message
        return None
    assert valid(result), f"{reader} reader accepted an invalid file"
    return result


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Valid files of every kind, as bytes."""
    folder = tmp_path_factory.mktemp("seeds")
    scenarios = sample_scenarios(2, rng=np.random.default_rng(3))
    save_scenarios(folder / "s.json", scenarios)
    from nfarm.control.controllers import Greedy
    from nfarm.running.rollout import save_trajectories

    save_trajectories(folder / "t.json", rollout(Greedy(), scenarios))
    valid_model().save(folder / "m.npz")
    rng = np.random.default_rng(0)
    Demonstrations(rng.normal(size=(5, 7)), rng.normal(size=(5, 3)) * 0.01, np.arange(5)).save(folder / "d.npz")
    return {
        "scenarios": (folder / "s.json").read_bytes(),
        "trajectories": (folder / "t.json").read_bytes(),
        "model": (folder / "m.npz").read_bytes(),
        "dataset": (folder / "d.npz").read_bytes(),
        "rules": fll_text(valid_rule_base()).encode(),
    }


@FUZZ
@given(reader=st.sampled_from(sorted(READERS)), data=st.binary(max_size=2000))
def test_random_bytes(tmp_path, reader, data):
    path = tmp_path / "fuzz.bin"
    path.write_bytes(data)
    _only_documented_errors(reader, path)


@st.composite
def mutations(draw, data: bytes) -> bytes:
    """Flip, delete, insert or truncate a few bytes of a valid file."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "delete", "insert", "truncate"]))
        at = draw(st.integers(0, max(len(out) - 1, 0)))
        if kind == "flip" and out:
            out[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "delete" and out:
            del out[at : at + draw(st.integers(1, 16))]
        elif kind == "insert":
            out[at:at] = draw(st.binary(min_size=1, max_size=16))
        else:
            out = out[:at]
    return bytes(out)


@FUZZ
@given(reader=st.sampled_from(sorted(READERS)), data=st.data())
def test_byte_mutations_of_valid_files(tmp_path, seeds, reader, data):
    path = tmp_path / "fuzz.bin"
    path.write_bytes(data.draw(mutations(seeds[reader])))
    _only_documented_errors(reader, path)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**80), 2**80)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def _replace_somewhere(tree, draw):
    """The JSON tree with one node (chosen by the draws) replaced by an arbitrary JSON value."""
    if not isinstance(tree, dict | list) or not tree or draw(st.integers(0, 3)) == 0:
        return draw(json_values)
    keys = list(tree) if isinstance(tree, dict) else list(range(len(tree)))
    key = draw(st.sampled_from(keys))
    copy = dict(tree) if isinstance(tree, dict) else list(tree)
    if isinstance(copy, dict) and draw(st.integers(0, 5)) == 0:
        copy[draw(st.text(max_size=8))] = draw(json_values)  # an extra key
    else:
        copy[key] = _replace_somewhere(tree[key], draw)
    return copy


@FUZZ
@given(reader=st.sampled_from(["scenarios", "trajectories"]), data=st.data())
def test_structured_mutations_of_json_files(tmp_path, seeds, reader, data):
    tree = json.loads(seeds[reader])
    mutated = _replace_somewhere(tree, data.draw)
    path = tmp_path / "fuzz.json"
    path.write_text(json.dumps(mutated), encoding="utf-8", errors="surrogatepass")
    _only_documented_errors(reader, path)


arrays = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_, np.complex128, "U3", "S2"]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=40),
)


@FUZZ
@given(reader=st.sampled_from(["model", "dataset"]), data=st.data())
def test_structured_mutations_of_npz_files(tmp_path, seeds, reader, data):
    with np.load(io.BytesIO(seeds[reader]), allow_pickle=False) as npz:
        contents = {k: npz[k] for k in npz.files}
    meta = json.loads(contents["meta"].tobytes())
    what = data.draw(st.sampled_from(["array", "drop", "meta"]))
    if what == "array":
        contents[data.draw(st.sampled_from(sorted(contents) + ["extra"]))] = data.draw(arrays)
    elif what == "drop":
        del contents[data.draw(st.sampled_from(sorted(contents)))]
    else:
        text = json.dumps(_replace_somewhere(meta, data.draw))
        contents["meta"] = np.frombuffer(text.encode("utf-8", "surrogatepass"), np.uint8)
    path = tmp_path / "fuzz.npz"
    np.savez(path, **contents)
    _only_documented_errors(reader, path)
