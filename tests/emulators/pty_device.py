"""A device on a pseudo-terminal: a thread answers on the master side, a driver opens `port`."""

from __future__ import annotations

import os
import select
import sys
import threading
import time
import tty


class PtyDevice:
    """Subclasses implement `on_bytes(data)` and may implement `on_idle(now)` (called every ~2 ms).

    The emulator thread shares the GIL with the driver, and dynamixel-sdk busy-waits for replies:
    with CPython's default 5 ms switch interval a reply could wait longer than the driver's
    timeout. While any emulator runs, the interval is 0.2 ms, as if the device were a process of its own.
    """

    poll_s = 0.002
    _running = 0
    _saved_interval = 0.005

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass through unchanged
        self.port = os.ttyname(self._slave)
        self.silent = False  # fault hook: drop every received byte, answer nothing
        self._vanish = threading.Event()
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name=f"emulator {self.port}", daemon=True)

    def start(self) -> PtyDevice:
        if PtyDevice._running == 0:
            PtyDevice._saved_interval = sys.getswitchinterval()
            sys.setswitchinterval(0.0002)
        PtyDevice._running += 1
        self._thread.start()
        return self

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        self._close_fds()
        PtyDevice._running -= 1
        if PtyDevice._running == 0:
            sys.setswitchinterval(PtyDevice._saved_interval)

    def vanish(self) -> None:
        """Fault hook: the device is unplugged (both ends of the pty close)."""
        self._vanish.set()
        deadline = time.monotonic() + 2
        while self._master >= 0 and time.monotonic() < deadline:
            time.sleep(0.001)

    def send(self, data: bytes) -> None:
        with self._write_lock:
            if self._master >= 0 and not self.silent:
                os.write(self._master, data)

    def on_bytes(self, data: bytes) -> None:
        raise NotImplementedError

    def on_idle(self, now: float) -> None:
        pass

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._vanish.is_set():
                self._close_fds()
                return
            ready, _, _ = select.select([self._master], [], [], self.poll_s)
            if ready:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    data = b""
                if data and not self.silent:
                    self.on_bytes(data)
            self.on_idle(time.monotonic())

    def _close_fds(self) -> None:
        with self._write_lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1
