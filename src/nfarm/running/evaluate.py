"""Outcome rates with 95% confidence intervals, over all scenarios and the solvable ones.

A scenario counts as solvable when the expert (the complete planner) reaches its
goal. The expert's verdicts on a scenario set are cached on disk, keyed by the
scenarios' content, because planning 1000 worlds takes minutes. In a moving world the
expert plans again as the world moves (``Expert.act_in_world``), and its verdict is whether
that reaches the goal: a lower bound on what can be solved, as it does not plan through time.
A verdict file (:func:`planner_verdicts`) ships the verdicts with a scenario file.

Given the expert's runs, an evaluation also reports how close the arm came to the
obstacle (each run's clearance, TASK.md) and how long its paths were beside the
expert's, on the scenarios both solve.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.errors import InputError, NfarmError
from nfarm.expert.planner import REPLAN_EVERY, Expert
from nfarm.running.parallel import process_map
from nfarm.running.rollout import Policy, Trajectories, default_workers, rollout, sees_world
from nfarm.world.files import read_json, short
from nfarm.world.noise import Noise
from nfarm.world.scenarios import Scenarios, check_keys, number_list
from nfarm.world.task import KELLY1996, OUTCOMES, SUCCESS, Task

Z95 = 1.959963984540054
CACHE_VERSION = "expert-3"  # bump when the planner changes


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class EvalResult:
    """Outcome counts of one policy on a scenario set."""

    policy: str
    counts: dict[str, int]
    """Outcome counts over all scenarios."""
    solvable_counts: dict[str, int] | None
    """Outcome counts over the scenarios the expert solves; None where the expert gave no verdicts."""
    seconds: float
    steps: int
    """Decisions made in all runs together."""
    clearances: tuple[float, ...] | None = None
    """Per run, its clearance [m] (TASK.md: smallest over its configurations, minus the obstacle radius)."""
    joint_ratios: tuple[float, ...] | None = None
    """Joint-space path length over the expert's, on each scenario both solve, in scenario order."""
    end_effector_ratios: tuple[float, ...] | None = None
    """End-effector path length over the expert's, on the same scenarios."""
    noise: tuple[float, float] | None = None
    """(sigma_theta, sigma_p) of the sensor noise the policy saw, or None."""

    @property
    def n(self) -> int:
        return sum(self.counts.values())

    @property
    def n_solvable(self) -> int | None:
        return None if self.solvable_counts is None else sum(self.solvable_counts.values())

    def rates(self, solvable: bool = False) -> dict[str, dict[str, float]] | None:
        counts = self.solvable_counts if solvable else self.counts
        if counts is None:
            return None
        n = sum(counts.values())
        out = {}
        for name in OUTCOMES:
            low, high = wilson(counts[name], n)
            out[name] = {"rate": counts[name] / n if n else 0.0, "ci95": [low, high]}
        return out

    def clearance_figures(self) -> dict[str, Any] | None:
        """The runs' clearances, their 5th percentile and their minimum [m]; None when not measured."""
        if self.clearances is None:
            return None
        values = np.asarray(self.clearances, dtype=float)
        return {
            "p5": float(np.percentile(values, 5)) if len(values) else None,
            "min": float(values.min()) if len(values) else None,
            "per_run": list(self.clearances),
        }

    def path_length_figures(self) -> dict[str, Any] | None:
        """Median and 90th percentile of the path-length ratios to the expert; None when not measured."""
        if self.joint_ratios is None or self.end_effector_ratios is None:
            return None
        out: dict[str, Any] = {"n": len(self.joint_ratios)}
        for name, ratios in (("joint", self.joint_ratios), ("end_effector", self.end_effector_ratios)):
            values = np.asarray(ratios, dtype=float)
            out[name] = {
                "median": float(np.median(values)) if len(values) else None,
                "p90": float(np.percentile(values, 90)) if len(values) else None,
            }
        return out

    def to_json(self) -> dict[str, Any]:
        out = {
            "policy": self.policy,
            "n": self.n,
            "n_solvable": self.n_solvable,
            "counts": self.counts,
            "solvable_counts": self.solvable_counts,
            "rates": self.rates(),
            "solvable_rates": self.rates(solvable=True),
        }
        if self.noise is not None:
            out["noise"] = list(self.noise)
        if self.clearances is not None:
            out["clearance"] = self.clearance_figures()
        if self.joint_ratios is not None:
            out["path_length_ratio"] = self.path_length_figures()
        return out

    def table(self) -> str:
        """Plain-text table of the rates with their intervals."""
        every, solvable = self.rates(), self.rates(solvable=True)
        if solvable is None:
            lines = [
                f"policy {self.policy}: {self.n} scenarios (no expert verdicts in this world)",
                f"{'outcome':<12}{'all':>26}",
            ]
            lines += [f"{name:<12}{_cell(every[name]):>26}" for name in OUTCOMES]
        else:
            lines = [
                f"policy {self.policy}: {self.n} scenarios, {self.n_solvable} solvable by the expert",
                f"{'outcome':<12}{'all':>26}{'solvable':>26}",
            ]
            lines += [f"{name:<12}{_cell(every[name]):>26}{_cell(solvable[name]):>26}" for name in OUTCOMES]
        if self.noise is not None:
            lines[0] += f" (sensor noise {self.noise[0]:g} rad, {self.noise[1]:g} m)"
        clearance = self.clearance_figures()
        if clearance is not None and clearance["min"] is not None:
            lines.append(f"clearance   5th percentile {clearance['p5']:+.3f} m, minimum {clearance['min']:+.3f} m")
        lengths = self.path_length_figures()
        if lengths is not None:
            if lengths["n"]:
                joint, ee = lengths["joint"], lengths["end_effector"]
                lines.append(
                    f"path length / expert's on the {lengths['n']} both solve: joint median {joint['median']:.3f},"
                    f" p90 {joint['p90']:.3f}; end-effector median {ee['median']:.3f}, p90 {ee['p90']:.3f}"
                )
            else:
                lines.append("path length / expert's: no scenario both solve")
        return "\n".join(lines)


