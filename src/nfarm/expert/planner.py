"""The expert: a resolution-complete planner over a joint-space grid.

For one scenario it marks the grid nodes where the arm is within its limits and
clear of every obstacle, finds the nodes from which one legal step reaches the goal,
and searches backwards from them over the 26-connected grid: exact A* toward the
states asked about (``nfarm.expert.astar``), resumed for each later state, so the planner
tells the best move from *any* state (what DAgger needs), not only along its own
path, and gives the same answer as a Dijkstra over the whole grid. Moves are legal by
construction: grid spacing <= the step bound, every visited node is checked.

Edge costs are joint-space lengths, raised near the nearest obstacle and the joint limits
(a soft margin) so the teacher keeps its distance where it can, which makes it
easier to imitate, and raised steeply inside the safety margin (``margin``, the
clearance the safety layers keep), which the plan then enters only where no other
way leads to the goal; the search stays complete because the margins are costs, not walls.
Ties are broken the same way every time (fixed neighbour order).

A world is its obstacles (K, 2) and its goal. ``best_moves`` rebuilds the one-obstacle world
of the default task from the observation itself; ``best_moves_in`` and ``act_in_world`` take
the worlds given, which is how the rollout drives the expert in the variants of TASK.md: with
every obstacle, and in a moving world planned again every few steps (``act_in_world``).
"""

from __future__ import annotations

import math
import mmap
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from nfarm.control.heuristics import check_margin
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.expert import astar
from nfarm.expert.astar import CLEARANCE_SLACK
from nfarm.world.task import KELLY1996, Task, check_obs

EDGE_MARGIN = 1e-6  # [rad] grid nodes stay this far inside the joint limits
GOAL_SLACK = 0.9  # planned final configurations lie within this fraction of the tolerance
LIMIT_MARGIN = 0.15  # [rad] soft margin inside the joint limits
LIMIT_WEIGHT = 1.0  # cost factor added at a joint limit
ROUND_DIGITS = 6  # worlds are keyed (and planned) at this precision [m], by default
BUCKET = 0.05  # [m] side of the squares the nodes are sorted into by end-effector position
REPLAN_EVERY = 10  # steps a moving world's plan is held (a move it makes that the world then blocks: planned again)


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


