"""Angle sources for hardware demonstrations: the Dynamixel as a passive encoder, a serial IMU."""

from __future__ import annotations

import time

import pytest
from emulators.dynamixel import DynamixelEmulator
from emulators.pty_device import PtyDevice

from pourcli.rig.base import RigFault
from pourcli.rig.config import AngleSourceConfig, MotorConfig, RigConfig
from pourcli.rig.hardware import DynamixelAngleSource, SerialImuAngleSource, open_angle_source


class ImuEmulator(PtyDevice):
    """An IMU board printing its tilt in degrees, one per line, at 100 Hz."""

    def __init__(self) -> None:
        super().__init__()
        self.angle_deg = 2.0
        self._next = 0.0

    def on_bytes(self, data: bytes) -> None:
        pass

    def on_idle(self, now: float) -> None:
        if now >= self._next:
            self.send(f"{self.angle_deg:.2f}\r\n".encode())
            self._next = now + 0.01


def test_dynamixel_is_a_limp_encoder_read_relative_to_upright():
    with DynamixelEmulator(protocol=1, position_deg=100.0) as emu:
        motor = MotorConfig(port=emu.port, baud=1_000_000, protocol=1, direction=-1, sdk_latency_ms=12.0, retries=4)
        source = open_angle_source(RigConfig(motor=motor))
        assert isinstance(source, DynamixelAngleSource)
        with source:
            assert not emu.torque_on  # a person turns it
            assert source.read_angle_deg() == pytest.approx(0.0, abs=0.1)
            emu._pos_counts -= 30 * 4096 / 360  # the demonstrator tilts it by hand (negative mounting)
            assert source.read_angle_deg() == pytest.approx(30.0, abs=0.1)


def test_serial_imu_streams_angles_and_faults_when_silent():
    with ImuEmulator() as imu:
        config = RigConfig(angle_source=AngleSourceConfig(kind="imu", port=imu.port, upright_deg=0.0))
        source = open_angle_source(config)
        assert isinstance(source, SerialImuAngleSource)
        with source:
            assert source.read_angle_deg() == pytest.approx(2.0)
            imu.angle_deg = 45.5
            time.sleep(0.05)
            assert source.read_angle_deg() == pytest.approx(45.5)
            imu.silent = True
            time.sleep(0.35)
            with pytest.raises(RigFault, match="stopped sending"):
                source.read_angle_deg()
