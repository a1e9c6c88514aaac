"""An exclusive lock on a file, between processes: one GSSP run per session, one rewrite of a rig file.

`flock` locks belong to the open file, so a lock taken twice in one process conflicts too, and it
is released when the holder dies. Forked workers inherit the open file: the lock is released
explicitly (`LOCK_UN`), never left to the close, which a worker still holding it would outlive.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class Locked(Exception):
    """Another process holds the lock."""


@contextmanager
def exclusive(path: Path, *, wait: bool = True) -> Iterator[None]:
    """Hold an exclusive lock on `path` (created if missing) while inside. Without `wait`, Locked
    when another holder has it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise Locked(str(path)) from None
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
