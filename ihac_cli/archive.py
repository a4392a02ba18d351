"""Runs -> their small records (config.json, eval.csv, result.json, and each sweep's
sweep.json), the part of a run worth committing under ``results/<study>/``: ``ihac report``
regenerates the tables and figures from them. No checkpoints, no metrics.csv.

Only what lies inside the directory named is archived: symbolic links there (to a record or
to a directory) are not followed but reported, every record is checked to parse before it is
copied, and nothing is written through a symbolic link inside ``--out``. Every check runs
before the first write, so a refused archive leaves ``--out`` as it was."""

from __future__ import annotations

import csv
import io
import json
import os
import stat
from pathlib import Path

from . import rundir
from .errors import UserError

RECORDS = (rundir.CONFIG, rundir.EVAL, rundir.RESULT)
SWEEP = "sweep.json"


def _problem(path: Path) -> str:
    """Why ``path`` cannot be archived as a record ('' when it can): a link, not a plain file,
    or contents that do not parse."""
    try:
        mode = os.lstat(path).st_mode
    except OSError as exc:
        return f"{path.name} cannot be read ({exc.strerror or exc})"
    if stat.S_ISLNK(mode):
        return f"{path.name} is a symbolic link (to {os.readlink(path)}); only files inside the runs directory are archived"
    if not stat.S_ISREG(mode):
        return f"{path.name} is not a regular file"
    try:
        text = path.read_bytes().decode()
        if path.suffix == ".json":
            if not isinstance(json.loads(text), dict):
                return f"{path.name} is not a JSON object"
        else:
            header = next(csv.reader(io.StringIO(text)), [])
            missing = [c for c in ("iteration", "env_steps", "success_rate") if c not in header]
            if missing:
                return f"{path.name} is not an evaluation log (no {', '.join(missing)} column)"
            list(csv.reader(io.StringIO(text)))
    except (OSError, UnicodeDecodeError, ValueError, csv.Error) as exc:
        return f"{path.name} does not parse ({exc.__class__.__name__})"
    return ""


def _link_below(out_dir: Path, dst: Path) -> Path | None:
    """The first path from below ``out_dir`` down to ``dst`` that is a symbolic link (None if none)."""
    for part in [*reversed(dst.relative_to(out_dir).parents[:-1]), dst.relative_to(out_dir)]:
        if (out_dir / part).is_symlink():
            return out_dir / part
    return None


def archive(runs_dir: Path, out_dir: Path) -> tuple[list[Path], list[Path], list[tuple[Path, str]]]:
    """Copy the records of every finished run under ``runs_dir`` to the same relative place
    under ``out_dir``. A study may grow: records already there are kept when identical, and a
    different one is refused (never overwritten). Returns (runs archived, runs in progress,
    (path, why) of what was not archived: symbolic links, records that do not parse)."""
    runs_dir, out_dir = Path(runs_dir), Path(out_dir)
    if not runs_dir.is_dir():
        raise UserError(f"{runs_dir} is not a directory; pass a directory of runs made by 'ihac train'")
    out_real = out_dir.resolve()
    if out_real == runs_dir.resolve():
        raise UserError(f"--out {out_dir} is {runs_dir} itself; archive into another directory (e.g. results/<study>)")
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir} exists and is not a directory; pass a directory for the records")
    runs, in_progress, skipped = [], [], []
    for top, dirs, files in os.walk(runs_dir):  # never into a linked directory
        here = Path(top)
        for name in sorted(dirs):
            if (here / name).is_symlink():
                skipped.append((here / name, f"a symbolic link to a directory (to {os.readlink(here / name)}); "
                                             "not followed"))
        dirs[:] = sorted(d for d in dirs if not (here / d).is_symlink() and (here / d).resolve() != out_real)
        if rundir.CONFIG in files or (here / rundir.CONFIG).is_symlink():
            runs.append(here)
    copies: list[tuple[Path, bytes]] = []
    copied = []
    for run in runs:
        if not (run / rundir.RESULT).exists() and not (run / rundir.RESULT).is_symlink():
            in_progress.append(run)
            continue
        dest = out_dir / run.relative_to(runs_dir)
        files = [(run / name, dest / name) for name in RECORDS]
        # The grid comes along (also when runs_dir is the sweep itself), never from above runs_dir.
        if run != runs_dir and ((run.parent / SWEEP).exists() or (run.parent / SWEEP).is_symlink()):
            files.append((run.parent / SWEEP, dest.parent / SWEEP))
        why = next((p for p in (_problem(src) for src, _ in files) if p), "")
        if why:
            skipped.append((run, why))
            continue
        copies += [(dst, src.read_bytes()) for src, dst in files]
        copied.append(run)
    plan = []
    for dst, data in dict(copies).items():  # a sweep.json once, though each of its runs lists it
        link = _link_below(out_dir, dst)
        if link is not None:
            raise UserError(f"{link} is a symbolic link inside --out {out_dir}; archive never writes through one: "
                            "remove it or archive into another --out")
        if dst.exists():
            old = dst.read_bytes()
            if old == data:
                continue
            if dst.name == SWEEP:  # a sweep that grew lists more runs: take the larger grid
                if len(data) >= len(old):
                    plan.append((dst, data))
                continue
            raise UserError(f"{dst} already holds a different record; archive into another --out "
                            "(an archived record is never overwritten)")
        plan.append((dst, data))
    for dst, data in plan:
        rundir.atomic_write_bytes(dst, data)
    return copied, in_progress, skipped
