"""Reactive steps from the geometry alone: damped least squares toward the goal, and a
repulsive potential field off the obstacle. The ``greedy`` and ``field`` baselines are
these steps, in NumPy (``toward_goal`` solves its 2 x 2 system with ``numpy.linalg.solve``, and
the baselines' runs stay as they were). The safety layers' own steps (the field step as the
oscillation layer's way out, the constrained step onto the goal of ``approach`` and ``slide``) are
the row kernels of :mod:`nfarm.control.realtime` (``_reactive_step``, ``_step_onto_goal``), which
:func:`nfarm.control.heuristics.guard` runs; they agree with these to float rounding
(tests/test_realtime.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nfarm.world.task import KELLY1996, Task, nearest_on_segment


@dataclass(frozen=True)
class LayerSettings:
    """The safety layers' constants (:mod:`nfarm.control.heuristics`), the reactive steps' among
    them: what makes two runs of the same heuristics the same. Every back-end reads the default
    instance, :data:`LAYER_SETTINGS`: the NumPy layers and steps when they run, the compiled
    kernels and the torch graph when a controller is packed for them, and ``nfarm reproduce``'s
    flagship checkpoint (``dataclasses.asdict``). The kernels read the fields by name from a record
    (:func:`nfarm.control.realtime.layer_record`)."""

    margin: float = 0.02
    """[m] default safety margin: the clearance every command keeps (one reference-noise sigma_p),
    where a policy has none of its own."""
    max_margin: float = 0.15
    """[m] largest margin: the goal may lie this close to the obstacle's surface."""
    limit_margin: float = 1e-6
    """[rad] constrained steps stop this far inside the joint limits."""
    damping: float = 0.05
    """[m] damped least squares: J^T (J J^T + damping^2 I)^-1."""
    onto_goal_damping: float = 0.01
    """[m] damping of the constrained step onto the goal (near-exact)."""
    repulsion_range: float = 0.25
    """[m] links closer than this to the obstacle surface are pushed away."""
    repulsion_gain: float = 0.1
    """[rad m] repulsive step per unit of (1/clearance - 1/range)."""
    gradient_step: float = 1e-4
    """[rad] finite-difference step of the clearance gradient."""
    approach_radius: float = 0.25
    """[m] end-effector this close to the goal: ``approach`` steps onto it directly ..."""
    approach_gain: float = 0.005
    """[m] ... when the direct step gets at least this much closer."""
    approach_iterations: int = 10
    """[iterations] of the constrained step onto the goal that ``approach`` takes."""
    slide_iterations: int = 3
    """[iterations] of the goalward step that ``slide`` projects."""
    slide_clearance: float = 0.003
    """[m] ``slide`` pushes the arm out to this much beyond the margin."""
    reversal: float = -0.5
    """[cosine] between consecutive commands below which ``oscillation`` takes them for a cycle."""
    progress: float = 0.02
    """[m] ``escape``'s progress: coming this much closer to the goal than ever before in the run ..."""
    stuck_steps: int = 40
    """[decisions] ... without which ``escape`` hands control to the next driver."""
    shorter: tuple[float, ...] = (0.5, 0.25)
    """[fractions] of a command that ``collisions`` (and the sensor filter) try before giving up on it."""


LAYER_SETTINGS = LayerSettings()
"""The settings every back-end reads (see :class:`LayerSettings`); a study of other constants
puts a ``dataclasses.replace`` of it here."""


def toward_goal(
    theta: np.ndarray, goal: np.ndarray, task: Task = KELLY1996, damping: float | None = None
) -> np.ndarray:
    """The damped-least-squares joint step that moves the end-effector onto the goal, damped by
    ``damping`` [m] (default the settings' ``damping``); (n, 3)."""
    damping = LAYER_SETTINGS.damping if damping is None else damping
    jac = task.jacobian(theta)
    error = goal - task.fkine(theta)
    jjt = jac @ np.swapaxes(jac, -1, -2) + damping**2 * np.eye(2)
    return np.einsum("nji,nj->ni", jac, np.linalg.solve(jjt, error[..., None])[..., 0])


def repulsion(theta: np.ndarray, obstacle: np.ndarray, task: Task = KELLY1996) -> np.ndarray:
    """Joint step pushing each link's nearest point off the obstacle, inside the range; (n, 3)."""
    settings = LAYER_SETTINGS
    points = task.fkine_all(theta)
    return repulsion_of(points, obstacle, task.obstacle_radius, settings.repulsion_range, settings.repulsion_gain)


def repulsion_of(points: Any, obstacle: Any, radius: float, reach: float, strength: float, xp: Any = np) -> Any:
    """:func:`repulsion` from the joint positions (n, 4, 2), pushing inside ``reach`` [m] of the
    surface with ``strength``, in what NumPy and PyTorch share (``xp``, as
    :func:`nfarm.world.task.nearest_on_segment`): NumPy's and the ONNX graph's. The kernels' scalar
    copy is in ``nfarm.control.realtime._reactive_step``."""
    push = [xp.zeros_like(points[:, 0, 0]) for _ in range(3)]
    for link in range(3):
        nearest, distance = nearest_on_segment(obstacle, points[:, link], points[:, link + 1], xp)
        away = nearest - obstacle
        surface = (distance - radius).clip(1e-3, None)
        gain = xp.where(surface < reach, strength * (1 / surface - 1 / reach), 0 * surface)
        direction = away / distance.clip(1e-9, None)[:, None]
        for joint in range(link + 1):  # joints up to this link move the nearest point
            lever = nearest - points[:, joint]
            push[joint] = push[joint] + gain * (-lever[:, 1] * direction[:, 0] + lever[:, 0] * direction[:, 1])
    return xp.stack(push, axis=-1)


def reactive_step(
    theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray, *, repel: bool, task: Task = KELLY1996
) -> np.ndarray:
    """Toward the goal (plus repulsion), at most one step per joint, stopping at the limits."""
    step = toward_goal(theta, goal, task)
    if repel:
        step = step + repulsion(theta, obstacle, task)
    largest = np.max(np.abs(step), axis=-1, keepdims=True)
    step = step * np.minimum(1.0, task.max_step / np.maximum(largest, 1e-12))
    return np.clip(theta + step, task.qlim[:, 0], task.qlim[:, 1]) - theta
