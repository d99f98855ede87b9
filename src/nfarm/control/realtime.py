"""The real-time path: the whole controller, heuristics and escape's memory included, as compiled kernels.

A decision is normalise -> fuzzify -> hidden layer(s) -> output memberships -> defuzzify (centroid
or local) -> clip, then the safety layers of :mod:`nfarm.control.heuristics`. The layers' row
kernels here (:func:`_guard` and what it calls) are the one copy of their formulas: NumPy's
:func:`nfarm.control.heuristics.guard` runs them on any policy's commands (:func:`guard_rows`), and
the torch graph (:mod:`nfarm.control.export_graph`) is their traced counterpart. The network has the
same arithmetic as the NumPy reference (``NeuroFuzzyController.numpy_act``) and the PyTorch module,
except that the rule bases run in float32 (their commands agree to float32 rounding). A fuzzified
input has at most two non-zero memberships per variable, so the first hidden layer sums 14 weight
rows instead of 105; a committee's later layers are its members' blocks, and a row whose driver is
one rule base alone (escape) runs that one only. A call is one numba kernel, row by row, escape's
memory included. A committee shares its rule bases out between the cores at any batch size
(:func:`_act_split`: each core keeps its own rule bases' weights in its cache); a single rule base
spreads batches from ``PARALLEL_ROWS`` rows up over the cores (``prange``); forked workers run on
one core (:func:`nfarm.running.parallel.in_worker`).
(Float32 matrix products through NumPy's BLAS were measured in their place and were not faster on
the 2-core machine: docs/performance.md.) Kernels are cached on disk (``cache=True``): only the very
first run compiles. Their point-to-segment distance is :mod:`nfarm.world.geometry_kernels`' (shared
with the planner's), whose edits their cache does not see (see there). The safety layers' settings
(:class:`nfarm.control.reactive.LayerSettings`) travel as an argument, a record with a field per
setting read by name (:func:`layer_record`), not as globals, so that a cached kernel never keeps a
setting that has since changed (numba's cache freezes the globals it read) and no list of positions
restates the fields. The sensor filter (:class:`nfarm.world.noise.SensorFilter`) has its kernels here too, on
the same geometry, its constants in a vector of their own (:func:`filter_settings`); behind a
controller, filter and controller are one call (:meth:`CompiledController.act_filtered`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numba
import numpy as np

from nfarm.control import reactive
from nfarm.control.heuristics import check_memory
from nfarm.running.parallel import in_worker
from nfarm.world.geometry_kernels import clearance, joint_points, nearest_on_segment
from nfarm.world.task import KELLY1996, Task

PARALLEL_ROWS = 16384  # batches at least this large run on all cores (smaller ones lose more to threading)
PARALLEL_PARTS = 64  # runs of tiles _act_parallel spreads over the cores, each unpacking the controller once
SPLIT_BLOCK = 256  # rows _act_split takes at a time: a block's output memberships stay in cache beside the weights
TILE = 4  # rows the kernels take through the rule bases together, each weight read once for all
REACTIVE = -1
"""A row's driver in the kernels: 0 the controller (a committee's average), k > 0 its k-th rule base
alone, REACTIVE the reactive step; escape's memory numbers them 0, 1..members, members + 1."""
EXACT_DIVISION = {"nnan", "ninf", "nsz", "contract", "reassoc", "afn"}
"""fastmath's flags but ``arcp``: a division stays a division, not a reciprocal's estimate."""


