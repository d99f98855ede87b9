"""Figures in the manner of the paper: memberships (Figs. 3-9), RMS error (Fig. 10),
runs (Fig. 11) and outcome rates (Fig. 12). matplotlib is imported only here."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nfarm.control.fuzzy import FuzzySpec, triangular
from nfarm.world.files import atomic_write
from nfarm.world.task import KELLY1996, Task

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
        title=f"{spec.name}: {spec.n_sets} fuzzy sets per input ({kind}), {spec.hidden_text}",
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
        label = "arm (lighter: earlier)" if rank == len(poses) - 1 else None
        ax.plot(points[k, :, 0], points[k, :, 1], "-o", color=(0.2, 0.2, 0.2, shade), ms=3, lw=2, label=label)
    reach = task.reach
    ax.set(xlim=(-reach - 0.1, reach + 0.1), ylim=(-1.0, reach + 0.1), aspect="equal", title=title)
    ax.set(xlabel="x [m]", ylabel="y [m]")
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


class RunCanvas:
    """One figure redrawn frame by frame: the arm now, the path of its end-effector so far,
    the obstacle, the goal and a caption. ``frame`` returns an RGB image (height, width, 3)."""

    def __init__(self, task: Task = KELLY1996, size: tuple[float, float] = (6.0, 3.6), dpi: int = 80):
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        self.task = task
        self.figure = Figure(figsize=size, dpi=dpi)
        ax = self.figure.add_subplot()
        disk = {"radius": task.obstacle_radius, "color": COLOURS["collision"], "alpha": 0.6}
        self.obstacle = ax.add_patch(Circle((0, 0), **disk))
        self.more_obstacles = [
            ax.add_patch(Circle((0, 0), visible=False, **disk)) for _ in range(max(task.obstacle_counts) - 1)
        ]  # the variants' further obstacles
        self.goal = ax.add_patch(Circle((0, 0), task.goal_tolerance, color=COLOURS["success"], alpha=0.9))
        (self.obstacle_trail,) = ax.plot([], [], color=COLOURS["collision"], lw=1, ls=":")  # a moving world's
        (self.goal_trail,) = ax.plot([], [], color=COLOURS["success"], lw=1, ls=":")
        (self.start,) = ax.plot([], [], "-o", color="#bbbbbb", ms=3, lw=2)
        (self.trail,) = ax.plot([], [], color="#1d3557", lw=1.2, ls="--")
        (self.arm,) = ax.plot([], [], "-o", color="#333333", ms=4, lw=3)
        self.caption = ax.set_title("", fontsize=10)
        reach = task.reach
        ax.set(xlim=(-reach - 0.1, reach + 0.1), ylim=(-1.0, reach + 0.1), aspect="equal", xlabel="x [m]")
        ax.set_ylabel("y [m]")
        ax.plot([-0.15, 0.15], [0, 0], color="#333333", lw=4)  # the base
        ax.legend(
            [self.obstacle, self.goal, self.start, self.arm, self.trail],
            ["obstacle", "goal", "start", "arm", "end-effector path"],
            fontsize=7,
            loc="lower left",
        )
        ax.grid(alpha=0.2)
        self.figure.tight_layout()

    def frame(
        self,
        thetas: np.ndarray,
        obstacle: np.ndarray,
        goal: np.ndarray,
        caption: str = "",
        outcome: str | None = None,
        trails: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """The picture after the configurations ``thetas`` (steps + 1, 3), the last one shown as the arm,
        with the obstacle (2,), or the obstacles (k, 2) of a variant, where they stand now; an ``outcome``
        colours the caption. ``trails``: in a moving world, where the obstacle and the goal have been
        so far, (m, 2) each, drawn dotted."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        empty = np.empty((0, 2))
        for line, trail in zip((self.obstacle_trail, self.goal_trail), trails or (empty, empty), strict=True):
            line.set_data(trail[:, 0], trail[:, 1])

        points = self.task.fkine_all(np.asarray(thetas, dtype=float).reshape(-1, 3))
        centres = np.asarray(obstacle, dtype=float).reshape(-1, 2)
        self.obstacle.set_center(tuple(centres[0]))
        for k, disk in enumerate(self.more_obstacles, start=1):
            disk.set_visible(k < len(centres))
            disk.set_center(tuple(centres[min(k, len(centres) - 1)]))
        self.goal.set_center(tuple(goal))
        self.start.set_data(points[0, :, 0], points[0, :, 1])
        self.trail.set_data(points[:, 3, 0], points[:, 3, 1])
        self.arm.set_data(points[-1, :, 0], points[-1, :, 1])
        self.caption.set_text(caption)
        self.caption.set_color(COLOURS.get(outcome or "", "black"))
        canvas = FigureCanvasAgg(self.figure)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def animate_run(
    thetas: np.ndarray,
    world: Callable[[int], tuple[np.ndarray, np.ndarray]],
    outcome: str,
    path: str | os.PathLike,
    *,
    title: str = "",
    task: Task = KELLY1996,
    max_frames: int = 100,
    fps: int = 15,
    progress: bool = False,
) -> int:
    """An animated GIF of one run, ending on its outcome; returns the number of frames. ``world(t)``
    gives the obstacles (k, 2) and the goal (2,) as they stand at step t (in a moving world they move,
    and each frame shows the way they came)."""
    from PIL import Image
    from tqdm import tqdm

    steps = len(thetas) - 1
    shown = np.unique(np.linspace(0, steps, min(max_frames, steps + 1)).round().astype(int))
    canvas = RunCanvas(task)
    if task.moving:
        obstacle_path = np.array([world(t)[0][0] for t in range(steps + 1)])
        goal_path = np.array([world(t)[1] for t in range(steps + 1)])
    frames = []
    for k in tqdm(shown, desc="animate", unit="frame", leave=False, disable=not progress):
        ended = k == steps
        caption = f"{title}: {outcome.replace('_', ' ')} after {steps} steps" if ended else f"{title}: step {k}"
        obstacles, goal = world(k)
        trails = (obstacle_path[: k + 1], goal_path[: k + 1]) if task.moving else None
        picture = canvas.frame(thetas[: k + 1], obstacles, goal, caption, outcome if ended else None, trails)
        frames.append(Image.fromarray(picture).quantize(colors=64))
    durations = [round(1000 / fps)] * len(frames)
    durations[-1] = 2000  # hold the outcome
    atomic_write(
        path,
        lambda f: frames[0].save(
            f, format="GIF", save_all=True, append_images=frames[1:], duration=durations, loop=0, disposal=1
        ),
        mode="wb",
    )
    return len(frames)


