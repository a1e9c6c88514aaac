"""A Dynamixel MX-64-like motor in velocity mode, tilting the source container.

Model: the velocity follows the command through a first-order lag (`lag_s`, the servo's velocity
loop under the container's inertia) bounded by an acceleration limit, and saturates at the no-load
speed (63 rpm = 378 deg/s at 12 V). The true angle integrates the velocity; the reported angle is
quantized by the 12-bit encoder (4096 counts/rev = 0.088 deg). Mechanical end stops bound the tilt.

The bus is part of the rig: a velocity command takes effect `command_delay_s` after it is sent
(the next 1 ms USB frame, the packet on the 1 Mbps wire, the servo's next control cycle), and the
angle the host reads is the one the servo sampled `read_delay_s` earlier (its reply waits in the
USB adapter for the latency timer, 1 ms once set as advised, then for a USB frame).
Sources: ROBOTIS e-Manual, MX-64 control table (Protocol 1.0 and 2.0) and U2D2 (FTDI FT232H:
latency timer; ROBOTIS advises 1 ms); FTDI AN232B-04 (latency timer, default 16 ms).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class MotorSpec:
    max_speed_deg_s: float = 378.0
    accel_deg_s2: float = 2000.0
    lag_s: float = 0.03
    counts_per_rev: int = 4096
    min_deg: float = -10.0  # end stops of the tilting arm
    max_deg: float = 180.0
    command_delay_s: float = 0.002  # a command takes effect this long after it is sent
    read_delay_s: float = 0.002  # the angle read is this old when the host gets it

    @property
    def resolution_deg(self) -> float:
        return 360.0 / self.counts_per_rev


class SimMotor:
    """Velocity-mode servo; `step(dt)` advances it, `angle_deg` is the encoder reading."""

    def __init__(self, spec: MotorSpec = MotorSpec(), angle_deg: float = 0.0) -> None:
        self.spec = spec
        self.true_angle_deg = angle_deg
        self.velocity_deg_s = 0.0
        self.command_deg_s = 0.0  # the command in effect
        self._t = 0.0  # time the motor has been stepped to
        self._sent: deque[tuple[float, float]] = deque()  # (takes effect at, command) on the bus
        self._angles: deque[tuple[float, float]] = deque()  # (time, true angle) of the last steps, for the late read

    def command(self, omega_deg_s: float) -> None:
        """Send a velocity command: it takes effect `command_delay_s` from now."""
        if not math.isfinite(omega_deg_s):
            raise ValueError(f"velocity command must be finite, got {omega_deg_s}")
        omega = max(-self.spec.max_speed_deg_s, min(self.spec.max_speed_deg_s, omega_deg_s))
        if self.spec.command_delay_s <= 0.0:
            self.command_deg_s = omega
        else:
            self._sent.append((self._t + self.spec.command_delay_s - 1e-9, omega))

    def step(self, dt: float) -> None:
        spec = self.spec
        self._t += dt
        sent = self._sent
        while sent and sent[0][0] <= self._t:
            self.command_deg_s = sent.popleft()[1]
        want = (self.command_deg_s - self.velocity_deg_s) * (1.0 - math.exp(-dt / spec.lag_s))
        limit = spec.accel_deg_s2 * dt
        self.velocity_deg_s += max(-limit, min(limit, want))
        angle = self.true_angle_deg + self.velocity_deg_s * dt
        if angle <= spec.min_deg or angle >= spec.max_deg:
            angle = max(spec.min_deg, min(spec.max_deg, angle))
            self.velocity_deg_s = 0.0  # against an end stop
        self.true_angle_deg = angle
        # The angles of the last `read_delay_s` and one step before, for the late read (any step size).
        angles = self._angles
        angles.append((self._t, angle))
        while len(angles) > 2 and angles[1][0] <= self._t - spec.read_delay_s:
            angles.popleft()

    def pending_s(self) -> float | None:
        """Time until the next command on the bus takes effect (None: nothing on the bus)."""
        return self._sent[0][0] - self._t if self._sent else None

    @property
    def angle_deg(self) -> float:
        """The encoder reading the host gets: the angle `read_delay_s` ago, rounded to whole counts."""
        res = self.spec.resolution_deg
        angles, late = self._angles, self._t - self.spec.read_delay_s
        if len(angles) < 2 or angles[0][0] >= late:
            angle = angles[0][1] if angles else self.true_angle_deg
        else:  # between the two oldest kept steps
            (t0, a0), (t1, a1) = angles[0], angles[1]
            angle = a0 + (a1 - a0) * (late - t0) / (t1 - t0)
        return round(angle / res) * res
