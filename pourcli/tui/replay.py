"""Recorded trials as a record stream for the dashboard: play, pause, step, next/previous trial."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from pourcli.containers import LibraryError, load_library
from pourcli.control import TickRecord
from pourcli.pouring import result_of, shown_unit
from pourcli.rate import TICK_HZ
from pourcli.sessions import Trial, TrialError, read_trial
from pourcli.stream import LiveRecord, PourContext

STEP_TICKS = 6  # one step = 0.1 s of the pour


def _unit_of(trial: Trial) -> tuple[str, float]:
    try:
        unit = load_library().material(trial.material).unit
    except LibraryError:  # a material this workspace does not know: show grams
        unit = "g"
    return shown_unit(unit, trial.density_g_per_ml)


def _phase(trial: Trial, i: int) -> str:
    if i < trial.pour_tick_count:
        return "pour"
    return "return" if trial.angle_deg[i] > 1.0 else "settle"


class ReplaySource:
    """Plays trial files at their recorded pace (times `speed`)."""

    def __init__(self, paths: Sequence[Path], *, speed: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not paths:
            raise ValueError("nothing to replay")
        self.paths = list(paths)
        self.speed = speed
        self.clock = clock
        self.index = 0
        self.playing = True
        self._pending: list[LiveRecord] = []
        self._load(0)

    @property
    def label(self) -> str:
        return f"trial {self.index + 1} of {len(self.paths)} · {self.paths[self.index].name}"

    def _load(self, index: int) -> None:
        self.trial = read_trial(self.paths[index])  # (first: a file that went bad leaves the current one)
        self.index = index
        self.unit, self.per_unit = _unit_of(self.trial)
        t = self.trial
        self.sent = 0  # ticks already streamed
        self._result_sent = False
        self.head = 0.0  # play position in ticks
        self._last = self.clock()
        self._pending.append(PourContext(t.container, t.material, self.unit, self.per_unit,
                                         t.target_g / self.per_unit, t.model or t.policy, rig=t.rig,
                                         label=self.label))

    @property
    def at_end(self) -> bool:
        return self.sent >= self.trial.n_ticks

    def _ticks_until(self, head: float) -> list[LiveRecord]:
        t = self.trial
        end = min(t.n_ticks, int(head))
        out: list[LiveRecord] = [
            TickRecord(i, float(t.t_s[i]), _phase(t, i), float(t.angle_deg[i]), float(t.weight_tick_g[i]),
                       float(t.weight_g[i]), float(t.omega_model_deg_s[i]), float(t.omega_cmd_deg_s[i]), math.nan)
            for i in range(self.sent, end)
        ]
        self.sent = max(self.sent, end)
        if self.at_end and not self._result_sent:  # also for a trial that ended before its first tick
            out.append(result_of(t, self.unit))
            self._result_sent = True
            self.playing = False
        return out

    def drain(self) -> list[LiveRecord]:
        now = self.clock()
        if self.playing:
            self.head += (now - self._last) * TICK_HZ * self.speed
        self._last = now
        out, self._pending = self._pending, []
        return out + self._ticks_until(self.head)

    def abort(self, reason: str = "") -> None:
        """A replay moves nothing: there is nothing to abort."""

    def toggle(self) -> None:
        if self.at_end:  # play again from the start
            self._load(self.index)
        self.playing = not self.playing
        self._last = self.clock()

    def step(self) -> None:
        self.playing = False
        self.head = float(self.sent + STEP_TICKS)

    def next_trial(self, delta: int = 1) -> str:
        """Go to the next (delta 1) or previous (-1) readable trial; what was skipped, or "".

        A trial file that went bad or away since the replay started is stepped over."""
        skipped = []
        index = self.index
        for _ in range(len(self.paths)):  # (back round to the current one at last: it plays again)
            index = (index + delta) % len(self.paths)
            try:
                self._load(index)
                break
            except TrialError:
                skipped.append(self.paths[index].name)
        self.playing = True
        return f"skipped {', '.join(skipped)}: unreadable now" if skipped else ""
