"""The rig a pour runs on, built from its kind and the rig configuration (ARCHITECTURE.md "Rooms", `rig/`).

`RigSettings` is the same for every pour of a job; `make_rig` builds a fresh rig per pour (a
simulated rig is seeded per pour), with the stored scale calibration applied to every reading.
`calibration_scale` opens the bare scale of a rig kind, uncalibrated, for `pour calibrate`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from pourcli.errors import BadInput
from pourcli.rig.base import Rig
from pourcli.sessions import RIG_KINDS
from pourcli.task import PourTask


@dataclass(frozen=True)
class RigSettings:
    kind: str = "sim"  # one of RIG_KINDS
    config: str | None = None  # rig configuration file (default: $POUR_RIG_CONFIG or the per-user file)
    realtime: bool = False  # pace the simulated rig in real time (a watched pour)
    scale: str | None = None  # the simulated scale's class; None = [sim] scale of the rig configuration
    twin: str | None = None  # the simulated rig behaves as this twin (`pour twin fit`), its own scale included

    def check(self) -> RigSettings:
        if self.kind not in RIG_KINDS:
            raise BadInput(f"unknown rig {self.kind!r} (known: {', '.join(RIG_KINDS)})")
        if self.twin is not None and self.kind != "sim":
            raise BadInput("--twin needs the simulated rig (--rig sim)")
        return self


def make_rig(settings: RigSettings, task: PourTask, seed: int) -> Rig:
    """A new, unconnected rig for one pour of `task` (`with rig:` connects it)."""
    return _BUILDERS[settings.check().kind](settings, task, seed)


def calibration_note(settings: RigSettings) -> str:
    """Why the stored scale calibration is not applied to the rig's scale ("" when it is, or none is stored):
    for the commands to say once, not once a pour."""
    if settings.check().kind != "sim":
        return ""
    from pourcli.rig.config import load_rig_config

    return load_rig_config(settings.config).calibration_note("sim", settings.scale)


def uncalibrated_note(settings: RigSettings) -> str:
    """For the commands that learn from the rig's own pours: its simulated scale has no stored calibration."""
    if settings.check().kind != "sim" or settings.twin is not None:  # a twin's scale reads calibrated
        return ""
    from pourcli.rig.config import load_rig_config

    return load_rig_config(settings.config).uncalibrated_note("sim", settings.scale)


def _sim_rig(settings: RigSettings, task: PourTask, seed: int) -> Rig:
    from pourcli.calibration import load_calibration
    from pourcli.rig.config import resolve_scale_class
    from pourcli.twin.rig import sim_rig

    scale = resolve_scale_class("sim", settings.scale, settings.config)
    if settings.twin is not None:  # the twin's scale reads like the real rig's, calibration applied already
        return sim_rig(task, seed=seed, realtime=settings.realtime, twin=settings.twin)
    return sim_rig(task, seed=seed, realtime=settings.realtime,
                   calibration=load_calibration("sim", settings.config, scale), scale=scale)


def _hardware_rig(settings: RigSettings, task: PourTask, seed: int) -> Rig:
    from pourcli.rig.config import load_rig_config
    from pourcli.rig.hardware import HardwareRig

    return HardwareRig(load_rig_config(settings.config))


_BUILDERS: dict[str, Callable[[RigSettings, PourTask, int], Rig]] = {"sim": _sim_rig, "hardware": _hardware_rig}


# -- the bare scale, for calibration -----------------------------------------------------------

Placer = Callable[[float], None]  # leaves exactly this many grams on the scale


class SimPlacer:
    """Puts known masses on the simulated scale: `place(m)` leaves exactly m grams placed."""

    def __init__(self, rig) -> None:
        self.rig, self.placed = rig, 0.0

    def __call__(self, mass_g: float) -> None:
        self.rig.place_on_scale(mass_g - self.placed)
        self.placed = mass_g


class SerialScaleSource:
    """The hardware scale read with no calibration applied."""

    def __init__(self, scale, clock) -> None:
        self.scale, self.clock = scale, clock

    def samples(self):
        return self.scale.drain()


@contextmanager
def calibration_scale(kind: str, config, seed: int, by_hand: Placer,
                      scale: str | None = None) -> Iterator[tuple[object, Placer]]:
    """(source of raw samples, how masses get placed) of a rig kind's scale, closed on the way out.

    The simulated rig (of scale class `scale`) places the masses itself; on hardware `by_hand` asks
    the operator to.
    """
    RigSettings(kind).check()
    if kind == "sim":
        from pourcli.calibration import RigScale
        from pourcli.containers import load_library
        from pourcli.rig.sim import SimRig

        lib = load_library()
        empty = PourTask(lib.container("red-cup"), lib.material("water"), 1.0, math.nan)
        sim = SimRig(empty, seed=seed, calibration=None, scale=scale)  # raw readings: the fit is what we are after
        sim.connect()
        try:
            yield RigScale(sim), SimPlacer(sim)
        finally:
            sim.close()
        return
    from pourcli.rig.base import WallClock
    from pourcli.rig.config import ScaleCalibration
    from pourcli.rig.hardware.scale import SerialScale

    clock = WallClock()
    scale = SerialScale(config.require_scale(), ScaleCalibration(), clock.now)
    scale.connect()
    try:
        yield SerialScaleSource(scale, clock), by_hand
    finally:
        scale.close()
