"""What a method is: its switches, its defaults, and the hooks the trainer calls each iteration.

A method is a subclass of :class:`Method` in a file of its own under ``ihac_cli/methods/``;
defining the class registers it (the package imports every file in it). The default hooks
run the switch-driven family the paper compares (PPO, IHAC and its ablation variants,
LLM4Teach, LLM×HRL): a method declares its :class:`Switches` and overrides a hook only where
it does something those switches cannot say (see ``jsrl.py``). docs/architecture.md walks
through adding one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from ..algos.ppo import PPO, Rollout, RolloutState
    from ..config import TrainConfig


@dataclass(frozen=True)
class Switches:
    """How a method uses π_LLM (docs/manual.md, "Methods"); methods and ablation variants are
    sets of these."""

    llm: bool  # queries the teacher at all
    prompt: str  # ihac (title, description, examples) | baseline (observation + options only)
    sampling: str  # none (student acts) | fixed (mixture with lambda_fixed) | annealed
    il: str  # off | policy (eq. 1 policy term only) | policy+value (eq. 1): phase I
    distill: bool  # LLM4Teach's ks * CE(π_LLM, π_θ) term in the PPO loss
    critic: str  # v (state value) | q (Q over actions; V = Σ π Q in PPO)


_REGISTRY: dict[str, Method] = {}


class Method:
    """One training method. Class attributes declare it; the hooks drive an iteration."""

    name: ClassVar[str]  # what --method takes and records hold
    label: ClassVar[str]  # what tables and figures show
    summary: ClassVar[str]  # one line for --help and the docs
    switches: ClassVar[Switches]
    #: Ablation variants (name -> switches) run as ``--method NAME --variant V``.
    variants: ClassVar[dict[str, Switches]] = {}
    #: The methods this one is compared against in the report's "vs baselines" table.
    compared_with: ClassVar[tuple[str, ...]] = ()
    #: The method the paper proposes: ``ihac ablate`` and ``ihac sensitivity`` study it.
    proposed: ClassVar[bool] = False
    #: Where it sorts in tables (lower first).
    order: ClassVar[int] = 50
    #: What ``--method`` is when not given.
    default: ClassVar[bool] = False
    #: Columns of its own in metrics.csv (the values come from ``update``'s losses).
    metric_columns: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "name" in cls.__dict__:
            if cls.name in _REGISTRY:
                raise RuntimeError(f"two methods named {cls.name!r}")
            _REGISTRY[cls.name] = cls()

    # --- declaration -------------------------------------------------------------------
    def switches_for(self, variant: str = "") -> Switches:
        return self.variants[variant] if variant else self.switches

    def defaults(self, iterations: int, pretrain_fraction: float) -> dict[str, Any]:
        """Config values the method brings beyond its switches (overridable with ``--set``)."""
        return {}

    def paper_calls(self, offered: float) -> tuple[str, float] | None:
        """How the paper's own runs of this method asked the LLM for one teacher query, for the
        report's token accounting: (call pattern, calls per query), the pattern one of
        ``llm.ledger.PATTERNS``; ``offered`` is how many options the paper offered per query
        (``Task.paper_offering``). None where the paper ran no such method."""
        return None

    def llm_mode(self, switches: Switches) -> str:
        """How the teacher is asked unless told: a method that distils the teacher's answer
        frequencies samples answers (as the paper's LLM4Teach), the others score the options."""
        return "sample" if switches.distill else "score"

    # --- the training hooks (an iteration: collect, then update) --------------------------
    def il_iterations(self, cfg: TrainConfig) -> int:
        """Iterations in phase I (0 for methods without an IL phase)."""
        import math

        if cfg.switches.il == "off":
            return 0
        return max(1, math.ceil(cfg.pretrain_fraction * cfg.iterations))

    def phase(self, cfg: TrainConfig, iteration: int) -> str:
        return "il" if iteration < self.il_iterations(cfg) else "rl"

    def sampling_lambda(self, cfg: TrainConfig, iteration: int) -> float:
        """λ for the iteration about to run (0-based): λ_0 · decay^(iteration // interval) when
        annealed, lambda_fixed for a fixed mixture, 0 when the student acts alone. A method
        with a phase I samples from the mixture in phase I only."""
        sw = cfg.switches
        if sw.sampling == "none" or (sw.il != "off" and iteration >= self.il_iterations(cfg)):
            return 0.0
        if sw.sampling == "fixed":
            return cfg.lambda_fixed
        return cfg.lambda_init * cfg.lambda_decay ** (iteration // cfg.lambda_interval)

    def distill_coef(self, cfg: TrainConfig, iteration: int) -> float:
        """LLM4Teach's ks: from ks_init down by ks_step per iteration, never below ks_min."""
        if not cfg.switches.distill:
            return 0.0
        return max(cfg.ks_min, cfg.ks_init - cfg.ks_step * iteration)

    def asks_teacher(self, cfg: TrainConfig, iteration: int) -> bool:
        """A phase-I method asks in phase I only (IHAC's phase II asks nothing); the others
        ask throughout."""
        return cfg.switches.llm and (cfg.switches.il == "off" or iteration < self.il_iterations(cfg))

    def collect(self, algo: PPO, envs: Any, state: RolloutState, teacher: Any, cfg: TrainConfig,
                iteration: int, memory: dict[str, Any]) -> Rollout:
        """One rollout, ``stats = yield from algo.rollout(...)``, returning its ``EpisodeStats``
        (a generator, so that the trainer can act for several seeds at once); ``memory`` is the
        method's own state, saved with every checkpoint."""
        guide = teacher if self.asks_teacher(cfg, iteration) else None
        return (yield from algo.rollout(envs, state, guide, self.sampling_lambda(cfg, iteration)))

    def update(self, algo: PPO, state: RolloutState, cfg: TrainConfig, iteration: int,
               memory: dict[str, Any]) -> Rollout:
        """Learn from the rollout: eq. 1 in phase I (and the opt-in hand-over remedies at its
        end), PPO with the method's extra terms in phase II; PPG's auxiliary phase after PPO.
        A generator returning the losses: PPO's minibatch steps are ``yield from
        algo.update_steps(...)``, so that the trainer can step several seeds' at once."""
        n_il = self.il_iterations(cfg)
        if iteration < n_il:
            from ..algos.ihac import update_il

            losses = update_il(cfg, algo.net, algo.optimizer, algo.buffer, algo.shuffler,
                               train_value=cfg.switches.il == "policy+value")
            if iteration == n_il - 1:  # the last phase-I iteration: prepare the hand-over (opt-in)
                if cfg.critic_refit_epochs:
                    losses.update(algo.refit_critic(state.obs, cfg.critic_refit_epochs))
                if cfg.anchor_kl_coef:
                    algo.freeze_anchor()
            return losses
        since = iteration - n_il  # phase-II iterations before this one (n_il = 0 without phase I)
        anchor = cfg.anchor_kl_coef * max(0.0, 1 - since / cfg.anchor_kl_iterations) if cfg.anchor_kl_coef else 0.0
        critic_only = bool(n_il) and since < cfg.critic_warmup
        losses = yield from algo.update_steps(self.distill_coef(cfg, iteration), critic_only=critic_only,
                                              anchor_coef=anchor)
        if cfg.aux_every and not critic_only:  # the warm-up leaves the actor alone: so does PPG's phase
            losses.update(algo.auxiliary())
        return losses

    def after_evaluation(self, cfg: TrainConfig, evaluation: dict[str, Any], memory: dict[str, Any]) -> None:
        """Called after each periodic evaluation of the student (a curriculum's hook)."""

    def status(self, cfg: TrainConfig, iteration: int, memory: dict[str, Any]) -> str:
        """The method's part of the progress bar's line."""
        return f"{self.phase(cfg, iteration)} λ {self.sampling_lambda(cfg, iteration):.2f}"

    def trains_like(self, other: Method) -> bool:
        """Whether ``other`` trains as this method does but for its config defaults (which a
        run's config records): the same switches, metric columns and every hook but those in
        ``NOT_TRAINING`` (IHAC and IHAC+)."""
        hooks = [n for n, v in vars(Method).items() if callable(v) and not n.startswith("_") and n not in NOT_TRAINING]
        return self.switches == other.switches and self.metric_columns == other.metric_columns and \
            all(getattr(type(self), h) is getattr(type(other), h) for h in hooks)


#: The hooks that do not shape a run's training: its config defaults, the paper's call model
#: (the token table) and the progress bar's line. A new hook counts as training's.
NOT_TRAINING = frozenset({"defaults", "paper_calls", "status", "trains_like"})


def registry() -> dict[str, Method]:
    from . import _load_all

    _load_all()
    return _REGISTRY
