"""Run directories: atomic writes, config/provenance, CSV logs and checkpoints.

Layout of ``runs/<name>/``: ``config.json`` (resolved config, versions, git commit, and the
sha256 of every input file the run reads: ``inputs``),
``metrics.csv`` (one row per iteration), ``eval.csv`` (one row per evaluation),
``checkpoints/latest.pt`` and ``checkpoints/best.pt``, and ``result.json`` once finished.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import platform
import re
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

from .atomic import atomic_write_bytes
from .config import TrainConfig, with_added_fields
from .errors import UserError, write_advice
from .llm.backends import ORACLE

CONFIG, METRICS, EVAL, RESULT = "config.json", "metrics.csv", "eval.csv", "result.json"
LATEST, BEST = "checkpoints/latest.pt", "checkpoints/best.pt"
#: The latest checkpoint's weights alone, loadable with ``weights_only=True`` (``ihac eval``);
#: latest.pt also pickles the envs, so only ``--resume`` of one's own run reads it.
LATEST_WEIGHTS = "checkpoints/latest-weights.pt"


#: The records ihac writes in a run directory, all through atomic_write_bytes.
RECORDS = (CONFIG, METRICS, EVAL, RESULT, LATEST, BEST, LATEST_WEIGHTS)
#: The lock file of the run's one writer (``exclusive``).
LOCK = ".ihac.lock"


def remove_stale_temps(run_dir: Path) -> int:
    """Delete the temp files a killed writer of this run left: ``.<record>.<8 random>.tmp``
    (mkstemp's names) beside one of the run's own records, and nothing else, so a file of the
    user's is never touched. Call it holding the run's lock: then no writer is alive."""
    removed = 0
    for record in RECORDS:
        target = Path(run_dir) / record
        if not target.parent.is_dir() or target.parent.is_symlink():
            continue
        pattern = re.compile(rf"\.{re.escape(target.name)}\.[a-z0-9_]{{8}}\.tmp")
        for path in target.parent.iterdir():
            if pattern.fullmatch(path.name) and path.is_file() and not path.is_symlink():
                path.unlink(missing_ok=True)
                removed += 1
    return removed


@contextmanager
def exclusive(run_dir: Path) -> Iterator[None]:
    """One writer per run directory: an OS lock (flock) on ``RUN/.ihac.lock``, held while the
    block runs and released by the OS when the process ends, however it ends."""
    path = Path(run_dir) / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise UserError(f"cannot lock {run_dir}: {exc.strerror}; check the directory's permissions") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise UserError(f"{run_dir} is in use by another ihac process (pid {holder}); wait for it to end "
                        "(or stop it) before training or resuming this run") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def atomic_write_json(path: Path, obj: Any) -> None:
    """``obj`` as strict JSON: a NaN or an infinity is written as null ("not available"; the
    readers take null and the NaN of older records alike)."""
    atomic_write_bytes(path, (strict_json(obj, indent=2, sort_keys=True) + "\n").encode())


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every NaN or infinite number (numpy and torch scalars too) replaced by None,
    through dicts, lists and tuples."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        try:
            obj = obj.item()
        except (TypeError, ValueError, RuntimeError):  # an array of several numbers: JSON refuses it below
            return obj
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def strict_json(obj: Any, **kwargs: Any) -> str:
    """JSON that every parser reads: NaN and infinities become null (``json.dumps`` would
    write ``NaN``, which is not JSON)."""
    return json.dumps(finite_or_none(obj), allow_nan=False, default=_json_default, **kwargs)


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def atomic_write_csv(path: Path, rows: list[dict[str, Any]], columns: list[str]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _fmt(row.get(k)) for k in columns})
    atomic_write_bytes(path, buf.getvalue().encode())


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return "" if value is None else value


def read_csv(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def atomic_torch_save(path: Path, obj: Any) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


#: The packages a run's numbers depend on: ihac, torch and numpy, and every env family's
#: upstream (MiniGrid; NetHack: nle and minihack; Crafter).
VERSIONED = ("ihac-cli", "torch", "numpy", "gymnasium", "minigrid", "nle", "minihack", "crafter")
#: The instruction-set extensions that change which kernels torch and MKL run (and so the
#: last bits of a float result): recorded when the CPU has them.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw", "avx512vl", "avx512_vnni",
             "avx512_bf16", "avx_vnni", "amx_tile", "amx_bf16", "amx_int8", "asimd", "sve", "sve2")
#: Environment variables that pin the numeric path or the threads (recorded when set).
NUMERIC_ENV = ("MKL_CBWR", "ATEN_CPU_CAPABILITY", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def cpu_info(cpuinfo: str | None = None) -> dict[str, Any]:
    """The CPU's model name (/proc/cpuinfo, else ``platform.processor()``), the ``ISA_FLAGS``
    it has, and a short hash of all its flags (two CPUs of one model name can still differ)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text(errors="replace")
        except OSError:
            cpuinfo = ""
    model, flags = None, None
    for line in cpuinfo.splitlines():
        key, _, value = (part.strip() for part in line.partition(":"))
        if model is None and key in ("model name", "cpu model", "Model") and value:
            model = value
        elif flags is None and key in ("flags", "Features"):
            flags = set(value.split())
    import hashlib

    return {"cpu_model": model or platform.processor() or platform.machine() or "unknown",
            "isa_flags": [f for f in ISA_FLAGS if f in (flags or ())],
            "cpu_flags_sha256": hashlib.sha256(" ".join(sorted(flags)).encode()).hexdigest()[:12] if flags else None}


def torch_cpu_info() -> dict[str, Any]:
    """What torch computes with on this CPU: the kernels' capability (AVX2, AVX512, ...), the
    BLAS and LAPACK it was built with, MKL/oneDNN, and its thread counts."""
    import re

    shown = torch.__config__.show()

    def built(key: str) -> str | None:
        found = re.search(rf"{key}=([^,\s]+)", shown)
        return found.group(1) if found else None

    capability = getattr(torch.backends.cpu, "get_cpu_capability", None)
    return {"cpu_capability": capability() if capability else None, "blas": built("BLAS_INFO"),
            "lapack": built("LAPACK_INFO"), "mkl": torch.backends.mkl.is_available(),
            "mkldnn": torch.backends.mkldnn.is_available(), "num_threads": torch.get_num_threads(),
            "num_interop_threads": torch.get_num_interop_threads()}


def host_info() -> dict[str, Any]:
    """config.json's ``host``: the machine a run was created on, as far as it can change numbers."""
    return {"platform": platform.platform(), "cpus": os.cpu_count(), **cpu_info(), "torch": torch_cpu_info(),
            "env": {k: os.environ[k] for k in NUMERIC_ENV if k in os.environ}}


def cpu_kind(host: Any) -> str:
    """A run's CPU as ``ihac report`` groups it: model name and torch's kernel capability
    ("unknown" for a record made before ihac kept them)."""
    if not isinstance(host, dict) or not host.get("cpu_model"):
        return "unknown"
    capability = (host.get("torch") or {}).get("cpu_capability") if isinstance(host.get("torch"), dict) else None
    return f"{host['cpu_model']} ({capability})" if capability else str(host["cpu_model"])


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in VERSIONED:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def git_commit() -> dict[str, Any]:
    """The commit of the ihac source tree that runs, and whether it had local changes."""
    src = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return {"commit": None, "dirty": None}
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=src,
                               capture_output=True, text=True, timeout=5)
        return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def default_run_name(cfg: TrainConfig) -> str:
    return f"{cfg.env}-{cfg.method}-seed{cfg.seed}"


