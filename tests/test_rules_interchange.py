"""Rule bases checked by engines nfarm did not write: fuzzylite (the Debian command, reading FLL, FIS
and FCL) and pyfuzzylite (in a virtual environment of its own: it pins NumPy below 2) reproduce
``RuleBase.defuzzify(RuleBase.firing(obs))`` on states that real runs visit; the FLL reader turns
every hostile file into one InputError line, and the CLI into exit status 2 with nothing written.

Where the environment variable ``CI`` is set (or ``NFARM_REQUIRE_ENGINES=1``, as .ci/run sets it), a
missing engine fails these tests; elsewhere they skip, saying why.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hostile import valid_rule_base, write_hostile_rule_bases

from nfarm.apps.cli import main
from nfarm.errors import InputError
from nfarm.rules.base import INPUTS, OUTPUTS
from nfarm.rules.fll import fll_text, load_fll, save_fll
from nfarm.rules.interchange import fcl_text, fis_text, plain_name, save_fcl, save_fis

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 1e-6  # [rad] an engine's output may differ from nfarm's by this much
OBSERVATIONS = 10_000
FUZZYLITE_EPS = 1e-6  # fuzzylite 6.0 triggers a rule only where its firing exceeds this (its macheps)
SAVERS = {"fll": save_fll, "fis": save_fis, "fcl": save_fcl}


def _strict() -> bool:
    """Whether a missing engine fails the test: under CI (``CI`` set) or ``NFARM_REQUIRE_ENGINES=1`` (.ci/run)."""
    ci = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
    return ci or os.environ.get("NFARM_REQUIRE_ENGINES") == "1"


def _missing(reason: str) -> None:
    if _strict():
        pytest.fail(f"{reason}; under CI a missing engine fails the test (.ci/run installs both)")
    pytest.skip(reason)


def _fuzzylite() -> str:
    path = shutil.which("fuzzylite")
    if path is None:
        _missing("the fuzzylite command is missing (Debian: apt-get install fuzzylite)")
    return path


def _pyfuzzylite_python() -> str:
    path = os.environ.get("NFARM_PYFUZZYLITE_PYTHON") or str(ROOT / ".venv-fuzzylite" / "bin" / "python")
    if not Path(path).is_file():
        _missing(f"no Python with pyfuzzylite at {path} (set NFARM_PYFUZZYLITE_PYTHON; .ci/run makes one)")
    return path


@pytest.fixture(scope="module")
def distilled():
    """A rule base distilled from the potential field (seeded, small: 64 rules, one round)."""
    from nfarm.control.controllers import load_policy
    from nfarm.rules.distill import DistillSettings, distill

    rules, _ = distill(load_policy("field"), DistillSettings(rounds=1, scenarios=100, max_rules=64, seed=0))
    return rules


@pytest.fixture(scope="module")
def distilled_constant():
    """The same with constant consequents (zero-order Takagi-Sugeno: the terms NL .. PL)."""
    from nfarm.control.controllers import load_policy
    from nfarm.rules.distill import DistillSettings, distill

    settings = DistillSettings(rounds=1, scenarios=100, max_rules=64, seed=0, order=0)
    return distill(load_policy("field"), settings)[0]


@pytest.fixture(scope="module")
def visited(distilled):
    """10,000 observations of states visited by runs of the rule base and of the field."""
    from nfarm.control.controllers import load_policy
    from nfarm.learning.dagger import visited_states
    from nfarm.running.rollout import rollout
    from nfarm.world.scenarios import sample_scenarios

    scenarios = sample_scenarios(100, rng=np.random.default_rng(5))
    chunks = []
    for policy in (distilled, load_policy("field")):
        chunks += visited_states(rollout(policy, scenarios).thetas, scenarios)
    obs = np.concatenate(chunks)
    assert len(obs) >= OBSERVATIONS
    return obs[np.random.default_rng(0).choice(len(obs), OBSERVATIONS, replace=False)]


VARIANTS = ("distilled", "distilled-minimum", "distilled-constant", "hand-made", "flagship-example")
FLAGSHIP_RULES = Path(__file__).parents[1] / "examples" / "flagship_rules.fll"  # rules distill --scenarios 4000


def _variant(name: str, distilled, distilled_constant):
    """The distilled rule base; it with the minimum as conjunction; the hand-made one (trapezoids, and
    outputs that no rule fires for, so the defaults count)."""
    if name == "distilled":
        return distilled
    if name == "distilled-minimum":
        return replace(distilled, conjunction="Minimum")
    if name == "distilled-constant":
        return distilled_constant
    if name == "flagship-example":
        return load_fll(FLAGSHIP_RULES)
    return valid_rule_base(defaults=0.0125)


def _fuzzylite_outputs(command: str, engine: Path, obs: np.ndarray, folder: Path) -> np.ndarray:
    """The fuzzylite command's outputs (n, 3) for obs (n, 7), through an FLD file of the inputs."""
    data = folder / "inputs.fld"
    rows = "\n".join(" ".join(repr(float(x)) for x in row) for row in obs)
    data.write_text(" ".join(INPUTS) + "\n" + rows + "\n")
    out = folder / f"{engine.name}.out.fld"
    fmt = engine.suffix[1:]
    args = ["-i", engine, "-if", fmt, "-of", "fld", "-d", data, "-o", out, "-decimals", "15"]
    args += ["-dheader", "true", "-dinputs", "false"]
    proc = subprocess.run([command, *map(str, args)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and out.exists(), f"fuzzylite failed on {engine.name}: {proc.stdout}{proc.stderr}"
    header = out.read_text().splitlines()[0].split()
    values = np.loadtxt(out, skiprows=1, ndmin=2)
    assert sorted(header) == sorted(OUTPUTS) and values.shape == (len(obs), 3)
    return values[:, [header.index(name) for name in OUTPUTS]]


def test_act_equals_numpy_act(distilled, visited):
    for rules in (distilled, replace(distilled, conjunction="Minimum"), valid_rule_base(0.0125)):
        np.testing.assert_allclose(rules.act(visited), rules.numpy_act(visited), rtol=0, atol=1e-15)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("fmt", ["fll", "fis", "fcl"])
def test_fuzzylite_command_reproduces_nfarm(tmp_path, distilled, distilled_constant, visited, variant, fmt):
    command = _fuzzylite()
    rules = _variant(variant, distilled, distilled_constant)
    engine = SAVERS[fmt](tmp_path / f"rules.{fmt}", rules)
    got = _fuzzylite_outputs(command, engine, visited, tmp_path)
    firing = rules.firing(visited)
    worst = float(np.max(np.abs(got - rules.defuzzify(firing, visited))))
    # what is left once the rules fuzzylite leaves out (firing at most its macheps) are left out here too
    strict = float(np.max(np.abs(got - rules.defuzzify(np.where(firing > FUZZYLITE_EPS, firing, 0.0), visited))))
    print(f"fuzzylite {fmt} {variant}: max difference {worst:.1e} rad ({strict:.1e} without rules under 1e-6)")
    assert worst <= TOLERANCE, f"fuzzylite reading {fmt} differs from nfarm by {worst} rad"


@pytest.mark.parametrize("variant", VARIANTS)
def test_pyfuzzylite_reproduces_nfarm(tmp_path, distilled, distilled_constant, visited, variant):
    python = _pyfuzzylite_python()
    rules = _variant(variant, distilled, distilled_constant)
    engine = save_fll(tmp_path / "rules.fll", rules)
    np.save(tmp_path / "obs.npy", visited)
    script = Path(__file__).with_name("pyfuzzylite_eval.py")
    proc = subprocess.run(
        [python, str(script), str(engine), str(tmp_path / "obs.npy"), str(tmp_path / "out.npy")],
        capture_output=True,
        text=True,
        timeout=120,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    assert proc.returncode == 0, f"pyfuzzylite failed: {proc.stdout}{proc.stderr}"
    got = np.load(tmp_path / "out.npy")
    worst = float(np.max(np.abs(got - rules.defuzzify(rules.firing(visited), visited))))
    print(f"{proc.stdout.strip()}; {variant}: max difference {worst:.1e} rad")
    assert got.shape == (len(visited), 3) and worst <= TOLERANCE


def test_texts_name_what_engines_need(distilled):
    rules = replace(valid_rule_base(0.0125), name="my rules: v2", conjunction="Minimum")
    fis, fcl = fis_text(rules), fcl_text(rules)
    assert "Name='my_rules__v2'" in fis and "FUNCTION_BLOCK my_rules__v2" in fcl
    assert "AndMethod='min'" in fis and "AND : MIN;" in fcl and "Type='sugeno'" in fis
    assert fis.count("Default=0.0125") == 3 and fcl.count("DEFAULT := 0.0125;") == 3
    assert "'trapmf',[0.0 1.1780970000000002 1.9634951633974485 3.141592653589793]" in fis
    assert "TERM ZE := Trapezoid 0.0 1.1780970000000002 1.9634951633974485 3.141592653589793;" in fcl
    assert f"NumRules={len(distilled)}" in fis_text(distilled) and plain_name("") == "rules"
    assert fis_text(distilled) == fis_text(distilled) and fcl_text(distilled).endswith("END_FUNCTION_BLOCK\n")


# -- the CLI --------------------------------------------------------------------------------------


def test_export_writes_every_format_asked(tmp_path, capsys):
    rules = save_fll(tmp_path / "r.fll", valid_rule_base())
    out = {k: tmp_path / f"out.{k}" for k in ("fis", "fcl", "fll")}
    assert main(["export", str(rules), *(a for k, p in out.items() for a in (f"--{k}", str(p)))]) == 0
    assert "wrote hand_made (4 rules" in capsys.readouterr().out
    assert out["fll"].read_text() == rules.read_text()
    assert out["fis"].read_text() == fis_text(load_fll(rules)) and out["fcl"].read_text() == fcl_text(load_fll(rules))
    assert main(["export", str(rules), "--fcl", str(tmp_path / "only.fcl"), "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["only.fcl", "out.fcl", "out.fis", "out.fll", "r.fll"]


@pytest.mark.parametrize(
    "argv",
    [
        ["export", "{rules}", "--onnx", "{out}/x.onnx"],
        ["export", "{rules}", "--onnx", "{out}/x.onnx", "--fis", "{out}/x.fis"],
        ["export", "{rules}"],
        ["export", "{rules}", "--fis", "{out}/same", "--fcl", "{out}/same"],
        ["export", "{model}", "--fis", "{out}/x.fis"],
        ["export", "{model}", "--onnx", "{out}/x.onnx", "--fcl", "{out}/x.fcl"],
        ["export", "{model}"],
        ["export", "{out}/missing.fll", "--fis", "{out}/x.fis"],
    ],
)
def test_export_refuses_wrong_pairings_in_one_line(tmp_path, capsys, argv):
    from hostile import valid_model

    rules = save_fll(tmp_path / "r.fll", valid_rule_base())
    model = tmp_path / "m.npz"
    valid_model().save(model)
    out = tmp_path / "out"
    out.mkdir()
    assert main([a.format(rules=rules, model=model, out=out) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nfarm: error: ") and err.count("\n") == 1
    assert list(out.iterdir()) == []


# -- hostile FLL files ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    return write_hostile_rule_bases(tmp_path_factory.mktemp("hostile-rules"))


def test_hostile_rule_bases_are_one_line_input_errors(hostile):
    for name, path in hostile.items():
        with pytest.raises(InputError) as info:
            load_fll(path)
        message = str(info.value)
        assert str(path) in message and "\n" not in message and len(message) < 400, (name, message)


def test_hostile_rule_bases_exit_2_in_one_line_writing_nothing(tmp_path, hostile, capsys):
    from hostile import valid_scenarios

    from nfarm.world.files import write_json

    scenarios = write_json(tmp_path / "s.json", valid_scenarios(1))
    out = tmp_path / "out"
    out.mkdir()
    for name, path in hostile.items():
        for argv in (
            ["rollout", "--policy", str(path), "--scenarios", str(scenarios), "--out", str(out / "runs.json")],
            ["export", str(path), "--fis", str(out / "x.fis"), "--fcl", str(out / "x.fcl")],
        ):
            assert main(argv) == 2, name
            err = capsys.readouterr().err
            assert err.startswith("nfarm: error: ") and err.count("\n") == 1, (name, err)
    assert list(out.iterdir()) == []


def test_valid_rule_base_reads_back(tmp_path):
    rules = valid_rule_base(0.0125)
    again = load_fll(save_fll(tmp_path / "r.fll", rules))
    assert fll_text(again) == fll_text(rules)
    obs = np.random.default_rng(1).uniform(-1, 1, size=(200, 7))
    np.testing.assert_array_equal(again.numpy_act(obs), rules.numpy_act(obs))
