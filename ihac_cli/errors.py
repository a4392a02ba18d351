"""Errors caused by the user's input: the CLI prints them as one line and exits with code 2."""

import errno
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


class Interrupted(BaseException):
    """SIGTERM (or SIGINT) arrived: raised from the signal handler so that the command ends as
    one line (a BaseException, like KeyboardInterrupt, so no ``except Exception`` swallows it).
    The exit status is 128 + the signal's number: 143 for SIGTERM, 130 for SIGINT."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def write_advice(exc: OSError, where: object) -> str:
    """What to do about a failed write into ``where``, by its errno: a full disk, a failing
    one, or a place that is not writable (a permission, a read-only mount) need different fixes."""
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{where} is not writable: check its permissions (or a read-only mount)"
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "free space"
    if exc.errno == errno.EIO:
        return "fix the disk"
    return "fix the cause"
