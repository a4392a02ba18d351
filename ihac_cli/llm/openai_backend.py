"""The ``openai`` backend: any OpenAI-compatible server (vLLM, llama.cpp server, Ollama,
OpenAI, ``transformers serve``) over httpx.

``sample``/``choice`` use chat completions; ``score`` uses the completions endpoint with
``echo`` + ``logprobs`` (vLLM and llama.cpp support it; a server that does not gets a clear
error). Only transient failures are retried (timeouts, connection errors, 408, 409, 429,
5xx), with capped, jittered exponential backoff that honours ``Retry-After``. The API key
is sent as a header and never written anywhere.
"""

from __future__ import annotations

import random
import sys
import time
from typing import Any

import httpx

from ..errors import UserError
from .backends import Usage

TRANSIENT_STATUS = {408, 409, 429}


class LLMServerError(UserError):
    """The server could not be used; the message says why and what to check."""


class OpenAIBackend:
    kind = "openai"

    def __init__(self, base_url: str, model: str, api_key: str | None = None, timeout: float = 30.0,
                 max_retries: int = 4, backoff: float = 0.5, max_backoff: float = 8.0, allow_insecure: bool = False):
        if not base_url:
            raise UserError("the openai backend needs --llm-base-url (or IHAC_LLM_BASE_URL), e.g. http://127.0.0.1:8000/v1")
        if not model:
            raise UserError("the openai backend needs --llm-model (or IHAC_LLM_MODEL): the model name the server serves")
        self.base_url = base_url.rstrip("/")
        self.model = model
        url = httpx.URL(self.base_url)
        loopback = url.host in ("localhost", "::1") or url.host.startswith("127.")
        if api_key and url.scheme == "http" and not loopback and not allow_insecure:
            raise UserError(f"refusing to send the API key over plain HTTP to {url.host}; use https, a server on "
                            "loopback, or --llm-allow-insecure")
        self.max_retries, self.backoff, self.max_backoff = max_retries, backoff, max_backoff
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.client = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)
        self.retries = 0  # transient failures retried so far (for tests and logs)
        self.warned_usage = False

    def _post(self, path: str, payload: dict[str, Any]) -> dict[str, Any]:
        last = ""
        for attempt in range(self.max_retries + 1):
            wait = None
            try:
                response = self.client.post(path, json=payload)
            except (httpx.TimeoutException, httpx.TransportError) as exc:
                last = f"{exc.__class__.__name__}"
            else:
                if response.status_code < 300:
                    try:
                        data = response.json()
                    except ValueError:  # truncated JSON, a proxy's HTML page: worth another try
                        last = "a non-JSON answer"
                    else:
                        if not isinstance(data, dict):
                            raise LLMServerError(f"LLM server at {self.base_url} answered {path} with JSON that is "
                                                 "not an object; is --llm-base-url an OpenAI-compatible /v1?")
                        if "usage" not in data and not self.warned_usage:
                            self.warned_usage = True
                            print(f"warning: LLM server at {self.base_url} reports no token usage; its answers are "
                                  "counted with 0 tokens", file=sys.stderr)
                        return data
                elif response.status_code in TRANSIENT_STATUS or response.status_code >= 500:
                    last = f"HTTP {response.status_code}"
                    wait = _retry_after(response)
                else:
                    detail = response.text[:200].replace("\n", " ")
                    raise LLMServerError(f"LLM server at {self.base_url} refused {path}: HTTP {response.status_code} {detail}")
            if attempt == self.max_retries:
                break
            self.retries += 1
            delay = min(self.max_backoff, self.backoff * 2**attempt) * random.uniform(0.5, 1.0)
            time.sleep(min(self.max_backoff, wait) if wait is not None else delay)
        raise LLMServerError(f"LLM server at {self.base_url} failed {self.max_retries + 1} times ({last}); "
                             "check that it is running and --llm-base-url is right")

    def generate(self, prefix: str, suffix: str, *, temperature: float, max_tokens: int, seed: int) -> tuple[str, Usage]:
        data = self._post("/chat/completions", {
            "model": self.model, "messages": [{"role": "user", "content": prefix + suffix}],
            "temperature": temperature, "max_tokens": max_tokens, "seed": seed, "n": 1,
        })
        try:
            text = data["choices"][0]["message"]["content"] or ""
        except (KeyError, IndexError, TypeError):
            raise LLMServerError(f"LLM server at {self.base_url} sent a chat completion without choices") from None
        return text, _usage(data)

    def score(self, prefix: str, suffix: str, continuations: list[str]) -> tuple[list[list[float]], Usage]:
        prompt = prefix + suffix + "\nAnswer :"
        scores, prompt_tokens = [], 0
        for text in continuations:
            try:
                data = self._post("/completions", {
                    "model": self.model, "prompt": f"{prompt} {text}", "echo": True, "logprobs": 1,
                    "max_tokens": 1, "temperature": 0,
                })
            except LLMServerError as exc:
                if "refused" not in str(exc):
                    raise
                raise LLMServerError(f"{exc}; this server cannot score options (completions with echo + "
                                     "logprobs), use --llm-mode sample or choice") from None
            try:
                lp = data["choices"][0]["logprobs"]
                pairs = [(o, p) for o, p in zip(lp["text_offset"], lp["token_logprobs"]) if p is not None]
            except (KeyError, TypeError, IndexError):
                raise LLMServerError(f"LLM server at {self.base_url} does not return echoed logprobs, so it cannot "
                                     "score options; use --llm-mode sample or choice") from None
            # The continuation's echoed tokens, without the one token generated after it.
            echoed = [p for o, p in pairs if o >= len(prompt)]
            scores.append(echoed[:-1] if len(echoed) > 1 else echoed)
            prompt_tokens += _usage(data).prompt_tokens
        return scores, Usage(prompt_tokens=prompt_tokens)


def _usage(data: dict[str, Any]) -> Usage:
    usage = data.get("usage") or {}
    return Usage(prompt_tokens=int(usage.get("prompt_tokens") or 0),
                 completion_tokens=int(usage.get("completion_tokens") or 0))


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return max(0.0, float(value)) if value is not None else None
    except ValueError:
        return None
