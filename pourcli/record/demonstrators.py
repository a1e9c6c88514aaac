"""Who pours a demo: simulated people on the simulated rig, or a person at the keyboard.

(A person with the real container is `pourcli.record.hardware`.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pourcli.control import LoopConfig
from pourcli.policy.base import Policy
from pourcli.policy.human import KeyboardHuman, SyntheticHuman, draw_people
from pourcli.record.plans import N_PEOPLE, DemoPlan
from pourcli.rig.base import Rig
from pourcli.task import PourTask


class Demonstrator(Protocol):
    name: str  # "synthetic" | "keyboard" | "hardware"
    loop: LoopConfig

    def policy(self, plan: DemoPlan) -> Policy: ...

    def rig(self, plan: DemoPlan, task: PourTask) -> Rig: ...


Calibration = Callable[[np.ndarray], np.ndarray] | None


@dataclass
class SyntheticDemonstrator:
    """Simulated people pouring on the simulated rig, as fast as the CPU allows."""

    seed: int = 0
    calibration: Calibration = None
    scale: str | None = None  # the simulated scale's class (None: the default)
    twin: str | None = None  # demonstrate on this twin's rig (its own scale)
    name: str = "synthetic"
    # A person pours as they choose: no guard takes over their hand (the stall guard cut one of the
    # 284 demos of M0's recipe short: 225 g where the person went on to 270, a return nobody made).
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(guard=False, stall_guard=False))

    def __post_init__(self) -> None:
        self.people = draw_people(N_PEOPLE, self.seed)

    def policy(self, plan: DemoPlan) -> Policy:
        return SyntheticHuman(self.people[plan.person % len(self.people)], plan.seed)

    def rig(self, plan: DemoPlan, task: PourTask) -> Rig:
        from pourcli.twin.rig import sim_rig

        return sim_rig(task, seed=plan.seed, realtime=False, calibration=self.calibration, scale=self.scale,
                       twin=self.twin)


@dataclass
class KeyboardDemonstrator:
    """A person at the terminal pouring on the simulated rig in real time."""

    keys: Callable[[], list[str]]
    calibration: Calibration = None
    scale: str | None = None  # the simulated scale's class (None: the default)
    name: str = "keyboard"
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(guard=False, stall_guard=False, timeout_s=60.0))

    def policy(self, plan: DemoPlan) -> Policy:
        return KeyboardHuman(self.keys)

    def rig(self, plan: DemoPlan, task: PourTask) -> Rig:
        from pourcli.rig.sim import SimRig

        return SimRig(task, seed=plan.seed, realtime=True, calibration=self.calibration, scale=self.scale)