class Expert:
    """The planner as a policy: ``act(obs)`` gives the best legal move from any state.

    The world (obstacle, goal) is rebuilt from the observation itself, so the
    expert drives any batch of runs with no binding step; in the variants the rollout
    gives it the whole world instead (``act_in_world``). Cost-to-go fields are
    cached per world (least recently used first out).
    """

    name = "expert"
    chunk_size = 32  # rollouts advance this many runs at once (one field each)

    def __init__(
        self,
        task: Task = KELLY1996,
        *,
        spacing: float | None = None,
        cache_size: int = 64,
        margin: float = LAYER_SETTINGS.margin,
        world_digits: int = ROUND_DIGITS,
        replan_every: int = REPLAN_EVERY,
    ):
        """``world_digits``: the decimals [m] the obstacle and the goal are rounded to before planning; a
        coarser world (2: a centimetre) plans again only when a (filtered) noisy estimate moves that much.
        ``replan_every``: the steps a plan of a moving world is held (``act_in_world``); 1: a new plan
        at every step."""
        self.task, self.margin, self.world_digits = task, check_margin(margin), int(world_digits)
        if replan_every < 1:
            raise ValueError("replan_every must be >= 1")
        self.replan_every = int(replan_every)
        self.grid = Grid.for_task(task, spacing)
        if np.any(self.grid.step > task.max_step):
            raise ValueError("grid spacing must not exceed the step bound")
        self.cache_size = cache_size
        self._cache: OrderedDict[tuple, Field] = OrderedDict()
        offsets = np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)
        self._offsets = offsets  # candidate nodes around a state: floor index + offset
        self._one_step_reach = _one_step_reach(task)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": OrderedDict()}  # worker processes plan afresh

    # -- fields --------------------------------------------------------------

    def field(self, obstacles: np.ndarray, goal: np.ndarray) -> Field:
        """The cost-to-go for one world (obstacle centres (K, 2) or one (2,), goal (2,)), cached; it
        is searched as far as the questions need.

        A field pushed out of a full cache hands its arrays to the new one (memory already
        mapped: writing into a fresh grid's pages takes milliseconds) and is unusable after.
        """
        key = tuple(np.round(np.concatenate([np.ravel(obstacles), goal]), self.world_digits).tolist())
        cached = self._cache.get(key)
        if cached is None:
            spare = self._cache.popitem(last=False)[1] if len(self._cache) >= self.cache_size else None
            world = np.array(key[:-2]).reshape(-1, 2), np.array(key[-2:])
            cached = self._cache[key] = Field(self, *world, spare)
        self._cache.move_to_end(key)
        return cached

    def _finish(self, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A final step from each of (m, 3) states onto the goal among the obstacles (K, 2); (step
        (m, 3), cost (m,)): its length, times 1 + MARGIN_WEIGHT where it ends inside the safety
        margin of the nearest obstacle; inf where invalid.

        Damped least squares inside the step box and the joint limits (``astar.final_step``).
        """
        return astar.final_steps(
            np.ascontiguousarray(theta, dtype=float),
            np.ascontiguousarray(obstacles, dtype=float).reshape(-1, 2),
            self.task.obstacle_radius,
            self.margin,
            self.finish_settings(goal),
        )

    def finish_settings(self, goal: np.ndarray) -> tuple:
        """What ``astar.final_step`` needs to know of the task and the ``goal`` (2,)."""
        task = self.task
        return (
            float(goal[0]),
            float(goal[1]),
            np.asarray(task.link_lengths, float),
            float(task.max_step),
            task.qlim[:, 0] + EDGE_MARGIN,
            task.qlim[:, 1] - EDGE_MARGIN,
            np.ascontiguousarray(task.qlim, dtype=float),
            GOAL_SLACK * task.goal_tolerance,
        )

    # -- acting --------------------------------------------------------------

    def best_moves(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best next move and its cost-to-go for each of (n, 7) observations, in the one-obstacle
        world each observation shows.

        Returns (dtheta (n, 3), cost (n,)); cost is inf and dtheta zero where the
        goal cannot be reached from that state.
        """
        theta, obstacle, goal = self.task.world_from_obs(check_obs(obs))
        return self.best_moves_in(theta, obstacle[:, None], goal)

    def best_moves_in(
        self, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`best_moves` from the states ``theta`` (n, 3) in the worlds of ``obstacles``
        (n, K, 2) and ``goal`` (n, 2)."""
        moves = np.zeros((len(theta), 3))
        costs = np.full(len(theta), np.inf)
        for rows, world_obstacles, world_goal in self._worlds(obstacles, goal):
            world = self.field(world_obstacles, world_goal)
            moves[rows], costs[rows] = self._moves_in(world, theta[rows], world_obstacles, world_goal)
        return moves, costs

    def _worlds(self, obstacles: np.ndarray, goal: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(rows, obstacles (K, 2), goal) of each world among the worlds (n, K, 2) and (n, 2), the world as it
        is planned."""
        keys = np.round(np.concatenate([obstacles.reshape(len(goal), -1), goal], axis=-1), self.world_digits)
        rows: dict[tuple, list[int]] = {}
        for row, key in enumerate(keys.tolist()):
            rows.setdefault(tuple(key), []).append(row)
        return [(np.array(r), np.array(key[:-2]).reshape(-1, 2), np.array(key[-2:])) for key, r in rows.items()]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Delta theta of shape (n, 3) for observations of shape (n, 7)."""
        return self.best_moves(obs)[0]

    def act_in_world(
        self, obs: np.ndarray, world: Callable[[int], tuple[np.ndarray, np.ndarray]], t: int
    ) -> np.ndarray:
        """Delta theta (n, 3) at step ``t`` from the joint angles of observations (n, 7), in the world
        ``world(step)`` gives: every obstacle (n, K, 2) and the goal (n, 2) at any step (the rollout's
        call in the variants; the move is judged in ``world(t + 1)``).

        The plan is made on the world of the step after t0, the last multiple of ``replan_every``, and
        held until the next: a moving world is planned again every ``replan_every`` steps. A held move
        whose configuration the world has moved onto (closer to an obstacle than the radius plus the
        slack) is planned again at once on the world that judges it, so every move is legal there."""
        theta = check_obs(obs)[:, :3]
        moves = self.best_moves_in(theta, *world(t - t % self.replan_every + 1))[0]
        if t % self.replan_every == 0:
            return moves  # planned on the world that judges it
        obstacles, goal = world(t + 1)
        surface = self.task.clearance_among(theta + moves, obstacles) - self.task.obstacle_radius
        blocked = np.flatnonzero(surface < CLEARANCE_SLACK)
        if len(blocked):
            moves[blocked] = self.best_moves_in(theta[blocked], obstacles[blocked], goal[blocked])[0]
        return moves

    def smoothed_moves(self, obs: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """The mean move over the expert's next ``horizon`` steps (fewer if it arrives), in the
        one-obstacle world each observation shows.

        A smoother label than the single grid move, whose zig-zag between
        neighbouring directions a network would have to average anyway. The worlds are
        labelled one after another, so that a small cache (``cache_size=1``) is enough.
        """
        obs = check_obs(obs)
        moves, costs = np.zeros((len(obs), 3)), np.full(len(obs), np.inf)
        _, obstacle, goal = self.task.world_from_obs(obs)
        for rows, _, _ in self._worlds(obstacle[:, None], goal):
            moves[rows], costs[rows] = self._smoothed_in_world(obs[rows], horizon)
        return moves, costs

    def smoothed_moves_in(
        self, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray, horizon: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`smoothed_moves` from the states ``theta`` (n, 3) in the worlds of ``obstacles``
        (n, K, 2) and ``goal`` (n, 2), as :meth:`best_moves_in` plans: every obstacle counts. Each
        world stands still over the ``horizon`` steps (a moving world's label is planned on the
        world it is given); ``horizon=1`` gives :meth:`best_moves_in`'s moves."""
        moves, costs = np.zeros((len(theta), 3)), np.full(len(theta), np.inf)
        for rows, world_obstacles, world_goal in self._worlds(obstacles, goal):
            moves[rows], costs[rows] = self._smoothed_among(
                theta[rows], goal[rows], world_obstacles, world_goal, horizon
            )
        return moves, costs

    def _smoothed_among(
        self, theta: np.ndarray, goal: np.ndarray, world_obstacles: np.ndarray, world_goal: np.ndarray, horizon: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`smoothed_moves_in` from (m, 3) states of one world, as planned (``_worlds``: obstacles
        (K, 2), goal); ``goal`` (m, 2): the goals their arrival is judged at, as :meth:`smoothed_moves` does."""
        world = self.field(world_obstacles, world_goal)

        def best(position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return self._moves_in(world, position, world_obstacles, world_goal)

        return self._smoothed(theta, goal, best(theta), horizon, lambda position, _: best(position)[0])

    def _smoothed_in_world(self, obs: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        theta, obstacle, goal = self.task.world_from_obs(obs)

        def step(position: np.ndarray, moving: np.ndarray) -> np.ndarray:
            return self.best_moves(self.task.observe(position, obstacle[moving], goal[moving]))[0]

        return self._smoothed(theta, goal, self.best_moves(obs), horizon, step)

    def _smoothed(
        self,
        theta: np.ndarray,
        goal: np.ndarray,
        first: tuple[np.ndarray, np.ndarray],
        horizon: int,
        step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """The mean of the first moves (moves, costs) from ``theta`` (m, 3) and the next ``horizon - 1``
        that ``step(positions, moving)`` gives from the positions of the rows still ``moving`` toward
        ``goal`` (m, 2); (mean move (m, 3), the first move's cost (m,))."""
        moves, cost = first
        position, moving = theta + moves, np.isfinite(cost)
        taken = moving.astype(float)
        for _ in range(horizon - 1):
            moving &= ~self.task.at_goal(position, goal)
            if not moving.any():
                break
            position[moving] += step(position[moving], moving)
            taken += moving
        return np.where(taken[:, None] > 0, (position - theta) / np.maximum(taken, 1)[:, None], 0.0), cost

    def _moves_in(
        self, world: Field, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Best moves and costs from (m, 3) states of one world (obstacles (K, 2), goal)."""
        grid, task = self.grid, self.task
        base = np.floor((theta - grid.low) / grid.step).astype(int)
        index = base[:, None, :] + self._offsets[None]  # (m, 125, 3)
        inside = np.all((index >= 0) & (index < np.array(grid.shape)), axis=-1)
        index = np.clip(index, 0, np.array(grid.shape) - 1)
        flat = np.ravel_multi_index(tuple(np.moveaxis(index + 1, -1, 0)), world.status_shape)
        target = grid.low + index * grid.step
        delta = target - theta[:, None, :]
        reach = np.max(np.abs(delta), axis=-1)
        legal = inside & (reach <= task.max_step) & (reach > 1e-12)
        length = np.linalg.norm(delta, axis=-1)
        world.settle(theta, flat, base - 1, length, legal)  # base - 1: the padded index of offset -2
        known = legal & ((world.status[flat] & astar.STATE) == astar.CLOSED)  # unclosed ones cannot be best
        score = np.full(flat.shape, np.inf)
        score[known] = length[known] * world.factor[flat[known]].astype(np.float32) + world.dist[flat[known]]
        best = np.argmin(score, axis=1)
        rows = np.arange(len(theta))
        return self.finish_near_goal(theta, obstacles, goal, delta[rows, best], score[rows, best])

    def finish_near_goal(
        self, theta: np.ndarray, obstacles: np.ndarray, goal: np.ndarray, moves: np.ndarray, costs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Grid moves and costs in one world (obstacles (K, 2), goal) with the final step onto the
        goal taken where it is cheaper; zero moves where the goal cannot be reached."""
        task = self.task
        near = np.linalg.norm(task.fkine(theta) - goal, axis=-1) <= self._one_step_reach + task.goal_tolerance
        if np.any(near):
            step, finish_cost = self._finish(theta[near], obstacles, goal)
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


class Field:
    """The cost-to-go of one world over a grid, searched as far as the states asked about need.

    ``settle`` resumes the search (``nfarm.expert.astar.search``) until the best moves of the given
    states are proven; ``dist`` then holds the exact cost-to-go of every closed node.
    """

    def __init__(self, expert: Expert, obstacles: np.ndarray, goal: np.ndarray, spare: Field | None = None):
        """``obstacles`` (K, 2); ``spare``: a field no longer needed, whose cost-to-go and cost factor
        arrays this one takes over (their pages already mapped)."""
        task, grid = expert.task, expert.grid
        self.expert, self.obstacles, self.goal = expert, np.ascontiguousarray(obstacles, dtype=float), goal
        self.geometry = geometry = _geometry(task, grid)
        self.status_shape = tuple(n + 2 for n in grid.shape)  # the grid and its border
        # fresh, 0 (not touched yet) everywhere: zeroing a used one would touch every page
        self.status = _untouched(math.prod(self.status_shape), np.uint8)
        if spare is None:
            self.dist = _untouched(self.status.size)  # valid where touched: closed or open
            self.factor = _untouched(self.status.size)
        else:
            self.dist, self.factor = spare.dist, spare.factor
            spare.status = spare.dist = spare.factor = None
        goal_nodes = astar.goal_nodes(geometry.cells, task.goal_tolerance, float(goal[0]), float(goal[1]))
        self.status[goal_nodes] = astar.PENDING  # the search evaluates each when it comes first
        self.size = len(goal_nodes)  # the heap, keyed toward the first state asked about
        self.keys = np.zeros(max(self.size, 1024))
        self.nodes = np.zeros(len(self.keys), np.int64)
        self.nodes[: self.size] = -goal_nodes - 1  # a goal node's entry: -(node + 1)
        self.ref = np.full(3, np.nan)  # the state the heap is keyed toward
        self.finish = expert.finish_settings(goal)

    def settle(
        self, theta: np.ndarray, cand: np.ndarray, cand_base: np.ndarray, length: np.ndarray, legal: np.ndarray
    ) -> None:
        """Search until the best moves from the (m, 3) states ``theta`` are proven.

        cand (m, 125): padded flat indices of their neighbour nodes, the 5 x 5 x 5 block
        from ``cand_base`` (m, 3); length: the move lengths to them; legal: which moves are legal.
        """
        g, grid = self.geometry, self.expert.grid
        self.keys, self.nodes, self.size = astar.search(
            self.dist,
            self.factor,
            self.status,
            self.keys,
            self.nodes,
            self.size,
            self.ref,
            theta,
            cand,
            cand_base,
            length,
            legal,
            g.points,
            g.limit_term,
            self.obstacles,
            self.expert.task.obstacle_radius,
            self.expert.margin,
            grid.low,
            grid.step,
            np.array(grid.shape),
            np.array(self.status_shape),
            g.offsets,
            g.flat_offsets,
            g.lengths,
            self.finish,
        )


def _untouched(size: int, dtype: type = np.float64) -> np.ndarray:
    """A zero array of ``size`` in memory mapped page by page as the search touches it.

    NumPy asks the kernel for huge pages for arrays of 4 MB or more, and the first touch of each
    then clears 2 MB; the search touches a small part of the grid, scattered, so a field's fresh
    arrays took longer to touch than to search (a plan's median 14.1 ms with them, 9.0 without; docs/performance.md)."""
    return np.frombuffer(mmap.mmap(-1, np.dtype(dtype).itemsize * size), dtype=dtype)


@dataclass(frozen=True)
class _Geometry:
    """What every world's plan needs of a grid, computed once per grid."""

    nodes: np.ndarray  # (N, 3) [rad]
    points: np.ndarray  # (N, 4, 2) joint positions [m]
    end_effector: np.ndarray  # (N, 2) [m]
    reach: np.ndarray  # (N,) how far one step can move the end-effector [m]
    limit_term: np.ndarray  # (N,) cost factor 1 + joint-limit margin term
    offsets: np.ndarray  # (26, 3) the neighbour moves, in grid steps
    flat_offsets: np.ndarray  # (26,) the same in the padded grid's flat indices
    lengths: np.ndarray  # (26,) their joint-space lengths [rad]
    cells: tuple  # the nodes sorted into squares by end-effector position, for ``astar.goal_nodes``: (square
    # side [m], the first square's corner (2,) [m], squares (2,), where each square starts in the order (squares + 1,),
    # the nodes in that order as padded-grid indices (N,), their end-effectors (N, 2) [m] and reach (N,), the largest
    # reach [m])


_GEOMETRY: dict[tuple, _Geometry] = {}


def _geometry(task: Task, grid: Grid) -> _Geometry:
    key = (task.link_lengths, task.max_step, tuple(grid.low), tuple(grid.step), grid.shape)
    if key not in _GEOMETRY:
        _GEOMETRY.clear()
        nodes = grid.nodes.reshape(-1, 3)
        points = task.fkine_all(nodes)
        end_effector = np.ascontiguousarray(points[:, 3])
        reach = task.max_step * np.linalg.norm(end_effector[:, None] - points[:, :3], axis=-1).sum(-1)
        to_limit = np.min(np.minimum(nodes - task.qlim[:, 0], task.qlim[:, 1] - nodes), axis=-1)
        limit_term = 1.0 + LIMIT_WEIGHT * np.clip(1 - to_limit / LIMIT_MARGIN, 0, 1)
        padded = tuple(n + 2 for n in grid.shape)  # the grid and its border
        offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
        offsets = offsets[np.any(offsets != 0, axis=1)]
        flat_offsets = offsets @ np.array([padded[1] * padded[2], padded[2], 1])
        lengths = np.linalg.norm(offsets * grid.step, axis=1)
        origin = end_effector.min(axis=0)
        square = np.floor((end_effector - origin) / BUCKET).astype(np.int64)
        squares = square.max(axis=0) + 1
        flat = square[:, 0] * squares[1] + square[:, 1]
        order = np.argsort(flat, kind="stable")
        starts = np.searchsorted(flat[order], np.arange(squares.prod() + 1))
        padded_index = np.ravel_multi_index(tuple(np.add(np.unravel_index(order, grid.shape), 1)), padded)
        cells = (BUCKET, origin, squares, starts, padded_index, end_effector[order], reach[order], float(reach.max()))
        _GEOMETRY[key] = _Geometry(
            nodes, points, end_effector, reach, limit_term, offsets, flat_offsets, lengths, cells
        )
    return _GEOMETRY[key]
