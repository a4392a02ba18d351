"""The prompt cache: an in-memory dict in front of a diskcache directory.

Keys are sha256 of the sorted JSON of what determines an answer (backend kind, model,
prompt, options, mode, decoding parameters, sample index); never an API key or base URL,
so a cache is shareable and safe to publish. A corrupt or unwritable directory costs a
one-line warning and the run continues uncached, unless the user insisted on that cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from ..errors import UserError


def cache_key(**parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def default_cache_dir() -> Path:
    """$IHAC_LLM_CACHE, else the user cache directory ($XDG_CACHE_HOME or ~/.cache)/ihac/llm."""
    if os.environ.get("IHAC_LLM_CACHE"):
        return Path(os.environ["IHAC_LLM_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ihac" / "llm"


class PromptCache:
    def __init__(self, directory: Path | None, required: bool = False):
        self.memory: dict[str, Any] = {}
        self.disk = None
        self.directory = directory
        if directory is None:
            return
        try:
            import diskcache

            Path(directory).mkdir(parents=True, exist_ok=True)
            self.disk = diskcache.Cache(str(directory), size_limit=2**34)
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
            if value is not None:
                self.memory[key] = value
        return value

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
