"""Liquid in the tilted source container: ladle-model outflow over the lip, glugging in bottles.

Model (the tilting-ladle model of Noda, Terashima et al.; README, "The simulated rig"):
- State: the liquid volume V and the surface tilt theta_s (`surface.SurfaceMode`, the first
  sloshing mode; theta_s = theta when the surface dynamics are off). The head above the lowest lip
  point follows from the tilt tables at theta_s, h = E^-1(V - V_s(theta_s)), so rotating back
  raises V_s and lowers h, but a head present keeps flowing until it is gone: after-flow (the
  ladle model A dh/dt = -q - dV_s/dtheta omega), and the sloshing surface runs on after a reversal.
- Flow over the lip: Torricelli per strip of the opening, q_in = c G_in(theta, h), c = lip_cd
  (0.6 sharp .. 0.95 rounded; a round rim gives q ~ h^2, wide openings h^1.5). Viscous liquids are
  limited by the Nusselt film flux over the lip, q_v = G_visc(theta, h) / nu, blended as
  1/q = 1/q_in + 1/q_v (Re = sqrt(g) h^1.5 / nu is ~1 for syrup at a 5 mm head). A step's
  outflow is the flow at its midpoint head (second order: the result hardly depends on the step).
- Capillary hold-back, hysteretic: flow starts when h exceeds the capillary length sqrt(sigma/rho g)
  (2.7 mm for water, hence a start-up burst) and stops when h falls below `STOP_FRACTION` of it,
  leaving a few mm standing above the lip.
- Bottles (`Container.is_bottle`): once the head stands a breakthrough margin above the top of the
  mouth, no air can enter over the stream and the bottle glugs, a cycle of two phases:
  liquid: the neck's liquid column (length L_n, the narrow part of the profile) accelerates from
  rest toward the orifice flow under the effective head h_eff = h + dp / (rho g), with the
  inertial time constant tau = c^2 L_n / sqrt(2 g h_eff); the isothermal headspace (p V_air = const)
  expands, and when the suction has brought h_eff down to the breakthrough margin above the top of
  the mouth (the step's outflow is capped exactly there) air breaks in;
  air: a bubble of ~(pi/6) D_N^3 enters at the Taylor-bubble rate A_N 0.45 sqrt(g D_N) (Dumitrescu
  1943; faster in inclined tubes, Bendiksen 1984), until it is in or the headspace is back at the
  atmosphere. In a tilted neck the bubble rides along its top while the liquid runs out beneath
  it, so the column is not stopped dead: it runs down over its relaxation time, still pouring.
  (Stopped dead, every tiny break-in just after the mouth seals, where a glug's suction budget is
  a few hundredths of a mL, restarted the column from rest: the flow fell from the open mouth's
  91 mL/s to 8 mL/s for half a second, a trickle.) The relaxation rate is the inertial one plus
  Poiseuille's viscous 32 nu / D_N^2: ~86 ms for water in the wine bottle's neck, ~8 ms for
  syrup. The orifice flow the column accelerates toward is capped at the neck's flooding limit,
  an empirical bound (an open mouth's stream is capped there too, below).
  So in the wine and blue bottles the flow pulses at ~7.5 Hz, a few mL per glug (syrup's down to
  nothing between glugs, water's to about half); a wider or shorter neck breaks in more often
  (the water bottle's at 15-20 Hz; the small and fat bottles' every few ms, a near-steady stream).
  The mean lies in k sqrt(g) D_N^2.5 with k ~ 0.1-0.3 (Schwefler et al. 2023): a steadily tilted
  bottle always glugs, it never trickles. The breakthrough margin is the head a counter-current
  bubble needs, Fr^2 D_N / 2.
  Before the mouth is sealed, air comes in over the stream through the same neck, at the rate the
  liquid leaves: the stream is capped at the neck's counter-current flooding limit (Wallis 1969,
  sqrt(j_g*) + sqrt(j_l*) = C), `flooding_limit_ml_s`. Without it the Torricelli flow of a nearly
  covered mouth gushed at ~200 mL/s through a 25 mm neck for the half second before the first glug.
"""

from __future__ import annotations

import math

from pourcli.containers import Container, Material
from pourcli.rig.sim.geometry import tilt_tables
from pourcli.rig.sim.surface import SurfaceMode

