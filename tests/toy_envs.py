"""Tiny envs with known answers, for testing the learning machinery (not the MiniGrid tasks)."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ContextBandit(gym.Env):
    """One-step episodes: a mark in cell (0, 0) or in cell (1, 1); action 0 is right for the
    first, action 1 for the second."""

    observation_space = spaces.Box(0, 255, shape=(2, 2, 4), dtype=np.uint8)
    action_space = spaces.Discrete(6)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.context = int(self.np_random.integers(2))
        self.obs = np.zeros((2, 2, 4), np.uint8)
        self.obs[self.context, self.context, 0] = 10
        return self.obs.copy(), {}

    def step(self, action):
        correct = int(action) == self.context
        return self.obs.copy(), float(correct), True, False, {"success": bool(correct)}


class AlwaysTruncated(gym.Env):
    """Reward 1 per step, never terminates, truncated after 3 steps; obs counts the steps."""

    observation_space = spaces.Box(0, 255, shape=(2, 2, 4), dtype=np.uint8)
    action_space = spaces.Discrete(6)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        obs = np.zeros((2, 2, 4), np.uint8)
        obs[1, 1, 0] = self.t + 1
        return obs

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, False, self.t >= 3, {"success": False}
