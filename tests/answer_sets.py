"""Small teacher answer sets for the tests: entries taken from the shipped set, written with a
valid content hash (duplicates, foreign entries and other headers too, to test the checks)."""

import gzip
import hashlib
import json
from pathlib import Path

from ihac_cli.llm.answers import shipped_sets

MODEL = ("local", "SmolLM2-135M-Instruct.Q4_1")  # the shipped set's model
TINY = ["--env", "SDK", "--method", "ihac", "--seed", "1", "--iterations", "2", "--num-envs", "2", "--quiet",
        "--set", "trajectories_per_iteration=2", "--set", "eval_every=2", "--set", "eval_episodes=1",
        "--set", "final_eval_episodes=2", "--set", "pretrain_fraction=0.5"]


def dumps(obj):
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def shipped_entries():
    lines = gzip.decompress(shipped_sets()["smollm2-135m"].read_bytes()).decode().splitlines()
    return json.loads(lines[0]), [json.loads(line) for line in lines[1:]]


def write_set(path, items, gz=None, **header):
    """A set with a valid content hash (entries as given: duplicates and foreign ones too)."""
    lines = [dumps(e) for e in items]
    head = {"format": "ihac-answers", "version": 1, "backend": MODEL[0], "model": MODEL[1],
            "tasks": sorted({e["task"] for e in items}), "entries": len(lines),
            "sha256": hashlib.sha256("\n".join(lines).encode()).hexdigest(), "ihac": "test", **header}
    data = ("\n".join([dumps(head), *lines]) + "\n").encode()
    gz = str(path).endswith(".gz") if gz is None else gz
    Path(path).write_bytes(gzip.compress(data, mtime=0) if gz else data)
    return head


def sdk_entries(style="ihac"):
    """The shipped set's SimpleDoorKey answers for one prompt style."""
    _, entries = shipped_entries()
    return [e for e in entries if e["task"] == "SimpleDoorKey" and e["template"] == style]
