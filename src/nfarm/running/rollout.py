"""Batched runs of a policy over scenarios, and the trajectory file format (TASK.md).

Every run of a chunk advances together, one ``policy.act`` call per step for all
runs still going; finished runs drop out. Any object with ``name`` and
``act(obs (n, 7)) -> (n, 3)`` is a policy; an optional ``chunk_size`` caps how
many runs it drives at once. A policy with memory also has ``start_runs(n)`` and
``act_with_memory(obs, memory) -> (action, memory)``, one memory row per run, which
the rollout carries from step to step in place of ``act``.

In the variants of TASK.md the policy sees, as its one obstacle, the one nearest to the arm,
and the world as it stands at the step it decides on; each step is judged against all obstacles
as they stand after it (:meth:`nfarm.world.scenarios.Scenarios.world`). A policy that plans in the
whole world (the expert) has ``act_in_world(obs, world, t)`` as well: in the variants the
rollout calls it instead of ``act``, with ``world(step)`` giving every obstacle (n, K, 2) and the
goal (n, 2) of the runs going at any step (its move is judged in ``world(t + 1)``), so that it
can plan again as the world moves.

With ``noise`` (:class:`nfarm.world.noise.Noise`) the policy sees noisy observations, from one
seeded stream per scenario (``noise_seed`` and the scenario's position), while the runs are
judged on the true state; chunk size and workers do not change the numbers.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

import numpy as np

from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.errors import InputError, NfarmError
from nfarm.running.parallel import process_map
from nfarm.world.files import atomic_write, read_json, short
from nfarm.world.noise import Noise, NoisySensor
from nfarm.world.scenarios import Scenarios, check_keys, number_list
from nfarm.world.task import KELLY1996, OUTCOMES, RUNNING, TIMEOUT, Task

DEFAULT_CHUNK = 4096


class Policy(Protocol):
    name: str

    def act(self, obs: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Trajectories:
    """The runs of one policy over a batch of scenarios, in scenario order."""

    policy: str
    ids: np.ndarray
    """Scenario ids, of shape (n,)."""
    outcome: np.ndarray
    """Outcome codes (index into ``task.OUTCOMES``), of shape (n,)."""
    thetas: tuple[np.ndarray, ...]
    """Per run, every configuration visited, of shape (steps + 1, 3), theta(0) first."""
    noise: Noise | None = None
    """The sensor noise the policy saw, or None for exact observations."""

    def __len__(self) -> int:
        return len(self.ids)

    def counts(self, mask: np.ndarray | None = None) -> dict[str, int]:
        outcome = self.outcome if mask is None else self.outcome[mask]
        return {name: int(np.sum(outcome == code)) for code, name in enumerate(OUTCOMES)}

    def to_json(self, task: Task = KELLY1996) -> dict:
        return {**_header(task, self.policy, self.noise), "runs": list(self.run_records())}

    def run_records(self) -> Iterator[dict]:
        """Each run as its trajectory-file record, one at a time."""
        for i, c, t in zip(self.ids, self.outcome, self.thetas, strict=True):
            yield {"id": int(i), "outcome": OUTCOMES[int(c)], "thetas": t.tolist()}

    @staticmethod
    def concatenate(parts: list[Trajectories], policy: str, noise: Noise | None = None) -> Trajectories:
        if not parts:
            return Trajectories(policy, np.zeros(0, np.int64), np.zeros(0, np.int8), (), noise)
        return Trajectories(
            policy,
            np.concatenate([p.ids for p in parts]),
            np.concatenate([p.outcome for p in parts]),
            tuple(t for p in parts for t in p.thetas),
            noise,
        )


def _header(task: Task, policy: str, noise: Noise | None) -> dict[str, Any]:
    """A trajectory file's keys before its runs; ``noise`` only for noisy runs."""
    header: dict[str, Any] = {"task": task.name, "policy": policy}
    if noise is not None:
        header["noise"] = noise.to_json()
    return header


