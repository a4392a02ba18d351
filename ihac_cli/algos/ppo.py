"""PPO (Schulman et al. 2017) in the CleanRL manner: rollout collection, GAE, clipped
surrogate and value losses, entropy bonus, gradient clipping, all visible top to bottom.

An iteration collects steps from the vector env until ``trajectories_per_iteration``
episodes have ended (the paper counts MiniGrid iterations in trajectories), or exactly
``steps_per_iteration`` steps per env when that is set (Crafter: 8 envs x 512 steps), then
runs ``epochs`` passes of minibatch updates over what it collected.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch

from ..errors import UserError, env_calls
from .buffer import RolloutBuffer
from .networks import ActorCritic
from .optim import clip_gradients
from .working_set import clip_and_step, working_set, zero_grad

if TYPE_CHECKING:
    from ..config import TrainConfig


def mixture(pi_theta: torch.Tensor, pi_llm: torch.Tensor, lam: float) -> torch.Tensor:
    """μ = (1 - λ) π_θ + λ π_LLM, row-wise."""
    return (1.0 - lam) * pi_theta + lam * pi_llm


def mixes(llm_probs: torch.Tensor | None, lam: float | torch.Tensor) -> bool:
    """Whether actions come from a mixture with the teacher (a per-env λ column always does)."""
    return llm_probs is not None and (isinstance(lam, torch.Tensor) or lam > 0)


def sample(probs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One action per row, drawn as ``torch.multinomial(probs, 1, generator=generator)`` draws
    it (the exponential race: argmax p / q, q ~ Exp(1)), with the same draws of the generator
    and so the same actions, without its checks of the input (half its time at these sizes)."""
    return (probs / torch.empty_like(probs).exponential_(1, generator=generator)).argmax(-1)


def mixture_weight(old_logp: torch.Tensor, behaviour_logp: torch.Tensor) -> torch.Tensor | None:
    """Decoupled PPO's importance weight min(1, π_old(a|s)/μ(a|s)) per step (truncated as
    IMPALA's ρ̄ = 1); None where every action was the student's own (all weights exactly 1).
    Advantages and value targets stay those of μ's trajectories, uncorrected."""
    log_w = old_logp - behaviour_logp
    return log_w.clamp(max=0.0).exp() if bool((log_w != 0).any()) else None


class ActRequest(NamedTuple):
    """A rollout's request for one step's actions: ``algo.act(obs, llm_probs, lam)``.
    ``first``: the rollout's first step; the network may have changed since the last request
    (a rollout never trains it)."""

    algo: PPO
    obs: np.ndarray
    llm_probs: torch.Tensor | None
    lam: float | torch.Tensor
    first: bool = False


class Terms(NamedTuple):
    """The extra terms of a PPO update (``PPO.update``), passed with each minibatch step."""

    distill_coef: float
    critic_only: bool
    anchor_coef: float


class UpdateRequest(NamedTuple):
    """One minibatch step of ``PPO.update_steps``: its tensors (``obs`` holding the rollout's
    columns ``cols`` of the encodings, None: all), the update's terms."""

    algo: PPO
    batch: dict[str, torch.Tensor | None]
    cols: torch.Tensor | None
    terms: Terms


#: A generator that yields ``ActRequest``s and ``UpdateRequest``s, is sent their answers
#: (``run_plain``, ``stacked.run_stacked``, ``batch.train_together``) and returns its result.
Rollout = Generator[ActRequest | UpdateRequest, Any, Any]


