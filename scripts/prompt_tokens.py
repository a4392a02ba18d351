"""Count the tokens of each task's shared prompt prefix and option labels for a local model,
into ``ihac_cli/data/prompt-tokens.csv``: what ``ihac report``'s token accounting needs to
derive the call counts of records made before the ledger counted calls.

A score-mode query asks one scoring prompt per option offered; old ledgers hold only the
tokens and the queries. IHAC's prompt and the baselines' share their state-specific part
(Trans's text and the option list) and differ in the shared prefix alone, so for one task
and teacher (mean tokens per query, IHAC − baseline) / (prefix tokens, IHAC − baseline) is
the mean number of options a query scored; that needs the prefixes' token counts, here.

    python scripts/prompt_tokens.py [--model PATH] [--out ihac_cli/data/prompt-tokens.csv]
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

from ihac_cli.envs import get_task, task_names
from ihac_cli.llm.local import LocalBackend
from ihac_cli.llm.prompts import STYLES, load_template

OUT = Path(__file__).resolve().parents[1] / "ihac_cli" / "data" / "prompt-tokens.csv"


def rows(model: str | None) -> list[dict[str, object]]:
    backend = LocalBackend(model)
    out = []
    for name in task_names():
        task = get_task(name)
        labels = task.all_labels
        label_tokens = (sum(backend.count_tokens(" " + label) for label in labels) / len(labels)) if labels else ""
        for style in STYLES:
            prefix = load_template(task.name, style=style).prefix
            head, _ = backend.prompt_ids(prefix, "")
            out.append({"model": f"{backend.kind}:{backend.model}", "task": task.name, "style": style,
                        "prefix_tokens": len(head),
                        "label_tokens": f"{label_tokens:.3f}" if label_tokens != "" else ""})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="a local HF model directory or .gguf (default: the embedded one)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    table = rows(args.model)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(table[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(table)
    args.out.write_text(buf.getvalue())
    print(f"wrote {len(table)} rows to {args.out}")


if __name__ == "__main__":
    main()
