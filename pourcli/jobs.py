"""The jobs the dashboard runs in its child process (`pourcli.live`): one pour, practice, GSSP, keyboard demos.

Each has the shape `fn(job, *, on_tick, abort) -> value`; the job is plain data (picklable).
Every pour is announced with a `PourContext` and ends with its `PourResult` (`pourcli.stream`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from pourcli.containers import load_library
from pourcli.control import AbortFlag
from pourcli.gssp.algorithm import Listener, resume, run
from pourcli.gssp.practice import practice
from pourcli.gssp.state import Iteration, RunState
from pourcli.policy.base import Policy
from pourcli.pouring import Amounts, PourResult, PourStopped, Watch, error_stats
from pourcli.record.demonstrators import KeyboardDemonstrator
from pourcli.record.loop import DemoResult, record
from pourcli.record.operators import PromptOperator
from pourcli.record.plans import DemoPlan, task_for
from pourcli.rig.factory import RigSettings
from pourcli.stream import JobStatus, LiveRecord, context_for
from pourcli.task import PourTask
from pourcli.workflow import PourJob, PourOutcome, run_job


def pour_job(job: PourJob, *, on_tick: Callable[[LiveRecord], None], abort: AbortFlag) -> PourOutcome:
    """`workflow.run_job` for the child: announces the pour, runs it, reports its result."""

    def announce(task: PourTask, policy: Policy) -> None:
        on_tick(context_for(task, policy.model_id or policy.name, rig=job.rig.kind))

    outcome = run_job(job, on_tick=on_tick, abort=abort, on_start=announce)
    on_tick(outcome.result)
    return outcome


# -- practice and GSSP -------------------------------------------------------------------------

STATUS_EVERY_S = 0.2  # fine-tuning progress is sent at most this often


class LiveListener(Listener):
    """Streams a run to the dashboard: each pour's label says the stage, the pour and the error so far.

    Abort also stops fine-tuning: the epoch callback raises KeyboardInterrupt, which keeps the best
    model so far and ends the run as interrupted (resumable).
    """

    def __init__(self, send: Callable[[LiveRecord], None], abort: AbortFlag | None, unit: str) -> None:
        self.send, self.abort, self.unit = send, abort, unit
        self.watch = Watch(send, abort, self.label)
        self.rig = RigSettings(realtime=True)  # a watched pour runs in real time
        self.text, self.kind, self.total = "", "practice", 0
        self.finished: list[PourResult] = []

    def stage(self, text: str, total: int, finished: Sequence[PourResult] = (), kind: str = "practice") -> None:
        self.text, self.total, self.kind, self.finished = text, total, kind, list(finished)

    def pour_done(self, record: PourResult, done: int, total: int) -> None:
        self.finished.append(record)
        total = total or self.total
        if total and len(self.finished) == total:  # the last: no next pour's label will say the mean
            mu = self._mean_error()
            mean = "-" if mu is None else f"{mu:.1f} {self.unit}"
            noun = "practices" if self.kind == "practice" else "pours"
            self.send(JobStatus(f"{self.text + ': ' if self.text else ''}{total} {noun} · mean |e| {mean}"))

    def _mean_error(self) -> float | None:
        """Over the stage's finished pours; an evaluation is scored on the truth, as its figures are."""
        return error_stats(self.finished, truth=self.kind == "eval").mu_e

    def label(self) -> str:
        """e.g. "iteration 2: practising with M1 · practice 3 of 10 · mean |e| 14.2 mL"."""
        noun = "practice" if self.kind == "practice" else "pour"
        parts = [self.text] if self.text else []
        parts.append(f"{noun} {len(self.finished) + 1} of {self.total}")
        mu = self._mean_error()
        if mu is not None:
            parts.append(f"mean |e| {mu:.1f} {self.unit}")
        return " · ".join(parts)

    def iteration_done(self, iteration: Iteration, threshold: float | None, unit: str, last: bool = False) -> None:
        verdict = ""
        if threshold is not None and iteration.mean_error is not None:
            verdict = (" (under the threshold: done)" if iteration.mean_error < threshold
                       else " (the last round: ending with the model that erred least)" if last
                       else " (fine-tuning next)")
        mean = "-" if iteration.mean_error is None else f"{iteration.mean_error:.1f} {unit}"
        self.send(JobStatus(f"iteration {iteration.index}: mean |e| {mean}{verdict}"))

    def fine_tune(self, parent: str, model_id: str, n_trials: int, epochs: int) -> Callable | None:
        what = f"fine-tuning {parent} -> {model_id} on {n_trials} trials"
        self.send(JobStatus(what))
        last = [0.0]

        def on_epoch(r) -> None:
            if self.abort is not None and self.abort.is_set():
                raise KeyboardInterrupt  # fit() keeps the model so far and reports it interrupted
            now = time.monotonic()
            if now - last[0] >= STATUS_EVERY_S or r.epoch == r.epochs:
                last[0] = now
                self.send(JobStatus(f"{what} (epoch {r.epoch}/{r.epochs})"))

        return on_epoch


