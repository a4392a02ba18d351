"""Crafter (Hafner 2022) behind gymnasium's API, deterministic, with a symbolic observation.

Upstream ``crafter.Env`` speaks the old gym API (``reset()`` without seed or info, a 4-tuple
``step``) and is not reproducible across processes (danijar/crafter #31, #36): ``_balance_object``
picks the creature to despawn from a ``set`` ordered by object identity (memory addresses),
and the night-time noise of the pixel view draws from the world's RNG, so rendering changes
the dynamics. ``_FixedCrafter`` sorts the creatures by their world index and gives the noise
its own RNG seeded per (seed, episode, step); worlds are generated exactly as upstream does
(the same seed gives the same map).

The policy's observation (``obs_mode="symbolic"``, the CPU default) is one uint8 vector laid
out by :data:`LAYOUT` (see ``layout.py``): a memory of the materials of every cell seen so far,
the creatures in the current view, the inventory, facing, position, sleep and daylight.
``obs_mode="pixels"`` prepends upstream's 64x64x3 image (for pixel networks); Trans, the
options and the ActionNet read only the symbolic part, so they work in both modes.
"""

from __future__ import annotations

from typing import Any

import crafter
import gymnasium as gym
import numpy as np
from crafter import constants, engine, objects
from gymnasium import spaces

from .layout import ACHIEVEMENTS, FACINGS, ITEMS, LAYOUT, MATERIAL_IDS, OBJECT_IDS, PIXELS, VIEW

#: The five achievements of MakeStonePickaxe, in the order the task needs them.
TASK_ACHIEVEMENTS = ("collect_wood", "place_table", "make_wood_pickaxe", "collect_stone", "make_stone_pickaxe")
REWARDS = ("task", "upstream")


