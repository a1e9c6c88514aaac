"""Data quality of recorded trials: what makes one doubtful, and a session's summary for listings.

Both work on full trials and on listing summaries (`TrialSummary`) alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pourcli.sessions import Trial, TrialSummary

TRACE_TOLERANCE_G = 2.0  # poured_g vs the filtered trace's end: more apart than this is flagged
TRACE_TOLERANCE_REL = 0.03


def trial_flags(trial: Trial | TrialSummary) -> list[str]:
    """What makes a trial doubtful as training data (empty when nothing does)."""
    flags = []
    if trial.status != "ok":
        flags.append(f"status {trial.status}: {trial.status_reason}")
    if not trial.settled:
        flags.append("the scale never settled after the pour")
    if not math.isfinite(trial.poured_g):
        flags.append("no poured amount")
    elif trial.n_ticks:
        end = trial.final_weight_g
        if abs(end - trial.poured_g) > max(TRACE_TOLERANCE_G, TRACE_TOLERANCE_REL * abs(trial.poured_g)):
            flags.append(f"poured {trial.poured_g:.1f} g disagrees with the filtered trace, which ends at {end:.1f} g")
    return flags


class SessionSummary:
    """Per session: counts, containers, and the ranges of amounts and durations of its demos.

    Accumulated one trial at a time, so a listing never holds a session's trials all at once.
    """

    _RANGED = ("initial_g", "target_g", "poured_g", "duration_s")

    def __init__(self) -> None:
        self.n_trials = self.n_demos = self.n_flagged = 0
        self.kinds: dict[str, int] = {}
        self.containers: set[str] = set()
        self.materials: set[str] = set()
        self.ranges: dict[str, list[float]] = {}

    def add(self, t: Trial | TrialSummary, flags: list[str] | None = None) -> None:
        """Count `t`; `flags`: its `trial_flags` when the caller has them already."""
        self.n_trials += 1
        self.kinds[t.kind] = self.kinds.get(t.kind, 0) + 1
        self.n_flagged += bool(trial_flags(t) if flags is None else flags)
        if t.kind != "demo":
            return
        self.n_demos += 1
        self.containers.add(t.container)
        self.materials.add(t.material)
        for name in self._RANGED:
            value = getattr(t, name)
            if math.isfinite(value):
                lo, hi = self.ranges.get(name, (value, value))
                self.ranges[name] = [min(lo, value), max(hi, value)]

    def as_dict(self) -> dict:
        return {
            "n_trials": self.n_trials,
            "kinds": self.kinds,
            "n_demos": self.n_demos,
            "containers": sorted(self.containers),
            "materials": sorted(self.materials),
            **{name: _rounded(self.ranges.get(name)) for name in self._RANGED},
            "n_flagged": self.n_flagged,
        }


def _rounded(span: list[float] | None) -> list[float] | None:
    return None if span is None else [round(span[0], 2), round(span[1], 2)]


def session_summary(trials: Sequence[Trial | TrialSummary]) -> dict:
    """Per session: counts, containers, and the ranges of amounts and durations of its demos."""
    summary = SessionSummary()
    for t in trials:
        summary.add(t)
    return summary.as_dict()
