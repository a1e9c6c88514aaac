"""Errors the `pour` command reports as one line (exit code 2 = bad input, 1 = operation failed)."""


class BadInput(ValueError):
    """The user asked for something that cannot be done as given: exit code 2."""


class RigFault(RuntimeError):
    """A device failed during operation (port gone, no reply, motor hardware error).

    `hint` tells the operator what to check.
    """

    def __init__(self, message: str, hint: str = "") -> None:
        super().__init__(message)
        self.hint = hint


class JobFailed(RuntimeError):
    """The job in the child process failed (exit code 1)."""
