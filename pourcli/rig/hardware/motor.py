"""A Dynamixel MX-64 in velocity mode (Protocol 1.0 wheel mode or 2.0 operating mode 1).

Lifecycle: `connect()` checks the model, sets the return delay and velocity mode with torque
off, arms the bus watchdog (2.0) and turns torque on; `set_velocity_deg_s()` and
`position_deg()` run the pour; `close()` always sends velocity 0, then torque off.
`connect(torque=False)` leaves the motor limp: a passive encoder, or `pour doctor`'s probe.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from pourcli.rig.base import Device, RigFault
from pourcli.rig.config import MotorConfig
from pourcli.rig.hardware.bus import DynamixelBus, StatusError, set_sdk_latency_timer
from pourcli.rig.hardware.ports import usb_latency_timer_ms
from pourcli.rig.hardware.tables import COUNTS_PER_REV, MotorModel, baud_from_register, model_for_protocol

log = logging.getLogger(__name__)

SDK_DEFAULT_LATENCY_MS = 16.0


@dataclass(frozen=True)
class MotorInfo:
    model: str
    model_number: int
    firmware: int
    protocol: int
    baud: int  # the bus speed we talk at
    baud_register_bps: int  # what the motor's Baud_Rate register says
    return_delay_us: int
    usb_latency_timer_ms: int | None  # the FTDI adapter's latency timer (None: not an FTDI / not readable)
    sdk_latency_ms: float


class DynamixelMotor(Device):
    def __init__(self, config: MotorConfig) -> None:
        self.config = config
        self.model: MotorModel = model_for_protocol(config.protocol)
        self.bus = DynamixelBus(config.port, config.baud, config.id, self.model, config.retries)
        self.info: MotorInfo | None = None
        self.warnings: list[str] = self.bus.warnings  # one list: the bus adds the conditions a motor goes on with
        self._last_velocity_raw = 0
        self._velocity_limit_raw = self.model.velocity_raw_max
        self._last_raw: int | None = None
        self._turns_counts = 0  # accumulated wrap-arounds of a 12-bit position (Protocol 1.0)

    # -- lifecycle ------------------------------------------------------------------------
    def connect(self, *, torque: bool = True) -> MotorInfo:
        sdk_ms = self._choose_sdk_latency()
        self.bus.open()
        try:
            self.info = self._identify(sdk_ms)
            self.bus.write("Torque_Enable", 0)  # EEPROM (mode, return delay) is writable only with torque off
            self._set_if_different("Return_Delay_Time", self.config.return_delay_us // 2)
            if torque:
                for name, value in self.model.velocity_mode:
                    self._set_if_different(name, value)
                self._arm_watchdog()
                self.bus.write(self.model.velocity_register, 0)
                self.bus.write("Torque_Enable", 1)
        except BaseException:
            if self.info is None:  # it never answered: nothing was written, and the close's writes would
                self.bus.close()  # only add two warnings of no reply before the error itself
            else:
                self.close()
            raise
        return self.info

    def close(self) -> None:
        """Velocity 0, then torque off, then release the port — each attempted even if one fails."""
        if not self.bus.is_open:
            return
        for name, value in ((self.model.velocity_register, 0), ("Torque_Enable", 0)):
            try:
                self.bus.write(name, value, check_errors=False)
            except RigFault as e:
                log.warning("motor close: %s failed: %s", name, e)
        self.bus.close()

    # -- pour -----------------------------------------------------------------------------
    def set_velocity_deg_s(self, omega_deg_s: float) -> None:
        """Command a velocity in motor degrees per second (positive = position counts increasing)."""
        raw = self.encode_velocity(omega_deg_s)
        try:
            self.bus.write(self.model.velocity_register, raw)
        except StatusError:
            if not self._watchdog_tripped():
                raise
            if self._last_velocity_raw != 0:
                # It zeroed the goal velocity: the next command re-arms it (the return upright needs that).
                self._last_velocity_raw = 0
                raise RigFault(
                    f"the motor's bus watchdog stopped it: no packet for {self.config.watchdog_ms} ms mid-motion",
                    hint="the control loop stalled (CPU load?) or the cable dropped; raise [motor] watchdog_ms "
                         "only if the loop is known to pause",
                ) from None
            # It fired while the motor was meant to stand still (e.g. before the pour): re-arm and go on.
            self._arm_watchdog()
            self.bus.write(self.model.velocity_register, raw)
        self._last_velocity_raw = raw

    def position_deg(self) -> float:
        """Present position in motor degrees, continuous across the 12-bit wrap of Protocol 1.0."""
        raw = self.bus.read("Present_Position")
        if self.model.position_wraps:
            if self._last_raw is not None:
                delta = raw - self._last_raw
                if delta > COUNTS_PER_REV // 2:
                    self._turns_counts -= COUNTS_PER_REV
                elif delta < -COUNTS_PER_REV // 2:
                    self._turns_counts += COUNTS_PER_REV
            self._last_raw = raw
            raw += self._turns_counts
        return raw * 360.0 / COUNTS_PER_REV

    def encode_velocity(self, omega_deg_s: float) -> int:
        """deg/s -> the velocity register value (clamped to the register's range)."""
        units = round(abs(omega_deg_s) / 6.0 / self.model.velocity_unit_rpm)  # deg/s / 6 = rpm
        units = min(units, self._velocity_limit_raw)
        negative = omega_deg_s < 0 and units > 0
        if self.model.velocity_sign_bit is not None:
            return units | (1 << self.model.velocity_sign_bit) if negative else units
        return -units if negative else units

    def decode_velocity(self, raw: int) -> float:
        """The velocity register value -> deg/s."""
        if self.model.velocity_sign_bit is not None:
            sign_mask = 1 << self.model.velocity_sign_bit
            units = -(raw & (sign_mask - 1)) if raw & sign_mask else raw
        else:
            units = raw
        return units * self.model.velocity_unit_rpm * 6.0

    # -- connect steps --------------------------------------------------------------------
    def _choose_sdk_latency(self) -> float:
        """Set the SDK's LATENCY_TIMER; never below the USB adapter's, or every reply would time out."""
        usb = usb_latency_timer_ms(self.config.port)
        sdk_ms = self.config.sdk_latency_ms
        if usb is not None and usb > sdk_ms:
            sdk_ms = float(usb)
        if usb is not None and usb >= 16:
            self.warnings.append(
                f"the USB adapter's latency timer is {usb} ms (the default): each reply waits up to {usb} ms; "
                f"set it to 1 ms: echo 1 | sudo tee /sys/bus/usb-serial/devices/{_basename(self.config.port)}"
                "/latency_timer"
            )
        if sdk_ms >= SDK_DEFAULT_LATENCY_MS:
            self.warnings.append(
                f"dynamixel-sdk LATENCY_TIMER is {sdk_ms:g} ms (its default): a missing reply costs "
                f"{2 * sdk_ms + 2:g} ms; lower [motor] sdk_latency_ms once the adapter's timer is 1 ms"
            )
        set_sdk_latency_timer(sdk_ms)
        return sdk_ms

    def _identify(self, sdk_ms: float) -> MotorInfo:
        model_number = self.bus.ping()
        if model_number != self.model.model_number:
            raise RigFault(
                f"motor id {self.config.id} on {self.config.port} reports model {model_number}, "
                f"expected {self.model.model_number} ({self.model.name}, protocol {self.model.protocol})",
                hint="check [motor] protocol (1 = MX-64 model 310, 2 = MX-64(2.0) model 311) and id",
            )
        if self.model.protocol == 1:  # the conditions it stops for; the others it reports and goes on
            self.bus.shutdown_mask = self.bus.read("Alarm_Shutdown", check_errors=False)
        firmware = self.bus.read("Firmware_Version")
        baud_reg = baud_from_register(self.model, self.bus.read("Baud_Rate"))
        delay_us = 2 * self.bus.read("Return_Delay_Time")
        if "Velocity_Limit" in self.model.table:  # a larger goal velocity is rejected (Data Limit Error)
            self._velocity_limit_raw = min(self.model.velocity_raw_max, self.bus.read("Velocity_Limit"))
        if self.config.baud <= 57600:
            self.warnings.append(f"the bus runs at {self.config.baud} bps: one exchange takes several ms; "
                                 "1 Mbps is ~20x faster (set the motor's Baud_Rate and [motor] baud)")
        return MotorInfo(self.model.name, model_number, firmware, self.model.protocol, self.config.baud, baud_reg,
                         delay_us, usb_latency_timer_ms(self.config.port), sdk_ms)

    def _watchdog_tripped(self) -> bool:
        reg = self.model.watchdog_register
        return reg is not None and self.bus.read(reg, check_errors=False) == -1

    def _set_if_different(self, name: str, value: int) -> None:
        """Write an EEPROM register only when needed (EEPROM wears out)."""
        if self.bus.read(name) != value:
            self.bus.write(name, value)

    def _arm_watchdog(self) -> None:
        reg = self.model.watchdog_register
        if reg is None:
            if self.config.watchdog_ms:
                self.warnings.append(f"{self.model.name} on protocol 1.0 has no bus watchdog: if pourcli is "
                                     "killed mid-pour the motor keeps its last velocity")
            return
        self.bus.write(reg, 0)  # clears a watchdog error left by a previous run
        if self.config.watchdog_ms:
            self.bus.write(reg, max(1, round(self.config.watchdog_ms / 20)))


def _basename(port: str) -> str:
    return port.rstrip("/").rsplit("/", 1)[-1]