def minibatch_step(requests: list[UpdateRequest], heads: Any) -> list[dict[str, float]]:
    """One PPO minibatch step for each request (seed) of a group: the clipped surrogate, value
    and entropy terms and the update's extra terms, per seed over its own minibatch (its own
    advantage normalisation), one backward pass (each seed's loss reaches only its own
    weights), then each seed's gradient clipping and Adam step. ``heads(nets)`` gives the
    group's (logits, raw critic output), (K, B, ...). ``plain_step`` runs it for one seed with
    its network's own products, alone and in a ``--batch-seeds`` batch alike (stacked, the
    seeds' steps took longer: ``algos/stacked.py``); it keeps its group form, K = 1, so that
    the runs' floats stay as they were. Returns each seed's loss parts."""
    cfg, terms = requests[0].algo.cfg, requests[0].terms
    nets = [r.algo.net for r in requests]

    def stacked(key: str) -> torch.Tensor:
        return torch.stack([r.batch[key] for r in requests])

    actions, old_logp, old_values = stacked("actions"), stacked("old_logp"), stacked("old_values")
    advantages, returns = stacked("advantages"), stacked("returns")
    for r in requests:
        zero_grad(r.algo.net, r.algo.optimizer)
    logits, out = heads(nets)
    values = nets[0]._value(logits, out)
    logp_all = torch.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, actions[..., None]).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1).mean(-1)
    log_ratio = logp - old_logp  # log π_θ/μ (behaviour) or log π_θ/π_old
    ratio = log_ratio.exp()
    adv = advantages
    if cfg.normalize_advantages and adv.shape[1] > 1:
        adv = (adv - adv.mean(-1, keepdim=True)) / (adv.std(-1, keepdim=True) + 1e-8)
    surrogate = torch.max(-adv * ratio, -adv * ratio.clamp(1 - cfg.clip, 1 + cfg.clip))
    if any(r.batch["weight"] is not None for r in requests):  # a missing weight is 1 (x 1.0 is exact)
        surrogate = torch.stack([r.batch["weight"] if r.batch["weight"] is not None
                                 else torch.ones_like(surrogate[0]) for r in requests]) * surrogate
    policy_loss = surrogate.mean(-1)
    if cfg.clip_value_loss:
        clipped = old_values + (values - old_values).clamp(-cfg.clip, cfg.clip)
        value_loss = 0.5 * torch.max((values - returns) ** 2, (clipped - returns) ** 2).mean(-1)
    else:
        value_loss = 0.5 * ((values - returns) ** 2).mean(-1)
    if terms.critic_only:
        loss = cfg.value_coef * value_loss
    else:
        loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
    extra: dict[str, torch.Tensor] = {}
    if terms.anchor_coef and not terms.critic_only:
        with torch.no_grad():
            anchor_logp = torch.log_softmax(heads([r.algo.anchor for r in requests])[0], -1)
        extra["anchor_kl"] = (logp_all.exp() * (logp_all - anchor_logp)).sum(-1).mean(-1)
        loss = loss + terms.anchor_coef * extra["anchor_kl"]
    if terms.distill_coef and not terms.critic_only:
        extra["distill_loss"] = -(stacked("llm_probs") * logp_all).sum(-1).mean(-1)
        loss = loss + terms.distill_coef * extra["distill_loss"]
    loss.sum().backward()  # each seed's loss reaches only its own weights
    for r in requests:
        clip_and_step(r.algo.net, r.algo.optimizer, cfg.max_grad_norm)
    with torch.no_grad():
        columns = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
                   "approx_kl": ((ratio - 1) - log_ratio).mean(-1),
                   "clip_fraction": ((ratio - 1).abs() > cfg.clip).float().mean(-1), **extra}
        rows = {k: v.tolist() for k, v in columns.items()}
    return [{k: rows[k][i] for k in rows} for i in range(len(requests))]


def plain_step(request: UpdateRequest) -> dict[str, float]:
    """``minibatch_step`` for one seed with its network's own products (``ihac train``)."""
    obs, cols = request.batch["obs"], request.cols

    def heads(nets: list[ActorCritic]) -> tuple[torch.Tensor, torch.Tensor]:
        logits, out = nets[0].forward_q(obs, cols)
        return logits.unsqueeze(0), out.unsqueeze(0)

    return minibatch_step([request], heads)[0]


def run_plain(steps: Rollout) -> Any:
    """Drive a rollout, an update (or a whole training run) answering each request with the
    seed's own network: ``PPO.act`` and ``plain_step``."""
    try:
        request = next(steps)
        while True:
            if isinstance(request, ActRequest):
                answer = request.algo.act(request.obs, request.llm_probs, request.lam)
            else:
                answer = plain_step(request)
            request = steps.send(answer)
    except StopIteration as done:
        return done.value


