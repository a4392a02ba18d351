"""The prompt cache: an in-memory dict in front of a diskcache directory.

Keys are sha256 of the sorted JSON of what determines an answer (backend kind, model,
prompt, options, mode, decoding parameters, sample index); never an API key or base URL,
so a cache is shareable and safe to publish. Values are stored as JSON text, never pickled:
a cache directory from elsewhere is data, and an entry that is not ihac's JSON (a pickle
written by another program or by ihac 0.1, a damaged value) is a miss with a warning, never
unpickled. A corrupt or unwritable directory costs a one-line warning and the run continues
uncached, unless the user insisted on that cache.

An entry records where its answer came from (``source``): ``{"from": "model"}`` for what the
model keyed by the request answered, ``{"from": "answers", "sha256": ..., "model": ...}`` for
an answer set imported with ``ihac llm import`` (the recorded model's answers). Only those are
served (``served``) and exported as the model's answers; an answer that no model gave (an
answer set's ``--llm-on-miss uniform``) is never written under a model's key, and one that
ihac 0.4.2 and older wrote there is recognised and ignored.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from .. import PROGRAM
from ..errors import UserError

FOREIGN = "\x00foreign\x00"  # what DataDisk returns for a key or value it will not decode


def _data_disk():
    import diskcache
    from diskcache.core import MODE_PICKLE

    class DataDisk(diskcache.Disk):
        """diskcache's storage with JSON values and no unpickling of keys or values."""

        def store(self, value, read, key=diskcache.core.UNKNOWN):
            return super().store(json.dumps(value, sort_keys=True, separators=(",", ":")), read, key=key)

        def fetch(self, mode, filename, value, read):
            if mode == MODE_PICKLE:
                return FOREIGN
            data = super().fetch(mode, filename, value, read)
            try:
                return json.loads(data.decode() if isinstance(data, bytes) else data)
            except (ValueError, AttributeError):
                return FOREIGN

        def get(self, key, raw):
            return super().get(key, raw) if raw else FOREIGN

    return DataDisk


MODEL = {"from": "model"}  # the source of an answer the request's own model gave
SERVED_SOURCES = ("model", "answers")


def served(entry: Any) -> bool:
    """Whether a cache entry is the answer of the model its request names: given by it, or
    recorded from it in an imported answer set. An entry without a source (ihac 0.4.2 and
    older) is, unless it is what an answer set's uniform fallback wrote under the model's key
    then: no tokens, and equal scores or an empty text (no model bills 0 prompt tokens)."""
    if not isinstance(entry, dict):
        return False
    source = entry.get("source")
    if source is not None:
        return isinstance(source, dict) and source.get("from") in SERVED_SOURCES
    usage, value = entry.get("usage") or {}, entry.get("value")
    if usage.get("prompt_tokens") or usage.get("completion_tokens"):
        return True
    uniform = value == "" or (isinstance(value, list) and bool(value) and all(v == [0.0] for v in value))
    return not uniform


def cache_key(**parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def default_cache_dir() -> Path:
    """$IHAC_LLM_CACHE, else the user cache directory ($XDG_CACHE_HOME or ~/.cache)/ihac/llm."""
    if os.environ.get("IHAC_LLM_CACHE"):
        return Path(os.environ["IHAC_LLM_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / PROGRAM / "llm"


class PromptCache:
    def __init__(self, directory: Path | None, required: bool = False):
        self.memory: dict[str, Any] = {}
        self.disk = None
        self.warned = self.warned_unserved = False
        self.directory = directory
        if directory is None:
            return
        try:
            import diskcache

            Path(directory).mkdir(parents=True, exist_ok=True)
            self.disk = diskcache.Cache(str(directory), size_limit=2**34, disk=_data_disk())
            self.disk.get("__probe__")  # a corrupt database fails here, not mid-run
        except Exception as exc:  # sqlite3.DatabaseError, OSError, ...
            message = f"LLM cache {directory} is unusable ({exc.__class__.__name__}: {exc})"
            if required:
                raise UserError(f"{message}; fix or delete it, or run with --no-llm-cache") from None
            print(f"warning: {message}; continuing without the disk cache", file=sys.stderr)
            self.disk = None

    def get(self, key: str) -> Any | None:
        value = self.memory.get(key)
        if value is None and self.disk is not None:
            try:
                value = self.disk.get(key)
            except Exception:
                value = None
            if value == FOREIGN or (value is not None and not isinstance(value, dict)):
                self._warn_foreign()
                value = None
            if value is not None:
                self.memory[key] = value
        return value

    def answer(self, key: str) -> dict[str, Any] | None:
        """The model's own answer under ``key`` (``served``), else None: a miss. An entry no
        model gave costs a one-line warning and is answered anew (and overwritten)."""
        value = self.get(key)
        if value is None or served(value):
            return value
        if not self.warned_unserved:
            self.warned_unserved = True
            print(f"warning: LLM cache {self.directory} holds answers no model gave, under a model's name (an answer "
                  "set's --llm-on-miss uniform, written by ihac 0.4.2 or older); they are ignored and asked anew",
                  file=sys.stderr)
        return None

    def _warn_foreign(self) -> None:
        if not self.warned:
            self.warned = True
            print(f"warning: LLM cache {self.directory} holds entries that are not ihac's JSON (damaged, or written "
                  "by another program or ihac 0.1); they are ignored and answered anew", file=sys.stderr)

    def set(self, key: str, value: Any) -> None:
        self.memory[key] = value
        if self.disk is not None:
            try:
                self.disk.set(key, value)
            except Exception as exc:
                print(f"warning: LLM cache write failed ({exc.__class__.__name__}); continuing in memory",
                      file=sys.stderr)
                self.disk = None

    def stats(self) -> dict[str, Any]:
        if self.disk is None:
            return {"directory": str(self.directory) if self.directory else None, "entries": len(self.memory),
                    "bytes": None}
        return {"directory": str(self.directory), "entries": len(self.disk), "bytes": self.disk.volume()}

    def close(self) -> None:
        if self.disk is not None:
            self.disk.close()
