"""The physical coupling between emulated devices: the motor tilts a container, liquid flows onto the scale.

The liquid is the simulator's own `LiquidPool` (pourcli.rig.sim), stepped in real time from the
motor emulator's shaft angle; the scale emulator reads `poured_g()` plus the receiving cup.
"""

from __future__ import annotations

import threading
import time

from emulators.dynamixel import DynamixelEmulator
from pourcli.containers import Container, Material
from pourcli.rig.sim.liquid import LiquidPool

SUBSTEP_S = 0.002


class PouringWorld:
    def __init__(self, motor: DynamixelEmulator, container: Container, material: Material, initial_ml: float,
                 direction: int = 1, cup_g: float = 85.0) -> None:
        self.motor, self.direction, self.cup_g = motor, direction, cup_g
        self.density = material.density_g_per_ml
        self.pool = LiquidPool(container, material, initial_ml)
        self.upright_motor_deg = motor.position_deg()
        self._poured_ml = 0.0
        self._theta = 0.0  # the tilt at the last step
        self._t = time.monotonic()
        self._lock = threading.Lock()

    def tilt_deg(self) -> float:
        return self.direction * (self.motor.position_deg() - self.upright_motor_deg)

    def scale_g(self) -> float:
        """What stands on the scale now: the cup and the liquid poured so far."""
        with self._lock:
            now = time.monotonic()
            theta = max(0.0, self.tilt_deg())
            while self._t < now:
                dt = min(SUBSTEP_S, now - self._t)
                self._poured_ml += self.pool.step(self._theta, theta, dt)
                self._theta = theta
                self._t += dt
            return self.cup_g + self._poured_ml * self.density
