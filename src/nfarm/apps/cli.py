"""The ``nfarm`` command: one subcommand per stage, each a thin layer over the library.

Expected errors (bad files, arguments, models) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from nfarm import __version__
from nfarm.apps.options import option_from, with_default
from nfarm.errors import NfarmError, Terminated

MAX_MESSAGE_CHARS = 400  # an error message is one line of at most this many characters
MAX_SEED = 2**32 - 1

EXAMPLES = {
    "scenarios": "nfarm scenarios --n 1000 --seed 1 --out scenarios.json",
    "demos": "nfarm demos --out demos.npz --samples 2150 --seed 0",
    "train-preset": "nfarm train-preset --preset fnn7 --data demos.npz --out fnn7.npz",
    "train-flagship": "nfarm train-flagship --out flagship.npz",
    "rollout": "nfarm rollout --policy fnn7.npz --scenarios scenarios.json --out runs.json",
    "evaluate": "nfarm evaluate --policy fnn7.npz --n 1000 --seed 1",
    "check": "nfarm check --scenarios scenarios.json --trajectories runs.json",
    "reproduce": "nfarm reproduce --out results",
    "plot-mf": "nfarm plot-mf --preset fnn7 --out mf.png",
    "study-samples": "nfarm study-samples --out results/samples",
    "studio": "nfarm studio --port 8765 --data studio",
    "export": "nfarm export fnn7.npz --onnx fnn7.onnx; nfarm export rules.fll --fis rules.fis --fcl rules.fcl",
    "animate": "nfarm animate --policy fnn7.npz --seed 3 --out run.gif",
    "info": "nfarm info fnn7.npz",
    "study": "nfarm study studies/smoke.toml --out results/smoke --backend local --workers 2",
    "bench": "nfarm bench --out bench.json --quick",
    "rules distill": "nfarm rules distill flagship.npz --out flagship.fll --max-rules 256 --seed 0",
    "rules show": "nfarm rules show field.fll --top 20 --n 1000 --seed 1",
    "explain": "nfarm explain --policy field.fll --seed 3 --step 5",
    "plot-surface": "nfarm plot-surface --policy field.fll --x goal_dx --y goal_dy --output dtheta1 --out surface.png",
    "peers": "nfarm peers --budget tiny --n 100 --out results/peers-tiny",
}


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error printed as one line (and exit status 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SEED}], got {value}")
    return value


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _share(text: str) -> float:
    value = float(text)
    if not 0 <= value <= 1:  # NaN fails too
        raise argparse.ArgumentTypeError(f"must be a share in [0, 1], got {text}")
    return value


def _option(
    p: argparse.ArgumentParser, flag: str, default: Any, text: str, *, note: str = "", shown: Any = None, **kwargs: Any
) -> None:
    """An option whose help ends with its default, "(default DEFAULT)" or "(default DEFAULT; NOTE)".

    ``default`` is read from its owner (a module's constant, a settings value the option does not map 1:1 to),
    so it is written once; an option of a settings field is :func:`nfarm.apps.options.option_from`'s.
    ``shown`` is what the help says where the parsed default is None and the command fills it in later.
    """
    p.add_argument(flag, default=default, help=with_default(text, default if shown is None else shown, note), **kwargs)


def _parsed_by(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type from a parser that raises ValueError (InputError is one) on bad text."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def _heuristics(text: str) -> tuple[str, ...]:
    from nfarm.control.heuristics import parse_heuristics

    return _parsed_by(parse_heuristics)(text)


def _noise(text: str):
    from nfarm.world.noise import parse_noise

    return _parsed_by(parse_noise)(text)


def _add_sensor_noise(p: argparse.ArgumentParser) -> None:
    from nfarm.world.noise import REFERENCE

    p.add_argument(
        "--noise",
        type=_noise,
        default=None,
        metavar="SIGMA_THETA,SIGMA_P",
        help="the policy sees noisy sensors: SIGMA_THETA,SIGMA_P (rad per joint, m per relative coordinate) or"
        f" 'reference' ({REFERENCE.sigma_theta:g},{REFERENCE.sigma_p:g}); outcomes are judged on the true state"
        " (default: no noise)",
    )
    # None, so that main can refuse --noise-seed without --noise; main then makes it 0
    p.add_argument("--noise-seed", type=_seed, default=None, help="seed of the sensor noise (default 0; needs --noise)")


def _add_noise(p: argparse.ArgumentParser) -> None:
    from nfarm.control.reactive import LAYER_SETTINGS

    _add_sensor_noise(p)
    p.add_argument(
        "--filter",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the policy filters its sensors over the run before it decides (nfarm.world.noise.SensorFilter), or"
        " not (--no-filter); default: a model's own choice (the flagship filters), no filter for other policies",
    )
    p.add_argument(
        "--margin",
        type=_margin,
        default=None,
        metavar="METRES",
        help="the safety margin: the clearance the expert plans with and the safety layers keep (default: a"
        f" model's own, else {LAYER_SETTINGS.margin:g})",
    )


def _margin(text: str) -> float:
    from nfarm.control.heuristics import check_margin

    return _parsed_by(lambda t: check_margin(float(t)))(text)


TASK_HELP = (
    "the world (TASK.md): kelly1996 (default, the paper's), kelly1996-clutter (2-3 obstacles) or kelly1996-moving"
    " (a moving obstacle and goal)"
)


OWN_TASK_HELP = (
    "the world (TASK.md): kelly1996 (the paper's), kelly1996-clutter (2-3 obstacles) or kelly1996-moving (a moving"
    " obstacle and goal); default: the one a model file records (nfarm info), else kelly1996"
)


def _add_task(p: argparse.ArgumentParser, *, own: bool = False) -> None:
    """``--task``; with ``own``, left out it is the world of the command's model file (:func:`_own_task`)."""
    from nfarm.world.task import KELLY1996, TASKS

    if own:
        p.add_argument("--task", choices=tuple(TASKS), default=None, help=OWN_TASK_HELP)
    else:
        p.add_argument("--task", choices=tuple(TASKS), default=KELLY1996.name, help=TASK_HELP)


HEURISTICS_HELP = (
    "run the policy with exactly these safety layers: 'none', 'all' (the flagship's six) or comma-separated"
    " names (default: a model file's own set; none for other policies)"
)


POLICY_HELP = "expert, greedy, field, a model file or a rule base (.fll)"


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """nfarm's parser. Given the command line ``argv``, only the command it names gets its options
    (they import what gives their defaults: the trainers, the planner, the studies; 0.2-0.3 s of a
    fresh process for every command together); every command for ``nfarm --help`` or a line naming
    none, or an unknown one."""
    parser = _Parser(
        prog="nfarm", description="Neuro-fuzzy control of a three-link arm past an obstacle (Kelly et al. 1996)."
    )
    parser.add_argument("--version", action="version", version=f"nfarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    named = next((word for word in argv or () if not word.startswith("-")), None)
    named = OLDER_NAMES.get(named, named)
    for name, (add, _) in COMMANDS.items():
        if named not in COMMANDS or name == named:
            add(sub)
    return parser


def _command(
    sub: argparse._SubParsersAction,
    name: str,
    help_text: str,
    *,
    parent: str = "",
) -> argparse.ArgumentParser:
    """The parser of command ``name`` (of ``parent``'s subcommands, if given): its help, its example and ``--quiet``.

    An older name (``OLDER_NAMES``) parses as the command itself: ``args.command`` is ``name`` either way.
    """
    aliases = [] if parent else [old for old, new in OLDER_NAMES.items() if new == name]
    example = EXAMPLES[f"{parent} {name}" if parent else name]
    description = help_text.replace("%%", "%")
    if aliases:  # nfarm --help shows them beside the name
        description += f" Also runs as: {', '.join(f'nfarm {a}' for a in aliases)} (its older name)."
    p = sub.add_parser(name, aliases=aliases, help=help_text, description=description, epilog=f"example: {example}")
    if not parent:
        p.set_defaults(command=name)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "scenarios", "Draw random scenarios (TASK.md) into a scenario file.")
    p.add_argument("--n", type=_positive, required=True, help="number of scenarios")
    p.add_argument("--seed", type=_seed, required=True, help="random seed")
    p.add_argument("--out", required=True, help="scenario file to write (JSON)")
    p.add_argument(
        "--verdicts",
        help="also write the planner's verdict on each scenario to this JSON file: solvable or not, the best path"
        " cost, the expert's path lengths",
    )
    p.add_argument("--workers", type=_positive, default=None, help="processes for the expert (default: all cores)")
    _add_task(p)


def _add_demos(sub: argparse._SubParsersAction) -> None:
    from nfarm.learning.demos import DEFAULT_SAMPLES

    p = _command(sub, "demos", "Record expert demonstrations under the paper's protocol.")
    p.add_argument(
        "--out", required=True, help="dataset file to write (.npz); with --format minari, the Minari datasets root"
    )
    _option(p, "--samples", DEFAULT_SAMPLES, "number of samples", type=_positive)
    _option(p, "--seed", 0, "random seed", type=_seed)
    p.add_argument("--workers", type=_positive, default=None, help="processes (default: all cores)")
    _add_data_format(p, "--format", "npz", under="--out", source="expert")
    _add_task(p)


def _add_data_format(p: argparse.ArgumentParser, flag: str, default: str | None, *, under: str, source: str) -> None:
    """``flag`` (npz or minari) and ``--dataset-id``: how a command writes the data set that ``under`` places."""
    p.add_argument(
        flag,
        choices=("npz", "minari"),
        default=default,
        help=f"npz (nfarm's dataset file, default) or minari (a Minari dataset under {under}; needs nfarm[minari])",
    )
    p.add_argument(
        "--dataset-id", default=None, help=f"the Minari dataset id (default nfarm/<task>/{source}-v0; {flag} minari)"
    )


def _add_train_preset(sub: argparse._SubParsersAction) -> None:
    from nfarm.learning.train import TrainSettings

    t = TrainSettings()
    p = _command(sub, "train-preset", "Train a controller preset on a dataset.")
    p.add_argument("--preset", required=True, help="fnn1 .. fnn7 or mlp")
    p.add_argument(
        "--data",
        help="dataset file, or a Minari dataset's folder or id (under MINARI_DATASETS_PATH)"
        " (default: make the default demonstrations)",
    )
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    option_from(p, t, "seed", type=_seed)
    option_from(p, t, "epochs", type=_positive)


def _add_train_flagship(sub: argparse._SubParsersAction) -> None:
    from nfarm.learning.dagger import DaggerSettings, default_runs
    from nfarm.world.task import KELLY1996, TASKS

    d = DaggerSettings()
    text = "Train the flagship controller: demonstrations, then DAgger with the expert, with heuristics."
    p = _command(sub, "train-flagship", text)
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    option_from(p, d, "seed", type=_seed)
    option_from(p, d, "iterations", type=_count)
    option_from(p, d, "scenarios_per_iteration", "--scenarios", type=_positive)
    # None: the settings' own, raised to --scenarios where that is more (_train_flagship)
    show = d.candidates_per_iteration
    option_from(p, d, "candidates_per_iteration", "--candidates", default=None, show=show, type=_positive)
    option_from(p, d, "round_samples", type=_count)
    option_from(p, d, "initial_samples", "--samples", type=_positive)
    option_from(p, d, "expert_scenarios", type=_count)
    show = f"all six: {', '.join(d.heuristics)}"
    option_from(p, d, "heuristics", type=_heuristics, show=show, note="comma-separated names, 'all' or 'none'")
    option_from(p, d.spec, "hidden", type=_positive)
    option_from(p, d.spec, "layers", type=_positive)
    option_from(p, d.spec, "members", type=_positive)
    text = "independent DAgger runs (seeds SEED, SEED+1, ...) whose committees join into one"
    shown = ", ".join(f"{default_runs(task)} in {name}" for name, task in TASKS.items())
    _option(p, "--runs", None, text, shown=shown, type=_positive)  # None: dagger.default_runs(task)
    p.add_argument("--workers", type=_positive, default=None, help="processes for the expert (default: all cores)")
    option_from(p, d, "margin", type=_margin, metavar="METRES")
    option_from(
        p,
        d,
        "sensor_filter",
        "--filter",
        action=argparse.BooleanOptionalAction,
        default=None,  # None: on in the default task, as DaggerSettings; off in the variants (_train_flagship)
        show=f"on in {KELLY1996.name}",
        note="--no-filter in the variants, where the filter is not available",
    )
    note = "'reference' or two numbers"
    option_from(p, d, "learner_noise", type=_noise, show="exact sensors", note=note, metavar="SIGMA_THETA,SIGMA_P")
    p.add_argument(
        "--save-data",
        default=None,
        metavar="PATH",
        help="also write the data set DAgger trained on (demonstrations, the expert's runs, the learner's labelled"
        " states) as a dataset file (.npz, as nfarm demos writes); with --data-format minari, the Minari datasets"
        " root",
    )
    # None: npz, and refused without --save-data (_train_flagship)
    _add_data_format(p, "--data-format", None, under="--save-data", source="dagger")
    _add_task(p)


def _add_rollout(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "rollout", "Run a policy on every scenario of a file and write the trajectories.")
    p.add_argument("--policy", required=True, help=POLICY_HELP)
    p.add_argument("--scenarios", required=True, help="scenario file (JSON)")
    p.add_argument("--out", required=True, help="trajectory file to write (JSON)")
    p.add_argument("--workers", type=_positive, default=None, help="processes (default: all cores for the expert)")
    p.add_argument("--heuristics", type=_heuristics, default=None, help=HEURISTICS_HELP)
    _add_noise(p)
    _add_task(p)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "evaluate", "Outcome rates of a policy on random scenarios, with 95%% intervals.")
    p.add_argument("--policy", required=True, help=POLICY_HELP)
    _option(p, "--n", 1000, "number of scenarios", type=_positive)
    _option(p, "--seed", 1, "scenario seed", type=_seed)
    p.add_argument("--scenarios", help="evaluate on this scenario file instead of random ones")
    p.add_argument("--json", help="also write the rates to this JSON file")
    p.add_argument(
        "--verdicts", help="the planner's verdicts on --scenarios (nfarm scenarios --verdicts), instead of planning"
    )
    p.add_argument("--workers", type=_positive, default=None, help="processes for the expert")
    p.add_argument("--record", action="store_true", help="record the rates in the model file's card (nfarm info)")
    p.add_argument("--heuristics", type=_heuristics, default=None, help=HEURISTICS_HELP)
    _add_noise(p)
    _add_task(p)


