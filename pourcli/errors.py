"""Errors the `pour` command reports as one line (exit code 2 = bad input, 1 = operation failed)."""


class BadInput(ValueError):
    """The user asked for something that cannot be done as given: exit code 2."""


class OperationFailed(RuntimeError):
    """Something that was asked for correctly could not be done (a disk, a device): exit code 1."""


class Interrupted(Exception):
    """Ctrl-C or SIGTERM stopped a command after it kept the work done so far.

    `str(e)` is the one line saying what was kept; `doc` is what `--json` prints (with
    `"status": "interrupted"`). The exit code is the signal's (130 or 143), see `pourcli.interrupts`.
    """

    def __init__(self, message: str, doc: dict | None = None) -> None:
        super().__init__(message)
        self.doc = dict(doc or {})


class RigFault(RuntimeError):
    """A device failed during operation (port gone, no reply, motor hardware error).

    `hint` tells the operator what to check.
    """

    def __init__(self, message: str, hint: str = "") -> None:
        super().__init__(message)
        self.hint = hint


class PourFailed(RuntimeError):
    """A pour that ended in a fault or ran out of time (exit code 1); its trial is kept and says why."""


class JobFailed(RuntimeError):
    """The job in the child process failed (exit code 1)."""