@dataclass
class RolloutState:
    """What carries over between rollouts: the current observations and unfinished episodes."""

    obs: np.ndarray
    ep_return: np.ndarray
    ep_length: np.ndarray
    #: π_LLM of ``obs`` where a rollout's end already asked the teacher about it (IHAC's
    #: phase I needs π_LLM(s') of the last step), NaN rows where it did not; the next
    #: rollout reuses these answers, so each teacher query is asked and counted once.
    teacher_probs: np.ndarray | None = None


@dataclass
class EpisodeStats:
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    steps: int = 0

    def summary(self) -> dict[str, float]:
        n = len(self.returns)
        return {
            "episodes": n,
            "mean_return": float(np.mean(self.returns)) if n else math.nan,
            "success_rate": float(np.mean(self.successes)) if n else math.nan,
            "mean_length": float(np.mean(self.lengths)) if n else math.nan,
        }


#: ``TrainConfig.mixture_ratio``: the surrogates for mixture actions (``PPO.update``).
MIXTURE_RATIOS = ("behaviour", "decoupled", "student")


class PPO:
    """PPO, optionally guided by a teacher: actions from the mixture μ = (1-λ)π_θ + λπ_LLM
    (λ = 0: the student acts alone). Each step stores log π_old(a|s) (the student's) and
    log μ(a|s) (whoever acted). ``mixture_ratio`` picks the surrogate for mixture actions:
    ``behaviour`` clips π_θ/μ (docs/manual.md, "Methods"'s off-policy correction; a trust region around μ),
    ``decoupled`` clips π_θ/π_old and weights by min(1, π_old/μ) (the mixture's policy
    gradient), ``student`` clips π_θ/π_old unweighted (the IHAC authors' code). With λ = 0
    all three are one computation."""

    def __init__(self, cfg: TrainConfig, obs_shape: tuple[int, ...], n_actions: int, max_episode_steps: int):
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.net = ActorCritic(obs_shape, n_actions, cfg.hidden, cfg.encoder, critic=cfg.switches.critic,
                               aux_head=cfg.aux_every > 0)
        # fused: one kernel for all parameters, several times faster than the per-tensor loop on CPU.
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps, fused=True)
        # The auxiliary phase's own Adam (as PPG's and Achievement Distillation's): with the PPO
        # one, the actor would go on along its last PPO steps' momentum through the phase, and
        # the phase's gradients would stay in PPO's moments after it.
        self.aux_optimizer = (torch.optim.Adam(self.net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps, fused=True)
                              if cfg.aux_every > 0 else None)
        self.sampler = torch.Generator().manual_seed(cfg.seed)  # action sampling
        self.shuffler = np.random.default_rng(cfg.seed)  # minibatch order
        self.anchor: ActorCritic | None = None  # π_phase-I for the opt-in anchor KL (freeze_anchor)
        self.aux_store: list[tuple[torch.Tensor, torch.Tensor]] = []  # (encoded obs, returns) since the last aux phase
        # Every env ends an episode at least every max_episode_steps steps, so this many
        # steps always suffice to see trajectories_per_iteration episodes end.
        capacity = cfg.steps_per_iteration or math.ceil(cfg.trajectories_per_iteration / cfg.num_envs) * max_episode_steps
        self.buffer = RolloutBuffer(capacity, cfg.num_envs, self.net.encoded_shape(), n_actions,
                                    with_next=cfg.switches.il != "off")

    # --- acting ---------------------------------------------------------------------
    @torch.inference_mode()
    def act(self, obs: np.ndarray, llm_probs: torch.Tensor | None = None, lam: float | torch.Tensor = 0.0):
        """Sample actions for a batch from μ: (actions, log π_θ(a|s), log μ(a|s), values,
        encoded obs); the two log-probabilities are the same tensor when the student acts alone.
        ``lam`` is one λ for every env, or a column of per-env λ (1: the teacher acts alone)."""
        enc = self.net.encode(torch.from_numpy(obs))
        logits, values = self.net.forward_encoded(enc)
        logp_all = torch.log_softmax(logits, dim=-1)
        behaviour_all = logp_all
        if mixes(llm_probs, lam):
            behaviour_all = torch.log(mixture(logp_all.exp(), llm_probs, lam))
        actions = sample(behaviour_all.exp(), self.sampler)
        logp = logp_all.gather(-1, actions[:, None]).squeeze(-1)
        behaviour = logp if behaviour_all is logp_all else behaviour_all.gather(-1, actions[:, None]).squeeze(-1)
        return actions, logp, behaviour, values, enc

    def collect(self, envs: gym.vector.VectorEnv, state: RolloutState, teacher: Any = None,
                lam: float = 0.0, teacher_acts: Any = None) -> EpisodeStats:
        """``rollout``, its actions from this network alone."""
        return run_plain(self.rollout(envs, state, teacher, lam, teacher_acts))

    def rollout(self, envs: gym.vector.VectorEnv, state: RolloutState, teacher: Any = None,
                lam: float = 0.0, teacher_acts: Any = None) -> Rollout:
        """Step the envs until the iteration's steps or episodes are in; returns their
        ``EpisodeStats``. A generator: for each step's actions it yields an ``ActRequest`` and
        is sent ``act``'s answer, so that a driver may answer several seeds' requests with one
        stacked forward (``algos/stacked.py``) or each alone (``run_plain``). ``teacher_acts``,
        a function of the rollout state giving a bool per env, hands those envs' steps to the
        teacher alone (asked only for them) and the rest to the student; otherwise actions come
        from the mixture with ``lam``."""
        if teacher_acts is not None:
            return (yield from self._rollout_handing_over(envs, state, teacher, teacher_acts))
        cfg, buf = self.cfg, self.buffer
        buf.reset()
        stats = EpisodeStats()
        with_next = buf.with_next and teacher is not None
        prev_open = None  # envs whose step t-1 continued into this step's obs
        while (buf.size < cfg.steps_per_iteration if cfg.steps_per_iteration
               else len(stats.returns) < cfg.trajectories_per_iteration):
            llm = torch.from_numpy(self._ask_teacher(teacher, state)) if teacher is not None else None
            if with_next and prev_open is not None:
                buf.next_llm_probs[buf.size - 1][prev_open] = llm[prev_open]
            actions, logprobs, behaviour, values, enc = yield ActRequest(self, state.obs, llm, lam, buf.size == 0)
            with env_calls():
                next_obs, rewards, terminated, truncated, infos = envs.step(actions.numpy())
            rewards = rewards.astype(np.float32)
            raw = rewards.copy()
            ended = terminated | truncated
            after = self._end_episodes(state, stats, next_obs, rewards, terminated, truncated, infos)
            buf.add(enc, actions, logprobs, values, rewards, ended, behaviour)
            if llm is not None:
                buf.llm_probs[buf.size - 1] = llm
            if with_next:
                t = buf.size - 1
                buf.next_obs[t] = self.net.encode(torch.from_numpy(after))
                buf.raw_rewards[t] = torch.from_numpy(raw)
                buf.terminated[t] = torch.from_numpy(terminated.astype(np.float32))
                cut = np.nonzero(truncated & ~terminated)[0]
                if len(cut):  # s' of a truncated episode is its final obs: ask about it now
                    buf.next_llm_probs[t][cut] = torch.from_numpy(teacher.batch(after[cut]))
                prev_open = torch.from_numpy(~ended)
            state.obs = next_obs
        if with_next and prev_open is not None and prev_open.any():
            idx = prev_open.nonzero().squeeze(-1).numpy()
            answers = teacher.batch(state.obs[idx])
            buf.next_llm_probs[buf.size - 1][prev_open] = torch.from_numpy(answers)
            state.teacher_probs = np.full((cfg.num_envs, answers.shape[1]), np.nan, np.float32)
            state.teacher_probs[idx] = answers
        stats.steps = buf.size * cfg.num_envs
        with torch.no_grad():
            last_values = self.net.value(torch.from_numpy(state.obs))
        buf.compute_returns_and_advantages(last_values, cfg.gamma, cfg.gae_lambda)
        return stats

    def _rollout_handing_over(self, envs: gym.vector.VectorEnv, state: RolloutState, teacher: Any,
                              teacher_acts: Any) -> Rollout:
        """``rollout`` where each step is either the teacher's or the student's, per env."""
        cfg, buf = self.cfg, self.buffer
        buf.reset()
        stats = EpisodeStats()
        n_actions = buf.llm_probs.shape[-1]
        while (buf.size < cfg.steps_per_iteration if cfg.steps_per_iteration
               else len(stats.returns) < cfg.trajectories_per_iteration):
            acting = np.asarray(teacher_acts(state), dtype=bool)
            llm, lam = None, 0.0
            if acting.any():
                probs = np.full((cfg.num_envs, n_actions), 1.0 / n_actions, np.float32)
                probs[acting] = teacher.batch(state.obs[acting])
                llm, lam = torch.from_numpy(probs), torch.from_numpy(acting.astype(np.float32))[:, None]
            actions, logprobs, behaviour, values, enc = yield ActRequest(self, state.obs, llm, lam, buf.size == 0)
            with env_calls():
                next_obs, rewards, terminated, truncated, infos = envs.step(actions.numpy())
            rewards = rewards.astype(np.float32)
            ended = terminated | truncated
            self._end_episodes(state, stats, next_obs, rewards, terminated, truncated, infos)
            buf.add(enc, actions, logprobs, values, rewards, ended, behaviour)
            buf.teacher_acted[buf.size - 1] = torch.from_numpy(acting)
            if llm is not None:
                buf.llm_probs[buf.size - 1] = llm
            state.obs = next_obs
        stats.steps = buf.size * cfg.num_envs
        with torch.no_grad():
            last_values = self.net.value(torch.from_numpy(state.obs))
        buf.compute_returns_and_advantages(last_values, cfg.gamma, cfg.gae_lambda)
        return stats

    def _end_episodes(self, state: RolloutState, stats: EpisodeStats, next_obs: np.ndarray, rewards: np.ndarray,
                      terminated: np.ndarray, truncated: np.ndarray, infos: dict) -> np.ndarray:
        """A step's bookkeeping: episode returns and lengths, the episodes that ended into
        ``stats``, time-limit truncation bootstrapped from V(final obs) into ``rewards`` (in
        place). Returns s' of every env: the final obs where an episode ended."""
        ended = terminated | truncated
        state.ep_return += rewards
        state.ep_length += 1
        if not ended.any():
            return next_obs
        after = next_obs.copy()
        for i in np.nonzero(ended)[0]:
            after[i] = infos["final_obs"][i]
        cut = np.nonzero(truncated & ~terminated)[0]
        if len(cut):
            with torch.no_grad():
                rewards[cut] += self.cfg.gamma * self.net.value(torch.from_numpy(after[cut])).numpy()
        for i in np.nonzero(ended)[0]:
            stats.returns.append(float(state.ep_return[i]))
            stats.lengths.append(int(state.ep_length[i]))
            stats.successes.append(bool(infos["final_info"]["success"][i]))
        state.ep_return[ended] = 0.0
        state.ep_length[ended] = 0
        return after

    @staticmethod
    def _ask_teacher(teacher: Any, state: RolloutState) -> np.ndarray:
        """π_LLM of the current observations, reusing what the previous rollout's end asked."""
        probs, state.teacher_probs = state.teacher_probs, None
        if probs is None:
            return teacher.batch(state.obs)
        unknown = np.isnan(probs[:, 0])
        if unknown.any():
            probs[unknown] = teacher.batch(state.obs[unknown])
        return probs

    # --- learning -------------------------------------------------------------------
    def update(self, distill_coef: float = 0.0, critic_only: bool = False, anchor_coef: float = 0.0,
               student_steps_only: bool = False) -> dict[str, float]:
        """``update_steps``, each minibatch step this network's alone."""
        return run_plain(self.update_steps(distill_coef, critic_only, anchor_coef, student_steps_only))

    def update_steps(self, distill_coef: float = 0.0, critic_only: bool = False, anchor_coef: float = 0.0,
                     student_steps_only: bool = False) -> Generator[UpdateRequest, dict, dict[str, float]]:
        """PPO epochs over the rollout; ``distill_coef`` > 0 adds LLM4Teach's
        ks · CE(π_LLM, π_θ) with the stored π_LLM. Two opt-in remedies for IHAC's hand-over
        (beyond the paper): ``critic_only`` trains the critic alone (warm-up: the actor gets no
        gradient at all), ``anchor_coef`` > 0 adds anchor_coef · KL(π_θ ‖ π_phase-I), π_phase-I
        being the actor frozen at the end of phase I (``self.anchor``). ``student_steps_only``:
        the surrogate counts only the steps the student took (steps handed to the teacher
        train the critic alone). A generator, like ``rollout``: each minibatch is an
        ``UpdateRequest`` (this seed's minibatch order, advantages, clipping and Adam step),
        answered by ``plain_step``; returns the epochs' mean losses."""
        cfg, buf = self.cfg, self.buffer
        obs, actions = buf.flat("obs"), buf.flat("actions")
        old_logp, old_values = buf.flat("logprobs"), buf.flat("values")
        behaviour_logp = buf.flat("behaviour_logprobs")
        if cfg.mixture_ratio == "behaviour":  # the ratio π_θ/μ, no weight
            old_logp, weight = behaviour_logp, None
        elif cfg.mixture_ratio == "decoupled":
            weight = mixture_weight(old_logp, behaviour_logp)
        else:  # student: every action as if the student's own (the IHAC authors' LLM×HRL)
            weight = None
        if student_steps_only:
            old_logp, weight = buf.flat("logprobs"), (~buf.flat("teacher_acted")).float()
        advantages, returns = buf.flat("advantages"), buf.flat("returns")
        llm_probs = buf.flat("llm_probs") if distill_coef else None
        obs, cols = self.net.select_columns(obs)  # the rollout's non-zero input columns, once
        totals = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0,
                  "distill_loss": 0.0}
        n_updates = 0
        terms = Terms(distill_coef, critic_only, anchor_coef)
        with working_set(self.net, self.optimizer, cols):
            for _ in range(cfg.epochs):
                for idx in buf.minibatches(cfg.minibatch_size, self.shuffler):
                    idx = torch.from_numpy(idx)
                    batch = {"obs": obs[idx], "actions": actions[idx], "old_logp": old_logp[idx],
                             "old_values": old_values[idx], "advantages": advantages[idx],
                             "returns": returns[idx], "weight": None if weight is None else weight[idx],
                             "llm_probs": None if llm_probs is None else llm_probs[idx]}
                    parts = yield UpdateRequest(self, batch, cols, terms)
                    for key, value in parts.items():
                        totals[key] = totals.get(key, 0.0) + value
                    n_updates += 1
        return {k: v / max(n_updates, 1) for k, v in totals.items()}

    # --- PPG's auxiliary phase (opt-in; the paper's Crafter base) ----------------------
    def auxiliary(self) -> dict[str, float]:
        """Keep this iteration's rollout; every ``aux_every`` iterations run PPG's auxiliary
        phase (Cobbe et al. 2021) over the kept ones, then drop them: ``aux_epochs`` epochs, with
        its own Adam, of the joint loss, value distillation into the actor (its auxiliary value
        head regressed on the rollouts' returns) plus KL(π_pre ‖ π_θ) to the policy as it was
        before the phase, and of the critic's regression on the same returns.
        Returns the phase's losses (empty between phases)."""
        cfg, buf = self.cfg, self.buffer
        self.aux_store.append((buf.flat("obs").clone(), buf.flat("returns").clone()))
        if len(self.aux_store) < cfg.aux_every:
            return {}
        obs = torch.cat([o for o, _ in self.aux_store])
        returns = torch.cat([r for _, r in self.aux_store])
        self.aux_store = []
        with torch.no_grad():
            old_logp = torch.cat([torch.log_softmax(self.net.forward_encoded(obs[i:i + 1024])[0], -1)
                                  for i in range(0, len(obs), 1024)])
        totals, n = {"aux_value_loss": 0.0, "aux_head_loss": 0.0, "aux_kl": 0.0}, 0
        for _ in range(cfg.aux_epochs):
            order = self.shuffler.permutation(len(obs))
            for start in range(0, len(order), cfg.minibatch_size):
                mb = torch.from_numpy(order[start:start + cfg.minibatch_size])
                logits, values, aux_values = self.net.forward_aux(obs[mb])
                logp = torch.log_softmax(logits, -1)
                value_loss = 0.5 * ((values - returns[mb]) ** 2).mean()
                head_loss = 0.5 * ((aux_values - returns[mb]) ** 2).mean()
                kl = (old_logp[mb].exp() * (old_logp[mb] - logp)).sum(-1).mean()
                loss = cfg.aux_value_coef * (head_loss + value_loss) + cfg.aux_kl_coef * kl
                self.aux_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                clip_gradients(self.net.parameters(), cfg.max_grad_norm)
                self.aux_optimizer.step()
                totals["aux_value_loss"] += value_loss.item()
                totals["aux_head_loss"] += head_loss.item()
                totals["aux_kl"] += kl.item()
                n += 1
        return {k: v / max(n, 1) for k, v in totals.items()}

    # --- IHAC's hand-over (opt-in remedies, beyond the paper) ------------------------
    def freeze_anchor(self) -> None:
        """Keep a frozen copy of the network as π_phase-I for the anchor KL term."""
        self.anchor = copy.deepcopy(self.net).requires_grad_(False)

    def refit_critic(self, last_obs: np.ndarray, epochs: int) -> dict[str, float]:
        """Regress the critic's V(s) on the last rollout's discounted returns (λ = 1: Monte
        Carlo, bootstrapped only where the rollout was cut), with no value clipping. Run at
        the end of phase I, it refits the eq.-1 critic to phase-I returns without the KL
        penalty its targets carry."""
        cfg, buf = self.cfg, self.buffer
        with torch.no_grad():
            last_values = self.net.value(torch.from_numpy(last_obs))
        buf.compute_returns_and_advantages(last_values, cfg.gamma, 1.0)
        obs, returns = buf.flat("obs"), buf.flat("returns")
        total, n = 0.0, 0
        for _ in range(epochs):
            for idx in buf.minibatches(cfg.minibatch_size, self.shuffler):
                idx = torch.from_numpy(idx)
                _, values = self.net.forward_encoded(obs[idx])
                loss = 0.5 * ((values - returns[idx]) ** 2).mean()
                self.optimizer.zero_grad(set_to_none=True)
                (cfg.value_coef * loss).backward()
                clip_gradients(self.net.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                total, n = total + loss.item(), n + 1
        return {"refit_value_loss": total / max(n, 1)}

    # --- checkpoints ----------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "sampler": self.sampler.get_state(),
            "shuffler": self.shuffler.bit_generator.state,
            **({"anchor": self.anchor.state_dict()} if self.anchor is not None else {}),
            **({"aux_store": self.aux_store} if self.aux_store else {}),
            **({"aux_optimizer": self.aux_optimizer.state_dict()} if self.aux_optimizer is not None else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.aux_optimizer is not None and "aux_optimizer" not in state:
            raise UserError("this run was made before PPG's auxiliary value head and optimizer (ihac up to "
                            "0220a53), so its auxiliary phase was another algorithm; train it afresh, or "
                            "resume it with the ihac commit in its config.json")
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.aux_optimizer is not None:
            self.aux_optimizer.load_state_dict(state["aux_optimizer"])
        self.sampler.set_state(state["sampler"])
        self.shuffler.bit_generator.state = state["shuffler"]
        if "anchor" in state:
            self.freeze_anchor()
            self.anchor.load_state_dict(state["anchor"])
        self.aux_store = list(state.get("aux_store", []))