def _cell(rate: dict[str, Any]) -> str:
    low, high = rate["ci95"]
    return f"{100 * rate['rate']:6.1f}% [{100 * low:5.1f}, {100 * high:5.1f}]"


def evaluate(
    policy: Policy,
    scenarios: Scenarios,
    solvable: np.ndarray | None,
    *,
    task: Task = KELLY1996,
    workers: int = 1,
    progress: bool = False,
    expert: Trajectories | tuple[np.ndarray, np.ndarray] | None = None,
    noise: Noise | None = None,
    noise_seed: int = 0,
    clearance: bool = False,
) -> tuple[EvalResult, Trajectories]:
    """Roll ``policy`` out on every scenario and count outcomes (over the ``solvable`` ones too,
    unless None: a world without the expert's verdicts).

    With the ``expert``'s runs on the same scenarios (:func:`expert_verdicts`), or its path lengths
    (:func:`read_verdicts`), the result
    also holds each run's clearance and the path-length ratios to the expert; with
    ``clearance``, the clearances without the expert. With ``noise`` the policy sees noisy
    observations (seeded by ``noise_seed``)."""
    start = time.perf_counter()
    runs = rollout(policy, scenarios, task=task, workers=workers, progress=progress, noise=noise, noise_seed=noise_seed)
    seconds = time.perf_counter() - start
    steps = int(sum(len(t) - 1 for t in runs.thetas))
    figures: dict[str, Any] = {}
    if noise is not None:
        figures["noise"] = (noise.sigma_theta, noise.sigma_p)
    if expert is not None or clearance:
        figures["clearances"] = tuple(run_clearances(runs, scenarios, task).tolist())
    if expert is not None:
        joint, end_effector = path_length_ratios(runs, expert, task)
        figures.update(joint_ratios=tuple(joint.tolist()), end_effector_ratios=tuple(end_effector.tolist()))
    solvable_counts = None if solvable is None else runs.counts(solvable)
    return EvalResult(policy.name, runs.counts(), solvable_counts, seconds, steps, **figures), runs


def run_clearances(runs: Trajectories, scenarios: Scenarios, task: Task = KELLY1996) -> np.ndarray:
    """Each run's clearance (TASK.md): the smallest, over the configurations it visited, of the
    distance from any obstacle's centre (where it stood at that step) to the nearest link, minus
    the obstacle's radius; (n,) [m]."""
    return np.array(
        [
            float(task.clearance_among(thetas, scenarios.world(np.arange(len(thetas)), k)[0]).min())
            - task.obstacle_radius
            for k, thetas in enumerate(runs.thetas)
        ]
    )


def path_lengths(runs: Trajectories, task: Task = KELLY1996) -> tuple[np.ndarray, np.ndarray]:
    """Each run's joint-space length (sum of the steps' norms) [rad] and end-effector path length [m]."""
    joint = np.array([float(np.linalg.norm(np.diff(t, axis=0), axis=-1).sum()) for t in runs.thetas])
    end_effector = np.array([float(np.linalg.norm(np.diff(task.fkine(t), axis=0), axis=-1).sum()) for t in runs.thetas])
    return joint, end_effector