def _add_check(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "check", "Check a trajectory file against the rules of TASK.md.")
    p.add_argument("--scenarios", required=True, help="scenario file (JSON)")
    p.add_argument("--trajectories", required=True, help="trajectory file (JSON)")
    _add_task(p)


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    from nfarm.experiments.reproduce import ReproduceSettings
    from nfarm.learning.teachers import TEACHERS
    from nfarm.rules.study import BUDGETS

    r = ReproduceSettings()
    p = _command(sub, "reproduce", "Regenerate the paper's experiment: models, report and figures.")
    p.add_argument("--out", default="results", help="results folder (default results/)")
    option_from(p, r, "seeds", default=len(r.seeds), type=_positive)  # a count: seeds 0 .. N-1 (_reproduce)
    option_from(p, r, "n_scenarios", "--n", type=_positive)
    option_from(p, r, "samples", type=_positive)
    option_from(p, r, "epochs", type=_positive)
    # None: PAPER_PRESETS (_reproduce)
    option_from(p, r, "presets", default=None, show=r.presets, type=str, note="comma-separated")
    option_from(p, r, "flagship", note="about 11 min more")
    option_from(p, r, "rules", note=f"{BUDGETS[0]} to {BUDGETS[-1]} rules")
    p.add_argument("--workers", type=_positive, default=None, help="processes (default: all cores)")
    _add_sensor_noise(p)
    option_from(p, r, "teacher", choices=TEACHERS)


