"""`TwinRig`: the simulated rig with a twin's parameters, behaving as the rig the twin was fitted to."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from pourcli.rig.base import RigReading
from pourcli.rig.sim.rig import SimRig
from pourcli.task import PourTask
from pourcli.twin.params import TwinParams


class ReadingDelay:
    """Delays a 1 kHz sample stream by whole samples and keeps `rate_hz` of them per second.

    A sample at time t carries the reading of t - delay; the first reading fills the delay line
    (the platform was at rest before the rig was built).
    """

    def __init__(self, delay_s: float, rate_hz: float, substep_s: float) -> None:
        self._n = max(0, int(round(delay_s / substep_s)))
        self._rate_hz = rate_hz
        self._line: np.ndarray | None = None
        self._last_slot = -1

    def take(self, t: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(g) == 0:
            return t, g
        if self._line is None:
            self._line = np.full(self._n, g[0])
        stream = np.concatenate((self._line, g))
        delayed, self._line = stream[: len(g)], stream[len(g):]
        slots = np.floor(t * self._rate_hz + 1e-6).astype(np.int64)
        keep = np.empty(len(slots), dtype=bool)
        keep[0] = slots[0] > self._last_slot
        keep[1:] = slots[1:] > slots[:-1]
        self._last_slot = int(slots[-1])
        return t[keep], delayed[keep]


class TwinRig(SimRig):
    """A `SimRig` built from `params`; `twin` names the twin (recorded in every trial it pours).

    The container's lip and the material's capillary length are the twin's only for the container
    and material it was fitted on; the motor, stream and scale are the rig's and apply to any task.
    """

    def __init__(
        self,
        task: PourTask,
        params: TwinParams,
        twin: str,
        *,
        container: str,
        material: str,
        seed: int = 0,
        realtime: bool = False,
        calibration: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        if task.container.id != container:
            params = replace(params, lip_cd=task.container.lip_cd)
        if task.material.id != material:
            params = replace(params, capillary_mm=task.material.capillary_length_mm)
        super().__init__(params.task(task), seed=seed, realtime=realtime, calibration=calibration,
                         config=params.rig_config())
        self.twin = twin
        self.params = params
        self._delay = ReadingDelay(params.scale_delay_s, params.scale_rate_hz, self.config.substep_s)

    def read(self) -> RigReading:
        reading = super().read()
        t, g = self._delay.take(reading.weight_t_s, reading.weight_g)
        return replace(reading, weight_t_s=t, weight_g=g)


def sim_rig(
    task: PourTask,
    *,
    seed: int,
    realtime: bool = False,
    calibration: Callable[[np.ndarray], np.ndarray] | None = None,
    twin: str | None = None,
) -> SimRig:
    """The simulated rig: the default one, or the rig of the twin named `twin` (from the workspace)."""
    if twin is None:
        return SimRig(task, seed=seed, realtime=realtime, calibration=calibration)
    from pourcli.twin import store

    t = store.load(twin)
    return TwinRig(task, t.params, t.name, container=t.container, material=t.material, seed=seed,
                   realtime=realtime, calibration=calibration)
