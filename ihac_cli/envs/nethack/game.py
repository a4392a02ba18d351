"""MiniHack tasks behind one gymnasium env: seeded, replayable, with NetHack's quirks handled.

- Seeding: ``reset(seed=...)`` does not seed NetHack's own generators, and a seed set with
  ``nle.seed`` holds for one reset only. The env draws (core, disp, lgen) for every episode
  from its own generator, seeded by ``reset(seed=s)``, and seeds NetHack before every reset.
- Episode ends: NLE reports its step limit as terminated with end status ABORTED; here that
  is a truncation. At any end NLE has already quit the game and its observation is the
  post-game screen (glyphs and stats zeroed), so the final observation returned is the last
  one of the game itself.
- NLE reuses its arrays; every observation returned is a fresh copy.
- NLE envs cannot be pickled. Pickling this env records how to rebuild it (its arguments,
  the episode's NetHack seeds, the actions taken since the episode began and the generator's
  state); unpickling re-seeds NetHack and replays those actions, so a checkpoint holding the
  envs resumes the very same games (``--resume`` is exact, as for the other families).
"""

from __future__ import annotations

import hashlib
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ...errors import EnvFailure, UserError
from . import layout

OBS_KEYS = ("glyphs", "blstats", "message", "inv_strs", "inv_letters")
#: Action names as the options and the docs say them (FIRE is sent for its key, 'f').
ACTION_NAMES = {"N": "north", "E": "east", "S": "south", "W": "west", "NE": "northeast", "SE": "southeast",
                "SW": "southwest", "NW": "northwest", "QUAFF": "quaff", "FIRE": "f"}
MOVE_NAMES = ("north", "east", "south", "west", "northeast", "southeast", "southwest", "northwest")
ABORTED, DEATH, TASK_SUCCESSFUL = -1, 1, 2  # nle StepStatus values


#: The policy's actions per task: the smallest set that solves it.
TASK_ACTIONS = {"LavaCross": MOVE_NAMES + ("quaff", "f"), "Monster": MOVE_NAMES}


def action_names(task: str) -> tuple[str, ...]:
    return TASK_ACTIONS[task]


#: The rewards a NetHack run can train on: MiniHack's own ("task": +1 on success, and
#: -0.01 for every step in which game time does not advance: bumping into a wall, a prompt),
#: or the same without that step penalty ("no-step-penalty"), which takes away the incentive
#: to end a failing episode early (a quick death in LavaCross's lava scores 0, above flailing).
REWARDS = ("task", "no-step-penalty")


def _make_minihack(task: str, max_steps: int, reward: str = "task"):
    with warnings.catch_warnings():  # minihack 1.0.2 imports the deprecated pkg_resources
        warnings.simplefilter("ignore", UserWarning)
        import minihack  # noqa: F401  (registers MiniHack's ids)
    from nle import nethack

    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
    penalty = {"penalty_step": 0.0} if reward == "no-step-penalty" else {}
    # fix_moon_phase: otherwise NetHack reads the real clock (full moon: +1 Luck and a message;
    # Friday 13th, night), and one seed would give different games on different days.
    if task == "LavaCross":
        from minihack.envs.skills_lava import MiniHackLCLevitatePotionInv

        # 8 moves, quaff, and 'f': the potion's letter at the game's "What do you want to
        # drink?" prompt (NLE's action codes are ASCII, so FIRE is the key 'f'). The potion is
        # always item f here (the Caveman's sixth item).
        actions = (*nethack.CompassDirection, nethack.Command.QUAFF, nethack.Command.FIRE)
        return MiniHackLCLevitatePotionInv(observation_keys=OBS_KEYS, actions=actions, max_episode_steps=max_steps,
                                           fix_moon_phase=True, **penalty)
    if task == "Monster":
        from minihack.envs.room import MiniHackRoom

        # §4.3: a 10x10 room, two monsters chasing the agent, stairs to reach; the paper's
        # example prompt shows a Rogue. Moving into a monster attacks it.
        return MiniHackRoom(size=10, n_monster=2, random=True, observation_keys=OBS_KEYS,
                            character="rog-hum-cha-mal", max_episode_steps=max_steps, fix_moon_phase=True, **penalty)
    raise ValueError(f"unknown NetHack task {task!r}")


class NetHackEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, task: str = "LavaCross", max_steps: int = 400, reward: str = "task"):
        self._init = {"task": task, "max_steps": max_steps, **({"reward": reward} if reward != "task" else {})}
        self.task, self.max_steps = task, max_steps
        self._nle = _make_minihack(task, max_steps, reward)
        self.action_names = tuple(ACTION_NAMES.get(a.name, a.name.lower()) for a in self._nle.actions)
        assert self.action_names == action_names(task), self.action_names
        self.action_space = spaces.Discrete(len(self._nle.actions))
        self.observation_space = spaces.Box(0, 255, shape=(layout.SIZE,), dtype=np.uint8)
        self._rng = np.random.default_rng()
        self._seeds: tuple[int, int, int] | None = None
        self._done = False
        self._actions: list[int] = []
        self._buf = np.zeros(layout.SIZE, dtype=np.uint8)
        self._last = self._buf.copy()

    # --- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        core, disp, lgen = (int(v) for v in self._rng.integers(0, 2**63, 3))
        self._start(core, disp, lgen)
        return self._last.copy(), {"success": False}

    def step(self, action):
        action = int(action)
        if self._seeds is None or self._done:
            raise RuntimeError("step() outside an episode; call reset() first")
        try:
            obs, reward, done, _, info = self._nle.step(action)
        except Exception as exc:  # the game failed: one line (the trainer says how to resume)
            raise EnvFailure(f"NetHack failed mid-episode ({exc.__class__.__name__}: {exc})") from exc
        self._actions.append(action)
        self._done = bool(done)
        status = int(info.get("end_status", 0))
        terminated = bool(done) and status != ABORTED
        truncated = bool(done) and status == ABORTED
        if not done:
            self._last = layout.pack(obs, self._buf).copy()
        success = status == TASK_SUCCESSFUL
        return self._last.copy(), float(reward), terminated, truncated, {"success": success,
                                                                         "dead": status == DEATH}

    def close(self):
        self._nle.close()

    # --- seeding and replay -------------------------------------------------------------
    def _start(self, core: int, disp: int, lgen: int) -> None:
        try:
            self._nle.seed(core, disp, False, lgen)
            obs, _ = self._nle.reset()
        except Exception as exc:
            raise EnvFailure(f"NetHack failed to start a game ({exc.__class__.__name__}: {exc})") from exc
        self._seeds, self._actions, self._done = (core, disp, lgen), [], False
        self._last = layout.pack(obs, self._buf).copy()

    def __getstate__(self) -> dict[str, Any]:
        return {"init": self._init, "seeds": self._seeds, "actions": list(self._actions),
                "rng": self._rng.bit_generator.state, "np_random": self._np_random,
                "digest": self._digest()}

    def _digest(self) -> str:
        return hashlib.sha256(self._last.tobytes() + bytes([self._done])).hexdigest()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state["init"])
        self._rng.bit_generator.state = state["rng"]
        self._np_random = state["np_random"]
        if state["seeds"] is not None:
            self._start(*state["seeds"])
            try:
                for action in state["actions"]:
                    obs, _, done, _, _ = self._nle.step(action)
                    self._done = bool(done)
                    if not done:
                        self._last = layout.pack(obs, self._buf).copy()
            except Exception as exc:
                raise UserError(f"NetHack failed while replaying a saved game ({exc.__class__.__name__}: {exc}); "
                                "the checkpoint cannot be resumed") from None
            self._actions = list(state["actions"])
            if "digest" in state and self._digest() != state["digest"]:
                raise UserError("replaying a saved NetHack game did not reproduce it (another nle version?); "
                                "the checkpoint cannot be resumed exactly")
