"""Data quality of recorded trials: what makes one doubtful as training data, and a session's summary."""

from __future__ import annotations

import math
from collections.abc import Sequence

from pourcli.sessions import Status, Trial

TRACE_TOLERANCE_G = 2.0  # poured_g vs the filtered trace's end: more apart than this is flagged
TRACE_TOLERANCE_REL = 0.03


def trial_flags(trial: Trial) -> list[str]:
    """What makes a trial doubtful as training data (empty when nothing does)."""
    flags = []
    if trial.status != Status.OK:
        flags.append(f"status {trial.status}: {trial.status_reason}")
    if not trial.settled:
        flags.append("the scale never settled after the pour")
    if not math.isfinite(trial.poured_g):
        flags.append("no poured amount")
    elif trial.n_ticks:
        end = float(trial.weight_g[-1])
        if abs(end - trial.poured_g) > max(TRACE_TOLERANCE_G, TRACE_TOLERANCE_REL * abs(trial.poured_g)):
            flags.append(f"poured {trial.poured_g:.1f} g disagrees with the filtered trace, which ends at {end:.1f} g")
    return flags


def _range(values: list[float]) -> list[float] | None:
    finite = [v for v in values if math.isfinite(v)]
    return [round(min(finite), 2), round(max(finite), 2)] if finite else None


def session_summary(trials: Sequence[Trial]) -> dict:
    """Per session: counts, containers, and the ranges of amounts and durations of its demos."""
    demos = [t for t in trials if t.kind == "demo"]
    kinds: dict[str, int] = {}
    for t in trials:
        kinds[t.kind] = kinds.get(t.kind, 0) + 1
    return {
        "n_trials": len(trials),
        "kinds": kinds,
        "n_demos": len(demos),
        "containers": sorted({t.container for t in demos}),
        "materials": sorted({t.material for t in demos}),
        "initial_g": _range([t.initial_g for t in demos]),
        "target_g": _range([t.target_g for t in demos]),
        "poured_g": _range([t.poured_g for t in demos]),
        "duration_s": _range([t.duration_s for t in demos]),
        "n_flagged": sum(1 for t in trials if trial_flags(t)),
    }
