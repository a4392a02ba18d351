"""The memory-map encoders and the actor-critic network."""

import numpy as np
import pytest
import torch

from ihac_cli.algos.networks import ActorCritic
from ihac_cli.envs import get_task
from ihac_cli.envs.minigrid.network import egocentric

DIRS = [(1, 0), (0, 1), (-1, 0), (0, -1)]


@pytest.mark.parametrize("heading", range(4))
def test_egocentric_view_puts_front_and_right_cells_in_fixed_places(heading):
    w = 7
    obs = torch.zeros(1, w, w, 4, dtype=torch.uint8)
    ax, ay = 2, 4
    fx, fy = DIRS[heading]
    obs[0, ax, ay, 0], obs[0, ax, ay, 3] = 10, heading + 1
    obs[0, ax + fx, ay + fy, 0] = 5  # key just ahead
    obs[0, ax - fy, ay + fx, 0] = 7  # box to the right
    ego = egocentric(obs)[0, :, :, 0]
    c = w - 1
    assert ego.shape == (2 * w - 1, 2 * w - 1)
    assert ego[c, c] == 10 and ego[c, c - 1] == 5 and ego[c + 1, c] == 7


def test_egocentric_view_drops_nothing_of_a_real_observation():
    env = get_task("SDK").make_env()
    obs, _ = env.reset(seed=0)
    for _ in range(6):
        obs, *_ = env.step(2)
    ego = egocentric(torch.from_numpy(obs[None]))[0].reshape(-1, 4).numpy()
    flat = obs.reshape(-1, 4)
    assert sorted(map(tuple, ego[ego.any(1)])) == sorted(map(tuple, flat[flat.any(1)]))


def _ego_cell_by_cell(obs: np.ndarray) -> np.ndarray:
    """The egocentric view one cell at a time: ego cell (u, v) shows the world cell u to the
    agent's right and -v ahead of it, or 0 beyond the map."""
    b, w, _, c = obs.shape
    out = np.zeros((b, 2 * w - 1, 2 * w - 1, c), obs.dtype)
    for k in range(b):
        ax, ay = np.argwhere(obs[k, :, :, 0] == 10)[0]
        fx, fy = DIRS[obs[k, ax, ay, 3] - 1]
        rx, ry = -fy, fx
        for i in range(2 * w - 1):
            for j in range(2 * w - 1):
                u, v = i - (w - 1), j - (w - 1)
                x, y = ax + u * rx - v * fx, ay + u * ry - v * fy
                if 0 <= x < w and 0 <= y < w:
                    out[k, i, j] = obs[k, x, y]
    return out


@pytest.mark.parametrize("channels", [4, 5])  # 4: cells moved as one int32; else channel by channel
def test_egocentric_view_of_random_maps_is_the_cell_by_cell_view(channels):
    rng = np.random.default_rng(0)
    w, b = 6, 12
    obs = rng.integers(0, 9, size=(b, w, w, channels), dtype=np.uint8)
    for k in range(b):
        ax, ay = rng.integers(0, w, 2)
        obs[k, ax, ay, 0], obs[k, ax, ay, 3] = 10, k % 4 + 1
    np.testing.assert_array_equal(egocentric(torch.from_numpy(obs)).numpy(), _ego_cell_by_cell(obs))


@pytest.mark.parametrize("encoder", ["ego", "flat"])
def test_actor_critic_shapes_and_paper_architecture(encoder):
    net = ActorCritic((10, 10, 4), 6, 64, encoder)
    obs = torch.zeros(3, 10, 10, 4, dtype=torch.uint8)
    obs[:, 2, 2, 0], obs[:, 2, 2, 3] = 10, 1
    logits, value = net(obs)
    assert logits.shape == (3, 6) and value.shape == (3,)
    for body in (net.actor, net.critic):  # 2-layer MLP, 64 hidden, ReLU
        linears = [m for m in body if isinstance(m, torch.nn.Linear)]
        assert len(linears) == 2 and linears[0].out_features == 64
        assert any(isinstance(m, torch.nn.ReLU) for m in body)
    assert np.isclose(torch.softmax(logits, -1).sum(-1).detach().numpy(), 1).all()


def _real_rollout(env: str, steps: int = 40) -> torch.Tensor:
    task = get_task(env)
    envs = [task.make_env() for _ in range(4)]
    rng = np.random.default_rng(0)
    out = []
    for i, e in enumerate(envs):
        obs, _ = e.reset(seed=i)
        for _ in range(steps):
            out.append(obs)
            obs, _, term, trunc, _ = e.step(int(rng.integers(task.n_actions)))
            if term or trunc:
                obs, _ = e.reset(seed=i + 100)
    return torch.from_numpy(np.stack(out))


