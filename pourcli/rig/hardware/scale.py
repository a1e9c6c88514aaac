"""A serial scale read on its own thread, every sample stamped with the host clock on arrival.

Two wire protocols: Mettler Toledo MT-SICS (`@` reset, `SIR` streams `S S/D <value> <unit>`
lines; `S`/`SI` single values; `Z`/`T` zero and tare; `S +`/`S -` overload and underload;
`ES`/`ET`/`EL` errors) and a plain stream of one number per line (HX711 boards). A sample is
stamped when its line arrives, so it is late by its own wire time (~2 ms at 9600 bps) but
never by the pour loop's schedule. Faults (port gone, overload, silence) are raised by `drain()`.
"""

from __future__ import annotations

import contextlib
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import serial

from pourcli.rig.base import Device, RigFault
from pourcli.rig.config import ScaleCalibration, ScaleConfig
from pourcli.rig.hardware.lines import pump_lines

UNITS_TO_G = {"g": 1.0, "kg": 1000.0, "mg": 0.001, "lb": 453.59237, "oz": 28.349523125}  # (lb, oz: exact)
FIRST_SAMPLE_TIMEOUT_S = 2.0
RESET_TIMEOUT_S = 1.0  # how long an MT-SICS balance may take to answer `@`
RATE_WINDOW_S = 2.0


@dataclass(frozen=True)
class Parsed:
    """One received line: a value, or an event (`kind` != "value")."""

    kind: str  # value | overload | underload | busy | error | reply | junk
    value: float = float("nan")  # raw value (MT-SICS: grams)
    stable: bool | None = None
    text: str = ""


def parse_mt_sics(line: str) -> Parsed:
    """An MT-SICS reply line (without CR LF)."""
    parts = line.split()
    if not parts:
        return Parsed("junk", text=line)
    if parts[0] in ("S", "SI", "SIR") and len(parts) >= 2:
        status = parts[1]
        if status in ("S", "D") and len(parts) == 4:
            unit = parts[3]
            if unit not in UNITS_TO_G:
                return Parsed("error", text=f"unit {unit!r} (set the balance to g)")
            value = _decimal(parts[2])
            if value is None:
                return Parsed("junk", text=line)
            return Parsed("value", value * UNITS_TO_G[unit], status == "S", line)
        if status == "+":
            return Parsed("overload", text=line)
        if status == "-":
            return Parsed("underload", text=line)
        if status in ("I", "L"):
            return Parsed("busy", text=line)
    if parts[0] in ("ES", "ET", "EL"):
        return Parsed("error", text={"ES": "syntax error", "ET": "transmission error", "EL": "logical error"}[parts[0]])
    return Parsed("reply", text=line)


def parse_number_line(line: str) -> Parsed:
    """One number per line (an HX711 board's raw counts or grams)."""
    value = _decimal(line.strip())
    return Parsed("junk", text=line) if value is None else Parsed("value", value)


_DECIMAL = re.compile(r"[+-]?(\d+([.,]\d*)?|[.,]\d+)([eE][+-]?\d+)?")


def _decimal(text: str) -> float | None:
    """A plain decimal number, with a point or a comma (a balance set to a comma locale); None
    for anything else, "nan", "inf" and "ovf" included (what an Arduino prints for a bad reading)."""
    if not _DECIMAL.fullmatch(text):
        return None
    return float(text.replace(",", "."))


PARSERS: dict[str, Callable[[str], Parsed]] = {"mt-sics": parse_mt_sics, "stream": parse_number_line}


