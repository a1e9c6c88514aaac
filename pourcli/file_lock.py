"""An exclusive lock on a file, between processes: one GSSP run per session, one rewrite of a rig file.

`flock` locks belong to the open file, so a lock taken twice in one process conflicts too, and it
is released when the last descriptor of it closes. A forked child (a pour pool's worker) would
hold a copy and keep the lock past its parent's death: the copies are closed in every child
(closing a copy leaves the parent's lock as it is), and the holder releases explicitly (`LOCK_UN`).
The lock file is opened read-only (a lock needs no more), so anyone who may read it may lock it.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

_held: set[int] = set()  # the descriptors of the locks this process holds


class Locked(Exception):
    """Another process holds the lock."""


@contextmanager
def exclusive(path: Path, *, wait: bool = True) -> Iterator[None]:
    """Hold an exclusive lock on `path` (created if missing) while inside. Without `wait`, Locked
    when another holder has it. OSError when the lock file can be neither opened nor created."""
    fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise Locked(str(path)) from None
        _held.add(fd)
        try:
            yield
        finally:
            _held.discard(fd)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _close_copies_in_child() -> None:
    for fd in _held:
        with suppress(OSError):
            os.close(fd)
    _held.clear()


os.register_at_fork(after_in_child=_close_copies_in_child)
