"""Teachers: the policies whose runs under the paper's protocol become the demonstrations.

The paper's 2150 samples came from a person steering the simulated arm with keys; nfarm's default
teacher is the planner (:class:`nfarm.expert.planner.Expert`). To see how much of the gap between the
paper's figure and our presets the teacher explains, :func:`make_teacher` builds, by name:

- ``expert``: the planner (the default; its demonstrations are those of every other command).
- ``keyboard``: the expert's intent as a person pressing the studio's keys would carry it out
  (:class:`Keyboard`): of the expert's move (its mean move over its next :data:`KEY_HORIZON`
  steps) only the joint with the largest ``|dtheta|`` moves, by the full key step (0.05 rad, the
  studio's default) with that joint's sign; no move, no key.
- ``field``: the reactive potential field (:class:`nfarm.control.controllers.PotentialField`).
- ``NAME-hesitant``: any of the three through :class:`Hesitant`: with probability :data:`PAUSE` a
  step is a pause (no key: the arm stands still for that step), with probability :data:`REPEAT` it
  repeats the previous key (the last non-zero move), and a continuous teacher's (expert, field)
  commanded step gets signal-dependent Gaussian jitter, each joint's step scaled by
  ``1 + JITTER * N(0, 1)``; a key press is a key press and is not jittered.

Hesitation is seeded per run, not per call: each run's draws come from ``(seed, the run's first
observation, the step)``, so the same seed gives the same demonstrations whatever the chunk size or
the number of worker processes.
"""

from __future__ import annotations

import hashlib

import numpy as np

from nfarm.errors import InputError
from nfarm.world.task import KELLY1996, Task

TEACHERS = ("expert", "keyboard", "field", "expert-hesitant", "keyboard-hesitant", "field-hesitant")
DEFAULT_TEACHER = "expert"

PAUSE = 0.10
"""Chance that a step of a hesitant teacher is a pause: one key press in ten held back, a person
looking at the screen before the next key."""
REPEAT = 0.10
"""Chance that a step repeats the previous key: a key pressed once too often (a double press, a key
held a moment too long) about once in ten."""
JITTER = 0.20
"""Coefficient of variation of a continuous teacher's commanded step. Human motor noise grows with
the size of the command (signal-dependent noise, Harris and Wolpert 1998), hence a multiplicative
jitter; its size is chosen, not measured: a generous 20% of each joint's step, so that the noisy
variants are clearly noisy."""
KEY_HORIZON = 3
"""Steps of the expert's path the keyboard teacher's intent averages (a person looks a little
ahead): on 60 paper-protocol and 60 random scenarios, 1 step succeeded in 38 and 18 (the rest
mostly bouncing between two keys until the timeout), 3 steps in 55 and 47, 5 in 45 and 43 and
10 in 37 and 38 (the longer intents cut the corners round the obstacle: 11 and 21 collisions of
the 60 paper runs)."""


def check_teacher(name: str) -> str:
    """``name`` if it is one of :data:`TEACHERS`, else an InputError naming them."""
    if name not in TEACHERS:
        raise InputError(f"unknown teacher {name!r}: choose one of {', '.join(TEACHERS)}")
    return name


def describe(name: str) -> str:
    """One sentence on the teacher called ``name``, with its numbers (REPORT.md, the benchmark)."""
    base, _, hesitant = check_teacher(name).partition("-")
    words = {
        "expert": "The planner (nfarm.expert.planner.Expert): the complete grid search's best move at every step.",
        "keyboard": (
            f"The expert's intent as key presses: its mean move over its next {KEY_HORIZON} steps, of which"
            f" only the joint with the largest |dtheta| moves, by the full key step ({KELLY1996.max_step:g} rad)"
            " with its sign."
        ),
        "field": "The reactive potential field (nfarm.control.controllers.PotentialField): damped least squares"
        " toward the goal plus a repulsion off the obstacle, stopping at the joint limits.",
    }[base]
    if not hesitant:
        return words
    jitter = "" if base == "keyboard" else f", and each joint's step scaled by 1 + {JITTER:g} N(0, 1)"
    return (
        f"{words} Hesitant: a step is a pause (no move) with chance {PAUSE:g}, a repeat of the previous key"
        f" with chance {REPEAT:g}{jitter}; seeded per run."
    )


def make_teacher(name: str, task: Task = KELLY1996, seed: int = 0):
    """The teacher called ``name`` (:data:`TEACHERS`) on ``task``; ``seed`` seeds a hesitant one."""
    from nfarm.control.controllers import PotentialField
    from nfarm.expert.planner import Expert

    base, _, hesitant = check_teacher(name).partition("-")
    policy = {"expert": Expert, "keyboard": Keyboard, "field": PotentialField}[base](task)
    return Hesitant(policy, seed) if hesitant else policy


