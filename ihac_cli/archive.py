"""Runs -> their small records (config.json, eval.csv, result.json, and each sweep's
sweep.json), the part of a run worth committing under ``results/<study>/``: ``ihac report``
regenerates the tables and figures from them. No checkpoints, no metrics.csv."""

from __future__ import annotations

from pathlib import Path

from . import rundir
from .errors import UserError

RECORDS = (rundir.CONFIG, rundir.EVAL, rundir.RESULT)


def archive(runs_dir: Path, out_dir: Path) -> tuple[list[Path], list[Path]]:
    """Copy the records of every finished run under ``runs_dir`` to the same relative place
    under ``out_dir``. A study may grow: records already there are kept when identical, and a
    different one is refused (never overwritten). Returns (runs archived, runs in progress)."""
    runs_dir, out_dir = Path(runs_dir), Path(out_dir)
    if not runs_dir.is_dir():
        raise UserError(f"{runs_dir} is not a directory; pass a directory of runs made by 'ihac train'")
    copied, in_progress = [], []
    for config in sorted(runs_dir.rglob(rundir.CONFIG)):
        run = config.parent
        if out_dir.resolve() in run.resolve().parents:
            continue  # an archive inside the runs directory is not a run
        if not (run / rundir.RESULT).exists():
            in_progress.append(run)
            continue
        dest = out_dir / run.relative_to(runs_dir)
        files = [(run / name, dest / name) for name in RECORDS]
        sweep = run.parent / "sweep.json"
        if sweep.exists():  # also when runs_dir is the sweep itself: the grid comes along
            files.append((sweep, dest.parent / "sweep.json"))
        for src, dst in files:
            data = src.read_bytes()
            if dst.exists() and dst.read_bytes() != data:
                if dst.name == "sweep.json":  # a sweep that grew lists more runs: take the larger grid
                    if len(data) >= len(dst.read_bytes()):
                        rundir.atomic_write_bytes(dst, data)
                    continue
                raise UserError(f"{dst} already holds a different record; archive into another --out "
                                "(an archived record is never overwritten)")
            if not dst.exists():
                rundir.atomic_write_bytes(dst, data)
        copied.append(run)
    return copied, in_progress
