"""`pourcli.file_lock`: one holder at a time, between processes and within one; no heir by fork."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from pourcli import file_lock


def test_a_second_holder_is_refused_until_the_first_lets_go(tmp_path):
    path = tmp_path / ".lock"
    with file_lock.exclusive(path), pytest.raises(file_lock.Locked), file_lock.exclusive(path, wait=False):
        pass
    with file_lock.exclusive(path, wait=False):  # free again
        pass


def test_a_forked_child_does_not_keep_the_lock_of_a_parent_that_died(tmp_path):
    """Pool workers forked during a GSSP run kept its session locked after the run was killed."""
    path = tmp_path / ".lock"
    script = textwrap.dedent(f"""
        import os, sys, time
        from pathlib import Path
        from pourcli import file_lock
        with file_lock.exclusive(Path({str(path)!r})):
            child = os.fork()
            if child == 0:
                os.close(1), os.close(2)  # (so that the test does not wait for its output)
                time.sleep(30)  # a worker, busy
                os._exit(0)
            print(child, flush=True)
            os._exit(0)  # the parent dies holding the lock: no LOCK_UN
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    child = int(done.stdout.split()[0])
    try:
        time.sleep(0.1)
        with file_lock.exclusive(path, wait=False):  # the child holds no copy of it
            pass
    finally:
        os.kill(child, signal.SIGKILL)