@dataclass(frozen=True)
class CompiledController:
    """One controller packed for the kernels (:func:`compile_controller`): the rule bases' weights
    in one float32 vector, the other numbers in one float64 vector, the layers' settings in a
    record, the sizes and switches in an int64 vector, so a call passes four arrays."""

    params: np.ndarray
    """in_low (7), in_span (7), in_centres (7 S), out_centres (3 S), out_low (3), out_span (3),
    link lengths (3), qlim (6), radius, max step."""
    layers: np.ndarray
    """The layers' settings, :func:`layer_record`: the controller's margin in ``margin``."""
    weights: np.ndarray
    """float32: w1t (n_in, H), b1 (H), wh (L-1, M, W, W), bh (L-1, H), w2 (M, P, W), b2 (M P), with
    M rule bases of W hidden nodes (H = M W) and P output memberships each; each member's blocks
    of the later layers as (outputs, inputs)."""
    layout: np.ndarray
    """n_sets S (0: the plain network), hidden H (all members'), local defuzzifier, one switch per
    heuristic (oscillation, limits, collisions, approach, slide), the committee's members M, then
    the hidden layers L."""

    def blocks(self) -> tuple[np.ndarray, ...]:
        """The float32 weights as arrays (views): w1t, b1, wh, bh, w2, b2 (see ``weights``)."""
        return _unpack_weights(self.weights, self.layout)

    @property
    def drivers(self) -> int:
        """escape's drivers: the controller, each rule base of a committee alone, the reactive step."""
        members = int(self.layout[8])
        return members + 2 if members > 1 else 2

    def act(
        self, obs: np.ndarray, *, guarded: bool = True, all_cores: bool = False, reactive: bool = False
    ) -> np.ndarray:
        """(n, 7) checked observations -> (n, 3) delta theta, float64; ``all_cores`` spreads even a
        small batch over the cores (numba's threads: not for a process that forks workers that act);
        ``reactive`` puts the reactive step in the network's place (escape's last driver)."""
        which = np.full(len(obs), REACTIVE) if reactive else np.zeros(len(obs), np.int64)
        return self._act(obs, which, guarded, all_cores)

    def act_with_memory(
        self, obs: np.ndarray, memory: np.ndarray, *, all_cores: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """heuristics.drive over this controller's drivers: each run's decision by its driver, and
        escape's memory after it; obs (n, 7) checked, memory (n, 3)."""
        after = np.array(memory, dtype=np.float64, order="C")
        which = np.empty(len(obs), np.int64)
        if after.shape != (len(obs), 3) or not _remember(obs, after, self.layers, self.layout, which):
            check_memory(after, len(obs), self.drivers)  # says what is wrong
        return self._act(obs, which, True, all_cores), after

    def act_filtered(
        self, obs: np.ndarray, memory: np.ndarray, settings: np.ndarray, *, escape: bool
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """noise.SensorFilter over this controller: its ``act_with_memory`` of obs (n, 7) checked and
        memory (n, noise.FILTER_COLUMNS + m) float64, the filter's (``settings``:
        :func:`filter_settings`) then the controller's (escape's where ``escape``); None where the
        memory is not such (the filter's own path says what is wrong)."""
        obs, memory = np.ascontiguousarray(obs), np.ascontiguousarray(memory)
        filtered, which, after = np.empty((len(obs), 7)), np.zeros(len(obs), np.int64), np.empty(memory.shape)
        if not _filter_front(obs, memory, settings, escape, self.layers, self.layout, filtered, which, after):
            return None
        command, action = np.empty((len(obs), 3)), np.empty((len(obs), 3))
        self._run(filtered, which, True, False, command)
        _filter_settle(after, command, settings, action)
        return action, after

    def _act(self, obs: np.ndarray, which: np.ndarray, guarded: bool, all_cores: bool) -> np.ndarray:
        out = np.empty((len(obs), 3))
        self._run(np.ascontiguousarray(obs, dtype=np.float64), which, guarded, all_cores, out)
        return out

    def _run(self, obs: np.ndarray, which: np.ndarray, guarded: bool, all_cores: bool, out: np.ndarray) -> None:
        """The decisions into ``out`` by this call's kernel (:meth:`_kernel`), its arguments by
        position: numba's dispatch of a keyword argument costs microseconds at batch 1."""
        kernel, extra = self._kernel(len(obs), all_cores)
        kernel(obs, which, self.params, self.layers, self.weights, self.layout, guarded, out, *extra)

    def _kernel(self, rows: int, all_cores: bool) -> tuple[Callable[..., None], tuple[int, ...]]:
        """The kernel for a call of ``rows`` rows and its arguments after ``out``. A committee shares
        its rule bases out between the cores at any batch size (:func:`_act_split`), another
        controller spreads large batches (``all_cores``: any) tile by tile; in a forked worker
        everything runs on one core (GNU OpenMP, numba's threads here, does not survive a fork, and
        the workers fill the cores), and with ``numba.set_num_threads(1)`` (``NUMBA_NUM_THREADS=1``)
        everywhere: the shared-out call waits for every core, a busy one included
        (docs/performance.md)."""
        shares = self.shares()
        if shares > 1:
            return _act_split, (shares,)
        if in_worker() or not (all_cores or rows >= PARALLEL_ROWS):
            return _act_serial, ()
        return _act_parallel, ()

    def shares(self) -> int:
        """How many cores a call shares this controller's rule bases out between (:func:`_act_split`):
        a committee's members or numba's threads, whichever are fewer; 1 for a single rule base, with
        one thread or in a forked worker."""
        if in_worker():
            return 1
        return min(int(self.layout[8]), numba.get_num_threads())


def compile_controller(
    in_centres: np.ndarray,
    out_centres: np.ndarray,
    weights: tuple[np.ndarray, ...],
    *,
    defuzzifier: str,
    heuristics: tuple[str, ...],
    margin: float = reactive.LAYER_SETTINGS.margin,
    task: Task = KELLY1996,
) -> CompiledController:
    """Pack a controller's set centres (7, S) and (3, S) (S = 0: the plain network) and weights
    (w1 (H, n_in), b1, w2 (M P, H), b2, wh (L-1, H, H), bh (L-1, H); a committee of M rule bases
    block-diagonal) and its safety margin [m] for the kernels."""
    w1, b1, w2, b2, wh, bh = (np.asarray(w, dtype=np.float64) for w in weights)
    n_sets = np.asarray(in_centres).reshape(7, -1).shape[1]
    members = len(b2) // (3 * max(n_sets, 1))
    net = _member_blocks(w1, b1, w2, b2, wh, bh, members)
    params = _pack_params(in_centres, out_centres, task)
    packed = np.concatenate([np.asarray(w, dtype=np.float32).reshape(-1) for w in net])
    flags = (defuzzifier == "local", *(name in heuristics for name in _LAYOUT_HEURISTICS))
    layout = np.array([n_sets, len(b1), *flags, members, len(wh) + 1], dtype=np.int64)
    return CompiledController(params, layer_record(margin), packed, layout)


_LAYOUT_HEURISTICS = ("oscillation", "limits", "collisions", "approach", "slide")
"""The heuristics whose on/off flags the layout holds, in its order."""


def _member_blocks(
    w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, wh: np.ndarray, bh: np.ndarray, members: int
) -> tuple:
    """The network's weights in the kernels' order, each block-diagonal layer cut into its ``members`` blocks."""
    width, per = len(b1) // members, len(b2) // members
    blocks = [slice(m * width, (m + 1) * width) for m in range(members)]
    outputs_of = [slice(m * per, (m + 1) * per) for m in range(members)]
    return (
        w1.T,
        b1,
        [[layer[b, b] for b in blocks] for layer in wh],
        bh,
        [w2[o, b] for o, b in zip(outputs_of, blocks, strict=True)],
        b2,
    )


def _pack_params(in_centres: np.ndarray, out_centres: np.ndarray, task: Task) -> np.ndarray:
    """The normalisers, set centres and task as one float64 vector (see :func:`_unpack`)."""
    from nfarm.control.fuzzy import input_normalizer, output_normalizer

    inputs, outputs = input_normalizer(task), output_normalizer(task)
    parts = (
        inputs.low,
        inputs.high - inputs.low,
        in_centres,
        out_centres,
        outputs.low,
        outputs.high - outputs.low,
        world_params(task),
    )
    return np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts])


