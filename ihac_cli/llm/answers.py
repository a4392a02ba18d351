"""Teacher answer sets: a model's cached answers as data, so an LLM-guided run can be rerun
bit for bit without the model.

A set is a JSON-lines file (optionally gzipped): a header line naming the format, the model
(``backend:model`` as the cache keys it), the tasks, the number of entries and the sha256 of
the entry lines, then one entry per cached answer, sorted by cache key: the task and prompt
style, the request (prompt, options, mode, decoding parameters, sample index), the answer
(per-token log-probabilities of each option in score mode, the text in sample/choice mode)
and the token counts as they were billed. A set is data: it is parsed as JSON, never run.

- ``export_answers`` writes a cache's answers (``ihac llm export``);
- ``import_answers`` loads a set into a cache (``ihac llm import``);
- ``AnswersBackend`` answers from a set directly (``--llm answers:FILE``), with a miss
  policy for prompts the set does not hold.
"""

from __future__ import annotations

import gzip
import hashlib
import json
from importlib import metadata, resources
from pathlib import Path
from typing import Any

from .. import PROGRAM
from ..errors import UserError
from .backends import Usage
from .cache import PromptCache, cache_key

FORMAT = "ihac-answers"
VERSION = 1
ON_MISS = ("error", "uniform")  # or ask:<backend>


def _dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def _request_key(request: dict[str, Any]) -> str:
    return cache_key(**request)


def shipped_sets() -> dict[str, Path]:
    """The answer sets that ship with ihac (``ihac_cli/data/answers``), by name."""
    folder = resources.files("ihac_cli").joinpath("data/answers")
    out = {}
    for item in folder.iterdir() if folder.is_dir() else []:
        name = item.name
        for suffix in (".jsonl.gz", ".jsonl"):
            if name.endswith(suffix):
                out[name[: -len(suffix)]] = Path(str(item))
    return out


def resolve_set(spec: str) -> Path:
    """A file path, or the name of a shipped set."""
    path = Path(spec).expanduser()
    if path.exists():
        return path
    shipped = shipped_sets()
    if spec in shipped:
        return shipped[spec]
    raise UserError(f"answer set {spec!r} is neither a file nor a shipped set; shipped sets: "
                    f"{', '.join(sorted(shipped)) or 'none'}")


def export_answers(cache: PromptCache, out: Path, task: str | None = None, model: str | None = None) -> dict[str, Any]:
    """Write the cache's answers (those recorded with their request) as a set; returns the header.
    ``model`` (``backend:model``) picks one model where the cache holds several."""
    if cache.disk is None:
        raise UserError("the prompt cache has no disk directory to export from; pass --llm-cache DIR")
    entries, skipped = [], 0
    from .cache import FOREIGN

    for key in sorted(k for k in cache.disk.iterkeys() if k != FOREIGN):
        record = cache.get(key)
        if not isinstance(record, dict) or "request" not in record:
            skipped += int(key != "__probe__")  # written by ihac 0.1, without its request
            continue
        req = record["request"]
        if task and record.get("task", "").lower() != task.lower():
            continue
        entries.append({"key": key, "task": record.get("task"), "template": record.get("template"),
                        "request": req, "value": record["value"], "usage": record["usage"]})
    models = sorted({f"{e['request']['backend']}:{e['request']['model']}" for e in entries})
    if model:
        entries = [e for e in entries if f"{e['request']['backend']}:{e['request']['model']}" == model]
        models = [model]
    if not entries:
        raise UserError(f"no cached answers to export{f' for {task}' if task else ''}"
                        f"{f' from {model}' if model else ''}" + (f" ({skipped} entries lack their request: "
                                                                  "written by ihac 0.1)" if skipped else ""))
    if len(models) > 1:
        raise UserError(f"the cache holds answers of several models ({', '.join(models)}); pick one with --model")
    lines = [_dumps(e) for e in entries]
    backend, _, model_name = models[0].partition(":")
    header = {"format": FORMAT, "version": VERSION, "backend": backend, "model": model_name,
              "tasks": sorted({e["task"] for e in entries if e["task"]}), "entries": len(lines),
              "sha256": hashlib.sha256("\n".join(lines).encode()).hexdigest(), PROGRAM: _version()}
    data = ("\n".join([_dumps(header), *lines]) + "\n").encode()
    from ..rundir import atomic_write_bytes

    atomic_write_bytes(out, gzip.compress(data, mtime=0) if str(out).endswith(".gz") else data)
    return header


