"""Run a pour job in a child process and stream its records to whoever watches (the dashboard).

The loop must never wait for the screen: rendering takes milliseconds and threads share one
interpreter lock, so the job runs in a process of its own ("spawn": torch and threads do not
mix with fork). It streams records through a bounded queue with non-blocking puts, so a slow
or absent reader drops frames and never stalls a tick. The reader drains the queue whenever it
likes (`LiveJob.drain`), sets the abort event (`LiveJob.abort`) and finally gets the job's
return value or its error.

A job function has the shape `fn(job, *, on_tick, abort) -> value` (the jobs are in `pourcli.jobs`);
`on_tick` takes any `LiveRecord` (`pourcli.stream`), so every pour is announced with a
`PourContext` and ends with its `PourResult`. A job started with `keys=True` also gets
`keys=` (a `KeyInbox`): the operator's key presses, forwarded by the dashboard (`LiveJob.send_key`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import time
from collections.abc import Callable
from contextlib import suppress
from typing import Any

from pourcli import interrupts
from pourcli.control import TickRecord
from pourcli.errors import BadInput, JobFailed
from pourcli.stream import JobFinished, LiveRecord

QUEUE_SIZE = 1024  # ~17 s of ticks: the reader may pause for that long before frames drop
KEY_QUEUE_SIZE = 256  # key presses waiting for the child; more than a person types between two ticks
_FINAL_PUT_TIMEOUT_S = 30.0


JobFunction = Callable[..., Any]  # fn(job, *, on_tick, abort) -> value
_REASON_BYTES = 120


class AbortRequest:
    """The child's `abort`: an event (`is_set`, as a `threading.Event`) and why it was set.

    A signal to the child is noted in plain attributes (`signalled`): its handler must not touch
    the shared event, whose lock the loop may be holding in `is_set` when the signal lands.
    """

    def __init__(self, event: Any, reason: Any) -> None:
        self._event, self._reason = event, reason
        self.signalled = ""  # the message of the signal that stopped the pour, if one did

    def is_set(self) -> bool:
        return bool(self.signalled) or self._event.is_set()

    @property
    def reason(self) -> str:
        """Why the pour was stopped ("" until `LiveJob.abort` or a signal said)."""
        return self.signalled or self._reason.value.decode(errors="replace")


class _Sender:
    """The child's `on_tick`: a non-blocking put for ticks, counting what it had to drop.

    Only ticks may be dropped (a screen frame less); a context, result or status record waits
    for room, briefly, since the screen would otherwise show the wrong pour.
    """

    def __init__(self, q: Any) -> None:
        self.q = q
        self.dropped = 0

    def __call__(self, record: LiveRecord) -> None:
        try:
            if isinstance(record, TickRecord):
                self.q.put_nowait(record)
            else:
                self.q.put(record, timeout=1.0)
        except queue.Full:
            self.dropped += 1


class KeyInbox:
    """The child's `keys()`: the key names forwarded since the last call, without waiting."""

    def __init__(self, q: Any) -> None:
        self.q = q

    def __call__(self) -> list[str]:
        out: list[str] = []
        while True:
            try:
                out.append(self.q.get_nowait())
            except queue.Empty:
                return out


def _child_main(fn: JobFunction, job: Any, q: Any, abort: Any, reason: Any, quiet: bool, keys: Any) -> None:
    """Entry point of the child process."""
    if quiet:  # the dashboard owns the terminal: a stray warning would tear the screen
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
    # Ctrl-C in the terminal reaches the whole process group, and so does the SIGHUP of a terminal
    # that closed: here each becomes an abort, so the loop brings the container upright and writes
    # the trial instead of dying mid-pour. (The parent's last resort after that is SIGKILL.)
    request = AbortRequest(abort, reason)

    def on_signal(signum: int, frame: object) -> None:
        if not request.signalled:  # (never the shared event: see AbortRequest)
            request.signalled = interrupts.MESSAGES[interrupts.name_of(signum)]

    for signum in (signal.SIGINT, *interrupts.TERMINATING):
        signal.signal(signum, on_signal)
    send = _Sender(q)
    extra = {} if keys is None else {"keys": KeyInbox(keys)}
    try:
        final = JobFinished(value=fn(job, on_tick=send, abort=request, **extra))
    except BadInput as e:
        final = JobFinished(error=str(e), bad_input=True)
    except Exception as e:  # reported to the parent as one line, not a traceback on a torn screen
        final = JobFinished(error=f"{type(e).__name__}: {e}")
    # The end must arrive: a blocking put (the pour is over, nothing waits for it any more).
    q.put(final, timeout=_FINAL_PUT_TIMEOUT_S)


