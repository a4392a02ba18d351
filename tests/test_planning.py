"""A* over (x, y, direction), frontier exploration, the ActionNet and the expert."""

import numpy as np
import pytest

from ihac_cli.envs import all_tasks, get_task
from ihac_cli.envs.minigrid.planning import FORWARD, LEFT, RIGHT, frontier_cells, plan_to_face, read_view
from ihac_cli.evaluate import expert_chooser, run_episodes


def _open_room(width=7, height=7, agent=(1, 1), direction=0):
    """A fully seen empty room with walls: memory-map observation built by hand."""
    obs = np.zeros((width, height, 4), np.uint8)
    obs[:, :, 0] = 1  # empty
    obs[0, :, 0] = obs[-1, :, 0] = obs[:, 0, 0] = obs[:, -1, 0] = 2  # walls
    obs[agent[0], agent[1], 0] = 10
    obs[agent[0], agent[1], 3] = direction + 1
    return obs


def _shortest(obs, target):
    """Replay the planner's first actions until it faces the target; count the steps."""
    x, y = [int(v[0]) for v in np.nonzero(obs[:, :, 0] == 10)]
    d = obs[x, y, 3] - 1
    vecs = ((1, 0), (0, 1), (-1, 0), (0, -1))
    for steps in range(100):
        view = read_view(obs)
        action = plan_to_face(view, {target})
        if action == -1:
            return steps
        obs = obs.copy()
        obs[x, y, 0], obs[x, y, 3] = 1, 0
        if action == LEFT:
            d = (d - 1) % 4
        elif action == RIGHT:
            d = (d + 1) % 4
        elif action == FORWARD:
            x, y = x + vecs[d][0], y + vecs[d][1]
        obs[x, y, 0], obs[x, y, 3] = 10, d + 1
    raise AssertionError("planner never arrived")


def test_a_star_plans_shortest_paths_over_poses():
    obs = _open_room(agent=(1, 1), direction=0)  # facing east
    obs[5, 1, 0] = 5  # a key straight ahead, three cells away
    assert _shortest(obs, (5, 1)) == 3
    obs = _open_room(agent=(1, 1), direction=2)  # facing west: two turns first
    obs[5, 1, 0] = 5
    assert _shortest(obs, (5, 1)) == 5
    obs = _open_room(agent=(1, 1), direction=0)
    obs[3, 5, 0] = 5  # south-east: 2 moves east, turn south, 3 moves -> facing it
    assert _shortest(obs, (3, 5)) == 6


def test_a_star_never_walks_through_unseen_or_blocked_cells():
    obs = _open_room(agent=(1, 3), direction=0)
    obs[3, 1:6, 0] = 2  # a wall across the room
    obs[5, 3, 0] = 5
    assert plan_to_face(read_view(obs), {(5, 3)}) is None
    obs[3, 5, 0] = 0  # a gap that was never seen is no way through either
    assert plan_to_face(read_view(obs), {(5, 3)}) is None
    obs[3, 5, 0] = 1  # once it is seen to be empty, the planner uses it
    assert plan_to_face(read_view(obs), {(5, 3)}) in (LEFT, RIGHT, FORWARD)


def test_frontier_is_unseen_cells_next_to_walkable_known_cells():
    obs = _open_room()
    obs[4, 4, :] = 0  # an unseen hole in the middle of the room
    view = read_view(obs)
    assert frontier_cells(view) == {(4, 4)}
    obs = _open_room()
    assert frontier_cells(read_view(obs)) == set()  # cells outside walls are not frontier


def test_options_follow_what_the_agent_knows():
    task = get_task("RBK")
    obs = _open_room()
    obs[4, 4, :3] = (7, 2, 0)  # a box
    obs[4, 5, :3] = (5, 2, 0)  # a key
    obs[6, 3, :3] = (4, 2, 2)  # a locked door in the east wall
    labels = [o.label for o in task.options(obs)]
    assert labels == ["explore", "go to key, pick up key", "go to box, toggle box", "go to door, open door"]
    assert task.trans(obs) == "Agent sees key, box, door, holds nothing."
    assert task.expert(obs).label == "go to key, pick up key"
    obs[1, 1, 1:3] = (5, 2)  # now carrying a key: the door is the goal
    obs[4, 5, :3] = (1, 0, 0)
    assert task.trans(obs) == "Agent sees box, door, holds key."
    assert task.expert(obs).label == "go to door, open door"
    assert "drop key" in [o.label for o in task.options(obs)]


@pytest.mark.parametrize("task", [t for t in all_tasks() if t.family == "minigrid"], ids=lambda t: t.name)
def test_expert_with_action_net_solves_99_percent_of_200_seeded_episodes(task):
    stats = run_episodes(task, expert_chooser(task), episodes=200, seed=0)
    assert stats["success_rate"] >= 0.99
    assert stats["avg_steps"] < task.max_steps / 2


