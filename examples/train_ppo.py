"""Train PPO (stable-baselines3) on nfarm/Kelly1996-v0, then compare it with an nfarm policy.

    pip install 'nfarm[rl]'
    python examples/train_ppo.py --steps 200000 --seed 0

PPO learns from the documented shaped reward only; nfarm policies drive the same
environment through ``policy.act``. Both are judged on the same seeded episodes.
"""

from __future__ import annotations

import argparse
from collections import Counter

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import nfarm


def outcomes(act, episodes: int, seed: int) -> Counter:
    """Outcome counts of ``act(obs) -> action`` over ``episodes`` seeded episodes."""
    env = gym.make(nfarm.ENV_ID)
    counts: Counter = Counter()
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                counts[info["outcome"]] += 1
                break
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="PPO training steps")
    parser.add_argument("--envs", type=int, default=8, help="parallel environments")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", default="field", help="nfarm policy to compare with (name or model file)")
    args = parser.parse_args()

    env = make_vec_env(nfarm.ENV_ID, n_envs=args.envs, seed=args.seed)
    agent = PPO("MlpPolicy", env, seed=args.seed, device="cpu", verbose=0)
    agent.learn(total_timesteps=args.steps, progress_bar=False)

    first = 10_000 + args.seed  # evaluation episodes the training never drew on purpose
    ppo = outcomes(lambda obs: agent.predict(obs, deterministic=True)[0], args.episodes, first)
    policy = nfarm.load_policy(args.policy)
    baseline = outcomes(lambda obs: policy.act(obs[None])[0], args.episodes, first)
    for name, counts in ((f"PPO ({args.steps} steps)", ppo), (policy.name, baseline)):
        print(f"{name:>24}: " + ", ".join(f"{o} {counts[o]}" for o in nfarm.OUTCOMES))


if __name__ == "__main__":
    main()
