"""Recording human demonstrations: plan the demos, run each through the pour loop, write the trials.

A demonstration is a pour like any other (`control.pour`), stepped by a demonstrator policy on a
rig, with the overshoot guard off (a person has none). Each finished demo is written at once as a
`kind=demo` trial, so a stopped or crashed session keeps every finished demo. Between demos an
`Operator` is told what comes next and may skip, stop, or (after a demo) redo it; a redone demo's
file moves to the session's `discarded/` folder rather than being deleted.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from pourcli import sessions
from pourcli.containers import Library, load_library
from pourcli.control import LoopConfig, TickRecord, pour
from pourcli.errors import BadInput
from pourcli.policy.base import Observation, Policy
from pourcli.policy.human import KeyboardHuman, SyntheticHuman, draw_people
from pourcli.rig.base import Rig
from pourcli.rig.config import RigConfig
from pourcli.sessions import Trial
from pourcli.task import PourTask
from pourcli.workflow import PourJob, build_task

FILL_RANGE = (0.40, 0.90)  # initial amount, fraction of the container's capacity
TARGET_RANGE = (0.15, 0.85)  # shown target, fraction of the initial amount
N_PEOPLE = 6  # synthetic demonstrators taking turns
DISCARDED = "discarded"


class RecordError(BadInput):
    """A recording request that cannot be carried out as given (exit code 2)."""


@dataclass(frozen=True)
class DemoPlan:
    """One demonstration to record. Amounts are in the material's unit (mL, or g for grains)."""

    index: int  # position in the plan, from 0
    container: str
    material: str
    initial: float
    target: float  # the target shown to the demonstrator
    seed: int  # of the rig and of the synthetic person's trial-to-trial variation
    person: int  # which synthetic person pours it
    attempt: int = 0  # > 0 for a redo


def _demo_seed(seed: int, index: int, attempt: int = 0) -> int:
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0] & 0x7FFFFFFF)


def plan_demos(
    n: int,
    *,
    containers: Sequence[str] | None = None,
    material: str = "water",
    seed: int = 0,
    library: Library | None = None,
) -> list[DemoPlan]:
    """`n` demos spread evenly over the containers (the training set by default), grouped by container.

    Per demo the initial amount is drawn from 40-90% of the container's capacity and the shown
    target from 15-85% of the initial amount (whole mL or g), so every demo leaves some behind.
    """
    lib = library or load_library()
    if n < 1:
        raise RecordError(f"--n must be at least 1, got {n}")
    ids = list(containers) if containers else [c.id for c in lib.containers.values() if c.training]
    if not ids:
        raise RecordError("no containers to record with (none given and none marked training)")
    if len(set(ids)) != len(ids):
        raise RecordError("a container is listed twice in --containers")
    mat = lib.material(material)
    chosen = [lib.container(cid) for cid in ids]  # raises for an unknown id
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9D1A]))
    per_container = [n // len(chosen) + (1 if k < n % len(chosen) else 0) for k in range(len(chosen))]
    plans = []
    for container, count in zip(chosen, per_container, strict=True):
        capacity = container.capacity_ml if mat.unit == "mL" else container.capacity_ml * mat.density_g_per_ml
        for _ in range(count):
            initial = float(round(rng.uniform(*FILL_RANGE) * capacity))
            target = float(max(1.0, round(rng.uniform(*TARGET_RANGE) * initial)))
            index = len(plans)
            plan = DemoPlan(index, container.id, mat.id, initial, target, _demo_seed(seed, index), index % N_PEOPLE)
            task_for(plan, lib)  # the same validation as `pour run`
            plans.append(plan)
    return plans


def task_for(plan: DemoPlan, library: Library | None = None) -> PourTask:
    job = PourJob(target=plan.target, container=plan.container, material=plan.material, initial=plan.initial)
    return build_task(job, library)


def instructions(plan: DemoPlan, previous: DemoPlan | None, total: int, unit: str) -> list[str]:
    """What the operator does before `plan`: change container, refill, and the target to show."""
    lines = [f"demo {plan.index + 1}/{total}"]
    if previous is None or previous.container != plan.container:
        lines.append(f"mount the {plan.container} on the rig")
    lines.append(f"fill it with {plan.initial:g} {unit} of {plan.material}"
                 + (" (refill)" if previous is not None and previous.container == plan.container else ""))
    lines.append("empty the receiving container and set it on the scale")
    lines.append(f"target: pour {plan.target:g} {unit}")
    return lines


# -- demonstrators ---------------------------------------------------------------------------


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
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(guard=False))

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
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(guard=False, timeout_s=60.0))

    def policy(self, plan: DemoPlan) -> Policy:
        return KeyboardHuman(self.keys)

    def rig(self, plan: DemoPlan, task: PourTask) -> Rig:
        from pourcli.rig.sim import SimRig

        return SimRig(task, seed=plan.seed, realtime=True, calibration=self.calibration, scale=self.scale)