def check_run_name(runs_dir: Path, name: str, fix: str = "give a short name relative to it (e.g. "
                   "TwoDoorKey-ihac-seed0), and --runs-dir for another place") -> Path:
    """``runs_dir / name`` for a name that stays inside ``runs_dir`` (``a/b`` does); a name
    that is absolute, climbs out with ``..``, names ``runs_dir`` itself or cannot be a file
    name is one line naming the fix."""
    parts = Path(name).parts
    why = ("is absolute" if Path(name).is_absolute() else "climbs out with '..'" if ".." in parts
           else "names that directory itself" if not parts else "holds a NUL byte" if "\0" in name
           else "has a part longer than 255 bytes" if any(len(os.fsencode(p)) > 255 for p in parts) else "")
    if why:
        raise UserError(f"run name {name[:80]!r} {why}; a run directory goes inside {runs_dir}: {fix}")
    return Path(runs_dir) / name


def create_run_dir(runs_dir: Path, name: str, cfg: TrainConfig) -> Path:
    """Make a new run directory and write its config; never touches an existing one."""
    run_dir = check_run_name(runs_dir, name)
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"{run_dir} exists and is not a directory; choose another --run-name")
    if run_dir.exists():
        raise UserError(f"run directory {run_dir} already exists; continue it with --resume {run_dir} "
                        "or choose another --run-name")
    try:
        run_dir.mkdir(parents=True)
    except OSError as exc:
        raise UserError(f"cannot create run directory {run_dir}: {exc.strerror}; "
                        f"{write_advice(exc, run_dir.parent)}, or choose another --runs-dir") from None
    atomic_write_json(run_dir / CONFIG, {
        "config": cfg.to_dict(),
        "versions": versions(),
        "git": git_commit(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": host_info(),
        "inputs": recorded_inputs(cfg),
    })
    return run_dir


def _sha256(data: bytes) -> str:
    import hashlib

    return hashlib.sha256(data).hexdigest()


def recorded_inputs(cfg: TrainConfig) -> dict[str, Any]:
    """The files a run reads besides its config, each by content hash: the answer set of
    ``--llm answers:FILE`` (``llm_answers``: its answers' sha256, which names the set's
    content whatever its path or compression, and its file's) and the task's prompt template
    where the teacher is an LLM asked with IHAC's prompt (``prompt_template``). Reports group
    runs of one set by ``inputs.llm_answers.sha256``; ``--resume`` refuses a changed input."""
    out: dict[str, Any] = {}
    sw = cfg.switches
    if not sw.llm or cfg.llm_backend == ORACLE:
        return out
    if cfg.llm_backend.startswith("answers:"):
        from .llm.answers import load_set, resolve_set

        out["llm_answers"] = load_set(resolve_set(cfg.llm_backend[len("answers:"):])).record()
    from .llm import prompts

    if sw.prompt == prompts.DEFAULT_STYLE:  # the baseline prompt reads no file
        from .envs import get_task

        template = prompts.PROMPTS_DIR.joinpath(f"{get_task(cfg.env).name}.toml")
        try:
            out["prompt_template"] = {"path": str(template), "sha256": _sha256(template.read_bytes())}
        except OSError:
            pass  # the run fails on it with its own error
    return out


def check_inputs(run_dir: Path, cfg: TrainConfig) -> None:
    """Refuse to resume a run whose inputs changed since it started (one line naming the
    file and the fix); a run recorded before inputs were (ihac 0.4.2 and older) is not checked."""
    try:
        recorded = json.loads((Path(run_dir) / CONFIG).read_text()).get("inputs")
    except (OSError, ValueError, AttributeError):
        return  # load_run_config has refused a corrupt config.json already
    if not isinstance(recorded, dict):
        return
    now = recorded_inputs(cfg)
    names = {"llm_answers": "the answer set", "prompt_template": "the prompt template"}
    for name, before in recorded.items():
        after = now.get(name) or {}
        if not isinstance(before, dict) or before.get("sha256") == after.get("sha256"):
            continue
        path = after.get("path") or before.get("path")
        raise UserError(f"{names.get(name, name)} {path} changed since {run_dir} started (sha256 "
                        f"{str(before.get('sha256'))[:12]}, now {str(after.get('sha256') or 'missing')[:12]}); put the original "
                        f"back to resume it, or start a new run with the new one")


#: How a run's network computes (config.json's "computation"): "plain", one network's own
#: products (``ihac train``), or "stacked-acting", ``--batch-seeds``' stacked action products,
#: which round in another order. A run goes on as it began, so that its resume is exact.
STACKED = "stacked-acting"
COMPUTATIONS = ("plain", STACKED)
#: Computations of earlier versions, gone since: a run begun with one cannot go on exactly.
RETIRED_COMPUTATIONS = {"stacked": "ihac 0.5.0's batched PPO minibatch steps (--batch-seeds before 0.5.1)"}


def computation(run_dir: Path) -> str:
    """The run's computation; "plain" where config.json names none (every run before
    ``--batch-seeds``). Another value is refused: resuming with a guessed one would round
    differently from how the run began."""
    path = Path(run_dir) / CONFIG
    try:
        kind = json.loads(path.read_text()).get("computation", "plain")
    except (OSError, ValueError, AttributeError):
        raise UserError(f"{path} cannot be read as a run's config; restore it from a copy") from None
    if isinstance(kind, str) and kind in RETIRED_COMPUTATIONS:
        raise UserError(f"{run_dir} began with {RETIRED_COMPUTATIONS[kind]}, which this version no longer has, so it "
                        "cannot go on exactly here; finish it with ihac 0.5.0, or delete the run directory and train it afresh")
    if kind not in COMPUTATIONS:
        raise UserError(f"{path} names the computation {kind!r}, not one of {', '.join(COMPUTATIONS)}; restore the "
                        "file from a copy (a run goes on as it began)")
    return kind


def set_computation(run_dir: Path, kind: str) -> None:
    """Record the computation of a run that has not trained yet."""
    path = Path(run_dir) / CONFIG
    data = json.loads(path.read_text())
    if data.get("computation", "plain") != kind:
        atomic_write_json(path, {**data, "computation": kind})


def load_run_config(run_dir: Path) -> TrainConfig:
    """The config a run directory was created with; clear errors for anything else."""
    run_dir = Path(run_dir)
    path = run_dir / CONFIG
    if not run_dir.is_dir():
        raise UserError(f"{run_dir} is not a directory; pass a run directory made by 'ihac train'")
    if not path.exists():
        raise UserError(f"{run_dir} is not a run directory (no {CONFIG}); pass a directory made by 'ihac train'")
    try:
        data = json.loads(path.read_text())
        # A record from an older version: added fields at the values that reproduce it.
        return TrainConfig.from_dict(with_added_fields(data["config"])).validate()
    except (ValueError, KeyError, TypeError, AttributeError) as exc:  # not JSON, not UTF-8, not a config
        raise UserError(f"{path} is corrupt ({exc.__class__.__name__}); the run cannot be used") from None