def _random_view(rng, min_side, shares):
    """A random memory map of unseen, empty and wall cells (``shares``) with the agent on it."""
    w, h = (int(v) for v in rng.integers(min_side, 22, size=2))
    obs = np.zeros((w, h, 4), np.uint8)
    obs[:, :, 0] = rng.choice([0, 1, 2], size=(w, h), p=list(shares))
    x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
    obs[x, y, 0], obs[x, y, 3] = 10, int(rng.integers(0, 4)) + 1
    return read_view(obs), (w, h)


def _reference_explore(view):
    """The plain breadth-first search over poses the compiled one must agree with."""
    from collections import deque

    targets = frontier_cells(view)
    if not targets:
        return None
    passable = view.passable
    w, h = passable.shape
    start = (view.pos[0], view.pos[1], view.dir)
    seen, queue = {start}, deque([(start, -1)])
    vecs = ((1, 0), (0, 1), (-1, 0), (0, -1))
    while queue:
        (x, y, d), first = queue.popleft()
        nx, ny = x + vecs[d][0], y + vecs[d][1]
        if (nx, ny) in targets:
            return first
        successors = [(LEFT, (x, y, (d - 1) % 4)), (RIGHT, (x, y, (d + 1) % 4))]
        if 0 <= nx < w and 0 <= ny < h and passable[nx, ny]:
            successors.append((FORWARD, (nx, ny, d)))
        for action, nxt in successors:
            if nxt not in seen:
                seen.add(nxt)
                queue.append((nxt, action if first < 0 else first))
    return None


def test_explore_matches_a_plain_breadth_first_search_over_poses():
    from ihac_cli.envs.minigrid.planning import explore_action

    rng = np.random.default_rng(0)
    answers = set()
    for trial in range(300):
        view, (w, h) = _random_view(rng, 5, (0.3, 0.5, 0.2))
        expected = _reference_explore(view)
        assert explore_action(view) == expected, trial
        answers.add(expected)
    assert {-1, LEFT, RIGHT, FORWARD} <= answers  # every outcome was exercised
    # A frontier the agent cannot reach: walled in, with unseen cells beside a far empty cell.
    obs = np.full((7, 7, 4), 0, np.uint8)
    obs[0:3, 0:3, 0] = 2
    obs[1, 1, 0], obs[1, 1, 3] = 10, 1
    obs[5, 5, 0] = 1
    view = read_view(obs)
    assert frontier_cells(view) and _reference_explore(view) is None and explore_action(view) is None


def _reference_astar(view, targets):
    """The A* over poses in plain Python (heap of (f, g, counter) tuples) that the compiled
    one must agree with, action for action."""
    import heapq

    if view.front in targets:
        return -1
    passable = view.passable
    w, h = passable.shape
    vecs = ((1, 0), (0, 1), (-1, 0), (0, -1))

    def heur(x, y):
        return max(0, min(abs(x - tx) + abs(y - ty) for tx, ty in targets) - 1)

    start = (view.pos[0], view.pos[1], view.dir)
    counter, best = 0, {start: 0}
    frontier = [(heur(*view.pos), 0, counter, start, -1)]
    while frontier:
        _, g, _, (x, y, d), first = heapq.heappop(frontier)
        if g > best.get((x, y, d), 1 << 30):
            continue
        nx, ny = x + vecs[d][0], y + vecs[d][1]
        if (nx, ny) in targets:
            return first
        moves = [(LEFT, (x, y, (d - 1) % 4), heur(x, y)), (RIGHT, (x, y, (d + 1) % 4), heur(x, y))]
        if 0 <= nx < w and 0 <= ny < h and passable[nx, ny]:
            moves.append((FORWARD, (nx, ny, d), heur(nx, ny)))
        for action, nxt, hn in moves:
            if g + 1 < best.get(nxt, 1 << 30):
                best[nxt] = g + 1
                counter += 1
                heapq.heappush(frontier, (g + 1 + hn, g + 1, counter, nxt, action if first < 0 else first))
    return None


def test_plans_match_a_plain_python_astar_action_for_action():
    rng = np.random.default_rng(1)
    answers = set()
    for trial in range(400):
        view, (w, h) = _random_view(rng, 4, (0.1, 0.65, 0.25))
        targets = {(int(rng.integers(0, w)), int(rng.integers(0, h))) for _ in range(int(rng.integers(1, 3)))}
        expected = _reference_astar(view, targets)
        assert plan_to_face(view, targets) == expected, trial
        answers.add(expected)
    assert {None, -1, LEFT, RIGHT, FORWARD} <= answers