def _add_study_samples(sub: argparse._SubParsersAction) -> None:
    from nfarm.experiments.study import SampleStudySettings

    quick, full = SampleStudySettings(), SampleStudySettings.full()
    p = _command(sub, "study-samples", "Success and RMS error against the number of demonstration samples.")
    p.add_argument("--out", default="results/samples", help="folder to write (default results/samples)")
    p.add_argument(
        "--full",
        action="store_true",
        help=f"the full grid: up to {max(full.sizes)} samples, {len(full.seeds)} seeds, {full.n_scenarios} scenarios",
    )
    p.add_argument("--sizes", default=None, help="comma-separated sample counts (overrides the grid's)")
    # None: the grid's own (--full changes them)
    show = f"{len(quick.seeds)}, or {len(full.seeds)} with --full"
    option_from(p, quick, "seeds", default=None, show=show, type=_positive)  # a count: seeds 0 .. N-1
    show = f"{quick.n_scenarios}, or {full.n_scenarios} with --full"
    option_from(p, quick, "n_scenarios", "--n", default=None, show=show, type=_positive)
    option_from(p, quick, "epochs", default=None, show=quick.epochs, type=_positive)


def _add_study(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "study", "Run an experiment grid from a TOML spec, on local processes or on Ray; resumable.")
    p.add_argument("spec", help="study spec (TOML), e.g. studies/smoke.toml")
    p.add_argument("--out", default=None, help="folder to write (default results/<the spec's name>)")
    _option(p, "--backend", "local", "where cells run", choices=("local", "ray"))
    p.add_argument("--address", default=None, help="Ray cluster to join (default: start a local Ray instance)")
    p.add_argument("--workers", type=_positive, default=None, help="cells at once (default: all cores)")


def _add_plot_mf(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "plot-mf", "Draw the membership functions of a preset (like the paper's Figures 3-9).")
    p.add_argument("--preset", required=True, help="fnn1 .. fnn7")
    p.add_argument("--out", required=True, help="PNG file to write")


def _add_studio(sub: argparse._SubParsersAction) -> None:
    text = "Teleoperate the arm in the browser: record demonstrations, train and compare controllers."
    p = _command(sub, "studio", text)
    _option(p, "--port", 8765, "port", note="0 picks a free one", type=_count)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, this machine only)")
    p.add_argument("--data", default="studio", help="folder for saved sessions and models (default ./studio)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    _add_task(p)


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub,
        "export",
        "Export a model, heuristics included, as one ONNX graph: obs (n, 7) -> dtheta (n, 3); or a rule base (.fll)"
        " as FIS, FCL or FLL for other fuzzy engines.",
    )
    p.add_argument("model", help="model file (.npz), or rule base file (.fll)")
    p.add_argument("--onnx", help="ONNX file to write (a model)")
    p.add_argument("--fis", help="MATLAB FIS file to write (a rule base)")
    p.add_argument("--fcl", help="IEC 61131-7 FCL file to write (a rule base)")
    p.add_argument("--fll", help="fuzzylite FLL file to write (a rule base)")
    _option(p, "--check", 1000, "random observations to compare in ONNX Runtime", note="0: none", type=_count)
    _option(p, "--seed", 0, "seed of the check's observations", type=int)


def _add_animate(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "animate", "Animate one run of a policy as a GIF: arm, obstacle, goal, trail and outcome.")
    p.add_argument("--policy", required=True, help=POLICY_HELP)
    _option(p, "--seed", 0, "seed of the scenario drawn when no --scenario is given", type=int)
    p.add_argument("--scenario", help="scenario file (JSON) to take the scenario from")
    _option(p, "--index", 0, "position of the scenario in --scenario's file", type=_count)
    p.add_argument("--out", required=True, help="GIF file to write")
    _option(p, "--frames", 100, "most frames to draw", type=_positive)
    _option(p, "--fps", 15, "frames per second", type=_positive)
    _add_noise(p)
    _add_task(p)


def _add_info(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "info", "Show a model's card: preset, training data, seed, versions and evaluation figures.")
    p.add_argument("model", help="model file (.npz)")
    p.add_argument("--json", action="store_true", help="print the card as JSON")


