"""Drive a `SimRig` with a velocity law and record its ground truth: for tests, benches and tuning."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from pourcli.rate import TICK_HZ
from pourcli.rig.sim.rig import SimRig, SimTruth


@dataclass(frozen=True)
class SimTrace:
    """Ground truth once per tick (arrays named like the `SimTruth` fields) plus the raw scale stream."""

    initial_g: float
    truth: dict[str, np.ndarray]
    angle_read_deg: np.ndarray  # the encoder reading at each tick
    weight_t_s: np.ndarray  # every raw scale sample
    weight_g: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        return self.truth[name]

    @property
    def mass_error_g(self) -> float:
        """Worst violation of initial = source + film + in flight + received + spilled over the trace."""
        parts = ("source_g", "film_g", "in_flight_g", "received_g", "spilled_g")
        return float(np.max(np.abs(self.initial_g - sum(self.truth[p] for p in parts))))


def drive(
    rig: SimRig,
    omega: Callable[[SimTruth], float],
    duration_s: float,
    tick_s: float = 1.0 / TICK_HZ,
) -> SimTrace:
    """Each tick: sleep, read, then command `omega(truth)` (the pour loop's order). The rig must be connected."""
    rows: list[SimTruth] = []
    angles: list[float] = []
    raw_t: list[np.ndarray] = []
    raw_g: list[np.ndarray] = []
    start = rig.clock.now()
    for k in range(1, int(round(duration_s / tick_s)) + 1):
        rig.clock.sleep_until(start + k * tick_s)
        reading = rig.read()
        truth = rig.truth()
        rows.append(truth)
        angles.append(reading.angle_deg)
        raw_t.append(reading.weight_t_s)
        raw_g.append(reading.weight_g)
        rig.command_velocity(omega(truth))
    columns = {f.name: np.array([getattr(r, f.name) for r in rows], dtype=float) for f in fields(SimTruth)}
    return SimTrace(rig.task.initial_g, columns, np.array(angles), np.concatenate(raw_t), np.concatenate(raw_g))
