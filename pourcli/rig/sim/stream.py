"""The falling stream between the lip and the receiving container: delay, mass in flight, impact.

Model (free fall from the lip; README, "The simulated rig"). A parcel leaving the lip with a
downward speed v0 falls the drop height dz in t_f = (sqrt(v0^2 + 2 g dz) - v0) / g (~0.15 s for 11 cm) and hits the
receiver at v_imp = sqrt(v0^2 + 2 g dz), pushing on the scale with the momentum flux m' v_imp.
In grams-force that is m' v_imp / g; for v0 = 0 it equals the mass in flight m' t_f, so in steady
flow the scale reads what has left the lip, with a t_f step at the onset and a t_f tail at the end.
A parcel is what left over one physics step, spread evenly over it: it lands spread over the same
span shifted by its fall time, so the received mass does not depend on the step size.
"""

from __future__ import annotations

import math
from collections import deque

G_M_S2 = 9.81


class Stream:
    """Parcels in flight, oldest first; masses in grams, times in seconds."""

    def __init__(self, drop_mm: float) -> None:
        self._two_g_dz = 2.0 * G_M_S2 * drop_mm / 1000.0
        # [first arrival, last arrival, mass, impact speed, mass still in flight]
        self._parcels: deque[list[float]] = deque()
        self.in_flight_g = 0.0

    def fall_time_s(self, v0_m_s: float = 0.0) -> float:
        return (math.sqrt(v0_m_s * v0_m_s + self._two_g_dz) - v0_m_s) / G_M_S2

    def release(self, t_s: float, mass_g: float, v0_m_s: float, span_s: float = 0.0) -> None:
        """A parcel of `mass_g` leaves the lip over (`t_s - span_s`, `t_s`] with downward speed `v0_m_s`."""
        if mass_g <= 0.0:
            return
        v_imp = math.sqrt(v0_m_s * v0_m_s + self._two_g_dz)
        arrival = t_s + (v_imp - v0_m_s) / G_M_S2
        self._parcels.append([arrival - span_s, arrival, mass_g, v_imp, mass_g])
        self.in_flight_g += mass_g

    def land(self, t_s: float) -> tuple[float, float]:
        """Mass arriving by `t_s`: (its mass in g, its momentum in g*m/s)."""
        mass = momentum = 0.0
        parcels = self._parcels
        while parcels:
            parcel = parcels[0]
            first, last, m, v, left = parcel
            if first >= t_s:
                break
            if last <= t_s:  # all of it is down
                parcels.popleft()
                mass += left
                momentum += left * v
                continue
            landed = m * (t_s - first) / (last - first) - (m - left)
            if landed > 0.0:
                parcel[4] = left - landed
                mass += landed
                momentum += landed * v
            break
        self.in_flight_g = self.in_flight_g - mass if parcels else 0.0
        return mass, momentum
