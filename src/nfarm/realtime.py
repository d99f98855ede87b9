"""The real-time path: the whole controller, heuristics included, as compiled kernels.

One numba kernel per decision does normalise -> fuzzify -> hidden layer(s) -> output
memberships -> defuzzify (centroid or local) -> clip, then the safety layers of
:mod:`nfarm.heuristics`, with the same arithmetic as the NumPy reference
(``NeuroFuzzyController.numpy_act`` with :func:`nfarm.heuristics.guard`) and the
PyTorch module. A fuzzified input has at most two non-zero memberships per
variable, so the hidden layer sums 14 weight columns instead of 105.
Batches from ``PARALLEL_ROWS`` rows up are spread over the cores (``prange``).
Kernels are cached on disk (``cache=True``): only the very first run compiles. The
heuristics' constants travel in the parameter vector, not as globals, so that a cached kernel
never keeps a constant that has since changed (numba's cache freezes the globals it read).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from nfarm.heuristics import constants
from nfarm.task import KELLY1996, Task

PARALLEL_ROWS = 16384  # batches at least this large run on all cores (smaller ones lose more to threading)
TUNING = (
    "COLLISION_MARGIN",
    "LIMIT_MARGIN",
    "DAMPING",
    "REPULSION_GAIN",
    "REPULSION_RANGE",
    "GRADIENT_STEP",
    "ONTO_GOAL_DAMPING",
    "APPROACH_RADIUS",
    "APPROACH_ITERATIONS",
    "APPROACH_GAIN",
    "SLIDE_ITERATIONS",
    "SLIDE_CLEARANCE",
    "REVERSAL",
)
"""The constants of nfarm.heuristics and nfarm.reactive the kernels use, in the parameter vector's
order (then heuristics.SHORTER, to the end); the kernels index them by these positions."""
(
    COLLISION_MARGIN,
    LIMIT_MARGIN,
    DAMPING,
    REPULSION_GAIN,
    REPULSION_RANGE,
    GRADIENT_STEP,
    ONTO_GOAL_DAMPING,
    APPROACH_RADIUS,
    APPROACH_ITERATIONS,
    APPROACH_GAIN,
    SLIDE_ITERATIONS,
    SLIDE_CLEARANCE,
    REVERSAL,
) = range(len(TUNING))
SHORTER = len(TUNING)


@dataclass(frozen=True)
class CompiledController:
    """One controller packed for the kernels (:func:`compile_controller`): every number in one
    float64 vector, the sizes and switches in an int64 vector, so a call passes three arrays."""

    params: np.ndarray
    """in_low (7), in_span (7), in_centres (7 S), w1t (n_in H), b1 (H), wht (L-1 H H), bh (L-1 H),
    w2t (H n_out), b2 (n_out), out_centres (3 S), out_low (3), out_span (3), link lengths (3),
    qlim (6), radius, max step, the heuristics' constants (``TUNING``, then ``SHORTER``)."""
    layout: np.ndarray
    """n_sets S (0: the plain network), hidden H (all members'), local defuzzifier, one switch per
    heuristic (oscillation, limits, collisions, approach, slide), the committee's members, then
    the hidden layers L."""

    def act(
        self, obs: np.ndarray, *, guarded: bool = True, all_cores: bool = False, reactive: bool = False
    ) -> np.ndarray:
        """(n, 7) checked observations -> (n, 3) delta theta, float64; ``all_cores`` spreads even a
        small batch over the cores (numba's threads: not for a process that forks workers that act);
        ``reactive`` puts the reactive step in the network's place (escape's last driver)."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        out = np.empty((len(obs), 3))
        kernel = _act_parallel if all_cores or len(obs) >= PARALLEL_ROWS else _act_serial
        kernel(obs, self.params, self.layout, guarded, reactive, out)
        return out


def compile_controller(
    in_centres: np.ndarray,
    out_centres: np.ndarray,
    weights: tuple[np.ndarray, ...],
    *,
    defuzzifier: str,
    heuristics: tuple[str, ...],
    task: Task = KELLY1996,
) -> CompiledController:
    """Pack a controller's set centres (7, S) and (3, S) (S = 0: the plain network) and weights
    (w1 (H, n_in), b1, w2 (n_out, H), b2, wh (L-1, H, H), bh (L-1, H); a committee's
    block-diagonal) for the kernels."""
    from nfarm.fuzzy import input_normalizer, output_normalizer

    w1, b1, w2, b2, wh, bh = (np.asarray(w, dtype=np.float64) for w in weights)
    tuning = constants()  # as they are now: the kernels read them from params, never from a cache
    inputs, outputs = input_normalizer(task), output_normalizer(task)
    parts = (
        inputs.low,
        inputs.high - inputs.low,
        in_centres,
        w1.T,
        b1,
        np.swapaxes(wh, 1, 2),  # each later layer (inputs, outputs), as w1.T
        bh,
        w2.T,
        b2,
        out_centres,
        outputs.low,
        outputs.high - outputs.low,
        task.link_lengths,
        task.qlim,
        [task.obstacle_radius, task.max_step],
        [tuning[name] for name in TUNING],
        tuning["SHORTER"],
    )
    params = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts])
    n_sets = np.asarray(in_centres).reshape(7, -1).shape[1]
    layout = np.array(
        [
            n_sets,
            len(b1),
            defuzzifier == "local",
            "oscillation" in heuristics,
            "limits" in heuristics,
            "collisions" in heuristics,
            "approach" in heuristics,
            "slide" in heuristics,
            len(b2) // (3 * max(n_sets, 1)),
            len(wh) + 1,
        ],
        dtype=np.int64,
    )
    return CompiledController(params, layout)


@numba.njit(cache=True)
def _unpack(params, layout):  # pragma: no cover
    """Views into ``params``: (net, world), as the kernels below take them."""
    n_sets, hidden, members, deep = layout[0], layout[1], layout[8], layout[9] - 1
    n_in, n_out = 7 * max(n_sets, 1), 3 * max(n_sets, 1) * members
    sizes = [0, 7, 7, 7 * n_sets, n_in * hidden, hidden, deep * hidden * hidden, deep * hidden]
    at = np.cumsum(np.array(sizes + [hidden * n_out, n_out, 3 * n_sets, 3, 3, 3, 6]))
    net = (
        params[at[0] : at[1]],
        params[at[1] : at[2]],
        params[at[2] : at[3]].reshape(7, n_sets),
        params[at[3] : at[4]].reshape(n_in, hidden),
        params[at[4] : at[5]],
        params[at[5] : at[6]].reshape(deep, hidden, hidden),
        params[at[6] : at[7]].reshape(deep, hidden),
        params[at[7] : at[8]].reshape(hidden, n_out),
        params[at[8] : at[9]],
        params[at[9] : at[10]].reshape(3, n_sets),
        params[at[10] : at[11]],
        params[at[11] : at[12]],
    )
    world = (
        params[at[12] : at[13]],
        params[at[13] : at[14]].reshape(3, 2),
        params[at[14]],
        params[at[14] + 1],
        params[at[14] + 2 :],  # the heuristics' constants
    )
    return net, world


# -- the network ---------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _sigmoid(x):  # pragma: no cover
    return 1.0 / (1.0 + math.exp(-x))


@numba.njit(cache=True)
def _network(obs, net, local, max_step, out):  # pragma: no cover
    """One observation (7,) -> the network's clipped command, written into out (3,)."""
    in_low, in_span, in_centres, w1t, b1, wht, bh, w2t, b2, out_centres, out_low, out_span = net
    n_sets = in_centres.shape[1]
    hidden = b1.copy()
    for d in range(7):
        u = min(max((obs[d] - in_low[d]) / in_span[d], 0.0), 1.0)
        if n_sets == 0:
            for h in range(hidden.shape[0]):
                hidden[h] += w1t[d, h] * u
            continue
        c = in_centres[d]
        x = min(max(u, c[0]), c[n_sets - 1])
        j = 0  # the set whose centre is the last at or below x, at most the second-last
        while j < n_sets - 2 and c[j + 1] <= x:
            j += 1
        fall = (c[j + 1] - x) / (c[j + 1] - c[j])  # membership of set j
        rise = (x - c[j]) / (c[j + 1] - c[j])  # membership of set j + 1
        fall = min(max(fall, 0.0), 1.0)
        rise = min(max(rise, 0.0), 1.0)
        row_a, row_b = w1t[d * n_sets + j], w1t[d * n_sets + j + 1]
        for h in range(hidden.shape[0]):
            hidden[h] += row_a[h] * fall + row_b[h] * rise
    for h in range(hidden.shape[0]):
        hidden[h] = _sigmoid(hidden[h])
    per_member = 3 * max(n_sets, 1)  # output memberships of one rule base
    members = b2.shape[0] // per_member
    width = hidden.shape[0] // members
    for layer in range(wht.shape[0]):  # the later hidden layers, each member's block alone
        below = hidden
        hidden = bh[layer].copy()
        for m in range(members):
            first = m * width
            for k in range(first, first + width):
                row, value = wht[layer, k, first : first + width], below[k]
                for h in range(width):
                    hidden[first + h] += row[h] * value
        for h in range(hidden.shape[0]):
            hidden[h] = _sigmoid(hidden[h])
    mu = np.zeros(per_member)
    for m in range(members):  # a committee's rule bases, their memberships averaged
        part = b2[m * per_member : (m + 1) * per_member].copy()
        for h in range(m * width, (m + 1) * width):
            row, value = w2t[h, m * per_member : (m + 1) * per_member], hidden[h]
            for k in range(per_member):
                part[k] += row[k] * value
        for k in range(per_member):
            mu[k] += _sigmoid(part[k]) / members
    for joint in range(3):
        if n_sets == 0:
            u = mu[joint]
        else:
            c = out_centres[joint]
            m = mu[joint * n_sets : (joint + 1) * n_sets]
            first, last = 0, n_sets - 1
            if local:
                peak = 0
                for k in range(1, n_sets):
                    if m[k] > m[peak]:
                        peak = k
                first, last = max(peak - 1, 0), min(peak + 1, n_sets - 1)
            total = weighted = 0.0
            for k in range(first, last + 1):
                total += m[k]
                weighted += m[k] * c[k]
            u = weighted / total if total > 0 else 0.5
        out[joint] = min(max(out_low[joint] + u * out_span[joint], -max_step), max_step)


