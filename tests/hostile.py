"""A corpus of hostile scenario and model files, written into a folder by the tests that use it.

Each builder writes one file and returns its path. The pickle payloads, if they
ever ran, would create ``MARKER`` in the same folder: the tests check it never appears.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nfarm.control.fuzzy import preset
from nfarm.control.network import RuleNetwork
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.world.scenarios import sample_scenarios

MARKER = "payload-ran"


class Payload:
    """Unpickling this creates the marker file: proof that code ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def valid_scenarios(n: int = 3, seed: int = 7) -> dict:
    return sample_scenarios(n, rng=np.random.default_rng(seed)).to_json()


def valid_model(seed: int = 0) -> NeuroFuzzyController:
    """A small fnn1 controller with random weights (no training needed to be hostile-tested)."""
    spec = preset("fnn1")
    rng = np.random.default_rng(seed)
    return NeuroFuzzyController(
        RuleNetwork(
            spec,
            rng.normal(size=(spec.hidden, 21)),
            rng.normal(size=spec.hidden),
            rng.normal(size=(9, spec.hidden)),
            rng.normal(size=9),
        )
    )


def _entry(**changes) -> dict:
    entry = valid_scenarios(1)["scenarios"][0]
    entry.update(changes)
    return entry


def _scenario_texts() -> dict[str, str | bytes]:
    good = valid_scenarios()
    text = json.dumps(good)
    one = {"task": "kelly1996", "scenarios": [_entry()]}
    body = json.dumps(one)

    def with_entry(**changes) -> str:
        return json.dumps({"task": "kelly1996", "scenarios": [_entry(**changes)]})

    def raw_field(field: str, raw: str) -> str:
        entry = _entry()
        entry[field] = "@@"
        return json.dumps({"task": "kelly1996", "scenarios": [entry]}).replace('"@@"', raw)

    no_goal = _entry()
    del no_goal["goal"]
    return {
        "empty": "",
        "whitespace": " \n\t ",
        "open_brace": "{",
        "truncated": text[: len(text) // 2],
        "truncated_one_byte": text[:-1],
        "not_utf8": b"\xff\xfe\x00\x01garbage",
        "utf16": text.encode("utf-16"),
        "latin1_in_string": body.replace("kelly1996", "kelly1996\xe9").encode("latin-1"),
        "nul_bytes": b"\x00" * 64,
        "nested_top": "[" * 100_000 + "]" * 100_000,
        "nested_in_entry": with_entry(theta0=0).replace(": 0", ": " + "[" * 50_000 + "]" * 50_000),
        "huge_integer": raw_field("theta0", "[" + "9" * 5000 + ", 0, 0]"),
        "float_overflow_int": raw_field("theta0", "[" + "1" + "0" * 400 + ", 0, 0]"),
        "inf_literal": raw_field("goal", "[1e999, 0]"),
        "nan_constant": raw_field("theta0", "[0, 0, NaN]"),
        "infinity_constant": raw_field("obstacle", "[Infinity, 1]"),
        "minus_infinity": raw_field("obstacle", "[-Infinity, 1]"),
        "top_list": "[]",
        "top_string": '"scenarios"',
        "top_null": "null",
        "top_number": "42",
        "missing_task": json.dumps({"scenarios": one["scenarios"]}),
        "unknown_task": body.replace("kelly1996", "kelly1997"),
        "task_list": json.dumps({"task": ["kelly1996"], "scenarios": one["scenarios"]}),
        "task_huge": json.dumps({"task": "x" * 1_000_000, "scenarios": one["scenarios"]}),
        "extra_top_key": json.dumps({**one, "comment": "hi"}),
        "many_extra_keys": json.dumps({**one, **{f"k{i}" * 50: i for i in range(5000)}}),
        "duplicate_key": body[:-1] + ', "task": "kelly1996"}',
        "scenarios_object": json.dumps({"task": "kelly1996", "scenarios": {"0": _entry()}}),
        "scenarios_empty": json.dumps({"task": "kelly1996", "scenarios": []}),
        "scenarios_missing": json.dumps({"task": "kelly1996"}),
        "entry_list": json.dumps({"task": "kelly1996", "scenarios": [[0, [0, 0, 0], [1, 1], [1, 0]]]}),
        "entry_null": json.dumps({"task": "kelly1996", "scenarios": [None]}),
        "entry_missing_key": json.dumps({"task": "kelly1996", "scenarios": [no_goal]}),
        "entry_extra_key": with_entry(speed=3),
        "id_float": with_entry(id=0.0),
        "id_bool": with_entry(id=True),
        "id_string": with_entry(id="0"),
        "id_huge": with_entry(id=2**70),
        "id_duplicate": json.dumps({"task": "kelly1996", "scenarios": [_entry(), _entry()]}),
        "theta0_short": with_entry(theta0=[0.1, 0.2]),
        "theta0_long": with_entry(theta0=[0.1, 0.2, 0.3, 0.4]),
        "theta0_strings": with_entry(theta0=["0.1", "0.2", "0.3"]),
        "theta0_nested": with_entry(theta0=[[0.1], [0.2], [0.3]]),
        "theta0_bools": with_entry(theta0=[True, False, True]),
        "theta0_null": with_entry(theta0=None),
        "theta0_object": with_entry(theta0={"t1": 0.1}),
        "theta1_below_limit": with_entry(theta0=[-0.01, 0.0, 0.0]),
        "theta1_above_limit": with_entry(theta0=[3.2, 0.0, 0.0]),
        "theta2_above_limit": with_entry(theta0=[1.0, 2.7, 0.0]),
        "theta3_below_limit": with_entry(theta0=[1.0, 0.0, -2.7]),
        "obstacle_absurd": with_entry(obstacle=[1e300, 1.0]),
        "goal_absurd": with_entry(goal=[0.5, -1e20]),
        "goal_three": with_entry(goal=[0.5, 0.5, 0.5]),
        "obstacle_empty": with_entry(obstacle=[]),
        "lone_surrogate": body.replace("kelly1996", "\\ud800"),
    }


def write_hostile_scenarios(folder: Path) -> dict[str, Path]:
    """Every hostile scenario file, by name; also a pickle, a torch file, a sparse huge file, /dev/null."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, content in _scenario_texts().items():
        path = folder / f"scenarios-{name}.json"
        if isinstance(content, str):
            path.write_text(content, encoding="utf-8", errors="surrogatepass")
        else:
            path.write_bytes(content)
        paths[name] = path
    paths["pickle_payload"] = folder / "scenarios-pickle.json"
    paths["pickle_payload"].write_bytes(pickle.dumps(Payload(folder / MARKER)))
    paths["sparse_huge"] = folder / "scenarios-huge.json"
    with open(paths["sparse_huge"], "wb") as f:
        f.truncate(600 * 1024 * 1024)  # a sparse file: 600 MB long, nothing on disk
    paths["directory"] = folder / "scenarios-dir.json"
    paths["directory"].mkdir(exist_ok=True)
    paths["device"] = Path("/dev/null")
    paths["missing"] = folder / "scenarios-missing.json"
    return paths


def _npz(arrays: dict[str, np.ndarray], meta: dict | bytes | None) -> bytes:
    payload = dict(arrays)
    if meta is not None:
        raw = meta if isinstance(meta, bytes) else json.dumps(meta).encode()
        payload["meta"] = np.frombuffer(raw, dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **payload)
    return buffer.getvalue()


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def _npy_header_only(shape: tuple[int, ...]) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buffer.getvalue() + b"\x00" * 64


def _model_contents(folder: Path) -> dict[str, bytes | Callable[[Path], None]]:
    model = valid_model()
    weights = {k: getattr(model.network, k) for k in ("w1", "b1", "w2", "b2")}
    spec = {"name": "fnn1", "n_sets": 3, "hidden": 35, "concentrated": False, "defuzzifier": "centroid"}
    meta = {"format": "nfarm-model-1", "spec": spec, "task": "kelly1996", "card": {}, "heuristics": []}
    buffer = io.BytesIO()
    model.save(folder / "model-valid.npz")
    good = (folder / "model-valid.npz").read_bytes()
    payload = Payload(folder / MARKER)

    def weights_with(**changes) -> dict[str, np.ndarray]:
        return {**weights, **changes}

    def meta_with(**changes) -> dict:
        return {**meta, **changes}

    def spec_with(**changes) -> dict:
        return meta_with(spec={**spec, **changes})

    def torch_file(path: Path) -> None:
        import torch

        torch.save({"w1": payload, "b1": torch.zeros(35)}, path)

    bare = {k: v for k, v in weights.items() if k != "b2"}
    structured = np.zeros(9, dtype=[("a", "<f8")])
    del buffer
    return {
        "empty": b"",
        "garbage": b"this is not a model\n" * 10,
        "truncated": good[: len(good) // 2],
        "truncated_tail": good[:-10],
        "pickle_payload": pickle.dumps(payload),
        "pickle_protocol0": pickle.dumps(payload, protocol=0),
        "object_array_payload": _npz(weights_with(w1=np.array([payload], dtype=object)), meta),
        "torch_save_payload": torch_file,
        "json_file": json.dumps(meta).encode(),
        "scenario_file": json.dumps(valid_scenarios()).encode(),
        "npy_not_npz": _npy_bytes(weights["w1"]),
        "nan_weight": _npz(weights_with(w1=np.full_like(weights["w1"], np.nan)), meta),
        "inf_bias": _npz(weights_with(b2=np.full(9, np.inf)), meta),
        "wrong_shape": _npz(weights_with(w1=weights["w1"][:, :5]), meta),
        "transposed": _npz(weights_with(w2=weights["w2"].T.copy()), meta),
        "scalar_weight": _npz(weights_with(b1=np.float64(1.0)), meta),
        "missing_weight": _npz(bare, meta),
        "extra_array": _npz(weights_with(backdoor=np.zeros(3)), meta),
        "complex_weights": _npz(weights_with(w1=weights["w1"].astype(complex)), meta),
        "string_weights": _npz(weights_with(b2=np.array(["1.0"] * 9)), meta),
        "bool_weights": _npz(weights_with(b2=np.ones(9, bool)), meta),
        "structured_weights": _npz(weights_with(b2=structured), meta),
        "meta_missing": _npz(weights, None),
        "meta_not_json": _npz(weights, b"\x80not json"),
        "meta_not_object": _npz(weights, b"[1, 2, 3]"),
        "meta_nested": _npz(weights, b"[" * 100_000 + b"]" * 100_000),
        "meta_nan": _npz(weights, b'{"format": "nfarm-model-1", "card": {"x": NaN}}'),
        "meta_inf_number": _npz(weights, json.dumps(meta).encode()[:-1] + b', "x": 1e999}'),
        "meta_float_dtype": _npz({**weights, "meta": np.zeros(4)}, None),
        "unknown_format": _npz(weights, meta_with(format="nfarm-model-99")),
        "unknown_task": _npz(weights, meta_with(task="kelly1997")),
        "spec_missing": _npz(weights, {k: v for k, v in meta.items() if k != "spec"}),
        "spec_string_sets": _npz(weights, spec_with(n_sets="3")),
        "spec_bool_hidden": _npz(weights, spec_with(hidden=True)),
        "spec_float_sets": _npz(weights, spec_with(n_sets=3.0)),
        "spec_absurd_sets": _npz(weights, spec_with(n_sets=10**12)),
        "spec_negative_hidden": _npz(weights, spec_with(hidden=-5)),
        "spec_extra_field": _npz(weights, spec_with(gain=2.0)),
        "spec_bad_defuzzifier": _npz(weights, spec_with(defuzzifier="eval")),
        "unknown_heuristic": _npz(weights, meta_with(heuristics=["rm -rf"])),
        "heuristics_string": _npz(weights, meta_with(heuristics="limits")),
        "card_list": _npz(weights, meta_with(card=[1, 2])),
        "bad_input_centres": _npz(weights_with(input_centres=np.full((7, 3), 0.5)), meta),
        "zip_non_npy_member": _zip({"w1.npy": _npy_bytes(weights["w1"]), "data.pkl": pickle.dumps(payload)}),
        "zip_pickle_as_npy": _zip({"w1.npy": pickle.dumps(payload), "meta.npy": _npy_bytes(np.zeros(2, np.uint8))}),
        "npy_header_lies": _zip({"w1.npy": _npy_header_only((10**12,))}),
        "zip_empty": _zip({}),
    }


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def write_hostile_models(folder: Path) -> dict[str, Path]:
    """Every hostile model file, by name; also a sparse huge file, a directory, /dev/null, a missing path."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, content in _model_contents(folder).items():
        path = folder / f"model-{name}.npz"
        if callable(content):
            content(path)
        else:
            path.write_bytes(content)
        paths[name] = path
    paths["sparse_huge"] = folder / "model-huge.npz"
    with open(paths["sparse_huge"], "wb") as f:
        f.truncate(2 * 1024 * 1024 * 1024)
    paths["directory"] = folder / "model-dir.npz"
    paths["directory"].mkdir(exist_ok=True)
    paths["device"] = Path("/dev/null")
    paths["missing"] = folder / "model-missing.npz"
    return paths


# -- rule bases (FLL) ---------------------------------------------------------------------------------


def valid_rule_base(defaults: float = 0.0):
    """A small hand-made rule base: three terms a variable, one trapezoid per input, and rules that
    leave some outputs unnamed, so that the defaults (``defaults`` [rad]) are used."""
    from dataclasses import replace

    from nfarm.rules.base import RuleBase
    from nfarm.rules.distill import DistillSettings, variables

    inputs, outputs = variables(DistillSettings(angle_terms=3, position_terms=3, output_terms=3))
    widened = []
    for v in inputs:  # the middle triangle (a, b, b, d) becomes a trapezoid with a plateau around b
        shapes = v.shapes.copy()
        a, b, _, d = shapes[1]
        shapes[1] = (a, b - (b - a) / 4, b + (d - b) / 4, d)
        widened.append(replace(v, shapes=shapes))
    outputs = tuple(replace(v, default=defaults) for v in outputs)
    ante = np.full((4, 7), -1)
    cons = np.full((4, 3), -1)
    ante[0, 0], cons[0, 0] = 0, 2  # if theta1 is N then dtheta1 is P
    ante[1, [0, 5]], cons[1, [1, 2]] = (2, 2), (0, 1)  # if theta1 is P and goal_dx is P then dtheta2 is N, dtheta3 ZE
    ante[2, [3, 6]], cons[2, :] = (1, 0), (1, 2, 0)
    ante[3, 1], cons[3, 2] = 1, 2
    return RuleBase("hand_made", tuple(widened), outputs, ante, cons, description="a small hand-made rule base")


def _rule_base_texts() -> dict[str, str | bytes]:
    from nfarm.rules.fll import fll_text

    good = fll_text(valid_rule_base())
    lines = good.splitlines(keepends=True)

    def edit(old: str, new: str, count: int = 1) -> str:
        assert old in good, old
        return good.replace(old, new, count)

    without_rules = "".join(line for line in lines if not line.lstrip().startswith("rule:"))
    first_term = next(line for line in lines if line.lstrip().startswith("term:"))
    second_term = lines[lines.index(first_term) + 1]
    return {
        "empty": "",
        "comments_only": "# nothing here\n",
        "garbage": "this is not a rule base\n" * 5,
        "nul_bytes": b"\x00" * 64,
        "not_utf8": good.encode()[:200] + b"\xff\xfe\x80" + good.encode()[200:],
        "utf16": good.encode("utf-16"),
        "truncated": good[: len(good) // 2],
        "truncated_in_rule": good[: good.rindex("rule:") + 20],
        "no_rule_block": good[: good.index("RuleBlock:")],
        "empty_rule_block": without_rules,
        "unknown_term_in_rule": edit("theta1 is N then", "theta1 is NOPE then"),
        "unknown_output_term_in_rule": edit("then dtheta1 is P", "then dtheta1 is PXL"),
        "rule_unknown_input": edit("if theta1 is", "if theta9 is"),
        "rule_unknown_output": edit("then dtheta1 is", "then dtheta9 is"),
        "rule_input_as_output": edit("then dtheta1 is", "then theta1 is"),
        "rule_names_input_twice": edit("if theta1 is N then", "if theta1 is N and theta1 is P then"),
        "rule_no_consequent": edit("if theta1 is N then dtheta1 is P", "if theta1 is N then"),
        "rule_or": edit("if theta1 is N then", "if theta1 is N or goal_dx is P then"),
        "rule_hedge": edit("if theta1 is N then", "if theta1 is very N then"),
        "duplicate_term_names": good.replace(second_term, second_term.replace("term: ZE ", "term: N "), 1),
        "duplicate_variable": good.replace("InputVariable: theta2", "InputVariable: theta1", 1),
        "unknown_variable": good.replace("InputVariable: theta2", "InputVariable: elbow", 1),
        "missing_variable": good.replace("OutputVariable: dtheta3", "OutputVariable: dtheta2", 1),
        "term_outside_range": edit("range: 0.0 3.141592653589793", "range: 0.0 1.0"),
        "term_corner_beyond_range": good.replace(first_term, "  term: N Triangle 0.0 0.0 4.0\n", 1),
        "output_outside_range": edit("term: P Constant 0.05", "term: P Constant 0.5"),
        "corners_decrease": good.replace(first_term, "  term: N Triangle 1.0 0.5 0.0\n", 1),
        "nan_parameter": good.replace(first_term, "  term: N Triangle 0.0 nan 1.0\n", 1),
        "inf_parameter": good.replace(first_term, "  term: N Triangle 0.0 0.0 inf\n", 1),
        "nan_range": edit("range: 0.0 3.141592653589793", "range: nan 3.141592653589793"),
        "inf_range": edit("range: 0.0 3.141592653589793", "range: -inf inf"),
        "inf_default": edit("default: 0.0", "default: inf"),
        "nan_constant": edit("term: P Constant 0.05", "term: P Constant nan"),
        "huge_number": good.replace(first_term, "  term: N Triangle 0.0 0.0 1" + "0" * 400 + "\n", 1),
        "word_number": good.replace(first_term, "  term: N Triangle zero zero one\n", 1),
        "term_kind_unknown": good.replace(first_term, "  term: N Gaussian 0.0 1.0\n", 1),
        "term_too_few_params": good.replace(first_term, "  term: N Triangle 0.0 1.0\n", 1),
        "mamdani_output": edit("WeightedAverage TakagiSugeno", "Centroid 100"),
        "unknown_key": edit("  enabled: true\n", "  enabled: true\n  colour: blue\n"),
        "no_colon": edit("  enabled: true\n", "  enabled true\n"),
        "unknown_conjunction": edit("conjunction: AlgebraicProduct", "conjunction: EinsteinProduct"),
        "two_rule_blocks": good + good[good.index("RuleBlock:") :],
        "term_name_quote": good.replace("term: N ", "term: N'x ", 1).replace("theta1 is N ", "theta1 is N'x ", 1),
        "term_name_keyword": good.replace("term: N ", "term: and ", 1).replace("theta1 is N ", "theta1 is and ", 1),
        "term_name_unicode": good.replace("term: N ", "term: N\u00e9 ", 1).replace(
            "theta1 is N ", "theta1 is N\u00e9 ", 1
        ),
        "many_rules": good + "  rule: if theta1 is N then dtheta1 is P\n" * 100_001,
    }


def write_hostile_rule_bases(folder: Path) -> dict[str, Path]:
    """Every hostile FLL rule base, by name; also a huge sparse file, a directory, /dev/null, a missing path."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, content in _rule_base_texts().items():
        path = folder / f"rules-{name}.fll"
        if isinstance(content, str):
            path.write_text(content, encoding="utf-8")
        else:
            path.write_bytes(content)
        paths[name] = path
    from nfarm.rules.fll import MAX_FLL_BYTES

    paths["huge"] = folder / "rules-huge.fll"
    with open(paths["huge"], "wb") as f:
        f.write(_rule_base_texts_valid_prefix())
        f.truncate(MAX_FLL_BYTES + 1)  # sparse: over the reader's limit, nothing much on disk
    paths["directory"] = folder / "rules-dir.fll"
    paths["directory"].mkdir(exist_ok=True)
    paths["device"] = Path("/dev/null")
    paths["missing"] = folder / "rules-missing.fll"
    return paths


def _rule_base_texts_valid_prefix() -> bytes:
    from nfarm.rules.fll import fll_text

    return fll_text(valid_rule_base()).encode()
