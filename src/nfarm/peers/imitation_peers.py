"""The ``imitation`` library's behaviour cloning (``bc.BC``) and DAgger (``SimpleDAggerTrainer``),
with nfarm's expert as their expert and ``nfarm train-flagship``'s label budget.

imitation 1.0.1 pins Gymnasium ~0.29 and stable-baselines3 ~2.2.1, older than nfarm's, so this
module runs in an environment of its own (``.venv-imitation``, docs/peers.md) and imports no
nfarm module that needs Gymnasium 1: :class:`ArmEnv029` is the task for Gymnasium 0.29, stepped
by nfarm's own rules (``nfarm.running.rollout.legal_step``, ``Task.judge``), its action scaled to [-1, 1].

The expert's label of a state is what ``nfarm train-flagship`` labels with: the planner's mean move over its
next five steps (``Expert.smoothed_moves``, ``nfarm.learning.dagger.LABEL_HORIZON``), divided by 0.05.
Behaviour cloning learns from the expert's own runs from random starts (``samples_from_runs``,
the same labels), at each label count of the budget; DAgger collects its labels with imitation's
own loop (beta from 1 down to 0 over 15 rounds, its default), in ``rounds`` rounds of
``labels / rounds``, and retrains with ``epochs`` passes over all its data each round.
"""

from __future__ import annotations

import tempfile
import time
from typing import Any

import numpy as np

from nfarm.peers.common import Context, ScaledPolicy, success_rate
from nfarm.running.rollout import legal_step, rollout
from nfarm.world.scenarios import sample_scenarios
from nfarm.world.task import KELLY1996, RUNNING, Task

NET = [256, 256]  # the policy network: imitation's default (32, 32) is small for 400k labels
N_ENVS = 8  # DAgger's collection environments (the expert answers them in one batch)


def _spaces(task: Task):
    from gymnasium import spaces

    span = 2 * task.reach
    low = np.concatenate([task.qlim[:, 0] - task.max_step, np.full(4, -span)])
    high = np.concatenate([task.qlim[:, 1] + task.max_step, np.full(4, span)])
    return spaces.Box(low, high, dtype=np.float64), spaces.Box(-1.0, 1.0, (3,), dtype=np.float64)


def _env_class():
    import gymnasium as gym

    class ArmEnv029(gym.Env):
        """TASK.md's task for Gymnasium 0.29: a fresh scenario from TASK.md's generator each reset;
        the action in [-1, 1] per joint times 0.05 rad; ends as nfarm judges. The reward is 0: behaviour
        cloning and DAgger use none."""

        def __init__(self, task: Task = KELLY1996):
            self.task = task
            self.observation_space, self.action_space = _spaces(task)

        def reset(self, *, seed: int | None = None, options: Any = None):
            super().reset(seed=seed)
            self.scenario = sample_scenarios(1, rng=self.np_random, task=self.task)
            self.theta, self.steps = self.scenario.theta0[0].copy(), 0
            return self._obs(), {}

        def step(self, action):
            move = np.clip(np.asarray(action, dtype=float).reshape(3), -1, 1) * self.task.max_step
            self.theta = legal_step(self.theta[None], move[None], self.task.max_step)[0]
            self.steps += 1
            code = int(self.task.judge(self.theta[None], self.scenario.obstacle, self.scenario.goal)[0])
            terminated = code != RUNNING
            truncated = not terminated and self.steps >= self.task.max_steps
            return self._obs(), 0.0, terminated, truncated, {}

        def _obs(self) -> np.ndarray:
            return self.task.observe(self.theta, self.scenario.obstacle[0], self.scenario.goal[0])

    return ArmEnv029


def _expert_policy(task: Task):
    import torch as th
    from stable_baselines3.common.policies import BasePolicy

    from nfarm.expert.planner import Expert
    from nfarm.learning.dagger import LABEL_HORIZON

    observation_space, action_space = _spaces(task)

    class ExpertPolicy(BasePolicy):
        """nfarm's expert as an SB3 policy: its smoothed move, in [-1, 1]."""

        def __init__(self):
            super().__init__(observation_space, action_space)
            self.expert = Expert(task)

        def _predict(self, observation, deterministic: bool = False):
            obs = observation.detach().cpu().numpy().astype(np.float64).reshape(-1, 7)
            moves, _ = self.expert.smoothed_moves(obs, LABEL_HORIZON)
            return th.as_tensor(moves / task.max_step)

    return ExpertPolicy()


def _bc(settings: dict[str, Any], seed: int, logger: Any, task: Task, demonstrations: Any = None):
    from imitation.algorithms import bc
    from stable_baselines3.common.policies import ActorCriticPolicy

    observation_space, action_space = _spaces(task)
    policy = ActorCriticPolicy(observation_space, action_space, lambda _: 1e-3, net_arch=NET)
    return bc.BC(
        observation_space=observation_space,
        action_space=action_space,
        rng=np.random.default_rng(seed),
        policy=policy,
        demonstrations=demonstrations,
        batch_size=settings["batch_size"],
        custom_logger=logger,
        device="cpu",
    )


def _as_policy(peer: str, trainer: Any) -> ScaledPolicy:
    return ScaledPolicy(peer, lambda obs: trainer.policy.predict(obs, deterministic=True)[0])


def _quiet_logger(folder: str):
    from imitation.util import logger

    return logger.configure(folder, format_strs=[])


