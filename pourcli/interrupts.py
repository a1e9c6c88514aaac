"""One interrupt rule for every command: Ctrl-C (SIGINT), SIGTERM and SIGHUP stop the work the same way.

SIGTERM and SIGHUP (the terminal or the SSH session closed) are turned into `Terminated`, a
`KeyboardInterrupt`, so every place that keeps the work done so far on Ctrl-C (the pour loop
brings the container upright and writes the trial, training keeps its model so far, GSSP stays
resumable) does the same on them: a closed terminal must never leave a container tilted. The
signal that arrived is remembered, so that the command ends with the exit code of that signal
(130, 143 or 129) even when the work in progress handled the interrupt and finished normally.
"""

from __future__ import annotations

import _thread
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143, "SIGHUP": 129}  # 128 + the signal number, as a shell reports it
MESSAGES = {"SIGINT": "interrupted (Ctrl-C)", "SIGTERM": "terminated (SIGTERM)",
            "SIGHUP": "hung up (SIGHUP: the terminal closed)"}  # when nothing else says more
TERMINATING = (signal.SIGTERM, signal.SIGHUP)  # stop as on Ctrl-C
_received: list[str] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP: stop as on Ctrl-C."""

    def __init__(self, name: str = "SIGTERM") -> None:
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return MESSAGES[self.name]


def name_of(signum: int) -> str:
    """"SIGINT", "SIGTERM" or "SIGHUP"."""
    return signal.Signals(signum).name


def note(name: str) -> None:
    """Remember that the signal `name` ("SIGINT" | "SIGTERM" | "SIGHUP") asked the process to stop."""
    if name not in _received:
        _received.append(name)


def received() -> str | None:
    """The first stop signal that arrived since `reset`, or None."""
    return _received[0] if _received else None


def exit_code() -> int | None:
    name = received()
    return EXIT_CODES[name] if name else None


def reset() -> None:
    _received.clear()


def _on_sigint(signum: int, frame: object) -> None:
    note("SIGINT")
    raise KeyboardInterrupt


def _on_terminating(signum: int, frame: object) -> None:
    note(name_of(signum))
    raise Terminated(name_of(signum))


@contextmanager
def _handlers(handlers: dict[int, Callable[[int, object], None]]) -> Iterator[bool]:
    """The signals handled so while inside, then as before; yields whether they are (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield False
        return
    previous = {signum: signal.signal(signum, handler) for signum, handler in handlers.items()}
    try:
        yield True
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextmanager
def deferred(on_hangup: Callable[[], None] | None = None,
             on_stop: Callable[[], None] | None = None) -> Iterator[None]:
    """While inside, SIGINT, SIGTERM and SIGHUP are only noted (`received`), not raised: for an event
    loop (the dashboard) that polls for them, since an interrupt raised inside it tears its tasks
    apart. `on_hangup` is called on SIGHUP, too: the terminal is gone, and a screen drawn on it may
    block for good, so the loop would never poll again. `on_stop` is called on SIGINT and SIGTERM
    (after the note), for a terminal that went away without a SIGHUP."""
    def hangup(signum: int, frame: object) -> None:
        note("SIGHUP")
        if on_hangup is not None:
            on_hangup()

    def stop(signum: int, frame: object) -> None:
        note(name_of(signum))
        if on_stop is not None:
            on_stop()

    with _handlers({signal.SIGINT: stop, signal.SIGTERM: stop, signal.SIGHUP: hangup}):
        yield


REDELIVER_S = 0.01  # after an interrupt was lost in a callback: out of it by then (and again if not)
_routing = 0  # the generation of the `installed` now routing the signals, 0: none (a redelivery then would kill)
_generations = 0
_routing_lock = threading.Lock()


def _unraisable(hook):
    """A hook for an interrupt raised where Python cannot propagate it: it is delivered again.

    A signal that lands while a weakref or finalizer callback runs raises there, and Python prints
    "Exception ignored in ..." and goes on: the work did not stop (a list of 600 pours poured on to its
    end after a SIGTERM, 1 time in 5). The same signal is sent again a moment later, from another
    thread, so that it raises in the work itself; the traceback is noise to an operator.
    """
    def unraisable(info) -> None:
        name = _signal_of(info.exc_value)
        if name is None:
            hook(info)
            return
        # (a bare thread: starting a `threading.Thread` takes locks a callback may interrupt the holder of)
        _thread.start_new_thread(_redeliver, (signal.Signals[name], _routing))

    return unraisable


def _signal_of(exc: BaseException | None) -> str | None:
    """The stop signal that raised `exc`, or None (a pour's own interrupt says which, see control)."""
    if isinstance(exc, Terminated):
        return exc.name
    if isinstance(exc, KeyboardInterrupt):
        return "SIGINT"
    name = getattr(exc, "signal_name", None)
    return name if name in EXIT_CODES else None


def _redeliver(signum: int, generation: int) -> None:
    time.sleep(REDELIVER_S)
    with _routing_lock:  # never once the command that lost it has ended
        if generation and _routing == generation:
            os.kill(os.getpid(), signum)


@contextmanager
def installed() -> Iterator[None]:
    """Route SIGINT, SIGTERM and SIGHUP through the rule above while inside (main thread only)."""
    reset()
    with _handlers({signal.SIGINT: _on_sigint} | {signum: _on_terminating for signum in TERMINATING}) as routed:
        if not routed:
            yield
            return
        global _routing, _generations
        hook = sys.unraisablehook
        with _routing_lock:
            _generations += 1
            _routing = _generations
        sys.unraisablehook = _unraisable(hook)
        try:
            yield
        finally:
            with _routing_lock:
                _routing = 0
            sys.unraisablehook = hook
