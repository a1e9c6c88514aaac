"""Errors the `pour` command reports as one line (exit code 2 = bad input, 1 = operation failed)."""


class BadInput(ValueError):
    """The user asked for something that cannot be done as given: exit code 2."""