def path_length_ratios(
    runs: Trajectories, expert: Trajectories | tuple[np.ndarray, np.ndarray], task: Task = KELLY1996
) -> tuple[np.ndarray, np.ndarray]:
    """Joint-space and end-effector path length of ``runs`` over the ``expert``'s, on the scenarios
    both solve (in scenario order; the expert's paths are never of length 0 there, as a run starts
    at least 0.3 m from its goal). ``expert``: its runs, or the lengths of its paths (joint, end-effector),
    NaN where it fails, as a verdict file gives them (:func:`read_verdicts`)."""
    if isinstance(expert, Trajectories):
        if len(runs) != len(expert) or not np.array_equal(runs.ids, expert.ids):
            raise NfarmError("the expert's runs are not of the same scenarios")
        failed = expert.outcome != SUCCESS
        expert = tuple(np.where(failed, np.nan, length) for length in path_lengths(expert, task))
    expert_joint, expert_end_effector = expert
    both = (runs.outcome == SUCCESS) & np.isfinite(expert_joint)
    joint, end_effector = path_lengths(runs, task)
    return joint[both] / expert_joint[both], end_effector[both] / expert_end_effector[both]


def heuristics_ablation(
    model: Any, scenarios: Scenarios, solvable: np.ndarray, *, task: Task = KELLY1996
) -> dict[str, dict[str, float]]:
    """Outcome fractions of a model with all its heuristics, with each one removed, and with none."""
    names = tuple(model.heuristics)
    variants = {"all": names, **{f"without {h}": tuple(x for x in names if x != h) for h in names}, "none": ()}
    fractions = {}
    for label, kept in variants.items():
        result, _ = evaluate(model.with_(heuristics=kept), scenarios, solvable, task=task)
        fractions[label] = {outcome: count / result.n for outcome, count in result.counts.items()}
    return fractions


def expert_verdicts(
    scenarios: Scenarios,
    *,
    task: Task = KELLY1996,
    workers: int | None = None,
    progress: bool = False,
    cache: bool = True,
) -> tuple[np.ndarray, Trajectories]:
    """The expert's runs on ``scenarios`` and which of them it solves (cached on disk)."""
    path = _cache_dir() / f"{_digest(scenarios, task)}.npz" if cache else None
    expert = Expert(task)
    if path is not None and path.exists():
        try:
            with np.load(path, allow_pickle=False) as data:
                outcome, lengths, flat = data["outcome"], data["lengths"], data["thetas"]
            n = len(scenarios)
            if (
                outcome.shape != (n,)
                or lengths.shape != (n,)
                or flat.shape != (int(lengths.sum()), 3)
                or not np.all((lengths >= 1) & (outcome >= 0) & (outcome < len(OUTCOMES)))
            ):
                raise ValueError("damaged cache entry")
            thetas = tuple(np.split(flat, np.cumsum(lengths)[:-1]))
            if n and not np.array_equal(np.stack([t[0] for t in thetas]), scenarios.theta0):
                raise ValueError("cache entry of other scenarios")
            runs = Trajectories(expert.name, scenarios.ids.copy(), outcome, thetas)
            return runs.outcome == SUCCESS, runs
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a damaged cache entry is recomputed
    runs = rollout(expert, scenarios, task=task, workers=workers or default_workers(), progress=progress)
    if path is not None:
        from nfarm.world.files import atomic_write

        lengths = np.array([len(t) for t in runs.thetas])
        flat = np.concatenate(runs.thetas) if len(runs) else np.zeros((0, 3))
        with contextlib.suppress(NfarmError):  # an unwritable cache only costs the next run its planning time
            atomic_write(path, lambda f: np.savez(f, outcome=runs.outcome, lengths=lengths, thetas=flat), mode="wb")
    return runs.outcome == SUCCESS, runs


