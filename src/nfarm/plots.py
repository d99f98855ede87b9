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


METRIC_LABELS = {
    "success": "Success (%)",
    "collision": "Collision (%)",
    "joint_limit": "Joint limit (%)",
    "timeout": "Timeout (%)",
    "success_solvable": "Success on solvable (%)",
    "final_rms": "Final RMS error",
}


def plot_metric_lines(
    table: Sequence[dict[str, Any]],
    x: str,
    metrics: Sequence[str],
    series: Sequence[str],
    path: str | os.PathLike,
    log_x: bool = False,
) -> None:
    """One panel per metric against the axis ``x``, one line per combination of the ``series`` axes.

    ``table`` rows hold the axes, each metric and its 95% half-width ``{metric}_ci``;
    rates are drawn in percent.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 3.6), squeeze=False)
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in table:
        groups.setdefault(tuple(row[a] for a in series), []).append(row)
    numeric = all(isinstance(row[x], int | float) for row in table)
    ticks = sorted({row[x] for row in table}) if numeric else list(dict.fromkeys(row[x] for row in table))
    for ax, metric in zip(axes[0], metrics, strict=True):
        scale = 1.0 if metric == "final_rms" else 100.0
        for key, rows in groups.items():
            rows = sorted(rows, key=lambda r: r[x]) if numeric else rows
            where = [r[x] if numeric else ticks.index(r[x]) for r in rows]
            label = " ".join(str(v) for v in key) or None
            ax.errorbar(
                where,
                [scale * r[metric] for r in rows],
                yerr=[scale * r[f"{metric}_ci"] for r in rows],
                marker="o",
                capsize=3,
                label=label,
            )
        ax.set(xlabel=x, ylabel=METRIC_LABELS[metric], title=f"{METRIC_LABELS[metric]} (95% CI over seeds)")
        ax.title.set_fontsize(10)
        if log_x and numeric:
            from matplotlib.ticker import NullFormatter

            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(ticks if numeric else range(len(ticks)), [str(t) for t in ticks])
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        if len(groups) > 1 or any(groups):
            ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
