"""CLI options from the settings dataclasses (nfarm.apps.options): a field's default and docstring are its
option's default and help, the renamed commands parse as before, and an option without a docstring is refused."""

import argparse
import dataclasses

import pytest

from nfarm.apps.cli import COMMANDS, build_parser
from nfarm.apps.options import UndocumentedSetting, field_docs, help_text, option_from
from nfarm.learning.dagger import DaggerSettings
from nfarm.learning.train import TrainSettings
from nfarm.rules.distill import DistillSettings


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _flat(text: str) -> str:
    return " ".join(text.split())


# the train-flagship options and the DaggerSettings fields they set (nfarm.apps.cli._train_flagship)
FLAGSHIP_OPTIONS = {
    "--seed": "seed",
    "--iterations": "iterations",
    "--scenarios": "scenarios_per_iteration",
    "--candidates": "candidates_per_iteration",
    "--round-samples": "round_samples",
    "--samples": "initial_samples",
    "--expert-scenarios": "expert_scenarios",
    "--heuristics": "heuristics",
    "--margin": "margin",
    "--filter": "sensor_filter",
    "--learner-noise": "learner_noise",
}


def test_train_flagship_options_have_the_fields_defaults_and_docstrings():
    command = _subparsers(build_parser())["train-flagship"]
    options = {flag: action for action in command._actions for flag in action.option_strings}
    settings, docs = DaggerSettings(), field_docs(DaggerSettings)
    for flag, name in FLAGSHIP_OPTIONS.items():
        action = options[flag]
        sentence = help_text(docs[name])
        assert _flat(action.help).startswith(sentence), (flag, action.help)
        if flag not in ("--candidates", "--filter"):  # these two are filled in by the command (None here)
            assert action.default == getattr(settings, name), flag
            assert "(default " in action.help
    # the parsed defaults are the settings' (--candidates: raised to --scenarios in _train_flagship)
    args = build_parser().parse_args(["train-flagship", "--out", "m.npz"])
    for flag, name in FLAGSHIP_OPTIONS.items():
        if flag not in ("--candidates", "--filter"):
            assert getattr(args, flag[2:].replace("-", "_")) == getattr(settings, name), flag
    assert options["--candidates"].default is None
    assert f"(default {settings.candidates_per_iteration}" in options["--candidates"].help
    assert options["--margin"].help.endswith(f"(default {settings.margin:g})")
    # FuzzySpec's docstrings, with the committee's values of the flagship's spec
    assert options["--members"].default == settings.spec.members
    assert options["--layers"].help.startswith("sigmoid hidden layers of --hidden nodes each")


def test_every_settings_option_takes_its_help_from_the_docstring():
    """train-preset's and rules distill's options are their settings' docstrings, word for word."""
    subs = _subparsers(build_parser())
    cases = [
        (subs["train-preset"], TrainSettings, {"--seed": "seed", "--epochs": "epochs"}),
        (
            _subparsers(subs["rules"])["distill"],
            DistillSettings,
            {f"--{f.name.replace('_', '-')}": f.name for f in dataclasses.fields(DistillSettings)},
        ),
    ]
    for command, cls, flags in cases:
        options = {flag: action for action in command._actions for flag in action.option_strings}
        for flag, name in flags.items():
            if flag in options:
                default = getattr(cls(), name)
                expected = f"{help_text(field_docs(cls)[name])} (default {default}"
                assert _flat(options[flag].help).startswith(expected), flag


def test_the_old_names_are_aliases_of_the_new_commands():
    parser = build_parser()
    subs = _subparsers(parser)
    assert subs["train"] is subs["train-preset"] and subs["fit"] is subs["train-flagship"]
    for old, new, rest in (
        ("train", "train-preset", ["--preset", "fnn7", "--out", "m.npz", "--epochs", "5"]),
        ("fit", "train-flagship", ["--out", "m.npz", "--iterations", "0", "--seed", "3"]),
    ):
        a, b = parser.parse_args([old, *rest]), parser.parse_args([new, *rest])
        assert vars(a) == vars(b) and a.command == new
        assert COMMANDS[a.command] is COMMANDS[new]
    assert "fit" not in COMMANDS and "train" not in COMMANDS  # one entry per command, under its name


