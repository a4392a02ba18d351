"""The Crafter family: the env wrapper (gymnasium API, seeding, upstream's worlds, determinism
across processes), Trans, the options, the ActionNet, the expert and the encoder."""

import csv
import hashlib
import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from ihac_cli.algos.networks import ActorCritic
from ihac_cli.config import resolve_config
from ihac_cli.envs import get_task
from ihac_cli.envs.crafter import skills
from ihac_cli.envs.crafter.layout import LAYOUT, OBJECT_IDS, decode
from ihac_cli.errors import UserError
from ihac_cli.evaluate import expert_chooser, run_episodes

MSP = get_task("MakeStonePickaxe")


def _expert_step(obs):
    return int(np.argmax(MSP.action_net(MSP.expert(obs), obs)))


@pytest.mark.parametrize("name", ["MakeStonePickaxe", "MakeWoodPickaxe"])
def test_passes_gymnasium_env_checker(name):
    env = get_task(name).make_env()
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.max_steps == 512 and env.action_space.n == 17


def test_names_and_family_alias():
    assert get_task("crafter").name == get_task("msp").name == "MakeStonePickaxe"
    assert get_task("MWP").name == "MakeWoodPickaxe"


def test_seeded_resets_give_the_same_world_and_episode():
    env = MSP.make_env()
    actions = np.random.default_rng(0).integers(0, 17, 80)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=5)
        trail = [obs]
        for a in actions:
            obs, *_ = env.step(int(a))
            trail.append(obs)
        runs.append(np.stack(trail))
    assert np.array_equal(runs[0], runs[1])
    worlds = {env.unwrapped._env._world._mat_map.tobytes() for s in range(6) if env.reset(seed=s)}
    assert len(worlds) == 6


_UPSTREAM = """
import hashlib, json, sys
import crafter, opensimplex.internals as oi
maps = {}
for s in json.loads(sys.argv[1]):
    env = crafter.Env(seed=s)
    env.reset()
    maps[s] = hashlib.sha256(env._sem_view().tobytes()).hexdigest()
print(json.dumps({"jit": type(oi._noise3).__name__, "maps": maps}))
"""


def _upstream_maps(seeds, jit):
    env = {**os.environ, "NUMBA_DISABLE_JIT": "0" if jit else "1"}
    out = subprocess.run([sys.executable, "-c", _UPSTREAM, json.dumps(seeds)], capture_output=True, text=True,
                         env=env, check=True)
    return json.loads(out.stdout)


def _our_maps(seeds):
    env = MSP.make_env()
    maps = {}
    for s in seeds:
        env.reset(seed=s)
        maps[str(s)] = hashlib.sha256(env.unwrapped._env._sem_view().tobytes()).hexdigest()
    return maps


def _check_worlds_equal_plain_upstream(seeds):
    plain = _upstream_maps(seeds, jit=False)
    assert plain["jit"] == "function"  # numba switched off: upstream's pure-Python noise
    import opensimplex.internals as oi

    assert type(oi._noise3).__name__ == "CPUDispatcher"  # ours runs on numba-compiled noise
    assert _our_maps(seeds) == plain["maps"]


def test_worlds_equal_plain_upstream_for_the_same_seed():
    _check_worlds_equal_plain_upstream([0, 1, 2])


@pytest.mark.slow
def test_worlds_equal_plain_upstream_for_twenty_seeds():
    _check_worlds_equal_plain_upstream(list(range(20)))


_TRAJECTORY = """
import hashlib, sys
import numpy as np
from ihac_cli.envs import get_task
task = get_task("MakeStonePickaxe")
env = task.make_env()
digest = hashlib.sha256()
for seed in (0, 1):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(42)
    for t in range(250):  # random and expert steps: creatures are balanced every 10 steps
        action = int(rng.integers(0, 17)) if t % 3 else int(np.argmax(task.action_net(task.expert(obs), obs)))
        obs, reward, term, trunc, info = env.step(action)
        digest.update(obs.tobytes() + str((reward, term, trunc, sorted(info["achievements"]))).encode())
        if term or trunc:
            obs, _ = env.reset()
print(digest.hexdigest())
"""


