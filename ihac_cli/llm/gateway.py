"""The gateway: P_LLM(option | Trans(s)) over the options offered in a state.

Modes (docs/manual.md, "The LLM teacher"): ``score`` (log-likelihood of each option after the prompt, softmax;
deterministic, one cacheable request per option), ``sample`` (K sampled answers parsed to
options, frequencies) and ``choice`` (one greedy answer, one-hot). An unparseable answer
is a counted parse failure and spreads its weight uniformly. Every answer goes through
the prompt cache and is counted in the ledger; a hit is free.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..envs import Task
from ..errors import UserError
from .backends import Usage
from .cache import PromptCache, cache_key, default_cache_dir
from .ledger import Ledger
from .parse import parse_answer
from .prompts import DEFAULT_STYLE, load_template

BACKENDS = ("local", "openai", "oracle")  # and answers:FILE (a teacher answer set, llm/answers.py)
MODES = ("score", "sample", "choice")


@dataclass
class LLMSettings:
    """How the teacher is asked. The API key is never part of these (nor of any file)."""

    backend: str = "local"
    mode: str = "score"
    model: str | None = None  # local: HF dir or .gguf (default: embedded SmolLM2); openai: served name
    base_url: str | None = None
    samples: int = 5  # K for mode=sample (the paper's LLM4Teach queries 5 times per step)
    temperature: float = 1.0  # for mode=sample; choice is greedy
    max_tokens: int = 24
    length_normalise: bool = True  # score: mean instead of sum of the option's token log-probs
    seed: int = 0
    cache_dir: str | None = field(default_factory=lambda: str(default_cache_dir()))  # None: no disk cache
    timeout: float = 30.0
    max_retries: int = 4
    on_miss: str = "error"  # answers:FILE only: error | uniform | ask:<backend>
    allow_insecure: bool = False  # send an API key over plain HTTP to a host off loopback

    def validate(self) -> LLMSettings:
        if self.backend not in BACKENDS and not self.backend.startswith("answers:"):
            raise UserError(f"unknown LLM backend {self.backend!r}; valid: {', '.join(BACKENDS)}, answers:FILE")
        if self.on_miss not in ("error", "uniform") and not (
                self.on_miss.startswith("ask:") and self.on_miss[4:] in ("local", "openai")):
            raise UserError(f"--llm-on-miss must be error, uniform, ask:local or ask:openai; got {self.on_miss!r}")
        if self.mode not in MODES:
            raise UserError(f"unknown LLM mode {self.mode!r}; valid: {', '.join(MODES)}")
        if self.samples < 1 or self.max_tokens < 1:
            raise UserError("--llm-samples and --llm-max-tokens must be positive")
        if not self.temperature >= 0:
            raise UserError(f"--llm-temperature must be >= 0, got {self.temperature}")
        return self

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def make_backend(settings: LLMSettings, api_key: str | None = None) -> Any:
    if settings.backend.startswith("answers:"):
        from .answers import AnswersBackend

        fallback = None
        if settings.on_miss.startswith("ask:"):
            fallback = make_backend(replace(settings, backend=settings.on_miss[4:]), api_key)
        return AnswersBackend(settings.backend[len("answers:"):], settings.on_miss, fallback)
    if settings.backend == "local":
        from .local import LocalBackend

        return LocalBackend(settings.model)
    if settings.backend == "openai":
        from .openai_backend import OpenAIBackend

        return OpenAIBackend(settings.base_url or "", settings.model or "",
                             api_key=api_key or os.environ.get("OPENAI_API_KEY"), timeout=settings.timeout,
                             max_retries=settings.max_retries, allow_insecure=settings.allow_insecure)
    return None  # oracle: the task's expert, no model at all


class Gateway:
    def __init__(self, settings: LLMSettings, backend: Any = None, cache: PromptCache | None = None,
                 ledger: Ledger | None = None, cache_required: bool = False):
        self.settings = settings.validate()
        self.backend = backend if backend is not None else make_backend(settings)
        self.cache = cache if cache is not None else PromptCache(
            Path(settings.cache_dir) if settings.cache_dir else None, required=cache_required)
        self.ledger = ledger or Ledger()
        if hasattr(self.backend, "preload"):  # an answer set: its answers are cache hits
            self.backend.preload(self.cache)
        # First-level memo: (task, state text, options) -> (distribution, usages, failures), so
        # a state seen before in the rollout loop costs a dict lookup, not a hash of the prompt.
        self._memo: dict[tuple, tuple[np.ndarray, list[Usage]]] = {}

    @property
    def name(self) -> str:
        if self.backend is None:
            return "oracle"
        return getattr(self.backend, "label", None) or f"{self.backend.kind}:{self.backend.model}"

    def option_distribution(self, task: Task, state_text: str, options: list[str],
                            obs: np.ndarray | None = None, template: str | None = None) -> np.ndarray:
        """Probabilities over ``options`` (labels as offered in the prompt); ``template``
        picks the prompt style (``ihac`` by default, or ``baseline``)."""
        if self.backend is None:
            return self._oracle(task, options, obs)
        style = template or DEFAULT_STYLE
        memo_key = (task.name, style, state_text, tuple(options))
        hit = self._memo.get(memo_key)
        if hit is not None:
            dist, usages = hit
            self._bill_hit(usages)
            return dist.copy()
        prompt = load_template(task.name, style=style)
        prefix, suffix = prompt.prefix, prompt.suffix(state_text, options)
        s = self.settings
        usages: list[Usage] = []
        if s.mode == "score":
            scores, usage, _ = self._ask("score", prefix, suffix, options, {}, 0, (task.name, style))
            usages.append(usage)
            values = [(sum(x) / len(x) if s.length_normalise else sum(x)) if x else -math.inf for x in scores]
            dist = _softmax(np.array(values, dtype=np.float64))
        else:
            k = s.samples if s.mode == "sample" else 1
            temperature = s.temperature if s.mode == "sample" else 0.0
            counts = np.zeros(len(options))
            params = {"temperature": temperature, "max_tokens": s.max_tokens, "seed": s.seed}
            for text, usage, sent in self._ask_samples(prefix, suffix, options, params, k, (task.name, style)):
                usages.append(usage)
                choice = parse_answer(text, options)
                if choice is None:
                    self.ledger.current.parse_failures += sent  # counted once, when the answer came
                    counts += 1.0 / len(options)
                else:
                    counts[choice] += 1.0
            dist = counts / counts.sum()
        self._memo[memo_key] = (dist, usages)
        return dist.copy()

    def recount(self, task: Task, state_text: str, options: list[str], template: str | None = None) -> None:
        """Bill the ledger for asking again what ``option_distribution`` already answered for
        these arguments (a caller that keeps the answer still makes the query): the same
        entries its own memo hit records, and a query for the oracle."""
        if self.backend is None:
            self.ledger.record(sent=True, prompt_tokens=0, completion_tokens=0)  # as _oracle does
            return
        self._bill_hit(self._memo[(task.name, template or DEFAULT_STYLE, state_text, tuple(options))][1])

    def _bill_hit(self, usages: list[Usage]) -> None:
        """A memoised answer: requested, not sent."""
        for usage in usages:
            self.ledger.record(sent=False, prompt_tokens=usage.prompt_tokens, completion_tokens=usage.completion_tokens)

    def _request(self, kind: str, prefix: str, suffix: str, options: list[str], params: dict,
                 index: int) -> tuple[dict, str, dict | None]:
        """(request, its cache key, the cached entry or None)."""
        request = {"backend": self.backend.kind, "model": self.backend.model, "prompt": prefix + suffix,
                   "options": options, "mode": kind, "params": params, "sample": index}
        key = cache_key(**request)
        return request, key, self.cache.get(key)

    def _hit(self, cached: dict) -> tuple[Any, Usage, bool]:
        usage = Usage(**cached["usage"])
        self.ledger.record(sent=False, prompt_tokens=usage.prompt_tokens, completion_tokens=usage.completion_tokens)
        return cached["value"], usage, False

    def _sent(self, request: dict, key: str, value: Any, usage: Usage, seconds: float,
              about: tuple[str, str]) -> tuple[Any, Usage, bool]:
        self.ledger.record(sent=True, prompt_tokens=usage.prompt_tokens, completion_tokens=usage.completion_tokens,
                           seconds=seconds)
        self.cache.set(key, {"value": value, "usage": asdict(usage), "request": request, "task": about[0],
                             "template": about[1]})
        return value, usage, True

    def _ask(self, kind: str, prefix: str, suffix: str, options: list[str], params: dict,
             index: int, about: tuple[str, str] = ("", "")) -> tuple[Any, Usage, bool]:
        """(answer, usage, whether it was sent to the backend rather than read from the cache).
        ``about`` (task, prompt style) is stored beside the answer for ``ihac llm export``."""
        request, key, cached = self._request(kind, prefix, suffix, options, params, index)
        if cached is not None:
            return self._hit(cached)
        start = time.perf_counter()
        if kind == "score":
            value, usage = self.backend.score(prefix, suffix, options)
        else:
            value, usage = self.backend.generate(prefix, suffix, temperature=params["temperature"],
                                                 max_tokens=params["max_tokens"], seed=self._seed(index))
        return self._sent(request, key, value, usage, time.perf_counter() - start, about)

    def _seed(self, index: int) -> int:
        return self.settings.seed * 1_000_003 + index

    def _ask_samples(self, prefix: str, suffix: str, options: list[str], params: dict, k: int,
                     about: tuple[str, str]) -> list[tuple[Any, Usage, bool]]:
        """``_ask`` for samples 0..k-1. A backend with ``generate_many`` decodes the samples the
        cache lacks side by side (the same answers, seeded per sample; the call's seconds
        split evenly among them); each answer is cached and billed on its own."""
        many = getattr(self.backend, "generate_many", None)
        if many is None or k == 1:
            return [self._ask("generate", prefix, suffix, options, params, i, about) for i in range(k)]
        looked = [self._request("generate", prefix, suffix, options, params, i) for i in range(k)]
        missing = [i for i, (_, _, cached) in enumerate(looked) if cached is None]
        fresh: dict[int, tuple[str, Usage]] = {}
        seconds = 0.0
        if missing:
            start = time.perf_counter()
            answers = many(prefix, suffix, temperature=params["temperature"], max_tokens=params["max_tokens"],
                           seeds=[self._seed(i) for i in missing])
            seconds = (time.perf_counter() - start) / len(missing)
            fresh = dict(zip(missing, answers))
        out = []
        for i, (request, key, cached) in enumerate(looked):
            if cached is not None:
                out.append(self._hit(cached))
            else:
                out.append(self._sent(request, key, *fresh[i], seconds, about))
        return out

    def _oracle(self, task: Task, options: list[str], obs: np.ndarray | None) -> np.ndarray:
        if obs is None:
            raise ValueError("the oracle backend needs the observation")
        best = task.expert(obs).label
        self.ledger.record(sent=True, prompt_tokens=0, completion_tokens=0)  # a query, but no tokens
        dist = np.zeros(len(options))
        dist[options.index(best)] = 1.0
        return dist


def _softmax(x: np.ndarray) -> np.ndarray:
    x = x - np.max(x)
    e = np.exp(x)
    return e / e.sum()
