"""Typed run configuration and the per-task presets taken from the paper's tables.

Resolution order (later wins): dataclass defaults < the family's preset from
``data/paper-hparams.csv`` < the task's own overrides < explicit CLI options and ``--set``.
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from importlib import resources
from typing import Any

from .algos.ihac import Q_FLOORS
from .algos.ppo import MIXTURE_RATIOS
from .algos.teacher import NOISE_KINDS
from .envs import get_task
from .envs.base import OFFERINGS
from .envs.encoders import ENCODERS
from .errors import UserError
from .llm.backends import BACKENDS as LLM_BACKENDS
from .llm.backends import ON_MISS as LLM_ON_MISS
from .llm.gateway import MODES as LLM_MODES
from .methods import Method, Switches, default_method, get_method, method_names

#: The largest magnitude a float field may take: training computes in torch's float32, where
#: anything larger is infinite (NaN and infinities are refused too).
FLOAT32_MAX = 3.4028234663852886e38
#: float32's smallest normal number: a positive epsilon below it is 0 in training (denormals are
#: flushed), which divides by zero (adam_eps) or leaves the teacher one-hot (teacher_smoothing).
FLOAT32_TINY = 1.1754943508222875e-38
#: Bounds past which a value cannot work on any machine: torch seeds are 64-bit (seed + i per
#: env), and the network, the threads and one iteration's rollout buffer (preallocated: steps x
#: the encoded observation) would exhaust memory. The presets are far below (8 envs, 6,400 steps).
SEED_MAX = 2**62
MAX_NUM_ENVS = 1024
MAX_HIDDEN = 8192
MAX_TORCH_THREADS = 1024
MAX_ROLLOUT_STEPS = 2**20


def one_of(values: tuple[str, ...] | list[str]) -> str:
    """``a, b or c``: the valid values of a list, for messages and help texts."""
    values = list(values)
    return values[0] if len(values) == 1 else f"{', '.join(values[:-1])} or {values[-1]}"


@dataclass
class TrainConfig:
    """Everything that determines a run. Every field can be set with ``--set name=value``."""

    env: str = "SimpleDoorKey"  # task name (resolved to its canonical name)
    method: str = default_method().name  # training algorithm (ihac_cli/methods/)
    seed: int = 0  # seeds torch, the minibatch shuffler and env i with seed + i
    iterations: int = 200  # PPO iterations (rollout + update)
    num_envs: int = 8  # parallel envs in the gymnasium vector env
    trajectories_per_iteration: int = 10  # an iteration collects until this many episodes end ...
    steps_per_iteration: int = 0  # ... or, if > 0, exactly this many steps per env (Crafter: 512)
    epochs: int = 3  # passes over the rollout per iteration
    minibatch_size: int = 128
    learning_rate: float = 1e-3
    adam_eps: float = 1e-5
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95  # GAE(λ); the paper does not give it, 0.95 is PPO's usual value
    clip: float = 0.2  # PPO ratio clip, also the value-clip range
    clip_value_loss: bool = True
    entropy_coef: float = 0.001
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantages: bool = True
    hidden: int = 64  # hidden units of the 2-layer actor and critic MLPs
    network: str = ""  # a task's named network preset (Crafter: impala = encoder, hidden, aux_every as the paper's)
    encoder: str = "ego"  # input to the MLPs: ego (agent-centred) | flat memory map; a family's own (envs/<family>/network.py)
    reward: str = ""  # the env's reward: "" = the task's default; another the task offers (Crafter: upstream)
    eval_every: int = 20  # iterations between evaluations (also after the last one)
    eval_episodes: int = 5  # held-out layouts per evaluation, drawn afresh each time (evaluate.py)
    final_eval_episodes: int = 200  # the fixed final test set, played by the last and the best checkpoint
    eval_seed: int = 1_000_000  # held-out layouts are reset seeds eval_seed + [0, 10^6); training never uses them
    eval_deterministic: bool = False  # argmax actions instead of sampling in evaluation
    checkpoint_every: int = 10  # iterations between checkpoints (resume granularity)
    tensorboard: bool = False  # also write metrics, evaluations and the ledger as TensorBoard scalars
    torch_threads: int = 1  # small MLPs run fastest single-threaded
    # --- LLM-guided methods (docs/manual.md, "Methods"; paper Table 3 for MiniGrid) ---------------------
    variant: str = ""  # ablation variant of ihac: Base | NP | NP+NS | NP+NS+IL | NP+NS+IL+TV
    pretrain_fraction: float = 0.10  # p: share of the iterations in phase I (IL)
    lambda_init: float = 1.0  # λ_0 of the annealed mixture (1-λ)π_θ + λπ_LLM
    lambda_decay: float = 0.99  # λ is multiplied by this ...
    lambda_interval: int = 10  # ... every this many iterations
    lambda_fixed: float = 0.5  # λ of LLM×HRL's fixed mixture sampling
    alpha: float = 0.25  # eq. 1: weight of the value (TD) term; the policy KL term gets 1 - α
    kl_target_coef: float = 0.5  # eq. 1: coefficient of KL(π̄(s') || π_LLM(s')) in the Q target
    q_max: float = 2.0  # eq. 1: Q values and targets clipped to [floor, q_max] (Table 3: "maximum value for q 2") ...
    # ... with floor -q_max ("symmetric"; the paper states no lower bound) or 0 ("zero", the
    # IHAC authors' repository's critic target; docs/manual.md, "Methods")
    q_floor: str = "symmetric"
    il_max_grad_norm: float = 0.5  # gradient clip in phase I
    # --- IHAC's hand-over to phase II: opt-in remedies beyond the paper (issue: the switch) ---
    critic_refit_epochs: int = 0  # at the end of phase I, refit V to the last rollout's returns (this many epochs)
    critic_warmup: int = 0  # the first this-many phase-II iterations train the critic only
    anchor_kl_coef: float = 0.0  # phase II adds coef · KL(π_θ ‖ π_phase-I), decaying linearly ...
    anchor_kl_iterations: int = 0  # ... to 0 over this many phase-II iterations
    # --- PPG's auxiliary phase (Cobbe et al. 2021; Moon et al. 2023's Crafter base, Table 6) ---
    aux_every: int = 0  # every this many PPO iterations, an auxiliary phase (0 = off) ...
    aux_epochs: int = 6  # ... of this many epochs over those iterations' rollouts:
    aux_value_coef: float = 1.0  # value distillation to the rollouts' returns ...
    aux_kl_coef: float = 1.0  # ... plus KL(π_pre-phase ‖ π_θ), keeping the policy where it was
    ks_init: float = 10.0  # LLM4Teach distillation weight, decreasing linearly ...
    ks_step: float = 0.005  # ... by this much per iteration ...
    ks_min: float = 0.1  # ... down to this
    # PPO on actions sampled from the mixture μ (LLM×HRL, NP, NP+NS): behaviour = clip π_θ/μ
    # (docs/manual.md, "Methods"; a trust region around μ, which also keeps the student near the teacher);
    # decoupled = clip π_θ/π_old, weighted by min(1, π_old/μ) (the mixture's policy gradient);
    # student = clip π_θ/π_old, unweighted (the IHAC authors' code). docs/manual.md compares them.
    mixture_ratio: str = "behaviour"
    teacher_smoothing: float = 0.01  # uniform mass mixed into π_LLM so KL terms stay finite
    teacher_noise: float = 0.0  # noise in the teacher's option distribution (the teacher-noise studies) ...
    teacher_noise_kind: str = "uniform"  # ... uniform (mixed in) | systematic (confidently wrong on a share of prompts)
    # The options the teacher is offered in a state: applicable (those that can act there) | all (the
    # task's full list; refused where a task has none). Crafter's preset offers all, as the paper's prompts do
    options_offered: str = "applicable"
    llm_backend: str = "local"  # teacher: local | openai | oracle | answers:FILE (a teacher answer set)
    llm_allow_insecure: bool = False  # openai: allow an API key over plain HTTP to a host off loopback
    llm_on_miss: str = "error"  # answers:FILE, a prompt the set lacks: error | uniform | ask:local | ask:openai
    llm_mode: str = ""  # score | sample | choice; "" = the method's default (llm4teach: sample)
    llm_model: str = ""  # local: HF dir or .gguf ("" = embedded SmolLM2-135M); openai: model name
    llm_base_url: str = ""
    llm_samples: int = 5
    llm_temperature: float = 1.0
    llm_max_tokens: int = 24
    llm_cache: str = "default"  # cache directory; "default" = user cache dir, "" = no disk cache
    llm_timeout: float = 30.0  # seconds per server request
    llm_max_retries: int = 4  # retries of transient server failures before giving up

    @property
    def method_plugin(self) -> Method:
        return get_method(self.method)

    @property
    def switches(self) -> Switches:
        return self.method_plugin.switches_for(self.variant)

    @property
    def resolved_llm_mode(self) -> str:
        return self.llm_mode or self.method_plugin.llm_mode(self.switches)

    def il_iterations(self) -> int:
        """Iterations in phase I (0 for methods without an IL phase)."""
        return self.method_plugin.il_iterations(self)

    def validate(self) -> TrainConfig:
        """Canonicalise names and reject values that cannot work, with a one-line reason."""
        for f in fields(self):  # NaN passes every comparison below: refuse it (and infinities) first
            value = getattr(self, f.name)
            if isinstance(value, float) and not abs(value) <= FLOAT32_MAX:
                raise UserError(f"{f.name} must be a finite number (float32: at most {FLOAT32_MAX:.4g} in size), "
                                f"got {value}")
        self.env = get_task(self.env).name
        method = get_method(self.method)
        if self.variant:
            owners = [get_method(n) for n in method_names() if get_method(n).variants]
            variants = [v for m in owners for v in m.variants]
            match = {v.lower(): v for v in variants}.get(self.variant.lower())
            if match is None:
                raise UserError(f"unknown variant {self.variant!r}; valid variants: {', '.join(variants)}")
            if match not in method.variants:
                owner = next(m.name for m in owners if match in m.variants)
                raise UserError(f"--variant is an ablation of {owner}; it does not apply to --method {self.method}")
            self.variant = match
        if not 0 < self.pretrain_fraction < 1:
            raise UserError(f"pretrain_fraction (p) must be in (0, 1), got {self.pretrain_fraction}")
        for name in ("lambda_init", "lambda_decay", "lambda_fixed", "alpha", "teacher_noise"):
            if not 0 <= getattr(self, name) <= 1:
                raise UserError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0 < self.teacher_smoothing < 1:
            # 0 leaves π_LLM one-hot (infinite KL, NaN probabilities); 1 ignores the teacher.
            raise UserError(f"teacher_smoothing must be in (0, 1), got {self.teacher_smoothing}")
        for name in ("critic_refit_epochs", "critic_warmup", "anchor_kl_iterations", "aux_every"):
            if getattr(self, name) < 0:
                raise UserError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.aux_epochs <= 0 or self.aux_value_coef < 0 or self.aux_kl_coef < 0:
            raise UserError("aux_epochs must be positive and aux_value_coef, aux_kl_coef >= 0")
        if self.anchor_kl_coef < 0:
            raise UserError(f"anchor_kl_coef must be >= 0, got {self.anchor_kl_coef}")
        if self.anchor_kl_coef > 0 and self.anchor_kl_iterations == 0:
            raise UserError("anchor_kl_coef needs anchor_kl_iterations > 0 (the phase-II iterations it decays over)")
        remedies = self.critic_refit_epochs or self.critic_warmup or self.anchor_kl_coef
        if remedies and self.switches.il == "off":
            raise UserError("critic_refit_epochs, critic_warmup and anchor_kl_coef act at IHAC's switch to phase II; "
                            f"--method {self.method} has no phase I")
        if self.lambda_interval <= 0 or self.llm_samples <= 0 or self.llm_max_tokens <= 0:
            raise UserError("lambda_interval, llm_samples and llm_max_tokens must be positive integers")
        if self.llm_backend not in LLM_BACKENDS and not self.llm_backend.startswith("answers:"):
            raise UserError(f"unknown LLM backend {self.llm_backend!r}; valid: {', '.join(LLM_BACKENDS)}, answers:FILE")
        if self.q_floor not in Q_FLOORS:
            raise UserError(f"q_floor must be {one_of(Q_FLOORS)}; got {self.q_floor!r}")
        if self.mixture_ratio not in MIXTURE_RATIOS:
            raise UserError(f"mixture_ratio must be {one_of(MIXTURE_RATIOS)}; got {self.mixture_ratio!r}")
        if self.llm_on_miss not in LLM_ON_MISS:
            raise UserError(f"llm_on_miss must be {one_of(LLM_ON_MISS)}; got {self.llm_on_miss!r}")
        if self.teacher_noise_kind not in NOISE_KINDS:
            raise UserError(f"teacher_noise_kind must be {one_of(NOISE_KINDS)}, got {self.teacher_noise_kind!r}")
        if self.llm_mode not in ("", *LLM_MODES):
            raise UserError(f"unknown LLM mode {self.llm_mode!r}; valid: {', '.join(LLM_MODES)}")
        task = get_task(self.env)
        if self.network and self.network not in task.networks:
            offered = ", ".join(task.networks) or "none"
            raise UserError(f"network {self.network!r} is not a preset of {task.name} (offered: {offered}); "
                            "set encoder and hidden instead")
        if self.encoder not in ENCODERS or self.encoder not in task.encoders:
            raise UserError(f"encoder {self.encoder!r} does not fit {task.name}'s observations; "
                            f"valid: {', '.join(task.encoders)}")
        if self.options_offered not in OFFERINGS:
            raise UserError(f"options_offered must be {' or '.join(OFFERINGS)}, got {self.options_offered!r}")
        if self.options_offered == "all" and not task.all_labels:
            raise UserError(task.all_refused or f"options_offered=all is refused on {task.name}: it has no full option list")
        if self.reward and self.reward not in task.rewards:
            raise UserError(f"reward {self.reward!r} is not offered by {task.name}; valid: {', '.join(task.rewards)}")
        if self.steps_per_iteration < 0:
            raise UserError(f"steps_per_iteration must be >= 0 (0: count trajectories), got {self.steps_per_iteration}")
        positive = ("iterations", "num_envs", "trajectories_per_iteration", "epochs", "minibatch_size",
                    "hidden", "eval_every", "eval_episodes", "final_eval_episodes", "checkpoint_every", "torch_threads")
        for name in positive:
            if getattr(self, name) <= 0:
                raise UserError(f"{name} must be a positive integer, got {getattr(self, name)}")
        for name in ("learning_rate", "adam_eps", "clip", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0 <= getattr(self, name) <= 1:
                raise UserError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("entropy_coef", "value_coef"):
            if getattr(self, name) < 0:
                raise UserError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("kl_target_coef", "ks_init", "ks_step", "ks_min"):
            if getattr(self, name) < 0:
                raise UserError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("q_max", "il_max_grad_norm", "llm_timeout"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("adam_eps", "teacher_smoothing"):
            if getattr(self, name) < FLOAT32_TINY:
                raise UserError(f"{name} must be at least {FLOAT32_TINY:.2g} (float32's smallest normal number; "
                                f"below it is 0 in training), got {getattr(self, name)}")
        if self.llm_max_retries < 0:
            raise UserError(f"llm_max_retries must be >= 0, got {self.llm_max_retries}")
        if self.seed < 0 or self.eval_seed < 0:
            raise UserError("seeds must be non-negative integers")
        if self.seed > SEED_MAX or self.eval_seed > SEED_MAX:
            raise UserError(f"seeds must be at most 2**62 ({SEED_MAX}); got seed {self.seed}, eval_seed {self.eval_seed}")
        for name, limit in (("num_envs", MAX_NUM_ENVS), ("hidden", MAX_HIDDEN), ("torch_threads", MAX_TORCH_THREADS)):
            if getattr(self, name) > limit:
                raise UserError(f"{name} must be at most {limit}, got {getattr(self, name)}")
        per_env = self.steps_per_iteration or -(-self.trajectories_per_iteration // self.num_envs) * task.max_steps
        if per_env * self.num_envs > MAX_ROLLOUT_STEPS:
            how = ("steps_per_iteration" if self.steps_per_iteration else
                   f"trajectories_per_iteration / num_envs, rounded up, x {task.name}'s {task.max_steps} steps an episode")
            raise UserError(f"an iteration's rollout buffer would hold {per_env * self.num_envs:,} steps ({how}, "
                            f"x num_envs {self.num_envs}), more than {MAX_ROLLOUT_STEPS:,}; lower "
                            f"{'steps_per_iteration' if self.steps_per_iteration else 'trajectories_per_iteration'} "
                            "or num_envs")
        if self.final_eval_episodes > 100_000 or self.eval_episodes > 100_000:
            raise UserError("eval_episodes and final_eval_episodes are at most 100000 (the held-out seed ranges)")
        return self

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise UserError(f"config has unknown keys {unknown}; it was written by another version of ihac")
        return cls(**data)


#: Fields added since ihac 0.1 whose defaults are what earlier versions did: a run recorded
#: without them is read as having them at their defaults (``ihac report``, ``--resume``).
#: A new field belongs here only if its default reproduces the old behaviour exactly.
#: The auxiliary phase's form that this version trains, in result.json's ``aux_phase``; records
#: of runs with ``aux_every`` and none came before PPG's value head (``results.collect``).
AUX_PHASE = "ppg"

ADDED_FIELDS = ("final_eval_episodes", "critic_refit_epochs", "critic_warmup", "anchor_kl_coef",
                "anchor_kl_iterations", "llm_on_miss", "tensorboard", "llm_allow_insecure",
                "teacher_noise_kind", "steps_per_iteration", "reward", "aux_every", "aux_epochs",
                "aux_value_coef", "aux_kl_coef", "mixture_ratio", "network", "options_offered", "q_floor")


def with_added_fields(config: dict[str, Any]) -> dict[str, Any]:
    """A recorded config with the fields added since it was written set to their defaults."""
    defaults = TrainConfig()
    return {**{name: getattr(defaults, name) for name in ADDED_FIELDS if name not in config}, **config}


# Columns of paper-hparams.csv (family, phase, name) -> TrainConfig field.
_PAPER_FIELDS = {
    ("rl", "trajectories_per_iteration"): "trajectories_per_iteration",
    ("rl", "epochs_per_iteration"): "epochs",
    ("rl", "minibatch_size"): "minibatch_size",
    ("rl", "entropy_coef"): "entropy_coef",
    ("rl", "value_coef"): "value_coef",
    ("rl", "gamma"): "gamma",
    ("rl", "learning_rate"): "learning_rate",
    ("rl", "clip"): "clip",
    ("rl", "max_grad_norm"): "max_grad_norm",
    ("eval", "eval_every_iterations"): "eval_every",
    ("eval", "eval_seeds"): "eval_episodes",
    ("il", "alpha_value_coef"): "alpha",
    ("il", "kl_coef_in_q_target"): "kl_target_coef",
    ("il", "max_grad_norm_q"): "il_max_grad_norm",
    ("il", "max_q_value"): "q_max",
    ("il", "sampling_discount"): "lambda_decay",
    ("il", "sampling_update_interval"): "lambda_interval",
    ("il", "pretraining_fraction"): "pretrain_fraction",
    ("il", "steps_per_iteration"): "steps_per_iteration",
    ("rl", "aux_epochs"): "aux_epochs",
    ("rl", "value_distill_coef"): "aux_value_coef",
    ("rl", "aux_kl_coef"): "aux_kl_coef",
    ("il", "parallel_envs"): "num_envs",
}


@lru_cache(maxsize=1)
def paper_hparams() -> list[dict[str, str]]:
    """The paper's hyperparameter tables, shipped as package data."""
    text = resources.files("ihac_cli").joinpath("data/paper-hparams.csv").read_text()
    return list(csv.DictReader(text.splitlines()))


