"""The paper's suggested heuristics: stateless safety layers over any command, and an escape.

- ``limits``: the command stops short of the joint limits, so a run never ends
  at a joint limit;
- ``collisions``: a command whose next configuration would come closer to the
  obstacle than the safety margin (``margin``, metres of clearance, default
  the settings' ``margin``) is shortened, and failing that replaced by a step that moves the arm
  away from the obstacle, or by no move at all; inside the margin (a run that
  starts there, a noisy reading) a command is let through when it comes no closer;
- ``oscillation``: a two-step look-ahead spots a command the policy would undo
  at once (the two-point oscillation the paper reports) and takes a reactive
  step instead (toward the goal, pushed off the obstacle), which leaves the cycle;
- ``approach``: close to the goal, the arm steps straight onto it (damped least
  squares within the step bound and the limits, so a joint held at its limit
  hands its share to the others) whenever that is safe and gets it closer;
- ``slide``: a command that would touch the obstacle is replaced by the step
  toward the goal with its part into the obstacle removed (along the obstacle's
  tangent, pushed back out to the margin), so the arm slides around the obstacle
  instead of pressing on it; what ``slide`` cannot fix, ``collisions`` still does;
- ``escape``: the one heuristic with memory, for the cycles the others leave (the
  learned policy going round a loop until the run times out): a run that has not
  come ``progress`` closer to the goal in ``stuck_steps`` decisions hands control
  to the controller's next driver (the committee, each of its rule bases alone,
  then the reactive step; for a linguistic rule base, its rules, the reactive
  step, then the same rules aiming beside the goal), and so on round; every
  driver's command passes through the stateless layers.

The stateless layers work from the observation alone (the world is rebuilt from it), so they give
the same answer through a rollout, an environment or an exported model. Their formulas are written
once, as the compiled controller's row kernels (:func:`nfarm.control.realtime.guard_rows`, which
:func:`guard` runs on any policy's commands); the ONNX graph's torch copy is their traced
counterpart (:mod:`nfarm.control.export_graph`). ``escape`` keeps one row of memory per run
(:func:`start_runs`, :func:`drive`); ``nfarm``'s rollouts carry it, and a single decision (``act``)
is the first driver's.

Their constants are one object, :class:`nfarm.control.reactive.LayerSettings`; every back-end
reads its default instance, ``reactive.LAYER_SETTINGS``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from nfarm.control import reactive
from nfarm.world.task import KELLY1996, Task

LAYERS = ("limits", "collisions", "oscillation", "approach", "slide")
"""The stateless layers, applied to every decision."""
HEURISTICS = (*LAYERS, "escape")


def parse_heuristics(text: str) -> tuple[str, ...]:
    """``all`` (the six), ``none``, or comma-separated names, as the CLI's ``--heuristics`` takes them."""
    if text.strip() == "all":
        return HEURISTICS
    if text.strip() == "none":
        return ()
    return check_heuristics(tuple(h.strip() for h in text.split(",") if h.strip()))


def check_heuristics(names: tuple[str, ...]) -> tuple[str, ...]:
    unknown = set(names) - set(HEURISTICS)
    if unknown:
        raise ValueError(f"unknown heuristic(s) {sorted(unknown)}; choose from {', '.join(HEURISTICS)}")
    return tuple(h for h in HEURISTICS if h in names)


def guard(
    policy: Callable[[np.ndarray], np.ndarray],
    obs: np.ndarray,
    names: tuple[str, ...],
    task: Task = KELLY1996,
    margin: float = reactive.LAYER_SETTINGS.margin,
) -> np.ndarray:
    """``policy(obs)`` passed through the named heuristics, keeping ``margin`` [m] of clearance;
    obs (n, 7) -> (n, 3).

    The policy runs here (with ``oscillation``, once more on the observations after its command);
    the layers are the compiled controller's own row kernel (:func:`nfarm.control.realtime.guard_rows`),
    the one copy of their formulas, so every back-end's layers are one arithmetic."""
    from nfarm.control import realtime  # realtime imports this module

    step = policy(obs)
    if not names:
        return step
    after = None
    if "oscillation" in names:
        theta, obstacle, goal = task.world_from_obs(obs)
        after = policy(task.observe(theta + step, obstacle, goal))
    return realtime.guard_rows(obs, step, after, task, margin, names)


def check_margin(margin: float) -> float:
    """``margin`` as a float, or a ValueError unless it is a finite number of metres in [0, the
    settings' ``max_margin``]."""
    largest = reactive.LAYER_SETTINGS.max_margin
    if isinstance(margin, bool) or not isinstance(margin, int | float | np.integer | np.floating):
        raise ValueError(f"margin must be a number of metres, got {type(margin).__name__}")
    if not np.isfinite(margin) or not 0 <= margin <= largest:
        raise ValueError(f"margin must be in [0, {largest:g}] m, got {float(margin):g}")
    return float(margin)


MEMORY = ("best", "since", "driver")
"""escape's memory, one row per run: the closest it has come to the goal [m], decisions since it
last came the settings' ``progress`` closer, and which driver acts."""


def start_runs(n: int) -> np.ndarray:
    """escape's memory for ``n`` runs that have not started: (n, 3)."""
    memory = np.zeros((n, len(MEMORY)))
    memory[:, 0] = np.inf
    return memory


def drive(
    drivers: list[Callable[[np.ndarray], np.ndarray]], obs: np.ndarray, memory: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One decision of every run by its current driver, and the memory after it; obs (n, 7)."""
    check_memory(memory, len(obs), len(drivers))
    memory = memory.copy()
    best, since, driver = memory.T  # views into the copy
    settings = reactive.LAYER_SETTINGS
    distance = np.hypot(obs[:, 5], obs[:, 6])
    closer = distance < best - settings.progress
    best[closer] = distance[closer]
    since += 1
    since[closer] = 0
    stuck = since >= settings.stuck_steps
    if stuck.any():
        driver[stuck] = (driver[stuck] + 1) % len(drivers)
        since[stuck] = 0
    if len(obs) and driver.min() == driver.max():  # one driver for the whole batch, as always at batch 1
        return drivers[int(driver[0])](obs), memory
    step = np.empty((len(obs), 3))
    for k, act in enumerate(drivers):
        rows = driver == k
        if rows.any():
            step[rows] = act(obs[rows])
    return step, memory


def check_memory(memory: np.ndarray, n: int, drivers: int) -> None:
    """A ValueError unless ``memory`` is escape's memory of ``n`` runs among ``drivers`` drivers."""
    if memory.shape != (n, len(MEMORY)) or np.isnan(memory).any():
        raise ValueError(f"memory must be a ({n}, {len(MEMORY)}) array without NaN, not {memory.shape}")
    which = memory[:, 2]
    if not np.all((which >= 0) & (which < drivers) & (which == np.round(which))):
        raise ValueError(f"memory's driver column must hold driver numbers 0..{drivers - 1}")


def within_limits(
    theta: np.ndarray, step: np.ndarray, task: Task = KELLY1996, margin: float | np.ndarray | None = None
) -> np.ndarray:
    """The step clipped so that theta + step stays ``margin`` [rad] (a number, or one per row (n, 1);
    default the settings' ``limit_margin``) inside the joint limits; a joint already closer is not
    pushed, only kept from going further."""
    margin = reactive.LAYER_SETTINGS.limit_margin if margin is None else margin
    low, high = task.qlim[:, 0] + margin, task.qlim[:, 1] - margin
    return np.clip(theta + step, np.minimum(low, theta), np.maximum(high, theta)) - theta