def world_params(task: Task) -> np.ndarray:
    """The parameter vector's world part (:func:`_unpack_world`): link lengths (3), qlim (6), radius,
    max step."""
    parts = (task.link_lengths, task.qlim, [task.obstacle_radius, task.max_step])
    return np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts])


def layer_record(margin: float) -> np.ndarray:
    """The layers' settings as the kernels read them: a one-row record array with a float64 field
    per field of :class:`nfarm.control.reactive.LayerSettings`, by name (``shorter`` an array),
    ``margin`` in its place. The settings as they are now, never a cache's: the record's fields are
    part of a compiled kernel's signature, so a change to the settings' fields compiles anew. Made
    once per settings and margin, shared, so read-only."""
    return _layer_record(reactive.LAYER_SETTINGS, float(margin))


@functools.lru_cache(maxsize=64)
def _layer_record(settings: reactive.LayerSettings, margin: float) -> np.ndarray:
    values = asdict(replace(settings, margin=margin))
    record = np.zeros(1, dtype=[(name, np.float64, np.shape(value)) for name, value in values.items()])
    for name, value in values.items():
        record[0][name] = value
    record.flags.writeable = False  # shared by every caller
    return record


def guard_rows(
    obs: np.ndarray, command: np.ndarray, after: np.ndarray | None, task: Task, margin: float, names: tuple[str, ...]
) -> np.ndarray:
    """:func:`_guard` of each row: the stateless layers among ``names`` over ``command`` (n, 3) for
    obs (n, 7), ``after`` (n, 3) the policy's command one step later (None without oscillation), in
    ``task`` with ``margin`` [m]; (n, 3). heuristics.guard's layers."""
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    command = np.ascontiguousarray(command, dtype=np.float64)
    after = np.zeros_like(command) if after is None else np.ascontiguousarray(after, dtype=np.float64)
    out = np.empty((len(obs), 3))
    flags = tuple(name in names for name in _LAYOUT_HEURISTICS)
    _guard_rows(obs, command, after, world_params(task), layer_record(margin), flags, out)
    return out


@numba.njit(cache=True)
def _unpack(params, layers, layout):  # pragma: no cover
    """Views into ``params``: (net, world), as the kernels below take them."""
    n_sets = layout[0]
    at = np.cumsum(np.array([0, 7, 7, 7 * n_sets, 3 * n_sets, 3, 3]))
    net = (
        params[at[0] : at[1]],
        params[at[1] : at[2]],
        params[at[2] : at[3]].reshape(7, n_sets),
        params[at[3] : at[4]].reshape(3, n_sets),
        params[at[4] : at[5]],
        params[at[5] : at[6]],
    )
    return net, _unpack_world(params[at[6] :], layers)


@numba.njit(cache=True)
def _unpack_world(world, layers):  # pragma: no cover
    """Views into the world part of the parameters (:func:`world_params`) and the layers' settings
    (:func:`layer_record`): (lengths, qlim (3, 2), radius, max step, the settings' one-row record array, read as
    ``tuning[0].margin``: numba passes a record by reference, so a tuple holds its array), as the
    kernels below take them."""
    return world[0:3], world[3:9].reshape(3, 2), world[9], world[10], layers


@numba.njit(cache=True)
def _unpack_weights(weights, layout):  # pragma: no cover
    """Views into ``weights``: w1t, b1, wh, bh, w2, b2 (see ``CompiledController.weights``)."""
    n_sets, hidden, members, deep = layout[0], layout[1], layout[8], layout[9] - 1
    n_in, per, width = 7 * max(n_sets, 1), 3 * max(n_sets, 1), hidden // members
    sizes = [0, n_in * hidden, hidden, deep * members * width * width, deep * hidden, members * per * width]
    at = np.cumsum(np.array(sizes + [members * per]))
    return (
        weights[at[0] : at[1]].reshape(n_in, hidden),
        weights[at[1] : at[2]],
        weights[at[2] : at[3]].reshape(deep, members, width, width),
        weights[at[3] : at[4]].reshape(deep, hidden),
        weights[at[4] : at[5]].reshape(members, per, width),
        weights[at[5] : at[6]],
    )


# -- the network (float32) -------------------------------------------------------


@numba.njit(cache=True, fastmath=EXACT_DIVISION, error_model="numpy")
def _sigmoids(v, scale):  # pragma: no cover
    """v <- 1 / (1 + exp(-v)) in place, float32, in loops the compiler vectorises (numba's
    ``math.exp`` is a call per element): Cephes' expf, exp(x) = 2^n exp(r) with n = round(x / ln 2),
    |r| <= ln 2 / 2 and exp(r) a degree-7 polynomial (within 2 float32 ulps of the true value);
    2^n is built in ``scale`` (float32 scratch as long as v) from its exponent bits. n is a float64
    (``math.floor`` gives an integer, whose conversion to float64 these vectors do not have, so the
    loop stayed scalar), r and the polynomial float64 as they were, and the division runs without
    numba's check for zero (``error_model``), which kept it scalar too."""
    bits = scale[: v.shape[0]].view(np.int32)
    for h in range(v.shape[0]):
        x = min(max(-v[h], np.float32(-87.0)), np.float32(87.0))  # exp(87) is float32's largest power of e
        n = np.float64(np.floor(x * np.float32(1.44269504088896341) + np.float32(0.5)))
        r = x - n * np.float32(0.693359375) - n * np.float32(-2.12194440e-4)  # ln 2 in two parts
        p = np.float32(1.9875691500e-4)
        p = p * r + np.float32(1.3981999507e-3)
        p = p * r + np.float32(8.3334519073e-3)
        p = p * r + np.float32(4.1665795894e-2)
        p = p * r + np.float32(1.6666665459e-1)
        p = p * r + np.float32(5.0000001201e-1)
        v[h] = p * r * r + r + np.float32(1.0)
        bits[h] = (np.int32(n) + np.int32(127)) << np.int32(23)
    for h in range(v.shape[0]):
        v[h] = np.float32(1.0) / (np.float32(1.0) + v[h] * scale[h])