def family_preset(family: str) -> dict[str, Any]:
    """TrainConfig values for a family from the paper's tables (only fields we use)."""
    types = {f.name: f.type for f in fields(TrainConfig)}
    preset: dict[str, Any] = {}
    for row in paper_hparams():
        target = _PAPER_FIELDS.get((row["phase"], row["name"]))
        if row["family"] == family and target:
            preset[target] = _coerce(target, types[target], row["value"])
    return preset


def _coerce(name: str, type_name: Any, raw: str) -> Any:
    type_name = type_name if isinstance(type_name, str) else type_name.__name__
    try:
        if type_name == "bool":
            low = raw.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(raw)
        if type_name == "int":
            value = float(raw)
            if value != int(value):
                raise ValueError(raw)
            return int(value)
        if type_name == "float":
            return float(raw)
        return raw
    except (ValueError, OverflowError):  # OverflowError: an int given as inf
        raise UserError(f"{name} expects a {type_name}, got {raw!r}") from None


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["lr=0.001", ...]`` from ``--set`` -> typed values; unknown keys are an error."""
    types = {f.name: f.type for f in fields(TrainConfig)}
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep:
            raise UserError(f"--set expects name=value, got {pair!r}")
        if key not in types:
            raise UserError(f"unknown config key {key!r} in --set; valid keys: {', '.join(types)}")
        out[key] = _coerce(key, types[key], raw)
    return out


def resolve_config(**explicit: Any) -> TrainConfig:
    """Build the config for a new run from explicit values (None means 'not given')."""
    given = {k: v for k, v in explicit.items() if v is not None}
    task = get_task(given.get("env", TrainConfig.env))
    network = task.networks.get(given.get("network", ""), {})  # an unknown name fails in validate()
    values = {**family_preset(task.family), **task.preset_overrides, **network, **given}
    base = dataclasses.replace(TrainConfig(), **values)
    values = {**get_method(base.method).defaults(base.iterations, base.pretrain_fraction), **values}
    values["env"] = task.name
    return dataclasses.replace(TrainConfig(), **values).validate()
