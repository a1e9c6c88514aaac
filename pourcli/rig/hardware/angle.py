"""Angle sources for recording human demonstrations: something that says how far the source
container is tilted while a person pours with it.

`DynamixelAngleSource`: the rig's motor with torque off, turned by hand as a passive encoder.
`SerialImuAngleSource`: an IMU board streaming one tilt angle (degrees) per line.
Both: `connect()`, `read_angle_deg()` (0 = upright, positive toward pouring), `close()`.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from typing import Protocol

import serial

from pourcli.rig.base import Device, RigFault
from pourcli.rig.config import AngleSourceConfig, MotorConfig, RigConfig
from pourcli.rig.hardware.lines import pump_lines
from pourcli.rig.hardware.motor import DynamixelMotor


class AngleSource(Protocol):
    def connect(self) -> None: ...

    def read_angle_deg(self) -> float: ...

    def close(self) -> None: ...


class DynamixelAngleSource(Device):
    def __init__(self, config: AngleSourceConfig, motor: MotorConfig | None = None) -> None:
        base = motor or MotorConfig(port=config.port)
        self.config = config
        self.motor = DynamixelMotor(MotorConfig(
            port=config.port, baud=config.baud, id=config.id, protocol=config.protocol, direction=config.direction,
            upright_deg=config.upright_deg, return_delay_us=base.return_delay_us, sdk_latency_ms=base.sdk_latency_ms,
            retries=base.retries, watchdog_ms=0,
        ))
        self._upright = math.nan

    def connect(self) -> None:
        self.motor.connect(torque=False)  # limp: the demonstrator turns it
        here = self.motor.position_deg()
        self._upright = here if self.config.upright_deg is None else self.config.upright_deg

    def read_angle_deg(self) -> float:
        return self.config.direction * (self.motor.position_deg() - self._upright)

    def close(self) -> None:
        self.motor.close()


class SerialImuAngleSource(Device):
    """The latest angle of a line stream; `read_angle_deg()` faults if it is older than `stale_s`."""

    def __init__(self, config: AngleSourceConfig, stale_s: float = 0.25) -> None:
        self.config, self.stale_s = config, stale_s
        self._serial: serial.Serial | None = None
        self._latest = (math.nan, -math.inf)  # (raw angle, monotonic time)
        self._fault: RigFault | None = None
        self._upright = math.nan
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def connect(self) -> None:
        try:
            self._serial = serial.serial_for_url(self.config.port, self.config.baud, timeout=0.05)  # (or a URL)
        except (serial.SerialException, OSError, ValueError) as e:
            raise RigFault(f"cannot open angle sensor port {self.config.port}: {e}",
                           hint="check the port name (`pour ports`)") from None
        self._thread = threading.Thread(target=self._read_lines, name="imu reader", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and math.isnan(self._latest[0]) and self._fault is None:
            time.sleep(0.005)
        if math.isnan(self._latest[0]):
            self.close()
            raise self._fault or RigFault(f"the angle sensor on {self.config.port} sent no angle in 2 s",
                                          hint="check its power, baud and that it streams one angle per line")
        self._upright = self._latest[0] if self.config.upright_deg is None else self.config.upright_deg

    def read_angle_deg(self) -> float:
        if self._fault is not None:
            raise self._fault
        angle, t = self._latest
        if time.monotonic() - t > self.stale_s:
            raise RigFault(f"the angle sensor stopped sending (no angle for {time.monotonic() - t:.2f} s)",
                           hint="check the sensor's cable and power")
        return self.config.direction * (angle - self._upright)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1)
        if self._serial is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._serial.close()
            self._serial = None

    def _read_lines(self) -> None:
        error = pump_lines(self._serial, self._stop, time.monotonic, self._take, skip_first=True)
        if error is not None:
            self._fault = RigFault(f"angle sensor port {self.config.port} vanished ({error})",
                                   hint="check the sensor's USB cable")

    def _take(self, line: bytes, t: float) -> None:
        try:
            value = float(line.strip())
        except ValueError:
            return  # a partial or garbled line
        if math.isfinite(value):
            self._latest = (value, t)


def open_angle_source(config: RigConfig) -> DynamixelAngleSource | SerialImuAngleSource:
    """The configured angle source (not yet connected): `[angle_source]`, by default the motor itself."""
    src = config.resolved_angle_source()
    if src.kind == "imu":
        return SerialImuAngleSource(src)
    return DynamixelAngleSource(src, config.motor)
