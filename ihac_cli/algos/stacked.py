"""The batched computations of ``--batch-seeds``: several seeds' action requests
(``PPO.rollout``) answered with one forward over the networks' weights stacked, each seed's
actions drawn from its own generator. A seed's products depend on its own inputs alone, never
on its batch-mates', so a run trained in any batch, or alone with these computations
(``run_stacked``), is the same bit for bit. PPO's minibatch steps run one seed at a time
(``ppo.plain_step``): stacked, they took 1.2-1.3x longer than one after another
(``benchmarks/batch_seeds.py --split``: the seeds' padded column lists seldom match, and a
matched pass saves no multiply-adds).

At these sizes (8 envs, a 64-unit MLP) acting is dispatch-bound: some 25 small operations per
step whatever the batch. K seeds' requests stacked take one set of them for all K. Per seed
it is ``PPO.act``'s computation: the same features, log-probabilities, mixture and draws of the
seed's generator; only the matrix products run batched (``torch.baddbmm``), so their sums may
round in another order.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .networks import SPARSE_INPUT_SHARE, ActorCritic, seen_columns
from .ppo import ActRequest, Rollout, mixes, mixture, plain_step


def stackable(encoder: Any) -> bool:
    """Whether seeds of a network with this encoder can act stacked: it has no weights of its
    own (those would differ per seed, and the stacked forward runs one network's encoder)."""
    return not (isinstance(encoder, nn.Module) and any(True for _ in encoder.parameters()))


#: The shortest padded column list: below it the products cost the same.
_MIN_PADDED = 32


def run_stacked(steps: Rollout) -> Any:
    """Drive a rollout, an update (or a whole training run) answering each request for this
    seed alone with the batch computations (a batch of one): a run begun in a batch resumed
    alone (``rundir.computation``)."""
    actor = StackedActor()
    try:
        request = next(steps)
        while True:
            answer = actor.act([request])[0] if isinstance(request, ActRequest) else plain_step(request)
            request = steps.send(answer)
    except StopIteration as done:
        return done.value


def _padded_length(count: int) -> int:
    """A seed's column list is padded to a power of two of its own count (at least
    ``_MIN_PADDED``): its products' kernel then depends on its own inputs alone."""
    return max(_MIN_PADDED, 1 << (count - 1).bit_length())


def _pad(columns: torch.Tensor, length: int, filler: int) -> torch.Tensor:
    """A seed's column list cut or padded with ``filler`` to ``length``."""
    if len(columns) >= length:
        return columns[:length]
    return torch.cat([columns, columns.new_full((length - len(columns),), filler)])


def _layers(net: ActorCritic) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(weight, bias) of the actor's and the critic's two layers."""
    return [(layer.weight, layer.bias) for layer in (net.actor[0], net.actor[2], net.critic[0], net.critic[2])]


class StackedActor:
    """Answers K requests at once.

    Each seed's first layers run over its own non-zero input columns, as ``ActorCritic``'s do
    alone, padded with a column of zeros (its weight row is zero too) to a power-of-two length
    of its own count: the padding adds exact zeros after the real terms, and a seed's products
    depend on its own inputs and length alone, never on its batch-mates' (so a batch resumed
    with its seeds at other iterations goes on exactly). They equal the seed's products alone
    where the matrix library keeps its kernel for both lengths (short lists, on this machine);
    otherwise they differ in summation order. An output layer of one unit (a V head) runs per
    seed: its batched product rounds otherwise.

    The stacked weights are kept between requests: a seed's are copied in again after the first
    step of each of its rollouts (only between rollouts may its network change), all of them
    when the set of seeds changes. A seed whose inputs are too dense for column selection acts
    alone, by ``PPO.act``, alone or in a batch alike."""

    def __init__(self) -> None:
        self._nets: list[ActorCritic] = []
        self._weights: list[tuple[torch.Tensor, torch.Tensor]] = []
        self._changed: set[int] = set()  # networks whose rollout began since their weights were copied

    def _stacked(self, requests: list[ActRequest]) -> list[tuple[torch.Tensor, torch.Tensor]]:
        nets = [r.algo.net for r in requests]
        if [id(n) for n in nets] != [id(n) for n in self._nets]:
            self._changed -= {id(n) for n in nets}
            self._nets = nets
            self._weights = []
            for i, own in enumerate(zip(*(_layers(net) for net in nets), strict=True)):
                weight = torch.stack([w.t() for w, _ in own])  # (K, in, out)
                if i in (0, 2):  # first layers: a zero row for the padding column
                    weight = torch.cat([weight, weight.new_zeros(len(nets), 1, weight.shape[2])], 1)
                self._weights.append((weight.contiguous(), torch.stack([b for _, b in own])))
            return self._weights
        for k, net in enumerate(nets):
            if id(net) in self._changed:
                self._changed.discard(id(net))
                for (weight, bias), (w, b) in zip(self._weights, _layers(net), strict=True):
                    weight[k, : w.shape[1]].copy_(w.t())
                    bias[k].copy_(b)
        return self._weights

    def _forward(self, requests: list[ActRequest], enc: torch.Tensor, x: torch.Tensor | None = None,
                 nonzero: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(logits, raw critic output), each (K, n, ...), of seeds whose inputs are sparse
        enough for their networks to select columns (``act`` picks them)."""
        net, k, n = requests[0].algo.net, len(requests), requests[0].obs.shape[0]
        if x is None:
            x, nonzero = self._inputs(net, enc, k, n)
        inputs = x.shape[-1]
        counts = nonzero.sum(1)
        # Each seed's columns in order, then the zero column: padded to a length of its own count
        # alone (a power of two), so that its products never depend on its batch-mates'.
        counts_list = counts.tolist()
        columns = torch.split(nonzero.nonzero()[:, 1], counts_list)
        padded = torch.cat([x, x.new_zeros(k, n, 1)], 2)
        weights = self._stacked(requests)
        lengths = [_padded_length(c) for c in counts_list]
        groups = {length: [i for i in range(k) if lengths[i] == length] for length in sorted(set(lengths))}
        hidden: list[torch.Tensor | None] = [None, None]
        for length, members in groups.items():
            index = torch.stack([_pad(columns[i], length, inputs) for i in members])  # (G, L)
            whole = len(members) == k
            rows = None if whole else torch.tensor(members)
            xs = (padded if whole else padded.index_select(0, rows)).gather(
                2, index[:, None, :].expand(len(members), n, length))
            if net.enc.elementwise:
                xs = net.enc.features(xs.reshape(len(members) * n, -1)).reshape(len(members), n, -1)
            # The seeds' weight rows (K, inputs + 1, out) picked as rows of one flat matrix.
            flat_rows = (index if k == 1 else index + torch.tensor(members)[:, None] * (inputs + 1)).reshape(-1)
            for j, (w, b) in enumerate((weights[0], weights[2])):
                w1 = w.reshape(-1, w.shape[2]).index_select(0, flat_rows).reshape(len(members), length, w.shape[2])
                h = torch.relu(torch.baddbmm((b if whole else b.index_select(0, rows)).unsqueeze(1), xs, w1))
                if whole:
                    hidden[j] = h
                else:
                    if hidden[j] is None:
                        hidden[j] = h.new_empty(k, n, h.shape[2])
                    hidden[j][rows] = h
        outs = []
        for h, (w, b) in zip(hidden, (weights[1], weights[3]), strict=True):
            if w.shape[2] == 1:  # a one-unit layer's batched product rounds otherwise: per seed
                outs.append(torch.stack([F.linear(h[i], w[i].t(), b[i]) for i in range(k)]))
            else:
                outs.append(torch.baddbmm(b.unsqueeze(1), h, w))
        return outs[0], outs[1]

    @staticmethod
    def _inputs(net: ActorCritic, enc: torch.Tensor, k: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The first layers' inputs (K, n, inputs) and which are non-zero per seed (K, inputs)."""
        x = enc.reshape(k, n, -1) if net.enc.elementwise else net.enc.features(enc).reshape(k, n, -1)
        return x, seen_columns(x)

    @torch.inference_mode()
    def act(self, requests: list[ActRequest]) -> list[tuple[Any, ...]]:
        """``[r.algo.act(r.obs, r.llm_probs, r.lam) for r in requests]``, stacked. A seed whose
        inputs are too dense for its network to select columns acts alone (as ``PPO.act``)."""
        # Noted before any branch: a seed answered alone now still has stale stacked weights.
        self._changed.update(id(r.algo.net) for r in requests if r.first)
        if len({r.obs.shape for r in requests}) > 1:
            return [r.algo.act(r.obs, r.llm_probs, r.lam) for r in requests]
        net, n = requests[0].algo.net, requests[0].obs.shape[0]
        obs = requests[0].obs if len(requests) == 1 else np.concatenate([r.obs for r in requests])
        enc = net.encode(torch.from_numpy(obs))
        x, nonzero = self._inputs(net, enc, len(requests), n)
        sparse = (nonzero.sum(1) <= SPARSE_INPUT_SHARE * x.shape[-1]).tolist()
        if not all(sparse):
            answers: list[Any] = [None] * len(requests)
            keep = [i for i, ok in enumerate(sparse) if ok]
            for i, ok in enumerate(sparse):
                if not ok:
                    answers[i] = requests[i].algo.act(requests[i].obs, requests[i].llm_probs, requests[i].lam)
            if keep:
                rows = torch.tensor(keep)
                together = self._act([requests[i] for i in keep], enc.reshape(len(requests), n, *enc.shape[1:])[rows]
                                     .reshape(len(keep) * n, *enc.shape[1:]), x[rows], nonzero[rows])
                for i, answer in zip(keep, together, strict=True):
                    answers[i] = answer
            return answers
        return self._act(requests, enc, x, nonzero)

    def _act(self, requests: list[ActRequest], enc: torch.Tensor, x: torch.Tensor,
             nonzero: torch.Tensor) -> list[tuple[Any, ...]]:
        net, n = requests[0].algo.net, requests[0].obs.shape[0]
        logits, out = self._forward(requests, enc, x, nonzero)
        values = net._value(logits, out)
        logp_all = torch.log_softmax(logits, dim=-1)
        behaviour_all = logp_all
        mixed = [k for k, r in enumerate(requests) if mixes(r.llm_probs, r.lam)]
        if mixed:  # each seed's own λ, as PPO.act computes it
            behaviour_all = logp_all.clone()
            for k in mixed:
                r = requests[k]
                behaviour_all[k] = torch.log(mixture(logp_all[k].exp(), r.llm_probs, r.lam))
        probs = behaviour_all.exp()
        race = torch.empty_like(probs)
        for k, r in enumerate(requests):  # ppo.sample's exponential race, each seed's own draws
            race[k].exponential_(1, generator=r.algo.sampler)
        actions = (probs / race).argmax(-1)
        logp = logp_all.gather(-1, actions[..., None]).squeeze(-1)
        behaviour = logp if not mixed else behaviour_all.gather(-1, actions[..., None]).squeeze(-1)
        return [(actions[k], logp[k], behaviour[k], values[k], enc[k * n:(k + 1) * n]) for k in range(len(requests))]
