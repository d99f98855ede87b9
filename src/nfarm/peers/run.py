"""``nfarm peers``: run every peer on one scenario set, then judge and measure each one's file.

``DIR/scenarios.json`` holds the run's scenarios (``nfarm scenarios --n N --seed S``); each peer
writes ``DIR/PEER.json`` (TASK.md's trajectory file; further seeds ``PEER.seedK.json``) and
``DIR/PEER.meta.json`` (its budget, what it used, its time and learning curve), then this module
reads the files back and writes ``DIR/results.json`` and the figures. A peer whose meta file
names files that all exist is complete and is skipped when the run is resumed; a missing library
is reported, not raised.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

import nfarm
from nfarm.errors import InputError
from nfarm.peers import BUDGETS, PEERS, Peer
from nfarm.world.scenarios import EVALUATION_SCENARIOS, EVALUATION_SEED

RESULTS_VERSION = 1
SOURCE = Path(nfarm.__file__).resolve().parents[1]  # the folder holding the nfarm package
ROOT = SOURCE.parent  # the repository, for an editable install


def parse_only(text: str | None) -> tuple[str, ...]:
    """The peers ``--only`` names (comma-separated), in the registry's order; all when None."""
    if text is None:
        return tuple(PEERS)
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in PEERS]
    if unknown or not names:
        raise InputError(f"--only: unknown peer {', '.join(unknown) or repr(text)}; the peers are {', '.join(PEERS)}")
    return tuple(p for p in PEERS if p in names)


def imitation_python(given: str | None = None) -> str:
    """The Python of the imitation environment: ``--imitation-python``, else ``NFARM_IMITATION_PYTHON``,
    else ``.venv-imitation/bin/python`` in the repository."""
    return given or os.environ.get("NFARM_IMITATION_PYTHON") or str(ROOT / ".venv-imitation" / "bin" / "python")


def run_peers(
    out: str | os.PathLike,
    budget: str,
    *,
    n: int = EVALUATION_SCENARIOS,
    seed: int = EVALUATION_SEED,
    only: tuple[str, ...] | None = None,
    imitation: str | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run the peers ``only`` names (all by default) into ``out``; returns results.json's content."""
    from nfarm.running.evaluate import expert_verdicts
    from nfarm.running.rollout import default_workers
    from nfarm.world.files import write_json
    from nfarm.world.scenarios import sample_scenarios, save_scenarios

    if budget not in BUDGETS:
        raise InputError(f"--budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
    names = tuple(PEERS) if only is None else only
    folder = Path(out)
    identity = {"task": "kelly1996", "budget": budget, "n": int(n), "seed": int(seed)}
    previous = _open_run(folder, identity)
    scenarios = sample_scenarios(n, rng=np.random.default_rng(seed))
    save_scenarios(folder / "scenarios.json", scenarios)
    _say(
        quiet, f"peers {', '.join(names)} on {n} scenarios (seed {seed}), budget {budget}; the expert's verdicts first"
    )
    solvable, expert = expert_verdicts(scenarios, workers=default_workers(), progress=not quiet)
    status = {**previous, **_run_each(folder, names, identity, imitation, quiet)}
    peers = _entries(folder, status, identity, scenarios, solvable, expert)
    results = {"version": RESULTS_VERSION, "run": identity, "peers": peers, "figures": _figures(folder, peers)}
    write_json(folder / "results.json", results, indent=1)
    _say(quiet, markdown(results))
    return results


def _open_run(folder: Path, identity: dict[str, Any]) -> dict[str, Any]:
    """The peers' statuses a resumed run of ``identity`` recorded in ``folder``; a new run starts its results.json."""
    from nfarm.world.files import read_json, write_json

    results_path = folder / "results.json"
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    if not (folder.is_dir() and any(folder.iterdir())):
        write_json(results_path, {"version": RESULTS_VERSION, "run": identity, "peers": {}}, indent=1)
        return {}
    if not results_path.is_file():
        raise InputError(f"{folder}: holds files of something else (no results.json); give an empty or new folder")
    data = read_json(results_path)
    if not isinstance(data, dict) or data.get("run") != identity:
        held = data.get("run") if isinstance(data, dict) else None
        raise InputError(f"{folder}: holds another run ({_describe(held)}), not {_describe(identity)}")
    return data.get("peers", {}) if isinstance(data.get("peers"), dict) else {}


def _run_each(
    folder: Path, names: tuple[str, ...], identity: dict[str, Any], imitation: str | None, quiet: bool
) -> dict[str, dict[str, Any]]:
    """Run each named peer that is not complete yet; the status of each."""
    status: dict[str, dict[str, Any]] = {}
    for name in names:
        if _complete(folder, name, identity):
            _say(quiet, f"{name}: complete in {folder}, skipped")
            status[name] = {"status": "done"}
            continue
        _say(quiet, f"{name}: running (log: {folder / (name + '.log')})")
        status[name] = _run_worker(PEERS[name], folder, identity["budget"], identity["seed"], imitation, quiet)
        _say(
            quiet,
            f"{name}: {status[name]['status']}" + (f" ({status[name]['reason']})" if "reason" in status[name] else ""),
        )
    return status


def _entries(
    folder: Path, status: dict[str, dict[str, Any]], identity: dict[str, Any], scenarios, solvable: np.ndarray, expert
) -> dict[str, Any]:
    """results.json's entry of every peer with a status, in the registry's order: measured when complete."""
    peers: dict[str, Any] = {}
    for name in PEERS:
        if name not in status:
            continue
        if _complete(folder, name, identity):
            peers[name] = measure(folder, name, scenarios, solvable, expert)
        elif status[name].get("status") == "done":  # done once, its files gone since
            peers[name] = {"status": "incomplete", "reason": "its files are incomplete: run it again"}
        else:
            peers[name] = {k: v for k, v in status[name].items() if k in ("status", "reason")}
    return peers


def _describe(run: Any) -> str:
    if not isinstance(run, dict):
        return "unreadable"
    return f"budget {run.get('budget')}, n {run.get('n')}, seed {run.get('seed')}"


def _say(quiet: bool, message: str) -> None:
    if not quiet:
        print(message, flush=True)


def _meta(folder: Path, name: str) -> dict[str, Any] | None:
    path = folder / f"{name}.meta.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _complete(folder: Path, name: str, identity: dict[str, Any]) -> bool:
    meta = _meta(folder, name)
    if meta is None or meta.get("budget") != identity["budget"] or meta.get("seed") != identity["seed"]:
        return False
    files = meta.get("files")
    return isinstance(files, list) and bool(files) and all((folder / str(f)).is_file() for f in files)


def _run_worker(peer: Peer, folder: Path, budget: str, seed: int, imitation: str | None, quiet: bool) -> dict:
    """Run one peer's worker process; its output goes to ``DIR/PEER.log``."""
    env = dict(os.environ)
    if peer.interpreter == "imitation":
        python = imitation_python(imitation)
        if not Path(python).is_file():
            return {"status": "missing", "reason": f"no imitation environment at {python} ({peer.install})"}
        env["PYTHONPATH"] = str(SOURCE)
    else:
        python = sys.executable
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SOURCE), env.get("PYTHONPATH", "")) if p)
    settings = BUDGETS[budget][peer.name]
    job = json.dumps(
        {"peer": peer.name, "budget": budget, "settings": settings, "seed": seed, "folder": str(folder), "quiet": quiet}
    )
    log_path = folder / f"{peer.name}.log"
    with open(log_path, "w", encoding="utf-8") as log:
        process = subprocess.Popen(
            [python, "-m", "nfarm.peers.worker", job], stdout=log, stderr=subprocess.STDOUT, env=env
        )
        try:
            code = process.wait()
        except BaseException:  # an interrupt: stop the peer too; its finished files stay
            process.terminate()
            process.wait()
            raise
    from nfarm.peers.worker import MISSING

    tail = _last_line(log_path)
    if code == MISSING:
        return {"status": "missing", "reason": tail}
    if code != 0:
        return {"status": "failed", "reason": f"exit status {code}: {tail}"}
    return {"status": "done"}


