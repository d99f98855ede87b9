"""Figures in the manner of the paper: memberships (Figs. 3-9), RMS error (Fig. 10),
runs (Fig. 11) and outcome rates (Fig. 12). matplotlib is imported only here."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from nfarm.files import atomic_write
from nfarm.fuzzy import FuzzySpec, triangular
from nfarm.task import KELLY1996, Task

COLOURS = {"success": "#2a9d8f", "collision": "#e63946", "joint_limit": "#f4a261", "timeout": "#8d99ae"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike) -> None:
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120, bbox_inches="tight"), mode="wb")
    _pyplot().close(fig)


def plot_memberships(spec: FuzzySpec, path: str | os.PathLike) -> None:
    """The sets of one relative-position input of a preset, like the paper's Figures 3-9."""
    plt = _pyplot()
    centres = spec.input_centres()[3:4]
    x = np.linspace(0, 1, 801)
    mu = triangular(x[:, None], centres)[:, 0, :]
    fig, ax = plt.subplots(figsize=(6, 3))
    for k in range(mu.shape[1]):
        ax.plot(x, mu[:, k], lw=1.6)
    kind = "concentrated near zero distance" if spec.concentrated else "uniform"
    ax.set(
        xlabel="Normalized distance to object (0.5 = zero)",
        ylabel="Degree of membership",
        title=f"{spec.name}: {spec.n_sets} fuzzy sets per input ({kind}), {spec.hidden} hidden nodes",
        xlim=(0, 1),
        ylim=(0, 1.05),
    )
    ax.title.set_fontsize(10)
    ax.grid(alpha=0.3)
    _save(fig, path)


def plot_rms(names: Sequence[str], mean: Sequence[float], spread: Sequence[float], path: str | os.PathLike) -> None:
    """Final RMS training error per controller, like Figure 10 (bars: mean, whiskers: std)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    ax.bar(names, mean, yerr=spread, capsize=4, color="#457b9d")
    ax.set(
        xlabel="Controller definition",
        ylabel="Final RMS training error",
        title="Final RMS training error of the output memberships (mean ± std over seeds)",
    )
    ax.title.set_fontsize(10)
    ax.grid(axis="y", alpha=0.3)
    _save(fig, path)


def plot_outcomes(
    names: Sequence[str],
    rates: dict[str, Sequence[float]],
    spread: dict[str, Sequence[float]],
    path: str | os.PathLike,
    title: str,
) -> None:
    """Outcome rates per controller, like Figure 12, with every outcome shown."""
    plt = _pyplot()
    outcomes = list(rates)
    width = 0.8 / len(outcomes)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(7, 0.75 * len(names) + 2), 3.8))
    for k, outcome in enumerate(outcomes):
        ax.bar(
            x + (k - (len(outcomes) - 1) / 2) * width,
            100 * np.asarray(rates[outcome]),
            width,
            yerr=100 * np.asarray(spread[outcome]),
            capsize=2,
            label=outcome.replace("_", " "),
            color=COLOURS.get(outcome),
        )
    ax.set_xticks(x, names, rotation=0)
    ax.set(ylabel="Percentage of runs", ylim=(0, 100), title=title)
    ax.title.set_fontsize(10)
    ax.legend(ncol=len(outcomes), fontsize=8, loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    _save(fig, path)


def draw_run(
    ax: Any,
    thetas: np.ndarray,
    obstacle: np.ndarray,
    goal: np.ndarray,
    task: Task = KELLY1996,
    n_poses: int = 6,
    title: str = "",
) -> None:
    """The arm at a few poses along a run, the end-effector's trail, the obstacle and the goal."""
    from matplotlib.patches import Circle

    points = task.fkine_all(thetas)
    ax.add_patch(Circle(tuple(obstacle), task.obstacle_radius, color="#e63946", alpha=0.6, label="obstacle"))
    ax.add_patch(Circle(tuple(goal), task.goal_tolerance, color="#2a9d8f", alpha=0.8, label="goal"))
    ax.plot(points[:, 3, 0], points[:, 3, 1], color="#1d3557", lw=1, ls="--", label="end-effector path")
    poses = np.unique(np.linspace(0, len(thetas) - 1, n_poses).round().astype(int))
    for rank, k in enumerate(poses):
        shade = 0.25 + 0.75 * rank / max(len(poses) - 1, 1)
        ax.plot(points[k, :, 0], points[k, :, 1], "-o", color=(0.2, 0.2, 0.2, shade), ms=3, lw=2)
    reach = task.reach
    ax.set(xlim=(-reach - 0.1, reach + 0.1), ylim=(-1.0, reach + 0.1), aspect="equal", title=title)
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.2)


def plot_runs(
    runs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, str]], path: str | os.PathLike, task: Task = KELLY1996
) -> None:
    """Several runs side by side, like Figure 11: each (thetas, obstacle, goal, title)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 3.6), squeeze=False)
    for ax, (thetas, obstacle, goal, title) in zip(axes[0], runs, strict=True):
        draw_run(ax, thetas, obstacle, goal, task, title=title)
    axes[0, 0].legend(fontsize=7, loc="lower left")
    _save(fig, path)


def plot_sample_study(table: list[dict[str, Any]], path: str | os.PathLike) -> None:
    """Success rate and RMS error against the number of samples, one line per preset."""
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name in sorted({row["preset"] for row in table}):
        rows = sorted((r for r in table if r["preset"] == name), key=lambda r: r["samples"])
        n = [r["samples"] for r in rows]
        left.errorbar(
            n,
            [100 * r["success"] for r in rows],
            yerr=[100 * r["success_ci"] for r in rows],
            marker="o",
            capsize=3,
            label=name,
        )
        right.errorbar(n, [r["rms"] for r in rows], yerr=[r["rms_ci"] for r in rows], marker="o", capsize=3, label=name)
    from matplotlib.ticker import NullFormatter

    sizes = sorted({row["samples"] for row in table})
    left.set(xscale="log", xlabel="Demonstration samples", ylabel="Success (%)", title="Success rate (95% CI)")
    right.set(xscale="log", xlabel="Demonstration samples", ylabel="Final RMS error", title="Training error (95% CI)")
    left.set_ylim(bottom=0)
    right.set_ylim(bottom=0)
    for ax in (left, right):
        ax.set_xticks(sizes, [str(n) for n in sizes])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(fig, path)
