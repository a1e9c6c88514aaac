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
        self._angles: list[tuple[float, float]] = []  # (time, true angle) of the last steps, for the late read
        # The spec's figures as plain attributes: the steps read them several times per tick.
        self._lag_s, self._accel = spec.lag_s, spec.accel_deg_s2
        self._min_deg, self._max_deg = spec.min_deg, spec.max_deg
        self._read_delay_s, self._resolution_deg = spec.read_delay_s, spec.resolution_deg
        self._max_speed, self._command_delay_s = spec.max_speed_deg_s, spec.command_delay_s

    def command(self, omega_deg_s: float) -> None:
        """Send a velocity command: it takes effect `command_delay_s` from now."""
        if not math.isfinite(omega_deg_s):
            raise ValueError(f"velocity command must be finite, got {omega_deg_s}")
        top = self._max_speed
        omega = -top if omega_deg_s < -top else top if omega_deg_s > top else omega_deg_s
        if self._command_delay_s <= 0.0:
            self.command_deg_s = omega
        else:
            self._sent.append((self._t + self._command_delay_s - 1e-9, omega))

    def advance(self, dt: float, n: int = 1) -> None:
        """`n` steps of `dt`; one in which a command on the bus takes effect is split where it does.

        The steps before the next command are taken at once (`_run`): the same recurrence, summed.
        """
        sent = self._sent
        while n > 0:
            wait = sent[0][0] - self._t if sent else math.inf
            if 0.0 < wait < dt:
                self._step(wait)
                self._step(dt - wait)
                n -= 1
                continue
            if n == 1:
                self._step(dt)
                break
            m = n if wait > n * dt else max(1, int(wait / dt))  # the steps before the command's
            self._run(dt, m)
            n -= m
        self._trim()

    def _run(self, dt: float, m: int) -> None:
        """`m` steps of `dt` in which no command lands, in closed form where nothing clamps.

        Each step's lag v' = v + g (c - v) leaves the error e = c - v times r = 1 - g, so after k
        steps v_k = c - e r^k and the angle has grown by dt sum v_k = dt (k c - e r (1 - r^k) / g):
        `_step`'s arithmetic, summed (equal to rounding). Past the acceleration limit, near an end
        stop, or with a late read longer than a step, it steps.
        """
        c, v, angle = self.command_deg_s, self.velocity_deg_s, self.true_angle_deg
        e = c - v
        gain = 1.0 - math.exp(-dt / self._lag_s)
        reach = m * dt * max(abs(v), abs(c))
        if (m < 2 or abs(e * gain) > self._accel * dt or self._read_delay_s > dt
                or angle - reach <= self._min_deg or angle + reach >= self._max_deg):
            for _ in range(m):
                self._step(dt)
            return
        r = 1.0 - gain
        rm1 = r ** (m - 1)
        t0 = self._t
        before = angle + dt * ((m - 1) * c - e * r * (1.0 - rm1) / gain)  # after m - 1 steps
        self.true_angle_deg = angle + dt * (m * c - e * r * (1.0 - rm1 * r) / gain)
        if e != 0.0:
            self.velocity_deg_s = c - e * rm1 * r
        self._t = t0 + m * dt
        # The late read needs the last two step ends only (read_delay_s <= dt).
        self._angles += ((t0 + (m - 1) * dt, before), (self._t, self.true_angle_deg))

    def step(self, dt: float) -> None:
        self._step(dt)
        self._trim()

    def _step(self, dt: float) -> None:
        t = self._t = self._t + dt
        sent = self._sent
        while sent and sent[0][0] <= t:
            self.command_deg_s = sent.popleft()[1]
        v = self.velocity_deg_s
        c = self.command_deg_s
        if v != c:  # (at the commanded speed the lag has nothing to do)
            # 1 - exp(-dt / lag) computed each time: cheaper than a cache keyed by the step size
            want = (c - v) * (1.0 - math.exp(-dt / self._lag_s))
            limit = self._accel * dt
            v += limit if want > limit else -limit if want < -limit else want
            self.velocity_deg_s = v
        angle = self.true_angle_deg + v * dt
        if angle <= self._min_deg or angle >= self._max_deg:
            angle = max(self._min_deg, min(self._max_deg, angle))
            self.velocity_deg_s = 0.0  # against an end stop
        self.true_angle_deg = angle
        self._angles.append((t, angle))

    def _trim(self) -> None:
        """Keep the angles of the last `read_delay_s` and one step before, for the late read (any step size)."""
        angles, late = self._angles, self._t - self._read_delay_s
        if len(angles) > 2:
            if angles[-2][0] <= late:  # the usual case: the last step spans the late read
                del angles[:-2]
            else:
                while len(angles) > 2 and angles[1][0] <= late:
                    del angles[0]

    def pending_s(self) -> float | None:
        """Time until the next command on the bus takes effect (None: nothing on the bus)."""
        return self._sent[0][0] - self._t if self._sent else None

    @property
    def angle_deg(self) -> float:
        """The encoder reading the host gets: the angle `read_delay_s` ago, rounded to whole counts."""
        res = self._resolution_deg
        angles, late = self._angles, self._t - self._read_delay_s
        if len(angles) < 2 or angles[0][0] >= late:
            angle = angles[0][1] if angles else self.true_angle_deg
        else:  # between the two oldest kept steps
            (t0, a0), (t1, a1) = angles[0], angles[1]
            angle = a0 + (a1 - a0) * (late - t0) / (t1 - t0)
        return round(angle / res) * res