ATM_PA = 101_325.0
G_M_S2 = 9.81
STOP_FRACTION = 0.6  # flow stops below this fraction of the capillary length (hysteresis)
START_FRACTION = 1.0  # and starts above this fraction of it
# Drift speed of a bubble filling a tube: 0.345 sqrt(g D) vertical (Dumitrescu), up to ~1.6x that in
# inclined tubes (Bendiksen 1984); a pouring neck is inclined, so take a value in between.
TAYLOR_BUBBLE_FROUDE = 0.45
MIN_AIR_ML = 1e-3
STOPPED_ML_S = 0.5  # a neck column slower than this has stopped
MAX_PHASES = 64  # glug phases in one fluid step, at most
AIR_DENSITY_KG_M3 = 1.2
# Wallis's flooding constant for a sharp-edged entry (0.725; 0.88-1.0 with the end effects smoothed):
# a bottle's shoulder meets its neck abruptly.
WALLIS_C = 0.725
NECK_RADIUS_FACTOR = 1.5
# Merged steps (`SimRigConfig.merge_steps`): the slosh mode is integrated exactly at any step and a
# cup's outflow at the midpoint head, so a cup, and a bottle with its surface below the lip, may take
# four of the rig's steps as one; a bottle's glug cycle and its onset keep the fine step.
MERGE_STEPS = 4


def neck_length_mm(container: Container) -> float:
    """Length of the narrow part of the profile below the lip (at least one neck diameter)."""
    limit = NECK_RADIUS_FACTOR * container.lip_radius_mm
    z_start = container.H_mm
    for (z0, r0), (z1, r1) in zip(container.profile_mm[-2::-1], container.profile_mm[:0:-1], strict=True):
        if r0 <= limit:
            z_start = z0
            continue
        z_start = z1 - (z1 - z0) * (limit - r1) / (r0 - r1) if r0 != r1 else z1
        break
    return max(container.H_mm - z_start, 2.0 * container.lip_radius_mm)


def flooding_limit_ml_s(neck_diameter_mm: float, density_g_per_ml: float) -> float:
    """The most liquid a neck passes while the same volume of air comes in against it (mL/s).

    Wallis's flooding line, sqrt(j_g*) + sqrt(j_l*) = C with j_k* = j_k sqrt(rho_k / (g D drho)), at
    equal volume flows (the headspace stays at the atmosphere) and drho ~ rho_l: j = C^2 sqrt(g D) /
    (1 + (rho_g / rho_l)^(1/4))^2, so Q = k sqrt(g) D^2.5 with k = pi/4 C^2 / (1 + (rho_g /
    rho_l)^(1/4))^2 = 0.29 for water: the top of the range 0.1-0.3 in which a glugging bottle's
    mean flow lies (Schwefler et al. 2023). A 25 mm neck: 91 mL/s; a 19 mm wine-bottle neck: 46 mL/s.
    """
    d_m = neck_diameter_mm / 1000.0
    ratio = (AIR_DENSITY_KG_M3 / (1000.0 * density_g_per_ml)) ** 0.25
    k = math.pi / 4.0 * WALLIS_C**2 / (1.0 + ratio) ** 2
    return k * math.sqrt(G_M_S2) * d_m**2.5 * 1e6


