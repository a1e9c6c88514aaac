"""Liquid in the tilted source container: ladle-model outflow over the lip, glugging in bottles.

Model (the tilting-ladle outflow model of Noda, Terashima et al.; Torricelli over the lip):
- State: the liquid volume V. The head above the lowest lip point follows from the tilt tables,
  h = E^-1(V - V_s(theta)), so rotating back raises V_s and lowers h, but a head present keeps
  flowing until it is gone: after-flow (the ladle model A dh/dt = -q - dV_s/dtheta omega).
- Flow over the lip: Torricelli per strip of the opening, q_in = c G_in(theta, h), c = lip_cd
  (0.6 sharp .. 0.95 rounded; a round rim gives q ~ h^2, wide openings h^1.5). Viscous liquids are
  limited by the Nusselt film flux over the lip, q_v = G_visc(theta, h) / nu, blended as
  1/q = 1/q_in + 1/q_v (Re = sqrt(g) h^1.5 / nu is ~1 for syrup at a 5 mm head).
- Capillary hold-back, hysteretic: flow starts when h exceeds the capillary length sqrt(sigma/rho g)
  (2.7 mm for water, hence a start-up burst) and stops when h falls below `STOP_FRACTION` of it,
  leaving a few mm standing above the lip.
- Bottles (`Container.is_bottle`): once the head covers the whole mouth, no air can enter over the
  stream. The headspace is isothermal (p V_air = const) and its suction lowers the driving head,
  h_eff = h + dp / (rho g). When h_eff falls to the top of the mouth, a bubble of ~(pi/6) D_N^3
  enters at the Taylor-bubble rate A_N * 0.45 sqrt(g D_N) (Dumitrescu, inclined), blocking the liquid while
  it passes: flow comes in glugs and its mean is capped near k sqrt(g) D_N^2.5 (Schwefler et al.
  2023). A mouth not fully covered vents freely (dp = 0).
"""

from __future__ import annotations

import math

from pourcli.containers import Container, Material
from pourcli.rig.sim.geometry import tilt_tables

ATM_PA = 101_325.0
G_M_S2 = 9.81
STOP_FRACTION = 0.6  # flow stops below this fraction of the capillary length (hysteresis)
START_FRACTION = 1.0  # and starts above this fraction of it
# Drift speed of a bubble filling a tube: 0.345 sqrt(g D) vertical (Dumitrescu), up to ~1.6x that in
# inclined tubes (Bendiksen 1984); a pouring neck is inclined, so take a value in between.
TAYLOR_BUBBLE_FROUDE = 0.45
MIN_AIR_ML = 1e-3


class LiquidPool:
    """The liquid in the source container; `step` integrates one substep and returns the outflow."""

    def __init__(self, container: Container, material: Material, volume_ml: float) -> None:
        self.tables = tilt_tables(container)
        self.volume_ml = volume_ml
        self._cd = container.lip_cd
        self._nu = material.kinematic_viscosity_mm2_s
        self._rho_kg_m3 = 1000.0 * material.density_g_per_ml
        self._capillary_mm = material.capillary_length_mm
        self._bottle = container.is_bottle
        neck_m = 2.0 * container.lip_radius_mm / 1000.0
        self._bubble_ml = math.pi / 6.0 * neck_m**3 * 1e6
        self._bubble_rate_ml_s = math.pi / 4.0 * neck_m**2 * TAYLOR_BUBBLE_FROUDE * math.sqrt(G_M_S2 * neck_m) * 1e6
        self.flowing = False
        self.head_mm = 0.0
        self.flow_ml_s = 0.0
        self.jet_m_s = 0.0  # exit speed of the stream (sqrt(2 g h_eff))
        self.wetted_width_mm = 0.0
        self.gauge_pa = 0.0  # headspace pressure relative to the atmosphere
        self._air_atm_ml = self.tables.capacity_ml - volume_ml  # air in the headspace, at 1 atm
        self._bubble_left_ml = 0.0

    def step(self, theta_deg: float, dt: float) -> float:
        """Advance `dt` seconds at tilt `theta_deg`; return the volume (mL) that left over the lip."""
        tables = self.tables
        theta = abs(theta_deg)  # the rim is round: tilting back pours over the far side
        air_ml = max(tables.capacity_ml - self.volume_ml, MIN_AIR_ML)
        h = tables.head_mm(theta, self.volume_ml - tables.retained_ml(theta))
        self.head_mm = h
        if self.flowing and h < STOP_FRACTION * self._capillary_mm:
            self.flowing = False
        elif not self.flowing and h > START_FRACTION * self._capillary_mm:
            self.flowing = True
        top = tables.mouth_top_mm(theta)
        if not self.flowing or not self._bottle or h < top:
            self._vent(air_ml)
            q = self._lip_flow(theta, h) if self.flowing else 0.0
            self.jet_m_s = math.sqrt(2.0 * G_M_S2 * h / 1000.0) if q > 0.0 else 0.0
        else:
            q = self._sealed_neck_flow(theta, h, top, air_ml, dt)
        self.wetted_width_mm = tables.wetted_width_mm(theta, h) if q > 0.0 else 0.0
        out = min(q * dt, self.volume_ml)
        self.volume_ml -= out
        self.flow_ml_s = out / dt
        return out

    def _vent(self, air_ml: float) -> None:
        self._air_atm_ml = air_ml
        self._bubble_left_ml = 0.0
        self.gauge_pa = 0.0

    def _lip_flow(self, theta: float, h: float) -> float:
        q_in = self._cd * self.tables.inertial_ml_s(theta, h)
        q_v = self.tables.viscous_ml_s(theta, h) / self._nu
        return q_in * q_v / (q_in + q_v) if q_in > 0.0 and q_v > 0.0 else 0.0

    def _sealed_neck_flow(self, theta: float, h: float, top: float, air_ml: float, dt: float) -> float:
        """Glugging: liquid out under headspace suction, alternating with bubbles coming in."""
        p_abs = ATM_PA * self._air_atm_ml / air_ml
        self.gauge_pa = p_abs - ATM_PA
        rho_g = self._rho_kg_m3 * G_M_S2
        h_eff = h + 1000.0 * self.gauge_pa / rho_g
        if self._bubble_left_ml > 0.0:
            entered = min(self._bubble_left_ml, self._bubble_rate_ml_s * dt)
            self._bubble_left_ml -= entered
            self._air_atm_ml += entered
            self.jet_m_s = 0.0
            return 0.0  # the bubble fills the neck
        if h_eff <= top:
            self._bubble_left_ml = self._bubble_ml
            self.jet_m_s = 0.0
            return 0.0
        # Cap the outflow at what brings the suction to the stall point within this substep, so the
        # stiff headspace (a few mL of air in a nearly full bottle) cannot overshoot.
        to_stall_ml = (h_eff - top) / 1000.0 * rho_g / p_abs * air_ml
        self.jet_m_s = math.sqrt(2.0 * G_M_S2 * h_eff / 1000.0)
        return min(self._lip_flow(theta, h_eff), to_stall_ml / dt)
