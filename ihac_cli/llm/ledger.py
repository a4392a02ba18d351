"""The token ledger: what every iteration of a run asked of the LLM and what it cost.

Every teacher query is one of: a request sent to a backend, a cache hit (the prompt cache or
an answer set), or a miss (a prompt the answer set lacks, answered by ``--llm-on-miss
uniform``: no model answered). A miss that ``ask:<backend>`` sends on is that backend's
request (or cache hit). Records written before misses were counted (ihac 0.4.2 and older)
lack ``misses``: ``LedgerRow.from_dict`` reads them as 0.
"""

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
    misses: int = 0  # queries an answer set lacked, answered uniformly by its miss policy (no model)

    @classmethod
    def from_dict(cls, data: dict) -> LedgerRow:
        """A row from a record (a checkpoint, result.json); fields it lacks (an older ihac) are 0."""
        return cls(**{f.name: data[f.name] for f in fields(cls) if data.get(f.name) is not None})

    @property
    def billed_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens

    def add(self, other: LedgerRow) -> None:
        for name in _FIELDS:
            setattr(self, name, getattr(self, name) + getattr(other, name))


_FIELDS = tuple(f.name for f in fields(LedgerRow))
COLUMNS = [*_FIELDS, "billed_tokens"]


@dataclass
class Ledger:
    current: LedgerRow = field(default_factory=LedgerRow)
    total: LedgerRow = field(default_factory=LedgerRow)

    def record(self, *, sent: bool, prompt_tokens: int, completion_tokens: int, seconds: float = 0.0) -> None:
        # Called for every teacher query (a cache hit included): plain increments, no row built.
        row = self.current
        row.seconds += seconds
        row.requested_tokens += prompt_tokens + completion_tokens
        if sent:
            row.requests += 1
            row.prompt_tokens += prompt_tokens
            row.completion_tokens += completion_tokens
        else:
            row.cache_hits += 1

    def miss(self) -> None:
        self.current.misses += 1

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
