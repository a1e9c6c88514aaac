"""A "real" rig for the digital-twin tests: the simulator's physics with parameters of its own.

Unlike `PouringWorld` (the liquid alone), the emulated devices here sit on the whole chain the
simulated rig models: the liquid over a lip of its own discharge coefficient and capillary
hold-back, the lip film, a stream falling its own drop height, and a scale platform with its own
dynamics, nonlinearity, noise and a pure delay (a balance's filter). Time is the wall clock: the
physics is stepped in 1 ms substeps up to now whenever the scale emulator asks for a value, at the
tilt the motor emulator has (interpolated since the last call).
"""

from __future__ import annotations

import math
import threading
import time
from bisect import bisect_right
from dataclasses import dataclass, field, replace

import numpy as np

from emulators.dynamixel import DynamixelEmulator
from pourcli.containers import Container, Material
from pourcli.rig.sim.film import LipFilm
from pourcli.rig.sim.liquid import LiquidPool
from pourcli.rig.sim.scale import LinkSpec, ScaleSpec, SimScale
from pourcli.rig.sim.stream import G_M_S2, Stream

SUBSTEP_S = 0.001


@dataclass(frozen=True)
class RealRig:
    """How this rig differs from the simulator's defaults."""

    lip_cd: float = 0.62
    surface_tension_N_m: float = 0.12  # capillary length 3.5 mm for water
    drop_mm: float = 200.0
    motor_lag_s: float = 0.08
    # A balance: a slow platform and filter, then a pure delay; the serial link is the emulator's own.
    scale: ScaleSpec = field(default_factory=lambda: ScaleSpec(
        name="real", natural_hz=4.0, damping=0.8, filter_tau_s=(0.05,), nonlinearity=0.0, noise_g=0.05,
        resolution_g=0.01, link=LinkSpec(usb_frame_s=0.0)))
    scale_delay_s: float = 0.1

    @property
    def scale_lag_s(self) -> float:
        """The balance's lag as a whole: the pure delay, the low-pass and the platform's group delay."""
        s = self.scale
        return self.scale_delay_s + sum(s.filter_tau_s) + 2.0 * s.damping / (2.0 * math.pi * s.natural_hz)


class RigWorld:
    def __init__(self, motor: DynamixelEmulator, container: Container, material: Material, rig: RealRig,
                 cup_g: float = 85.0, seed: int = 0) -> None:
        self.motor, self.rig, self.cup_g = motor, rig, cup_g
        self.container = replace(container, lip_cd=rig.lip_cd)
        self.material = replace(material, surface_tension_N_m=rig.surface_tension_N_m)
        self.density = material.density_g_per_ml
        self.upright_motor_deg = motor.position_deg()
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self.refill(1.0)

    def refill(self, initial_ml: float) -> None:
        """A fresh source container of `initial_ml`, and the receiver emptied (the cup stays on the
        scale) with the balance settled again, as a person would wait before the next pour."""
        with self._lock:
            self.pool = LiquidPool(self.container, self.material, initial_ml)
            self.film = LipFilm(self.container, self.material)
            self.stream = Stream(self.rig.drop_mm)
            self.received_g = 0.0
            self._t = time.monotonic()
            self._theta = max(0.0, self.tilt_deg())
            self._scale = SimScale(self.rig.scale, self._rng.spawn(1)[0], self.cup_g)
            self._times = [self._t]  # the delay line: every reading of the last seconds, and its time
            self._readings = [self.cup_g]

    def tilt_deg(self) -> float:
        return self.motor.position_deg() - self.upright_motor_deg

    @property
    def poured_g(self) -> float:
        """What landed in the receiver (the truth the scale reports, late and filtered)."""
        return self.received_g

    def scale_g(self) -> float:
        with self._lock:
            now = time.monotonic()
            theta_now = max(0.0, self.tilt_deg())
            n = int((now - self._t) / SUBSTEP_S)
            loads = np.empty(n)
            theta = self._theta
            for k in range(n):
                theta0, theta = theta, self._theta + (theta_now - self._theta) * (k + 1) / n
                t = self._t + (k + 1) * SUBSTEP_S
                out_g = self.film.step(self.pool.step(theta0, theta, SUBSTEP_S) * self.density,
                                       self.pool.wetted_width_mm, SUBSTEP_S)
                self.stream.release(t, out_g, self.pool.jet_m_s * max(0.0, -math.cos(math.radians(theta))),
                                    SUBSTEP_S)
                landed, momentum = self.stream.land(t)
                self.received_g += landed
                loads[k] = self.cup_g + self.received_g + momentum / (G_M_S2 * SUBSTEP_S)
            if n:
                self._times += (self._t + SUBSTEP_S * np.arange(1, n + 1)).tolist()
                self._readings += self._scale.sample(loads, math.inf)[1].tolist()
                self._t += n * SUBSTEP_S
                self._theta = theta_now
                if len(self._times) > 5000:  # keep the last seconds
                    del self._times[:-3000], self._readings[:-3000]
            k = bisect_right(self._times, now - self.rig.scale_delay_s)
            return self._readings[max(0, k - 1)]
