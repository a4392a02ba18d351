"""The token ledger: what every iteration of a run asked of the LLM and what it cost."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields


@dataclass
class LedgerRow:
    requests: int = 0  # requests actually sent to the backend
    cache_hits: int = 0  # answers served from the cache (free)
    prompt_tokens: int = 0  # billed: only for requests sent
    completion_tokens: int = 0
    requested_tokens: int = 0  # prompt + completion as if there were no cache
    parse_failures: int = 0  # answers (newly received) that named no offered option
    seconds: float = 0.0

    @property
    def billed_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens

    def add(self, other: LedgerRow) -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


COLUMNS = [f.name for f in fields(LedgerRow)] + ["billed_tokens"]


@dataclass
class Ledger:
    current: LedgerRow = field(default_factory=LedgerRow)
    total: LedgerRow = field(default_factory=LedgerRow)

    def record(self, *, sent: bool, prompt_tokens: int, completion_tokens: int, seconds: float = 0.0) -> None:
        row = LedgerRow(requests=int(sent), cache_hits=int(not sent), seconds=seconds,
                        requested_tokens=prompt_tokens + completion_tokens)
        if sent:
            row.prompt_tokens, row.completion_tokens = prompt_tokens, completion_tokens
        self.current.add(row)

    def parse_failure(self) -> None:
        self.current.parse_failures += 1

    def close_iteration(self) -> dict[str, float]:
        """The row for the iteration that just ended; counting starts afresh."""
        row, self.current = self.current, LedgerRow()
        self.total.add(row)
        return {**asdict(row), "billed_tokens": row.billed_tokens}

    def totals(self) -> dict[str, float]:
        total = LedgerRow()
        total.add(self.total)
        total.add(self.current)
        return {**asdict(total), "billed_tokens": total.billed_tokens}
