"""`HandHeldRig`: the real scale and an angle source, for a person pouring with the real container."""

from __future__ import annotations

from pourcli.rig.base import Device, RigReading, WallClock
from pourcli.rig.config import RigConfig
from pourcli.rig.hardware.angle import open_angle_source
from pourcli.rig.hardware.scale import SerialScale


class HandHeldRig(Device):
    """The real scale and an angle source (a Dynamixel with torque off, or an IMU) as a `Rig`.

    The person's hand moves the container, so velocity commands have nothing to drive: they are
    accepted and ignored, and the pour ends when the person has put the container back upright.
    """

    kind = "hardware"

    def __init__(self, config: RigConfig) -> None:
        self.clock = WallClock()
        self.angle = open_angle_source(config)
        self.scale = SerialScale(config.require_scale(), config.calibration_for("hardware"), self.clock.now)

    def connect(self) -> None:
        self.angle.connect()
        try:
            self.scale.connect()
        except BaseException:
            self.angle.close()
            raise

    def read(self) -> RigReading:
        t = self.clock.now()
        angle = self.angle.read_angle_deg()
        weight_t, weight_g = self.scale.drain()
        return RigReading(t_s=t, angle_deg=angle, weight_t_s=weight_t, weight_g=weight_g)

    def command_velocity(self, omega_deg_s: float) -> None:
        """Nothing to drive: the demonstrator's hand moves the container."""

    def stop(self) -> None:
        """Nothing to stop."""

    def close(self) -> None:
        try:
            self.angle.close()
        finally:
            self.scale.close()

