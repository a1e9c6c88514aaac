"""The moving free surface: the liquid's first sloshing mode as a damped pendulum on the tilt.

Model. The liquid surface is a plane whose tilt in the container frame, theta_s, is pulled toward
the container tilt theta (a level surface) by the container's first sloshing mode, the standard
equivalent-pendulum reduced-order model (Abramson 1966, NASA SP-106; Ibrahim 2005, Liquid
Sloshing Dynamics):

    theta_s'' + 2 zeta w1 theta_s' + w1^2 (theta_s - theta) = 0,
    w1^2 = (g xi / R) tanh(xi h / R),  xi = 1.8412 (first zero of J1'),

with R the radius of the surface and h the fill depth of the upright container (the mode of an
upright cylinder, applied to the tilted one). theta_s' is the surface moving relative to the walls,
which is what the wall boundary layers damp: zeta = ZETA_FLOOR + C_BL sqrt(nu / (w1 R^2))
(Stokes-layer damping, Case & Parkinson 1957, of order 0.01 for water) + nu k^2 / w1 (bulk viscous
decay of a wave of wavenumber k = xi / R, Lamb 1932, section 348); a 2000 cP syrup comes out near
critical damping: it hardly sloshes and lags the tilt instead. While liquid pours over the lip the
crest of the wave leaves with it, a strong extra damping (`ZETA_POURING`, a modelling choice: the
surface then lags instead of ringing). The pivot's lever arm on the pitch acceleration is neglected.

So flow lags a changing tilt, the surface runs on toward the lip for about a quarter period
(~80 ms in a cup) after a fast reversal, and a sudden stop sloshes at f1 ~ 3 Hz.

Integration is exact for a tilt moving linearly over each step (the motor's angle at both ends):
with e = theta_s - theta and the step's tilt rate W, e'' + 2 zeta w1 e' + w1^2 e = -2 zeta w1 W,
a constant-coefficient system stepped by its 2x2 matrix exponential, stable at any step.
"""

from __future__ import annotations

import math

import numpy as np

from pourcli.containers import Container, Material

G_MM_S2 = 9810.0
XI_11 = 1.8412
ZETA_FLOOR = 0.005  # contact-line and surface-film losses of a clean water surface
C_BL = 4.0  # Stokes-layer coefficient: water ~0.02-0.03 in a cup, syrup near critical damping
REFRESH_FRACTION = 0.02  # recompute w1 when the volume changed by this fraction
# While liquid leaves over the lip the wave's crest leaves with it: the outflow absorbs the mode.
ZETA_POURING = 0.3


def mode_omega(radius_mm: float, depth_mm: float) -> float:
    """First sloshing mode of an upright cylinder (rad/s)."""
    return math.sqrt(G_MM_S2 * XI_11 / radius_mm * math.tanh(XI_11 * depth_mm / radius_mm))


def damping_ratio(nu_mm2_s: float, omega: float, radius_mm: float) -> float:
    k = XI_11 / radius_mm
    return ZETA_FLOOR + C_BL * math.sqrt(nu_mm2_s / (omega * radius_mm**2)) + nu_mm2_s * k * k / omega


def _transition(omega: float, zeta: float, dt: float) -> tuple[float, float, float, float]:
    """exp(A dt) for A = [[0, 1], [-w^2, -2 zeta w]] (under-, critically and over-damped)."""
    mu = -zeta * omega
    s2 = mu * mu - omega * omega
    if s2 < -1e-12:
        s = math.sqrt(-s2)
        c, sn = math.cos(s * dt), math.sin(s * dt) / s
    elif s2 > 1e-12:
        s = math.sqrt(s2)
        c, sn = math.cosh(s * dt), math.sinh(s * dt) / s
    else:
        c, sn = 1.0, dt
    e = math.exp(mu * dt)
    # exp(A dt) = e^(mu dt) [c I + sn (A - mu I)]
    return e * (c - sn * mu), e * sn, -e * sn * omega * omega, e * (c + sn * (-2.0 * zeta * omega - mu))


class SurfaceMode:
    """The surface tilt theta_s (degrees, container frame) of the liquid in one container."""

    def __init__(self, container: Container, material: Material, volume_ml: float, theta_deg: float = 0.0,
                 frequency_factor: float = 1.0, damping_factor: float = 1.0) -> None:
        """`frequency_factor`, `damping_factor` scale w1 and zeta from the formulas (a twin fits them)."""
        self._frequency_factor, self._damping_factor = frequency_factor, damping_factor
        z = np.linspace(0.0, container.H_mm, 301)
        r = container.radius_at(z)
        area = math.pi * r**2
        self._z = z
        self._r = r
        self._cum_ml = np.concatenate([[0.0], np.cumsum(0.5 * (area[1:] + area[:-1]) * np.diff(z))]) / 1000.0
        self._nu = material.kinematic_viscosity_mm2_s
        self.theta_s = theta_deg
        self.rate_deg_s = 0.0
        self._volume_ml = -1.0
        self.omega = self.zeta = 0.0
        # Transition matrices by step size (the rig takes two sizes): (at rest, pouring)
        self._matrices: dict[float, tuple[tuple[float, ...], tuple[float, ...]]] = {}  # steppers by step size
        self.set_volume(volume_ml)

    def set_volume(self, volume_ml: float) -> None:
        """Re-derive the mode from the fill (cheap unless the volume moved by a few percent)."""
        if abs(volume_ml - self._volume_ml) <= REFRESH_FRACTION * self._volume_ml:
            return
        self._volume_ml = volume_ml
        depth = float(np.interp(volume_ml, self._cum_ml, self._z))
        radius = float(np.interp(depth, self._z, self._r))
        self.omega = mode_omega(radius, max(depth, 1.0)) * self._frequency_factor
        self.zeta = damping_ratio(self._nu, self.omega, radius) * self._damping_factor
        self._matrices.clear()  # stale

    def _stepper(self, zeta: float, dt: float) -> tuple[float, float, float, float, float]:
        """exp(A dt) and the steady lag per unit tilt rate, 2 zeta / w1, at damping `zeta`."""
        return (*_transition(self.omega, zeta, dt), 2.0 * zeta / self.omega)

    def step(self, theta0_deg: float, theta1_deg: float, dt: float, pouring: bool = False) -> float:
        """Advance over a step in which the tilt moves linearly from theta0 to theta1; return theta_s.

        `pouring`: liquid is leaving over the lip, which adds `ZETA_POURING` to the damping.
        """
        matrices = self._matrices.get(dt)
        if matrices is None:
            matrices = self._matrices[dt] = (self._stepper(self.zeta, dt), self._stepper(self.zeta + ZETA_POURING, dt))
        m00, m01, m10, m11, lag = matrices[pouring]
        w = (theta1_deg - theta0_deg) / dt
        offset = lag * w  # the steady lag behind a tilt moving at w
        u = self.theta_s - theta0_deg + offset
        ud = self.rate_deg_s - w
        u, ud = m00 * u + m01 * ud, m10 * u + m11 * ud
        self.theta_s = theta1_deg + u - offset
        self.rate_deg_s = ud + w
        return self.theta_s