# -- operator --------------------------------------------------------------------------------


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


# -- recording -------------------------------------------------------------------------------


@dataclass(frozen=True)
class DemoResult:
    plan: DemoPlan
    trial: Trial
    path: Path
    summary: dict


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
        demos = [r.summary for r in self.kept]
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
            "error": _stats(np.abs(errors)) | {"bias": _r(errors.mean()) if len(errors) else None},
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
        "settled": bool(trial.extra.get("settled", False)),
        "status": trial.status,
        "status_reason": trial.status_reason,
    }


def _interrupted(trial: Trial) -> bool:
    """The operator (Ctrl-C, SIGTERM, abort) ended the pour, not its own timeout."""
    return trial.status == "aborted" and not trial.status_reason.startswith("timeout")


def record(
    plans: Sequence[DemoPlan],
    demonstrator: Demonstrator,
    session: Path,
    *,
    operator: Operator | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    on_demo: Callable[[DemoResult], None] | None = None,
    on_start: Callable[[DemoPlan], None] | None = None,
    abort: threading.Event | None = None,
    library: Library | None = None,
) -> RecordReport:
    """Record `plans` into `session`, one trial file per finished demo (see the module docstring)."""
    lib = library or load_library()
    op = operator or Unattended()
    report = RecordReport(session, demonstrator.name, len(plans))
    started = time.perf_counter()
    previous: DemoPlan | None = None
    queue = list(plans)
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
        if _interrupted(result.trial):
            report.stopped = result.trial.status_reason
            break
        decision = op.after(result)
        if decision == "redo":
            report.kept.pop()
            report.discarded.append(discard(result.path))
            queue.insert(0, replace(plan, attempt=plan.attempt + 1, seed=_demo_seed(plan.seed, plan.index,
                                                                                    plan.attempt + 1)))
        elif decision == "stop":
            report.stopped = "stopped by the operator"
            break
    report.elapsed_s = time.perf_counter() - started
    return report


def record_one(
    plan: DemoPlan,
    demonstrator: Demonstrator,
    session: Path,
    library: Library | None = None,
    *,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: threading.Event | None = None,
) -> DemoResult:
    """Pour one demo and write it as the session's next trial."""
    lib = library or load_library()
    task = task_for(plan, lib)
    policy = demonstrator.policy(plan)
    with demonstrator.rig(plan, task) as rig:
        trial = pour(rig, policy, task, config=demonstrator.loop, on_tick=on_tick, abort=abort, kind="demo",
                     seed=plan.seed)
    trial.extra.update(demonstrator=demonstrator.name, person=plan.person, plan_index=plan.index,
                       attempt=plan.attempt)
    path = sessions.write_trial(session, trial)
    return DemoResult(plan, trial, path, summarize_demo(trial, plan, lib.material(plan.material).unit))


def discard(path: Path) -> Path:
    """Move a trial out of its session into `discarded/` (kept, but no longer read as a trial)."""
    folder = path.parent / DISCARDED
    folder.mkdir(exist_ok=True)
    target = folder / f"{time.strftime('%Y%m%d-%H%M%S')}-{path.name}"
    path.rename(target)
    return target


# -- hardware: a person pours with the real container --------------------------------------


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


# -- data quality of recorded trials ---------------------------------------------------------

TRACE_TOLERANCE_G = 2.0  # poured_g vs the filtered trace's end: more apart than this is flagged
TRACE_TOLERANCE_REL = 0.03


def trial_flags(trial: Trial) -> list[str]:
    """What makes a trial doubtful as training data (empty when nothing does)."""
    flags = []
    if trial.status != "ok":
        flags.append(f"status {trial.status}: {trial.status_reason}")
    if not trial.extra.get("settled", True):
        flags.append("the scale never settled after the pour")
    if not math.isfinite(trial.poured_g):
        flags.append("no poured amount")
    elif trial.n_ticks:
        end = float(trial.weight_g[-1])
        if abs(end - trial.poured_g) > max(TRACE_TOLERANCE_G, TRACE_TOLERANCE_REL * abs(trial.poured_g)):
            flags.append(f"poured {trial.poured_g:.1f} g disagrees with the filtered trace, which ends at {end:.1f} g")
    return flags