def _add_bench(sub: argparse._SubParsersAction) -> None:
    from nfarm.experiments.bench import BenchSettings

    full, quick = BenchSettings(), BenchSettings.make(quick=True)
    text = "Measure speed side by side: our controller, torch, NumPy, scikit-fuzzy, simpful, and more."
    p = _command(sub, "bench", text)
    p.add_argument("--out", help="JSON file to write the measurements to")
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"fewer repeats, {quick.train_epochs} training epochs, {quick.expert_scenarios} expert scenarios",
    )
    p.add_argument("--model", help="model file to bench (default: train fnn7, which times training too)")
    p.add_argument("--policy", help="a rule base (.fll) to bench beside the model")
    p.add_argument(
        "--flagship", help="nfarm train-flagship's model file: its rows with memory, ONNX Runtime and its rollout"
    )
    option_from(p, full, "seed", type=int)


def _add_rules(sub: argparse._SubParsersAction) -> None:
    """``nfarm rules SUBCOMMAND``: each subcommand is a ``RULES_COMMANDS`` entry."""
    examples = "; ".join(v for k, v in EXAMPLES.items() if k.startswith("rules "))
    help_text = "Linguistic rule bases (FLL files)."
    p = sub.add_parser("rules", help=help_text, description=help_text, epilog=f"examples: {examples}")
    group = p.add_subparsers(dest="rules_command", required=True, metavar="SUBCOMMAND")
    for add, _ in RULES_COMMANDS.values():
        add(group)


def _add_rules_distill(sub: argparse._SubParsersAction) -> None:
    from nfarm.rules.distill import INPUTS, DistillSettings

    d = DistillSettings()
    text = "Distil a policy into a fuzzy rule base (FLL), fitted on the states the rules visit."
    p = _command(sub, "distill", text, parent="rules")
    p.add_argument("policy", help="the teacher: a model file (.npz), a rule base (.fll), expert, greedy or field")
    p.add_argument("--out", required=True, help="rule base to write (.fll)")
    option_from(p, d, "max_rules", type=_positive)
    option_from(p, d, "max_antecedents", type=_positive, note=f"1..{len(INPUTS)}")
    option_from(p, d, "order", type=int, choices=(0, 1))
    option_from(p, d, "rounds", type=_count)
    option_from(p, d, "grow_rounds", type=_count)
    option_from(p, d, "scenarios", type=_positive)
    option_from(p, d, "layered", type=_share)
    option_from(p, d, "labelled", type=_positive)
    option_from(p, d, "tune", type=_count, metavar="EPOCHS")
    option_from(p, d, "seed", type=_seed)
    _add_task(p, own=True)


def _add_rules_show(sub: argparse._SubParsersAction) -> None:
    text = "The rules as sentences, most fired first, with their share of all firing over seeded runs."
    p = _command(sub, "show", text, parent="rules")
    p.add_argument("rules", help="rule base (.fll)")
    _option(p, "--top", 20, "rules to print", type=_positive)
    _option(p, "--n", 1000, "seeded scenarios to run", type=_positive)
    _option(p, "--seed", 1, "scenario seed", type=_seed)
    p.add_argument("--policy", help="run this policy instead of the rule base (expert, greedy, field, a model file)")
    p.add_argument("--json", help="also write every rule's firing and share to this JSON file")
    _add_task(p)


def _add_explain(sub: argparse._SubParsersAction) -> None:
    from nfarm.rules.reading import EXPLAIN_TOP

    text = "Explain one decision of a run: inputs and their terms, the rules that fired, the output."
    p = _command(sub, "explain", text)
    p.add_argument("--policy", required=True, help="a rule base (.fll), a model file (.npz), expert, greedy or field")
    p.add_argument(
        "--seed", type=_seed, default=0, help="seed of the scenario (as nfarm animate --seed, same --task; default 0)"
    )
    _option(p, "--step", 0, "the decision to explain, from 0", type=_count)
    _option(p, "--top", EXPLAIN_TOP, "fired rules, or output sets per joint, to show", type=_positive)
    p.add_argument("--json", help="also write the explanation to this JSON file")
    _add_task(p)


def _add_plot_surface(sub: argparse._SubParsersAction) -> None:
    from nfarm.rules.reading import SURFACE_POINTS, SURFACE_RUNS

    text = "Draw a control surface: one output over two inputs, the others held at a run's state."
    p = _command(sub, "plot-surface", text)
    p.add_argument("--policy", required=True, help="a rule base (.fll), a model file (.npz), greedy or field")
    p.add_argument(
        "--x",
        default="goal_dx",
        help="input along x (default goal_dx): theta1 .. theta3, obstacle_dx, obstacle_dy, goal_dx or goal_dy",
    )
    _option(p, "--y", "goal_dy", "input along y")
    p.add_argument("--output", default="dtheta1", help="output drawn (default dtheta1): dtheta1, dtheta2 or dtheta3")
    p.add_argument("--out", required=True, help="PNG file to write")
    _option(p, "--seed", 0, "seed of the scenario whose state holds the other inputs", type=_seed)
    _option(p, "--step", 0, "step of that run whose state is held", type=_count)
    p.add_argument(
        "--range",
        choices=("observed", "full"),
        default="observed",
        help="x and y over what the policy's runs visit (default) or over the inputs' whole ranges",
    )
    _option(p, "--n", SURFACE_RUNS, "seeded runs whose visited states give the range", type=_positive)
    _option(p, "--points", SURFACE_POINTS, "grid points per axis", type=_positive)
    p.add_argument("--style", choices=("heatmap", "3d"), default="heatmap", help="heat map (default) or 3-D surface")
    _add_task(p)


def _add_peers(sub: argparse._SubParsersAction) -> None:
    from nfarm.world.scenarios import EVALUATION_SCENARIOS, EVALUATION_SEED

    p = _command(sub, "peers", "Run what users would pick instead (RL, imitation, OMPL) through nfarm's evaluation.")
    p.add_argument("--budget", required=True, choices=("tiny", "default"), help="tiny (CI, minutes) or default")
    _option(p, "--n", EVALUATION_SCENARIOS, "evaluation scenarios", type=_positive)
    _option(p, "--seed", EVALUATION_SEED, "scenario seed, and the peers' first seed", type=_seed)
    p.add_argument("--only", default=None, help="comma-separated peers (default: all; see docs/peers.md)")
    p.add_argument("--imitation-python", default=None, help="the imitation environment's Python (docs/peers.md)")
    p.add_argument("--out", required=True, help="folder for the run (resumed when it holds the same run)")


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; expected errors print one line (exit 2), an interrupt exits 130 (SIGTERM 143)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if getattr(args, "noise_seed", None) is not None and args.noise is None:
        parser.error("--noise-seed needs --noise")
    if hasattr(args, "noise_seed") and args.noise_seed is None:
        args.noise_seed = 0
    previous = _on_sigterm(_terminate)
    try:
        status = COMMANDS[args.command][1](args)
        sys.stdout.flush()  # here, so that a closed pipe is caught below
        return status
    except NfarmError as exc:
        print(f"nfarm: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except Terminated:
        print("nfarm: terminated; finished outputs are complete, no partial output was written", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("nfarm: interrupted; finished outputs are complete, no partial output was written", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (``nfarm info M | head``): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    finally:
        _on_sigterm(previous)


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


def _on_sigterm(handler: object) -> object:
    """Install a SIGTERM handler (main thread only); returns the previous one."""
    import threading

    if handler is None or threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, handler)


def _one_line(message: str) -> str:
    text = " ".join(message.split())
    return text if len(text) <= MAX_MESSAGE_CHARS else text[: MAX_MESSAGE_CHARS - 3] + "..."


def _scenarios(args: argparse.Namespace) -> int:
    import numpy as np

    from nfarm.world.scenarios import sample_scenarios, save_scenarios
    from nfarm.world.task import task_named

    task = task_named(args.task)
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed), task=task)
    if args.verdicts:
        from nfarm.running.evaluate import planner_verdicts
        from nfarm.world.files import write_json

        verdicts = planner_verdicts(scenarios, task=task, workers=args.workers, progress=not args.quiet)
        write_json(args.verdicts, verdicts)
        solved = sum(v["solvable"] for v in verdicts["verdicts"])
        _say(args, f"the planner solves {solved} of {args.n} scenarios; wrote {args.verdicts}")
    save_scenarios(args.out, scenarios, task)
    _say(args, f"wrote {args.n} scenarios to {args.out}")
    return 0