# -- the arm and the world (task.py, scalar) ------------------------------------


@numba.njit(cache=True)
def _points(theta, lengths):  # pragma: no cover
    """Joint positions p0..p3 (p3 the end-effector) of one configuration: (4, 2)."""
    p = np.zeros((4, 2))
    angle = 0.0
    for i in range(3):
        angle += theta[i]
        p[i + 1, 0] = p[i, 0] + math.cos(angle) * lengths[i]
        p[i + 1, 1] = p[i, 1] + math.sin(angle) * lengths[i]
    return p


@numba.njit(cache=True)
def _clearance(theta, ox, oy, lengths):  # pragma: no cover
    p = _points(theta, lengths)
    best = np.inf
    for s in range(3):
        abx, aby = p[s + 1, 0] - p[s, 0], p[s + 1, 1] - p[s, 1]
        apx, apy = ox - p[s, 0], oy - p[s, 1]
        length2 = abx * abx + aby * aby
        t = min(max((apx * abx + apy * aby) / (length2 if length2 > 0 else 1.0), 0.0), 1.0)
        dx, dy = ox - (p[s, 0] + t * abx), oy - (p[s, 1] + t * aby)
        best = min(best, math.sqrt(dx * dx + dy * dy))
    return best


@numba.njit(cache=True)
def _safe(theta, step, ox, oy, world):  # pragma: no cover
    lengths, _, radius, _, tuning = world
    return _clearance(theta + step, ox, oy, lengths) >= radius + tuning[COLLISION_MARGIN]


