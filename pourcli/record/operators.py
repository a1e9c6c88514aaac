"""Operators: between demos, who says go, skip or stop, and after one keep, redo or stop."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from pourcli.record.plans import DemoPlan, instructions
from pourcli.stream import Prompt

if TYPE_CHECKING:
    from pourcli.control import AbortFlag
    from pourcli.record.loop import DemoResult

class Operator(Protocol):
    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        """"go", "skip" or "stop"."""
        ...

    def after(self, result: DemoResult) -> str:
        """"keep", "redo" or "stop"."""
        ...


class Unattended:
    """Records every planned demo and keeps it (synthetic recording)."""

    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        return "go"

    def after(self, result: DemoResult) -> str:
        return "keep"


KEY_WAIT_S = 0.02


class PromptOperator:
    """Asks the operator through the dashboard: sends a `stream.Prompt`, reads the answer from `keys()`.

    An abort while waiting is a stop.
    """

    def __init__(self, keys: Callable[[], list[str]], send: Callable, abort: AbortFlag | None,
                 total: int, unit: str) -> None:
        self.keys, self.send, self.abort, self.total, self.unit = keys, send, abort, total, unit

    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        lines = instructions(plan, previous, self.total, self.unit)
        return self._ask(lines, "enter start · s skip · q stop", {"enter": "go", "s": "skip", "q": "stop"})

    def after(self, result: DemoResult) -> str:
        r = result.result
        poured = f"{r.poured:.1f}" if math.isfinite(r.poured) else "—"
        line = f"poured {poured} {self.unit} (target {r.target:g}) — {r.status}"
        return self._ask([line], "enter keep · r redo · q stop", {"enter": "keep", "r": "redo", "q": "stop"})

    def _ask(self, lines: list[str], choices: str, answers: dict[str, str]) -> str:
        self.keys()  # forget the keys pressed during the pour
        self.send(Prompt(tuple(lines), choices))
        while self.abort is None or not self.abort.is_set():
            for key in self.keys():
                if key in answers:
                    return answers[key]
            time.sleep(KEY_WAIT_S)
        return "stop"