def test_a_bad_value_is_still_one_line_from_the_validating_converter(capsys):
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(["train-flagship", "--out", "m.npz", "--seed", "-1"])
    assert stop.value.code == 2
    assert "argument --seed: must be in [0, 4294967295], got -1" in capsys.readouterr().err


@dataclasses.dataclass(frozen=True)
class _Settings:
    count: int = 3
    """How many things. Details a user needs not read at the prompt."""
    ratio: float = 0.25
    """The ``count``'s share, see :mod:`nfarm.apps.options`."""
    on: bool = False
    """Turn it on."""
    name: str = "x"
    undocumented: int = 1
    items: tuple[int, ...] = (1, 2)
    """A tuple."""


def test_option_from_types_defaults_and_help():
    parser = argparse.ArgumentParser()
    option_from(parser, _Settings(), "count")
    option_from(parser, _Settings(), "ratio", "--share", note="0..1")
    option_from(parser, _Settings(count=5), "on")
    option_from(parser, _Settings(), "items", type=int, default=None, show="both")
    options = {a.dest: a for a in parser._actions}
    assert options["count"].help == "how many things (default 3)"
    assert options["share"].help == "the --count's share, see nfarm.apps.options (default 0.25; 0..1)"
    assert options["on"].help == "turn it on"
    assert options["items"].help == "a tuple (default both)"
    args = parser.parse_args(["--count", "7", "--share", "0.5", "--on"])
    assert (args.count, args.share, args.on, args.items) == (7, 0.5, True, None)
    assert parser.parse_args([]).count == 3


def test_a_field_without_docstring_is_refused_when_the_parser_is_built():
    parser = argparse.ArgumentParser()
    with pytest.raises(UndocumentedSetting, match=r"_Settings\.undocumented has no docstring: write one"):
        option_from(parser, _Settings(), "undocumented")
    with pytest.raises(UndocumentedSetting, match=r"_Settings\.name has no docstring"):
        option_from(parser, _Settings(), "name")
    with pytest.raises(TypeError, match="no field 'missing'"):
        option_from(parser, _Settings(), "missing")
    with pytest.raises(TypeError, match="give option_from a type"):
        option_from(parser, _Settings(), "items")
    assert not any("--undocumented" in a.option_strings for a in parser._actions)


def test_help_text_is_the_first_sentence():
    assert help_text("DAgger rounds; 0 is plain imitation.\n\nMore.") == "DAgger rounds; 0 is plain imitation"
    assert help_text("Terms NL .. PL of nfarm.world.noise.SensorFilter. Then more.") == (
        "terms NL .. PL of nfarm.world.noise.SensorFilter"
    )
    assert help_text("ANFIS's recipe (seed, seed + 1, ...).") == "ANFIS's recipe (seed, seed + 1, ...)"


def test_a_command_line_builds_only_its_command_and_parses_as_the_whole_parser():
    whole = build_parser()
    for line, built in (
        (["rollout", "--policy", "expert", "--scenarios", "s.json", "--out", "r.json"], {"rollout"}),
        (["fit", "--out", "m.npz", "--iterations", "0"], {"train-flagship", "fit"}),
        (["rules", "show", "r.fll", "--top", "5"], {"rules"}),
    ):
        parser = build_parser(line)
        assert set(_subparsers(parser)) == built
        assert vars(parser.parse_args(line)) == vars(whole.parse_args(line))
    # a line that names no command, or an unknown one, gets every command: for the help, and the error's list
    for line in (["--help"], ["bogus"], []):
        assert _subparsers(build_parser(line)).keys() == _subparsers(whole).keys()