@numba.njit(cache=True)
def _fuzzify(obs, net, rows, values):  # pragma: no cover
    """The first layer's weight rows one observation (7,) takes and their memberships, into rows
    and values (14,): two per variable (one for the plain network); returns how many."""
    in_low, in_span, in_centres = net[0], net[1], net[2]
    n_sets, count = in_centres.shape[1], 0
    for d in range(7):
        u = min(max((obs[d] - in_low[d]) / in_span[d], 0.0), 1.0)
        if n_sets == 0:
            rows[count], values[count] = d, u
            count += 1
            continue
        c = in_centres[d]
        x = min(max(u, c[0]), c[n_sets - 1])
        j = 0  # the set whose centre is the last at or below x, at most the second-last
        while j < n_sets - 2 and c[j + 1] <= x:
            j += 1
        rows[count], rows[count + 1] = d * n_sets + j, d * n_sets + j + 1
        values[count] = min(max((c[j + 1] - x) / (c[j + 1] - c[j]), 0.0), 1.0)  # membership of set j
        values[count + 1] = min(max((x - c[j]) / (c[j + 1] - c[j]), 0.0), 1.0)  # of set j + 1
        count += 2
    return count


@numba.njit(cache=True, fastmath=True)
def _first_layer(rows, values, count, w1t, b1, first, out, scale):  # pragma: no cover
    """Hidden nodes first.. first + len(out) of the first layer of one fuzzified observation."""
    for h in range(out.shape[0]):
        out[h] = b1[first + h]
    for i in range(count):
        row, value = w1t[rows[i], first : first + out.shape[0]], values[i]
        for h in range(out.shape[0]):
            out[h] += row[h] * value
    _sigmoids(out, scale)


@numba.njit(cache=True, fastmath=True)
def _layer(w, b, below, out):  # pragma: no cover
    """out = below w^T + b for a tile's rows below (r, inputs), out (r, outputs) and one rule
    base's block w (outputs, inputs). A full tile reads each weight once for its TILE rows, four
    sums in one loop; a shorter tile takes each row through four outputs at a time, a loop of the
    same shape (four sums of five loads), which the compiler vectorises alike, so a row's sums are
    added in the same order alone or in a batch (``tests/test_realtime.py`` holds them equal)."""
    rows, inputs = below.shape
    if rows == TILE:
        for k in range(w.shape[0]):
            a0 = a1 = a2 = a3 = np.float32(0.0)
            for h in range(inputs):
                weight = w[k, h]
                a0 += weight * below[0, h]
                a1 += weight * below[1, h]
                a2 += weight * below[2, h]
                a3 += weight * below[3, h]
            out[0, k], out[1, k], out[2, k], out[3, k] = a0 + b[k], a1 + b[k], a2 + b[k], a3 + b[k]
        return
    last = w.shape[0] - 1
    for r in range(rows):
        for k in range(0, w.shape[0], 4):
            k1, k2, k3 = min(k + 1, last), min(k + 2, last), min(k + 3, last)  # past the end: the last again
            a0 = a1 = a2 = a3 = np.float32(0.0)
            for h in range(inputs):
                value = below[r, h]
                a0 += w[k, h] * value
                a1 += w[k1, h] * value
                a2 += w[k2, h] * value
                a3 += w[k3, h] * value
            out[r, k], out[r, k1], out[r, k2], out[r, k3] = a0 + b[k], a1 + b[k1], a2 + b[k2], a3 + b[k3]


@numba.njit(cache=True)
def _fuzzify_rows(obs, net):  # pragma: no cover
    """:func:`_fuzzify` of every row of obs (n, 7): rows, values (n, 14) and counts (n,)."""
    n = obs.shape[0]
    rows, values, counts = np.empty((n, 14), np.int64), np.empty((n, 14), np.float32), np.empty(n, np.int64)
    for r in range(n):
        counts[r] = _fuzzify(obs[r], net, rows[r], values[r])
    return rows, values, counts


@numba.njit(cache=True)
def _member(m, fuzzified, weights, parts):  # pragma: no cover
    """Rule base m's output memberships of a tile's fuzzified rows (:func:`_fuzzify_rows`, r <= TILE
    of them), into parts[:, m] (r, M, P), float64: their sigmoid is taken in float64, so that
    saturated memberships keep their order (and on the core that computed the rule base)."""
    rows, values, counts = fuzzified
    w1t, b1, wh, bh, w2, b2 = weights
    per, width, n = w2.shape[1], w2.shape[2], counts.shape[0]
    hidden, below = np.empty((n, width), np.float32), np.empty((n, width), np.float32)
    memberships, scale = np.empty((n, per), np.float32), np.empty(width, np.float32)
    for r in range(n):
        _first_layer(rows[r], values[r], counts[r], w1t, b1, m * width, hidden[r], scale)
    for layer in range(wh.shape[0]):
        below[:] = hidden
        _layer(wh[layer, m], bh[layer, m * width : (m + 1) * width], below, hidden)
        for r in range(n):
            _sigmoids(hidden[r], scale)
    _layer(w2[m], b2[m * per : (m + 1) * per], hidden, memberships)
    for r in range(n):
        for k in range(per):
            parts[r, m, k] = 1.0 / (1.0 + math.exp(-np.float64(memberships[r, k])))


@numba.njit(cache=True)
def _wanted(which, m):  # pragma: no cover
    """Whether some row's driver takes rule base m (which: 0 all, k > 0 the k-th alone, REACTIVE none)."""
    return np.any((which == 0) | (which == m + 1))


@numba.njit(cache=True)
def _memberships(obs, which, net, weights, parts):  # pragma: no cover
    """Each rule base's output memberships of a tile of observations (r <= TILE, 7) into parts
    (r, M, P) (:func:`_member`): the rule bases some row's driver takes."""
    fuzzified = _fuzzify_rows(obs, net)
    for m in range(parts.shape[1]):
        if _wanted(which, m):
            _member(m, fuzzified, weights, parts)