def _last_line(path: Path) -> str:
    lines = [line for line in path.read_text(encoding="utf-8", errors="replace").splitlines() if line.strip()]
    lines = [
        line for line in lines if "leaked" not in line and "nanobind" not in line and "skipped remainder" not in line
    ]
    return lines[-1].strip()[:300] if lines else "no output"


def measure(folder: Path, name: str, scenarios, solvable: np.ndarray, expert) -> dict[str, Any]:
    """One complete peer's entry of results.json, every rate read from its trajectory files."""
    from nfarm.running.check import check_runs
    from nfarm.running.evaluate import EvalResult, path_length_ratios, run_clearances, wilson
    from nfarm.running.rollout import load_trajectories
    from nfarm.world.task import OUTCOMES

    meta = _meta(folder, name) or {}
    per_file = []
    for file in meta["files"]:
        runs = load_trajectories(folder / file)
        problems = check_runs(scenarios, runs)
        if problems:
            per_file.append({"trajectories": file, "problems": len(problems), "first_problem": problems[0]})
            continue
        joint, end_effector = path_length_ratios(runs, expert)
        result = EvalResult(
            name,
            runs.counts(),
            runs.counts(solvable),
            float(meta.get("seconds", 0.0)),
            int(sum(len(t) - 1 for t in runs.thetas)),
            tuple(run_clearances(runs, scenarios).tolist()),
            tuple(joint.tolist()),
            tuple(end_effector.tolist()),
        )
        every, among = result.rates(), result.rates(solvable=True)
        clearance = result.clearance_figures() or {}
        per_file.append(
            {
                "trajectories": file,
                "problems": 0,
                "n": result.n,
                "n_solvable": result.n_solvable,
                "counts": result.counts,
                "rates": {k: every[k]["rate"] for k in OUTCOMES},
                "ci95": {k: every[k]["ci95"] for k in OUTCOMES},
                "solvable_rates": {k: among[k]["rate"] for k in OUTCOMES},
                "solvable_ci95": {k: among[k]["ci95"] for k in OUTCOMES},
                "clearance": {"p5": clearance.get("p5"), "min": clearance.get("min")},
                "path_length_ratio": result.path_length_figures(),
            }
        )
    first = per_file[0]
    entry: dict[str, Any] = {"status": "done" if all(f["problems"] == 0 for f in per_file) else "invalid"}
    entry.update(first)
    valid = [f for f in per_file if f["problems"] == 0]
    if len(per_file) > 1:
        entry["per_seed"] = per_file
        if valid:
            success = np.array([f["rates"]["success"] for f in valid])
            entry["success_over_seeds"] = {"mean": float(success.mean()), "std": float(success.std()), "n": len(valid)}
            pooled = sum(f["counts"]["success"] for f in valid), sum(f["n"] for f in valid)
            entry["success_pooled_ci95"] = list(wilson(*pooled))
    entry["budget"] = {"name": meta.get("budget"), "settings": meta.get("settings"), "used": meta.get("used", {})}
    entry["seconds"] = meta.get("seconds")
    for key in ("curve_axis", "curve", "note", "reward", "seeds", "planning_seconds", "paths_found"):
        if key in meta:
            entry[key] = meta[key]
    return entry


