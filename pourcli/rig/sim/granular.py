"""Grains in the tilted source container: repose-angle onset, avalanche pulses, Beverloo flow.

Model (the repose-angle onset and Beverloo's discharge law, W = C rho_b sqrt(g) (D - k d)^(5/2)):
- The grain surface is a plane at slope alpha to the horizontal (descending toward the lip). While
  the pile is stuck the surface turns with the container (alpha follows theta). Once alpha passes
  the static angle of repose `repose_deg` the surface avalanches and relaxes toward the dynamic
  angle `repose_dynamic_deg` at `avalanche_deg_s` (never standing steeper than `repose_deg`); then
  it sticks again. Slow tilting therefore gives stick-slip pulses, fast tilting a continuous flow,
  and flow starts only past the repose angle (about theta_c + theta_d).
- A sloped surface in a container tilted by theta is a level surface in one tilted by
  theta_e = theta - alpha, so the liquid tilt tables give the grains standing above the lip and
  their depth h over it.
- Flow only while the surface avalanches (a stuck pile holds what stands above the lip until the
  next avalanche), at the Beverloo rate for a slot: a weir-like
  integral over the opening with the depth reduced by the empty annulus k d,
  W = C rho_b G_in(theta_e, h - k d) (C ~ 0.58, k ~ 1.5; independent of the fill height).
- Rotating back unloads the slope at once: the avalanche jams and flow stops with no after-flow.
"""

from __future__ import annotations

from pourcli.containers import Container, Material
from pourcli.rig.sim.geometry import tilt_tables


class GrainPile:
    """The grains in the source container; `step` integrates one substep and returns the outflow."""

    def __init__(self, container: Container, material: Material, volume_ml: float) -> None:
        self.tables = tilt_tables(container)
        self.volume_ml = volume_ml
        self._repose = material.repose_deg
        self._repose_dynamic = material.repose_dynamic_deg
        self._relax_deg_s = material.avalanche_deg_s
        self._c = material.beverloo_c
        self._annulus_mm = material.beverloo_k * material.grain_d_mm
        self.slope_deg = 0.0  # alpha: surface slope to the horizontal (starts level, upright)
        self.avalanching = False
        self.head_mm = 0.0
        self.flow_ml_s = 0.0
        self.jet_m_s = 0.0
        self.wetted_width_mm = 0.0
        self._last_theta: float | None = None

    @property
    def flowing(self) -> bool:
        return self.flow_ml_s > 0.0

    def step(self, theta_deg: float, dt: float) -> float:
        """Advance `dt` seconds at tilt `theta_deg`; return the volume (mL) that left over the lip."""
        dtheta = 0.0 if self._last_theta is None else theta_deg - self._last_theta
        self._last_theta = theta_deg
        if self.avalanching:
            # The surface relaxes, but can never stand steeper than the static repose angle: tilting
            # faster than it relaxes keeps the slope pinned there (continuous flow instead of pulses).
            self.slope_deg = min(self.slope_deg + dtheta - self._relax_deg_s * dt, self._repose)
            if dtheta < 0.0:  # rotating back jams the flowing layer
                self.avalanching = False
            elif self.slope_deg <= self._repose_dynamic:
                self.avalanching = False
                self.slope_deg = self._repose_dynamic
        else:
            self.slope_deg += dtheta
            if self.slope_deg >= self._repose and dtheta > 0.0:
                self.avalanching = True
        theta_e = abs(theta_deg - self.slope_deg)
        excess = self.volume_ml - self.tables.retained_ml(theta_e)
        self.head_mm = self.tables.head_mm(theta_e, excess)
        q = 0.0
        if self.avalanching and excess > 0.0:
            q = self._c * self.tables.inertial_ml_s(theta_e, self.head_mm - self._annulus_mm)
        out = min(q * dt, self.volume_ml, max(excess, 0.0))
        self.volume_ml -= out
        self.flow_ml_s = out / dt
        return out
