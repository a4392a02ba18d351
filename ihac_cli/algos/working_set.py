"""An update's working set: the first layers' weight columns that its Adam steps can move
(PPO's ``PPO.update_steps`` and IHAC's eq.-1 ``ihac.update_il``), held as compact copies for
the update, which then computes what stepping the whole layers computes, bit for bit.

An update selects its rollout's non-zero input columns once (``ActorCritic.select_columns``:
MiniGrid's maps, ``networks.SPARSE_INPUT_SHARE``), and every minibatch's forward pass reads
the first layers' weights at those columns. During the update the set holds them in two parts:

- the rollout's columns (``leaves``), in the order the forward pass reads them. The forward
  pass multiplies by them directly and autograd builds their gradient: the whole layers'
  path instead gathers those columns from each layer at every minibatch and scatters their
  gradient back into a zero gradient of the layer's whole shape;
- the other columns with a non-zero Adam moment (``rest``). Their gradient is an exact zero at
  every step, but Adam still moves them while their moments decay, so they are stepped with a
  zero gradient.

A column in neither part has a zero gradient and zero moments, and Adam leaves it, and them,
as they are: m = β1·0 + (1-β1)·0, v likewise, p - lr·0. On TwoDoorKey (6,084 inputs) a PPO run
that finds no reward has non-zero moments in 14-41 % of them after 5,000 iterations.

Why the floats are the same: the products are the same products over the same layouts; Adam
is elementwise (the same fused kernel; each element the same floats where the hidden units
are a multiple of ``SIMD_FLOATS``); gradient clipping's norm is the one thing that sums
differently over the copies. So it is taken over the copies first and, only where that
comes within ``CLIP_MARGIN`` of the limit, again over the whole layers' gradients as they lie
(a zero buffer with the rollout's columns copied in), and that norm decides and scales the
clipping. When the update ends, the copies are written back into the layers and into
``torch.optim.Adam``'s own state, which checkpoints hold as before.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.optim.adam import adam

from .optim import clip_gradients

if TYPE_CHECKING:
    from .networks import ActorCritic


#: The fused Adam kernel steps a tensor's elements 16 at a time (8 with AVX2) and its last
#: ``numel % 16`` one by one, which may round otherwise. With the hidden units a multiple of
#: 16, a compact copy and the whole layer have no such remainder: each element the same floats.
SIMD_FLOATS = 16

#: The layers' weights below which the whole layers' update is the cheaper: SimpleDoorKey's
#: 1,444 x 64 stay in the cache, and the set's copies in and out of an update cost more than
#: its steps save (a late SimpleDoorKey PPO update, 296 samples: 21.4 ms with the set, 19.3 ms
#: without; a TwoDoorKey one of 6,084 x 64: 138.7 ms against 192.7, ``speed-0.5.3/set-or-not.txt``).
MIN_LAYER_WEIGHTS = 2**17

#: Where the copies' gradient norm is below the limit by more than this share, the whole
#: layers' norm (the same squares summed in another order, off by far less) is below it too,
#: and nothing is clipped either way. Within it the whole layers' norm is taken: rarely (none of
#: TwoDoorKey's and SimpleDoorKey's first 300 PPO minibatch steps, 0.4 % and 0.7 % of the rest of
#: their first 40 iterations).
CLIP_MARGIN = 0.01


class WorkingSet:
    """The compact copies of one network's first-layer weights for one update over the input
    columns ``cols``, with ``rest`` the other columns whose Adam moments are non-zero."""

    def __init__(self, net: ActorCritic, optimizer: torch.optim.Adam, cols: torch.Tensor, rest: torch.Tensor):
        self.weights = [net.actor[0].weight, net.critic[0].weight]
        self.optimizer = optimizer
        self.params = list(net.parameters())
        # Adam's state as torch.optim.Adam begins it; a layer that no step of the update moves
        # (the critic of eq. 1's policy-only variant) must come out without one, as it would.
        self.begun = [not optimizer.state.get(w) for w in self.weights]
        states = [self._state(w) for w in self.weights]
        self.cols, self.rest_cols = cols, rest
        with torch.no_grad():
            self.leaves = [w.index_select(1, cols).requires_grad_() for w in self.weights]
            self.rest = [w.index_select(1, rest) for w in self.weights]
        self.exp_avgs = [s["exp_avg"].index_select(1, cols) for s in states]
        self.exp_avg_sqs = [s["exp_avg_sq"].index_select(1, cols) for s in states]
        self.rest_exp_avgs = [s["exp_avg"].index_select(1, rest) for s in states]
        self.rest_exp_avg_sqs = [s["exp_avg_sq"].index_select(1, rest) for s in states]
        self.rest_grads = [torch.zeros_like(r) for r in self.rest]  # never written: an exact zero
        self.steps = [s["step"] for s in states]
        # The kernel counts a step for each tensor it is given: the rest's own counters, kept
        # level with the layers' (which are Adam's state itself).
        self.rest_steps = [s.clone() for s in self.steps]
        self._whole_grads: list[torch.Tensor] | None = None

    def _state(self, weight: torch.Tensor) -> dict[str, torch.Tensor]:
        """Adam's state of ``weight``, begun as ``torch.optim.Adam`` begins it (fused)."""
        state = self.optimizer.state[weight]
        if not state:
            state["step"] = torch.zeros((), dtype=torch.float32, device=weight.device)
            state["exp_avg"] = torch.zeros_like(weight, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(weight, memory_format=torch.preserve_format)
        return state

    def take(self, cols: torch.Tensor) -> list[torch.Tensor]:
        """The actor's and the critic's first-layer weights at ``cols``: the update's own columns."""
        if cols is not self.cols and not torch.equal(cols, self.cols):
            raise RuntimeError("an update's forward pass used input columns other than its rollout's")
        return self.leaves

    def zero_grad(self) -> None:
        for leaf in self.leaves:
            leaf.grad = None

    def clip(self, max_norm: float) -> None:
        """Gradient clipping as the whole layers' (``optim.clip_gradients``) clips."""
        swap = {id(w): leaf for w, leaf in zip(self.weights, self.leaves, strict=True)}
        holders = [p for p in (swap.get(id(p), p) for p in self.params) if p.grad is not None]
        if not holders:
            return
        total = nn.utils.get_total_norm([p.grad for p in holders], foreach=True)
        if float(total) * (1 + CLIP_MARGIN) + 1e-6 < max_norm:
            return  # within the limit, by more than any difference in summation order
        whole = {id(w): buf for w, buf in zip(self.weights, self._whole(), strict=True)}
        # The whole layers' gradients in the network's order, as clip_gradients would see them.
        grads = [whole[id(p)].index_copy_(1, self.cols, swap[id(p)].grad) if id(p) in swap else p.grad
                 for p in self.params if (swap.get(id(p), p)).grad is not None]
        total = nn.utils.get_total_norm(grads, foreach=True)
        if (max_norm / (total + 1e-6)).item() < 1.0:
            nn.utils.clip_grads_with_norm_(holders, max_norm, total, foreach=True)

    def _whole(self) -> list[torch.Tensor]:
        """Gradients of the whole layers' shape, zero outside the rollout's columns (which each
        clipped step overwrites): made at the update's first step near the limit."""
        if self._whole_grads is None:
            self._whole_grads = [torch.zeros_like(w) for w in self.weights]
        return self._whole_grads

    def step(self) -> None:
        """Adam's step of the copies, with the optimizer's settings: a layer's rest where its
        rollout's columns have a gradient (else the whole layer would not be stepped)."""
        held = [i for i, leaf in enumerate(self.leaves) if leaf.grad is not None]
        if not held:
            return
        params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
        for i in held:
            params.append(self.leaves[i])
            grads.append(self.leaves[i].grad)
            exp_avgs.append(self.exp_avgs[i])
            exp_avg_sqs.append(self.exp_avg_sqs[i])
            steps.append(self.steps[i])
            if len(self.rest_cols):
                params.append(self.rest[i])
                grads.append(self.rest_grads[i])
                exp_avgs.append(self.rest_exp_avgs[i])
                exp_avg_sqs.append(self.rest_exp_avg_sqs[i])
                steps.append(self.rest_steps[i])
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        with torch.no_grad():
            adam(params, grads, exp_avgs, exp_avg_sqs, [], steps, fused=True, amsgrad=False, beta1=beta1,
                 beta2=beta2, lr=group["lr"], weight_decay=0.0, eps=group["eps"], maximize=False)

    def write_back(self) -> None:
        """The copies into the layers and Adam's state; that state in the order
        ``torch.optim.Adam`` would have begun it, the network's (so checkpoints list it alike)."""
        with torch.no_grad():
            for i, weight in enumerate(self.weights):
                state = self.optimizer.state[weight]
                if self.begun[i] and not float(state["step"]):  # begun here and never stepped
                    del self.optimizer.state[weight]
                    continue
                for cols, leaf, m, v in ((self.cols, self.leaves[i], self.exp_avgs[i], self.exp_avg_sqs[i]),
                                         (self.rest_cols, self.rest[i], self.rest_exp_avgs[i],
                                          self.rest_exp_avg_sqs[i])):
                    weight.index_copy_(1, cols, leaf)
                    state["exp_avg"].index_copy_(1, cols, m)
                    state["exp_avg_sq"].index_copy_(1, cols, v)
        held = self.optimizer.state
        for p in [p for p in self.params if p in held]:
            held[p] = held.pop(p)


def moment_columns(state: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per input column of a (hidden, inputs) weight's Adam state, whether a moment is non-zero."""
    return (state["exp_avg"] != 0).any(0) | (state["exp_avg_sq"] != 0).any(0)


def moved(net: ActorCritic, optimizer: torch.optim.Optimizer) -> torch.Tensor:
    """Per input column, whether either first layer has a non-zero Adam moment there."""
    out = torch.zeros(net.actor[0].weight.shape[1], dtype=torch.bool)
    for weight in (net.actor[0].weight, net.critic[0].weight):
        state = optimizer.state.get(weight)
        if state:
            out |= moment_columns(state)
    return out


def applies(net: ActorCritic, optimizer: torch.optim.Optimizer, cols: torch.Tensor | None) -> bool:
    """Whether an update over the input columns ``cols`` steps a working set: the columns are
    selected, the layers hold at least ``MIN_LAYER_WEIGHTS``, the optimizer is the fused Adam
    this module reproduces, and the layers' hidden units are a multiple of ``SIMD_FLOATS``."""
    if cols is None or not isinstance(optimizer, torch.optim.Adam) or len(optimizer.param_groups) != 1:
        return False
    if net.actor[0].weight.numel() < MIN_LAYER_WEIGHTS:
        return False
    group = optimizer.param_groups[0]
    return (bool(group["fused"]) and not group["amsgrad"] and not group["maximize"] and group["weight_decay"] == 0
            and net.actor[0].weight.shape[0] % SIMD_FLOATS == 0 and net.critic[0].weight.shape[0] % SIMD_FLOATS == 0)


@contextmanager
def working_set(net: ActorCritic, optimizer: torch.optim.Optimizer, cols: torch.Tensor | None) -> Iterator[None]:
    """For the duration of one update over the rollout's input columns ``cols``, step the
    first layers' working set (where ``applies``); written back however the update ends."""
    if not applies(net, optimizer, cols):
        yield
        return
    assert cols is not None
    rest = moved(net, optimizer)
    rest[cols] = False
    ws = net.working = WorkingSet(net, optimizer, cols, rest.nonzero().squeeze(1))  # type: ignore[arg-type]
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
    if ws is None:
        clip_gradients(net.parameters(), max_norm)
        optimizer.step()
        return
    ws.clip(max_norm)
    optimizer.step()
    ws.step()
