"""The documentation against the code: every ``nfarm`` command line the README and the pages show is one the CLI
parses (command, ``rules`` subcommand, options, positionals), and the README stays a short front door."""

import argparse
import re
from pathlib import Path

import pytest

from nfarm.apps.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
README_COMMANDS = [
    "python3 -m venv .venv && .venv/bin/pip install -c constraints.txt -e . && .venv/bin/nfarm reproduce",
    "python3 -m venv .venv && .venv/bin/pip install -q -c constraints.txt -e '.[test]'"
    " && .venv/bin/ruff check src tests benchmarks && .venv/bin/python -m pytest -q",
]
NOT_SHELL = {"python", "toml", "json"}  # code blocks whose lines are no command lines


def command_lines(markdown: str) -> list[str]:
    """Every ``nfarm ...`` command in a Markdown text: lines of shell code blocks and inline code spans.

    A span may wrap over lines of its paragraph; ``\\|`` (a table cell's escaped pipe) stands for alternatives.
    """
    found: list[str] = []
    paragraphs: list[list[str]] = [[]]
    fence: str | None = None
    for line in markdown.splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            fence = stripped[3:].strip().lower() if fence is None else None
            paragraphs.append([])
        elif fence is not None:
            if fence not in NOT_SHELL:
                code = re.sub(r"\s#.*", "", line)
                found += _commands(re.split(r"&&|;|\|", code))
        elif stripped:
            paragraphs[-1].append(stripped)
        else:
            paragraphs.append([])
    for paragraph in paragraphs:
        for span in re.findall(r"`([^`]+)`", " ".join(paragraph)):
            found += _commands(re.split(r"&&|;", span.replace("\\|", " | ")))
    return found


