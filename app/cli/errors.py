"""The command line's one error: bad input, reported as one line on stderr with exit status 2."""

from __future__ import annotations


class UsageError(Exception):
    """Bad input: the message is the one line the user sees."""
