"""An update's working set: the first layers' weight columns that its Adam steps can move
(PPO's ``PPO.update_steps`` and IHAC's eq.-1 ``ihac.update_il``).

The first layers see a few hundred to a few thousand of their inputs non-zero (MiniGrid's
maps: ``networks.SPARSE_INPUT_SHARE``). A column outside the update's inputs gets an exact zero
gradient at every step, and where its Adam moments are zero too, Adam leaves it, and them,
as they are: m = β1·0 + (1-β1)·0, v likewise, p - lr·0. So an update need only step the
columns in its rollout or with a non-zero moment, the *working set*, not the whole
(hidden, inputs) weight: on TwoDoorKey (6,084 inputs) a PPO run that finds no reward has non-zero
moments in 14-41 % of them after 5,000 iterations, and its next rollout's columns join those.

During an update the working set's weights, gradients and moments are compact copies
(hidden, |set|). The forward pass takes the minibatch's columns from the copy, autograd builds
the copy's gradient, and Adam steps the copy: the same fused kernel, elementwise, so each
element gets the same floats where the hidden units are a multiple of ``SIMD_FLOATS``. When the
update ends, the copies are written back into the layer and into ``torch.optim.Adam``'s own
state, which checkpoints hold as before. Only gradient
clipping's norm sees the set's gradients laid out otherwise, so it sums the same terms in
another order and may round differently in its last bit.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

import torch
from torch.optim.adam import adam

from .optim import clip_gradients

if TYPE_CHECKING:
    from .networks import ActorCritic


#: An update steps the working set where it is at most this share of the inputs; a larger
#: one saves less than its copies cost (a working TwoDoorKey agent's set passes half of its
#: 6,084 inputs late in a run).
WORKING_SET_SHARE = 0.5

#: ... and where it skips at least this many weights a layer. Below it the whole layers'
#: Adam step is cheap already (SimpleDoorKey's 1,444 x 64 weights stay in the cache), and the
#: copies cost what they save: SimpleDoorKey's runs trained 0.90x as fast (0.96x in CPU time)
#: with the set as without it (``results/benchmarks/throughput-0.5.2/SimpleDoorKey-set-or-not``).
MIN_SKIPPED_WEIGHTS = 2**17

#: The fused Adam kernel steps a tensor's elements 16 at a time (8 with AVX2) and its last
#: ``numel % 16`` one by one, which may round otherwise. With the hidden units a multiple of
#: 16, a compact copy and the whole layer have no such remainder: each element the same floats.
SIMD_FLOATS = 16


class WorkingSet:
    """The compact copies of one network's first-layer weights over ``columns`` for one update."""

    def __init__(self, net: ActorCritic, optimizer: torch.optim.Adam, columns: torch.Tensor):
        self.weights = [net.actor[0].weight, net.critic[0].weight]
        self.optimizer = optimizer
        self.params = list(net.parameters())
        states = [self._state(w) for w in self.weights]
        self.columns = columns
        self.position = torch.full((self.weights[0].shape[1],), -1, dtype=torch.long)
        self.position[columns] = torch.arange(len(columns))
        with torch.no_grad():
            self.leaves = [w.index_select(1, columns).requires_grad_() for w in self.weights]
        self.exp_avgs = [s["exp_avg"].index_select(1, columns) for s in states]
        self.exp_avg_sqs = [s["exp_avg_sq"].index_select(1, columns) for s in states]
        self.steps = [s["step"] for s in states]
        self._cols: torch.Tensor | None = None
        self._at: torch.Tensor | None = None

    @staticmethod
    def columns_of(net: ActorCritic, optimizer: torch.optim.Optimizer, cols: torch.Tensor) -> torch.Tensor:
        """The working set of an update over the input columns ``cols``: those and the columns
        with a non-zero Adam moment in either first layer."""
        touched = torch.zeros(net.actor[0].weight.shape[1], dtype=torch.bool)
        touched[cols] = True
        for weight in (net.actor[0].weight, net.critic[0].weight):
            state = optimizer.state.get(weight)
            if state:
                touched |= (state["exp_avg"] != 0).any(0) | (state["exp_avg_sq"] != 0).any(0)
        return touched.nonzero().squeeze(1)

    def _state(self, weight: torch.Tensor) -> dict[str, torch.Tensor]:
        """Adam's state of ``weight``, begun as ``torch.optim.Adam`` begins it (fused)."""
        state = self.optimizer.state[weight]
        if not state:
            state["step"] = torch.zeros((), dtype=torch.float32, device=weight.device)
            state["exp_avg"] = torch.zeros_like(weight, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(weight, memory_format=torch.preserve_format)
        return state

    def take(self, cols: torch.Tensor) -> list[torch.Tensor]:
        """The actor's and the critic's first-layer weights at ``cols`` (all in the set)."""
        if cols is not self._cols:
            at = self.position[cols]
            if bool((at < 0).any()):
                raise RuntimeError("an update's forward pass used input columns outside its working set")
            self._cols, self._at = cols, at
        return [leaf.index_select(1, self._at) for leaf in self.leaves]

    def gradient_holders(self) -> list[torch.Tensor]:
        """The network's parameters with the first-layer weights replaced by their copies: what
        gradient clipping sees, in the same order."""
        swap = {id(w): leaf for w, leaf in zip(self.weights, self.leaves, strict=True)}
        return [swap.get(id(p), p) for p in self.params]

    def zero_grad(self) -> None:
        for leaf in self.leaves:
            leaf.grad = None

    def step(self) -> None:
        """Adam's step of the copies, with the optimizer's settings."""
        held = [i for i, leaf in enumerate(self.leaves) if leaf.grad is not None]
        if not held:
            return
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        with torch.no_grad():
            adam([self.leaves[i] for i in held], [self.leaves[i].grad for i in held],
                 [self.exp_avgs[i] for i in held], [self.exp_avg_sqs[i] for i in held], [],
                 [self.steps[i] for i in held], fused=True, amsgrad=False, beta1=beta1, beta2=beta2,
                 lr=group["lr"], weight_decay=0.0, eps=group["eps"], maximize=False)

    def write_back(self) -> None:
        """The copies into the layers and Adam's state; that state in the order
        ``torch.optim.Adam`` would have begun it, the network's (so checkpoints list it alike)."""
        with torch.no_grad():
            for weight, leaf, m, v in zip(self.weights, self.leaves, self.exp_avgs, self.exp_avg_sqs, strict=True):
                state = self.optimizer.state[weight]
                weight.index_copy_(1, self.columns, leaf)
                state["exp_avg"].index_copy_(1, self.columns, m)
                state["exp_avg_sq"].index_copy_(1, self.columns, v)
        held = self.optimizer.state
        for p in [p for p in self.params if p in held]:
            held[p] = held.pop(p)


def applies(net: ActorCritic, optimizer: torch.optim.Optimizer, cols: torch.Tensor | None) -> bool:
    """Whether an update over the input columns ``cols`` can step a working set: the columns
    are selected, the optimizer is the fused Adam this module reproduces, and the layers'
    hidden units are a multiple of ``SIMD_FLOATS``."""
    if cols is None or not isinstance(optimizer, torch.optim.Adam) or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    return (bool(group["fused"]) and not group["amsgrad"] and not group["maximize"] and group["weight_decay"] == 0
            and net.actor[0].weight.shape[0] % SIMD_FLOATS == 0 and net.critic[0].weight.shape[0] % SIMD_FLOATS == 0)


@contextmanager
def working_set(net: ActorCritic, optimizer: torch.optim.Optimizer, cols: torch.Tensor | None) -> Iterator[None]:
    """For the duration of one update over the rollout's input columns ``cols``, step the
    first layers' working set (where ``applies``, and the set is small and skips enough:
    ``WORKING_SET_SHARE``, ``MIN_SKIPPED_WEIGHTS``); written back however the update ends."""
    hidden, inputs = net.actor[0].weight.shape

    def small(n: int) -> bool:
        return n <= WORKING_SET_SHARE * inputs and (inputs - n) * hidden >= MIN_SKIPPED_WEIGHTS

    # The set holds the rollout's columns at least: where those are too many, skip the moments' pass.
    columns = (WorkingSet.columns_of(net, optimizer, cols)  # type: ignore[arg-type]
               if applies(net, optimizer, cols) and small(len(cols)) else None)  # type: ignore[arg-type]
    if columns is None or not small(len(columns)):
        yield
        return
    ws = net.working = WorkingSet(net, optimizer, columns)  # type: ignore[arg-type]
    try:
        yield
    finally:
        if net.working is ws:
            net.working = None
        ws.write_back()


def zero_grad(net: ActorCritic, optimizer: torch.optim.Optimizer) -> None:
    """``optimizer.zero_grad(set_to_none=True)``, the set's copies' gradients too."""
    optimizer.zero_grad(set_to_none=True)
    if net.working is not None:
        net.working.zero_grad()


def clip_and_step(net: ActorCritic, optimizer: torch.optim.Optimizer, max_norm: float) -> None:
    """Gradient clipping over all of ``net``'s gradients, then Adam's step."""
    ws = net.working
    clip_gradients(net.parameters() if ws is None else ws.gradient_holders(), max_norm)
    optimizer.step()
    if ws is not None:
        ws.step()
