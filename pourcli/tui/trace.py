"""The ticks of the pour on screen, as growing numpy columns, and the figures derived from them."""

from __future__ import annotations

import math

import numpy as np

from pourcli.control import TickRecord

_RATE_WINDOW = 60  # ticks over which the achieved loop rate is measured


class PourTrace:
    """Columns of one pour (appended tick by tick, amortised O(1)) in the shown unit."""

    COLUMNS = ("t_s", "angle_deg", "omega_cmd_deg_s", "omega_model_deg_s", "weight_g", "started_s")

    def __init__(self, grams_per_unit: float = 1.0, capacity: int = 2048) -> None:
        self.grams_per_unit = grams_per_unit
        self._data = np.full((len(self.COLUMNS), capacity), np.nan)
        self.n = 0
        self.last_i = -1
        self.dropped = 0  # ticks the stream lost (the reader fell behind the queue)
        self.phase = ""
        self.max_lateness_s = math.nan  # unknown for replayed trials

    def add(self, rec: TickRecord) -> None:
        if self.n == self._data.shape[1]:
            self._data = np.concatenate([self._data, np.full_like(self._data, np.nan)], axis=1)
        if self.last_i >= 0 and rec.i > self.last_i + 1:
            self.dropped += rec.i - self.last_i - 1
        self.last_i, self.phase = rec.i, rec.phase
        if math.isfinite(rec.lateness_s):
            self.max_lateness_s = rec.lateness_s if math.isnan(self.max_lateness_s) else max(
                self.max_lateness_s, rec.lateness_s)
        self._data[:, self.n] = (rec.t_s, rec.angle_deg, rec.omega_cmd_deg_s, rec.omega_model_deg_s,
                                 rec.weight_g, rec.t_s + rec.lateness_s)
        self.n += 1

    def column(self, name: str) -> np.ndarray:
        return self._data[self.COLUMNS.index(name), : self.n]

    @property
    def t_s(self) -> np.ndarray:
        return self.column("t_s")

    @property
    def elapsed_s(self) -> float:
        return float(self.t_s[-1]) if self.n else 0.0

    def poured(self) -> np.ndarray:
        """The filtered scale reading in the shown unit (mL or g)."""
        return self.column("weight_g") / self.grams_per_unit

    def measured_omega(self) -> np.ndarray:
        """Angular velocity from the measured angle (deg/s), central differences on the tick times."""
        angle, t = self.column("angle_deg"), self.t_s
        if self.n < 2:
            return np.full(self.n, np.nan)
        return np.gradient(angle, t)

    def loop_rate_hz(self) -> float:
        """Ticks per second over the last second, from when each tick actually started (NaN if unknown)."""
        started = self.column("started_s")[-_RATE_WINDOW:]
        i_span = len(started) - 1
        if i_span < 1 or not np.all(np.isfinite(started)) or started[-1] <= started[0]:
            return math.nan
        return i_span / float(started[-1] - started[0])