def _commands(segments: list[str]) -> list[str]:
    """The segments that are an nfarm command: ``nfarm ...``, ``$ nfarm ...`` or ``.venv/bin/nfarm ...``."""
    out = []
    for segment in segments:
        words = segment.split()
        while words and (words[0] == "$" or re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", words[0])):
            words = words[1:]
        if len(words) > 1 and words[1].endswith(":"):  # a message (``nfarm: error: ...``), not a command line
            continue
        if words and (words[0] == "nfarm" or words[0].endswith("/nfarm")):
            out.append(" ".join(["nfarm", *words[1:]]))
    return out


def _choices(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def problems(line: str, parser: argparse.ArgumentParser) -> list[str]:
    """What in one ``nfarm ...`` command line the parser does not define (empty when it all exists).

    Placeholders (``MODEL``, ``RULES.fll``, ``[--seed S | --scenario FILE]``, ``...``) are fine where the parser
    takes a value or a positional; an option is checked by name, ``--fis/--fcl/--fll`` as three options.
    """
    words = [w.strip("[](){},") for w in line.split()[1:]]
    words = [w for w in words if w]
    prog = "nfarm"
    commands = _choices(parser)
    if words and not words[0].startswith("-"):
        if words[0] not in commands:
            return [f"{line!r}: no command {words[0]!r}"]
        prog, parser, words = f"nfarm {words[0]}", commands[words[0]], words[1:]
        subcommands = _choices(parser)
        if subcommands and words:
            if words[0] not in subcommands:
                return [f"{line!r}: {prog} has no subcommand {words[0]!r}"]
            prog, parser, words = f"{prog} {words[0]}", subcommands[words[0]], words[1:]
    options = {name: action for action in parser._actions for name in action.option_strings}
    positionals = [a for a in parser._actions if not a.option_strings and not isinstance(a, argparse._SubParsersAction)]
    found, expects_value, alternative, n_positional = [], False, False, 0
    for word in words:
        if word == "...":
            expects_value = False
        elif word == "|":  # what follows is another choice for the word before it
            alternative, expects_value = not expects_value, False
        elif word.startswith("-") and not re.fullmatch(r"-[\d.]+", word):
            for name in word.split("/"):
                action = options.get(name.split("=")[0])
                if action is None:
                    found.append(f"{line!r}: {prog} has no option {name!r}")
                # an unknown option is reported once: the word after it is taken as its value
                expects_value = (action is None or action.nargs != 0) and "=" not in name
            alternative = False
        elif expects_value or alternative:
            expects_value = alternative = False
        else:
            n_positional += 1
    if n_positional > len(positionals):
        found.append(f"{line!r}: {prog} takes {len(positionals)} positional(s), the line gives {n_positional}")
    return found


@pytest.fixture(scope="module")
def parser():
    return build_parser()


def test_the_checker_refuses_what_the_cli_lacks(parser):
    good = "nfarm rollout --policy expert\\|MODEL --scenarios FILE --out RUNS.json [--heuristics none\\|all\\|NAME,...]"
    assert command_lines(f"| `{good}` | runs |") == [good.replace("\\|", " | ")]
    assert problems(command_lines(f"| `{good}` | runs |")[0], parser) == []
    assert problems("nfarm export RULES.fll --fis/--fcl/--fll OUT", parser) == []
    assert problems("nfarm rules show RULES.fll [--top 20]", parser) == []
    assert problems("nfarm --version", parser) == []
    made_up = problems("nfarm rollout --policy fnn7.npz --scenarios s.json --out r.json --speed 3", parser)
    assert made_up == [
        "'nfarm rollout --policy fnn7.npz --scenarios s.json --out r.json --speed 3': nfarm rollout has no option '--speed'"
    ]
    assert problems("nfarm export M --fis/--onnx2 OUT", parser) == [
        "'nfarm export M --fis/--onnx2 OUT': nfarm export has no option '--onnx2'"
    ]
    assert problems("nfarm evaluat --policy P", parser) == ["'nfarm evaluat --policy P': no command 'evaluat'"]
    assert problems("nfarm rules explain R.fll", parser) == [
        "'nfarm rules explain R.fll': nfarm rules has no subcommand 'explain'"
    ]
    assert problems("nfarm fit MODEL.npz --out m.npz", parser) == [
        "'nfarm fit MODEL.npz --out m.npz': nfarm fit takes 0 positional(s), the line gives 1"
    ]
    # an option of another command is no option of this one
    assert problems("nfarm scenarios --n 3 --seed 1 --out s.json --record", parser) != []


def test_command_lines_are_found_in_code_blocks_and_wrapped_spans():
    text = (
        "Run `nfarm scenarios --n 1000\n--seed 99` first.\n\n"
        "```bash\n.venv/bin/nfarm studio --port 9000  # a comment --not-an-option\n"
        "nfarm scenarios --n 1 --seed 1 --out s.json && nfarm check --scenarios s.json --trajectories r.json\n```\n"
        "```python\nnfarm.load_policy('x')  # nfarm rollout --nothing\n```\n"
        "`nfarm.world.task` and `nfarm: error: FILE` are no commands."
    )
    assert command_lines(text) == [
        "nfarm studio --port 9000",
        "nfarm scenarios --n 1 --seed 1 --out s.json",
        "nfarm check --scenarios s.json --trajectories r.json",
        "nfarm scenarios --n 1000 --seed 99",
    ]


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_documented_command_line_parses(path, parser):
    lines = command_lines(path.read_text(encoding="utf-8"))
    assert [p for line in lines for p in problems(line, parser)] == []


def test_the_docs_show_many_command_lines():
    lines = [line for path in DOCS for line in command_lines(path.read_text(encoding="utf-8"))]
    assert len(lines) > 100


def test_readme_command_table_names_every_command(parser):
    lines = command_lines(README.read_text(encoding="utf-8"))
    shown = {tuple(line.split()[1:3]) for line in lines} | {(line.split() + [""])[1] for line in lines}
    for name, sub in _choices(parser).items():
        subcommands = _choices(sub)
        for subname in subcommands or [None]:
            assert (name if subname is None else (name, subname)) in shown, (name, subname)
    # rollout's and evaluate's --heuristics, and export's rule base formats, are in the table
    table = [
        line for line in lines if line.startswith(("nfarm rollout --policy", "nfarm evaluate --policy", "nfarm export"))
    ]
    assert any("--heuristics" in line for line in table if line.startswith("nfarm rollout"))
    assert any("--heuristics" in line for line in table if line.startswith("nfarm evaluate"))
    assert any("--fis" in line and "--fcl" in line and "--fll" in line for line in table)


def test_readme_is_a_short_front_door_with_the_two_commands_first():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    first_block = re.search(r"```[a-z]*\n(.*?)```", text, re.S)
    assert first_block is not None
    assert first_block.group(1).splitlines() == README_COMMANDS


def test_ci_runs_the_readme_test_command_in_order():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    last = [line for line in ci.splitlines() if line.startswith("python3 -m venv .venv &&")]
    assert len(last) == 1
    position = 0
    for part in README_COMMANDS[1].split(" && "):
        found = last[0].find(part, position)
        assert found >= 0, part
        position = found + len(part)
    build = last[0].find("mkdocs build --strict")
    assert last[0].find("ruff check") < build < last[0].find("pytest"), "the docs build runs after ruff, before pytest"


def test_every_page_is_in_the_nav_and_every_image_exists():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    for page in (ROOT / "docs").glob("*.md"):
        assert re.search(rf":\s*{re.escape(page.name)}\s*$", nav, re.M), page.name
        for image in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            assert (page.parent / image).is_file(), (page.name, image)
    for image in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", README.read_text(encoding="utf-8")):
        assert (ROOT / image).is_file(), image


def _hooks():
    """docs/hooks.py (mkdocs.yml's hook) as a module."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


PAGES = sorted((ROOT / "docs").glob("*.md"))
RENDERED = {  # page: figures its tables show, from the committed results files its markers name
    "results.md": (
        "| fnn7 | 15 conc. | 100 | 0.0258 ± 0.0017 | 7.3 ± 0.5 | 13.0 ± 0.4 | 41.0 ± 4.1 | 38.7 ± 4.4 |",
        "| 15 conc., local centroid | 6 × (256, 256) | — | **99.6** | **0.0** | **0.0** | 0.4 |",  # robustness.json
    ),
    "noise.md": ("| expert_filtered | 2x reference | 99.6 [99.0, 99.8] | 0.0 | 0.0 | 0.4 | +0.063 |",),
    "worlds.md": ("| kelly1996-clutter | flagship | 97.1 [95.9, 98.0] | 0.0 | 0.0 | 2.9 | +0.020 | 1.14 |",),
    "rules.md": (
        "| fnn7 itself | — | — | — | **7.1** [5.7, 8.9] | 11.6 | 42.4 | 38.9 | **85.0** [82.7, 87.1] | 0.0 | 15.0 |",
    ),
    "studies.md": ("| fnn7 | 20000 | 7.1 ± 1.1 | 11.0 ± 1.9 | 77.3 ± 2.7 | 4.6 ± 1.5 | 0.0601 ± 0.0027 |",),
    "peers.md": (
        "| `field-hesitant` | 66.3 (57 of 86) | 72.2 [69.3, 74.9] |",
        "| ppo | 151,552 env steps | 32.5 [26.4, 39.3]; 2 seeds: 35.2 ± 2.7 | 20.5 | 28.0 | 19.0 | -0.034 | 2.22 (65) "
        "| 599 s (2 seeds) |",  # peers_moderate.json
        "| ompl-rrtconnect | 1 s a plan | 100.0 [98.1, 100.0] | 0.0 | 0.0 | 0.0 | +0.002 | 1.78 (200) | 69 s |",
    ),
    "performance.md": (  # bench_flagship_default.json
        "| flagship + 6 heuristics and memory, batch 1 | 62.8 µs | 967,680 multiply-adds (2 passes), 1,935 kB of "
        "weights: 6.46 µs computing, 13.90 µs reading | at most 20 µs: **not met** |",
        "| ONNX Runtime, batch 1000 | 21,027 /s (nfarm 32,680 /s: 1.6x the time) |  | within 2x: **met** |",
    ),
}


def test_results_tables_render_from_their_files():
    hooks = _hooks()
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        expanded = hooks.expand(text, page.name)
        assert hooks.MARKER.search(expanded) is None, page.name
        for figure in RENDERED.get(page.name, ()):
            assert "<!-- results-table:" in text, f"{page.name} lost its marker"
            assert figure in expanded, (page.name, figure)
            assert figure not in text, f"{page.name} types the rendered table by hand"
    results = hooks.expand((ROOT / "docs" / "results.md").read_text(encoding="utf-8"))
    table = [line for line in results.splitlines() if line.startswith("|")]
    assert table[0].endswith("| timeout |") and len(table) == 2 + 8 + 3 + 1  # controllers, baselines, flagship
    assert table[-1].startswith("| **flagship**") and "| greedy | - | - | - | 77.5 | 9.6 | 0.0 | 12.9 |" in table


def _cells(row: str) -> list[str]:
    """A Markdown table row's cells, a bold cell's ``**`` taken off."""
    cells = [c.strip() for c in row.strip().strip("|").split("|")]
    return [c[2:-2] if len(c) > 4 and c.startswith("**") and c.endswith("**") else c for c in cells]


def test_the_new_results_tables_show_their_files_numbers():
    """The peers, bench and flagship markers, rendered, against the committed JSON they name, number for number."""
    import json

    hooks = _hooks()
    results = ROOT / "benchmarks" / "results"

    peers = json.loads((results / "peers_moderate.json").read_text(encoding="utf-8"))
    page = (ROOT / "docs" / "peers.md").read_text(encoding="utf-8")
    marker = next(m for m in hooks.MARKER.finditer(page) if m["args"].split()[0] == "peers")
    rows = [_cells(r) for r in hooks.render(marker["args"]).splitlines()[2:]]
    assert [r[0] for r in rows] == [
        "expert", "nfarm-dagger", "nfarm-dagger-crisp", "imitation-dagger", "imitation-bc", "ppo", "sac",
        "ompl-rrtconnect",
    ]  # fmt: skip
    assert set(r[0] for r in rows) == set(peers["peers"])
    for row in rows:
        entry = peers["peers"][row[0]]
        low, high = entry["ci95"]["success"]
        assert row[2].startswith(f"{100 * entry['rates']['success']:.1f} [{100 * low:.1f}, {100 * high:.1f}]")
        assert row[3:6] == [f"{100 * entry['rates'][o]:.1f}" for o in ("collision", "joint_limit", "timeout")]
        assert row[6] == f"{entry['clearance']['p5']:+.3f}"
        assert row[7] == f"{entry['path_length_ratio']['joint']['median']:.2f} ({entry['path_length_ratio']['n']})"
        assert row[8].startswith(f"{entry['seconds']:.0f} s")
    with pytest.raises(hooks.TableError, match=r"no peer nope in the file"):
        hooks.render("peers benchmarks/results/peers_moderate.json peers=expert,nope")

    bench = json.loads((results / "bench_flagship_default.json").read_text(encoding="utf-8"))
    values = {r["name"]: r["value"] for r in bench["rows"]}
    page = (ROOT / "docs" / "performance.md").read_text(encoding="utf-8")
    marker = next(m for m in hooks.MARKER.finditer(page) if m["args"].split()[0] == "bench")
    assert marker["args"].split()[1] == "benchmarks/results/bench_flagship_default.json"
    rows = {r[0]: r[1:] for r in map(_cells, hooks.render(marker["args"]).splitlines()[2:])}
    assert len(rows) == 14
    assert rows["flagship + 6 heuristics and memory, batch 1"][0] == "62.8 µs"
    assert f"{values['flagship + 6 heuristics and memory, batch 1']:.3g}" == "62.8"
    assert rows["flagship + 6 heuristics and memory, batch 100000"][0] == (
        f"{values['flagship + 6 heuristics and memory, batch 100000']:,.0f} /s"
    )
    assert rows["fnn7, batch 100000"] == [
        f"{values['ours, batch 100000']:,.0f} /s",
        "5,900 multiply-adds (1 pass), 24 kB of weights: 0.04 µs computing, 0.17 µs reading",
        f"at least the bare MLP: **met** ({bench['ratios']['batch 100000: ours decisions/s / bare NumPy MLP']:.1f}x)",
    ]
    assert rows["`nfarm rollout` flagship, 1000 scenarios, fresh process"] == [
        f"{values['nfarm rollout flagship, 1000 scenarios']:.3g} s",
        "",
        "at most 3 s: **met**",
    ]
    assert rows["expert, plan one scenario (median of 20)"] == ["13.6 ms", "", "at most 5 ms: **not met**"]

    robustness = json.loads((results / "robustness.json").read_text(encoding="utf-8"))
    row = next(r for r in robustness["rows"] if r["policy"] == "flagship" and r["noise"] == "none")
    assert robustness["scenarios"] == {"seed": 2026, "n": 1000, "solvable": 1000}
    rendered = _cells(hooks.render("flagship benchmarks/results/robustness.json policy=flagship noise=none"))
    assert rendered[4:] == [f"{100 * row[o]:.1f}" for o in ("success", "collision", "joint_limit", "timeout")]
    with pytest.raises(hooks.TableError, match=r"no row of policy 'nope' at noise 'none'"):
        hooks.render("flagship benchmarks/results/robustness.json policy=nope")


def test_a_results_marker_that_cannot_render_says_why():
    hooks = _hooks()
    with pytest.raises(hooks.TableError, match=r"page\.md: .*unknown table 'nope' \(known: reproduce"):
        hooks.expand("text\n<!-- results-table: nope benchmarks/results/rules.json -->\n", "page.md")
    with pytest.raises(hooks.TableError, match=r"no results file benchmarks/results/missing\.json"):
        hooks.expand("<!-- results-table: rules benchmarks/results/missing.json -->", "page.md")
    with pytest.raises(hooks.TableError, match=r"no baseline teacher in the file"):
        hooks.render("reproduce benchmarks/results/reproduce_summary.json baselines=teacher")
    with pytest.raises(hooks.TableError, match=r"table 'worlds': .*unexpected keyword argument 'solvable'"):
        hooks.render("worlds benchmarks/results/worlds_table.json solvable=no")
    with pytest.raises(hooks.TableError, match=r"is not a 'samples' results file"):
        hooks.render("samples benchmarks/results/rules.json")


def test_readme_results_table_is_the_reproduce_summarys():
    """The README's table against ``nfarm reproduce``'s table of the committed summary.json, cell for cell: every
    controller row and the expert's, greedy's and field's; the README names mlp and the expert in words, marks mlp's
    RMS with a footnote's ``*`` and writes a long dash. Its flagship row is today's flagship (``nfarm evaluate``),
    not the summary's (a flagship of before the margin), and is not checked."""
    import json

    from nfarm.experiments.reproduce import report_table

    summary = json.loads((ROOT / "benchmarks" / "results" / "reproduce_summary.json").read_text(encoding="utf-8"))
    rendered = report_table(summary, solvable=False, baselines=["expert", "greedy", "field"])
    lines = README.read_text(encoding="utf-8").splitlines()
    start = lines.index(rendered[0])  # the same header
    table = lines[start : start + len(rendered) + 1]
    assert [r for r in table if r.startswith("| **flagship**")], "the README's table lost its flagship row"
    table = [r for r in table if not r.startswith("| **flagship**")]

    def cells(row: str) -> list[str]:
        words = [c.strip().replace("—", "-").removesuffix(" *") for c in row.strip().strip("|").split("|")]
        return [{"mlp (plain network)": "mlp", "expert (planner)": "expert"}.get(words[0], words[0]), *words[1:]]

    assert [cells(r) for r in table] == [cells(r) for r in rendered]
