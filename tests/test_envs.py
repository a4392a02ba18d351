"""The four MiniGrid envs: gymnasium's checker, seeding, layouts as docs/manual.md, "Tasks", memory map."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.core.constants import OBJECT_TO_IDX
from minigrid.core.world_object import Box, Door, Key

from ihac_cli.envs import all_tasks, get_task

TASKS = [t for t in all_tasks() if t.family == "minigrid"]  # Crafter: test_crafter.py


def _objects(env, kind):
    grid = env.unwrapped.grid
    return [(x, y, grid.get(x, y)) for x in range(grid.width) for y in range(grid.height)
            if isinstance(grid.get(x, y), kind)]


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_passes_gymnasium_env_checker(task):
    env = gym.make(task.env_id)
    check_env(env.unwrapped, skip_render_check=True)
    assert task.env_id.startswith("ihac/")


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_seed_is_honoured_on_every_reset(task):
    env = task.make_env()
    first, _ = env.reset(seed=0)  # seed 0 is a seed, not "random"
    for _ in range(5):
        env.step(env.action_space.sample())
    again, _ = env.reset(seed=0)
    assert np.array_equal(first, again)
    layouts = {str(env.unwrapped.grid.encode().tobytes()) + str(env.unwrapped.agent_pos)
               for s in range(10) if env.reset(seed=s)}
    assert len(layouts) == 10


def test_simple_door_key_layout():
    env = get_task("SDK").make_env()
    sizes = set()
    for seed in range(200):
        env.reset(seed=seed)
        u = env.unwrapped
        w, h = u.room
        sizes.add(w)
        assert 5 <= w <= 10 and 5 <= h <= 10 and (u.width, u.height) == (10, 10)
        [(dx, dy, door)] = _objects(env, Door)
        [(kx, ky, key)] = _objects(env, Key)
        assert door.is_locked and key.color == door.color
        on_wall = dx in (0, w - 1) or dy in (0, h - 1)
        corner = dx in (0, w - 1) and dy in (0, h - 1)
        assert on_wall and not corner
        assert 0 < kx < w - 1 and 0 < ky < h - 1
        assert 0 < u.agent_pos[0] < w - 1 and 0 < u.agent_pos[1] < h - 1
        assert u.agent_view_size == 3 and u.max_steps == 150
    assert sizes == set(range(5, 11))


def test_key_in_box_layout():
    env = get_task("KIB").make_env()
    for seed in range(50):
        env.reset(seed=seed)
        [(_, _, door)] = _objects(env, Door)
        [(_, _, box)] = _objects(env, Box)
        assert not _objects(env, Key)
        assert isinstance(box.contains, Key) and box.contains.color == door.color == box.color
        assert env.unwrapped.max_steps == 100


def test_random_box_key_is_half_in_the_box_half_beside_it():
    env = get_task("RBK").make_env()
    inside = 0
    for seed in range(200):
        env.reset(seed=seed)
        [(bx, by, box)] = _objects(env, Box)
        if box.contains is not None:
            inside += 1
            assert not _objects(env, Key)
        else:
            [(kx, ky, _)] = _objects(env, Key)
            assert abs(kx - bx) + abs(ky - by) == 1
    assert 70 <= inside <= 130


def test_two_door_key_layout():
    env = get_task("TDK").make_env()
    for seed in range(50):
        env.reset(seed=seed)
        doors = _objects(env, Door)
        [(kx, ky, key)] = _objects(env, Key)
        assert len(doors) == 2 and doors[0][2].color == doors[1][2].color == key.color
        (x1, y1, _), (x2, y2, _) = doors
        assert {x1, x2} == {0, 19} or {y1, y2} == {0, 19}
        assert kx in (9, 10) and ky in (9, 10)


def _face_and_toggle_door(env):
    """Teleport the agent next to the door holding its key (white-box success check)."""
    u = env.unwrapped
    [(dx, dy, door)] = _objects(env, Door)
    w, h = u.room
    x, y, d = (dx - 1, dy, 0) if dx == w - 1 else (dx + 1, dy, 2) if dx == 0 else \
        (dx, dy - 1, 1) if dy == h - 1 else (dx, dy + 1, 3)
    u.grid.set(x, y, None)
    u.agent_pos, u.agent_dir = (x, y), d
    u.carrying = Key(door.color)
    return env.step(5)


def test_opening_the_door_succeeds_with_the_step_discounted_reward():
    env = get_task("SDK").make_env()
    env.reset(seed=1)
    for _ in range(9):
        env.step(0)  # turn on the spot: 9 steps
    _, reward, terminated, truncated, info = _face_and_toggle_door(env)
    assert terminated and not truncated and info["success"]
    assert reward == pytest.approx(1 - 0.9 * 10 / 150)


def test_timeout_truncates_with_zero_reward():
    env = get_task("KIB").make_env()
    env.reset(seed=2)
    for t in range(100):
        _, reward, terminated, truncated, info = env.step(0)
        assert reward == 0 and not terminated and truncated == (t == 99)
    assert not info["success"]


def test_memory_map_reveals_only_what_the_view_saw():
    env = get_task("SDK").make_env()
    obs, _ = env.reset(seed=4)
    u = env.unwrapped
    x, y = u.agent_pos
    assert obs.shape == (10, 10, 4) and obs.dtype == np.uint8
    assert obs[x, y, 0] == OBJECT_TO_IDX["agent"] and obs[x, y, 3] == u.agent_dir + 1
    assert (obs[:, :, 3] > 0).sum() == 1
    seen = obs[:, :, 0] > 0
    assert 2 <= seen.sum() <= 9  # at most the 3x3 view
    # Turning around four times reveals more and forgets nothing.
    before = seen
    for _ in range(4):
        obs, *_ = env.step(0)
    after = obs[:, :, 0] > 0
    assert (after >= before).all() and after.sum() > before.sum()
    # Unseen cells are zero in every channel.
    assert (obs[~after] == 0).all()


def test_memory_map_shows_the_carried_object_at_the_agent_cell():
    env = get_task("SDK").make_env()
    env.reset(seed=5)
    u = env.unwrapped
    u.carrying = Key("red")
    obs, *_ = env.step(0)
    x, y = u.agent_pos
    assert obs[x, y, 1] == OBJECT_TO_IDX["key"]


@pytest.mark.parametrize("name", ["SimpleDoorKey", "TwoDoorKey", "KeyInBox", "RandomBoxKey"])
def test_fast_reveal_matches_minigrids_own_occlusion(name):
    """The in-place visibility computation reveals exactly what MiniGrid's gen_obs_grid shows,
    over random episodes (doors opened and closed, boxes toggled, keys carried)."""
    from ihac_cli.envs import get_task

    env = get_task(name).make_env().unwrapped
    rng = np.random.default_rng(0)
    checked = 0
    for episode in range(12):
        env.reset(seed=episode)
        for _ in range(120):
            before = env.memory.copy()
            expected = env._reveal_minigrid()
            env.memory[:] = before
            env._reveal()
            assert np.array_equal(env.memory, expected)
            checked += 1
            *_, terminated, truncated, _ = env.step(int(rng.integers(6)))
            if terminated or truncated:
                break
    assert checked > 500


def test_reveal_cache_rebuilt_for_an_env_pickled_before_it_existed():
    """An env from an older run's latest.pt has no ``_known``: unpickled, it rebuilds the cache
    from its memory and goes on exactly as the env that kept it."""
    import pickle

    from ihac_cli.envs import get_task

    env = get_task("TwoDoorKey").make_env().unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(40):
        env.step(int(rng.integers(3)))
    state = pickle.loads(pickle.dumps(env)).__dict__
    known = state.pop("_known")
    old = type(env).__new__(type(env))
    old.__setstate__(state)
    assert old._known == known
    for _ in range(60):
        a = int(rng.integers(6))
        assert np.array_equal(env.step(a)[0], old.step(a)[0])
