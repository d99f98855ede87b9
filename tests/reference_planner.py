"""The expert's answers from a textbook Dijkstra over the whole grid, a reference for tests.

``best_moves`` must give the same moves and costs, bit for bit. The node costs, goal
nodes, final steps and move scores are computed as the planner did before its A* search
(commit 7f55691); the search is a plain binary-heap Dijkstra that plans every node. A world
is its obstacle centres, (K, 2) or one (2,), and its goal: a node is free when it clears every
obstacle, and its cost factor is that of the nearest.
"""

from __future__ import annotations

import heapq

import numba
import numpy as np

from nfarm.expert.astar import factor_at
from nfarm.expert.planner import GOAL_SLACK, Expert, _geometry


def reference_moves(expert: Expert, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray):
    """Best moves (m, 3) and costs (m,) from states ``theta`` (m, 3) of one world (rounded as the expert keys it)."""
    obstacles, goal = np.round(np.reshape(obstacles, (-1, 2)), 6), np.round(goal, 6)
    cost, factor = whole_field(expert, obstacles, goal)
    grid, task = expert.grid, expert.task
    base = np.floor((theta - grid.low) / grid.step).astype(int)
    index = base[:, None, :] + expert._offsets[None]
    inside = np.all((index >= 0) & (index < np.array(grid.shape)), axis=-1)
    index = np.clip(index, 0, np.array(grid.shape) - 1)
    flat = np.ravel_multi_index(tuple(np.moveaxis(index, -1, 0)), grid.shape)
    delta = grid.low + index * grid.step - theta[:, None, :]
    reach = np.max(np.abs(delta), axis=-1)
    legal = inside & (reach <= task.max_step) & (reach > 1e-12)
    with np.errstate(invalid="ignore"):
        score = np.linalg.norm(delta, axis=-1) * factor.astype(np.float32)[flat] + cost[flat]
    score = np.where(legal, score, np.inf)
    best = np.argmin(score, axis=1)
    rows = np.arange(len(theta))
    return expert.finish_near_goal(theta, obstacles, goal, delta[rows, best], score[rows, best])


def whole_field(expert: Expert, obstacles: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cost-to-go, cost factor) of every grid node."""
    task, grid = expert.task, expert.grid
    g = _geometry(task, grid)
    obstacles = np.ascontiguousarray(np.reshape(obstacles, (-1, 2)), dtype=float)
    factor = _all_factors(g.points, obstacles, task.obstacle_radius, expert.margin, g.limit_term)
    near = np.linalg.norm(g.end_effector - goal, axis=-1)
    source = np.full(len(factor), np.inf)
    candidates = np.flatnonzero((near <= g.reach + task.goal_tolerance) & np.isfinite(factor))
    if len(candidates):
        source[candidates] = expert._finish(g.nodes[candidates], obstacles, goal)[1]
        source[candidates[near[candidates] <= GOAL_SLACK * task.goal_tolerance]] = 0.0
    dist = _dijkstra(factor, source, g.offsets, g.lengths, np.array(grid.shape))
    return np.where(np.isfinite(factor), dist, np.inf), factor


@numba.njit(cache=True)
def _all_factors(points, obstacles, radius, margin, limit_term):  # pragma: no cover
    out = np.empty(points.shape[0])
    for n in range(points.shape[0]):
        out[n] = factor_at(points, n, obstacles, radius, margin, limit_term)
    return out


@numba.njit(cache=True)
def _dijkstra(factor, source, offsets, lengths, shape):  # pragma: no cover
    """Textbook Dijkstra (a binary heap of (cost, node)) from the sources over the free nodes."""
    dist = source.copy()
    done = np.zeros(dist.shape[0], np.bool_)
    heap = [(dist[v], v) for v in range(dist.shape[0]) if dist[v] < np.inf]
    heapq.heapify(heap)
    while heap:
        d, u = heapq.heappop(heap)
        if done[u]:
            continue
        done[u] = True
        i, j, k = u // (shape[1] * shape[2]), (u // shape[2]) % shape[1], u % shape[2]
        for o in range(offsets.shape[0]):
            a, b, c = i + offsets[o, 0], j + offsets[o, 1], k + offsets[o, 2]
            if not (0 <= a < shape[0] and 0 <= b < shape[1] and 0 <= c < shape[2]):
                continue
            v = (a * shape[1] + b) * shape[2] + c
            candidate = d + lengths[o] * factor[u]  # the arm moves v -> u, entering u
            if factor[v] < np.inf and not done[v] and candidate < dist[v]:
                dist[v] = candidate
                heapq.heappush(heap, (candidate, v))
    return dist
