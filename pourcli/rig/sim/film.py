"""The liquid film on the rim and outer lip: what a viscous liquid drips after the pour.

Model. Everything that leaves over the lip runs over a wetted strip of rim of width W (the widest
lip width wetted so far) and length L (`Container.film_length_mm`) before it falls. The strip
holds a film of mean thickness d = V_f / (W L) that drains at the Nusselt flux g d^3 / (3 nu) per
unit width (the viscous limit of a draining film). At steady flow it carries the Nusselt
thickness (3 nu q' / g)^(1/3); when the feed stops it drains as dV_f/dt = -k V_f^3, i.e. the
Jeffreys (1930) film whose mass falls like t^-1/2 and whose drip rate like t^-3/2. For water
(nu = 1 mm^2/s) it empties within ~0.1 s; syrup (nu ~ 1500 mm^2/s) keeps dripping for seconds.
The drain is integrated implicitly (Newton on the cubic), since water's film time constant is
below a millisecond; a film under `EMPTY_MM3` drains whole (it would only decay like t^-1/2).
"""

from __future__ import annotations

from pourcli.containers import Container, Material
from pourcli.rig.sim.geometry import G_MM_S2

MIN_WIDTH_MM = 1.0
EMPTY_MM3 = 5.0  # a film of a few mg (water's, within a second of the pour's end) drains whole


class LipFilm:
    """Film reservoir between the lip and the falling stream; masses in grams."""

    def __init__(self, container: Container, material: Material) -> None:
        self._length_mm = container.film_length_mm
        self._nu = material.kinematic_viscosity_mm2_s
        self._density_g_mm3 = material.density_g_per_ml / 1000.0
        self.width_mm = 0.0
        self.volume_mm3 = 0.0
        self._k = 0.0  # the drain's k at the wetted width: dV/dt = -k V^3

    @property
    def mass_g(self) -> float:
        return self.volume_mm3 * self._density_g_mm3

    def step(self, inflow_g: float, wetted_width_mm: float, dt: float) -> float:
        """Take `inflow_g` from the lip for `dt` seconds; return the mass (g) that drained into the stream."""
        width = max(self.width_mm, wetted_width_mm, MIN_WIDTH_MM if inflow_g > 0.0 else 0.0)
        if width != self.width_mm:  # (it only grows: the drain constant below changes with it)
            self.width_mm = width
            self._k = G_MM_S2 / (3.0 * self._nu * width**2 * self._length_mm**3)
        if width == 0.0:
            return inflow_g
        v0 = self.volume_mm3 + inflow_g / self._density_g_mm3
        if v0 <= EMPTY_MM3:
            self.volume_mm3 = 0.0
            return v0 * self._density_g_mm3
        # Implicit Euler: v = v0 - dt k v^3, solved by Newton from v0 (monotone, converges from above).
        c = dt * self._k
        x = c * v0 * v0
        if x < 0.01:  # a thin film: the series of the root, v0 (1 - x + 3 x^2 - 12 x^3), to < 1e-6
            v = v0 * (1.0 - x * (1.0 - x * (3.0 - 12.0 * x)))
            self.volume_mm3 = v
            return (v0 - v) * self._density_g_mm3
        v = min(v0, (v0 / c) ** (1.0 / 3.0)) if x > 1.0 else v0  # from the stiff limit when stiff
        tolerance = 1e-7 * v0
        for _ in range(20):
            vv = c * v * v
            step = (v + vv * v - v0) / (1.0 + 3.0 * vv)
            v -= step
            if step < tolerance:
                break
        v = min(max(v, 0.0), v0)
        self.volume_mm3 = v
        return (v0 - v) * self._density_g_mm3
