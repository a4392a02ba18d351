"""The token ledger: what every iteration of a run asked of the LLM and what it cost.

Every teacher query is one of: a request sent to a backend, a cache hit (the prompt cache or
an answer set), or a miss (a prompt the answer set lacks, answered by ``--llm-on-miss
uniform``: no model answered). A miss that ``ask:<backend>`` sends on is that backend's
request (or cache hit). Records written before misses were counted (ihac 0.4.2 and older)
lack ``misses``: ``LedgerRow.from_dict`` reads them as 0.

What a bill needs is counted per query beside the tokens: the queries themselves (one per
state the teacher is asked about, whatever its mode), the calls a server would see for them
(``score``: one scoring prompt per option offered; ``sample``: one per answer; ``choice``:
one), by call pattern (``score_*``, ``sample_*``, ``generate_*``), and the completion side:
generated tokens (``requested_completion_tokens``) and the scored continuations (the options'
own tokens, ``scored_tokens``, which a server bills inside the prompt). Like
``requested_tokens`` these count every answered query as if there were no cache (a miss:
no calls, no tokens); ``sent_calls`` are those actually sent. Records written before these
were counted lack them (read as 0, and ``ihac report`` derives what it can); a run resumed
from such a checkpoint counts them from the resume on, and ``legacy_entries`` says how many
ledger entries (requests, cache hits and misses) came before.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

#: The call patterns: score n options (n calls), sample k answers (k calls), generate one.
PATTERNS = ("score", "sample", "generate")
#: The columns that came with the call counts (records before them lack every one).
CALL_COUNTS = ("queries", "calls", "sent_calls", "score_queries", "score_calls", "sample_queries", "sample_calls",
               "generate_queries", "requested_completion_tokens", "scored_tokens")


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
    queries: int = 0  # states the teacher was asked about (the oracle's and missed ones too)
    calls: int = 0  # calls a server would see for the answered queries, as if there were no cache
    sent_calls: int = 0  # of those, the calls actually sent
    score_queries: int = 0  # queries asked by scoring each offered option ...
    score_calls: int = 0  # ... and the options scored (one call each)
    sample_queries: int = 0  # queries asked by sampling answers ...
    sample_calls: int = 0  # ... and the answers sampled (one call each)
    generate_queries: int = 0  # queries asked for one greedy answer (one call each)
    requested_completion_tokens: int = 0  # generated tokens, as if there were no cache
    scored_tokens: int = 0  # the scored options' own tokens (in prompt tokens as billed), as if there were no cache
    legacy_entries: int = 0  # entries recorded before the call counts were (a resumed older run)

    @classmethod
    def from_dict(cls, data: dict) -> LedgerRow:
        """A row from a record (a checkpoint, result.json); fields it lacks (an older ihac) are 0.
        A record without the call counts keeps its entries in ``legacy_entries``: a run
        resumed from it counts calls only from then on."""
        row = cls(**{f.name: data[f.name] for f in fields(cls) if data.get(f.name) is not None})
        if "calls" not in data:
            row.legacy_entries = row.requests + row.cache_hits + row.misses
        return row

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

    def query(self, pattern: str = "") -> None:
        """One state asked about; ``pattern`` (``PATTERNS``) is how, '' for the oracle."""
        row = self.current
        row.queries += 1
        if pattern:
            setattr(row, f"{pattern}_queries", getattr(row, f"{pattern}_queries") + 1)

    def record(self, *, sent: bool, prompt_tokens: int, completion_tokens: int, seconds: float = 0.0,
               pattern: str = "", calls: int = 0, scored_tokens: int = 0) -> None:
        # Called for every answer (a cache hit included): plain increments, no row built. An
        # answer stands for ``calls`` server calls of ``pattern`` (a score answer: one per option).
        row = self.current
        row.seconds += seconds
        row.requested_tokens += prompt_tokens + completion_tokens
        row.requested_completion_tokens += completion_tokens
        row.scored_tokens += scored_tokens
        row.calls += calls
        if pattern in ("score", "sample"):
            setattr(row, f"{pattern}_calls", getattr(row, f"{pattern}_calls") + calls)
        if sent:
            row.requests += 1
            row.prompt_tokens += prompt_tokens
            row.completion_tokens += completion_tokens
            row.sent_calls += calls
        else:
            row.cache_hits += 1

    def miss(self) -> None:
        self.current.misses += 1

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
