"""Recording human demonstrations: run each planned demo through the pour loop, write the trials.

A demonstration is a pour like any other (`pouring.pour_and_write`), stepped by a demonstrator
policy on a rig, with the overshoot guard off (a person has none). Each finished demo is written
at once as a `kind=demo` trial, so a stopped or crashed session keeps every finished demo. Between
demos an `Operator` is told what comes next and may skip, stop, or (after a demo) redo it; a redone
demo's file moves to the session's `discarded/` folder rather than being deleted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pourcli import interrupts
from pourcli.containers import Library, load_library
from pourcli.control import AbortFlag, TickRecord
from pourcli.pouring import Amounts, PourResult, pour_and_write, result_of
from pourcli.record.demonstrators import Demonstrator
from pourcli.record.operators import Operator, Unattended
from pourcli.record.plans import DemoPlan, demo_seed, task_for
from pourcli.sessions import Trial

DISCARDED = "discarded"


@dataclass(frozen=True)
class DemoResult:
    """A recorded demo: its plan, how the pour ended and the written trial."""

    plan: DemoPlan
    result: PourResult
    trial: Trial

    @property
    def path(self) -> Path:
        return Path(self.result.trial)

    def summary(self) -> dict:
        """The demo in `pour record --json` (amounts rounded as shown)."""
        return summarize_demo(self.trial, self.plan, self.result.unit)


@dataclass
class RecordReport:
    session: Path
    demonstrator: str
    planned: int
    kept: list[DemoResult] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)  # plan indices
    discarded: list[Path] = field(default_factory=list)
    stopped: str = ""  # why recording ended early ("" = the plan was completed)
    elapsed_s: float = 0.0

    def as_dict(self) -> dict:
        demos = [r.summary() for r in self.kept]
        ok = [d for d in demos if d["status"] == "ok" and d["error"] is not None]
        errors = np.array([d["error"] for d in ok]) if ok else np.zeros(0)
        durations = np.array([d["duration_s"] for d in ok]) if ok else np.zeros(0)
        return {
            "session": self.session.name,
            "path": str(self.session),
            "demonstrator": self.demonstrator,
            "n_planned": self.planned,
            "n_recorded": len(demos),
            "n_ok": len(ok),
            "skipped": self.skipped,
            "discarded": [str(p) for p in self.discarded],
            "stopped": self.stopped,
            "elapsed_s": round(self.elapsed_s, 2),
            # (not "error": that key is the failure document's, {"error": ..., "exit_code": ...})
            "error_stats": _stats(np.abs(errors)) | {"bias": _r(errors.mean()) if len(errors) else None},
            "duration_s": _stats(durations),
            "demos": demos,
        }


def _stats(x: np.ndarray) -> dict:
    if not len(x):
        return {"mean": None, "sd": None, "min": None, "max": None}
    return {"mean": _r(x.mean()), "sd": _r(x.std()), "min": _r(x.min()), "max": _r(x.max())}


def _r(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 3)


def summarize_demo(trial: Trial, plan: DemoPlan, unit: str) -> dict:
    to_unit = 1.0 if unit == "g" else 1.0 / trial.density_g_per_ml
    poured = trial.poured_g * to_unit
    return {
        "trial": str(trial.path),
        "index": plan.index,
        "attempt": plan.attempt,
        "container": trial.container,
        "material": trial.material,
        "unit": unit,
        "initial": round(plan.initial, 2),
        "target": round(plan.target, 2),
        "poured": _r(poured),
        "error": _r(poured - plan.target),
        "duration_s": round(trial.duration_s, 3),
        "settled": trial.settled,
        "status": trial.status,
        "status_reason": trial.status_reason,
    }


def record(
    plans: Sequence[DemoPlan],
    demonstrator: Demonstrator,
    session: Path,
    *,
    operator: Operator | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    on_demo: Callable[[DemoResult], None] | None = None,
    on_start: Callable[[DemoPlan], None] | None = None,
    on_discard: Callable[[DemoResult, Path], None] | None = None,
    abort: AbortFlag | None = None,
    library: Library | None = None,
) -> RecordReport:
    """Record `plans` into `session`, one trial file per finished demo (see the module docstring)."""
    lib = library or load_library()
    op = operator or Unattended()
    report = RecordReport(session, demonstrator.name, len(plans))
    started = time.perf_counter()
    previous: DemoPlan | None = None
    queue = list(plans)
    try:
        while queue:
            plan = queue.pop(0)
            decision = op.before(plan, previous)
            if decision == "stop":
                report.stopped = "stopped by the operator"
                break
            if decision == "skip":
                report.skipped.append(plan.index)
                continue
            if on_start:
                on_start(plan)
            result = record_one(plan, demonstrator, session, lib, on_tick=on_tick, abort=abort)
            report.kept.append(result)
            previous = plan
            if on_demo:
                on_demo(result)
            if result.trial.interrupted:
                report.stopped = result.trial.status_reason
                break
            decision = op.after(result)
            if decision == "redo":
                report.kept.pop()
                report.discarded.append(discard(result.path))
                if on_discard:
                    on_discard(result, report.discarded[-1])
                queue.insert(0, replace(plan, attempt=plan.attempt + 1, seed=demo_seed(plan.seed, plan.index,
                                                                                        plan.attempt + 1)))
            elif decision == "stop":
                report.stopped = "stopped by the operator"
                break
    except KeyboardInterrupt as e:  # between demos (within one, the pour ends upright and its trial says why)
        report.stopped = str(e) or interrupts.MESSAGES["SIGINT"]
    report.elapsed_s = time.perf_counter() - started
    return report


def record_one(
    plan: DemoPlan,
    demonstrator: Demonstrator,
    session: Path,
    library: Library | None = None,
    *,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: AbortFlag | None = None,
) -> DemoResult:
    """Pour one demo and write it as the session's next trial."""
    lib = library or load_library()
    task = task_for(plan, lib)
    trial = pour_and_write(demonstrator.rig(plan, task), demonstrator.policy(plan), task, session,
                           loop=demonstrator.loop, kind="demo", seed=plan.seed, on_tick=on_tick, abort=abort,
                           extra={"demonstrator": demonstrator.name, "person": plan.person,
                                  "plan_index": plan.index, "attempt": plan.attempt})
    return DemoResult(plan, result_of(trial, task.material.unit, Amounts(plan.initial, plan.target)), trial)


def discard(path: Path) -> Path:
    """Move a trial out of its session into `discarded/` (kept, but no longer read as a trial)."""
    folder = path.parent / DISCARDED
    folder.mkdir(exist_ok=True)
    target = folder / f"{time.strftime('%Y%m%d-%H%M%S')}-{path.name}"
    path.rename(target)
    return target