@pytest.mark.parametrize("env", ["SimpleDoorKey", "TwoDoorKey"])
def test_the_first_layers_over_the_non_zero_columns_compute_the_dense_maths(env):
    """The sparse path skips only exact zeros: the same outputs and gradients as the dense
    layers up to float summation order, and it is the path MiniGrid's maps take."""
    obs = _real_rollout(env)
    task = get_task(env)
    net = ActorCritic(tuple(obs.shape[1:]), task.n_actions)
    enc = net.encode(obs)
    selected, cols = net.select_columns(enc)
    assert cols is not None and len(cols) < 0.5 * net.enc.n_features  # the maps are mostly zeros
    dense_x = net.enc.features(enc)
    assert torch.equal(dense_x[:, cols], net.enc.features(selected)) and not dense_x[:, np.setdiff1d(
        np.arange(dense_x.shape[1]), cols.numpy())].any()
    for got in (net.forward_encoded(enc), net.forward_encoded(selected, cols)):
        want = (net.actor(dense_x), net.critic(dense_x).squeeze(-1))
        assert all(torch.allclose(g, w, rtol=1e-5, atol=1e-6) for g, w in zip(got, want))
    grads = []
    for forward in (lambda: net.forward_encoded(selected, cols), lambda: (net.actor(dense_x), net.critic(dense_x))):
        net.zero_grad()
        logits, values = forward()
        (logits.square().sum() + values.square().sum()).backward()
        grads.append([p.grad.clone() for p in net.parameters()])
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-6) for a, b in zip(*grads))
    unseen = np.setdiff1d(np.arange(dense_x.shape[1]), cols.numpy())
    assert not grads[0][0][:, unseen].any()  # a column that is zero everywhere gets no gradient either way


@pytest.mark.parametrize("shape", [(8, 6084), (300, 1444), (7, 13), (5, 18), (3, 40)])
def test_sparse_columns_are_the_columns_non_zero_in_some_row(shape):
    from ihac_cli.algos.networks import SPARSE_INPUT_SHARE, _sparse_columns, seen_columns

    rng = np.random.default_rng(1)
    for density in (0.01, 0.3, 0.9):
        x = torch.from_numpy(((rng.random(shape) < density) * rng.integers(1, 256, shape)).astype(np.uint8))
        want = x.any(0).nonzero().squeeze(1)
        got = _sparse_columns(x)
        if len(want) > SPARSE_INPUT_SHARE * shape[1]:
            assert got is None
        else:
            assert got is not None and got.dtype == torch.int64 and torch.equal(got, want)
        if got is not None:
            assert torch.equal(_sparse_columns(x.float()), want)  # the float path
    stacked = torch.from_numpy(rng.integers(0, 2, (3, *shape)).astype(np.uint8) * 7)
    assert torch.equal(seen_columns(stacked), stacked.any(1))  # per seed, as StackedActor asks


@pytest.mark.parametrize("change", ["fused adam", "in place", "load_state_dict"])
def test_acting_after_the_weights_change_uses_the_new_weights(change):
    """The acting copies of the first layers (``ActorCritic._weights_at``) are never stale:
    fused Adam moves the weights without bumping their version counters."""
    net = ActorCritic((6, 6, 4), 6, 16, "ego")
    obs = torch.zeros(4, 6, 6, 4, dtype=torch.uint8)
    obs[:, 2, 2, 0], obs[:, 2, 2, 3], obs[:, 1, 3, 0] = 10, 1, 5

    def forward_anew():  # the columns gathered from the layers, as with a gradient wanted
        with torch.enable_grad():
            return net(obs)

    with torch.inference_mode():  # as PPO.act
        before = net(obs)
    assert all(torch.equal(a, b) for a, b in zip(before, forward_anew(), strict=True))
    if change == "fused adam":
        opt = torch.optim.Adam(net.parameters(), lr=0.1, fused=True)
        forward_anew()[0].sum().backward()
        opt.step()
    elif change == "in place":
        with torch.no_grad():
            net.actor[0].weight.mul_(2)
    else:
        other = ActorCritic((6, 6, 4), 6, 16, "ego")
        net.load_state_dict(other.state_dict())
    with torch.inference_mode():
        after = net(obs)
    assert not torch.equal(after[0], before[0])
    assert all(torch.equal(a, b.detach()) for a, b in zip(after, forward_anew(), strict=True))


def test_a_frozen_copy_keeps_its_acting_copies_across_other_nets_steps():
    """Eq. 1's target and the anchor are frozen copies: a copy starts without the original's
    acting copies, and keeps its own while other networks' optimizers step."""
    import copy

    net = ActorCritic((6, 6, 4), 6, 16, "ego")
    obs = torch.zeros(4, 6, 6, 4, dtype=torch.uint8)
    obs[:, 2, 2, 0], obs[:, 2, 2, 3], obs[:, 1, 3, 0] = 10, 1, 5
    with torch.inference_mode():
        net(obs)
    assert net._transposed is not None
    frozen = copy.deepcopy(net).requires_grad_(False)
    assert frozen._transposed is None
    with torch.no_grad():
        want = frozen(obs)
    kept = frozen._transposed[1]
    opt = torch.optim.Adam(net.parameters(), lr=0.1, fused=True)
    net(obs)[0].sum().backward()
    opt.step()
    with torch.no_grad():
        again = frozen(obs)
        assert frozen._transposed[1] is kept and all(torch.equal(a, b) for a, b in zip(again, want, strict=True))
        frozen.actor[0].weight.add_(1.0)
        moved = frozen(obs)
    assert frozen._transposed[1] is not kept and not torch.equal(moved[0], want[0])
