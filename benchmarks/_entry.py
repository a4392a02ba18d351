"""The benchmarks' entry point: a mistake in the input ends as one line on stderr, not a
traceback, as in the ``ihac`` commands.

It lives here, not in ``ihac_cli``: with ``--code`` a benchmark's workers import an older
checkout's package (0.4.2, say), which has no such helper."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterable
from pathlib import Path


def _is_user_error(exc: BaseException) -> bool:
    # By name: a worker may have imported another checkout's ihac_cli, whose class is another object.
    return any(cls.__name__ == "UserError" for cls in type(exc).__mro__)


def run(main: Callable[[], object]) -> None:
    """Run ``main``. An ihac ``UserError`` (an unknown --env, say), or a worker process that
    failed, prints ``error: ...`` as one line and exits with status 2."""
    try:
        main()
    except subprocess.CalledProcessError as exc:
        said = (exc.stderr or "").strip().splitlines() if isinstance(exc.stderr, str) else []
        why = said[-1].removeprefix("error: ") if said else f"exit status {exc.returncode}; its message is above"
        print(f"error: a worker process failed: {why}", file=sys.stderr)
        sys.exit(2)
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


def require_checkouts(codes: Iterable[str], example: str) -> None:
    """Exit with one line (status 2) unless every ``--code`` path is a checkout of ihac; before
    any worker starts, so a typo is not a failed worker per round."""
    for code in codes:
        if not (Path(code) / "ihac_cli").is_dir():
            print(f"error: --code {code} is not a checkout of ihac (no ihac_cli/ in it); pass one, e.g. a "
                  f"worktree: {example}", file=sys.stderr)
            sys.exit(2)