class SerialScale(Device):
    """Streams samples from the scale into a buffer that `drain()` empties."""

    def __init__(self, config: ScaleConfig, calibration: ScaleCalibration, now: Callable[[], float],
                 first_sample_timeout_s: float = FIRST_SAMPLE_TIMEOUT_S) -> None:
        self.config, self.calibration, self._now = config, calibration, now
        self.first_sample_timeout_s = first_sample_timeout_s
        self._parse = PARSERS[config.protocol]
        self._serial: serial.Serial | None = None
        self._lock = threading.Lock()
        self._t: list[float] = []
        self._raw: list[float] = []
        self._recent_t: deque[float] = deque(maxlen=2000)  # for the measured rate
        self._last_t = float("nan")
        self._fault: RigFault | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.identity = ""  # MT-SICS serial number from the `@` reply
        self._reset_answered = threading.Event()
        self.counts = {"value": 0, "junk": 0, "error": 0, "busy": 0, "overload": 0, "underload": 0, "reply": 0}

    # -- lifecycle ------------------------------------------------------------------------
    def connect(self) -> None:
        try:
            # A URL (socket://host:port, rfc2217://...) reaches a scale behind a serial-to-network server.
            self._serial = serial.serial_for_url(self.config.port, self.config.baud, timeout=0.05, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as e:
            raise RigFault(f"cannot open scale port {self.config.port}: {e}",
                           hint="check the port name (`pour ports`) and that no other program uses it") from None
        self._serial.reset_input_buffer()
        self._thread = threading.Thread(target=self._read_lines, name="scale reader", daemon=True)
        self._thread.start()
        if self.config.protocol == "mt-sics":
            self._send("@")  # reset: cancels a stream left running, answers I4 A "<serial number>"
            self._wait_reset()
            self._send("SIR")  # stream every new value, stable or not
        self._wait_first_sample()

    def close(self) -> None:
        if self._serial is None:
            return
        if self.config.protocol == "mt-sics" and self._fault is None:
            with contextlib.suppress(RigFault):
                self._send("@")  # stop the SIR stream
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1)
        with contextlib.suppress(serial.SerialException, OSError):
            self._serial.close()
        self._serial = None

    # -- reading --------------------------------------------------------------------------
    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps, grams) of every sample since the last drain. Raises a stored fault or silence."""
        with self._lock:
            t, raw = self._t, self._raw
            self._t, self._raw = [], []
            fault, last = self._fault, self._last_t
        if fault is not None:
            raise fault
        silent_s = self._now() - last
        if not t and silent_s > self.config.stale_s:
            raise RigFault(f"the scale stopped sending: no sample for {silent_s:.2f} s on {self.config.port}",
                           hint="check the scale's cable and power; an MT-SICS balance may have left SIR mode")
        return np.asarray(t, dtype=float), np.asarray(self.calibration.apply(np.asarray(raw, dtype=float)))

    def rate_hz(self) -> float:
        """Samples per second measured over the last ~2 s (NaN before two samples)."""
        with self._lock:
            ts = list(self._recent_t)
        if len(ts) < 2:
            return float("nan")
        ts = [t for t in ts if t >= ts[-1] - RATE_WINDOW_S]
        return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) >= 2 and ts[-1] > ts[0] else float("nan")

    # -- internals ------------------------------------------------------------------------
    def _send(self, command: str) -> None:
        try:
            self._serial.write(command.encode("ascii") + b"\r\n")
        except (serial.SerialException, OSError) as e:
            raise RigFault(f"scale port {self.config.port} failed: {e}", hint="check the scale's USB cable") from None

    def _wait_reset(self) -> None:
        """Until the balance answers `@` (I4 A "..."): a command sent while it resets may be lost.
        A balance that never answers it is given SIR all the same after RESET_TIMEOUT_S."""
        deadline = time.monotonic() + RESET_TIMEOUT_S
        while time.monotonic() < deadline and not self._reset_answered.is_set() and self._fault is None:
            time.sleep(0.005)

    def _wait_first_sample(self) -> None:
        deadline = time.monotonic() + self.first_sample_timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._fault is not None:
                    raise self._fault
                if self._raw:
                    return
            time.sleep(0.005)
        what = "no reply to SIR" if self.config.protocol == "mt-sics" else "no number lines"
        raise RigFault(f"the scale on {self.config.port} sent no reading in {self.first_sample_timeout_s:g} s ({what})",
                       hint=f"check the scale's power, cable, baud ({self.config.baud}) and [scale] protocol "
                            f"({self.config.protocol})")

    def _read_lines(self) -> None:
        error = pump_lines(self._serial, self._stop, self._now,
                           lambda line, t: self._take(line.decode("ascii", "replace").strip("\r "), t),
                           skip_first=self.config.protocol == "stream")
        if error is not None:
            self._set_fault(RigFault(f"scale port {self.config.port} vanished ({error})",
                                     hint="check the scale's USB cable and power"))

    def _take(self, line: str, t: float) -> None:
        parsed = self._parse(line)
        self.counts[parsed.kind] += 1
        if parsed.kind == "value":
            with self._lock:
                self._t.append(t)
                self._raw.append(parsed.value)
                self._recent_t.append(t)
                self._last_t = t
        elif parsed.kind in ("overload", "underload"):
            self._set_fault(RigFault(f"scale {parsed.kind} ({parsed.text!r})",
                                     hint="the load is outside the scale's range: check what stands on it"))
        elif parsed.kind == "error":
            self._set_fault(RigFault(f"the scale reported an error: {parsed.text}",
                                     hint="check [scale] protocol and the balance's interface settings"))
        elif parsed.kind == "reply" and parsed.text.startswith("I4"):
            self.identity = parsed.text.split(maxsplit=2)[-1].strip('"')
            self._reset_answered.set()

    def _set_fault(self, fault: RigFault) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = fault