@numba.njit(cache=True)
def _decode(parts, which, net, local, max_step, out):  # pragma: no cover
    """The clipped command (3,) of each rule base's output memberships (M, P) (:func:`_member`):
    their average (which 0) or rule base which - 1's, defuzzified; into out."""
    out_centres, out_low, out_span = net[3], net[4], net[5]
    n_sets = out_centres.shape[1]
    mu = np.zeros(parts.shape[1])
    first, last = (0, parts.shape[0]) if which == 0 else (which - 1, which)
    for m in range(first, last):
        for k in range(mu.shape[0]):
            mu[k] += parts[m, k]
    mu /= last - first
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


@numba.njit(cache=True)
def _network(obs, which, net, weights, local, max_step, out):  # pragma: no cover
    """A tile of observations (r, 7) -> each row's command by its rule base(s), into out (r, 3)
    (the reactive driver's rows untouched)."""
    w2 = weights[4]
    parts = np.empty((obs.shape[0], w2.shape[0], w2.shape[1]))
    _memberships(obs, which, net, weights, parts)
    _commands(parts, which, net, local, max_step, out)


@numba.njit(cache=True)
def _commands(parts, which, net, local, max_step, out):  # pragma: no cover
    """:func:`_decode` of each row's output memberships parts (r, M, P) by its driver, into out (r, 3)
    (the reactive driver's rows untouched)."""
    for r in range(parts.shape[0]):
        if which[r] != REACTIVE:
            _decode(parts[r], which[r], net, local, max_step, out[r])


# -- the arm and the world (world/task.py, scalar; the geometry in world/geometry_kernels.py) ----


@numba.njit(cache=True)
def _clears(theta, step, ox, oy, lengths, keep, now, settled):  # pragma: no cover
    """theta + step keeps ``keep`` [m] between the obstacle's centre and every link or, from inside
    it and where ``settled``, comes no closer than ``now``, theta's own clearance."""
    after = clearance(theta + step, ox, oy, lengths)
    return after >= keep or (settled and after >= now)


@numba.njit(cache=True)
def _safe(theta, step, ox, oy, world, now):  # pragma: no cover
    """The layers' test of a step: theta + step keeps the margin or, from inside it, comes no closer than
    ``now``, theta's own clearance."""
    lengths, _, radius, _, tuning = world
    return _clears(theta, step, ox, oy, lengths, radius + tuning[0].margin, now, True)


@numba.njit(cache=True)
def _within_limits(theta, step, qlim, margin):  # pragma: no cover
    out = np.empty(3)
    for i in range(3):
        low, high = qlim[i, 0] + margin, qlim[i, 1] - margin
        out[i] = min(max(theta[i] + step[i], min(low, theta[i])), max(high, theta[i])) - theta[i]
    return out


@numba.njit(cache=True)
def _damped_step(p, gx, gy, damping):  # pragma: no cover
    """J^T (J J^T + damping^2 I)^-1 (goal - e) for joint positions p (4, 2): reactive.toward_goal.

    Not the planner's ``astar._dls_step``: that one sums link vectors for the levers and angles in
    another order and so rounds otherwise; sharing either would change the other's numbers."""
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
    p = joint_points(theta, lengths)
    step = _damped_step(p, gx, gy, tuning[0].damping)
    for link in range(3):
        nx, ny, distance = nearest_on_segment(ox, oy, p[link, 0], p[link, 1], p[link + 1, 0], p[link + 1, 1])
        awx, awy = nx - ox, ny - oy
        surface = max(distance - radius, 1e-3)
        reach = tuning[0].repulsion_range
        gain = tuning[0].repulsion_gain * (1 / surface - 1 / reach) if surface < reach else 0.0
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
    lengths, delta = world[0], world[4][0].gradient_step
    base = clearance(theta, ox, oy, lengths)
    grad = np.empty(3)
    for i in range(3):
        moved = theta.copy()
        moved[i] += delta
        grad[i] = (clearance(moved, ox, oy, lengths) - base) / delta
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
        pull = _damped_step(joint_points(theta + step, lengths), gx, gy, tuning[0].onto_goal_damping)
        for i in range(3):
            moved = min(max(step[i] + pull[i], -max_step), max_step)
            low, high = qlim[i, 0] + tuning[0].limit_margin, qlim[i, 1] - tuning[0].limit_margin
            step[i] = min(max(theta[i] + moved, low), high) - theta[i]
    return step


@numba.njit(cache=True)
def _approach(theta, step, e, ox, oy, gx, gy, world, now):  # pragma: no cover
    lengths, tuning = world[0], world[4]
    distance = math.sqrt((e[0] - gx) ** 2 + (e[1] - gy) ** 2)
    if distance >= tuning[0].approach_radius:
        return step
    direct = _step_onto_goal(theta, gx, gy, int(tuning[0].approach_iterations), world)
    e2 = joint_points(theta + direct, lengths)[3]
    after = math.sqrt((e2[0] - gx) ** 2 + (e2[1] - gy) ** 2)
    if after < distance - tuning[0].approach_gain and _safe(theta, direct, ox, oy, world, now):
        return direct
    return step


@numba.njit(cache=True)
def _slide(theta, step, ox, oy, gx, gy, world, limits, now):  # pragma: no cover
    _, qlim, radius, max_step, tuning = world
    if _safe(theta, step, ox, oy, world, now):
        return step
    goalward = _step_onto_goal(theta, gx, gy, int(tuning[0].slide_iterations), world)
    normal = _clearance_gradient(theta, ox, oy, world)
    scale = max(normal[0] * normal[0] + normal[1] * normal[1] + normal[2] * normal[2], 1e-12)
    into = min(goalward[0] * normal[0] + goalward[1] * normal[1] + goalward[2] * normal[2], 0.0)
    margin = tuning[0].margin + tuning[0].slide_clearance
    deficit = max(radius + margin - now, 0.0)
    slide = np.empty(3)
    for i in range(3):
        unit = normal[i] / scale
        slide[i] = goalward[i] - into * unit + deficit * unit
    largest = max(max(abs(slide[0]), abs(slide[1])), abs(slide[2]))
    slide = slide * min(1.0, max_step / max(largest, 1e-12))
    if limits:
        slide = _within_limits(theta, slide, qlim, tuning[0].limit_margin)
    return slide if _safe(theta, slide, ox, oy, world, now) else step


