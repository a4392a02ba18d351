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

from .algos.networks import ENCODERS
from .envs import get_task
from .errors import UserError

METHODS = ("ppo",)


@dataclass
class TrainConfig:
    """Everything that determines a run. Every field can be set with ``--set name=value``."""

    env: str = "SimpleDoorKey"  # task name (resolved to its canonical name)
    method: str = "ppo"  # training algorithm
    seed: int = 0  # seeds torch, the minibatch shuffler and env i with seed + i
    iterations: int = 200  # PPO iterations (rollout + update)
    num_envs: int = 8  # parallel envs in the gymnasium vector env
    trajectories_per_iteration: int = 10  # an iteration collects until this many episodes end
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
    encoder: str = "ego"  # memory-map input to the MLPs: ego (agent-centred) | flat (algos/networks.py)
    eval_every: int = 20  # iterations between evaluations (also after the last one)
    eval_episodes: int = 5  # held-out episodes per evaluation, seeds eval_seed + k
    eval_seed: int = 1_000_000  # far from training seeds, so evaluation layouts are held out
    eval_deterministic: bool = False  # argmax actions instead of sampling in evaluation
    checkpoint_every: int = 10  # iterations between checkpoints (resume granularity)
    torch_threads: int = 1  # small MLPs run fastest single-threaded

    def validate(self) -> TrainConfig:
        """Canonicalise names and reject values that cannot work, with a one-line reason."""
        self.env = get_task(self.env).name
        if self.method not in METHODS:
            raise UserError(f"unknown method {self.method!r}; valid methods: {', '.join(METHODS)}")
        if self.encoder not in ENCODERS:
            raise UserError(f"encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        positive = ("iterations", "num_envs", "trajectories_per_iteration", "epochs", "minibatch_size",
                    "hidden", "eval_every", "eval_episodes", "checkpoint_every", "torch_threads")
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
        if self.seed < 0 or self.eval_seed < 0:
            raise UserError("seeds must be non-negative integers")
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
    except ValueError:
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
    values = {**family_preset(task.family), **task.preset_overrides, **given}
    values["env"] = task.name
    return dataclasses.replace(TrainConfig(), **values).validate()
