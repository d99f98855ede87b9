"""The expert's answers from a Dijkstra over the whole grid: the planner's algorithm before its A* search.

A reference for tests: ``best_moves`` must give the same moves and costs, bit for bit.
Dial's buckets (as wide as the shortest edge) over the padded grid, blocked nodes at -1,
every node planned; the node costs, goal nodes, final steps and move scores are the
planner's own (unchanged) pieces.
"""

from __future__ import annotations

import numba
import numpy as np

from nfarm.astar import factor_at
from nfarm.planner import GOAL_SLACK, Expert, _geometry, _one_step_reach


def reference_moves(expert: Expert, theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray):
    """Best moves (m, 3) and costs (m,) from states ``theta`` (m, 3) of one world (rounded as the expert keys it)."""
    obstacle, goal = np.round(obstacle, 6), np.round(goal, 6)
    cost, factor = whole_field(expert, obstacle, goal)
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
    moves, costs = delta[rows, best], score[rows, best]
    near = np.linalg.norm(task.fkine(theta) - goal, axis=-1) <= _one_step_reach(task) + task.goal_tolerance
    if np.any(near):
        step, ok = expert._finish(theta[near], obstacle, goal)
        finish_cost = np.where(ok, np.linalg.norm(step, axis=-1), np.inf)
        take = finish_cost <= costs[near]
        idx = np.flatnonzero(near)[take]
        moves[idx], costs[idx] = step[take], finish_cost[take]
    moves[~np.isfinite(costs)] = 0.0
    return moves, costs


def whole_field(expert: Expert, obstacle: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cost-to-go, cost factor) of every grid node."""
    task, grid = expert.task, expert.grid
    g = _geometry(task, grid)
    factor = _all_factors(g.points, float(obstacle[0]), float(obstacle[1]), task.obstacle_radius, g.limit_term)
    near = np.linalg.norm(g.end_effector - goal, axis=-1)
    source = np.full(len(factor), np.inf)
    candidates = np.flatnonzero((near <= g.reach + task.goal_tolerance) & np.isfinite(factor))
    if len(candidates):
        step, ok = expert._finish(g.nodes[candidates], obstacle, goal)
        source[candidates[ok]] = np.linalg.norm(step[ok], axis=-1)
        source[candidates[near[candidates] <= GOAL_SLACK * task.goal_tolerance]] = 0.0
    padded = tuple(n + 2 for n in grid.shape)
    pad_factor = np.pad(factor.reshape(grid.shape), 1, constant_values=np.inf).reshape(-1)
    dist = np.pad(source.reshape(grid.shape), 1, constant_values=np.inf).reshape(-1)
    dist[~np.isfinite(pad_factor)] = -1.0
    finite = factor[np.isfinite(factor)]
    width = g.lengths.min() * finite.min()
    n_buckets = int(g.lengths.max() * finite.max() / width) + 2
    flat_offsets = g.offsets @ np.array([padded[1] * padded[2], padded[2], 1])
    assert _dial(pad_factor, dist, flat_offsets, g.lengths, width, n_buckets), "the bucket pool overflowed"
    dist[dist < 0] = np.inf
    return dist.reshape(padded)[1:-1, 1:-1, 1:-1].reshape(-1), factor


@numba.njit(cache=True)
def _all_factors(points, ox, oy, radius, limit_term):  # pragma: no cover
    out = np.empty(points.shape[0])
    for n in range(points.shape[0]):
        out[n] = factor_at(points, n, ox, oy, radius, limit_term)
    return out


@numba.njit(cache=True)
def _dial(factor, dist, offsets, lengths, width, n_buckets):  # pragma: no cover
    """Dijkstra in place over every node, with a ring of buckets held as linked lists;
    False if more entries were queued at once than the pool holds."""
    inv_width = 1.0 / width
    size = dist.shape[0]
    capacity = 3 * size
    head = np.full(n_buckets, -1, np.int64)
    node = np.empty(capacity, np.int64)
    after = np.empty(capacity, np.int64)
    done = np.zeros(size, np.bool_)
    used, pending, current = 0, 0, size * n_buckets
    for v in range(size):
        if 0.0 <= dist[v] < np.inf:
            b = int(dist[v] * inv_width)
            current = min(current, b)
            node[used], after[used] = v, head[b % n_buckets]
            head[b % n_buckets] = used
            used += 1
            pending += 1
    free = -1
    while pending > 0:
        slot = current % n_buckets
        e = head[slot]
        head[slot] = -1
        while e != -1:
            u, following = node[e], after[e]
            after[e], free = free, e
            pending -= 1
            e = following
            if done[u] or int(dist[u] * inv_width) != current:
                continue
            done[u] = True
            for o in range(offsets.shape[0]):
                v = u + offsets[o]
                candidate = dist[u] + lengths[o] * factor[u]
                if candidate < dist[v]:
                    dist[v] = candidate
                    if free != -1:
                        entry, free = free, after[free]
                    else:
                        if used == capacity:
                            return False
                        entry = used
                        used += 1
                    b = int(candidate * inv_width) % n_buckets
                    node[entry], after[entry] = v, head[b]
                    head[b] = entry
                    pending += 1
        current += 1
    return True
