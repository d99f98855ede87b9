"""The task of TASK.md as a Gymnasium environment, ``nfarm/Kelly1996-v0``, single and vectorised,
and its variants ``nfarm/Kelly1996Clutter-v0`` and ``nfarm/Kelly1996Moving-v0`` (``task=``).

Registered on ``import nfarm`` when Gymnasium is installed (``pip install 'nfarm[gym]'``).
The rules are ``nfarm.world.task``'s and the step rule is ``nfarm.running.rollout``'s, so an
episode through the environment is the run ``nfarm rollout`` makes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nfarm.errors import InputError
from nfarm.running.rollout import legal_step
from nfarm.world.noise import Noise, NoisySensor
from nfarm.world.scenarios import Scenarios, parse_scenarios, sample_scenarios
from nfarm.world.task import KELLY1996, OUTCOMES, RUNNING, SUCCESS, Task, task_named

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.utils import seeding
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as exc:  # pragma: no cover - the message is the point
    raise ImportError("nfarm.apps.env needs Gymnasium: pip install 'nfarm[gym]'") from exc

PROGRESS_GAIN = 10.0  # reward per metre the end-effector comes closer to the goal
STEP_COST = 0.01  # reward lost every step
SUCCESS_BONUS = 10.0  # reward on reaching the goal
FAILURE_PENALTY = 10.0  # reward lost on a collision or a joint limit
RUNNING_NAME = "running"  # info["outcome"] while the episode goes on


def observation_space(task: Task = KELLY1996, noise: Noise | None = None) -> spaces.Box:
    """theta within the limits (give or take the last step, which may cross one); the relative
    positions within twice the reach, as obstacle and goal must lie within the reach (plus, in a
    moving world, the farthest they travel); with ``noise``, each widened by eight of its standard
    deviations."""
    span = 2 * task.reach + task.max_steps * task.max_speed
    low = np.concatenate([task.qlim[:, 0] - task.max_step, np.full(4, -span)])
    high = np.concatenate([task.qlim[:, 1] + task.max_step, np.full(4, span)])
    if noise is not None:
        low, high = low - 8 * noise.scale, high + 8 * noise.scale
    return spaces.Box(low, high, dtype=np.float64)


def action_space(task: Task = KELLY1996) -> spaces.Box:
    return spaces.Box(-task.max_step, task.max_step, (3,), dtype=np.float64)


class ArmEnv(gym.Env):
    """Reach past a disk obstacle with a planar three-link arm (Kelly, Challoo et al. 1996; TASK.md).

    ## Observation: ``Box(float64, (7,))``, TASK.md's inputs in their order
    | index | value | unit |
    |---|---|---|
    | 0-2 | theta1, theta2, theta3 | rad |
    | 3-4 | xo - xe, yo - ye (obstacle centre relative to the end-effector) | m |
    | 5-6 | xg - xe, yg - ye (goal relative to the end-effector) | m |

    ## Action: ``Box(-0.05, 0.05, (3,), float64)``
    delta theta per joint [rad], clipped to the box; theta(t+1) = theta(t) + delta theta,
    applied as ``nfarm rollout`` does (an ulp short where rounding would exceed the bound).
    Any nfarm policy drives it: ``policy.act(obs[None])[0]``, or with a model's ``escape``
    heuristic, ``action, memory = policy.act_with_memory(obs[None], memory)`` from
    ``memory = policy.start_runs(1)``.

    ## Start: ``reset(seed=..., options={"scenario": {...}})``
    a scenario in TASK.md's JSON form (``{"id", "theta0", "obstacle", "goal"}``, obstacle and
    goal within the reach), or else one drawn by TASK.md's generator from ``self.np_random``;
    ``reset(seed=S)`` draws the scenario ``nfarm scenarios --n 1 --seed S`` writes.

    ## Reward
    ``10 * (d(t) - d(t+1)) - 0.01`` with d the end-effector's distance to the goal [m],
    plus 10 on success and minus 10 on a collision or a joint limit.

    ## Episode end
    ``terminated`` on success, collision or joint_limit (judged in TASK.md's order);
    ``truncated`` after 400 steps (timeout). ``info``: ``outcome`` (TASK.md's name, or
    "running"), ``is_success``, ``theta`` (3,), ``steps`` and ``scenario`` (TASK.md's form).

    ``render_mode="rgb_array"``: the arm, obstacle, goal and the end-effector's path so far.

    ## Variants: ``task="kelly1996-clutter"`` or ``"kelly1996-moving"`` (TASK.md)
    the world of that variant (its scenario form in ``options`` and ``info``); the observation's
    obstacle is the one nearest to the arm, and obstacle and goal where they are at this step.

    ## Sensor noise: ``noise=Noise(sigma_theta, sigma_p)``
    the observation is the noisy one (TASK.md, "Sensor noise"); ``info["true_obs"]`` holds
    the true one, and the episode is judged on the true state. ``reset(seed=S)`` seeds the
    noise as ``nfarm rollout --noise-seed S`` does the first scenario of a file, so with
    the same policy the episode is that run; an unseeded reset draws the noise seed from
    ``self.np_random``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, render_mode: str | None = None, task: Task | str = KELLY1996, noise: Noise | None = None):
        task = task_named(task) if isinstance(task, str) else task
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise InputError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if noise is not None and not isinstance(noise, Noise):
            raise InputError(f"noise must be an nfarm.world.noise.Noise or None, got {type(noise).__name__}")
        self.task = task
        self.noise = noise
        self._sensor: NoisySensor | None = None
        self.render_mode = render_mode
        self.observation_space = observation_space(task, noise)
        self.action_space = action_space(task)
        self._scenario: Scenarios | None = None
        self._path: list[np.ndarray] = []
        self._outcome = RUNNING_NAME
        self._canvas: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._scenario = start_scenario(options, self.np_random, self.task)
        if self.noise is not None:
            noise_seed = seed if seed is not None else int(self.np_random.integers(2**63))
            self._sensor = NoisySensor(self.noise, noise_seed, np.zeros(1, dtype=np.int64))
        self._path = [self._scenario.theta0[0].copy()]
        self._outcome = RUNNING_NAME
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._scenario is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._outcome != RUNNING_NAME:
            raise gym.error.ResetNeeded(f"the episode has ended ({self._outcome}); call reset()")
        theta, reward, code, truncated = transition(
            self.task, self._path[-1][None], _actions(action, 1), self._scenario, np.array([len(self._path) - 1])
        )
        self._path.append(theta[0])
        terminated = bool(code[0] != RUNNING)
        if terminated or truncated[0]:
            self._outcome = OUTCOMES[code[0]] if terminated else "timeout"
        return self._obs(), float(reward[0]), terminated, bool(truncated[0]), self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._scenario is None:
            return None
        if self._canvas is None:
            from nfarm.running.plots import RunCanvas

            self._canvas = RunCanvas(self.task)
        caption = f"step {len(self._path) - 1}" + ("" if self._outcome == RUNNING_NAME else f": {self._outcome}")
        outcome = None if self._outcome == RUNNING_NAME else self._outcome
        return self._canvas.frame(
            np.array(self._path), *drawn_world(self._scenario, len(self._path) - 1), caption, outcome
        )

    def _true_obs(self) -> np.ndarray:
        return self._scenario.observe(self.task, self._path[-1], len(self._path) - 1, 0)

    def _obs(self) -> np.ndarray:
        obs = self._true_obs()
        if self._sensor is None:
            return obs
        return self._sensor.read(obs[None], np.zeros(1, dtype=np.int64), len(self._path) - 1)[0]

    def _info(self) -> dict[str, Any]:
        info = episode_info(self._scenario, self._path[-1], self._outcome, len(self._path) - 1, self.task)
        if self._sensor is not None:
            info["true_obs"] = self._true_obs()
        return info


class ArmVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`ArmEnv` stepped together in NumPy (``gymnasium.make_vec``).

    Sub-environment i behaves as ``ArmEnv`` reset with seed ``seed + i``, as in
    ``SyncVectorEnv``, and an ended sub-environment restarts on the next step (next-step
    autoreset: that step ignores its action and returns the new start, reward 0).
    ``noise=`` as for :class:`ArmEnv`, each sub-environment with its own noise.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        task: Task | str = KELLY1996,
        noise: Noise | None = None,
    ):
        task = task_named(task) if isinstance(task, str) else task
        if noise is not None and not isinstance(noise, Noise):
            raise InputError(f"noise must be an nfarm.world.noise.Noise or None, got {type(noise).__name__}")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise InputError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise InputError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.num_envs, self.task, self.render_mode = num_envs, task, render_mode
        self.noise = noise
        self._sensors: list[NoisySensor | None] = [None] * num_envs
        self.single_observation_space = observation_space(task, noise)
        self.single_action_space = action_space(task)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._scenarios: list[Scenarios] = []
        self._paths: list[list[np.ndarray]] = []
        self._outcomes = [RUNNING_NAME] * num_envs
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._canvases: list[Any] = []

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InputError(f"reset got {len(seeds)} seeds for {self.num_envs} environments")
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._scenarios = [start_scenario(options, rng, self.task) for rng in self._rngs]
        self._sensors = [self._sensor(i, s) for i, s in enumerate(seeds)]
        self._paths = [[s.theta0[0].copy()] for s in self._scenarios]
        self._outcomes = [RUNNING_NAME] * self.num_envs
        self._autoreset[:] = False
        infos: dict[str, Any] = {}
        for i in range(self.num_envs):
            infos = self._add_info(infos, self._info(i), i)
        return self._obs(), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if not self._scenarios:
            raise gym.error.ResetNeeded("call reset() before step()")
        n = self.num_envs
        actions = _actions(actions, n)
        live = np.flatnonzero(~self._autoreset)
        reward = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(self._autoreset):
            self._scenarios[i] = start_scenario(None, self._rngs[i], self.task)
            self._sensors[i] = self._sensor(i, None)
            self._paths[i] = [self._scenarios[i].theta0[0].copy()]
            self._outcomes[i] = RUNNING_NAME
        if len(live):
            together = Scenarios.concatenate([self._scenarios[i] for i in live])
            theta = np.stack([self._paths[i][-1] for i in live])
            steps = np.array([len(self._paths[i]) - 1 for i in live])
            theta, reward[live], code, truncated[live] = transition(self.task, theta, actions[live], together, steps)
            terminated[live] = code != RUNNING
            for k, i in enumerate(live):
                self._paths[i].append(theta[k])
                if terminated[i] or truncated[i]:
                    self._outcomes[i] = OUTCOMES[code[k]] if terminated[i] else "timeout"
        self._autoreset = terminated | truncated
        infos: dict[str, Any] = {}
        for i in range(n):
            infos = self._add_info(infos, self._info(i), i)
        return self._obs(), reward, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array" or not self._scenarios:
            return None
        from nfarm.running.plots import RunCanvas

        while len(self._canvases) < self.num_envs:
            self._canvases.append(RunCanvas(self.task))
        frames = []
        for i, (canvas, path, s) in enumerate(zip(self._canvases, self._paths, self._scenarios, strict=False)):
            done = "" if self._outcomes[i] == RUNNING_NAME else f": {self._outcomes[i]}"
            outcome = None if self._outcomes[i] == RUNNING_NAME else self._outcomes[i]
            frames.append(
                canvas.frame(np.array(path), *drawn_world(s, len(path) - 1), f"step {len(path) - 1}{done}", outcome)
            )
        return tuple(frames)

    def _sensor(self, i: int, seed: int | None) -> NoisySensor | None:
        """Sub-environment i's noise for its new episode, seeded as :meth:`ArmEnv.reset` seeds it."""
        if self.noise is None:
            return None
        noise_seed = seed if seed is not None else int(self._rngs[i].integers(2**63))
        return NoisySensor(self.noise, noise_seed, np.zeros(1, dtype=np.int64))

    def _true_obs(self) -> np.ndarray:
        together = Scenarios.concatenate(self._scenarios)
        theta = np.stack([p[-1] for p in self._paths])
        return together.observe(self.task, theta, np.array([len(p) - 1 for p in self._paths]))

    def _obs(self) -> np.ndarray:
        obs = self._true_obs()
        if self.noise is None:
            return obs
        one = np.zeros(1, dtype=np.int64)
        return np.concatenate(
            [sensor.read(obs[i : i + 1], one, len(self._paths[i]) - 1) for i, sensor in enumerate(self._sensors)]
        )

    def _info(self, i: int) -> dict[str, Any]:
        path = self._paths[i]
        info = episode_info(self._scenarios[i], path[-1], self._outcomes[i], len(path) - 1, self.task)
        if self.noise is not None:
            info["true_obs"] = self._scenarios[i].observe(self.task, path[-1], len(path) - 1, 0)
        return info


