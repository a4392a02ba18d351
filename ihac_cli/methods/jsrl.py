"""JSRL, Jump-Start RL (Uchendu et al., ICML 2023), with the LLM teacher as its guide policy.

Every episode, the teacher (π_LLM: its option through the ActionNet) acts for the first h
steps and the student for the rest; only the student's steps train its policy (PPO), the
critic learns from every step. h starts at the guide's horizon, JSRL's H: the longest
episode of the first iteration, which the teacher plays alone, so that at stage 0 the teacher
plays every episode to its end and the stage's success is the teacher's. It steps down by a
tenth of that per curriculum stage, whenever the success of the episodes the two play together
over the stage's last ``WINDOW`` iterations holds at the best such success so far (within
``TOLERANCE``): JSRL's criterion, on the combined policy whose horizon is being shortened.
(With h0 = the teacher's mean episode length instead, stage 0 left the student to finish half
the episodes, so the reference success was the student's own, about 0.3 on KeyInBox, and the
curriculum ran h down to 0 by iteration 1,055 with the student never succeeding alone:
docs/results.md.) At h = 0 it is plain PPO. The teacher is asked only for the steps it acts, so the
ledger bills exactly those. The prompt is IHAC's, so that beside IHAC only the use of the
teacher differs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import Method, Switches

STAGES = 10  # curriculum stages from h0 down to 0 (JSRL's "n")
WINDOW = 5  # iterations of a stage whose training success is averaged
TOLERANCE = 0.05  # a stage passes when its success is at least (1 - TOLERANCE) x the best


class JSRL(Method):
    name = "jsrl"
    label = "JSRL"
    summary = "Jump-Start RL: the teacher acts for the first h steps of each episode, h shrinking on a curriculum"
    switches = Switches(llm=True, prompt="ihac", sampling="none", il="off", distill=False, critic="v")
    order = 35
    metric_columns = ("jsrl_horizon",)

    @staticmethod
    def horizon(memory: dict[str, Any], max_steps: int) -> int:
        """h for the next rollout: the whole episode until the first rollout has measured h0."""
        if "h0" not in memory:
            return max_steps
        return round(memory["h0"] * (1 - memory["stage"] / STAGES))

    def collect(self, algo: Any, envs: Any, state: Any, teacher: Any, cfg: Any, iteration: int,
                memory: dict[str, Any]) -> Any:
        h = self.horizon(memory, algo.buffer.capacity)
        memory["h"] = h
        stats = yield from algo.rollout(envs, state, teacher, teacher_acts=lambda s: s.ep_length < h)
        summary = stats.summary()
        if "h0" not in memory:  # the teacher played every step: its horizon
            memory.update(h0=max(stats.lengths or [algo.buffer.size]), stage=0, best=None, recent=[])
        elif h > 0 and summary["episodes"]:
            self._advance(memory, summary["success_rate"])
        return stats

    @staticmethod
    def _advance(memory: dict[str, Any], success: float) -> None:
        recent = [*memory["recent"], success][-WINDOW:]
        memory["recent"] = recent
        if len(recent) < WINDOW:
            return
        score = float(np.mean(recent))
        best = memory["best"]
        if best is None or score >= (1 - TOLERANCE) * best:
            memory.update(best=score if best is None else max(best, score), stage=memory["stage"] + 1, recent=[])

    def update(self, algo: Any, state: Any, cfg: Any, iteration: int, memory: dict[str, Any]) -> Any:
        losses = yield from algo.update_steps(student_steps_only=True)
        if cfg.aux_every:
            losses.update(algo.auxiliary())
        return {**losses, "jsrl_horizon": memory["h"]}

    def status(self, cfg: Any, iteration: int, memory: dict[str, Any]) -> str:
        return f"h {memory.get('h', '?')} stage {memory.get('stage', 0)}/{STAGES}"
