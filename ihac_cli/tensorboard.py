"""TensorBoard scalars for a run (``ihac train --tensorboard``), with CleanRL's names, under
``RUN_DIR/tensorboard``; the x-axis is env steps. The ``tensorboard`` package is an extra
(``pip install 'ihac-cli[tensorboard]'``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .errors import UserError

#: metrics.csv column -> TensorBoard tag.
METRIC_TAGS = {
    "mean_return": "charts/episodic_return", "mean_length": "charts/episodic_length",
    "success_rate": "charts/success_rate", "steps_per_second": "charts/SPS", "lambda": "charts/lambda",
    "distill_coef": "charts/distill_coef", "policy_loss": "losses/policy_loss", "value_loss": "losses/value_loss",
    "entropy": "losses/entropy", "approx_kl": "losses/approx_kl", "clip_fraction": "losses/clipfrac",
    "distill_loss": "losses/distill_loss", "il_policy_kl": "losses/il_policy_kl", "il_td_loss": "losses/il_td_loss",
    "anchor_kl": "losses/anchor_kl", "llm_requests": "llm/requests", "llm_cache_hits": "llm/cache_hits",
    "llm_billed_tokens": "llm/billed_tokens", "llm_requested_tokens": "llm/requested_tokens",
    "llm_parse_failures": "llm/parse_failures",
}
EVAL_TAGS = {"success_rate": "eval/success_rate", "avg_return": "eval/avg_return", "avg_steps": "eval/avg_steps"}


def require_tensorboard() -> None:
    """One clear line, before a run starts, where the extra is missing."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        raise UserError("--tensorboard needs the tensorboard package: pip install 'ihac-cli[tensorboard]'") from None


class Scalars:
    """A SummaryWriter that, on resume, drops the events written after the checkpoint (they
    are recomputed identically)."""

    def __init__(self, run_dir: Path, resume_step: int | None = None):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise UserError("--tensorboard needs the tensorboard package: pip install 'ihac-cli[tensorboard]'") from None
        self.writer = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=resume_step)

    def iteration(self, row: dict[str, Any]) -> None:
        self._write(row, METRIC_TAGS, int(row["env_steps"]))

    def evaluation(self, row: dict[str, Any]) -> None:
        self._write(row, EVAL_TAGS, int(row["env_steps"]))

    def _write(self, row: dict[str, Any], tags: dict[str, str], step: int) -> None:
        for column, tag in tags.items():
            value = row.get(column)
            if isinstance(value, (int, float)) and not math.isnan(value):
                self.writer.add_scalar(tag, value, step)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
