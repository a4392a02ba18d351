"""Errors caused by the user's input: the CLI prints them as one line and exits with code 2."""

from collections.abc import Iterator
from contextlib import contextmanager


class UserError(Exception):
    """A mistake the user can fix; the message names the problem and the fix."""


class EnvFailure(UserError):
    """An environment raised (a game process died, a world failed to generate). Not the
    user's mistake, but nothing written is lost, so it ends as one line like a UserError;
    the trainer adds how to resume."""


@contextmanager
def env_calls() -> Iterator[None]:
    """Turn an exception from an environment's reset/step into one ``EnvFailure`` line
    (errors that already are one line pass through)."""
    try:
        yield
    except UserError:
        raise
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise EnvFailure(f"the environment failed ({exc.__class__.__name__}: {first})") from exc