def rollout(
    policy: Policy,
    scenarios: Scenarios,
    *,
    task: Task = KELLY1996,
    chunk_size: int | None = None,
    workers: int = 1,
    progress: bool = False,
    noise: Noise | None = None,
    noise_seed: int = 0,
    start: int = 0,
) -> Trajectories:
    """Run ``policy`` once from every scenario; ``workers > 1`` spreads chunks over processes.

    ``noise``: the policy sees noisy observations (seeded by ``noise_seed``); ``start`` is the
    position of the first scenario in the batch it comes from (it picks the noise streams)."""
    parts = list(
        rollout_chunks(
            policy,
            scenarios,
            task=task,
            chunk_size=chunk_size,
            workers=workers,
            progress=progress,
            noise=noise,
            noise_seed=noise_seed,
            start=start,
        )
    )
    return Trajectories.concatenate(parts, policy.name, noise)


def rollout_chunks(
    policy: Policy,
    scenarios: Scenarios,
    *,
    task: Task = KELLY1996,
    chunk_size: int | None = None,
    workers: int = 1,
    progress: bool = False,
    noise: Noise | None = None,
    noise_seed: int = 0,
    start: int = 0,
) -> Iterator[Trajectories]:
    """:func:`rollout` one chunk after another, in scenario order, so that a caller who
    streams them out (:func:`save_trajectories`) holds one chunk at a time, whatever the
    number of scenarios."""
    size = chunk_size or getattr(policy, "chunk_size", DEFAULT_CHUNK)
    chunks = (scenarios[i : i + size] for i in range(0, len(scenarios), size))
    bar = _progress(len(scenarios), f"rollout {policy.name}", progress)
    starts = [start + i for i in range(0, len(scenarios), size)]
    for part in _map_chunks(policy, chunks, starts, task, workers, noise, noise_seed):
        bar.update(len(part))
        yield part
    bar.close()


def rollout_chunk(
    policy: Policy,
    scenarios: Scenarios,
    task: Task = KELLY1996,
    noise: Noise | None = None,
    noise_seed: int = 0,
    start: int = 0,
) -> Trajectories:
    """Run one chunk of scenarios in lockstep; ``start`` is the position of its first scenario in the batch."""
    n = len(scenarios)
    sensor = None if noise is None else NoisySensor(noise, noise_seed, np.arange(start, start + n))
    path = np.empty((n, task.max_steps + 1, 3))
    path[:, 0] = scenarios.theta0
    steps = np.zeros(n, dtype=np.int64)
    outcome = np.full(n, TIMEOUT, dtype=np.int8)
    active = np.arange(n)
    theta = scenarios.theta0.copy()
    memory = policy.start_runs(n) if hasattr(policy, "start_runs") else None
    whole_world = sees_world(policy, task)
    every_obstacle = minds_every_obstacle(policy, task)
    for t in range(task.max_steps):
        if len(active) == 0:
            break
        obs, obstacles, shown = scenarios.observe_among(task, theta, t, active)
        if sensor is not None:
            obs = sensor.read(obs, active, t)
        if whole_world:
            world = partial(scenarios.world, rows=active)
            action = np.asarray(policy.act_in_world(obs, world, t), dtype=float)
        else:
            action, after = decide(policy, obs, memory)
            if every_obstacle:
                action, after = mind_every_obstacle(policy, obs, memory, action, after, obstacles, shown, task)
            memory = after
        if action.shape != (len(active), 3) or not np.all(np.isfinite(action)):
            raise NfarmError(
                f"policy {policy.name!r} returned an invalid action "
                f"(shape {action.shape}, expected ({len(active)}, 3), finite)"
            )
        theta = legal_step(theta, np.clip(action, -task.max_step, task.max_step), task.max_step)
        path[active, t + 1] = theta
        steps[active] = t + 1
        obstacles, goal = scenarios.world(t + 1, active)
        code = task.judge_among(theta, obstacles, goal)
        ended = code != RUNNING
        outcome[active[ended]] = code[ended]
        active, theta = active[~ended], theta[~ended]
        if memory is not None:
            memory = memory[~ended]
    thetas = tuple(path[i, : steps[i] + 1].copy() for i in range(n))
    return Trajectories(policy.name, scenarios.ids.copy(), outcome, thetas, noise)


