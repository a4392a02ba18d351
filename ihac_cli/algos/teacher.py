"""π_LLM(a|s) = Σ_o P_LLM(o | Trans(s)) · ActionNet(a | o, s), for a batch of observations.

The same Trans, options and ActionNet serve every method, so methods differ only in how
they use this distribution (DESIGN §2). ``smoothing`` mixes in a little of the uniform
action distribution so that KL terms against π_LLM stay finite (the ActionNet is one-hot);
``noise`` mixes uniform noise into the option distribution (the teacher-noise study).
"""

from __future__ import annotations

import numpy as np

from ..envs import Task
from ..llm.gateway import Gateway


class Teacher:
    def __init__(self, task: Task, gateway: Gateway, prompt_task: str | None = None, smoothing: float = 0.01,
                 noise: float = 0.0):
        self.task, self.gateway = task, gateway
        self.prompt_task = prompt_task  # which prompt template (baseline vs IHAC prompt)
        self.smoothing, self.noise = smoothing, noise

    def option_probs(self, obs: np.ndarray) -> tuple[list, np.ndarray]:
        offered = self.task.options(obs)
        labels = [o.label for o in offered]
        probs = self.gateway.option_distribution(self.task, self.task.trans(obs), labels, obs=obs,
                                                 template=self.prompt_task)
        if self.noise:
            probs = (1 - self.noise) * probs + self.noise / len(labels)
        return offered, probs

    def action_probs(self, obs: np.ndarray) -> np.ndarray:
        """π_LLM(·|s) for one observation, shape (n_actions,)."""
        offered, probs = self.option_probs(obs)
        dist = np.zeros(self.task.n_actions)
        for option, p in zip(offered, probs):
            if p > 0:  # the ActionNet plans: skip options the teacher gives no weight
                dist += p * self.task.action_net(option, obs)
        dist = (1 - self.smoothing) * dist + self.smoothing / self.task.n_actions
        return dist / dist.sum()

    def batch(self, obs: np.ndarray) -> np.ndarray:
        return np.stack([self.action_probs(o) for o in obs]).astype(np.float32)