def _cache_dir() -> Path:
    root = os.environ.get("NFARM_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "nfarm")
    return Path(root)


def _digest(scenarios: Scenarios, task: Task) -> str:
    h = hashlib.sha256(CACHE_VERSION.encode())
    h.update(
        repr(
            (
                task.name,
                task.link_lengths,
                task.qlim.tolist(),
                task.obstacle_radius,
                task.goal_tolerance,
                task.max_step,
                task.max_steps,
            )
        ).encode()
    )
    arrays = [scenarios.theta0, scenarios.obstacle, scenarios.goal]
    arrays += [scenarios.obstacles, scenarios.obstacle_count] if task.several else []
    arrays += [scenarios.obstacle_velocity, scenarios.goal_velocity] if task.moving else []
    for array in arrays:
        h.update(np.ascontiguousarray(array, dtype=float).tobytes())
    if task.moving:
        h.update(f"planned every {REPLAN_EVERY} steps".encode())
    return h.hexdigest()[:32]


def start_costs(scenarios: Scenarios, task: Task = KELLY1996, workers: int = 1) -> np.ndarray:
    """The planner's cost-to-go from each theta(0) (n,), inf where the goal cannot be reached: the
    first decision of its rollout (in a moving world, the plan on the world of step 1)."""
    if workers > 1 and len(scenarios) > 1:
        size = -(-len(scenarios) // workers)
        parts = [scenarios[i : i + size] for i in range(0, len(scenarios), size)]
        return np.concatenate(list(process_map(start_costs, parts, [task] * len(parts), workers=workers)))
    expert = Expert(task, cache_size=1)  # one world after another
    if sees_world(expert, task):  # as the rollout asks it
        return expert.best_moves_in(scenarios.theta0, *scenarios.world(1))[1]  # the plan of step 0
    return expert.best_moves(scenarios.observe(task, scenarios.theta0, 0))[1]


def planner_verdicts(
    scenarios: Scenarios, *, task: Task = KELLY1996, workers: int | None = None, progress: bool = False
) -> dict[str, Any]:
    """A verdict file's content: per scenario, in order, whether the expert solves it, the planner's
    cost-to-go from theta(0) (:func:`start_costs`; null where unreachable), and of the expert's run
    where it succeeds its steps, joint-space length [rad] and end-effector path length [m]; its
    ``digest`` names the scenarios and the planner's version (as the verdict cache does)."""
    workers = workers or default_workers()
    solvable, runs = expert_verdicts(scenarios, task=task, workers=workers, progress=progress)
    cost = start_costs(scenarios, task, workers)
    joint, end_effector = path_lengths(runs, task)
    entries = []
    for k, sid in enumerate(scenarios.ids.tolist()):
        ok = bool(solvable[k])
        entries.append(
            {
                "id": sid,
                "solvable": ok,
                "cost": float(cost[k]) if np.isfinite(cost[k]) else None,
                "steps": len(runs.thetas[k]) - 1 if ok else None,
                "joint_length": float(joint[k]) if ok else None,
                "end_effector_length": float(end_effector[k]) if ok else None,
            }
        )
    header = {"task": task.name, "planner": Expert.name, "version": CACHE_VERSION, "digest": _digest(scenarios, task)}
    if task.moving:
        header["replan_every"] = REPLAN_EVERY
    return {**header, "verdicts": entries}


def read_verdicts(
    path: str | os.PathLike, scenarios: Scenarios, task: Task = KELLY1996
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """A verdict file's (:func:`planner_verdicts`) solvable flags (n,) and the expert's path lengths,
    joint-space and end-effector (n,) each, NaN where it fails; the file must judge ``scenarios``, in order."""
    data, where = read_json(path), str(path)
    if not isinstance(data, dict):
        raise InputError(f"{where}: top level must be a JSON object")
    keys = ("task", "planner", "version", "digest", *(("replan_every",) if task.moving else ()), "verdicts")
    check_keys(data, keys, where)
    if data["task"] != task.name:
        raise InputError(f"{where}: 'task' must be {task.name!r}, got {short(data['task'])}")
    if data["digest"] != _digest(scenarios, task):
        raise InputError(f"{where}: verdicts on other scenarios, or by another version of the planner")
    entries = data["verdicts"]
    if not isinstance(entries, list) or len(entries) != len(scenarios):
        raise InputError(f"{where}: 'verdicts' must be a list of one verdict per scenario ({len(scenarios)})")
    solvable, lengths = np.zeros(len(scenarios), dtype=bool), np.full((2, len(scenarios)), np.nan)
    for k, (entry, sid) in enumerate(zip(entries, scenarios.ids.tolist(), strict=True)):
        at = f"{where}: verdict {k}"
        if not isinstance(entry, dict):
            raise InputError(f"{at}: must be a JSON object")
        check_keys(entry, ("id", "solvable", "cost", "steps", "joint_length", "end_effector_length"), at)
        if entry["id"] != sid or isinstance(entry["id"], bool):
            raise InputError(f"{at}: 'id' {short(entry['id'])} where the scenarios have {sid}")
        if not isinstance(entry["solvable"], bool):
            raise InputError(f"{at}: 'solvable' must be true or false")
        solvable[k] = entry["solvable"]
        if solvable[k]:
            pair = [entry["joint_length"], entry["end_effector_length"]]
            lengths[:, k] = number_list(pair, 2, f"{at}: 'joint_length' and 'end_effector_length'")
            if np.any(lengths[:, k] <= 0):
                raise InputError(f"{at}: a solved scenario's path lengths must be > 0")
    return solvable, (lengths[0], lengths[1])