# -- one guarded decision, and batches of them ----------------------------------


@numba.njit(cache=True)
def _world(obs, lengths):  # pragma: no cover
    """theta (3,), the end-effector (2,), the obstacle and the goal of one observation."""
    theta = obs[:3].copy()
    e = joint_points(theta, lengths)[3]
    return theta, e, obs[3] + e[0], obs[4] + e[1], obs[5] + e[0], obs[6] + e[1]


@numba.njit(cache=True)
def _observe(theta, ox, oy, gx, gy, lengths, out):  # pragma: no cover
    """task.observe of one configuration, the obstacle and the goal: into out (7,)."""
    e = joint_points(theta, lengths)[3]
    out[:3] = theta
    out[3], out[4], out[5], out[6] = ox - e[0], oy - e[1], gx - e[0], gy - e[1]


@numba.njit(cache=True)
def _ahead(obs, step, lengths, out):  # pragma: no cover
    """The observation (7,) after ``step``: the oscillation layer's look-ahead, into out."""
    theta, _, ox, oy, gx, gy = _world(obs, lengths)
    _observe(theta + step, ox, oy, gx, gy, lengths, out)


@numba.njit(cache=True)
def _guard(obs, command, after, reactive, world, flags, out):  # pragma: no cover
    """heuristics.guard's layers over ``command`` (3,) for one observation, into out (3,): after
    is the command's policy one step later (the oscillation layer's look-ahead); with
    ``reactive``, the reactive step takes the command's place: heuristics.guard(PotentialField().act, obs)."""
    lengths, qlim, _, _, tuning = world
    oscillation, limits, collisions, approach, slide = flags
    theta, e, ox, oy, gx, gy = _world(obs, lengths)
    step = command.copy()
    if reactive:
        step = _reactive_step(theta, ox, oy, gx, gy, world)
        oscillation = False  # its way out of a reversal is this very step
    if oscillation:
        dot = step[0] * after[0] + step[1] * after[1] + step[2] * after[2]
        norms = math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2) * math.sqrt(
            after[0] ** 2 + after[1] ** 2 + after[2] ** 2
        )
        if dot < tuning[0].reversal * max(norms, 1e-12):
            step = _reactive_step(theta, ox, oy, gx, gy, world)
    if limits:
        step = _within_limits(theta, step, qlim, tuning[0].limit_margin)
    now = clearance(theta, ox, oy, lengths) if approach or slide or collisions else 0.0
    if approach:
        step = _approach(theta, step, e, ox, oy, gx, gy, world, now)
    if slide:
        step = _slide(theta, step, ox, oy, gx, gy, world, limits, now)
    if collisions and not _safe(theta, step, ox, oy, world, now):
        for fraction in tuning[0].shorter:
            trial = step * fraction
            if _safe(theta, trial, ox, oy, world, now):
                out[:] = trial
                return
        away = _away_from_obstacle(theta, ox, oy, world)
        if limits:
            away = _within_limits(theta, away, qlim, tuning[0].limit_margin)
        step = away if _safe(theta, away, ox, oy, world, now) else np.zeros(3)
    out[:] = step


@numba.njit(cache=True)
def _guard_rows(obs, command, after, world, layers, flags, out):  # pragma: no cover
    """_guard of each row of obs (n, 7), command and after (n, 3), into out (n, 3): :func:`guard_rows`."""
    unpacked = _unpack_world(world, layers)
    for r in range(obs.shape[0]):
        _guard(obs[r], command[r], after[r], False, unpacked, flags, out[r])


@numba.njit(cache=True)
def _decide(obs, which, net, weights, local, world, flags, out):  # pragma: no cover
    """The guarded decisions of a tile of observations (r, 7), each by its driver, into out (r, 3)."""
    n = obs.shape[0]
    command, after = np.zeros((n, 3)), np.zeros((n, 3))
    _network(obs, which, net, weights, local, world[3], command)
    if flags[0]:  # oscillation: the same rule bases one step ahead
        _network(_looks(obs, command, world[0]), which, net, weights, local, world[3], after)
    _guards(obs, which, command, after, world, flags, out)


@numba.njit(cache=True)
def _looks(obs, command, lengths):  # pragma: no cover
    """:func:`_ahead` of every row: the observations (r, 7) the oscillation layer looks at."""
    look = np.empty((obs.shape[0], 7))
    for r in range(obs.shape[0]):
        _ahead(obs[r], command[r], lengths, look[r])
    return look


@numba.njit(cache=True)
def _guards(obs, which, command, after, world, flags, out):  # pragma: no cover
    """:func:`_guard` of every row, each as its driver (the reactive step's rows) takes it."""
    for r in range(obs.shape[0]):
        _guard(obs[r], command[r], after[r], which[r] == REACTIVE, world, flags, out[r])


@numba.njit(cache=True)
def _flags(layout, guarded):  # pragma: no cover
    """Which heuristics run: (oscillation, limits, collisions, approach, slide)."""
    on = layout[3:8] != 0
    return (guarded and on[0], guarded and on[1], guarded and on[2], guarded and on[3], guarded and on[4])


@numba.njit(cache=True)
def _layered(which, flags):  # pragma: no cover
    """Whether the decisions go through :func:`_guard`: a layer is on or a row's driver is the reactive step."""
    return np.any(which == REACTIVE) or flags[0] or flags[1] or flags[2] or flags[3] or flags[4]