def _start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (it cleans up the spawned queues' semaphores) deaf to
    SIGHUP: a closed terminal's SIGHUP reaches the whole process group, the tracker ignores only
    SIGINT and SIGTERM, and without it the queues' cleanup ends in tracebacks. It keeps the signal
    mask it starts with."""
    from multiprocessing import resource_tracker

    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGHUP})
    try:
        resource_tracker.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class LiveJob:
    """A job running in a child process; the parent drains its records."""

    def __init__(self, fn: JobFunction, job: Any, *, quiet: bool = False, queue_size: int = QUEUE_SIZE,
                 keys: bool = False) -> None:
        _start_resource_tracker()
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue(maxsize=queue_size)
        self._abort = ctx.Event()
        self._reason = ctx.Array("c", _REASON_BYTES)
        self._keys = ctx.Queue(maxsize=KEY_QUEUE_SIZE) if keys else None
        self._process = ctx.Process(target=_child_main, name="pour-loop", daemon=True,
                                    args=(fn, job, self._queue, self._abort, self._reason, quiet, self._keys))
        self.finished: JobFinished | None = None
        self._process.start()

    @property
    def running(self) -> bool:
        """The job has not reported its end yet."""
        return self.finished is None

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def abort(self, reason: str = "") -> None:
        """Ask the loop to stop: it brings the container upright and writes the trial (aborted,
        for `reason`: the operator's abort when none is given)."""
        if not self._abort.is_set():
            self._reason.value = reason.encode()[:_REASON_BYTES - 1]
            self._abort.set()

    def wait_for_process(self, timeout_s: float) -> bool:
        """Wait for the child process to end (from any thread: no record is drained); whether it has."""
        self._process.join(timeout=timeout_s)
        return not self._process.is_alive()

    def kill(self) -> None:
        """End the child process at once (it had its time to come upright)."""
        self._process.kill()

    def send_key(self, name: str) -> None:
        """Forward a key press to the job's `keys()`; dropped if the job is not reading them."""
        if self._keys is None:
            raise RuntimeError("this job was started without a key channel (keys=True)")
        with suppress(queue.Full):
            self._keys.put_nowait(name)

    def drain(self, limit: int = 10_000) -> list[LiveRecord]:
        """Every record that has arrived (at most `limit`), without waiting."""
        out: list[LiveRecord] = []
        while self.finished is None and len(out) < limit:
            try:
                rec = self._queue.get_nowait()
            except queue.Empty:
                if not self._process.is_alive() and self._queue.empty():
                    rec = JobFinished(error=f"the pour process ended unexpectedly (exit code {self._process.exitcode})")
                else:
                    break
            if isinstance(rec, JobFinished):
                self.finished = rec
                self._process.join(timeout=5)
            out.append(rec)
        return out

    def wait(self, on_record: Callable[[LiveRecord], None] | None = None, poll_s: float = 0.02) -> Any:
        """Drain until the job ends; return its value or raise its error.

        Ctrl-C while waiting becomes an abort, and the wait goes on until the container is
        upright and the trial written.
        """
        while self.finished is None:
            try:
                for rec in self.drain():
                    if on_record is not None:
                        on_record(rec)
                if self.finished is None:
                    time.sleep(poll_s)
            except KeyboardInterrupt:
                self.abort()
        return self.value()

    def value(self) -> Any:
        """The job's return value; raises BadInput or JobFailed if it ended in an error."""
        end = self.finished
        if end is None:
            raise RuntimeError("the job is still running")
        if end.bad_input:
            raise BadInput(end.error)
        if end.error:
            raise JobFailed(end.error)
        return end.value

    def close(self, timeout_s: float = 15.0) -> None:
        """Abort if still running, wait for the child (it brings the container upright) and reap it."""
        if self._process.is_alive():
            self.abort()
            deadline = time.monotonic() + timeout_s
            while self._process.is_alive() and time.monotonic() < deadline:
                self.drain()  # keep the queue moving so the child's final put can finish
                time.sleep(0.02)
            if self._process.is_alive():  # stuck (a driver call that never returns): SIGTERM is its abort
                self._process.kill()
        self._process.join(timeout=5)
        for q in (self._queue, self._keys):
            if q is not None:
                q.close()
                q.join_thread()


def start(fn: JobFunction, job: Any, *, quiet: bool = False, queue_size: int = QUEUE_SIZE,
          keys: bool = False) -> LiveJob:
    """Run `fn(job, on_tick=..., abort=...)` in a child process and stream its records.

    `quiet` sends the child's stdout/stderr to /dev/null (the dashboard owns the terminal);
    `keys` opens the key channel: the job is called with `keys=` too.
    """
    return LiveJob(fn, job, quiet=quiet, queue_size=queue_size, keys=keys)
