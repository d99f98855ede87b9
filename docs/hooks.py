"""MkDocs hook (mkdocs.yml's ``hooks:``): results tables rendered from the results files the commands write.

A line ``<!-- results-table: NAME PATH [KEY=VALUE ...] -->`` in a page is replaced by the table NAME rendered from
the JSON file PATH (relative to the repository root) by the code that writes that table for the command itself
(REPORT.md's, SAMPLES.md's, the benchmark scripts' and ``nfarm peers``' ``markdown``, ``nfarm bench``'s
``targets_markdown``), so a page's table cannot drift from its run:
rerun the command, commit its JSON under benchmarks/results/, and the site shows the new numbers. A missing file,
an unknown table or option fails the build with one message naming the page and the marker.
"""

from __future__ import annotations

import importlib.util
import json
import re
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^<!--[ \t]*results-table:(?P<args>[^\n]*?)-->[ \t]*$", re.MULTILINE)


class TableError(Exception):
    """A results-table marker that cannot be rendered (the message says which and why)."""


def _benchmark(name: str) -> ModuleType:
    """A script of benchmarks/ as a module (its formatter lives beside the code that writes its JSON)."""
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _reproduce(data: dict[str, Any], baselines: str | None = None, solvable: str = "yes") -> str:
    from nfarm.experiments.reproduce import report_table

    if solvable not in ("yes", "no"):
        raise TableError(f"solvable={solvable!r}: yes or no")
    names = None if baselines is None else [b for b in baselines.split(",") if b]
    missing = [b for b in names or [] if b not in data["baselines"]]
    if missing:
        raise TableError(f"no baseline {', '.join(missing)} in the file (it has {', '.join(data['baselines'])})")
    return "\n".join(report_table(data, solvable=solvable == "yes", baselines=names))


def _samples(data: dict[str, Any]) -> str:
    from nfarm.experiments.study import samples_table

    return "\n".join(samples_table(data))


def _rules(data: dict[str, Any], teacher: str | None = None) -> str:
    """One teacher's table of ``nfarm rules``' study (``teacher=NAME``), or every teacher's with its heading."""
    from nfarm.rules.study import study_markdown

    if teacher is not None:
        if teacher not in data["teachers"]:
            raise TableError(f"no teacher {teacher!r} in the file (it has {', '.join(data['teachers'])})")
        data = {**data, "teachers": {teacher: data["teachers"][teacher]}}
    return study_markdown(data).rstrip("\n")


def _robustness(data: dict[str, Any]) -> str:
    return _benchmark("robustness").markdown(data["rows"])


def _worlds(data: dict[str, Any]) -> str:
    return _benchmark("worlds_table").markdown(data["rows"])


def _teachers(data: dict[str, Any]) -> str:
    return _benchmark("teachers").markdown(data["rows"], tuple(data["settings"]["presets"])).rstrip("\n")


def _peers(data: dict[str, Any], peers: str | None = None) -> str:
    """``nfarm peers``' results.json: every peer's row, or those ``peers=A,B,...`` names, in that order."""
    from nfarm.peers.run import markdown

    names = None if peers is None else [p for p in peers.split(",") if p]
    missing = [p for p in names or [] if p not in data["peers"]]
    if missing:
        raise TableError(f"no peer {', '.join(missing)} in the file (it has {', '.join(data['peers'])})")
    return markdown(data, names)


def _bench(data: dict[str, Any]) -> str:
    from nfarm.experiments.bench import targets_markdown

    return targets_markdown(data)


FLAGSHIP_CELLS = (  # docs/results.md's flagship row: the model (train-flagship's defaults) before its rates
    "**flagship** (DAgger + heuristics, 2 cm margin, sensor filter, three DAgger runs joined; "
    "`nfarm train-flagship`'s defaults, `nfarm evaluate --seed 2026`)",
    "15 conc., local centroid",
    "6 × (256, 256)",
    "—",
)


def _flagship(data: dict[str, Any], policy: str = "flagship", noise: str = "none") -> str:
    """One row of benchmarks/robustness.py's file (``policy``, ``noise``) in the layout of REPORT.md's table (the
    ``reproduce`` table above it): the flagship's row of docs/results.md, its rates bold but the timeout's."""
    found = [r for r in data["rows"] if r["policy"] == policy and r["noise"] == noise]
    if not found:
        raise TableError(f"no row of policy {policy!r} at noise {noise!r} in the file")
    rates = [f"{100 * found[0][o]:.1f}" for o in ("success", "collision", "joint_limit", "timeout")]
    return "| " + " | ".join([*FLAGSHIP_CELLS, *(f"**{r}**" for r in rates[:3]), rates[3]]) + " |"


TABLES: dict[str, Callable[..., str]] = {
    "reproduce": _reproduce,  # nfarm reproduce's summary.json: REPORT.md's table
    "samples": _samples,  # nfarm study-samples' summary.json: SAMPLES.md's table
    "rules": _rules,  # benchmarks/rules_distill.py (nfarm reproduce --rules): REPORT.md's rules tables
    "robustness": _robustness,  # benchmarks/robustness.py
    "worlds": _worlds,  # benchmarks/worlds_table.py
    "teachers": _teachers,  # benchmarks/teachers.py (nfarm reproduce --teacher NAME for each teacher)
    "flagship": _flagship,  # benchmarks/robustness.py: a row of it as results.md's flagship row
    "peers": _peers,  # nfarm peers' results.json (benchmarks/peers_moderate.py's run)
    "bench": _bench,  # nfarm bench --out FILE: the flagship's rows against issue 22's targets
}


def render(args: str) -> str:
    """The table a marker's arguments (``NAME PATH [KEY=VALUE ...]``) name, as Markdown."""
    words = args.split()
    if len(words) < 2:
        raise TableError("a marker is <!-- results-table: NAME PATH [KEY=VALUE ...] -->")
    name, path, *rest = words
    if name not in TABLES:
        raise TableError(f"unknown table {name!r} (known: {', '.join(TABLES)})")
    options = dict(word.partition("=")[::2] for word in rest)
    file = ROOT / path
    if not file.is_file():
        raise TableError(f"no results file {path} (relative to {ROOT})")
    data = json.loads(file.read_text(encoding="utf-8"))
    try:
        return TABLES[name](data, **options)
    except TypeError as error:
        raise TableError(f"table {name!r}: {error}") from None
    except KeyError as error:
        raise TableError(f"{path} is not a {name!r} results file: it has no {error}") from None


def expand(markdown: str, where: str = "page") -> str:
    """The Markdown with every results-table marker replaced by its table."""

    def table(match: re.Match) -> str:
        try:
            return render(match["args"])
        except TableError as error:
            raise TableError(f"{where}: {match[0].strip()}: {error}") from None

    return MARKER.sub(table, markdown)


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    """MkDocs' page event: the page's markers expanded (a marker that fails stops the build)."""
    from mkdocs.exceptions import PluginError

    try:
        return expand(markdown, page.file.src_uri)
    except TableError as error:
        raise PluginError(f"results table: {error}") from None
