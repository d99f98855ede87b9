"""The expert: a resolution-complete planner over a joint-space grid.

For one scenario it marks the grid nodes where the arm is within its limits and
clear of the obstacle, finds the nodes from which one legal step reaches the goal,
and runs Dijkstra backwards from them over the 26-connected grid. The result is
a cost-to-go over the grid, so the planner tells the best move from *any* state
(what DAgger needs), not only along its own path. Asked about given states, the
search stops once every node their best moves can depend on is final (a cost
bound, ``Field.limit``); a later question beyond that bound plans the whole grid. Moves are legal by
construction: grid spacing <= the step bound, every visited node is checked.

Edge costs are joint-space lengths, raised near the obstacle and the joint limits
(a soft margin) so the teacher keeps its distance where it can, which makes it
easier to imitate; the search stays complete because the margin is a cost, not a wall.
Ties are broken the same way every time (fixed neighbour order).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from nfarm.task import KELLY1996, Task, check_obs

EDGE_MARGIN = 1e-6  # [rad] grid nodes stay this far inside the joint limits
CLEARANCE_SLACK = 1e-5  # [m] planned configurations keep this much more than the radius
GOAL_SLACK = 0.9  # planned final configurations lie within this fraction of the tolerance
OBSTACLE_MARGIN = 0.15  # [m] soft margin around the obstacle surface
OBSTACLE_WEIGHT = 3.0  # cost factor added at the obstacle surface
LIMIT_MARGIN = 0.15  # [rad] soft margin inside the joint limits
LIMIT_WEIGHT = 1.0  # cost factor added at a joint limit
FINISH_ITERATIONS = 10  # damped-least-squares iterations of the final step
ROUND_DIGITS = 6  # worlds are keyed (and planned) at this precision [m]


@dataclass(frozen=True)
class Grid:
    """A regular grid over the joint limits, spacing at most ``spacing`` per joint."""

    low: np.ndarray  # (3,) [rad]
    step: np.ndarray  # (3,) [rad]
    shape: tuple[int, int, int]

    @classmethod
    def for_task(cls, task: Task, spacing: float | None = None) -> Grid:
        spacing = task.max_step if spacing is None else spacing
        low = task.qlim[:, 0] + EDGE_MARGIN
        span = task.qlim[:, 1] - task.qlim[:, 0] - 2 * EDGE_MARGIN
        intervals = np.ceil(span / spacing - 1e-9).astype(int)
        return cls(low, span / intervals, tuple(int(n) + 1 for n in intervals))

    @cached_property
    def nodes(self) -> np.ndarray:
        """Every node's configuration, of shape (*shape, 3)."""
        axes = [self.low[d] + self.step[d] * np.arange(self.shape[d]) for d in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


@dataclass(frozen=True)
class Field:
    """The cost-to-go of one world over a grid."""

    cost: np.ndarray  # (n_nodes,) float64, inf where the goal cannot be reached
    factor: np.ndarray  # (n_nodes,) cost factor of entering each node, inf where blocked
    limit: float = np.inf
    """Every node whose cost-to-go is below this is final; inf once the whole grid is planned."""


class Expert:
    """The planner as a policy: ``act(obs)`` gives the best legal move from any state.

    The world (obstacle, goal) is rebuilt from the observation itself, so the
    expert drives any batch of runs with no binding step; cost-to-go fields are
    cached per world (least recently used first out).
    """

    name = "expert"
    chunk_size = 32  # rollouts advance this many runs at once (one field each)

    def __init__(self, task: Task = KELLY1996, *, spacing: float | None = None, cache_size: int = 64):
        self.task = task
        self.grid = Grid.for_task(task, spacing)
        if np.any(self.grid.step > task.max_step):
            raise ValueError("grid spacing must not exceed the step bound")
        self.cache_size = cache_size
        self._cache: OrderedDict[tuple, Field] = OrderedDict()
        offsets = np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)
        self._offsets = offsets  # candidate nodes around a state: floor index + offset

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": OrderedDict()}  # worker processes plan afresh

    # -- fields --------------------------------------------------------------

    def field(self, obstacle: np.ndarray, goal: np.ndarray, near: np.ndarray | None = None) -> Field:
        """The cost-to-go for one world, computed once and cached.

        With ``near`` (m, 3) states, the search may stop once their best moves are settled
        (see ``Field.limit``); without it, the whole grid is planned.
        """
        key = tuple(np.round(np.concatenate([obstacle, goal]), ROUND_DIGITS).tolist())
        cached = self._cache.get(key)
        if cached is not None and (near is not None or cached.limit == np.inf):
            self._cache.move_to_end(key)
            return cached
        result = self._plan(np.array(key[:2]), np.array(key[2:]), near)
        self._cache[key] = result
        self._cache.move_to_end(key)
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return result

    def _plan(self, obstacle: np.ndarray, goal: np.ndarray, states: np.ndarray | None = None) -> Field:
        task, grid = self.task, self.grid
        geometry = _geometry(task, grid)
        factor = _node_factor(
            geometry.points, float(obstacle[0]), float(obstacle[1]), task.obstacle_radius, geometry.limit_term
        )
        near = np.linalg.norm(geometry.end_effector - goal, axis=-1)
        source = np.full(len(factor), np.inf)
        candidates = np.flatnonzero((near <= geometry.reach + task.goal_tolerance) & np.isfinite(factor))
        if len(candidates):
            step, ok = self._finish(geometry.nodes[candidates], obstacle, goal)
            done = near[candidates] <= GOAL_SLACK * task.goal_tolerance
            source[candidates[ok]] = np.linalg.norm(step[ok], axis=-1)
            source[candidates[done]] = 0.0
        targets = np.zeros(0, np.int64) if states is None else self._corners(states)
        cost, limit = _dijkstra(factor, source, grid.shape, grid.step, targets)
        return Field(cost, factor.astype(np.float32), limit)

    def _corners(self, theta: np.ndarray) -> np.ndarray:
        """Flat indices of the grid nodes at the corners of the cells holding ``theta`` (m, 3)."""
        grid = self.grid
        base = np.floor((theta - grid.low) / grid.step).astype(int)
        corners = base[:, None, :] + np.stack(np.meshgrid(*[[0, 1]] * 3, indexing="ij"), -1).reshape(1, 8, 3)
        corners = np.clip(corners, 0, np.array(grid.shape) - 1).reshape(-1, 3)
        return np.unique(np.ravel_multi_index(tuple(corners.T), grid.shape))

    def _finish(self, theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A final step from each of (m, 3) states onto the goal; (step (m, 3), valid (m,)).

        Damped least squares inside the step box and the joint limits.
        """
        task = self.task
        bound = task.max_step * (1 - 1e-9)
        low, high = task.qlim[:, 0] + EDGE_MARGIN, task.qlim[:, 1] - EDGE_MARGIN
        theta = np.ascontiguousarray(theta, dtype=float)
        step = _dls_kernel(
            theta,
            float(goal[0]),
            float(goal[1]),
            np.asarray(task.link_lengths, float),
            bound,
            low,
            high,
            FINISH_ITERATIONS,
        )
        q = theta + step
        ok = (np.linalg.norm(task.fkine(q) - goal, axis=-1) <= GOAL_SLACK * task.goal_tolerance) & (
            task.clearance(q, obstacle) >= task.obstacle_radius + CLEARANCE_SLACK
        )
        ok &= np.all(np.abs(step) <= task.max_step, axis=-1) & task.within_limits(q)
        return step, ok

    # -- acting --------------------------------------------------------------

    def best_moves(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best next move and its cost-to-go for each of (n, 7) observations.

        Returns (dtheta (n, 3), cost (n,)); cost is inf and dtheta zero where the
        goal cannot be reached from that state.
        """
        obs = check_obs(obs)
        theta, obstacle, goal = self.task.world_from_obs(obs)
        keys = np.round(np.concatenate([obstacle, goal], axis=-1), ROUND_DIGITS)
        moves = np.zeros((len(obs), 3))
        costs = np.full(len(obs), np.inf)
        _, first, group = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        for g, row in enumerate(first):
            rows = np.flatnonzero(group.reshape(-1) == g)
            obstacle, goal = keys[row, :2], keys[row, 2:]
            answer = self._moves_in(self.field(obstacle, goal, theta[rows]), theta[rows], obstacle, goal)
            if answer is None:  # a state beyond the part of the field planned so far
                answer = self._moves_in(self.field(obstacle, goal), theta[rows], obstacle, goal)
            moves[rows], costs[rows] = answer
        return moves, costs

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Delta theta of shape (n, 3) for observations of shape (n, 7)."""
        return self.best_moves(obs)[0]

    def smoothed_moves(self, obs: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """The mean move over the expert's next ``horizon`` steps (fewer if it arrives).

        A smoother label than the single grid move, whose zig-zag between
        neighbouring directions a network would have to average anyway.
        """
        obs = check_obs(obs)
        theta, obstacle, goal = self.task.world_from_obs(obs)
        first, cost = self.best_moves(obs)
        position, moving = theta + first, np.isfinite(cost)
        taken = moving.astype(float)
        for _ in range(horizon - 1):
            moving &= ~self.task.at_goal(position, goal)
            if not moving.any():
                break
            step, _ = self.best_moves(self.task.observe(position[moving], obstacle[moving], goal[moving]))
            position[moving] += step
            taken += moving
        return np.where(taken[:, None] > 0, (position - theta) / np.maximum(taken, 1)[:, None], 0.0), cost

    def _moves_in(
        self, world: Field, theta: np.ndarray, obstacle: np.ndarray, goal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Best moves and costs; None where some state's best move needs more of the field."""
        grid, task = self.grid, self.task
        base = np.floor((theta - grid.low) / grid.step).astype(int)
        index = base[:, None, :] + self._offsets[None]  # (m, 125, 3)
        inside = np.all((index >= 0) & (index < np.array(grid.shape)), axis=-1)
        index = np.clip(index, 0, np.array(grid.shape) - 1)
        flat = np.ravel_multi_index(tuple(np.moveaxis(index, -1, 0)), grid.shape)
        target = grid.low + index * grid.step
        delta = target - theta[:, None, :]
        reach = np.max(np.abs(delta), axis=-1)
        legal = inside & (reach <= task.max_step) & (reach > 1e-12)
        score = np.linalg.norm(delta, axis=-1) * world.factor[flat] + world.cost[flat]
        score = np.where(legal, score, np.inf)
        best = np.argmin(score, axis=1)
        rows = np.arange(len(theta))
        moves = delta[rows, best]
        costs = score[rows, best]
        if np.any(costs > world.limit):  # unsettled nodes hold costs >= limit: the minimum may be wrong
            return None
        near = np.linalg.norm(task.fkine(theta) - goal, axis=-1) <= _one_step_reach(task) + task.goal_tolerance
        if np.any(near):
            step, ok = self._finish(theta[near], obstacle, goal)
            finish_cost = np.where(ok, np.linalg.norm(step, axis=-1), np.inf)
            take = finish_cost <= costs[near]
            idx = np.flatnonzero(near)[take]
            moves[idx], costs[idx] = step[take], finish_cost[take]
        moves[~np.isfinite(costs)] = 0.0
        return moves, costs

    def solvable(self, obs: np.ndarray) -> np.ndarray:
        """True where the planner reaches the goal from the observed state."""
        return np.isfinite(self.best_moves(obs)[1])


def _one_step_reach(task: Task) -> float:
    """How far one step can move the end-effector at most [m]."""
    lengths = np.asarray(task.link_lengths)
    return float(task.max_step * sum(lengths[i:].sum() for i in range(3)))


@dataclass(frozen=True)
class _Geometry:
    """What every world's plan needs of a grid, computed once per grid."""

    nodes: np.ndarray  # (N, 3) [rad]
    points: np.ndarray  # (N, 4, 2) joint positions [m]
    end_effector: np.ndarray  # (N, 2) [m]
    reach: np.ndarray  # (N,) how far one step can move the end-effector [m]
    limit_term: np.ndarray  # (N,) cost factor 1 + joint-limit margin term


_GEOMETRY: dict[tuple, _Geometry] = {}


def _geometry(task: Task, grid: Grid) -> _Geometry:
    key = (task.link_lengths, tuple(grid.low), tuple(grid.step), grid.shape)
    if key not in _GEOMETRY:
        _GEOMETRY.clear()
        nodes = grid.nodes.reshape(-1, 3)
        points = task.fkine_all(nodes)
        end_effector = np.ascontiguousarray(points[:, 3])
        reach = task.max_step * np.linalg.norm(end_effector[:, None] - points[:, :3], axis=-1).sum(-1)
        to_limit = np.min(np.minimum(nodes - task.qlim[:, 0], task.qlim[:, 1] - nodes), axis=-1)
        limit_term = 1.0 + LIMIT_WEIGHT * np.clip(1 - to_limit / LIMIT_MARGIN, 0, 1)
        _GEOMETRY[key] = _Geometry(nodes, points, end_effector, reach, limit_term)
    return _GEOMETRY[key]


@numba.njit(cache=True)
def _dls_kernel(theta, gx, gy, lengths, bound, low, high, iterations):  # pragma: no cover
    """Damped-least-squares steps toward (gx, gy) from each row of ``theta`` (m, 3),
    kept inside the box |step| <= bound and the limits [low, high]."""
    out = np.zeros_like(theta)
    for n in range(theta.shape[0]):
        s0 = s1 = s2 = 0.0
        for _ in range(iterations):
            a1 = theta[n, 0] + s0
            a2 = a1 + theta[n, 1] + s1
            a3 = a2 + theta[n, 2] + s2
            c1, c2, c3 = lengths[0] * math.cos(a1), lengths[1] * math.cos(a2), lengths[2] * math.cos(a3)
            d1, d2, d3 = lengths[0] * math.sin(a1), lengths[1] * math.sin(a2), lengths[2] * math.sin(a3)
            ex, ey = gx - (c1 + c2 + c3), gy - (d1 + d2 + d3)
            # Jacobian columns: d e / d theta_j = (-y lever, x lever) from joint j to e
            j0x, j0y = -(d1 + d2 + d3), c1 + c2 + c3
            j1x, j1y = -(d2 + d3), c2 + c3
            j2x, j2y = -d3, c3
            a = j0x * j0x + j1x * j1x + j2x * j2x + 1e-4
            b = j0x * j0y + j1x * j1y + j2x * j2y
            d = j0y * j0y + j1y * j1y + j2y * j2y + 1e-4
            det = a * d - b * b
            wx, wy = (d * ex - b * ey) / det, (a * ey - b * ex) / det
            s0 = min(max(s0 + j0x * wx + j0y * wy, -bound), bound)
            s1 = min(max(s1 + j1x * wx + j1y * wy, -bound), bound)
            s2 = min(max(s2 + j2x * wx + j2y * wy, -bound), bound)
            s0 = min(max(theta[n, 0] + s0, low[0]), high[0]) - theta[n, 0]
            s1 = min(max(theta[n, 1] + s1, low[1]), high[1]) - theta[n, 1]
            s2 = min(max(theta[n, 2] + s2, low[2]), high[2]) - theta[n, 2]
        out[n, 0], out[n, 1], out[n, 2] = s0, s1, s2
    return out


@numba.njit(cache=True)
def _node_factor(points, ox, oy, radius, limit_term):  # pragma: no cover
    """Cost factor of entering each node: the limit term plus the obstacle margin term,
    inf where a link is closer to the obstacle than the radius plus the slack."""
    out = np.empty(points.shape[0])
    for n in range(points.shape[0]):
        best = np.inf
        for s in range(3):
            ax, ay = points[n, s, 0], points[n, s, 1]
            bx, by = points[n, s + 1, 0], points[n, s + 1, 1]
            dx, dy = bx - ax, by - ay
            length2 = dx * dx + dy * dy
            t = ((ox - ax) * dx + (oy - ay) * dy) / length2 if length2 > 0 else 0.0
            t = min(max(t, 0.0), 1.0)
            ex, ey = ax + t * dx - ox, ay + t * dy - oy
            best = min(best, math.sqrt(ex * ex + ey * ey))
        surface = best - radius
        if surface < CLEARANCE_SLACK:
            out[n] = np.inf
        else:
            out[n] = limit_term[n] + OBSTACLE_WEIGHT * min(max(1.0 - surface / OBSTACLE_MARGIN, 0.0), 1.0)
    return out


def _dijkstra(
    factor: np.ndarray,
    source: np.ndarray,
    shape: tuple[int, int, int],
    step: np.ndarray,
    targets: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Cost-to-go from every node to the cheapest source, moving to 26 neighbours; (cost, limit).

    With ``targets`` (flat node indices, the corners of the cells of some states), the
    search stops once they are final and so is every node up to the largest cost of
    reaching a target from its cell (a state's best move costs no more than that):
    ``limit`` is the cost below which every node is final. Without targets the whole grid is planned
    (limit inf). The grid is padded with a blocked border so that neighbours are flat
    offsets, and blocked nodes hold the cost -1, which no relaxation can lower.
    """
    offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    offsets = offsets[np.any(offsets != 0, axis=1)]
    lengths = np.linalg.norm(offsets * step, axis=1)
    padded = tuple(n + 2 for n in shape)
    flat_offsets = offsets @ np.array([padded[1] * padded[2], padded[2], 1])
    pad_factor = np.pad(factor.reshape(shape), 1, constant_values=np.inf).reshape(-1)
    start = np.pad(source.reshape(shape), 1, constant_values=np.inf).reshape(-1)
    start[~np.isfinite(pad_factor)] = -1.0
    dist = start.copy()
    finite = factor[np.isfinite(factor)]
    limit = np.inf
    if len(finite):
        width = lengths.min() * finite.min()  # no edge is shorter than a bucket
        n_buckets = int(lengths.max() * finite.max() / width) + 2
        capacity = 2 * len(dist)
        index = np.stack(np.unravel_index(targets, shape), axis=-1) + 1
        flat_targets = index @ np.array([padded[1] * padded[2], padded[2], 1]) if len(targets) else targets
        margin = float(np.linalg.norm(step))  # the longest move from a state to a corner of its cell
        while True:
            ok, limit = _dial_kernel(
                pad_factor, dist, flat_offsets, lengths, width, n_buckets, capacity, flat_targets, margin
            )
            if ok:
                break
            capacity *= 2  # rare: more entries queued at once than the pool holds
            dist[:] = start
    dist[dist < 0] = np.inf
    return dist.reshape(padded)[1:-1, 1:-1, 1:-1].reshape(-1), limit


@numba.njit(cache=True)
def _dial_kernel(factor, dist, offsets, lengths, width, n_buckets, capacity, targets, margin):  # pragma: no cover
    """Dijkstra in place with buckets as wide as the shortest edge (Dinitz): every
    node in the lowest bucket is final, so no heap is needed. Buckets form a ring of
    linked lists. Blocked nodes hold -1 in ``dist`` and are never relaxed; finished
    nodes cannot be lowered either, so each neighbour costs one load. Stops early once
    the reachable ``targets`` are final and the buckets passed the largest cost of a
    move onto one of them (``margin`` times its factor) plus its cost. Returns
    (False, inf) if more than ``capacity`` entries were queued at once, else
    (True, the cost below which every node is final)."""
    inv_width = 1.0 / width
    size = dist.shape[0]
    wanted = np.zeros(size, np.bool_)
    remaining = 0
    for t in targets:
        if dist[t] != -1.0 and not wanted[t]:
            wanted[t] = True
            remaining += 1
    highest = 0.0 if targets.shape[0] else np.inf  # the cost every node must reach below
    head = np.full(n_buckets, -1, np.int64)
    node = np.empty(capacity, np.int64)
    after = np.empty(capacity, np.int64)
    free = -1  # recycled entries
    used = 0
    done = np.zeros(size, np.bool_)
    pending = 0
    current = size * n_buckets
    for v in range(size):
        if 0.0 <= dist[v] < np.inf:
            b = int(dist[v] * inv_width)
            current = min(current, b)
            node[used] = v
            after[used] = head[b % n_buckets]
            head[b % n_buckets] = used
            used += 1
            pending += 1
    while pending > 0:
        slot = current % n_buckets
        e = head[slot]
        head[slot] = -1
        while e != -1:
            u = node[e]
            following = after[e]
            after[e] = free
            free = e
            pending -= 1
            e = following
            if done[u] or int(dist[u] * inv_width) != current:
                continue
            done[u] = True
            if wanted[u]:  # a state in this node's cell moves at most one diagonal to it
                remaining -= 1
                highest = max(highest, dist[u] + margin * factor[u])
            base = dist[u]
            step_cost = factor[u]
            for o in range(offsets.shape[0]):
                v = u + offsets[o]
                candidate = base + lengths[o] * step_cost  # the arm moves v -> u, entering u
                if candidate < dist[v]:
                    dist[v] = candidate
                    if free != -1:
                        entry = free
                        free = after[free]
                    else:
                        if used == capacity:
                            return False, np.inf
                        entry = used
                        used += 1
                    b = int(candidate * inv_width) % n_buckets
                    node[entry] = v
                    after[entry] = head[b]
                    head[b] = entry
                    pending += 1
        # every bucket below the current one is final; one bucket is kept in reserve for rounding
        if remaining == 0 and (current - 1) * width >= highest:
            return True, (current - 1) * width
        current += 1
    return True, np.inf
