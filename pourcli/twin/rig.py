"""`TwinRig`: the simulated rig with a twin's parameters, behaving as the rig the twin was fitted to."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from pourcli.rig.sim.rig import SimRig
from pourcli.task import PourTask
from pourcli.twin.params import TwinParams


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


def sim_rig(
    task: PourTask,
    *,
    seed: int,
    realtime: bool = False,
    calibration: Callable[[np.ndarray], np.ndarray] | None = None,
    scale: str | None = None,
    twin: str | None = None,
) -> SimRig:
    """The simulated rig with the scale class `scale`, or the rig of the twin named `twin` (its own scale)."""
    if twin is None:
        return SimRig(task, seed=seed, realtime=realtime, calibration=calibration, scale=scale)
    from pourcli.twin import store

    t = store.load(twin)
    return TwinRig(task, t.params, t.name, container=t.container, material=t.material, seed=seed,
                   realtime=realtime, calibration=calibration)
