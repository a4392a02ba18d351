"""Errors caused by the user's input: the CLI prints them as one line and exits with code 2."""


class UserError(Exception):
    """A mistake the user can fix; the message names the problem and the fix."""
