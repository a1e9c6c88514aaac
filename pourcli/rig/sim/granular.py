"""Grains in the tilted source container: repose-angle onset, avalanche pulses, Beverloo flow.

Model (angles of repose and the Beverloo law, Beverloo et al. 1961; Mankoc et al. 2007):
- The grain surface is a plane at slope alpha to the horizontal (descending toward the lip). While
  the pile is stuck the surface turns with the container (alpha follows theta). Once alpha passes
  the static angle of repose `repose_deg` the surface avalanches and relaxes toward the dynamic
  angle `repose_dynamic_deg` at `avalanche_deg_s` (never standing steeper than `repose_deg`). Slow
  tilting therefore gives stick-slip pulses, fast tilting a continuous flow, and flow starts only
  past the repose angle (about theta_c + theta_d).
- A sloped surface in a container tilted by theta is a level surface in one tilted by
  theta_e = theta - alpha, so the liquid tilt tables give the grains standing above the lip and
  their depth h over it. A surface gentler than the dynamic slope (after rotating back) keeps at
  most what lies below the brink through the lip at the dynamic slope: theta_e = theta - theta_d.
- Flow while the surface avalanches, at the Beverloo rate for a slot: a weir-like integral over the
  opening with the depth reduced by the empty annulus k d, W = C rho_b G_in(theta_e, h - k d)
  (C ~ 0.58, k ~ 1.5; independent of the fill height). The avalanche ends only once the surface is
  back at the dynamic slope and what stood above the lip has run off (to within h_stop, two
  grains, of the annulus) while the bulk turns with the container: grains above the lip have no wall to hold them,
  so a stopped pile never stands steeper than the dynamic slope above the lip.
- Rotating back unloads the slope, and the flowing layer (~10 grains deep) decelerates over its
  stopping time t_stop = sqrt(10 d / g), a few tens of ms (GDR MiDi 2004): the flow decays like
  exp(-t / t_stop), a short avalanche, not a jam.
"""

from __future__ import annotations

import math

from pourcli.containers import Container, Material
from pourcli.rig.sim.geometry import tilt_tables

LAYER_GRAINS = 10.0  # depth of the flowing layer in grain diameters
STOP_GRAINS = 2.0  # a layer thinner than this many grains stops (h_stop, Pouliquen 1999)
# Phases of the pile: stuck; avalanching with the surface relaxing toward the dynamic slope; running
# off what still stands above the lip (the bulk turning with the container); a flowing layer running
# out after a reversal.
STUCK, RELAXING, RUNOFF, STOPPING = range(4)
STOP_TIMES = 5.0  # the stopping layer's flow decays like exp(-t / t_stop); it is over after this many
# A stuck pile with nothing above the lip may take `MERGE_AT_REST` of the rig's fluid steps as one
# (`SimRigConfig.merge_steps`) while its slope is this far below the repose angle: more than the
# motor's top speed turns it in a merged step. Avalanches and their onsets keep the fine step.
MERGE_MARGIN_DEG = 8.0
MERGE_AT_REST = 4


class GrainPile:
    """The grains in the source container; `step` integrates one step and returns the outflow."""

    def __init__(self, container: Container, material: Material, volume_ml: float) -> None:
        self.tables = tilt_tables(container)
        self.volume_ml = volume_ml
        self._repose = material.repose_deg
        self._repose_dynamic = material.repose_dynamic_deg
        self._relax_deg_s = material.avalanche_deg_s
        self._c = material.beverloo_c
        self._annulus_mm = material.beverloo_k * material.grain_d_mm
        self.slope_deg = 0.0  # alpha: surface slope to the horizontal (starts level, upright)
        self._phase = STUCK
        self._grain_mm = material.grain_d_mm
        self.head_mm = 0.0
        self.flow_ml_s = 0.0
        self.jet_m_s = 0.0
        self.wetted_width_mm = 0.0
        self._stop_time_s = math.sqrt(LAYER_GRAINS * material.grain_d_mm / 9810.0)
        self._stopped_for_s = 0.0  # time since a reversal began stopping the flowing layer
        self.merge_steps = MERGE_AT_REST

    @property
    def flowing(self) -> bool:
        return self.flow_ml_s > 0.0

    def step(self, theta0_deg: float, theta_deg: float, dt: float) -> float:
        """Advance `dt` s while the tilt moves from `theta0_deg` to `theta_deg`; return the outflow (mL)."""
        dtheta = theta_deg - theta0_deg
        phase = self._phase
        if phase == RELAXING:
            if dtheta < 0.0:
                phase = STOPPING
                self._stopped_for_s = 0.0
                self.slope_deg += dtheta
            else:
                # The surface relaxes, but can never stand steeper than the static repose angle: tilting
                # faster than it relaxes keeps the slope pinned there (continuous flow, not pulses).
                slope = min(self.slope_deg + dtheta - self._relax_deg_s * dt, self._repose)
                if slope <= self._repose_dynamic:
                    slope, phase = self._repose_dynamic, RUNOFF
                self.slope_deg = slope
        else:
            self.slope_deg += dtheta  # the bulk turns with the container
            if phase == STOPPING:
                self._stopped_for_s += dt
                if self._stopped_for_s > STOP_TIMES * self._stop_time_s:
                    phase = STUCK
            elif phase in (STUCK, RUNOFF) and self.slope_deg >= self._repose and dtheta > 0.0:
                phase = RELAXING
            elif phase == RUNOFF and dtheta < 0.0:
                phase = STOPPING
                self._stopped_for_s = 0.0
        tables = self.tables
        # What stands above the lip is bounded by the steeper of the surface and the brink a stable
        # pile can keep at the lip: a plane through the lip at the dynamic slope.
        if self.slope_deg >= self._repose_dynamic:
            theta_e = abs(theta_deg - self.slope_deg)
        else:
            theta_e = max(theta_deg - self._repose_dynamic, 0.0)
        i, f, head = tables.head_for(theta_e, self.volume_ml)
        self.head_mm = head
        excess = self.volume_ml - tables.retained_ml(theta_e)
        over = head - self._annulus_mm
        if phase == STUCK and over > (STOP_GRAINS + 1.0) * self._grain_mm and dtheta >= 0.0:
            phase = RUNOFF  # grains above the lip have no wall to hold them (unless being tilted back)
        elif phase == RUNOFF and over <= STOP_GRAINS * self._grain_mm:
            phase = STUCK  # what stood above the lip has run off
        self._phase = phase
        q = 0.0
        if phase != STUCK and over > 0.0:
            q = self._c * tables.lip_integrals_at(i, f, over)[0]
            if phase == STOPPING:
                q *= math.exp(-self._stopped_for_s / self._stop_time_s)
        out = min(q * dt, self.volume_ml, max(excess, 0.0))
        at_rest = phase == STUCK and head == 0.0 and self.slope_deg < self._repose - MERGE_MARGIN_DEG
        self.merge_steps = MERGE_AT_REST if at_rest else 1
        self.volume_ml -= out
        self.flow_ml_s = out / dt
        return out

    @property
    def avalanching(self) -> bool:
        return self._phase != STUCK