def read_answers(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Header and entries of a set, after checking its format and content hash."""
    try:
        raw = path.read_bytes()
        text = (gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw).decode()
        lines = text.rstrip("\n").split("\n")
        header = json.loads(lines[0])
        entries = [json.loads(line) for line in lines[1:]]
    except (OSError, ValueError, EOFError) as exc:
        raise UserError(f"{path} is not an answer set ({exc.__class__.__name__}); make one with 'ihac llm export'") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise UserError(f"{path} is not an answer set (no '{FORMAT}' header); make one with 'ihac llm export'")
    if header.get("version") != VERSION:
        raise UserError(f"{path} is answer-set version {header.get('version')}; this ihac reads version {VERSION}")
    digest = hashlib.sha256("\n".join(lines[1:]).encode()).hexdigest()
    if digest != header.get("sha256") or len(entries) != header.get("entries"):
        raise UserError(f"{path} does not match its content hash: it was damaged or edited; export it again")
    for e in entries:
        if _request_key(e["request"]) != e["key"]:
            raise UserError(f"{path} holds an entry whose key does not match its request; export it again")
    return header, entries


def import_answers(path: Path, cache: PromptCache, as_model: str | None = None) -> dict[str, Any]:
    """Load a set into ``cache``. Entries must be the header's model's, unless ``as_model``
    (``backend:model``) re-keys every entry as that model's answers."""
    header, entries = read_answers(path)
    named = f"{header['backend']}:{header['model']}"
    backend, model = (as_model.split(":", 1) if as_model else (header["backend"], header["model"]))
    if as_model and ":" not in as_model:
        raise UserError(f"--as-model takes BACKEND:MODEL, e.g. local:{header['model']}; got {as_model!r}")
    for e in entries:
        req = e["request"]
        if not as_model and f"{req['backend']}:{req['model']}" != named:
            raise UserError(f"{path} holds answers of {req['backend']}:{req['model']}, not of {named} as its header says; "
                            "import them with --as-model BACKEND:MODEL if that is meant")
        request = {**req, "backend": backend, "model": model}
        cache.set(_request_key(request), {"value": e["value"], "usage": e["usage"], "request": request,
                                          "task": e.get("task"), "template": e.get("template")})
    return {**header, "imported_as": f"{backend}:{model}"}


class AnswersBackend:
    """Answers from a set, as the recorded model would give them: the gateway's cache is
    preloaded with the set (a hit bills nothing; tokens requested are as recorded), and this
    backend is asked only about prompts the set lacks: ``error`` (default) stops the run with
    one line, ``uniform`` answers uniformly (no tokens), ``ask:<backend>`` asks that backend."""

    def __init__(self, spec: str, on_miss: str = "error", fallback: Any = None):
        self.path = resolve_set(spec)
        self.header, self.entries = read_answers(self.path)
        self.kind, self.model = self.header["backend"], self.header["model"]
        self.label = f"answers:{self.kind}:{self.model}"
        self.on_miss, self.fallback = on_miss, fallback
        self.misses = 0

    def preload(self, cache: PromptCache) -> None:
        for e in self.entries:
            cache.memory[e["key"]] = {"value": e["value"], "usage": e["usage"], "request": e["request"],
                                      "task": e.get("task"), "template": e.get("template")}

    def _miss(self, what: str) -> None:
        self.misses += 1
        if self.on_miss == "error":
            raise UserError(f"the answer set {self.path.name} holds no answer for this {what}; rerun with "
                            "--llm-on-miss uniform or ask:local (or export a fuller set)")

    def score(self, prefix: str, suffix: str, continuations: list[str]) -> tuple[list[list[float]], Usage]:
        self._miss("prompt")
        if self.fallback is not None:
            return self.fallback.score(prefix, suffix, continuations)
        return [[0.0] for _ in continuations], Usage(prompt_tokens=0)

    def generate(self, prefix: str, suffix: str, *, temperature: float, max_tokens: int, seed: int) -> tuple[str, Usage]:
        self._miss("prompt and sample")
        if self.fallback is not None:
            return self.fallback.generate(prefix, suffix, temperature=temperature, max_tokens=max_tokens, seed=seed)
        return "", Usage(prompt_tokens=0)  # parses as no option: a counted failure, uniform


def _version() -> str:
    try:
        return metadata.version("ihac-cli")
    except metadata.PackageNotFoundError:
        return "unknown"
