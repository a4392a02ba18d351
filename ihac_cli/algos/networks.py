"""The actor-critic: separate 2-layer MLP actor and critic (the paper's MiniGrid network:
64 hidden, ReLU) over the features of an *encoder*.

Encoders belong to the task families: the contract and the registry are in
``ihac_cli.envs.encoders``, each family's own in its ``network.py`` (MiniGrid's ``ego`` and
``flat`` memory-map encoders in ``ihac_cli/envs/minigrid/network.py``). The network builds
the one ``TrainConfig.encoder`` names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.optim.optimizer import register_optimizer_step_post_hook

from ..envs.encoders import make_encoder

if TYPE_CHECKING:
    from .working_set import WorkingSet

#: The first layers run over only the input columns that are non-zero somewhere in the batch
#: when at most this share of them is (MiniGrid's maps: 3 % of a SimpleDoorKey sample's, a
#: quarter of a TwoDoorKey rollout's): the same sums without their exact zeros, so the same
#: maths up to float summation order, at a fraction of the multiply-adds.
SPARSE_INPUT_SHARE = 0.5


#: Optimizer steps taken anywhere in this process. Fused Adam moves weights without bumping
#: their version counters, so the acting copies (``ActorCritic._weights_at``) key on this too.
_optimizer_steps = [0]


def _count_step(*_: object) -> None:
    _optimizer_steps[0] += 1


register_optimizer_step_post_hook(_count_step)


def seen_columns(x: torch.Tensor) -> torch.Tensor:
    """(..., rows, inputs) -> (..., inputs): whether each column is non-zero in some row."""
    width = next((n for n in (8, 4, 2) if x.shape[-1] % n == 0), 1)
    if x.dtype == torch.uint8 and width > 1 and x.device.type == "cpu" and x.is_contiguous() and not x.requires_grad:
        # The rows OR-ed together several bytes at a time: the same columns, faster than any().
        words = x.numpy().view(np.dtype(f"u{width}"))
        return torch.from_numpy(np.bitwise_or.reduce(words, axis=-2).view(np.uint8) != 0)
    return x.any(-2)


def _sparse_columns(x: torch.Tensor) -> torch.Tensor | None:
    """The columns of a (batch, inputs) tensor that are non-zero in some row, where they are
    at most ``SPARSE_INPUT_SHARE`` of them (else None: the dense layers are as cheap)."""
    cols = seen_columns(x).nonzero().squeeze(1)
    return cols if len(cols) <= SPARSE_INPUT_SHARE * x.shape[1] else None


def _layer(inp: int, out: int, std: float) -> nn.Linear:
    layer = nn.Linear(inp, out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """Actor: embedding -> 64 -> ReLU -> action logits. Critic: embedding -> 64 -> ReLU -> V(s).
    With ``aux_head``, PPG's auxiliary value head on the actor's hidden layer (``forward_aux``)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: int = 64, encoder: str = "ego",
                 critic: str = "v", aux_head: bool = False):
        super().__init__()
        self.encoder, self.critic_kind = encoder, critic
        # An encoder with parameters (an nn.Module) becomes a submodule: it trains with the heads.
        self.enc = make_encoder(encoder, tuple(obs_shape))
        inputs = self.enc.n_features
        self.actor = nn.Sequential(_layer(inputs, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, n_actions, 0.01))
        # critic "q": Q(s, ·) over the actions (IHAC's eq. 1); PPO then uses V = Σ_a π(a|s) Q(s, a).
        self.critic = nn.Sequential(_layer(inputs, hidden, np.sqrt(2)), nn.ReLU(),
                                    _layer(hidden, n_actions if critic == "q" else 1, 1.0))
        # PPG's auxiliary value head on the actor's hidden layer (Cobbe et al. 2021): trained in
        # the auxiliary phase only, it carries value features into the policy's own layer, which
        # with separate heads nothing else does. Built last, so the heads' initial weights are the
        # same with it or without.
        self.aux_value = _layer(hidden, 1, 1.0) if aux_head else None
        #: During a PPO or eq.-1 update, the first layers' working set (``algos/working_set.py``): the
        #: compact weights that update trains, which the forward pass then reads.
        self.working: WorkingSet | None = None
        self._transposed: tuple[tuple, list[torch.Tensor]] | None = None

    def __getstate__(self) -> dict:
        state = super().__getstate__()
        return {**state, "_transposed": None}  # copies and pickles leave the acting copies behind

    def encoded_shape(self) -> tuple[int, ...]:
        """The shape of one observation's encoding (what the rollout buffer stores)."""
        return tuple(self.enc.encoded_shape)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 observations -> uint8 network input (the rollout buffer stores this, so
        updates do not redo the encoding every epoch)."""
        return self.enc.encode(obs)

    def forward_encoded(self, enc: torch.Tensor, cols: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(action logits, V(s)); ``cols``: ``enc`` holds only these columns (``select_columns``)."""
        logits, out = self.forward_q(enc, cols)
        return logits, self._value(logits, out)

    def select_columns(self, enc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(the columns of the flattened encodings that are non-zero in any of them, those
        columns) where the encoder is elementwise and they are few enough, else (enc, None):
        an update selects them once for its whole rollout instead of once per minibatch."""
        if not self.enc.elementwise:
            return enc, None
        flat = enc.reshape(enc.shape[0], -1)
        cols = _sparse_columns(flat)
        return (enc, None) if cols is None else (flat.index_select(1, cols), cols)

    def forward_q(self, enc: torch.Tensor, cols: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(action logits, raw critic output: Q(s, ·) for a q critic, V(s) otherwise)."""
        hidden_a, hidden_c = self._hidden(*self._inputs(enc, cols))
        return self.actor[2](hidden_a), self.critic[2](hidden_c)

    def forward_aux(self, enc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action logits, V(s), the actor's auxiliary V(s)): PPG's auxiliary phase."""
        if self.aux_value is None:
            raise ValueError("this network has no auxiliary value head (ActorCritic(aux_head=True))")
        hidden_a, hidden_c = self._hidden(*self._inputs(enc))
        logits = self.actor[2](hidden_a)
        return logits, self._value(logits, self.critic[2](hidden_c)), self.aux_value(hidden_a).squeeze(-1)

    def _inputs(self, enc: torch.Tensor, cols: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(the first layers' inputs, the input columns they hold: None for all). Only the
        columns non-zero somewhere in the batch where they are few: an elementwise encoder's
        before its features, a parameter-free encoder's after."""
        if cols is None and self.enc.elementwise:
            enc, cols = self.select_columns(enc)
        x = self.enc.features(enc)
        if cols is None and not self.enc.elementwise and x.dim() == 2 and not x.requires_grad:
            cols = _sparse_columns(x)
            if cols is not None:
                x = x.index_select(1, cols)
        return x, cols

    def _hidden(self, x: torch.Tensor, cols: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's and the critic's hidden layers; ``cols``: ``x`` holds only these input columns."""
        actor, critic = self.actor[0], self.critic[0]
        if self.working is not None:
            if cols is None:
                raise RuntimeError("a forward pass over all input columns during an update of the working set")
            weight_a, weight_c = self.working.take(cols)
            return F.relu(F.linear(x, weight_a, actor.bias)), F.relu(F.linear(x, weight_c, critic.bias))
        if cols is None:
            return F.relu(actor(x)), F.relu(critic(x))
        weight_a, weight_c = (self._weights_at(cols) if not torch.is_grad_enabled() else
                              (actor.weight.index_select(1, cols), critic.weight.index_select(1, cols)))
        return F.relu(F.linear(x, weight_a, actor.bias)), F.relu(F.linear(x, weight_c, critic.bias))

    def _weights_at(self, cols: torch.Tensor) -> list[torch.Tensor]:
        """The first layers' weights at ``cols`` where no gradient is wanted (acting, evaluation):
        rows of transposed copies, kept while the layers stay as they are (a rollout's steps),
        turned back: the same floats in the same layout as the layers' columns, gathered faster
        (a row is contiguous; a column's elements lie a row apart, each a cache miss once an env
        step has evicted the layers). Kept until an optimizer steps or
        the layers change in place; not seen: writes through ``.data`` and a call of
        ``torch.optim``'s functional kernels (which nothing here makes on these layers)."""
        weights = (self.actor[0].weight, self.critic[0].weight)
        # Frozen layers (eq. 1's target, the anchor) no optimizer steps: only in-place writes move them.
        steps = _optimizer_steps[0] if any(w.requires_grad for w in weights) else None
        key = (steps, *((id(w), w.data_ptr(), w._version) for w in weights))
        if self._transposed is None or self._transposed[0] != key:
            self._transposed = (key, [w.detach().t().contiguous() for w in weights])
        return [t.index_select(0, cols).t().contiguous() for t in self._transposed[1]]

    def _value(self, logits: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        if self.critic_kind == "q":
            # The policy is a constant weight here: PPO's value loss must not move the actor.
            return (torch.softmax(logits, -1).detach() * out).sum(-1)
        return out.squeeze(-1)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.enc.features(self.encode(obs))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_encoded(self.encode(obs))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.forward(obs)[1]
