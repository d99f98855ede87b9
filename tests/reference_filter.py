"""The sensor filter as it was written in NumPy (nfarm.world.noise.SensorFilter before its kernels,
commit 525c053), a reference for tests: the compiled filter must make the same decisions."""

from __future__ import annotations

import numpy as np

from nfarm.control.heuristics import within_limits
from nfarm.control.reactive import LAYER_SETTINGS
from nfarm.world.noise import FILTER_COLUMNS, LIMIT_SIGMAS, PRIOR, SETTLE_READINGS, SensorFilter
from nfarm.world.task import check_obs


class NumpyFilter(SensorFilter):
    """SensorFilter's estimate, limit margin and keep_clear, array by array."""

    def estimate(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs, memory = check_obs(obs), np.asarray(memory, dtype=float)
        count = memory[:, 10:11]
        predicted = memory[:, 0:3] + memory[:, 3:6]
        surprise = memory[:, 11:12] + np.where(
            count > 0, np.sum((obs[:, :3] - predicted) ** 2, axis=1, keepdims=True), 0
        )
        theta = np.where(count > 0, predicted + (obs[:, :3] - predicted) / (count + 1), obs[:, :3])
        theta = np.clip(theta, self.task.qlim[:, 0], self.task.qlim[:, 1])
        end = self.task.fkine(theta)
        obstacle_sum = memory[:, 6:8] + obs[:, 3:5] + end
        goal_sum = memory[:, 8:10] + obs[:, 5:7] + end
        seen = count + 1
        filtered = self.task.observe(theta, obstacle_sum / seen, goal_sum / seen)
        reading = obs[:, 3:5] + end
        squares = memory[:, 12:13] + np.sum(reading**2, axis=1, keepdims=True)
        after = np.concatenate([theta, np.zeros_like(theta), obstacle_sum, goal_sum, seen, surprise, squares], axis=1)
        return filtered, after

    def limit_margin(self, state: np.ndarray) -> np.ndarray:
        seen, surprise = state[:, 10:11], state[:, 11:12]
        sigma = np.sqrt(surprise / np.maximum(3 * (seen - 1), 1) / (1 + 1 / np.maximum(seen - 1, 1)))
        return LIMIT_SIGMAS * sigma / np.sqrt(state[:, 10:11])

    def keep_clear(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        seen, theta = state[:, 10:11], state[:, 0:3]
        obstacle = state[:, 6:8] / seen
        spread = (state[:, 12:13] - np.sum(state[:, 6:8] ** 2, axis=1, keepdims=True) / seen) / np.maximum(
            2 * (seen - 1), 1
        )
        variance = np.maximum(spread, 0.0)
        variance[seen[:, 0] == 1] = PRIOR.sigma_p**2 + (self.task.reach * PRIOR.sigma_theta) ** 2
        unsure = seen[:, 0] < SETTLE_READINGS
        margin = (LIMIT_SIGMAS * np.sqrt(variance / seen))[:, 0]
        radius = self.task.obstacle_radius + self.margin
        fractions = np.array([0.0, 1.0, *LAYER_SETTINGS.shorter, 0.0])
        probes = theta[:, None, :] + fractions[None, :, None] * action[:, None, :]
        clear = self.task.clearance(probes, obstacle[:, None, :])
        now, after = clear[:, :1], clear[:, 1:]
        fine = (after >= radius + margin[:, None]) | ((after >= now) & ~unsure[:, None]) | (margin[:, None] == 0)
        fine[:, -1] = True
        return fractions[1:][np.argmax(fine, axis=1)][:, None] * action

    def act_with_memory(self, obs: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        filtered, state = self.estimate(obs, memory)
        inner = np.asarray(memory, dtype=float)[:, FILTER_COLUMNS:]
        if hasattr(self.policy, "act_with_memory"):
            action, inner = self.policy.act_with_memory(filtered, inner)
        else:
            action = self.policy.act(filtered)
        action = np.clip(np.asarray(action, dtype=float), -self.task.max_step, self.task.max_step)
        action = within_limits(state[:, 0:3], action, self.task, margin=self.limit_margin(state))
        action = self.keep_clear(state, action)
        state[:, 3:6] = action
        return action, np.concatenate([state, np.asarray(inner, dtype=float)], axis=1)
