"""The hover detector: a policy that stalls near the target without finishing is brought back.

A learned policy far from its training range can creep up on the target and hold the container
where the flow has stopped (the capillary hold-back keeps the last millilitres in), never turning
back: the pour would only end at the loop's timeout, as an aborted trial that practice cannot learn
from. `StallDetector` sees the tilted container, the poured weight already close to the target, no
progress over a window and the angle neither going on nor coming back: then the loop returns the
container upright and the pour ends normally, its outcome measured like any other.

"Close to the target" is half of it, or any amount once the flow has clearly started
(`started_g`): a model that pours grains as if they were water eases off early, the grains stop at
once, and it waits for an after-flow that never comes, whatever the target. Before the flow starts
a slow start is no hover (the container may still be coming up to the lip), so the window is longer
there and only the net tilt counts: a policy that has stopped short of where the material starts
to flow (M0 on red beans, which slide only past ~90 deg, halts at 79 deg with nothing poured) is
brought back after `unstarted_window_s` of standing still.

Tilting on slowly is no hover either, as long as it goes past the furthest angle of the pour: red
beans stop between avalanches, and a fine-tuned model that tilts on at 1-2 deg/s for the next one
was brought back 20-58 g short on 14 of 15 pours. Tilting slowly back up through angles already
passed, with nothing coming, still trips (M0 on rice from the fat bottle would creep there until
the timeout).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from pourcli.rate import TICK_HZ

FURTHEST_TOLERANCE_DEG = 0.5  # within this of the furthest angle is still at it (encoder steps)


@dataclass
class StallDetector:
    """Feed it every pour tick; `update` turns True (and stays True) once the pour is hovering."""

    target_g: float
    rate_hz: float = TICK_HZ
    window_s: float = 1.5  # no progress for this long = hovering
    unstarted_window_s: float = 4.5  # before the flow started: no progress and a net move under hover_deg
    near_fraction: float = 0.5  # once this fraction of the target is in,
    started_g: float = 5.0  # or this much: the flow has started (before it, a slow start)
    min_gain_g: float = 1.0  # poured less than this over the window = no progress
    hover_deg: float = 3.0  # the angle moved less than this over the window, either way,
    creep_deg: float = 1.5  # and tilted on less than this past the pour's furthest angle
    tilted_deg: float = 3.0  # the container is tilted (pouring) above this angle
    tripped: bool = False
    _furthest_deg: float = field(default=-math.inf, init=False, repr=False)
    _angles: deque[float] = field(init=False, repr=False)
    _weights: deque[float] = field(init=False, repr=False)
    _unstarted_angles: deque[float] = field(init=False, repr=False)
    _unstarted_weights: deque[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = max(2, round(self.window_s * self.rate_hz))
        self._angles, self._weights = deque(maxlen=n), deque(maxlen=n)
        n = max(2, round(self.unstarted_window_s * self.rate_hz))
        self._unstarted_angles, self._unstarted_weights = deque(maxlen=n), deque(maxlen=n)

    def flow_started(self, weight_g: float) -> bool:
        """Whether this much poured counts as the flow under way."""
        return weight_g >= min(self.near_fraction * self.target_g, self.started_g)

    def window_for(self, weight_g: float) -> float:
        """Seconds of standing still that trip the detector with this much poured."""
        return self.window_s if self.flow_started(weight_g) else self.unstarted_window_s

    def _creeping_on(self, angle_deg: float) -> bool:
        """Tilting on slowly into angles the pour has not reached before: grains slide in
        avalanches, each a few degrees of tilt after the last, with nothing coming in between."""
        return angle_deg >= self._furthest_deg - FURTHEST_TOLERANCE_DEG and (
            self._angles[-1] - self._angles[0] >= self.creep_deg)

    def update(self, angle_deg: float, weight_g: float) -> bool:
        """One tick: the angle and the filtered poured weight. Returns whether the pour is hovering."""
        if self.tripped:
            return True
        self._angles.append(angle_deg)
        self._weights.append(weight_g)
        self._unstarted_angles.append(angle_deg)
        self._unstarted_weights.append(weight_g)
        self._furthest_deg = max(self._furthest_deg, angle_deg)
        if not math.isfinite(self.target_g) or angle_deg <= self.tilted_deg:
            return False
        if not self.flow_started(weight_g):
            early, early_weights = self._unstarted_angles, self._unstarted_weights
            self.tripped = (
                len(early) == early.maxlen
                and early_weights[-1] - early_weights[0] < self.min_gain_g
                and abs(early[-1] - early[0]) < self.hover_deg
            )
        else:
            self.tripped = (
                len(self._angles) == self._angles.maxlen
                and self._weights[-1] - self._weights[0] < self.min_gain_g
                and max(self._angles) - min(self._angles) < self.hover_deg
                and not self._creeping_on(angle_deg)
            )
        return self.tripped
