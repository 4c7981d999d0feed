"""Errors the command line reports as a one-line message (exit status 2)."""


class UsageError(ValueError):
    """A flag or argument combination that cannot work; the message says how to fix it."""