def plot_surface(surface: Any, path: str | os.PathLike, style: str = "heatmap", title_extra: str = "") -> None:
    """A control surface (:class:`nfarm.rules.reading.Surface`, MATLAB's gensurf): the output over a
    grid of two inputs, as a heat map with a colour bar and contours, or as a 3-D surface; the held
    state's own (x, y) is marked."""
    from nfarm.rules.fll import DESCRIPTIONS
    from nfarm.rules.reading import INPUTS, UNITS

    plt = _pyplot()
    s = surface
    gx, gy = np.meshgrid(s.xs, s.ys)
    here = s.state[INPUTS.index(s.x)], s.state[INPUTS.index(s.y)]
    xlabel, ylabel, zlabel = (f"{name}: {DESCRIPTIONS[name]}" for name in (s.x, s.y, s.output))
    limit = float(np.max(np.abs(s.values))) or 1.0
    if style == "3d":
        fig = plt.figure(figsize=(7, 5.5))
        ax = fig.add_subplot(projection="3d")
        art = ax.plot_surface(gx, gy, s.values, cmap="coolwarm", vmin=-limit, vmax=limit, linewidth=0)
        xlabel, ylabel = (f"{name} [{UNITS[name]}]" for name in (s.x, s.y))  # long labels overlap in 3-D
    else:
        fig, ax = plt.subplots(figsize=(7, 5.5))
        art = ax.pcolormesh(gx, gy, s.values, cmap="coolwarm", vmin=-limit, vmax=limit, shading="auto")
        if np.ptp(s.values) > 0:
            ax.contour(gx, gy, s.values, levels=9, colors="k", linewidths=0.5, alpha=0.5)
        ax.plot(*here, marker="x", color="k", ms=9, mew=2, label="the held state")
        ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(art, ax=ax, shrink=0.7, pad=0.12 if style == "3d" else 0.05, label=zlabel)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    held = ", ".join(f"{n} {v:+.2f}" for n, v in zip(INPUTS, s.state, strict=True) if n not in (s.x, s.y))
    title = f"{s.policy}: {s.output} over {s.x} and {s.y}" + (f" ({title_extra})" if title_extra else "")
    ax.set_title(f"{title}\nheld: {held}", fontsize=9)
    _save(fig, path)


def plot_rule_study(report: dict[str, Any], path: str | os.PathLike) -> None:
    """Distilled rule bases (``nfarm.rules.study``): success against rule count, without and with the
    six safety layers, each teacher's own success as a dashed line."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, (condition, title) in zip(axes, (("none", "no safety layers"), ("all", "all six layers")), strict=True):
        for k, (name, found) in enumerate(report["teachers"].items()):
            colour = f"C{k}"
            counts = [row["rules"] for row in found["rows"]]
            rate = [100 * row["conditions"][condition]["rates"]["success"]["rate"] for row in found["rows"]]
            ax.plot(counts, rate, "o-", color=colour, label=f"rules from {name}")
            own = 100 * found["teacher"][condition]["rates"]["success"]["rate"]
            ax.axhline(own, color=colour, linestyle="--", linewidth=1, label=f"{name} itself")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("rules")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success [%]")
    axes[1].legend(fontsize=7, loc="lower right")
    _save(fig, path)


def plot_success_against_noise(rows: Sequence[dict[str, Any]], levels: Sequence[str], path: str | os.PathLike) -> None:
    """Success [%] against the sensor noise level, a line per policy; rows hold "policy", "noise" (one
    of ``levels``, in their order) and "success" (a fraction)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name in dict.fromkeys(r["policy"] for r in rows):
        mine = sorted((r for r in rows if r["policy"] == name), key=lambda r: list(levels).index(r["noise"]))
        ax.plot(
            [list(levels).index(r["noise"]) for r in mine], [100 * r["success"] for r in mine], marker="o", label=name
        )
    ax.set_xticks(range(len(levels)), list(levels))
    ax.set_xlabel("sensor noise (reference: 0.01 rad, 0.02 m)")
    ax.set_ylabel("success [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)