def _demos(args: argparse.Namespace) -> int:
    import numpy as np

    from nfarm.learning.demos import record_demos
    from nfarm.running.rollout import default_workers

    args.policy = "expert"  # demonstrations are the expert's (for _task's checks)
    task = _task(args)
    if args.format == "npz" and args.dataset_id is not None:
        raise NfarmError("--dataset-id names a Minari dataset: add --format minari")
    if args.format == "minari":
        from nfarm.learning.minari_format import check_target, default_id

        args.dataset_id = args.dataset_id or default_id(task)
        check_target(args.out, args.dataset_id)  # before the expert runs: nothing is recorded in vain
    recording = record_demos(
        args.samples,
        rng=np.random.default_rng(args.seed),
        task=task,
        workers=args.workers or default_workers(),
        progress=not args.quiet,
    )
    demos = recording.demos
    if args.format == "minari":
        from nfarm.learning.minari_format import save_minari

        scenarios, runs = recording.used_runs()
        save_minari(args.out, args.dataset_id, scenarios, runs, task, demos.settings, samples=len(demos))
        where = f"the Minari dataset {args.dataset_id} under {args.out}"
    else:
        demos.save(args.out)
        where = args.out
    _say(args, f"wrote {len(demos)} samples from {demos.settings['runs']} expert runs to {where}")
    return 0


def _train_preset(args: argparse.Namespace) -> int:
    import numpy as np

    from nfarm.control.fuzzy import preset
    from nfarm.learning.demos import load_data, make_demos
    from nfarm.learning.train import TrainSettings, train_preset
    from nfarm.running.rollout import default_workers
    from nfarm.world.task import KELLY1996, task_named

    spec = preset(args.preset)
    if args.data:
        demos = load_data(args.data)
    else:
        demos = make_demos(rng=np.random.default_rng(0), workers=default_workers(), progress=not args.quiet)
    task = task_named(str(demos.settings.get("task", KELLY1996.name)))  # the world the data were recorded in
    settings = TrainSettings(epochs=args.epochs, seed=args.seed)
    model, report = train_preset(spec, demos, settings, task=task, progress=not args.quiet)
    model.save(args.out)
    _say(
        args,
        f"trained {spec.name} on {len(demos)} samples in {report.seconds:.1f} s: "
        f"final RMS {report.final_rms:.4f}; wrote {args.out}",
    )
    return 0


def _train_flagship(args: argparse.Namespace) -> int:
    from nfarm.learning.dagger import FLAGSHIP, DaggerSettings, default_runs, train_flagship
    from nfarm.running.rollout import default_workers

    task = _task(args)  # an explicit --filter outside the default task is refused there
    candidates = args.candidates or max(DaggerSettings().candidates_per_iteration, args.scenarios)
    try:
        settings = DaggerSettings(
            spec=dataclasses.replace(FLAGSHIP, hidden=args.hidden, layers=args.layers, members=args.members),
            initial_samples=args.samples,
            iterations=args.iterations,
            scenarios_per_iteration=args.scenarios,
            candidates_per_iteration=candidates,
            expert_scenarios=args.expert_scenarios,
            round_samples=args.round_samples,
            heuristics=args.heuristics,
            margin=args.margin,
            sensor_filter=not task.variant if args.filter is None else args.filter,
            learner_noise=None if args.learner_noise is None else tuple(args.learner_noise.to_json()),
            seed=args.seed,
            workers=args.workers or default_workers(),
        )
    except ValueError as exc:
        raise NfarmError(str(exc)) from None
    _check_save_data(args, task)  # before the training: a target refused later would waste it
    keep = args.save_data is not None
    runs = args.runs or default_runs(task)
    model, report = train_flagship(settings, task=task, progress=not args.quiet, keep_data=keep, runs=runs)
    model.save(args.out)
    wrote = args.out
    if keep:
        data = report.data
        if args.data_format == "minari":
            from nfarm.learning.minari_format import save_dagger_minari

            save_dagger_minari(args.save_data, args.dataset_id, data, task)
            where = f"the Minari dataset {args.dataset_id} under {args.save_data}"
        else:
            data.samples.save(args.save_data)
            where = args.save_data
        wrote += f"; wrote its {len(data.samples)} samples from {len(data.runs)} runs to {where}"
    _say(
        args,
        f"trained the flagship for {task.name} in {report.seconds:.0f} s with {report.expert_labels} expert labels;"
        f" wrote {wrote}",
    )
    return 0


def _check_save_data(args: argparse.Namespace, task) -> None:
    """``nfarm train-flagship``'s --save-data, --data-format and --dataset-id: refused in one line, before any work."""
    from pathlib import Path

    if args.save_data is None:
        if args.data_format is not None or args.dataset_id is not None:
            raise NfarmError("--data-format and --dataset-id say how to write --save-data: add --save-data PATH")
        return
    args.data_format = args.data_format or "npz"
    if Path(args.save_data).resolve() == Path(args.out).resolve():
        raise NfarmError(f"{args.save_data}: --save-data and --out name the same path")
    if args.data_format == "npz":
        if args.dataset_id is not None:
            raise NfarmError("--dataset-id names a Minari dataset: add --data-format minari")
        if Path(args.save_data).is_dir():
            raise NfarmError(f"{args.save_data}: is a directory, not a dataset file (--save-data)")
        return
    from nfarm.learning.minari_format import check_target, default_id

    args.dataset_id = args.dataset_id or default_id(task, "dagger")
    check_target(args.save_data, args.dataset_id)