@numba.njit(cache=True)
def _decide_tile(obs, which, unpacked, out):  # pragma: no cover
    """The decisions of a tile of observations (r, 7), each by its driver, into out (r, 3);
    ``unpacked``: :func:`_unpacked`, once for a whole call."""
    net, world, weights, flags, local = unpacked
    if _layered(which, flags):
        _decide(obs, which, net, weights, local, world, flags, out)
    else:
        _network(obs, which, net, weights, local, world[3], out)


@numba.njit(cache=True)
def _unpacked(params, layers, weights, layout, guarded):  # pragma: no cover
    """What a call's kernels take of a packed controller (:class:`CompiledController`): the network's
    and the world's parts (:func:`_unpack`), the weights (:func:`_unpack_weights`), the flags of the
    heuristics that run and the local defuzzifier's switch."""
    net, world = _unpack(params, layers, layout)
    return net, world, _unpack_weights(weights, layout), _flags(layout, guarded), layout[2] != 0


@numba.njit(cache=True)
def _act_serial(obs, which, params, layers, weights, layout, guarded, out):  # pragma: no cover
    unpacked = _unpacked(params, layers, weights, layout, guarded)
    for start in range(0, obs.shape[0], TILE):
        end = start + TILE
        _decide_tile(obs[start:end], which[start:end], unpacked, out[start:end])


@numba.njit(cache=True, parallel=True)
def _act_parallel(obs, which, params, layers, weights, layout, guarded, out):  # pragma: no cover
    """:func:`_act_serial`'s decisions, the tiles in PARALLEL_PARTS runs of tiles spread over the cores."""
    tiles = (obs.shape[0] + TILE - 1) // TILE
    for part in numba.prange(PARALLEL_PARTS):
        unpacked = _unpacked(params, layers, weights, layout, guarded)
        for tile in range(part * tiles // PARALLEL_PARTS, (part + 1) * tiles // PARALLEL_PARTS):
            start, end = tile * TILE, tile * TILE + TILE
            _decide_tile(obs[start:end], which[start:end], unpacked, out[start:end])


@numba.njit(cache=True, parallel=True)
def _act_split(obs, which, params, layers, weights, layout, guarded, out, groups):  # pragma: no cover
    """:func:`_act_serial`'s decisions with a committee's rule bases shared out between the cores:
    each core reads only its own rule bases' weights, which stay in its cache (the default
    flagship's six are 2.5 MB of float32, more than a core's 2 MB of L2 on the development machine).
    Rows go in blocks of SPLIT_BLOCK; each tile of a block is computed as :func:`_memberships`
    computes it, so the numbers are the same. ``groups``: how many shares (at most the cores; an
    argument, as numba.get_num_threads() here would keep the kernel from its disk cache)."""
    net, world, unpacked, flags, local = _unpacked(params, layers, weights, layout, guarded)
    members, per = unpacked[4].shape[0], unpacked[4].shape[1]
    groups = min(members, groups)
    for start in range(0, obs.shape[0], SPLIT_BLOCK):
        end = min(start + SPLIT_BLOCK, obs.shape[0])
        block, drivers, n = obs[start:end], which[start:end], end - start
        layered = _layered(drivers, flags)
        command, after, parts = np.zeros((n, 3)), np.zeros((n, 3)), np.empty((n, members, per))
        for ahead in range(2 if flags[0] else 1):  # oscillation: the same rule bases one step ahead
            fuzzified = _fuzzify_rows(_looks(block, command, world[0]) if ahead else block, net)
            for group in numba.prange(groups):
                for m in range(group * members // groups, (group + 1) * members // groups):
                    for first in range(0, n, TILE):
                        last = min(first + TILE, n)
                        if _wanted(drivers[first:last], m):
                            tile = (fuzzified[0][first:last], fuzzified[1][first:last], fuzzified[2][first:last])
                            _member(m, tile, unpacked, parts[first:last])
            _commands(parts, drivers, net, local, world[3], after if ahead else command)
        if layered:
            _guards(block, drivers, command, after, world, flags, out[start:end])
        else:
            out[start:end] = command


@numba.njit(cache=True)
def _remember(obs, memory, layers, layout, which):  # pragma: no cover
    """heuristics.drive's escape for every run: memory (n, 3) updated in place, each run's driver
    into which (n,) as the kernels number them; False where the memory is not escape's."""
    tuning = layers[0]
    members = layout[8]
    drivers = members + 2 if members > 1 else 2
    for n in range(obs.shape[0]):
        best, since, driver = memory[n, 0], memory[n, 1], memory[n, 2]
        if math.isnan(best) or math.isnan(since) or not (0 <= driver < drivers and driver == round(driver)):
            return False
        distance = math.hypot(obs[n, 5], obs[n, 6])
        if distance < best - tuning.progress:
            best, since = distance, 0.0
        else:
            since += 1
        if since >= tuning.stuck_steps:
            driver, since = (driver + 1) % drivers, 0.0
        memory[n, 0], memory[n, 1], memory[n, 2] = best, since, driver
        which[n] = REACTIVE if driver == drivers - 1 else int(driver)
    return True


# -- the sensor filter (nfarm.world.noise.SensorFilter) ---------------------------------


def filter_settings(
    task: Task, *, columns: int, keep: float, limit_sigmas: float, prior_variance: float, settle_readings: int
) -> np.ndarray:
    """The sensor filter's numbers for its kernels, in one float64 vector: link lengths (3), qlim
    (6), the step bound, ``columns`` (of its memory, noise.FILTER_COLUMNS: the layout of
    :func:`_estimate`'s), ``keep`` (the obstacle's radius plus the policy's margin [m]),
    ``limit_sigmas``, ``prior_variance`` (of an obstacle reading, at the first one [m^2]),
    ``settle_readings``, then the layers' settings' ``shorter`` (as it is now: never a cache's)."""
    numbers = [task.max_step, columns, keep, limit_sigmas, prior_variance, settle_readings]
    parts = (task.link_lengths, task.qlim, numbers, reactive.LAYER_SETTINGS.shorter)
    return np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts])


