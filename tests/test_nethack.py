"""The NetHack family: the MiniHack envs behind gymnasium's API (seeding, truncation, replay
pickling, faults), Trans against hand-checked texts, the options, the expert and the encoder."""

import pickle

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from ihac_cli.algos.networks import ActorCritic
from ihac_cli.config import resolve_config
from ihac_cli.envs import get_task
from ihac_cli.envs.nethack import language
from ihac_cli.envs.nethack.skills import read
from ihac_cli.errors import EnvFailure, UserError
from ihac_cli.evaluate import expert_chooser, run_episodes

LC, MON = get_task("LavaCross"), get_task("Monster")
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")


def _act(task, obs):
    return int(np.argmax(task.action_net(task.expert(obs), obs)))


@pytest.mark.parametrize("task", [LC, MON], ids=lambda t: t.name)
def test_passes_gymnasium_env_checker_and_has_the_smallest_action_set(task):
    env = task.make_env()
    check_env(env.unwrapped, skip_render_check=True)
    moves = ("north", "east", "south", "west", "northeast", "southeast", "southwest", "northwest")
    assert task.action_names == (moves + ("quaff", "f") if task is LC else moves)
    assert env.action_space.n == task.n_actions


def test_names_and_family_alias():
    assert get_task("nethack").name == "LavaCross" and get_task("lc").name == "LavaCross"
    assert get_task("MON").name == "Monster"


@pytest.mark.parametrize("task", [LC, MON], ids=lambda t: t.name)
def test_same_seed_gives_the_same_episodes(task):
    env = task.make_env()
    actions = np.random.default_rng(0).integers(0, task.n_actions, 60)
    trails = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        trail = [obs]
        for a in actions:
            obs, r, term, trunc, _ = env.step(int(a))
            trail.append(obs)
            if term or trunc:
                obs, _ = env.reset()  # the next episode's NetHack seeds come from the env's generator
        trails.append(np.stack(trail))
    assert np.array_equal(trails[0], trails[1])
    maps = {env.reset(seed=s)[0].tobytes() for s in range(5)}
    assert len(maps) == 5


@pytest.mark.parametrize("task", [LC, MON], ids=lambda t: t.name)
def test_a_pickled_env_replays_its_episode_and_continues_identically(task):
    env = task.make_env()
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(3)
    for _ in range(25):
        obs, r, term, trunc, _ = env.step(_act(task, obs) if rng.random() < 0.5 else int(rng.integers(task.n_actions)))
        if term or trunc:
            obs, _ = env.reset()
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(300):
        a = int(rng.integers(task.n_actions))
        left, right = env.step(a), clone.step(a)
        assert np.array_equal(left[0], right[0]) and left[1:4] == right[1:4]
        if left[2] or left[3]:
            assert np.array_equal(env.reset()[0], clone.reset()[0])


def test_the_step_limit_is_a_truncation_and_the_final_obs_is_the_game_not_the_tombstone():
    env = MON.make_env(max_steps=5)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        last = obs
        obs, r, term, trunc, info = env.step(0)
        if term:
            pytest.skip("a monster ended this episode early")
    assert trunc and not term and not info["success"]
    state = read(obs)
    assert state.blstats[10] > 0 and state.pos != (0, 0)  # HP and position: a live game's screen
    assert read(last).blstats[10] > 0


def test_trans_matches_the_hand_checked_lavacross_start():
    env = LC.make_env()
    obs, _ = env.reset(seed=0)
    # Seed 0: the agent at (34, 9) in a 13x7 walled room, the lava column 4 cells east (x = 38),
    # the stairs at (42, 12): 8 east, 3 south (Chebyshev 8: far; 110.6 degrees: east southeast).
    lines = LC.trans(obs).strip(".").strip('"').split('", "')
    # The moon phase comes from the seed (fix_moon_phase), not the clock: this one is full.
    assert lines[:2] == ["Message: You are lucky!  Full moon tonight.  f - a fizzy potion.",
                         "You have a +1 club (weapon in hand)"]
    assert "You have a fizzy potion" in lines
    assert lines[lines.index("You have a fizzy potion") + 1:][:3] == ["HP: 16/16", "Hunger: Not Hungry",
                                                                        "Condition: None"]
    assert "You see a stairs down far east southeast" in lines
    assert "You see a lava near east northeast, east, east southeast, and southeast" in lines
    assert "You see a horizontal wall very near north, north northeast, northeast, and north northwest" in lines
    assert lines[-1] == "You see a northwest corner very near northwest"
    see = [line for line in lines if line.startswith("You see")]
    words = ["very near" if " very near " in s else "far" if " far " in s else "near" for s in see]
    assert words == sorted(words, key=["far", "near", "very near"].index)  # farthest first, as the paper