def test_same_seed_and_actions_give_the_same_trajectory_in_fresh_processes():
    # Upstream diverges here (danijar/crafter #31: creatures balanced in id() order).
    digests = set()
    for hash_seed in ("0", "random"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        out = subprocess.run([sys.executable, "-c", _TRAJECTORY], capture_output=True, text=True, env=env, check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1


def test_a_pickled_env_continues_exactly_like_the_original():
    env = MSP.make_env()
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(37):
        obs, *_ = env.step(int(rng.integers(0, 17)))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(150):
        a = int(rng.integers(0, 17))
        left, right = env.step(a), clone.step(a)
        assert np.array_equal(left[0], right[0]) and left[1:4] == right[1:4]
        if left[2] or left[3]:
            break


def test_rendering_no_longer_changes_the_dynamics():
    # Upstream's night noise drew from the world RNG; an extra render() changed the world.
    trails = []
    for extra_render in (False, True):
        env = MSP.make_env()
        obs, _ = env.reset(seed=2)
        trail = []
        for t in range(260):  # night falls around step 180
            if extra_render:
                env.unwrapped._env.render()
            obs, r, term, trunc, _ = env.step(t % 17)
            trail.append(obs)
            if term or trunc:
                break
        trails.append(np.stack(trail))
    assert np.array_equal(trails[0], trails[1])


def test_task_reward_counts_the_five_achievements_and_upstream_reward_is_a_switch():
    rewards = {}
    for kind in ("task", "upstream"):
        env = MSP.configured(kind).make_env()
        obs, _ = env.reset(seed=0)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, info = env.step(_expert_step(obs))
            total += r
            done = term or trunc
        assert info["success"] and all(info["outcomes"].values())
        rewards[kind] = total
    assert rewards["task"] == 5.0
    assert rewards["upstream"] != rewards["task"]  # health changes and other achievements count there
    with pytest.raises(UserError, match="reward 'dense' is not offered"):
        resolve_config(env="MSP", reward="dense")
    with pytest.raises(UserError, match="does not fit MakeStonePickaxe"):
        resolve_config(env="MSP", encoder="ego")


def test_trans_names_what_was_seen_held_and_needed():
    env = MSP.make_env()
    obs, _ = env.reset(seed=0)
    # Hand-checked against upstream's semantic view of seed 0: grass everywhere, a tree at
    # the top left and the bottom right of the 9x7 view, a cow at the right edge.
    assert MSP.trans(obs) == "Agent sees grass tree cow. You have nothing."
    assert [o.label for o in MSP.options(obs)] == ["eat cow", "chop tree", "explore"]
    assert MSP.expert(obs).label == "chop tree"
    texts = []
    while "1 wood pickaxe" not in MSP.trans(obs):
        obs, *_ = env.step(_expert_step(obs))
        texts.append(MSP.trans(obs))
    assert "Agent sees grass tree cow. You have 1 wood." in texts
    assert texts[-1] == "Agent sees grass sand tree water table. You have 1 wood, 1 wood pickaxe."


def test_status_sentence_and_sleep_follow_the_thresholds():
    env = MSP.make_env()
    obs, _ = env.reset(seed=0)
    sym = obs.copy()
    inventory = LAYOUT.inventory(sym)
    names = list(decode(obs).inventory)
    inventory[names.index("drink")] = 3
    inventory[names.index("energy")] = 2
    text = MSP.trans(sym)
    assert text.endswith("You are thirsty and sleepy now.")
    assert "sleep" in [o.label for o in MSP.options(sym)] and "sleep" in MSP.text_options(text)
    assert "sleep" not in [o.label for o in MSP.options(obs)]


def test_action_net_faces_the_target_before_using_it():
    env = MSP.make_env()
    obs, _ = env.reset(seed=0)
    chop = next(o for o in MSP.options(obs) if o.label == "chop tree")
    for _ in range(30):
        state = decode(obs)
        dist = MSP.action_net(chop, obs)
        assert dist.shape == (17,) and np.isclose(dist.sum(), 1)
        action = int(np.argmax(dist))
        if action == skills.A["do"]:
            assert state.materials[state.target] == 6  # tree
            break
        obs, *_ = env.step(action)
    else:
        pytest.fail("the ActionNet never reached the tree")


def _check_expert(episodes):
    stats = run_episodes(MSP, expert_chooser(MSP), episodes=episodes, seed=0)
    assert stats["success_rate"] >= 0.9
    assert stats["make_stone_pickaxe"] == stats["success_rate"]
    assert stats["collect_wood"] >= stats["place_table"] >= stats["make_wood_pickaxe"] >= stats["collect_stone"]


def _reference_bfs(free, start):
    """The plain breadth-first search the compiled one must agree with."""
    w, h = free.shape
    dist = np.full((w, h), -1, dtype=np.int32)
    dist[start] = 0
    frontier, d = [start], 0
    while frontier:
        d += 1
        nxt = []
        for x, y in frontier:
            for nx, ny in ((x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)):
                if 0 <= nx < w and 0 <= ny < h and dist[nx, ny] < 0 and free[nx, ny]:
                    dist[nx, ny] = d
                    nxt.append((nx, ny))
        frontier = nxt
    return dist


def test_path_distances_match_a_plain_breadth_first_search():
    rng = np.random.default_rng(0)
    for _ in range(50):
        ids = rng.integers(0, 20, (64, 64)).astype(np.uint8)
        ids[rng.random((64, 64)) < rng.random()] = 0  # unseen cells count as passable
        start = (int(rng.integers(64)), int(rng.integers(64)))
        dist = skills._bfs(ids, start)
        assert dist.dtype == np.int32
        np.testing.assert_array_equal(dist, _reference_bfs(skills._passable(ids), start))


def test_expert_makes_a_stone_pickaxe_in_90_percent_of_seeded_episodes():
    _check_expert(25)


@pytest.mark.slow
def test_expert_makes_a_stone_pickaxe_in_90_percent_of_100_seeded_episodes():
    _check_expert(100)


def test_encoder_sees_the_cells_around_the_player():
    env = MSP.make_env()
    obs, _ = env.reset(seed=0)
    net = ActorCritic(obs.shape, 17, 32, "crafter-local")
    enc = net.encode(torch.from_numpy(obs[None]))
    assert enc.dtype == torch.uint8 and enc.shape == (1, 15 * 15 + 16 + 3)
    crop = enc[0, :225].reshape(15, 15)
    state = decode(obs)
    cow = np.argwhere(state.creatures == OBJECT_IDS["cow"])[0]
    assert crop[7 + cow[0] - state.pos[0], 7 + cow[1] - state.pos[1]] == OBJECT_IDS["cow"]
    logits, value = net(torch.from_numpy(np.stack([obs, obs])))
    assert logits.shape == (2, 17) and value.shape == (2,)


def test_preset_follows_tables_6_and_7():
    cfg = resolve_config(env="crafter", method="ihac")
    assert (cfg.num_envs, cfg.steps_per_iteration, cfg.minibatch_size, cfg.epochs) == (8, 512, 512, 3)
    assert (cfg.gamma, cfg.gae_lambda, cfg.learning_rate, cfg.entropy_coef) == (0.95, 0.65, 3e-4, 0.01)
    assert (cfg.pretrain_fraction, cfg.lambda_decay, cfg.lambda_interval, cfg.alpha, cfg.kl_target_coef) == (
        0.2, 0.95, 10, 0.25, 0.5)
    assert cfg.eval_every == 5 and cfg.encoder == "crafter-local"


def test_the_papers_impala_network_reads_the_pixels_the_task_then_renders():
    cfg = resolve_config(env="MSP", network="impala")  # the preset: pixels, 1024 hidden units, PPG
    assert (cfg.encoder, cfg.hidden, cfg.aux_every) == ("impala", 1024, 8)
    assert resolve_config(env="MSP", network="impala", hidden=512).hidden == 512  # explicit values win
    with pytest.raises(UserError, match="not a preset of SimpleDoorKey"):
        resolve_config(env="SDK", network="impala")
    task = MSP.configured(cfg.reward, cfg.encoder)
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64 * 64 * 3 + LAYOUT.size,) and env.observation_space.contains(obs)
    assert MSP.trans(obs) == "Agent sees grass tree cow. You have nothing."  # the symbolic tail is still there
    net = ActorCritic(obs.shape, 17, cfg.hidden, "impala")
    logits, value = net(torch.from_numpy(np.stack([obs, obs])))
    assert logits.shape == (2, 17) and value.shape == (2,)
    # Moon et al.'s ImpalaCNN: 64, 128, 128 channels; GroupNorm(1) before every convolution but
    # the very first and after every pooling; fan-in init (each output unit's weights of norm
    # 1 in the first convolutions, 1.4 in the dense layer, whose input is layer-normed).
    stacks = list(net.enc.cnn)
    assert [st.firstconv.layer.out_channels for st in stacks] == [64, 128, 128]
    assert isinstance(stacks[0].firstconv.norm, torch.nn.Identity) and stacks[0].firstconv.layer.bias is not None
    assert all(isinstance(st.firstconv.norm, torch.nn.GroupNorm) for st in stacks[1:])
    assert sum(isinstance(m, torch.nn.GroupNorm) for m in net.enc.modules()) == 2 + 3 + 3 * 4
    first = stacks[0].firstconv.layer.weight.detach()
    assert torch.allclose(first.flatten(1).norm(dim=1), torch.ones(64), atol=1e-5)
    dense = net.enc.dense
    assert dense.norm.normalized_shape == (128 * 8 * 8,) and net.enc.out_norm.normalized_shape == (256,)
    assert torch.allclose(dense.layer.weight.detach().norm(dim=1), torch.full((256,), 1.4), atol=1e-4)
    assert (cfg.aux_epochs, cfg.aux_value_coef, cfg.aux_kl_coef) == (6, 1.0, 1.0)  # Table 6


def test_the_impala_preset_trains_end_to_end_with_its_auxiliary_phase(tmp_path):
    """`--set network=impala` through `ihac train`: pixels into the ImpalaCNN, IHAC's phase I,
    then PPO with PPG's auxiliary phase when it is due, and the final test; sizes cut for a CPU."""
    from typer.testing import CliRunner

    from ihac_cli.cli import app

    result = CliRunner().invoke(app, [
        "train", "--env", "MSP", "--method", "ihac", "--llm", "oracle", "--seed", "0", "--iterations", "6",
        "--num-envs", "1", "--quiet", "--runs-dir", str(tmp_path), "--run-name", "impala",
        "--set", "network=impala", "--set", "hidden=32", "--set", "aux_every=2", "--set", "aux_epochs=1",
        "--set", "steps_per_iteration=8", "--set", "minibatch_size=8", "--set", "pretrain_fraction=0.1",
        "--set", "eval_every=6", "--set", "eval_episodes=1", "--set", "final_eval_episodes=1"])
    assert result.exit_code == 0, result.output
    run = tmp_path / "impala"
    config = json.loads((run / "config.json").read_text())
    assert config["config"]["encoder"] == "impala" and config["config"]["aux_every"] == 2
    rows = list(csv.DictReader((run / "metrics.csv").read_text().splitlines()))
    assert [r["phase"] for r in rows] == ["il"] + ["rl"] * 5
    aux = [r["aux_kl"] != "" for r in rows]
    # after every 2nd PPO update (iterations 3 and 5), not on even iterations; phase I has none
    assert aux == [False, False, True, False, True, False], aux
    assert all(np.isfinite([float(r["aux_value_loss"]), float(r["aux_kl"])]).all() for r in rows if r["aux_kl"])
    assert json.loads((run / "result.json").read_text())["status"] == "finished"


def _synthetic(grass: list[tuple[int, int]], pos: tuple[int, int], facing: int, wood: int = 1,
               table: tuple[int, int] | None = None) -> np.ndarray:
    """A symbolic observation of a fully seen world of stone with ``grass`` cells (and a table)."""
    from ihac_cli.envs.crafter.layout import ITEMS, MATERIAL_IDS

    obs = np.zeros(LAYOUT.size, dtype=np.uint8)
    materials = LAYOUT.materials(obs)
    materials[:] = MATERIAL_IDS["stone"]
    for cell in grass:
        materials[cell] = MATERIAL_IDS["grass"]
    if table:
        materials[table] = MATERIAL_IDS["table"]
    LAYOUT.inventory(obs)[ITEMS.index("wood")] = wood
    LAYOUT.scalars(obs)[:3] = (facing, *pos)
    return obs


def _move(obs: np.ndarray, action: int) -> np.ndarray:
    """Upstream's movement: face the way moved; step only onto a walkable cell."""
    from ihac_cli.envs.crafter.layout import FACINGS, WALKABLE

    obs = obs.copy()
    k = skills.MOVES.index(action)
    scalars, x, y = LAYOUT.scalars(obs), *decode(obs).pos
    nx, ny = x + FACINGS[k][0], y + FACINGS[k][1]
    scalars[0] = k
    if LAYOUT.materials(obs)[nx, ny] in WALKABLE:
        scalars[1:3] = (nx, ny)
    return obs


def _act_until(obs: np.ndarray, label: str, goal: int, steps: int = 12) -> np.ndarray:
    for _ in range(steps):
        option = next(o for o in MSP.options(obs) if o.label == label)
        action = int(np.argmax(MSP.action_net(option, obs)))
        if action == goal:
            return obs
        assert action in skills.MOVES, skills.ACTIONS[action]
        obs = _move(obs, action)
    pytest.fail(f"{label!r} never reached {skills.ACTIONS[goal]} in {steps} steps")


def test_build_table_faces_a_free_cell_in_a_corridors_bend():
    # An L of grass in stone: the player at the bend, facing stone. Stepping onto any free
    # neighbour ping-ponged between the bend and its end; the arm below has room.
    bend = [(10, 10), (11, 10), (11, 11), (11, 12), (11, 13)]
    obs = _act_until(_synthetic(bend, (11, 10), facing=2, wood=2), "build table", skills.A["place_table"])
    assert decode(obs).materials[decode(obs).target] in skills.PLACEABLE


def test_crafting_steps_off_the_maps_edge_where_upstream_cannot_craft():
    # Facing a table from x = 0: upstream's nearby() slice is empty there, so make_* fails.
    open_ground = [(x, y) for x in range(6) for y in range(2, 9) if (x, y) != (1, 5)]
    obs = _act_until(_synthetic(open_ground, (0, 5), facing=1, table=(1, 5)), "craft wood pickaxe",
                     skills.A["make_wood_pickaxe"])
    x, y = decode(obs).pos
    assert x >= 1 and y >= 1 and skills._near_table(decode(obs))


def test_trans_has_few_distinct_texts():
    # Positions and counts of what is seen stay out of Trans: over expert episodes the texts
    # repeat, so the teacher's prompts (and the cache) stay few.
    env = MSP.make_env()
    texts, steps = set(), 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            texts.add(MSP.trans(obs))
            obs, _, term, trunc, _ = env.step(_expert_step(obs))
            steps += 1
            done = term or trunc
    assert steps >= 60 and len(texts) <= steps // 3, (len(texts), steps)
