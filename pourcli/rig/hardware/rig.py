"""`HardwareRig`: the real rig — a Dynamixel tilting the source container, a serial scale under
the receiving one — behind the same `Rig` protocol as the simulator."""

from __future__ import annotations

import math

import numpy as np

from pourcli.rate import TICK_HZ
from pourcli.rig.base import Device, RigFault, RigReading, WallClock
from pourcli.rig.config import RigConfig
from pourcli.rig.hardware.motor import DynamixelMotor, MotorInfo
from pourcli.rig.hardware.scale import SerialScale


class HardwareRig(Device):
    """Angle 0 = upright (the config's `upright_deg`, else the angle at connect), positive toward pouring."""

    kind = "hardware"

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.clock = WallClock()
        self.motor = DynamixelMotor(config.require_motor())
        self.scale = SerialScale(config.require_scale(), config.calibration_for("hardware"), self.clock.now)
        self.direction = config.motor.direction
        self.upright_motor_deg = math.nan
        self.motor_info: MotorInfo | None = None
        self._connected = False
        self._scale_fault_reported = False

    @property
    def calibration_coefficients(self) -> tuple[float, ...]:
        """The stored fit the scale's samples are read through, () for none (the trial's `calibration`)."""
        stored = self.config.stored_calibration("hardware")
        return stored.coefficients if stored is not None else ()

    @property
    def scale_class(self) -> str:
        """What the trial's `scale` attribute records on hardware: the scale's wire protocol."""
        return self.config.scale.protocol if self.config.scale is not None else ""

    def connect(self) -> None:
        if self._connected:
            return
        try:
            self.motor_info = self.motor.connect()
            here = self.motor.position_deg()
            up = self.config.motor.upright_deg
            self.upright_motor_deg = here if up is None else up
            self.scale.connect()
        except BaseException:
            self.close()
            raise
        self._connected = True

    @property
    def warnings(self) -> list[str]:
        """What the operator should know before trusting a pour (slow scale, default latencies, ...)."""
        out = list(self.motor.warnings)
        rate = self.scale.rate_hz()
        if math.isfinite(rate) and rate < TICK_HZ:
            out.append(f"the scale sends {rate:.1f} samples/s, slower than the {TICK_HZ:g} Hz loop: each sample "
                       f"is held for ~{TICK_HZ / rate:.1f} ticks")
        return out

    def read(self) -> RigReading:
        self._require_connected()
        angle = self.direction * (self.motor.position_deg() - self.upright_motor_deg)
        if self._scale_fault_reported:
            # The pour is already aborted: keep the angle coming so the loop can drive back upright.
            return RigReading(t_s=self.clock.now(), angle_deg=angle, weight_t_s=np.zeros(0), weight_g=np.zeros(0))
        try:
            weight_t, weight_g = self.scale.drain()
        except RigFault:
            self._scale_fault_reported = True
            raise
        # Stamped after the drain, so every sample it returns is at or before the reading's time.
        return RigReading(t_s=self.clock.now(), angle_deg=angle, weight_t_s=weight_t, weight_g=weight_g)

    def command_velocity(self, omega_deg_s: float) -> None:
        self._require_connected()
        self.motor.set_velocity_deg_s(self.direction * omega_deg_s)

    def stop(self) -> None:
        self.command_velocity(0.0)

    def close(self) -> None:
        """Velocity 0, then torque off (always attempted), then the scale."""
        self._connected = False
        try:
            self.motor.close()
        finally:
            self.scale.close()

    def _require_connected(self) -> None:
        if not self._connected:
            raise RigFault("the hardware rig is not connected", hint="call connect() or use it in a with block")
