"""Line-oriented serial devices (scales, IMUs): one reader loop that stamps lines on arrival."""

from __future__ import annotations

import threading
from collections.abc import Callable

import serial

# What a port that vanished mid-read raises (pyserial, the OS, or a port closed under the reader).
PORT_ERRORS = (serial.SerialException, OSError, TypeError, AttributeError)


def pump_lines(
    port: serial.Serial,
    stop: threading.Event,
    now: Callable[[], float],
    on_line: Callable[[bytes, float], None],
) -> Exception | None:
    """Read `port` until `stop` is set, handing each complete line to `on_line` with its arrival time.

    Waits for one byte, then takes what has arrived, so a line is stamped as soon as it is complete
    (lines that arrive together share their time). Returns the error that ended it, or None.
    """
    buffer = b""
    while not stop.is_set():
        try:
            chunk = port.read(1)
            if chunk:
                chunk += port.read(port.in_waiting)
        except PORT_ERRORS as e:
            return e
        if not chunk:
            continue
        t = now()
        buffer += chunk
        *lines, buffer = buffer.split(b"\n")
        for line in lines:
            on_line(line, t)
    return None