def test_trans_matches_the_hand_checked_monster_start():
    env = MON.make_env()
    obs, _ = env.reset(seed=0)
    # Seed 0: the rogue at (40, 15) in the lit 10x10 room; sewer rats at (39, 8) (1 west, 7
    # north: Chebyshev 7, far; -8.1 degrees: north) and (38, 9) (2 west, 6 north: far; -18.4
    # degrees: north northwest), a lichen at (34, 10) (6 west, 5 north: far; -50.2 degrees:
    # northwest), the stairs at (41, 12) (1 east, 3 north: near; 18.4 degrees: north northeast).
    lines = MON.trans(obs).strip(".").strip('"').split('", "')
    assert lines[1:] == [
        "You have a +0 short sword (weapon in hand)", "You have 15 +0 daggers (alternate weapon; not wielded)",
        "You have an uncursed +1 leather armor (being worn)", "You have an uncursed potion of sickness",
        "You have an uncursed lock pick", "You have an empty uncursed sack",
        "HP: 12/12", "Hunger: Not Hungry", "Condition: None",
        # farthest first, then clockwise from north; one name in two directions is one line
        "You see a sewer rat far north and north northwest", "You see a lichen far northwest",
        "You see a stairs down near north northeast"]


@pytest.mark.parametrize("d, word", [(1, "adjacent"), (2, "very near"), (3, "near"), (5, "near"), (6, "far"),
                                     (19, "far"), (20, "very far"), (70, "very far")])
def test_distance_words_follow_the_wrappers_thresholds(d, word):
    assert language.distance_word(d) == word


@pytest.mark.parametrize("dx, dy, name", [(0, -1, "north"), (1, -1, "northeast"), (1, 0, "east"), (1, 1, "southeast"),
                                          (0, 1, "south"), (-1, 1, "southwest"), (-1, 0, "west"),
                                          (-1, -1, "northwest"), (1, -3, "north northeast"), (2, -1, "east northeast"),
                                          (3, 1, "east southeast"), (1, 2, "south southeast"),
                                          (-1, 3, "south southwest"), (-3, 1, "west southwest"),
                                          (-2, -1, "west northwest"), (-1, -2, "north northwest"),
                                          (-1, -7, "north"), (8, 3, "east southeast")])
def test_sixteen_point_directions_clockwise_from_north(dx, dy, name):
    assert language.DIRECTIONS[language.direction(dx, dy)] == name


def test_several_directions_join_as_the_wrapper_writes_them():
    assert language.join(["north"]) == "north"
    assert language.join(["north", "east"]) == "north and east"
    assert language.join(["north", "east", "south"]) == "north, east, and south"


def test_drinking_is_q_then_the_letter_at_the_prompt_and_then_the_agent_floats():
    env = LC.make_env()
    obs, _ = env.reset(seed=1)
    drink = next(o for o in LC.options(obs) if o.kind == "drink")
    assert drink.label.startswith("drink the ") and drink.label.endswith("potion")
    assert LC.action_names[int(np.argmax(LC.action_net(drink, obs)))] == "quaff"
    obs, *_ = env.step(LC.action_names.index("quaff"))
    assert "What do you want to drink?" in read(obs).message
    assert LC.action_names[int(np.argmax(LC.action_net(drink, obs)))] == "f"
    obs, *_ = env.step(LC.action_names.index("f"))
    assert read(obs).levitating and '"Condition: Levitating"' in LC.trans(obs)
    assert not any(o.kind == "drink" for o in LC.options(obs))