def _rollout(args: argparse.Namespace) -> int:
    from nfarm.running.rollout import default_workers, rollout_chunks, save_trajectories
    from nfarm.world.scenarios import load_scenarios

    task = _task(args)
    policy = _policy(args, task)
    scenarios = load_scenarios(args.scenarios, task)
    workers = args.workers or (default_workers() if policy.name == "expert" else 1)
    chunks = rollout_chunks(
        policy,
        scenarios,
        task=task,
        workers=workers,
        progress=not args.quiet,
        noise=args.noise,
        noise_seed=args.noise_seed,
    )
    counts = save_trajectories(args.out, chunks, task, policy=policy.name, noise=args.noise)  # a chunk at a time
    outcomes = ", ".join(f"{k} {v}" for k, v in counts.items())
    _say(args, f"{policy.name} on {len(scenarios)} scenarios: {outcomes}; wrote {args.out}")
    return 0


def _task(args: argparse.Namespace):
    """The ``--task`` of a command; the sensor filter knows the default world only, so far."""
    from nfarm.world.task import KELLY1996, task_named

    task = task_named(args.task)
    if task is not KELLY1996 and getattr(args, "filter", False):
        raise NfarmError(f"--filter averages one still obstacle over the run: not available in {task.name}")
    return task


def _policy(args: argparse.Namespace, task=None):
    """The ``--policy`` of a command in its world, with its ``--heuristics``, ``--margin`` and
    ``--filter`` where they were given."""
    from nfarm.control.controllers import load_policy, with_heuristics
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.expert.planner import Expert
    from nfarm.world.task import KELLY1996

    task = task or KELLY1996
    # the expert plans in the command's world; a model or rule base of the default world sees the nearest obstacle
    policy = load_policy(args.policy, task) if args.policy == "expert" else load_policy(args.policy)
    if isinstance(policy, NeuroFuzzyController) and policy.task.name != task.name:  # same arm, another world
        _say(args, f"note: {args.policy} was trained for {policy.task.name}; it runs in {task.name} on the same inputs")
    margin = getattr(args, "margin", None)
    if isinstance(policy, Expert) and margin is not None:
        policy = Expert(policy.task, margin=margin)
    heuristics = getattr(args, "heuristics", None)
    if heuristics is not None or margin is not None:
        own = getattr(policy, "heuristics", ())  # a model's own layers, kept where only --margin is given
        policy = with_heuristics(policy, own if heuristics is None else heuristics, margin)
    return _filtered(args, policy, task)


def _own_task(policy: str) -> str:
    """The world a policy names as its own: a model file's (the task it was trained for), else the
    default task (a rule base file and the baselines record none)."""
    from nfarm.control.controllers import BASELINES, load_policy
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.world.task import KELLY1996

    loaded = None if policy in BASELINES or policy.lower().endswith(".fll") else load_policy(policy)
    return loaded.task.name if isinstance(loaded, NeuroFuzzyController) else KELLY1996.name


