"""The hardware demonstrator: a person pours with the real container on the real scale."""

from __future__ import annotations

from dataclasses import dataclass, field

from pourcli.control import LoopConfig
from pourcli.policy.base import Observation, Policy
from pourcli.record.plans import DemoPlan
from pourcli.rig.base import Rig
from pourcli.rig.config import RigConfig
from pourcli.task import PourTask


class HandPolicy:
    """The demonstrator's hand on a real container: the pour loop records it and commands nothing."""

    name = "human-hardware"
    model_id = ""

    def reset(self, task: PourTask) -> None:
        """Nothing to remember."""

    def step(self, obs: Observation) -> float:
        return 0.0


@dataclass
class HardwareDemonstrator:
    """A person pouring with the real container on the real scale (see `rig.hardware.HandHeldRig`)."""

    config: RigConfig
    name: str = "hardware"
    # A hand is never perfectly upright: the pour has started past 8 deg, it is over below 3 deg. A person
    # has neither guard, and the rig could not act on one: the recorded commands stay the hand's (zero).
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(guard=False, stall_guard=False, timeout_s=60.0,
                                                                started_deg=8.0, upright_deg=3.0))

    def policy(self, plan: DemoPlan) -> Policy:
        return HandPolicy()

    def rig(self, plan: DemoPlan, task: PourTask) -> Rig:
        from pourcli.rig.hardware import HandHeldRig

        return HandHeldRig(self.config)