def test_attack_is_offered_for_an_adjacent_monster_and_moves_into_it():
    env = MON.make_env()
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        for _ in range(30):
            attacks = [o for o in MON.options(obs) if o.kind == "attack"]
            if attacks:
                option = attacks[0]
                assert option.label.startswith("attack the ") and f"You see a {option.label[11:]} adjacent" in MON.trans(obs)
                assert MON.action_names[int(np.argmax(MON.action_net(option, obs)))] == option.target
                assert MON.text_options(MON.trans(obs)) == [o.label for o in MON.options(obs)]
                return
            obs, r, term, trunc, _ = env.step(_act(MON, obs))
            if term or trunc:
                break
    pytest.fail("no monster came next to the agent in 40 episodes")


@pytest.mark.parametrize("task,floor", [(LC, 0.95), (MON, 0.90)], ids=["LavaCross", "Monster"])
def test_expert_through_the_action_net_on_200_seeded_episodes(task, floor):
    stats = run_episodes(task, expert_chooser(task), episodes=200, seed=0)
    assert stats["success_rate"] >= floor


def test_a_failing_nethack_process_is_one_clear_error(monkeypatch):
    env = LC.make_env()
    env.reset(seed=0)

    def dead(action):
        raise RuntimeError("NetHack process died")

    monkeypatch.setattr(env.unwrapped._nle, "step", dead)
    with pytest.raises(EnvFailure, match="NetHack failed mid-episode .*RuntimeError: NetHack process died") as info:
        env.step(0)
    assert "\n" not in str(info.value)


def test_encoder_centres_the_crop_on_the_agent():
    env = LC.make_env()
    obs, _ = env.reset(seed=0)
    net = ActorCritic(obs.shape, LC.n_actions, 32, "nethack-glyphs")
    enc = net.encode(torch.from_numpy(np.stack([obs, obs])))
    side = 19
    ids = enc[0, : side * side].long() | (enc[0, side * side: 2 * side * side].long() << 8)
    state = read(obs)
    assert ids.reshape(side, side)[9, 9] == state.glyphs[state.pos[1], state.pos[0]]
    assert enc[0, -3:].tolist() == [0, 0, 1]  # not levitating, no prompt, a potion held
    logits, value = net.forward_encoded(enc)
    assert logits.shape == (2, LC.n_actions) and value.shape == (2,)
    assert any(name.startswith("enc.embed") for name, _ in net.named_parameters())  # trained with the heads


def test_preset_follows_tables_4_and_5():
    cfg = resolve_config(env="LavaCross", method="ihac")
    assert (cfg.trajectories_per_iteration, cfg.learning_rate, cfg.lambda_decay, cfg.pretrain_fraction) == (
        10, 1e-3, 0.97, 0.10)
    assert (cfg.eval_every, cfg.eval_episodes, cfg.encoder) == (10, 5, "nethack-glyphs")


def test_a_replay_that_does_not_reproduce_the_game_is_refused():
    env = MON.make_env()
    env.reset(seed=2)
    env.step(0)
    state = env.unwrapped.__getstate__()
    state["digest"] = "0" * 64  # as if the replayed game had come out differently
    clone = object.__new__(type(env.unwrapped))
    with pytest.raises(UserError, match="did not reproduce"):
        clone.__setstate__(state)


def test_lavacross_honours_its_step_limit():
    env = LC.make_env(max_steps=3)
    obs, _ = env.reset(seed=0)
    ends = [env.step(LC.action_names.index("west"))[2:4] for _ in range(3)]
    assert ends[-1] == (False, True) and ends[0] == (False, False)


def test_the_no_step_penalty_reward_drops_minihacks_penalty_and_survives_a_checkpoint():
    import pickle

    from ihac_cli.envs import get_task

    totals = {}
    for reward in ("task", "no-step-penalty"):
        env = get_task("LavaCross").configured(reward).make_env()
        env.reset(seed=5)
        totals[reward] = sum(env.step(0)[1] for _ in range(5))  # north into the wall: time does not advance
        clone = pickle.loads(pickle.dumps(env.unwrapped))
        assert clone.step(0)[1] == env.step(0)[1]
    assert totals["task"] < 0 and totals["no-step-penalty"] == 0.0
