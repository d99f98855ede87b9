"""The reach-past-an-obstacle task of ``shared/TASK.md``: arm, world and outcome rules.

This module is the top of the data flow: every other module judges runs with it.
All functions broadcast over leading batch dimensions; one arm is a batch of one.
:data:`TASKS` names the default task and its variants ("Worlds beyond the paper"):
the same arm and rules, with several obstacles or a moving world.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.world.files import short

# Outcome codes, in the order TASK.md's names are listed. RUNNING marks a run
# whose last configuration ended nothing yet.
RUNNING = -1
SUCCESS, COLLISION, JOINT_LIMIT, TIMEOUT = 0, 1, 2, 3
OUTCOMES = ("success", "collision", "joint_limit", "timeout")


def _default_qlim() -> np.ndarray:
    return np.array([[0.0, np.pi], [-5 * np.pi / 6, 5 * np.pi / 6], [-5 * np.pi / 6, 5 * np.pi / 6]])


@dataclass(frozen=True)
class Task:
    """A planar three-link arm, a disk obstacle and a point goal (defaults: TASK.md).

    Joint angles are relative (theta2 from link 1's axis, theta3 from link 2's),
    in radians, counter-clockwise positive; the base sits at the origin.
    """

    link_lengths: tuple[float, float, float] = (1.0, 0.8, 0.6)  # [m]
    qlim: np.ndarray = field(default_factory=_default_qlim)  # (3, 2) [rad]
    obstacle_radius: float = 0.2  # [m]
    goal_tolerance: float = 0.05  # [m]
    max_step: float = 0.05  # [rad] per joint per step
    max_steps: int = 400  # steps before a run is a timeout
    name: str = "kelly1996"
    obstacle_counts: tuple[int, ...] = (1,)  # a scenario's number of obstacles, drawn from these with equal chance
    obstacle_spacing: float = 0.0  # [m] obstacle centres lie at least this far apart
    max_speed: float = 0.0  # [m per step] obstacle and goal speeds are drawn in [0, this]; 0: a still world

    def __post_init__(self) -> None:
        qlim = np.asarray(self.qlim, dtype=float)
        if qlim.shape != (3, 2) or not np.all(qlim[:, 0] < qlim[:, 1]):
            raise InputError("Task.qlim must be a (3, 2) array of increasing [low, high] pairs")
        if len(self.link_lengths) != 3 or min(self.link_lengths) <= 0:
            raise InputError("Task.link_lengths must be three positive lengths")
        if not self.obstacle_counts or min(self.obstacle_counts) < 1:
            raise InputError("Task.obstacle_counts must be one or more positive numbers of obstacles")
        if self.obstacle_spacing < 0 or self.max_speed < 0:
            raise InputError("Task.obstacle_spacing and Task.max_speed must be >= 0")
        qlim.setflags(write=False)
        object.__setattr__(self, "qlim", qlim)

    @property
    def several(self) -> bool:
        """True where scenarios list their obstacles (``"obstacles"``) rather than one ``"obstacle"``."""
        return self.obstacle_counts != (1,)

    @property
    def moving(self) -> bool:
        """True where obstacle and goal move with the step count."""
        return self.max_speed > 0

    @property
    def variant(self) -> bool:
        """True for a world beyond the paper's one still obstacle (several obstacles, or a moving world)."""
        return self.several or self.moving

    def same_arm(self, other: Task) -> bool:
        """True where ``other`` has this task's arm, limits, step bound, obstacle radius, goal tolerance
        and step count: the same controller inputs and outputs and rules, so that a controller made for
        one (its normalisers, its safety layers) runs in the other; the worlds may differ."""
        keys = ("link_lengths", "obstacle_radius", "goal_tolerance", "max_step", "max_steps")
        return all(getattr(self, k) == getattr(other, k) for k in keys) and np.array_equal(self.qlim, other.qlim)

    @property
    def reach(self) -> float:
        """Largest distance of the end-effector from the base [m]."""
        return float(sum(self.link_lengths))

    # -- kinematics -------------------------------------------------------

    def fkine_all(self, theta: np.ndarray) -> np.ndarray:
        """Joint positions p0, p1, p2 and end-effector e, of shape (..., 4, 2)."""
        return fkine_all(np.asarray(theta, dtype=float), np.asarray(self.link_lengths))

    def fkine(self, theta: np.ndarray) -> np.ndarray:
        """End-effector position e of shape (..., 2)."""
        return self.fkine_all(theta)[..., 3, :]

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """d e / d theta, of shape (..., 2, 3)."""
        points = self.fkine_all(theta)
        lever = points[..., 3:4, :] - points[..., :3, :]  # (..., 3, 2): joint i to e
        return np.stack([-lever[..., 1], lever[..., 0]], axis=-2)

    # -- the world --------------------------------------------------------

    def clearance(self, theta: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
        """Distance from the obstacle centre to the nearest link, of shape (...)."""
        return clearance(
            np.asarray(theta, dtype=float), np.asarray(obstacle, dtype=float), np.asarray(self.link_lengths)
        )

    def touches(self, theta: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
        """True where some link is closer than the obstacle radius to its centre."""
        return self.clearance(theta, obstacle) < self.obstacle_radius

    def clearance_among(self, theta: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """:meth:`clearance` to the nearest of the obstacles (..., K, 2), of shape (...)."""
        return self._clearances(theta, obstacles).min(axis=-1)

    def nearest_obstacle(self, theta: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """The centre, of shape (..., 2), of the obstacle (of (..., K, 2)) nearest to any link."""
        obstacles = np.asarray(obstacles, dtype=float)
        if obstacles.shape[-2] == 1:
            return obstacles[..., 0, :]
        nearest = self._clearances(theta, obstacles).argmin(axis=-1)
        return np.take_along_axis(obstacles, nearest[..., None, None], axis=-2)[..., 0, :]

    def _clearances(self, theta: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """:meth:`clearance` to each of the obstacles (..., K, 2), of shape (..., K)."""
        return self.clearance(np.asarray(theta, dtype=float)[..., None, :], obstacles)

    def within_limits(self, theta: np.ndarray) -> np.ndarray:
        """True where every joint lies inside its closed limit interval."""
        theta = np.asarray(theta, dtype=float)
        return np.all((theta >= self.qlim[:, 0]) & (theta <= self.qlim[:, 1]), axis=-1)

    def at_goal(self, theta: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """True where the end-effector is within the goal tolerance."""
        distance = np.linalg.norm(self.fkine(theta) - np.asarray(goal, dtype=float), axis=-1)
        return distance <= self.goal_tolerance

    def observe(self, theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The controller's seven inputs (Table 1), of shape (..., 7).

        theta1, theta2, theta3, xo - xe, yo - ye, xg - xe, yg - ye.
        """
        theta = np.asarray(theta, dtype=float)
        return observe(theta, np.asarray(obstacle), np.asarray(goal), np.asarray(self.link_lengths))

    def world_from_obs(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Invert :meth:`observe`: (theta, obstacle, goal) from observations (..., 7)."""
        return world_from_obs(np.asarray(obs, dtype=float), np.asarray(self.link_lengths))

    def judge(self, theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Outcome code of a newly reached configuration, in TASK.md's order.

        joint_limit first, then collision, then success; RUNNING where none holds.
        """
        return self.judge_among(theta, np.asarray(obstacle, dtype=float)[..., None, :], goal)

    def judge_among(self, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """:meth:`judge` among the obstacles (..., K, 2): touching any of them is a collision."""
        code = np.full(np.shape(theta)[:-1], RUNNING, dtype=np.int8)
        code[self.at_goal(theta, goal)] = SUCCESS
        code[self.clearance_among(theta, obstacles) < self.obstacle_radius] = COLLISION
        code[~self.within_limits(theta)] = JOINT_LIMIT
        return code


def check_obs(obs: object) -> np.ndarray:
    """Observations as a finite float array of shape (n, 7); a single (7,) row is a batch of one.

    Anything else (a wrong shape, strings, complex or boolean values, NaN, infinity)
    is an InputError: every policy's ``act`` calls this first.
    """
    try:
        raw = np.asarray(obs)
    except (ValueError, TypeError):
        raise InputError("observations must be an array of numbers of shape (n, 7)") from None
    if raw.dtype.kind not in "fiu":
        raise InputError(f"observations must be real numbers, got dtype {raw.dtype}")
    obs = raw.astype(float, copy=False)
    if obs.ndim == 1:
        obs = obs[None]
    if obs.ndim != 2 or obs.shape[1] != 7:
        raise InputError(f"observations must have shape (n, 7), got {raw.shape}")
    if not np.isfinite(obs).all():  # the method, not np.all: 2 us less at batch 1
        raise InputError("observations must be finite (no NaN or infinity)")
    return obs


def nearest_on_segment(point: Any, a: Any, b: Any, xp: Any = np) -> tuple[Any, Any]:
    """The point of the segment a-b nearest to ``point`` (..., 2) and its distance (...); all
    (..., 2), broadcast.

    The one array copy of this geometry, written in what NumPy and PyTorch share (``xp``: the
    ``numpy`` or ``torch`` module; arrays' ``sum``, ``clip``, ``xp.where``, ``xp.sqrt``): NumPy
    here, in :func:`segment_distance` and in :func:`nfarm.control.reactive.repulsion`, torch in the ONNX
    graph (:func:`nfarm.control.export.controller_module`). The compiled kernels' copy is the scalar
    :func:`nfarm.world.geometry_kernels.nearest_on_segment` (numba compiles scalar loops; the same
    arithmetic, so the same numbers, as the tests hold).
    """
    ab = b - a
    length2 = (ab * ab).sum(-1)
    t = ((point - a) * ab).sum(-1) / xp.where(length2 > 0, length2, 1.0)
    nearest = a + t.clip(0.0, 1.0)[..., None] * ab
    offset = nearest - point
    return nearest, xp.sqrt((offset * offset).sum(-1))


def fkine_all(theta: Any, lengths: Any, xp: Any = np) -> Any:
    """Joint positions p0, p1, p2 and end-effector e (..., 4, 2) of joint angles theta (..., 3) and
    link lengths (3,), in what NumPy and PyTorch share (``xp``, as :func:`nearest_on_segment`):
    :meth:`Task.fkine_all` and the ONNX graph's. The kernels' scalar copy is
    :func:`nfarm.world.geometry_kernels.joint_points`."""
    absolute = theta.cumsum(-1)  # link angles from the base's x axis
    steps = xp.stack([xp.cos(absolute), xp.sin(absolute)], axis=-1) * lengths[:, None]
    points = steps.cumsum(-2)
    return xp.concatenate([xp.zeros_like(points[..., :1, :]), points], axis=-2)


def clearance(theta: Any, obstacle: Any, lengths: Any, xp: Any = np) -> Any:
    """Distance from the obstacle centre (..., 2) to the nearest link of theta (..., 3), of shape (...):
    :meth:`Task.clearance` and the ONNX graph's (``xp`` as :func:`fkine_all`)."""
    points = fkine_all(theta, lengths, xp)
    return xp.amin(segment_distance(obstacle[..., None, :], points[..., :3, :], points[..., 1:, :], xp), axis=-1)


def observe(theta: Any, obstacle: Any, goal: Any, lengths: Any, xp: Any = np) -> Any:
    """The controller's seven inputs (..., 7): :meth:`Task.observe` and the ONNX graph's."""
    e = fkine_all(theta, lengths, xp)[..., 3, :]
    return xp.concatenate([theta, obstacle - e, goal - e], axis=-1)


def world_from_obs(obs: Any, lengths: Any, xp: Any = np) -> tuple[Any, Any, Any]:
    """(theta, obstacle, goal) of observations (..., 7), :func:`observe` inverted:
    :meth:`Task.world_from_obs` and the ONNX graph's."""
    theta = obs[..., :3]
    e = fkine_all(theta, lengths, xp)[..., 3, :]
    return theta, obs[..., 3:5] + e, obs[..., 5:7] + e


def segment_distance(point: Any, a: Any, b: Any, xp: Any = np) -> Any:
    """Distance from ``point`` to the segment a-b; all (..., 2), broadcast; result (...)
    (:func:`nearest_on_segment`'s)."""
    return nearest_on_segment(point, a, b, xp)[1]


KELLY1996 = Task()
CLUTTER = Task(name="kelly1996-clutter", obstacle_counts=(2, 3), obstacle_spacing=0.5)
MOVING = Task(name="kelly1996-moving", max_speed=0.002)
TASKS = {task.name: task for task in (KELLY1996, CLUTTER, MOVING)}
"""The default task and its variants (TASK.md, "Worlds beyond the paper"), by name."""


def task_named(name: str) -> Task:
    """The task of :data:`TASKS` called ``name``; any other name is an InputError."""
    if name not in TASKS:
        raise InputError(f"unknown task {short(name)}: one of {', '.join(TASKS)}")
    return TASKS[name]