@numba.njit(cache=True)
def _within_limits(theta, step, qlim, margin):  # pragma: no cover
    out = np.empty(3)
    for i in range(3):
        low, high = qlim[i, 0] + margin, qlim[i, 1] - margin
        out[i] = min(max(theta[i] + step[i], min(low, theta[i])), max(high, theta[i])) - theta[i]
    return out


@numba.njit(cache=True)
def _damped_step(p, gx, gy, damping):  # pragma: no cover
    """J^T (J J^T + damping^2 I)^-1 (goal - e) for joint positions p (4, 2): reactive.toward_goal."""
    ex, ey = p[3, 0], p[3, 1]
    jx, jy = np.empty(3), np.empty(3)  # Jacobian rows: d ex / d theta, d ey / d theta
    for i in range(3):
        jx[i], jy[i] = -(ey - p[i, 1]), ex - p[i, 0]
    a = jx[0] * jx[0] + jx[1] * jx[1] + jx[2] * jx[2] + damping**2
    b = jx[0] * jy[0] + jx[1] * jy[1] + jx[2] * jy[2]
    d = jy[0] * jy[0] + jy[1] * jy[1] + jy[2] * jy[2] + damping**2
    rx, ry = gx - ex, gy - ey
    det = a * d - b * b
    wx, wy = (d * rx - b * ry) / det, (a * ry - b * rx) / det
    step = np.empty(3)
    for i in range(3):
        step[i] = jx[i] * wx + jy[i] * wy
    return step