def key_press(move: np.ndarray, step: float) -> np.ndarray:
    """Each row of ``move`` (n, 3) as one key press: only its joint of largest ``|dtheta|`` moves, by
    ``step`` with that joint's sign; a row of zeros stays zeros (no key)."""
    move = np.asarray(move, dtype=float)
    rows = np.arange(len(move))
    joint = np.argmax(np.abs(move), axis=-1)
    press = np.zeros_like(move)
    press[rows, joint] = np.sign(move[rows, joint]) * step
    return press


class Keyboard:
    """The expert's intent, one key press a step (:func:`key_press` of the expert's move).

    The intent is the expert's mean move over its next ``horizon`` steps
    (:meth:`nfarm.expert.planner.Expert.smoothed_moves`; ``horizon=1``: its next move alone). The expert
    plans again from wherever the key presses took the arm, as a person looks at the screen again
    before each key; ``step`` is the studio's key step (default the task's bound, the studio's
    default). With ``horizon=1`` a run off the planner's grid mostly bounces between two keys for
    good: the expert's next move is a short step back onto a grid node, a full key step overshoots it,
    and the next move undoes it; the default horizon, :data:`KEY_HORIZON`, looks past that step.
    """

    name = "keyboard"
    keys = True  # its commands are key presses (Hesitant does not jitter them)

    def __init__(self, task: Task = KELLY1996, intent=None, step: float | None = None, horizon: int | None = None):
        from nfarm.expert.planner import Expert

        self.task, self.horizon = task, KEY_HORIZON if horizon is None else int(horizon)
        self.intent = intent if intent is not None else Expert(task)
        self.step = task.max_step if step is None else float(step)
        if not 0 < self.step <= task.max_step:
            raise ValueError(f"the key step must be in (0, {task.max_step}], got {self.step}")
        if self.horizon < 1:
            raise ValueError(f"the horizon must be at least 1, got {self.horizon}")
        if hasattr(self.intent, "chunk_size"):
            self.chunk_size = self.intent.chunk_size

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.horizon == 1:
            return key_press(self.intent.act(obs), self.step)
        return key_press(self.intent.smoothed_moves(obs, self.horizon)[0], self.step)


class Hesitant:
    """A teacher that sometimes pauses, sometimes repeats its previous key, and (a continuous one)
    jitters its commanded step; seeded per run (see the module's docstring).

    Jitter never carries a joint further past a limit than the teacher's own move would (the
    jittered target is clipped to the limits, as the field's commands are); a repeated key can
    (a person's double press at a limit). Its memory row per run: the run's key (from its first
    observation), the step, the last non-zero move.
    """

    def __init__(
        self,
        teacher,
        seed: int = 0,
        pause: float = PAUSE,
        repeat: float = REPEAT,
        jitter: float | None = None,
    ):
        if hasattr(teacher, "start_runs"):
            raise ValueError("a hesitant teacher wraps a teacher without memory")
        if min(pause, repeat) < 0 or pause + repeat > 1:
            raise ValueError("pause and repeat must be chances that add up to at most 1")
        self.teacher, self.seed, self.pause, self.repeat = teacher, int(seed), float(pause), float(repeat)
        self.jitter = (0.0 if getattr(teacher, "keys", False) else JITTER) if jitter is None else float(jitter)
        self.task = teacher.task
        self.name = f"{teacher.name}-hesitant"
        if hasattr(teacher, "chunk_size"):
            self.chunk_size = teacher.chunk_size

    def start_runs(self, n: int) -> np.ndarray:
        return np.zeros((n, 5))

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs, memory = np.asarray(obs, dtype=float), np.array(memory, dtype=float)
        fresh = memory[:, 1] == 0
        memory[fresh, 0] = [_run_key(row) for row in obs[fresh]]
        draws = [np.random.default_rng([self.seed, int(key), int(t)]) for key, t in memory[:, :2]]
        chance = np.array([rng.random() for rng in draws])
        normal = np.array([rng.standard_normal(3) for rng in draws]).reshape(len(obs), 3)
        move = np.asarray(self.teacher.act(obs), dtype=float)
        if self.jitter:
            theta, task = obs[:, :3], self.task
            low, high = np.minimum(task.qlim[:, 0], theta + move), np.maximum(task.qlim[:, 1], theta + move)
            move = np.clip(theta + move * (1 + self.jitter * normal), low, high) - theta
        move = np.clip(move, -self.task.max_step, self.task.max_step)
        last = memory[:, 2:5]
        pause = chance < self.pause
        repeat = ~pause & (chance < self.pause + self.repeat) & np.any(last != 0, axis=-1)
        move = np.where(pause[:, None], 0.0, np.where(repeat[:, None], last, move))
        memory[:, 1] += 1
        memory[:, 2:5] = np.where(np.any(move != 0, axis=-1)[:, None], move, last)
        return move, memory


def _run_key(first_obs: np.ndarray) -> int:
    """A run's key from its first observation (its scenario): 48 bits, exact as a float."""
    digest = hashlib.blake2b(np.ascontiguousarray(first_obs, dtype=float).tobytes(), digest_size=6).digest()
    return int.from_bytes(digest, "little")