def run(peer: str, settings: dict[str, Any], context: Context) -> dict[str, Any]:
    import torch as th

    th.manual_seed(context.seed)
    th.set_num_threads(1)  # small networks: one thread beats two shared ones (docs/peers.md)
    with tempfile.TemporaryDirectory(prefix="nfarm-imitation-") as scratch:
        if peer == "imitation-bc":
            return _run_bc(peer, settings, context, scratch)
        return _run_dagger(peer, settings, context, scratch)


def _run_bc(peer: str, settings: dict[str, Any], context: Context, scratch: str) -> dict[str, Any]:
    from imitation.data import types

    from nfarm.expert.planner import Expert
    from nfarm.learning.dagger import LABEL_HORIZON
    from nfarm.learning.demos import samples_from_runs
    from nfarm.running.rollout import default_workers

    task, counts = context.task, sorted(settings["labels"])
    rng = np.random.default_rng([context.seed, 2])
    obs, actions, have = [], [], 0
    while have < counts[-1]:  # the expert's runs from random starts, labelled as nfarm train-flagship labels them
        batch = sample_scenarios(max(8, (counts[-1] - have) // 60), rng=rng, task=task)
        runs = rollout(Expert(task), batch, task=task, workers=default_workers())
        demos = samples_from_runs(runs, batch, task, horizon=LABEL_HORIZON)
        obs.append(demos.obs)
        actions.append(demos.actions / task.max_step)
        have += len(demos)
    obs, actions = np.concatenate(obs)[: counts[-1]], np.concatenate(actions)[: counts[-1]]
    curve_set = context.curve_scenarios(settings["curve_scenarios"])
    curve, trainer, seconds = [], None, 0.0
    for n in counts:
        start = time.perf_counter()
        data = types.Transitions(
            obs=obs[:n],
            acts=actions[:n],
            infos=np.array([{}] * n),
            next_obs=obs[:n],  # unused by behaviour cloning
            dones=np.zeros(n, dtype=bool),
        )
        trainer = _bc(settings, context.seed, _quiet_logger(scratch), task, data)
        trainer.train(n_epochs=settings["epochs"], progress_bar=False)
        seconds = time.perf_counter() - start
        rate = success_rate(_as_policy(peer, trainer), curve_set, task)
        curve.append({"x": int(n), "success": rate, "seed": context.seed, "on": "curve"})
        context.say(f"{n} labels: {100 * rate:.1f}% on the curve scenarios ({seconds:.0f} s of training)")
    runs = rollout(_as_policy(peer, trainer), context.scenarios, task=task)
    return {
        "files": [context.save(runs)],
        "used": {"expert_labels": int(counts[-1]), "training_seconds": seconds},
        "curve_axis": "expert_labels",
        "curve": curve,
        "note": f"imitation bc.BC, policy net {NET}, batch {settings['batch_size']}, {settings['epochs']} epochs, "
        "on the expert's runs from random starts with nfarm fit's labels; a fresh BC per curve point",
    }


def _run_dagger(peer: str, settings: dict[str, Any], context: Context, scratch: str) -> dict[str, Any]:
    from imitation.algorithms.dagger import SimpleDAggerTrainer
    from imitation.data.wrappers import RolloutInfoWrapper
    from stable_baselines3.common.vec_env import DummyVecEnv

    task = context.task
    env_class = _env_class()
    venv = DummyVecEnv([lambda: RolloutInfoWrapper(env_class(task)) for _ in range(N_ENVS)])
    venv.seed(context.seed)
    logger = _quiet_logger(scratch)
    trainer = SimpleDAggerTrainer(
        venv=venv,
        scratch_dir=scratch,
        expert_policy=_expert_policy(task),
        bc_trainer=_bc(settings, context.seed, logger, task),
        rng=np.random.default_rng(context.seed),
        custom_logger=logger,
    )
    per_round = max(1, settings["labels"] // settings["rounds"])
    curve_set = context.curve_scenarios(settings["curve_scenarios"])
    curve, labels, start = [], 0, time.perf_counter()
    train_kwargs = {"n_epochs": settings["epochs"], "progress_bar": False, "log_rollouts_venv": None}
    for _ in range(settings["rounds"]):
        # one DAgger round a call: train() collects at least per_round labels, then retrains on all
        trainer.train(
            per_round, rollout_round_min_timesteps=per_round, rollout_round_min_episodes=1, bc_train_kwargs=train_kwargs
        )
        labels = int(sum(len(t) for t in trainer._all_demos))
        rate = success_rate(_as_policy(peer, trainer), curve_set, task)
        curve.append({"x": labels, "success": rate, "seed": context.seed, "on": "curve"})
        context.say(f"round {trainer.round_num}: {labels} labels, {100 * rate:.1f}% on the curve scenarios")
    seconds = time.perf_counter() - start
    runs = rollout(_as_policy(peer, trainer), context.scenarios, task=task)
    return {
        "files": [context.save(runs)],
        "used": {"expert_labels": labels, "training_seconds": seconds, "rounds": int(trainer.round_num)},
        "curve_axis": "expert_labels",
        "curve": curve,
        "note": f"imitation SimpleDAggerTrainer (default beta schedule), {N_ENVS} environments, policy net {NET}, "
        f"batch {settings['batch_size']}, {settings['epochs']} epochs a round over all data; labels of unreachable "
        "states are the expert's zero move (nfarm fit leaves them out)",
    }