@numba.njit(cache=True)
def _reactive_step(theta, ox, oy, gx, gy, world):  # pragma: no cover
    """reactive.reactive_step(repel=True) for one configuration."""
    lengths, qlim, radius, max_step, tuning = world
    p = _points(theta, lengths)
    step = _damped_step(p, gx, gy, tuning[DAMPING])
    for link in range(3):
        abx, aby = p[link + 1, 0] - p[link, 0], p[link + 1, 1] - p[link, 1]
        t = ((ox - p[link, 0]) * abx + (oy - p[link, 1]) * aby) / (abx * abx + aby * aby)
        t = min(max(t, 0.0), 1.0)
        nx, ny = p[link, 0] + t * abx, p[link, 1] + t * aby
        awx, awy = nx - ox, ny - oy
        distance = math.sqrt(awx * awx + awy * awy)
        surface = max(distance - radius, 1e-3)
        reach = tuning[REPULSION_RANGE]
        gain = tuning[REPULSION_GAIN] * (1 / surface - 1 / reach) if surface < reach else 0.0
        scale = max(distance, 1e-9)
        dirx, diry = awx / scale, awy / scale
        for joint in range(link + 1):
            lx, ly = nx - p[joint, 0], ny - p[joint, 1]
            step[joint] += gain * (-ly * dirx + lx * diry)
    largest = max(abs(step[0]), abs(step[1]), abs(step[2]))
    shrink = min(1.0, max_step / max(largest, 1e-12))
    out = np.empty(3)
    for i in range(3):
        out[i] = min(max(theta[i] + step[i] * shrink, qlim[i, 0]), qlim[i, 1]) - theta[i]
    return out


@numba.njit(cache=True)
def _clearance_gradient(theta, ox, oy, world):  # pragma: no cover
    lengths, delta = world[0], world[4][GRADIENT_STEP]
    base = _clearance(theta, ox, oy, lengths)
    grad = np.empty(3)
    for i in range(3):
        moved = theta.copy()
        moved[i] += delta
        grad[i] = (_clearance(moved, ox, oy, lengths) - base) / delta
    return grad


@numba.njit(cache=True)
def _away_from_obstacle(theta, ox, oy, world):  # pragma: no cover
    max_step = world[3]
    grad = _clearance_gradient(theta, ox, oy, world)
    largest = max(max(abs(grad[0]), abs(grad[1])), abs(grad[2]))
    return max_step * grad / max(largest, 1e-12)


@numba.njit(cache=True)
def _step_onto_goal(theta, gx, gy, iterations, world):  # pragma: no cover
    """reactive.step_onto_goal for one configuration."""
    lengths, qlim, _, max_step, tuning = world
    step = np.zeros(3)
    for _ in range(iterations):
        pull = _damped_step(_points(theta + step, lengths), gx, gy, tuning[ONTO_GOAL_DAMPING])
        for i in range(3):
            moved = min(max(step[i] + pull[i], -max_step), max_step)
            low, high = qlim[i, 0] + tuning[LIMIT_MARGIN], qlim[i, 1] - tuning[LIMIT_MARGIN]
            step[i] = min(max(theta[i] + moved, low), high) - theta[i]
    return step


@numba.njit(cache=True)
def _approach(theta, step, e, ox, oy, gx, gy, world):  # pragma: no cover
    lengths, tuning = world[0], world[4]
    distance = math.sqrt((e[0] - gx) ** 2 + (e[1] - gy) ** 2)
    if distance >= tuning[APPROACH_RADIUS]:
        return step
    direct = _step_onto_goal(theta, gx, gy, int(tuning[APPROACH_ITERATIONS]), world)
    e2 = _points(theta + direct, lengths)[3]
    after = math.sqrt((e2[0] - gx) ** 2 + (e2[1] - gy) ** 2)
    if after < distance - tuning[APPROACH_GAIN] and _safe(theta, direct, ox, oy, world):
        return direct
    return step


