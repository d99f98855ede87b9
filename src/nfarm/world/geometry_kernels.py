"""The task's geometry as scalar numba functions, for the compiled kernels of :mod:`nfarm.control.realtime`
(the controller, its safety layers and the sensor filter) and :mod:`nfarm.expert.astar` (the planner).

Each is the scalar twin of an array function of :mod:`nfarm.world.task` (which NumPy and the ONNX
graph's torch share): numba runs loops over floats at speed, not broadcasting array
expressions, so the kernels need a copy of their own. It does the same arithmetic in the same
order, so its numbers are the array copy's; the parity tests (tests/test_realtime.py,
tests/test_export.py, tests/test_planner.py) hold them together.

numba's on-disk cache keys a kernel on its own file only (numba issue 1833): after editing this
module, delete the cached kernels (``__pycache__/*.nbi``, ``*.nbc`` under ``src/nfarm``) or the
kernels that call it keep the old code.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def nearest_on_segment(px, py, ax, ay, bx, by):  # pragma: no cover
    """(x, y, distance): the point of the segment a-b nearest to p, and its distance from p;
    :func:`nfarm.world.task.nearest_on_segment` for one point and one segment."""
    abx, aby = bx - ax, by - ay
    length2 = abx * abx + aby * aby
    t = ((px - ax) * abx + (py - ay) * aby) / (length2 if length2 > 0 else 1.0)
    t = min(max(t, 0.0), 1.0)
    nx, ny = ax + t * abx, ay + t * aby
    dx, dy = nx - px, ny - py  # p to its nearest point: a caller's "away" from p is the same subtraction
    return nx, ny, math.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True)
def joint_points(theta, lengths):  # pragma: no cover
    """Joint positions p0..p3 (p3 the end-effector) of one configuration, (4, 2):
    :func:`nfarm.world.task.fkine_all` for one row."""
    p = np.zeros((4, 2))
    angle = 0.0
    for i in range(3):
        angle += theta[i]
        p[i + 1, 0] = p[i, 0] + math.cos(angle) * lengths[i]
        p[i + 1, 1] = p[i, 1] + math.sin(angle) * lengths[i]
    return p


@numba.njit(cache=True, inline="always")
def clearance_of_points(p, ox, oy):  # pragma: no cover
    """The obstacle centre's distance to the nearest link of the arm whose joint positions are ``p``
    (4, 2), as :func:`joint_points` gives them."""
    best = np.inf
    for s in range(3):
        best = min(best, nearest_on_segment(ox, oy, p[s, 0], p[s, 1], p[s + 1, 0], p[s + 1, 1])[2])
    return best


@numba.njit(cache=True)
def clearance(theta, ox, oy, lengths):  # pragma: no cover
    """:func:`nfarm.world.task.clearance` of one configuration: the obstacle centre's distance to the
    nearest link."""
    return clearance_of_points(joint_points(theta, lengths), ox, oy)
