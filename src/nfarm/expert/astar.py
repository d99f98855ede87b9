"""The planner's search (numba kernels): exact A* backwards from the goal toward the queried states.

Used by ``nfarm.expert.planner``. Nodes live in a grid padded with a border (blocked when the
search first comes to it), so that neighbours are flat offsets. Every node has a state
(unknown, open, closed, blocked) and, once touched, its cost factor and tentative cost-to-go;
closed nodes hold their exact (optimal) cost-to-go. The heuristic is the joint-space distance
to the queried state, a little shortened: every edge costs its joint-space length times a
factor >= 1, so it is consistent and a closed node's cost is final. The search resumes where it stopped for the
next state (the open nodes are re-keyed toward it), so one world is searched once, as far
as all the questions asked of it need.

A state's best move is the minimum over its legal neighbour nodes of move length x factor
+ cost-to-go; it is *proven* once the best of the closed neighbours is below the smallest
key in the heap: no unclosed neighbour can then reach it (a key lower-bounds cost-to-go +
distance for every node not closed yet), so the answer equals a full-grid Dijkstra's,
ties included. Goal-reaching nodes whose final step is not evaluated yet wait in the heap
under their lower bound (distance alone); when one comes first, the search evaluates its final
step onto the goal (``final_step``) and pushes it again under its cost, so only the goal nodes
the questions reach are evaluated.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from nfarm.world.geometry_kernels import clearance_of_points, joint_points

OPEN, CLOSED, BLOCKED = 1, 2, 3  # node states (0: not touched yet)
STATE = 3  # the bits holding the state
PENDING = 4  # a goal-reaching node whose final step is not evaluated yet
MARK = 8  # scratch bit while the heap is rebuilt
HEURISTIC_SLACK = 1e-9  # the heuristic is (1 - this) x distance: consistent despite rounding
PROOF_MARGIN = 1e-9  # a best move is proven when it is this much below every unclosed bound
SEARCH_AHEAD = 1e-6  # the search goes this far past a proof, so that the states that follow
# along the best path are proven without re-keying the heap (see ``search``)
CLEARANCE_SLACK = 1e-5  # [m] planned configurations keep this much more than the radius
OBSTACLE_MARGIN = 0.15  # [m] soft margin around the obstacle surface
OBSTACLE_WEIGHT = 3.0  # cost factor added at the obstacle surface
MARGIN_WEIGHT = 30.0  # cost factor added inside the safety margin: the plan passes there only where it must
FINISH_ITERATIONS = 10  # damped-least-squares iterations of the final step onto the goal


@numba.njit(cache=True)
def factor_at(points, n, obstacles, radius, margin, limit_term):  # pragma: no cover
    """Cost factor of entering node ``n``: its limit term plus the soft-margin term of the nearest of the
    ``obstacles`` (K, 2), plus MARGIN_WEIGHT inside the safety ``margin`` [m]; inf where a link is closer
    to an obstacle than the radius plus the slack."""
    best = np.inf
    for o in range(obstacles.shape[0]):
        best = min(best, clearance_of_points(points[n], obstacles[o, 0], obstacles[o, 1]))
    surface = best - radius
    if surface < CLEARANCE_SLACK:
        return np.inf
    factor = limit_term[n] + OBSTACLE_WEIGHT * min(max(1.0 - surface / OBSTACLE_MARGIN, 0.0), 1.0)
    return factor + MARGIN_WEIGHT if surface < margin else factor


@numba.njit(cache=True)
def goal_nodes(cells, tolerance, gx, gy):  # pragma: no cover
    """The nodes from which one step may reach the goal (gx, gy), free or not (the search tells which
    are free when it comes to them), square by square, as indices into the padded grid. Only the
    nodes whose end-effector lies in the squares near the goal are tried (``cells``:
    ``planner._Geometry.cells``)."""
    size, origin, shape, starts, padded_nodes, end_effector, reach, most = cells
    r = most + tolerance + 1e-9  # no node farther than this reaches the goal
    i0, i1 = max(int(math.floor((gx - r - origin[0]) / size)), 0), int(math.floor((gx + r - origin[0]) / size))
    j0, j1 = max(int(math.floor((gy - r - origin[1]) / size)), 0), int(math.floor((gy + r - origin[1]) / size))
    found = np.empty(padded_nodes.shape[0], np.int64)
    count = 0
    for i in range(i0, min(i1, shape[0] - 1) + 1):
        for j in range(j0, min(j1, shape[1] - 1) + 1):
            cell = i * shape[1] + j
            for e in range(starts[cell], starts[cell + 1]):
                dx, dy = end_effector[e, 0] - gx, end_effector[e, 1] - gy
                if math.sqrt(dx * dx + dy * dy) <= reach[e] + tolerance:
                    found[count] = padded_nodes[e]
                    count += 1
    return found[:count].copy()


@numba.njit(cache=True)
def final_steps(theta, obstacles, radius, margin, finish):  # pragma: no cover
    """:func:`final_step` of each row of ``theta`` (m, 3): (step (m, 3), cost (m,))."""
    step, cost = np.empty_like(theta), np.empty(theta.shape[0])
    for n in range(theta.shape[0]):
        step[n, 0], step[n, 1], step[n, 2], cost[n] = final_step(
            theta[n, 0], theta[n, 1], theta[n, 2], obstacles, radius, margin, finish
        )
    return step, cost


@numba.njit(cache=True)
def final_step(t0, t1, t2, obstacles, radius, margin, finish):  # pragma: no cover
    """The final step from (t0, t1, t2) onto the goal and its cost: (s0, s1, s2, cost).

    ``finish``: (gx, gy, link lengths (3,), step bound, low (3,), high (3,), joint limits qlim (3, 2),
    near), as ``planner.Expert.finish_settings`` gives it. The step: damped least squares toward the
    goal (gx, gy), :func:`_dls_step`. Its cost: its length, times 1 + MARGIN_WEIGHT where it ends inside
    the safety ``margin`` of the nearest of the ``obstacles`` (K, 2); inf unless it ends ``near`` [m] of
    the goal, CLEARANCE_SLACK clear of the obstacles' ``radius``, inside the limits and the step bound
    (the task's own checks)."""
    gx, gy, lengths, bound, low, high, qlim, near = finish
    s0, s1, s2 = _dls_step(t0, t1, t2, gx, gy, lengths, bound * (1 - 1e-9), low, high, FINISH_ITERATIONS)
    q = np.empty(3)
    q[0], q[1], q[2] = t0 + s0, t1 + s1, t2 + s2
    p = joint_points(q, lengths)
    dx, dy = p[3, 0] - gx, p[3, 1] - gy
    nearest = np.inf
    for o in range(obstacles.shape[0]):
        nearest = min(nearest, clearance_of_points(p, obstacles[o, 0], obstacles[o, 1]))
    surface = nearest - radius
    ok = math.sqrt(dx * dx + dy * dy) <= near and surface >= CLEARANCE_SLACK
    ok = ok and abs(s0) <= bound and abs(s1) <= bound and abs(s2) <= bound
    for i in range(3):
        ok = ok and qlim[i, 0] <= q[i] <= qlim[i, 1]
    if not ok:
        return s0, s1, s2, np.inf
    length = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    return s0, s1, s2, length * (1.0 + MARGIN_WEIGHT if surface < margin else 1.0)


@numba.njit(cache=True, inline="always")
def _dls_step(t0, t1, t2, gx, gy, lengths, bound, low, high, iterations):  # pragma: no cover
    """A damped-least-squares step from (t0, t1, t2) toward (gx, gy), kept inside the box
    |step| <= bound and the limits [low, high].

    The same formula as ``nfarm.control.realtime._step_onto_goal`` (damping 0.01) but not the same
    arithmetic: the levers here are partial sums of the link vectors and the angles are summed in
    another order, so the two round differently; one shared kernel would change the expert's plans
    or the controller's (and DAgger's) numbers, so each keeps its own."""
    s0 = s1 = s2 = 0.0
    for _ in range(iterations):
        a1 = t0 + s0
        a2 = a1 + t1 + s1
        a3 = a2 + t2 + s2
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
        n0 = min(max(s0 + j0x * wx + j0y * wy, -bound), bound)
        n1 = min(max(s1 + j1x * wx + j1y * wy, -bound), bound)
        n2 = min(max(s2 + j2x * wx + j2y * wy, -bound), bound)
        n0 = min(max(t0 + n0, low[0]), high[0]) - t0
        n1 = min(max(t1 + n1, low[1]), high[1]) - t1
        n2 = min(max(t2 + n2, low[2]), high[2]) - t2
        if n0 == s0 and n1 == s1 and n2 == s2:
            break  # a fixed point: the iterations left would give the same step
        s0, s1, s2 = n0, n1, n2
    return s0, s1, s2


@numba.njit(cache=True)
def _sift_up(keys, nodes, e):  # pragma: no cover
    key, node = keys[e], nodes[e]
    while e > 0:
        parent = (e - 1) >> 1
        if keys[parent] <= key:
            break
        keys[e], nodes[e] = keys[parent], nodes[parent]
        e = parent
    keys[e], nodes[e] = key, node


@numba.njit(cache=True)
def _sift_down(keys, nodes, e, size):  # pragma: no cover
    key, node = keys[e], nodes[e]
    while True:
        child = 2 * e + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        keys[e], nodes[e] = keys[child], nodes[child]
        e = child
    keys[e], nodes[e] = key, node


@numba.njit(cache=True)
def push(keys, nodes, size, key, node):  # pragma: no cover
    """Push onto the binary heap (keys, nodes) of ``size`` entries, growing it when full;
    returns (keys, nodes, size)."""
    if size == keys.shape[0]:
        keys = np.concatenate((keys, np.empty_like(keys)))
        nodes = np.concatenate((nodes, np.empty_like(nodes)))
    keys[size], nodes[size] = key, node
    _sift_up(keys, nodes, size)
    return keys, nodes, size + 1


@numba.njit(cache=True)
def _pop(keys, nodes, size):  # pragma: no cover
    size -= 1
    if size > 0:
        keys[0], nodes[0] = keys[size], nodes[size]
        _sift_down(keys, nodes, 0, size)
    return size


@numba.njit(cache=True, inline="always")
def _indices(v, padded):  # pragma: no cover
    """(i, j, k): the indices of padded node ``v`` in the padded grid of shape ``padded``."""
    plane = padded[1] * padded[2]
    i = v // plane
    j = (v - i * plane) // padded[2]
    return i, j, v - i * plane - j * padded[2]


@numba.njit(cache=True, inline="always")
def _configuration(i, j, k, low, step):  # pragma: no cover
    """The joint angles of the node at padded indices (i, j, k), as ``planner.Grid.nodes`` holds them."""
    return low[0] + (i - 1) * step[0], low[1] + (j - 1) * step[1], low[2] + (k - 1) * step[2]


@numba.njit(cache=True, inline="always")
def _distance_to(t0, t1, t2, s):  # pragma: no cover
    """Joint-space distance from (t0, t1, t2) to the configuration ``s``, shortened by the slack."""
    d0, d1, d2 = t0 - s[0], t1 - s[1], t2 - s[2]
    return (1.0 - HEURISTIC_SLACK) * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@numba.njit(cache=True)
def _distance(v, s, low, step, padded):  # pragma: no cover
    """Joint-space distance from padded node ``v`` to the configuration ``s``, shortened by the slack."""
    i, j, k = _indices(v, padded)
    t0, t1, t2 = _configuration(i, j, k, low, step)
    return _distance_to(t0, t1, t2, s)


@numba.njit(cache=True)
def _source_cost(t0, t1, t2, n, points, obstacles, radius, margin, finish):  # pragma: no cover
    """The cost of goal node ``n`` at (t0, t1, t2) to the goal: 0 where its end-effector is already
    ``near`` enough, else its final step's (:func:`final_step`)."""
    gx, gy, near = finish[0], finish[1], finish[7]
    dx, dy = points[n, 3, 0] - gx, points[n, 3, 1] - gy
    if math.sqrt(dx * dx + dy * dy) <= near:
        return 0.0
    return final_step(t0, t1, t2, obstacles, radius, margin, finish)[3]


@numba.njit(cache=True)
def _rekey(dist, status, keys, nodes, size, s, low, step, padded):  # pragma: no cover
    """Rebuild the heap toward the state ``s``: one entry per open node (cost + distance) and
    per goal node still pending (distance alone); returns the new size."""
    kept = 0
    for e in range(size):
        code = nodes[e]
        if code < 0:
            v = -code - 1
            if not status[v] & PENDING:
                continue
            key = _distance(v, s, low, step, padded)
        else:
            v = code
            if (status[v] & STATE) != OPEN or status[v] & MARK:
                continue
            status[v] |= MARK
            key = dist[v] + _distance(v, s, low, step, padded)
        keys[kept], nodes[kept] = key, code
        kept += 1
    for e in range(kept):
        if nodes[e] >= 0:
            status[nodes[e]] &= ~MARK
    for e in range(kept // 2 - 1, -1, -1):
        _sift_down(keys, nodes, e, kept)
    return kept


@numba.njit(cache=True)
def _known_best(t, dist, factor, status, cand, cand_length, cand_legal):  # pragma: no cover
    """The best score of state ``t`` over its closed neighbour nodes (inf if none)."""
    best = np.inf
    for c in range(cand.shape[1]):
        u = cand[t, c]
        if cand_legal[t, c] and (status[u] & STATE) == CLOSED:
            best = min(best, cand_length[t, c] * np.float64(np.float32(factor[u])) + dist[u])
    return best


@numba.njit(cache=True)
def search(
    dist,
    factor,
    status,
    keys,
    nodes,
    size,
    ref,
    targets,
    cand,
    cand_base,
    cand_length,
    cand_legal,
    points,
    limit_term,
    obstacles,
    radius,
    margin,
    low,
    step,
    shape,
    padded,
    offsets,
    flat_offsets,
    lengths,
    finish,
):  # pragma: no cover
    """Search until the best moves of ``targets`` (m, 3) are proven.

    ``cand`` (m, 125) holds each state's neighbour nodes (padded flat indices, the 5 x 5 x 5
    block from padded index ``cand_base`` (m, 3)), ``cand_length`` the move lengths to them,
    ``cand_legal`` which are legal moves; ``obstacles`` (K, 2) are the world's obstacle
    centres. ``ref`` (3,) is the state the heap is keyed toward; it is updated in place. A
    state is proven without re-keying when its best is below the keys toward ``ref`` less the
    distance from ``ref`` (the triangle inequality); the search runs SEARCH_AHEAD past each
    proof, so that along the best path from ``ref`` every later state is proven that way.
    A pending goal node that tops the heap gets its final step evaluated (``finish``: see
    :func:`final_step`). Returns (keys, nodes, size): the heap, grown when it had to be.
    """
    for t in range(targets.shape[0]):
        s = targets[t]
        best = _known_best(t, dist, factor, status, cand, cand_length, cand_legal)
        if size == 0:
            continue  # every reachable node is closed
        moved = (1.0 - HEURISTIC_SLACK) * math.sqrt((s[0] - ref[0]) ** 2 + (s[1] - ref[1]) ** 2 + (s[2] - ref[2]) ** 2)
        if best + PROOF_MARGIN < keys[0] - moved - PROOF_MARGIN:
            continue  # proven already: keys toward ref bound keys toward s within the distance moved
        if not (s[0] == ref[0] and s[1] == ref[1] and s[2] == ref[2]):
            size = _rekey(dist, status, keys, nodes, size, s, low, step, padded)
            ref[:] = s
        while size > 0 and keys[0] <= best + SEARCH_AHEAD:
            code = nodes[0]
            size = _pop(keys, nodes, size)
            if code < 0:  # a goal node's entry under its lower bound
                v = -code - 1
                if not status[v] & PENDING:
                    continue
                status[v] &= ~PENDING
                i, j, k = _indices(v, padded)
                n = ((i - 1) * shape[1] + j - 1) * shape[2] + k - 1  # its index in the grid
                if (status[v] & STATE) == 0:  # not touched yet
                    fv = factor_at(points, n, obstacles, radius, margin, limit_term)
                    if fv == np.inf:
                        status[v] = BLOCKED
                        continue
                    factor[v], dist[v], status[v] = fv, np.inf, OPEN
                elif (status[v] & STATE) != OPEN:
                    continue  # blocked
                t0, t1, t2 = _configuration(i, j, k, low, step)
                cost = _source_cost(t0, t1, t2, n, points, obstacles, radius, margin, finish)
                if cost < dist[v]:
                    dist[v] = cost
                    keys, nodes, size = push(keys, nodes, size, cost + _distance_to(t0, t1, t2, s), v)
                continue
            u = code
            if (status[u] & STATE) != OPEN:
                continue  # a stale entry
            status[u] = CLOSED
            ui, uj, uk = _indices(u, padded)
            di, dj, dk = ui - cand_base[t, 0], uj - cand_base[t, 1], uk - cand_base[t, 2]
            if 0 <= di < 5 and 0 <= dj < 5 and 0 <= dk < 5:
                c = (di * 5 + dj) * 5 + dk
                if cand_legal[t, c]:
                    best = min(best, cand_length[t, c] * np.float64(np.float32(factor[u])) + dist[u])
            g, f = dist[u], factor[u]
            x0 = low[0] + (ui - 1) * step[0] - s[0]
            x1 = low[1] + (uj - 1) * step[1] - s[1]
            x2 = low[2] + (uk - 1) * step[2] - s[2]
            for o in range(flat_offsets.shape[0]):
                v = u + flat_offsets[o]
                state = status[v] & STATE
                if state >= CLOSED:  # closed or blocked
                    continue
                candidate = g + lengths[o] * f  # the arm moves v -> u, entering u
                if state == 0:  # not touched yet: beyond the grid, blocked or free
                    vi, vj, vk = ui - 1 + offsets[o, 0], uj - 1 + offsets[o, 1], uk - 1 + offsets[o, 2]
                    if not (0 <= vi < shape[0] and 0 <= vj < shape[1] and 0 <= vk < shape[2]):
                        status[v] = BLOCKED
                        continue
                    fv = factor_at(points, (vi * shape[1] + vj) * shape[2] + vk, obstacles, radius, margin, limit_term)
                    if fv == np.inf:
                        status[v] |= BLOCKED  # a pending goal node stays pending: its entry is dropped
                        continue
                    factor[v] = fv
                    status[v] |= OPEN
                elif candidate >= dist[v]:
                    continue
                dist[v] = candidate
                d0 = x0 + offsets[o, 0] * step[0]
                d1 = x1 + offsets[o, 1] * step[1]
                d2 = x2 + offsets[o, 2] * step[2]
                h = (1.0 - HEURISTIC_SLACK) * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                keys, nodes, size = push(keys, nodes, size, candidate + h, v)
    return keys, nodes, size
