"""stable-baselines3's PPO and SAC trained on ``nfarm/Kelly1996-v0`` with its documented reward
(nfarm.apps.env: 10 per metre closer to the goal, -0.01 a step, +10 on success, -10 on a collision or
a joint limit; 400 steps, then a truncation, which SB3 bootstraps).

Settings a user of SB3 would apply, as its documentation advises: actions rescaled to [-1, 1]
(``RescaleAction``; the environment's own box is +-0.05 rad), and for PPO observations and
rewards normalised (``VecNormalize``); the rest are SB3's defaults (docs/peers.md lists them).
Each seed's learning curve is the success of its deterministic policy on the run's curve
scenarios every ``eval_every`` environment steps.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from nfarm.peers.common import Context, ScaledPolicy, success_rate
from nfarm.running.rollout import rollout


def make_agent(peer: str, settings: dict[str, Any], seed: int) -> Any:
    import gymnasium as gym
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    import nfarm

    def scaled(env: gym.Env) -> gym.Env:
        return RescaleAction(env, -1.0, 1.0)

    if peer == "ppo":
        env = make_vec_env(nfarm.ENV_ID, n_envs=settings["n_envs"], seed=seed, wrapper_class=scaled)
        env = VecNormalize(env, norm_obs=True, norm_reward=True)
        return PPO("MlpPolicy", env, n_steps=settings["n_steps"], seed=seed, device="cpu", verbose=0)
    env = make_vec_env(nfarm.ENV_ID, n_envs=1, seed=seed, wrapper_class=scaled)
    return SAC("MlpPolicy", env, learning_starts=settings["learning_starts"], seed=seed, device="cpu", verbose=0)


def as_policy(peer: str, agent: Any) -> ScaledPolicy:
    """The agent's deterministic action, through its observation normalisation where it has one."""
    normalise = agent.get_vec_normalize_env()

    def predict(obs: np.ndarray) -> np.ndarray:
        if normalise is not None:
            obs = normalise.normalize_obs(obs)
        return agent.predict(obs, deterministic=True)[0]

    return ScaledPolicy(peer, predict)


def run(peer: str, settings: dict[str, Any], context: Context) -> dict[str, Any]:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)  # small networks: one thread beats two shared ones (docs/peers.md)
    curve_set = context.curve_scenarios(settings["curve_scenarios"])
    curve: list[dict[str, Any]] = []
    files, per_seed = [], []

    class Curve(BaseCallback):
        def __init__(self, seed: int):
            super().__init__()
            self.seed, self.next_at = seed, settings["eval_every"]

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += settings["eval_every"]
                rate = success_rate(as_policy(peer, self.model), curve_set, context.task)
                curve.append({"x": int(self.num_timesteps), "success": rate, "seed": self.seed, "on": "curve"})
            return True

    for index in range(settings["seeds"]):
        seed = context.seed + index
        start = time.perf_counter()
        agent = make_agent(peer, settings, seed)
        agent.learn(total_timesteps=settings["env_steps"], callback=Curve(seed), progress_bar=False)
        trained = time.perf_counter() - start
        policy = as_policy(peer, agent)
        mine = [p for p in curve if p["seed"] == seed]
        if not mine or mine[-1]["x"] < agent.num_timesteps:  # the trained agent's own point
            rate = success_rate(policy, curve_set, context.task)
            curve.append({"x": int(agent.num_timesteps), "success": rate, "seed": seed, "on": "curve"})
        files.append(context.save(rollout(policy, context.scenarios, task=context.task), index))
        per_seed.append({"seed": seed, "env_steps": int(agent.num_timesteps), "training_seconds": trained})
        context.say(f"seed {seed}: {agent.num_timesteps} env steps in {trained:.0f} s")
    return {
        "files": files,
        "used": {"env_steps": per_seed[0]["env_steps"], "training_seconds": per_seed[0]["training_seconds"]},
        "seeds": per_seed,
        "curve_axis": "env_steps",
        "curve": sorted(curve, key=lambda p: (p["seed"], p["x"])),
        "reward": "nfarm.apps.env: 10 * (d(t) - d(t+1)) - 0.01, +10 on success, -10 on collision or joint_limit",
        "note": "actions rescaled to [-1, 1]; PPO with VecNormalize (observations and rewards); other settings "
        "SB3's defaults; evaluation deterministic",
    }
