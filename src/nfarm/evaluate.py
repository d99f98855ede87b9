"""Outcome rates with 95% confidence intervals, over all scenarios and the solvable ones.

A scenario counts as solvable when the expert (the complete planner) reaches its
goal. The expert's verdicts on a scenario set are cached on disk, keyed by the
scenarios' content, because planning 1000 worlds takes minutes.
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

from nfarm.errors import NfarmError
from nfarm.planner import Expert
from nfarm.rollout import Policy, Trajectories, default_workers, rollout
from nfarm.scenarios import Scenarios
from nfarm.task import KELLY1996, OUTCOMES, SUCCESS, Task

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
    solvable_counts: dict[str, int]
    """Outcome counts over the scenarios the expert solves."""
    seconds: float
    steps: int
    """Decisions made in all runs together."""

    @property
    def n(self) -> int:
        return sum(self.counts.values())

    @property
    def n_solvable(self) -> int:
        return sum(self.solvable_counts.values())

    def rates(self, solvable: bool = False) -> dict[str, dict[str, float]]:
        counts = self.solvable_counts if solvable else self.counts
        n = sum(counts.values())
        out = {}
        for name in OUTCOMES:
            low, high = wilson(counts[name], n)
            out[name] = {"rate": counts[name] / n if n else 0.0, "ci95": [low, high]}
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "n": self.n,
            "n_solvable": self.n_solvable,
            "counts": self.counts,
            "solvable_counts": self.solvable_counts,
            "rates": self.rates(),
            "solvable_rates": self.rates(solvable=True),
        }

    def table(self) -> str:
        """Plain-text table of the rates with their intervals."""
        lines = [
            f"policy {self.policy}: {self.n} scenarios, {self.n_solvable} solvable by the expert",
            f"{'outcome':<12}{'all':>26}{'solvable':>26}",
        ]
        every, solvable = self.rates(), self.rates(solvable=True)
        for name in OUTCOMES:
            lines.append(f"{name:<12}{_cell(every[name]):>26}{_cell(solvable[name]):>26}")
        return "\n".join(lines)


def _cell(rate: dict[str, Any]) -> str:
    low, high = rate["ci95"]
    return f"{100 * rate['rate']:6.1f}% [{100 * low:5.1f}, {100 * high:5.1f}]"


def evaluate(
    policy: Policy,
    scenarios: Scenarios,
    solvable: np.ndarray,
    *,
    task: Task = KELLY1996,
    workers: int = 1,
    progress: bool = False,
) -> tuple[EvalResult, Trajectories]:
    """Roll ``policy`` out on every scenario and count outcomes."""
    start = time.perf_counter()
    runs = rollout(policy, scenarios, task=task, workers=workers, progress=progress)
    seconds = time.perf_counter() - start
    steps = int(sum(len(t) - 1 for t in runs.thetas))
    return EvalResult(policy.name, runs.counts(), runs.counts(solvable), seconds, steps), runs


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
        from nfarm.files import atomic_write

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
    for array in (scenarios.theta0, scenarios.obstacle, scenarios.goal):
        h.update(np.ascontiguousarray(array, dtype=float).tobytes())
    return h.hexdigest()[:32]