def decide(policy: Policy, obs: np.ndarray, memory: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The policy's commands at ``obs`` and its memory after them (None: a policy without memory)."""
    if memory is None:
        return np.asarray(policy.act(obs), dtype=float), None
    action, memory = policy.act_with_memory(obs, memory)
    return np.asarray(action, dtype=float), memory


def mind_every_obstacle(
    policy: Policy,
    obs: np.ndarray,
    memory: np.ndarray | None,
    action: np.ndarray,
    after: np.ndarray | None,
    obstacles: np.ndarray,
    shown: np.ndarray,
    task: Task,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Among several obstacles, the ``collisions`` layer's rule for every one of them, not only the
    one the policy was shown: where a command would take the arm within the policy's margin of
    another obstacle (and closer to it than now), the policy is shown that obstacle and asked again
    (from the memory it had before), up to once per obstacle; a command still unsafe then is no
    move. Worked in the policy's own (sensed) frame: each obstacle is read with the sensor error of
    the one shown. ``obstacles`` (n, K, 2) and ``shown`` (n, 2) are where they truly stand."""
    sensed_theta = obs[:, :3]
    e = task.fkine(sensed_theta)
    sensed = obstacles + (obs[:, 3:5] + e - shown)[:, None, :]
    reach = task.obstacle_radius + getattr(policy, "margin", LAYER_SETTINGS.margin)
    now = task.clearance(sensed_theta[:, None, :], sensed)
    action = action.copy()
    for attempt in range(obstacles.shape[1] + 1):
        step = np.clip(action, -task.max_step, task.max_step)
        later = task.clearance(legal_step(sensed_theta, step, task.max_step)[:, None, :], sensed)
        threat = np.where((later < reach) & (later < now), later, np.inf)
        rows = np.flatnonzero(np.isfinite(threat).any(axis=1))
        if len(rows) == 0:
            break
        if attempt == obstacles.shape[1]:
            action[rows] = 0.0
            break
        again = obs[rows].copy()
        again[:, 3:5] = sensed[rows, threat[rows].argmin(axis=1)] - e[rows]
        action[rows], remembered = decide(policy, again, None if memory is None else memory[rows])
        if after is not None:
            after[rows] = remembered
    return action, after


def sees_world(policy: Policy, task: Task) -> bool:
    """True where the rollout gives ``policy`` the whole world (``act_in_world``): in a variant, to a
    policy that plans in it."""
    return task.variant and hasattr(policy, "act_in_world")


def minds_every_obstacle(policy: Policy, task: Task) -> bool:
    """True where the rollout checks ``policy``'s commands against every obstacle
    (:func:`mind_every_obstacle`): among several obstacles, for a policy with the ``collisions`` layer."""
    return task.several and "collisions" in getattr(policy, "heuristics", ())


def legal_step(theta: np.ndarray, action: np.ndarray, bound: float) -> np.ndarray:
    """theta + action, nudged by an ulp where rounding made a stored step exceed the bound."""
    new = theta + action
    for _ in range(4):
        over = np.abs(new - theta) > bound
        if not over.any():
            break
        new = np.where(over, np.nextafter(new, theta), new)
    return new


def _map_chunks(
    policy: Policy,
    chunks: Iterable[Scenarios],
    starts: list[int],
    task: Task,
    workers: int,
    noise: Noise | None,
    noise_seed: int,
) -> Iterator[Trajectories]:
    n_chunks = len(starts)
    if workers <= 1 or n_chunks <= 1:
        for chunk, start in zip(chunks, starts, strict=True):
            yield rollout_chunk(policy, chunk, task, noise, noise_seed, start)
        return
    chunks = list(chunks)
    yield from process_map(
        rollout_chunk,
        [policy] * n_chunks,
        chunks,
        [task] * n_chunks,
        [noise] * n_chunks,
        [noise_seed] * n_chunks,
        starts,
        workers=workers,
    )


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def save_trajectories(
    path: str | os.PathLike,
    runs: Trajectories | Iterable[Trajectories],
    task: Task = KELLY1996,
    *,
    policy: str | None = None,
    noise: Noise | None = None,
) -> dict[str, int]:
    """Write a trajectory file (TASK.md format) atomically, from all runs or streamed chunk
    by chunk (:func:`rollout_chunks`, then name the ``policy`` and the ``noise``); returns the
    outcome counts. The bytes are those of ``json.dump(runs.to_json(task))``."""
    if isinstance(runs, Trajectories):
        policy, noise, runs = runs.policy, runs.noise, [runs]
    if policy is None:
        raise ValueError("save_trajectories needs the policy's name to stream chunks")
    counts = dict.fromkeys(OUTCOMES, 0)

    def dump(f: Any) -> None:
        f.write(json.dumps(_header(task, policy, noise))[:-1] + ', "runs": [')
        separator = ""
        for part in runs:
            for record in part.run_records():
                f.write(separator + json.dumps(record, allow_nan=False))
                separator = ", "
            for name, count in part.counts().items():
                counts[name] += count
        f.write("]}\n")

    atomic_write(path, dump)
    return counts


def load_trajectories(path: str | os.PathLike, task: Task = KELLY1996) -> Trajectories:
    """Read and validate a trajectory file; every problem names the file, the run and the field."""
    data = read_json(path)
    where = str(path)
    if not isinstance(data, dict):
        raise InputError(f"{where}: top level must be a JSON object")
    check_keys(data, ("task", "policy", "noise", "runs") if "noise" in data else ("task", "policy", "runs"), where)
    if data["task"] != task.name:
        raise InputError(f"{where}: 'task' must be {task.name!r}, got {short(data['task'])}")
    if not isinstance(data["policy"], str):
        raise InputError(f"{where}: 'policy' must be a string")
    if not isinstance(data["runs"], list):
        raise InputError(f"{where}: 'runs' must be a list")
    noise = Noise.from_json(data["noise"], where) if "noise" in data else None
    ids, outcomes, thetas = [], [], []
    for k, run in enumerate(data["runs"]):
        at = f"{where}: run {k}"
        if not isinstance(run, dict):
            raise InputError(f"{at}: must be a JSON object")
        check_keys(run, ("id", "outcome", "thetas"), at)
        rid = run["id"]
        if not isinstance(rid, int) or isinstance(rid, bool) or not -(2**63) <= rid < 2**63:
            raise InputError(f"{at}: 'id' must be a 64-bit integer, got {short(rid)}")
        if run["outcome"] not in OUTCOMES:
            raise InputError(
                f"{at} (id {rid}): 'outcome' must be one of {', '.join(OUTCOMES)}, got {short(run['outcome'])}"
            )
        ids.append(rid)
        outcomes.append(OUTCOMES.index(run["outcome"]))
        thetas.append(_theta_rows(run["thetas"], f"{at} (id {rid}): 'thetas'"))
    return Trajectories(
        data["policy"], np.array(ids, dtype=np.int64), np.array(outcomes, dtype=np.int8), tuple(thetas), noise
    )


def _theta_rows(value: Any, where: str) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise InputError(f"{where} must be a non-empty list of [t1, t2, t3] numbers")
    return np.stack([number_list(row, 3, f"{where}[{i}]") for i, row in enumerate(value)])


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", leave=False)
