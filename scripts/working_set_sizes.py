"""How many of a run's first-layer input columns an update's working set holds at its last checkpoint:

    python scripts/working_set_sizes.py runs/sweeps/table1-oracle [--json OUT]

A PPO or eq.-1 update steps only the first layers' columns in its rollout or with a non-zero
Adam moment (``ihac_cli/algos/working_set.py``). For every run directory under the given ones
with a ``checkpoints/latest.pt``: its iteration, the inputs, and the columns with a non-zero moment in the actor's and the critic's
first layer and in either, the set's floor for the next update (the next rollout's columns
join it). A checkpoint also pickles the run's envs; here it is read as data: tensors and plain
containers as ``torch.load(weights_only=True)`` allows them, and anything else (the envs) as an
empty placeholder, so nothing in the file is run and any run directory can be read.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import types
from pathlib import Path

import torch
from torch._weights_only_unpickler import _get_allowed_globals

from ihac_cli.algos.working_set import moment_columns


class _Opaque:
    """What a checkpoint pickles beyond tensors and plain containers: built from nothing, its
    state dropped."""

    def __new__(cls, *args, **kwargs):
        return object.__new__(cls)

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __call__(self, *args, **kwargs) -> _Opaque:  # a placeholder called as a function
        return _Opaque()

    def __setstate__(self, state) -> None:
        pass

    def __setitem__(self, key, value) -> None:
        pass

    def append(self, value) -> None:
        pass

    def extend(self, values) -> None:
        pass


class _DataUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        allowed = _get_allowed_globals().get(f"{module}.{name}")
        return allowed if allowed is not None else type(name, (_Opaque,), {})


_AS_DATA = types.SimpleNamespace(__name__="as_data", Unpickler=_DataUnpickler,
                                 load=lambda f, **kw: _DataUnpickler(f, **kw).load())


def _sizes(run: Path) -> dict | None:
    path = run / "checkpoints" / "latest.pt"
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False, pickle_module=_AS_DATA)
        state, net = ckpt["algo"]["optimizer"], ckpt["algo"]["net"]
    except Exception as exc:  # noqa: BLE001 - a damaged checkpoint is named, not a traceback
        sys.exit(f"{path}: not a readable ihac checkpoint ({type(exc).__name__}: {exc}); leave it out")
    order = list(net)  # the optimizer numbers parameters in the network's order
    out = {"iteration": ckpt.get("progress", {}).get("iteration"), "inputs": net["actor.0.weight"].shape[1]}
    either = None
    for layer in ("actor.0.weight", "critic.0.weight"):
        moments = state["state"].get(order.index(layer))
        if moments is None:
            out[layer] = 0
            continue
        touched = moment_columns(moments)
        out[layer] = int(touched.sum())
        either = touched if either is None else either | touched
    out["either"] = 0 if either is None else int(either.sum())
    out["share"] = round(out["either"] / out["inputs"], 3)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="run directories, or directories holding them")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    rows: dict[str, dict] = {}
    for root in args.dirs:
        if not root.is_dir():
            sys.exit(f"{root} is not a directory")
        for ckpt in sorted(root.glob("**/checkpoints/latest.pt")):
            run = ckpt.parent.parent
            rows[str(run)] = _sizes(run)
    if not rows:
        sys.exit(f"no checkpoints/latest.pt under {', '.join(map(str, args.dirs))}")
    for run, r in rows.items():
        print(f"{run}: iteration {r['iteration']}, {r['either']:,} of {r['inputs']:,} columns ({r['share']:.0%}); "
              f"actor {r['actor.0.weight']:,}, critic {r['critic.0.weight']:,}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