def _figures(folder: Path, peers: dict[str, Any]) -> list[str]:
    """Learning curves: success against environment steps (RL, on a log axis: the default SAC budget is a
    thirteenth of PPO's), and against expert labels."""
    from nfarm.running.plots import _pyplot, _save

    made = []
    for axis, title, file in (
        ("env_steps", "success against environment steps", "curves_rl.png"),
        ("expert_labels", "success against expert labels", "curves_labels.png"),
    ):
        drawn = {k: v for k, v in peers.items() if v.get("curve_axis") == axis and v.get("curve")}
        if not drawn:
            continue
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for name, entry in drawn.items():
            for seed in sorted({p["seed"] for p in entry["curve"]}):
                points = sorted((p for p in entry["curve"] if p["seed"] == seed), key=lambda p: p["x"])
                ax.plot(
                    [p["x"] for p in points],
                    [100 * p["success"] for p in points],
                    marker="o",
                    markersize=3,
                    label=f"{name} (seed {seed})",
                )
        ax.set(xlabel=axis.replace("_", " "), ylabel="success (%)", title=title)
        if axis == "env_steps":
            ax.set_xscale("log")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        _save(fig, folder / file)
        made.append(file)
    return made


USED = {"expert_labels": "labels", "env_steps": "env steps", "rounds": "rounds"}  # what markdown's "used" shows


def _used(entry: dict[str, Any]) -> str:
    """What a peer used, in words: its expert labels or env steps (and rounds), OMPL its time a plan; none: —."""
    used = entry["budget"]["used"]
    words = [f"{used[key]:,} {unit}" for key, unit in USED.items() if used.get(key)]
    if "planning_seconds" in entry["budget"]["settings"]:
        words.append(f"{entry['budget']['settings']['planning_seconds']:g} s a plan")
    return ", ".join(words) or "—"


def markdown(results: dict[str, Any], peers: list[str] | None = None) -> str:
    """The results as a Markdown table, one row per peer (``peers``: those to show, in that order; default: all,
    in the file's order): success with its Wilson 95% interval (and the mean ± std over seeds where there are
    several), the other outcomes in percent, clearance p5, the median joint-space path length over the expert's
    (over how many scenarios) and the wall time. The docs site renders docs/peers.md's table with it (docs/hooks.py)."""
    lines = [
        "| peer | used | success [95% CI] | collision | joint_limit | timeout | clearance p5 (m) | path / expert's "
        "| wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in results["peers"] if peers is None else peers:
        entry = results["peers"][name]
        if entry.get("status") != "done":
            reason = entry.get("reason", entry.get("first_problem", ""))
            lines.append(f"| {name} | {entry.get('status', '?')}: {reason} | — | — | — | — | — | — | — |")
            continue
        r, (low, high) = entry["rates"], entry["ci95"]["success"]
        success = f"{100 * r['success']:.1f} [{100 * low:.1f}, {100 * high:.1f}]"
        seeds = entry.get("success_over_seeds", {})
        if seeds.get("n", 1) > 1:
            success += f"; {seeds['n']} seeds: {100 * seeds['mean']:.1f} ± {100 * seeds['std']:.1f}"
        path = entry["path_length_ratio"]
        length = f"{path['joint']['median']:.2f} ({path['n']})" if path.get("n") else "—"
        wall = f"{entry['seconds']:.0f} s"
        if len(entry.get("seeds", [])) > 1:
            wall += f" ({len(entry['seeds'])} seeds)"
        lines.append(
            f"| {name} | {_used(entry)} | {success} | "
            + " | ".join(f"{100 * r[o]:.1f}" for o in ("collision", "joint_limit", "timeout"))
            + f" | {entry['clearance']['p5']:+.3f} | {length} | {wall} |"
        )
    return "\n".join(lines)


def exit_status(results: dict[str, Any]) -> int:
    """0 when every peer run is done or missing (reported); 1 when one failed or wrote an invalid file."""
    return 1 if any(e.get("status") in ("failed", "invalid") for e in results["peers"].values()) else 0