def _filtered(args: argparse.Namespace, policy, task):
    """The policy with its sensor filter as ``--filter`` / ``--no-filter`` say (default: its own); a
    model's own filter averages one still obstacle, so it is off in the other worlds."""
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.world.noise import SensorFilter
    from nfarm.world.task import KELLY1996

    if isinstance(policy, NeuroFuzzyController):
        wanted = policy.sensor_filter if getattr(args, "filter", None) is None else args.filter
        return policy.with_(sensor_filter=wanted and task is KELLY1996)
    return SensorFilter(policy) if getattr(args, "filter", None) else policy


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.running.evaluate import evaluate, expert_verdicts, read_verdicts
    from nfarm.world.files import write_json
    from nfarm.world.scenarios import load_scenarios, sample_scenarios
    from nfarm.world.task import KELLY1996

    if args.record and args.heuristics is not None:
        raise NfarmError("--record keeps a model's own evaluation: leave out --heuristics")
    if args.record and args.noise is not None:
        raise NfarmError("--record keeps a model's evaluation with exact sensors: leave out --noise")
    if args.record and (args.filter is not None or args.margin is not None):
        raise NfarmError("--record keeps a model's own evaluation: leave out --filter, --no-filter and --margin")
    if args.record and args.task != KELLY1996.name:
        raise NfarmError("--record keeps a model's evaluation on the default task: leave out --task")
    task = _task(args)
    policy = _policy(args, task)
    if args.record and not isinstance(policy, NeuroFuzzyController):
        raise NfarmError(f"--record needs a model file, not the {policy.name!r} policy")
    if args.scenarios:
        scenarios = load_scenarios(args.scenarios, task)
    else:
        scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed), task=task)
    if args.verdicts:
        solvable, expert = read_verdicts(args.verdicts, scenarios, task)
    else:
        solvable, expert = expert_verdicts(scenarios, task=task, workers=args.workers, progress=not args.quiet)
    result, _ = evaluate(
        policy,
        scenarios,
        solvable,
        task=task,
        workers=1,
        progress=not args.quiet,
        expert=expert,
        noise=args.noise,
        noise_seed=args.noise_seed,
        clearance=True,
    )
    print(result.table())
    if args.json:
        out = result.to_json() if task is KELLY1996 else {"task": task.name, **result.to_json()}
        write_json(args.json, out, indent=2)
    if args.record:
        from nfarm.learning.card import with_evaluation

        where = {"file": args.scenarios} if args.scenarios else {"seed": args.seed, "n": args.n}
        rates_only = dataclasses.replace(result, clearances=None, joint_ratios=None, end_effector_ratios=None)
        with_evaluation(policy, rates_only, where).save(args.policy)  # the card keeps its rates as before
        _say(args, f"recorded the evaluation in {args.policy}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from nfarm.running.check import check_runs
    from nfarm.running.rollout import load_trajectories
    from nfarm.world.scenarios import load_scenarios

    task = _task(args)
    scenarios, runs = load_scenarios(args.scenarios, task), load_trajectories(args.trajectories, task)
    problems = check_runs(scenarios, runs, task, progress=not args.quiet)
    for line in problems:
        print(line)
    print(f"{len(problems)} problem(s) found")
    return 1 if problems else 0


def _reproduce(args: argparse.Namespace) -> int:
    from nfarm.experiments.reproduce import PAPER_PRESETS, ReproduceSettings, reproduce
    from nfarm.running.rollout import default_workers

    presets = tuple(p.strip() for p in args.presets.split(",")) if args.presets else PAPER_PRESETS
    try:
        settings = ReproduceSettings(
            seeds=tuple(range(args.seeds)),
            n_scenarios=args.n,
            samples=args.samples,
            epochs=args.epochs,
            presets=presets,
            workers=args.workers or default_workers(),
            flagship=args.flagship,
            rules=args.rules,
            noise=None if args.noise is None else tuple(args.noise.to_json()),
            noise_seed=args.noise_seed,
            teacher=args.teacher,
        )
    except ValueError as exc:
        raise NfarmError(str(exc)) from None
    reproduce(args.out, settings, progress=not args.quiet)
    return 0


def _study_samples(args: argparse.Namespace) -> int:
    import dataclasses

    from nfarm.experiments.study import SampleStudySettings, sample_study

    settings = SampleStudySettings.full() if args.full else SampleStudySettings()
    changes: dict = {}
    if args.sizes:
        try:
            changes["sizes"] = tuple(sorted({int(x) for x in args.sizes.split(",")}))
        except ValueError:
            raise NfarmError(f"--sizes must be comma-separated integers, got {args.sizes!r}") from None
        if min(changes["sizes"]) < 1:
            raise NfarmError("--sizes must be positive")
    if args.seeds:
        changes["seeds"] = tuple(range(args.seeds))
    if args.n:
        changes["n_scenarios"] = args.n
    if args.epochs:
        changes["epochs"] = args.epochs
    summary = sample_study(args.out, dataclasses.replace(settings, **changes), progress=not args.quiet)
    for name, answer in summary["answer"].items():
        _say(
            args,
            f"{name}: enough from {answer['enough']} samples (best {100 * answer['best_success']:.1f}% "
            f"at {answer['best_size']})",
        )
    _say(args, f"wrote {args.out}/SAMPLES.md")
    return 0


def _study(args: argparse.Namespace) -> int:
    from nfarm.experiments.engine import load_spec, run_study

    spec = load_spec(args.spec)
    out = args.out or f"results/{spec.name}"
    result = run_study(
        spec, out, backend=args.backend, workers=args.workers, address=args.address, progress=not args.quiet
    )
    for row in result.failed:
        print(f"nfarm: cell {row['cell']} failed: {row['error']}", file=sys.stderr)
    _say(
        args,
        f"{len(result.rows)} cells: {result.ran} run, {result.skipped} already done, {len(result.failed)} failed "
        f"in {result.seconds:.1f} s; wrote {out}/results.csv and {out}/TABLE.md",
    )
    return 1 if result.failed else 0


def _plot_mf(args: argparse.Namespace) -> int:
    from nfarm.control.fuzzy import preset
    from nfarm.running.plots import plot_memberships

    spec = preset(args.preset)
    if not spec.fuzzy:
        raise NfarmError(f"preset {spec.name} has no membership functions")
    plot_memberships(spec, args.out)
    _say(args, f"wrote {args.out}")
    return 0


def _studio(args: argparse.Namespace) -> int:
    from nfarm.studio import serve

    task = _task(args)
    serve(args.data, host=args.host, port=args.port, open_browser=not args.no_browser, quiet=args.quiet, task=task)
    return 0


def _export(args: argparse.Namespace) -> int:
    import importlib.util

    from tqdm import tqdm

    from nfarm.control.export import check_onnx, export_onnx
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.errors import InputError

    if args.model.lower().endswith(".fll"):
        return _export_rules(args)
    rule_formats = [f"--{k}" for k in RULE_FORMATS if getattr(args, k)]
    if rule_formats:
        raise InputError(f"{args.model}: a model exports with --onnx; {' '.join(rule_formats)} take rule bases")
    if not args.onnx:
        raise InputError(f"{args.model}: say where to write the model: --onnx OUT.onnx")
    model = NeuroFuzzyController.load(args.model)
    if args.check and importlib.util.find_spec("onnxruntime") is None:
        raise NfarmError("onnxruntime is missing: pip install 'nfarm[onnx]', or skip the check with --check 0")
    with tqdm(total=2 if args.check else 1, desc="export", unit="stage", leave=False, disable=args.quiet) as bar:
        export_onnx(model, args.onnx)
        bar.update()
        worst = check_onnx(model, args.onnx, args.check, seed=args.seed) if args.check else None
        bar.update(bool(args.check))
    heuristics = ", ".join(model.heuristics) or "no heuristics"
    if "escape" in model.heuristics:
        io = "inputs 'obs' (n, 7) and 'memory' (n, 3), outputs 'dtheta' (n, 3) and 'next_memory' (n, 3)"
    else:
        io = "input 'obs' (n, 7), output 'dtheta' (n, 3)"
    _say(args, f"wrote {args.onnx}: {model.name} with {heuristics}, {io}")
    if worst is not None:
        _say(args, f"ONNX Runtime matches act() on {args.check} random observations: max difference {worst:.1e} rad")
    return 0


RULE_FORMATS = ("fis", "fcl", "fll")


def _export_rules(args: argparse.Namespace) -> int:
    """``nfarm export RULES.fll --fis OUT --fcl OUT --fll OUT``: every text is made before any file is written."""
    from pathlib import Path

    from nfarm.errors import InputError
    from nfarm.rules.fll import fll_text, load_fll
    from nfarm.rules.interchange import fcl_text, fis_text
    from nfarm.world.files import atomic_write

    if args.onnx:
        raise InputError(f"{args.model}: a rule base exports with --fis, --fcl or --fll; --onnx takes a model (.npz)")
    targets = {k: getattr(args, k) for k in RULE_FORMATS if getattr(args, k)}
    if not targets:
        raise InputError(f"{args.model}: say where to write the rule base: --fis OUT.fis, --fcl OUT.fcl, --fll OUT.fll")
    if len({Path(p).resolve() for p in targets.values()}) < len(targets):
        raise InputError("--fis, --fcl and --fll must name different files")
    rules = load_fll(args.model)
    writers = {"fis": fis_text, "fcl": fcl_text, "fll": fll_text}
    texts = {k: writers[k](rules) for k in targets}
    for k, path in targets.items():
        atomic_write(path, lambda f, text=texts[k]: f.write(text))
    written = ", ".join(f"{k.upper()} {path}" for k, path in targets.items())
    _say(args, f"wrote {rules.name} ({len(rules)} rules, {rules.conjunction} conjunction) as {written}")
    return 0


def _animate(args: argparse.Namespace) -> int:
    from functools import partial

    import numpy as np

    from nfarm.errors import InputError
    from nfarm.running.plots import animate_run
    from nfarm.running.rollout import rollout
    from nfarm.world.scenarios import load_scenarios, sample_scenarios
    from nfarm.world.task import OUTCOMES

    task = _task(args)
    policy = _policy(args, task)
    if args.scenario:
        scenarios = load_scenarios(args.scenario, task)
        if args.index >= len(scenarios):
            raise InputError(f"{args.scenario}: --index {args.index} is out of range ({len(scenarios)} scenarios)")
        scenario, start = scenarios[args.index], args.index
    else:
        scenario, start = sample_scenarios(1, rng=np.random.default_rng(args.seed), task=task), 0
    runs = rollout(policy, scenario, task=task, noise=args.noise, noise_seed=args.noise_seed, start=start)
    outcome = OUTCOMES[int(runs.outcome[0])]
    title = f"{policy.name}, scenario {int(scenario.ids[0])}"
    if args.noise is not None:
        title += f", sensor noise {args.noise.sigma_theta:g} rad, {args.noise.sigma_p:g} m"

    frames = animate_run(
        runs.thetas[0],
        partial(scenario.world_of, 0),
        outcome,
        args.out,
        title=title,
        task=task,
        max_frames=args.frames,
        fps=args.fps,
        progress=not args.quiet,
    )
    _say(args, f"{title}: {outcome} after {len(runs.thetas[0]) - 1} steps; wrote {frames} frames to {args.out}")
    return 0


def _info(args: argparse.Namespace) -> int:
    import json

    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.learning.card import card_text

    model = NeuroFuzzyController.load(args.model)
    print(json.dumps(model.card, indent=2, sort_keys=True) if args.json else card_text(model, args.model))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from nfarm.control.neurofuzzy import NeuroFuzzyController
    from nfarm.experiments.bench import BenchSettings, run_bench
    from nfarm.world.files import write_json

    model = NeuroFuzzyController.load(args.model) if args.model else None
    flagship = NeuroFuzzyController.load(args.flagship) if args.flagship else None
    rules = None
    if args.policy:
        from nfarm.rules.fll import load_fll

        rules = load_fll(args.policy)
    settings = BenchSettings.make(args.quick, args.seed)
    result = run_bench(settings, model=model, rules=rules, flagship=flagship, say=lambda m: _say(args, m))
    if args.out:
        write_json(args.out, result.to_json(), indent=1)
    print(result.table())
    return 0


def _rules(args: argparse.Namespace) -> int:
    return RULES_COMMANDS[args.rules_command][1](args)


def _rules_distill(args: argparse.Namespace) -> int:
    from nfarm.rules.distill import DistillSettings, distill
    from nfarm.rules.fll import save_fll

    args.task = args.task or _own_task(args.policy)  # a model is distilled in its own world by default
    task = _task(args)
    teacher = _policy(args, task)
    try:
        settings = DistillSettings(
            max_rules=args.max_rules,
            max_antecedents=args.max_antecedents,
            order=args.order,
            rounds=args.rounds,
            grow_rounds=args.grow_rounds,
            scenarios=args.scenarios,
            layered=args.layered,
            labelled=args.labelled,
            tune=args.tune,
            seed=args.seed,
        )
    except ValueError as exc:
        raise NfarmError(str(exc)) from None
    rules, report = distill(teacher, settings, task=task, progress=not args.quiet)
    save_fll(args.out, rules)
    world = f" in {task.name}" if task.variant else ""
    _say(
        args,
        f"distilled {teacher.name} into {len(rules)} rules ({rules.mean_antecedents():.2f} antecedents per rule) "
        f"from {report.samples} labelled states{world} in {report.seconds:.0f} s, escape {report.escape['chosen']};"
        f" wrote {args.out}",
    )
    return 0


def _rules_show(args: argparse.Namespace) -> int:
    import numpy as np

    from nfarm.rules.fll import load_fll
    from nfarm.rules.reading import rule_usage, usage_json, usage_lines
    from nfarm.world.files import write_json
    from nfarm.world.scenarios import sample_scenarios

    task = _task(args)
    rules = load_fll(args.rules, task)
    policy = _policy(args, task) if args.policy else None
    scenarios = sample_scenarios(args.n, rng=np.random.default_rng(args.seed), task=task)
    usage = rule_usage(rules, scenarios, policy, task=task, progress=not args.quiet)
    print("\n".join(usage_lines(rules, usage, args.top)))
    if args.json:
        write_json(args.json, {**usage_json(rules, usage), "seed": args.seed}, indent=1)
    return 0


def _explain(args: argparse.Namespace) -> int:
    from nfarm.rules.reading import explain, explain_lines
    from nfarm.world.files import write_json

    task = _task(args)
    report = explain(_policy(args, task), args.seed, args.step, top=args.top, task=task)
    print("\n".join(explain_lines(report)))
    if args.json:
        write_json(args.json, report, indent=1)
    return 0


def _plot_surface(args: argparse.Namespace) -> int:
    from nfarm.rules.reading import check_variables, seeded_surface
    from nfarm.running.plots import plot_surface

    check_variables(args.x, args.y, args.output)
    task = _task(args)
    if args.policy == "expert":
        raise NfarmError(
            "the expert plans a whole path for every decision, too slow for a grid: choose a rule base,"
            " a model, greedy or field"
        )
    policy = _policy(args, task)
    surface = seeded_surface(
        policy,
        args.x,
        args.y,
        args.output,
        args.seed,
        args.step,
        observed=args.range == "observed",
        n=args.n,
        points=args.points,
        task=task,
    )
    world = f", {task.name}" if task.variant else ""
    title = f"state: seed {args.seed}, step {args.step}{world}"
    plot_surface(surface, args.out, style=args.style, title_extra=title)
    _say(args, f"wrote {args.out}: {args.output} of {policy.name} over {args.x} x {args.y} ({args.range} range)")
    return 0


def _peers(args: argparse.Namespace) -> int:
    from nfarm.peers.run import exit_status, parse_only, run_peers

    only = parse_only(args.only)
    results = run_peers(
        args.out, args.budget, n=args.n, seed=args.seed, only=only, imitation=args.imitation_python, quiet=args.quiet
    )
    return exit_status(results)


def _say(args: argparse.Namespace, message: str) -> None:
    if not args.quiet:
        print(message)


# Every command, in the order nfarm --help lists them: what adds its parser, what runs it
COMMANDS: dict[str, tuple[Callable, Callable]] = {
    "scenarios": (_add_scenarios, _scenarios),
    "demos": (_add_demos, _demos),
    "train-preset": (_add_train_preset, _train_preset),
    "train-flagship": (_add_train_flagship, _train_flagship),
    "rollout": (_add_rollout, _rollout),
    "evaluate": (_add_evaluate, _evaluate),
    "check": (_add_check, _check),
    "reproduce": (_add_reproduce, _reproduce),
    "study-samples": (_add_study_samples, _study_samples),
    "study": (_add_study, _study),
    "plot-mf": (_add_plot_mf, _plot_mf),
    "studio": (_add_studio, _studio),
    "export": (_add_export, _export),
    "animate": (_add_animate, _animate),
    "info": (_add_info, _info),
    "bench": (_add_bench, _bench),
    "rules": (_add_rules, _rules),
    "explain": (_add_explain, _explain),
    "plot-surface": (_add_plot_surface, _plot_surface),
    "peers": (_add_peers, _peers),
}
OLDER_NAMES = {"train": "train-preset", "fit": "train-flagship"}  # older names each command also runs as
RULES_COMMANDS: dict[str, tuple[Callable, Callable]] = {
    "distill": (_add_rules_distill, _rules_distill),
    "show": (_add_rules_show, _rules_show),
}


if __name__ == "__main__":
    sys.exit(main())
