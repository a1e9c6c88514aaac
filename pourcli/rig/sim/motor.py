"""A Dynamixel MX-64-like motor in velocity mode, tilting the source container.

Model: the velocity follows the command through a first-order lag (`lag_s`, the servo's velocity
loop under the container's inertia) bounded by an acceleration limit, and saturates at the no-load
speed (63 rpm = 378 deg/s at 12 V). The true angle integrates the velocity; the reported angle is
quantized by the 12-bit encoder (4096 counts/rev = 0.088 deg). Mechanical end stops bound the tilt.
Source: the ROBOTIS MX-64 e-manual (control table: 0.088 deg/count, 63 rpm no-load at 12 V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class MotorSpec:
    max_speed_deg_s: float = 378.0
    accel_deg_s2: float = 2000.0
    lag_s: float = 0.03
    counts_per_rev: int = 4096
    min_deg: float = -10.0  # end stops of the tilting arm
    max_deg: float = 180.0

    @property
    def resolution_deg(self) -> float:
        return 360.0 / self.counts_per_rev


class SimMotor:
    """Velocity-mode servo; `step(dt)` advances it, `angle_deg` is the encoder reading."""

    def __init__(self, spec: MotorSpec = MotorSpec(), angle_deg: float = 0.0) -> None:
        self.spec = spec
        self.true_angle_deg = angle_deg
        self.velocity_deg_s = 0.0
        self.command_deg_s = 0.0

    def command(self, omega_deg_s: float) -> None:
        if not math.isfinite(omega_deg_s):
            raise ValueError(f"velocity command must be finite, got {omega_deg_s}")
        self.command_deg_s = max(-self.spec.max_speed_deg_s, min(self.spec.max_speed_deg_s, omega_deg_s))

    def step(self, dt: float) -> None:
        spec = self.spec
        want = (self.command_deg_s - self.velocity_deg_s) * (1.0 - math.exp(-dt / spec.lag_s))
        limit = spec.accel_deg_s2 * dt
        self.velocity_deg_s += max(-limit, min(limit, want))
        angle = self.true_angle_deg + self.velocity_deg_s * dt
        if angle <= spec.min_deg or angle >= spec.max_deg:
            angle = max(spec.min_deg, min(spec.max_deg, angle))
            self.velocity_deg_s = 0.0  # against an end stop
        self.true_angle_deg = angle

    @property
    def angle_deg(self) -> float:
        """The encoder reading: the true angle rounded to whole counts."""
        res = self.spec.resolution_deg
        return round(self.true_angle_deg / res) * res