@numba.njit(cache=True)
def _slide(theta, step, ox, oy, gx, gy, world, limits):  # pragma: no cover
    lengths, qlim, radius, max_step, tuning = world
    if _safe(theta, step, ox, oy, world):
        return step
    goalward = _step_onto_goal(theta, gx, gy, int(tuning[SLIDE_ITERATIONS]), world)
    normal = _clearance_gradient(theta, ox, oy, world)
    scale = max(normal[0] * normal[0] + normal[1] * normal[1] + normal[2] * normal[2], 1e-12)
    into = min(goalward[0] * normal[0] + goalward[1] * normal[1] + goalward[2] * normal[2], 0.0)
    margin = tuning[COLLISION_MARGIN] + tuning[SLIDE_CLEARANCE]
    deficit = max(radius + margin - _clearance(theta, ox, oy, lengths), 0.0)
    slide = np.empty(3)
    for i in range(3):
        unit = normal[i] / scale
        slide[i] = goalward[i] - into * unit + deficit * unit
    largest = max(max(abs(slide[0]), abs(slide[1])), abs(slide[2]))
    slide = slide * min(1.0, max_step / max(largest, 1e-12))
    if limits:
        slide = _within_limits(theta, slide, qlim, tuning[LIMIT_MARGIN])
    return slide if _safe(theta, slide, ox, oy, world) else step


# -- one guarded decision, and batches of them ----------------------------------


@numba.njit(cache=True)
def _decide(obs, net, local, world, flags, reactive, out):  # pragma: no cover
    """heuristics.guard(network, obs) for one observation (7,), written into out (3,); with
    ``reactive``, the reactive step in the network's place: heuristics.guard(PotentialField().act, obs)."""
    lengths, qlim, _, max_step, tuning = world
    oscillation, limits, collisions, approach, slide = flags
    if not reactive:
        _network(obs, net, local, max_step, out)
        if not (oscillation or limits or collisions or approach or slide):
            return
    theta = obs[:3].copy()
    e = _points(theta, lengths)[3]
    ox, oy, gx, gy = obs[3] + e[0], obs[4] + e[1], obs[5] + e[0], obs[6] + e[1]
    if reactive:
        out[:] = _reactive_step(theta, ox, oy, gx, gy, world)
        oscillation = False  # its way out of a reversal is this very step
    step = out.copy()
    if oscillation:
        moved = theta + step
        e2 = _points(moved, lengths)[3]
        after_obs = np.array([moved[0], moved[1], moved[2], ox - e2[0], oy - e2[1], gx - e2[0], gy - e2[1]])
        after = np.empty(3)
        _network(after_obs, net, local, max_step, after)
        dot = step[0] * after[0] + step[1] * after[1] + step[2] * after[2]
        norms = math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2) * math.sqrt(
            after[0] ** 2 + after[1] ** 2 + after[2] ** 2
        )
        if dot < tuning[REVERSAL] * max(norms, 1e-12):
            step = _reactive_step(theta, ox, oy, gx, gy, world)
    if limits:
        step = _within_limits(theta, step, qlim, tuning[LIMIT_MARGIN])
    if approach:
        step = _approach(theta, step, e, ox, oy, gx, gy, world)
    if slide:
        step = _slide(theta, step, ox, oy, gx, gy, world, limits)
    if collisions and not _safe(theta, step, ox, oy, world):
        for fraction in tuning[SHORTER:]:
            trial = step * fraction
            if _safe(theta, trial, ox, oy, world):
                out[:] = trial
                return
        away = _away_from_obstacle(theta, ox, oy, world)
        if limits:
            away = _within_limits(theta, away, qlim, tuning[LIMIT_MARGIN])
        step = away if _safe(theta, away, ox, oy, world) else np.zeros(3)
    out[:] = step


@numba.njit(cache=True)
def _flags(layout, guarded):  # pragma: no cover
    """Which heuristics run: (oscillation, limits, collisions, approach, slide)."""
    on = layout[3:8] != 0
    return (guarded and on[0], guarded and on[1], guarded and on[2], guarded and on[3], guarded and on[4])


@numba.njit(cache=True)
def _act_serial(obs, params, layout, guarded, reactive, out):  # pragma: no cover
    net, world = _unpack(params, layout)
    flags = _flags(layout, guarded)
    for n in range(obs.shape[0]):
        _decide(obs[n], net, layout[2] != 0, world, flags, reactive, out[n])


@numba.njit(cache=True, parallel=True)
def _act_parallel(obs, params, layout, guarded, reactive, out):  # pragma: no cover
    net, world = _unpack(params, layout)
    flags = _flags(layout, guarded)
    for n in numba.prange(obs.shape[0]):
        _decide(obs[n], net, layout[2] != 0, world, flags, reactive, out[n])