class LiquidPool:
    """The liquid in the source container; `step` integrates one step and returns the outflow."""

    def __init__(self, container: Container, material: Material, volume_ml: float, *, slosh: bool = True,
                 surface_factors: tuple[float, float] = (1.0, 1.0)) -> None:
        """`surface_factors`: (frequency, damping) factors of the sloshing mode (`SurfaceMode`)."""
        self.tables = tilt_tables(container)
        self.volume_ml = volume_ml
        self._cd = container.lip_cd
        self._nu = material.kinematic_viscosity_mm2_s
        self._rho_g = 1000.0 * material.density_g_per_ml * G_M_S2  # Pa per m of head
        self._capillary_mm = material.capillary_length_mm
        self._bottle = container.is_bottle
        self.surface = SurfaceMode(container, material, volume_ml, 0.0, *surface_factors) if slosh else None
        neck_m = 2.0 * container.lip_radius_mm / 1000.0
        self._bubble_ml = math.pi / 6.0 * neck_m**3 * 1e6
        self._bubble_rate_ml_s = math.pi / 4.0 * neck_m**2 * TAYLOR_BUBBLE_FROUDE * math.sqrt(G_M_S2 * neck_m) * 1e6
        self._margin_mm = 0.5 * TAYLOR_BUBBLE_FROUDE**2 * neck_m * 1000.0
        self._neck_m = neck_length_mm(container) / 1000.0
        # A viscous column relaxes faster than its inertia alone would let it: Poiseuille's 32 nu / D^2
        self._viscous_rate_s = 32.0 * self._nu / (2.0 * container.lip_radius_mm) ** 2
        self._flood_ml_s = flooding_limit_ml_s(2.0 * container.lip_radius_mm, material.density_g_per_ml)
        self.flowing = False
        # How many of the rig's fluid steps may be taken as one now (`SimRigConfig.merge_steps`).
        self.merge_steps = MERGE_STEPS
        self.head_mm = 0.0
        self.surface_tilt_deg = 0.0
        self.flow_ml_s = 0.0
        self.jet_m_s = 0.0  # exit speed of the stream (sqrt(2 g h_eff))
        self.wetted_width_mm = 0.0
        self.gauge_pa = 0.0  # headspace pressure relative to the atmosphere
        self._air_atm_ml = self.tables.capacity_ml - volume_ml  # air in the headspace, at 1 atm
        self._bubble_left_ml = 0.0  # > 0: a bubble is coming in (the air phase of a glug)
        self._glug_q = 0.0  # the neck column's flow (mL/s)
        self._glug_tau = 0.0  # its relaxation time in the last liquid phase (s)

    def step(self, theta0_deg: float, theta_deg: float, dt: float) -> float:
        """Advance `dt` s while the tilt moves from `theta0_deg` to `theta_deg`; return the outflow (mL)."""
        surface = self.surface
        if surface is not None:
            if self.flowing:  # (only an outflow changes the volume)
                surface.set_volume(self.volume_ml)
            theta_deg = surface.step(theta0_deg, theta_deg, dt, self.flowing)
        self.surface_tilt_deg = theta_deg
        tables = self.tables
        # The rim is round: tilting back pours over the far side.
        i, f, h = tables.head_for(theta_deg if theta_deg >= 0.0 else -theta_deg, self.volume_ml)
        self.head_mm = h
        if self.flowing:
            if h < STOP_FRACTION * self._capillary_mm:
                self.flowing = False
        elif h > START_FRACTION * self._capillary_mm:
            self.flowing = True
        if self._bottle:
            self.merge_steps = MERGE_STEPS if h == 0.0 and not self.flowing else 1
        if not self.flowing:
            if self._bottle:
                self._vent()
            self.flow_ml_s = self.jet_m_s = self.wetted_width_mm = 0.0
            return 0.0
        top = tables.mouth_top_at(i, f) if self._bottle else 0.0
        if self._bottle and h >= top + self._margin_mm:
            q = self._glug(i, f, h, top, dt)
            width = tables.width_at(i, f, h) if q > 0.0 else 0.0
        else:
            if self._bottle:
                self._vent()
            g_in, g_visc, width = tables.lip_flow_at(i, f, h)
            q = self._blend(g_in, g_visc)
            if self._bottle and q > self._flood_ml_s:  # the air coming in against the stream limits it
                q = self._flood_ml_s  # (a thinner stream: air takes part of the mouth; its speed and width stay)
            if not self._bottle and q > 0.0:
                # The midpoint rule: the flow at the head the pool has half-way through the step, so
                # the outflow hardly depends on the step (explicit, it poured ~0.1% more at 1/240 s).
                h_mid = tables.head_for(abs(theta_deg), self.volume_ml - 0.5 * q * dt)[2]
                g_in, g_visc, width = tables.lip_flow_at(i, f, h_mid)
                q = self._blend(g_in, g_visc)
            self.jet_m_s = math.sqrt(0.002 * G_M_S2 * h) if q > 0.0 else 0.0  # sqrt(2 g h), h in mm
        self.wetted_width_mm = width if q > 0.0 else 0.0
        out = q * dt if q * dt < self.volume_ml else self.volume_ml
        self.volume_ml -= out
        self.flow_ml_s = out / dt
        return out

    def _vent(self) -> None:
        self._air_atm_ml = max(self.tables.capacity_ml - self.volume_ml, MIN_AIR_ML)
        self._bubble_left_ml = 0.0
        self._glug_q = 0.0
        self.gauge_pa = 0.0

    def _lip_flow(self, i: int, f: float, h: float) -> float:
        g_in, g_visc = self.tables.lip_integrals_at(i, f, h)
        q_in = self._cd * g_in  # (`_blend`, inlined: the glug asks once per step)
        q_v = g_visc / self._nu
        return q_in * q_v / (q_in + q_v) if q_in > 0.0 and q_v > 0.0 else 0.0

    def _blend(self, g_in: float, g_visc: float) -> float:
        """The lip flow (mL/s) from its integrals: inertial and viscous limits blended, 1/q = 1/q_in + 1/q_v."""
        q_in = self._cd * g_in
        q_v = g_visc / self._nu
        return q_in * q_v / (q_in + q_v) if q_in > 0.0 and q_v > 0.0 else 0.0

    def _glug(self, i: int, f: float, h: float, top: float, dt: float) -> float:
        """One step of the glug cycle; returns the mean liquid flow (mL/s) over the step.

        A phase that ends inside the step hands the rest of the step to the next one (an air phase
        ends where the bubble is in or where the headspace is back at the atmosphere), so the cycle's
        timing does not depend on the step size.
        """
        air_ml = max(self.tables.capacity_ml - self.volume_ml, MIN_AIR_ML)
        left_s = dt
        out_ml = 0.0
        rate = self._bubble_rate_ml_s
        for _ in range(MAX_PHASES):  # a wide neck just sealed breaks in every few ms
            if left_s <= 1e-12:
                break
            if self._bubble_left_ml > 0.0:  # air phase: a bubble comes in along the top of the neck
                q0 = self._glug_q
                used_s = min(self._bubble_left_ml / rate, left_s)
                # The headspace is back at the atmosphere once the air in has made up its deficit and
                # what leaves meanwhile: then there is no suction left to draw the rest of the bubble.
                deficit_ml = air_ml + out_ml - self._air_atm_ml
                at_atm_s = deficit_ml / (rate - q0) if rate > q0 else math.inf
                filled = at_atm_s <= used_s
                used_s = max(0.0, min(used_s, at_atm_s))
                left_s -= used_s
                # The liquid keeps running out beneath the bubble, its column slowing over its
                # relaxation time (exact exponential): a short break-in barely slows it.
                if q0 > 0.0:
                    decay = math.exp(-used_s / self._glug_tau)
                    out_ml += q0 * self._glug_tau * (1.0 - decay)
                    self._glug_q = q0 * decay
                if self._glug_q < STOPPED_ML_S:
                    self._glug_q = self.jet_m_s = 0.0
                entered = rate * used_s
                p_abs = ATM_PA * self._air_atm_ml / (air_ml + out_ml)
                self._bubble_left_ml -= entered
                self._air_atm_ml = min(self._air_atm_ml + entered * p_abs / ATM_PA, air_ml + out_ml)
                if filled or self._bubble_left_ml <= 1e-12 or self._air_atm_ml >= air_ml + out_ml:
                    self._bubble_left_ml = 0.0
                continue
            air = air_ml + out_ml
            p_abs = ATM_PA * self._air_atm_ml / air
            h_eff = h + 1000.0 * (p_abs - ATM_PA) / self._rho_g
            # Air breaks in once the suction brings h_eff down to the margin above the top of the
            # mouth: the outflow that gets it there, from the isothermal headspace, bounds the phase.
            p_break = ATM_PA - self._rho_g * (h - top - self._margin_mm) / 1000.0
            to_break_ml = ATM_PA * self._air_atm_ml / p_break - air
            if to_break_ml <= 1e-9:
                self._bubble_left_ml = self._bubble_ml
                continue
            # The neck column accelerates toward the orifice flow (exact exponential over the time left),
            # bounded by the neck's flooding limit: its liquid and air take turns in one neck, so its
            # pulses are capped like an open mouth's stream (an empirical bound, Schwefler et al. 2023).
            q_orifice = min(self._lip_flow(i, f, h_eff), self._flood_ml_s)
            jet = math.sqrt(0.002 * G_M_S2 * max(h_eff, 0.0))  # sqrt(2 g h_eff), h_eff in mm
            # relaxation rate: inertial (sqrt(2 g h) / (c^2 L)) plus viscous (32 nu / D^2)
            tau = self._glug_tau = 1.0 / (max(jet, 1e-3) / (self._cd * self._cd * self._neck_m) + self._viscous_rate_s)
            q_new = q_orifice + (self._glug_q - q_orifice) * math.exp(-left_s / tau)
            q = 0.5 * (self._glug_q + q_new)
            self.jet_m_s = jet
            if q * left_s < to_break_ml:
                out_ml += q * left_s
                self._glug_q = q_new
                break
            used_s = to_break_ml / q  # the phase ends inside the step: air breaks in
            self._glug_q = q_new
            out_ml += to_break_ml
            left_s -= used_s
            self._bubble_left_ml = self._bubble_ml
        self.gauge_pa = ATM_PA * self._air_atm_ml / (air_ml + out_ml) - ATM_PA
        return out_ml / dt