class _FixedCrafter(crafter.Env):
    """crafter.Env with danijar/crafter #31 fixed and rendering only when asked."""

    def __init__(self, *args: Any, render: bool = True, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._render = render
        self._local_view._noise = self._noise  # the night noise no longer draws from the world RNG

    def _obs(self):
        return self.render() if self._render else None

    def _noise(self, canvas, amount, stddev):
        rng = np.random.RandomState([self._seed % 2**32, self._episode, self._step or 0])
        noise = rng.uniform(32, 127, canvas.shape[:2])[..., None]
        mask = amount * self._local_view._vignette(canvas.shape, stddev)[..., None]
        return (1 - mask) * canvas + mask * noise

    def _balance_object(self, chunk, objs, *args: Any):
        # Upstream iterates a set ordered by id(): a different creature despawns in every
        # process. Ordering by world index makes it a function of the state.
        index = self._world._obj_map
        return super()._balance_object(chunk, sorted(objs, key=lambda o: int(index[tuple(o.pos)])), *args)


class CrafterEnv(gym.Env):
    """One Crafter task as a gymnasium env: episodes end when ``goal`` is unlocked
    (terminated, success), when the player dies (terminated, failure) or after ``max_steps``
    (truncated). ``reward="task"``: +1 for the first unlock in an episode of each of the
    task's achievements (``goal`` and what leads to it); ``reward="upstream"``: upstream's
    reward (+1 for a step that first unlocks any of the 22 achievements, however many;
    health change / 10)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, max_steps: int = 512, goal: str = "make_stone_pickaxe",
                 task_achievements: tuple[str, ...] = TASK_ACHIEVEMENTS, reward: str = "task",
                 obs_mode: str = "symbolic", render_mode: str | None = None):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        if obs_mode not in ("symbolic", "pixels"):
            raise ValueError(f"obs_mode must be symbolic or pixels, got {obs_mode!r}")
        self.max_steps, self.goal, self.task_achievements = max_steps, goal, task_achievements
        self.reward_kind, self.obs_mode, self.render_mode = reward, obs_mode, render_mode
        self._env = _FixedCrafter(length=max_steps, seed=0, render=obs_mode == "pixels" or render_mode is not None)
        size = LAYOUT.size + (PIXELS if obs_mode == "pixels" else 0)
        self.observation_space = spaces.Box(0, 255, shape=(size,), dtype=np.uint8)
        self.action_space = spaces.Discrete(len(constants.actions))
        self._memory = np.zeros(LAYOUT.map_shape, dtype=np.uint8)
        self._obs = np.zeros(size, dtype=np.uint8)
        self._unlocked: set[str] = set()
        self._last_pixels: np.ndarray | None = None

    # --- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # Upstream derives episode k's world from hash((seed, k)); a seeded reset starts
            # that sequence afresh, so the same seed always gives the same world.
            self._env._seed, self._env._episode = int(seed), 0
        self._last_pixels = self._env.reset()
        self._memory[:] = 0
        self._unlocked = set()
        return self._observe(), self._info()

    def step(self, action):
        if self._env._player is None:
            raise RuntimeError("step() before reset()")
        self._last_pixels, upstream_reward, done, info = self._env.step(int(action))
        player = self._env._player
        unlocked = {k for k, v in player.achievements.items() if v > 0 and k not in self._unlocked}
        self._unlocked |= unlocked
        if self.reward_kind == "upstream":
            reward = float(upstream_reward)
        else:
            reward = float(len(unlocked & set(self.task_achievements)))
        success = self.goal in self._unlocked
        dead = player.health <= 0
        terminated = bool(success or dead)
        truncated = bool(done and not terminated)
        return self._observe(), reward, terminated, truncated, self._info(dead)

    def render(self):
        if self._last_pixels is None:
            self._last_pixels = self._env.render()
        return self._last_pixels

    # --- observation -----------------------------------------------------------------
    def _info(self, dead: bool = False) -> dict[str, Any]:
        inv = self._env._player.inventory
        return {
            "success": self.goal in self._unlocked,
            "dead": dead,
            # Per-achievement outcomes of the episode so far (eval.csv's per-achievement rates).
            "outcomes": {name: name in self._unlocked for name in self.task_achievements},
            "achievements": sorted(self._unlocked),
            "inventory": dict(inv),
        }

    def _observe(self) -> np.ndarray:
        world, player = self._env._world, self._env._player
        px, py = (int(v) for v in player.pos)
        (x0, x1), (y0, y1) = _span(px, VIEW[0], world.area[0]), _span(py, VIEW[1], world.area[1])
        self._memory[x0:x1, y0:y1] = world._mat_map[x0:x1, y0:y1]
        out = self._obs
        if self.obs_mode == "pixels":
            out[:PIXELS] = self._last_pixels.reshape(-1)
        sym = out[PIXELS:] if self.obs_mode == "pixels" else out
        LAYOUT.materials(sym)[:] = self._memory
        creatures = LAYOUT.creatures(sym)
        creatures[:] = 0
        for obj in world.objects:
            ox, oy = (int(v) for v in obj.pos)
            if x0 <= ox < x1 and y0 <= oy < y1 and not isinstance(obj, objects.Player):
                creatures[ox, oy] = OBJECT_IDS[type(obj).__name__.lower()]
        LAYOUT.inventory(sym)[:] = [player.inventory[name] for name in ITEMS]
        scalars = LAYOUT.scalars(sym)
        scalars[:] = (FACINGS.index(tuple(int(v) for v in player.facing)), px, py, int(player.sleeping),
                      int(round(255 * float(world.daylight))))
        return out.copy()


def _span(centre: int, width: int, limit: int) -> tuple[int, int]:
    """The cells [lo, hi) of the player's view along one axis (upstream's LocalView grid)."""
    lo = centre - width // 2
    return max(lo, 0), min(lo + width, limit)


assert MATERIAL_IDS["water"] == engine.World((1, 1), constants.materials, (1, 1))._mat_ids["water"]
assert tuple(constants.achievements) == ACHIEVEMENTS
