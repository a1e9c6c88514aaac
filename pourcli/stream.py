"""What a running job streams to whoever watches it (the dashboard): the records and their order.

Per pour: a `PourContext`, its `TickRecord`s, then its `PourResult` (`pourcli.pouring`). Between
pours a multi-pour job may send a `JobStatus` or a `Prompt`; the last record is `JobFinished`.
The core defines these types; the dashboard (`pourcli.tui`) only consumes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pourcli.control import TickRecord
from pourcli.pouring import PourResult, shown_unit
from pourcli.task import PourTask


@dataclass(frozen=True)
class PourContext:
    """Announces a pour: what the following ticks belong to."""

    container: str
    material: str
    unit: str  # "mL" for liquids, "g" for grains: how amounts are shown
    density_g_per_ml: float  # grams per shown unit (1.0 for grains)
    target: float  # in `unit`
    policy: str  # model id or policy name
    rig: str = "sim"
    label: str = ""  # e.g. "practice 3 of 10 · iteration 2 · mean |e| 4.1 mL"


@dataclass(frozen=True)
class JobFinished:
    """The last record of a job: its return value, or the error that ended it."""

    value: Any = None
    error: str = ""
    bad_input: bool = False  # the error is bad input (exit code 2), not a failure


@dataclass(frozen=True)
class JobStatus:
    """What a multi-pour job is doing between pours (e.g. "fine-tuning M0 -> M3 · epoch 120 of 300")."""

    text: str


@dataclass(frozen=True)
class Prompt:
    """The job waits for the operator: instructions, and the keys that answer (e.g. "enter start · s skip")."""

    lines: tuple[str, ...]
    choices: str


LiveRecord = TickRecord | PourContext | PourResult | JobStatus | Prompt | JobFinished


def context_for(task: PourTask, policy: str, *, rig: str = "sim", label: str = "") -> PourContext:
    """The `PourContext` announcing a pour of `task` (practice and GSSP loops send one per pour)."""
    unit, per_unit = shown_unit(task.material.unit, task.material.density_g_per_ml)
    return PourContext(task.container.id, task.material.id, unit, per_unit, task.target_g / per_unit, policy,
                       rig=rig, label=label)
