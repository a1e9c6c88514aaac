"""The `Policy` protocol: stepped once per 60 Hz tick by the pour loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from pourcli.task import PourTask


@dataclass(frozen=True, init=False)
class Observation:
    """What a policy sees at tick t (the features of x(t) that change over time)."""

    t_s: float  # time since the pour started
    angle_deg: float  # theta(t)
    weight_g: float  # f(t): filtered poured weight, the scale reading minus its pre-pour value

    def __init__(self, t_s: float, angle_deg: float, weight_g: float) -> None:
        # One per tick: fill the dict at once rather than through the frozen __init__'s object.__setattr__.
        self.__dict__.update(t_s=t_s, angle_deg=angle_deg, weight_g=weight_g)


class Policy(Protocol):
    """A policy may also say `independent_pours = True`: `reset` clears all its state, so the pours of
    a list may run side by side on the simulated rig (`pourcli.pour_pool`); without it they run in order."""

    name: str  # e.g. "switch-fast", "lstm"
    model_id: str  # the model it runs, "" for a baseline

    def reset(self, task: PourTask) -> None:
        """Start a new pour (clears any recurrent state)."""
        ...

    def step(self, obs: Observation) -> float:
        """Return omega(t) in deg/s (positive tilts toward pouring)."""
        ...