@dataclass(frozen=True)
class Stopped:
    """A watched run stopped by the operator: what was finished is kept (the GSSP state is resumable)."""

    reason: str
    done: tuple[PourResult, ...] = ()  # the pours finished before the stop


@dataclass(frozen=True)
class PracticeJob:
    """`pour practice` as plain data, for the dashboard's child process."""

    model: str
    container: str
    material: str
    amounts: tuple[Amounts, ...] | int  # a number n: n practices of the active plan
    session: str  # the session folder
    seed: int
    guard: bool = True
    realtime: bool = True
    scale: str | None = None
    twin: str | None = None


def practice_job(job: PracticeJob, *, on_tick: Callable[[LiveRecord], None],
                 abort: AbortFlag) -> list[PourResult] | Stopped:
    """Run `pour practice` with every pour streamed; returns its records, or Stopped after an abort."""
    from pourcli.learn import registry

    lib = load_library()
    container, material = lib.container(job.container), lib.material(job.material)
    policy = registry.load_model(job.model).policy()
    listener = LiveListener(on_tick, abort, material.unit)
    listener.stage("", job.amounts if isinstance(job.amounts, int) else len(job.amounts))
    try:
        return practice(policy, container, material, job.amounts, session=Path(job.session), seed=job.seed,
                        guard=job.guard, on_pour=lambda r: listener.pour_done(r, 0, 0), watch=listener.watch,
                        realtime=job.realtime, scale=job.scale, twin=job.twin)
    except PourStopped as e:
        return Stopped(str(e), tuple(listener.finished))


@dataclass(frozen=True)
class GsspJob:
    """A started GSSP run (its state is saved in `session`), for the dashboard's child process."""

    session: str
    realtime: bool = True


def gssp_job(job: GsspJob, *, on_tick: Callable[[LiveRecord], None], abort: AbortFlag) -> RunState | Stopped:
    """Carry the run stored in `job.session` on with every pour streamed; Stopped after an abort."""
    folder = Path(job.session)
    state = resume(folder)
    listener = LiveListener(on_tick, abort, load_library().material(state.config.material).unit)
    listener.rig = RigSettings(realtime=job.realtime)
    try:
        return run(state, folder, listener)
    except (PourStopped, KeyboardInterrupt) as e:
        return Stopped(str(e) or "interrupted")


# -- keyboard demos ---------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyboardRecordJob:
    """Keyboard demos as plain data, for the dashboard's child process."""

    plans: tuple[DemoPlan, ...]
    session: str  # the session folder
    config: str | None = None  # rig configuration file (the simulated scale's calibration)
    scale: str | None = None  # the simulated scale's class


def keyboard_record_job(job: KeyboardRecordJob, *, on_tick: Callable, abort: AbortFlag,
                        keys: Callable[[], list[str]]) -> dict:
    """Record the planned keyboard demos, each streamed to the dashboard; returns the report's document."""
    from pourcli.calibration import load_calibration

    lib = load_library()
    unit = lib.material(job.plans[0].material).unit if job.plans else "mL"
    calibration = load_calibration("sim", job.config, job.scale)
    demonstrator = KeyboardDemonstrator(keys, calibration=calibration, scale=job.scale)
    operator = PromptOperator(keys, on_tick, abort, len(job.plans), unit)

    def on_start(plan: DemoPlan) -> None:
        redo = f" (redo {plan.attempt})" if plan.attempt else ""
        on_tick(context_for(task_for(plan, lib), "keyboard", label=f"demo {plan.index + 1} of {len(job.plans)}{redo}"))

    def on_demo(demo: DemoResult) -> None:
        on_tick(demo.result)

    def on_discard(demo: DemoResult, moved_to: Path) -> None:  # the screen must not show it as kept
        on_tick(replace(demo.result, trial=str(moved_to),
                        status_reason=f"discarded for a redo: moved to {moved_to.parent.name}/{moved_to.name}"))

    report = record(job.plans, demonstrator, Path(job.session), operator=operator, on_tick=on_tick,
                    on_start=on_start, on_demo=on_demo, on_discard=on_discard, abort=abort, library=lib)
    return report.as_dict()