def _range(values: list[float]) -> list[float] | None:
    finite = [v for v in values if math.isfinite(v)]
    return [round(min(finite), 2), round(max(finite), 2)] if finite else None


def session_summary(trials: Sequence[Trial]) -> dict:
    """Per session: counts, containers, and the ranges of amounts and durations of its demos."""
    demos = [t for t in trials if t.kind == "demo"]
    kinds: dict[str, int] = {}
    for t in trials:
        kinds[t.kind] = kinds.get(t.kind, 0) + 1
    return {
        "n_trials": len(trials),
        "kinds": kinds,
        "n_demos": len(demos),
        "containers": sorted({t.container for t in demos}),
        "materials": sorted({t.material for t in demos}),
        "initial_g": _range([t.initial_g for t in demos]),
        "target_g": _range([t.target_g for t in demos]),
        "poured_g": _range([t.poured_g for t in demos]),
        "duration_s": _range([t.duration_s for t in demos]),
        "n_flagged": sum(1 for t in trials if trial_flags(t)),
    }


# -- keyboard demos under the dashboard: the loop runs in the dashboard's child process ------

KEY_WAIT_S = 0.02


class PromptOperator:
    """Asks the operator through the dashboard: sends a `live.Prompt`, reads the answer from `keys()`.

    An abort while waiting is a stop.
    """

    def __init__(self, keys: Callable[[], list[str]], send: Callable, abort: threading.Event | None,
                 total: int, unit: str) -> None:
        self.keys, self.send, self.abort, self.total, self.unit = keys, send, abort, total, unit

    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        lines = instructions(plan, previous, self.total, self.unit)
        return self._ask(lines, "enter start · s skip · q stop", {"enter": "go", "s": "skip", "q": "stop"})

    def after(self, result: DemoResult) -> str:
        s = result.summary
        poured = "—" if s["poured"] is None else f"{s['poured']:.1f}"
        line = f"poured {poured} {self.unit} (target {s['target']:g}) — {s['status']}"
        return self._ask([line], "enter keep · r redo · q stop", {"enter": "keep", "r": "redo", "q": "stop"})

    def _ask(self, lines: list[str], choices: str, answers: dict[str, str]) -> str:
        from pourcli.live import Prompt

        self.keys()  # forget the keys pressed during the pour
        self.send(Prompt(tuple(lines), choices))
        while self.abort is None or not self.abort.is_set():
            for key in self.keys():
                if key in answers:
                    return answers[key]
            time.sleep(KEY_WAIT_S)
        return "stop"


@dataclass(frozen=True)
class KeyboardRecordJob:
    """Keyboard demos as plain data, for the dashboard's child process."""

    plans: tuple[DemoPlan, ...]
    session: str  # the session folder
    config: str | None = None  # rig configuration file (the simulated scale's calibration)
    scale: str | None = None  # the simulated scale's class


def keyboard_record_job(job: KeyboardRecordJob, *, on_tick: Callable, abort: threading.Event,
                        keys: Callable[[], list[str]]) -> dict:
    """Record the planned keyboard demos, each streamed to the dashboard; returns the report's document."""
    from pourcli.calibration import load_calibration
    from pourcli.live import context_for, result_of

    lib = load_library()
    unit = lib.material(job.plans[0].material).unit if job.plans else "mL"
    demonstrator = KeyboardDemonstrator(keys, calibration=load_calibration("sim", job.config), scale=job.scale)
    operator = PromptOperator(keys, on_tick, abort, len(job.plans), unit)
    contexts = {}

    def on_start(plan: DemoPlan) -> None:
        redo = f" (redo {plan.attempt})" if plan.attempt else ""
        ctx = context_for(task_for(plan, lib), "keyboard", label=f"demo {plan.index + 1} of {len(job.plans)}{redo}")
        contexts[plan.index] = ctx
        on_tick(ctx)

    def on_demo(result: DemoResult) -> None:
        ctx = contexts[result.plan.index]
        on_tick(result_of(replace(result.trial, path=result.path), ctx.unit, ctx.density_g_per_ml))

    report = record(job.plans, demonstrator, Path(job.session), operator=operator, on_tick=on_tick,
                    on_start=on_start, on_demo=on_demo, abort=abort, library=lib)
    return report.as_dict()