@numba.njit(cache=True)
def _unpack_filter(settings):  # pragma: no cover
    """filter_settings' vector: lengths, qlim, max step, columns, keep, limit sigmas, prior
    variance, settle readings, the shorter fractions."""
    return (
        settings[0:3],
        settings[3:9].reshape(3, 2),
        settings[9],
        int(settings[10]),
        settings[11],
        settings[12],
        settings[13],
        settings[14],
        settings[15:],
    )


@numba.njit(cache=True)
def _estimate(obs, memory, lengths, qlim, filtered, state):  # pragma: no cover
    """SensorFilter.estimate of one run: its reading obs (7,) and the filter's memory (13,) before
    it -> the filtered observation into filtered (7,), the memory after it into state (13,).

    theta is the last estimate plus the last command, corrected by 1 / (t + 1) of what the reading
    says, clipped to the joint limits; the obstacle's and the goal's sums gain their readings
    placed at the estimated end-effector; the surprise gains the squared miss of the prediction."""
    count = memory[10]
    seen = count + 1
    theta, miss2 = np.empty(3), 0.0
    for i in range(3):
        predicted = memory[i] + memory[3 + i]
        miss = obs[i] - predicted
        miss2 += miss * miss
        theta[i] = min(max(predicted + miss / seen if count > 0 else obs[i], qlim[i, 0]), qlim[i, 1])
    end = joint_points(theta, lengths)[3]
    squares = 0.0
    for k in range(2):
        state[6 + k] = memory[6 + k] + obs[3 + k] + end[k]
        state[8 + k] = memory[8 + k] + obs[5 + k] + end[k]
        reading = obs[3 + k] + end[k]
        squares += reading * reading
    state[:3] = theta
    state[3:6] = 0.0
    state[10], state[11], state[12] = seen, memory[11] + (miss2 if count > 0 else 0.0), memory[12] + squares
    _observe(theta, state[6] / seen, state[7] / seen, state[8] / seen, state[9] / seen, lengths, filtered)


@numba.njit(cache=True)
def _settle(state, command, settings, out):  # pragma: no cover
    """The filter's own layers over one run's command (3,), with its memory after this reading
    state (13,): the command clipped to the step bound, kept ``limit sigmas`` standard errors of the
    angle estimate from the joint limits, then kept clear of the obstacle; into out (3,) and
    state[3:6] (what the arm will do). A NaN stays NaN (0 in the other joints).

    keep_clear: the command, then its shorter versions, then no move, the first that keeps
    ``keep`` plus ``limit sigmas`` standard errors of the obstacle's estimated position from its
    surface or, once ``settle readings`` are in, comes no closer to it; the obstacle's variance is
    estimated from its readings, and taken as ``prior variance`` at the first one; with no
    noise (no standard error) the command passes."""
    lengths, qlim, max_step, _, keep, sigmas, prior, settle, fractions = _unpack_filter(settings)
    theta, seen = state[0:3], state[10]
    if np.isnan(command).any():
        out[:] = 0.0 * command
        state[3:6] = out
        return
    step = np.empty(3)
    for i in range(3):
        step[i] = min(max(command[i], -max_step), max_step)
    angle_sigma = math.sqrt(state[11] / max(3 * (seen - 1), 1.0) / (1 + 1 / max(seen - 1, 1.0)))
    step = _within_limits(theta, step, qlim, sigmas * angle_sigma / math.sqrt(seen))
    spread = (state[12] - (state[6] * state[6] + state[7] * state[7]) / seen) / max(2 * (seen - 1), 1.0)
    variance = prior if seen == 1 else max(spread, 0.0)
    margin = sigmas * math.sqrt(variance / seen)
    fraction = 1.0
    if margin != 0:
        ox, oy = state[6] / seen, state[7] / seen
        now = clearance(theta, ox, oy, lengths)
        fraction = 0.0  # no move: it does not come closer
        for k in range(len(fractions) + 1):
            trial = 1.0 if k == 0 else fractions[k - 1]
            if _clears(theta, trial * step, ox, oy, lengths, keep + margin, now, seen >= settle):
                fraction = trial
                break
    for i in range(3):
        out[i] = fraction * step[i]
    state[3:6] = out


@numba.njit(cache=True)
def _filter_estimate(obs, memory, settings, filtered, state):  # pragma: no cover
    """_estimate of each run: obs (n, 7), memory (n, columns or more), into filtered (n, 7) and
    state's first columns; False where some run's filter memory is not finite."""
    lengths, qlim, _, columns = _unpack_filter(settings)[:4]
    for r in range(obs.shape[0]):
        for k in range(columns):
            if not math.isfinite(memory[r, k]):
                return False
        _estimate(obs[r], memory[r], lengths, qlim, filtered[r], state[r])
    return True


@numba.njit(cache=True)
def _filter_settle(state, command, settings, out):  # pragma: no cover
    """_settle of each run: state (n, columns or more), command (n, 3), into out (n, 3)."""
    for r in range(command.shape[0]):
        _settle(state[r], command[r], settings, out[r])


@numba.njit(cache=True)
def _filter_front(obs, memory, settings, escape, layers, layout, filtered, which, after):  # pragma: no cover
    """SensorFilter(controller).act_with_memory up to the controller's decision: memory (n, columns
    + m) the filter's, then the controller's (escape's where ``escape``); the filtered observations
    into filtered (n, 7), each run's driver into which (n,), the memory after into after; False
    where the memory is not such (nothing is then to be read from the outputs). The decision's
    kernel, then :func:`_filter_settle`, finish it."""
    if not _filter_estimate(obs, memory, settings, filtered, after):
        return False
    columns = _unpack_filter(settings)[3]
    inner = after[:, columns:]
    inner[:] = memory[:, columns:]
    return not escape or _remember(filtered, inner, layers, layout, which)