def transition(
    task: Task, theta: np.ndarray, action: np.ndarray, scenarios: Scenarios, steps: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One step of n episodes: new theta (n, 3), reward (n,), outcome code (n,), truncated (n,)."""
    new = legal_step(theta, np.clip(action, -task.max_step, task.max_step), task.max_step)
    obstacles, goal = scenarios.world(steps + 1)  # theta(t+1) is judged against the world at t+1
    code = task.judge_among(new, obstacles, goal)
    before = np.linalg.norm(task.fkine(theta) - scenarios.world(steps)[1], axis=-1)
    after = np.linalg.norm(task.fkine(new) - goal, axis=-1)
    reward = PROGRESS_GAIN * (before - after) - STEP_COST
    reward = reward + np.where(code == SUCCESS, SUCCESS_BONUS, 0.0)
    reward = reward - np.where((code != RUNNING) & (code != SUCCESS), FAILURE_PENALTY, 0.0)
    truncated = (code == RUNNING) & (steps + 1 >= task.max_steps)
    return new, reward, code, truncated


def start_scenario(options: dict[str, Any] | None, rng: np.random.Generator, task: Task = KELLY1996) -> Scenarios:
    """The scenario ``options["scenario"]`` gives (TASK.md's form, validated), or one drawn with ``rng``."""
    options = options or {}
    unknown = set(options) - {"scenario"}
    if unknown:
        raise InputError(f"reset options: unknown key(s) {sorted(unknown)}; the only one is 'scenario'")
    if "scenario" not in options:
        return sample_scenarios(1, rng=rng, task=task)
    scenario = parse_scenarios({"task": task.name, "scenarios": [options["scenario"]]}, "options['scenario']", task)
    for name, points in (("obstacles" if task.several else "obstacle", scenario.obstacles[0]), ("goal", scenario.goal)):
        if np.any(np.linalg.norm(points, axis=-1) > task.reach):
            raise InputError(f"options['scenario']: '{name}' lies beyond the arm's reach ({task.reach} m)")
    return scenario


def drawn_world(scenario: Scenarios, t: int) -> tuple[np.ndarray, np.ndarray]:
    """The obstacles (k, 2) and the goal (2,) of a scenario (a batch of one) as they stand at step t."""
    obstacles, goal = scenario.world(t, 0)
    return obstacles[: scenario.obstacle_count[0]], goal


def episode_info(scenario: Scenarios, theta: np.ndarray, outcome: str, steps: int, task: Task) -> dict[str, Any]:
    return {
        "outcome": outcome,
        "is_success": outcome == "success",
        "theta": theta.copy(),
        "steps": steps,
        "scenario": scenario.to_json(task)["scenarios"][0],
    }


def _actions(action: Any, n: int) -> np.ndarray:
    try:
        out = np.asarray(action, dtype=float).reshape(n, 3)
    except (TypeError, ValueError):
        raise InputError(f"action must hold {n} x 3 numbers, got {np.shape(action)}") from None
    if not np.all(np.isfinite(out)):
        raise InputError("action must be finite (no NaN or infinity)")
    return out
