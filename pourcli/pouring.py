"""One way to pour: a task on a rig with a policy, written as a trial; and a list of amounts poured so.

`pour_on` is the single way a task is poured on a rig (`pour run`, eval, practice, GSSP and
recording all go through it), `pour_and_write` pours one and writes its trial file;
`pour_amounts` pours a list of requirements with one policy (eval, practice and GSSP), side by
side in `pour_pool`'s workers (each pours with `pour_on`) where it may, and writes them in
order. Every pour ends as a `PourResult`, the one result type: in the material's unit, shown by
the CLI, streamed to the dashboard and kept in the GSSP run state.
See ARCHITECTURE.md "One pour, from --target to the trial file".
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pourcli import sessions
from pourcli.containers import Container, Material
from pourcli.control import AbortFlag, LoopConfig, TickRecord, pour
from pourcli.policy.base import Policy
from pourcli.rig.base import Rig
from pourcli.rig.factory import RigSettings, make_rig
from pourcli.sessions import Status, Trial
from pourcli.task import PourTask

log = logging.getLogger("pourcli")


@dataclass(frozen=True)
class Amounts:
    """A requirement: how much is in the source container and how much to pour (mL or g)."""

    initial: float
    target: float


@dataclass(frozen=True)
class PourResult:
    """How one pour ended, in the material's unit (mL for liquids, g for grains)."""

    initial: float
    target: float
    poured: float  # NaN when the pour gave no result
    duration_s: float
    status: Status
    status_reason: str
    unit: str
    seed: int
    trial: str  # path of the written trial ("" if none)
    timed_out: bool = False  # aborted by the pour's own timeout, not by the operator
    true_poured: float = math.nan  # really received (simulated rig only)
    guard_tripped: bool = False  # the overshoot guard turned the container back
    stall_tripped: bool = False  # the stall guard brought a hovering pour back

    @property
    def error(self) -> float:
        return self.poured - self.target

    @property
    def true_error(self) -> float:
        return self.true_poured - self.target

    @property
    def actual(self) -> float:
        """The pour's outcome as scored: the truth where the rig knows it, else the scale's reading."""
        return self.poured if math.isnan(self.true_poured) else self.true_poured

    @property
    def interrupted(self) -> bool:
        """The operator stopped the pour (Ctrl-C, SIGTERM, abort)."""
        return self.status == Status.ABORTED and not self.timed_out


def shown_unit(material_unit: str, density_g_per_ml: float) -> tuple[str, float]:
    """(unit, grams per unit) for display: mL for liquids, grams for grains."""
    return material_unit, (density_g_per_ml if material_unit == "mL" else 1.0)


def result_of(trial: Trial, unit: str, amounts: Amounts | None = None) -> PourResult:
    """The result of a written trial in `unit` (the material's); `amounts` as requested, else the trial's."""
    per_unit = shown_unit(unit, trial.density_g_per_ml)[1]
    a = amounts or Amounts(trial.initial_g / per_unit, trial.target_g / per_unit)
    return PourResult(a.initial, a.target, trial.poured_g / per_unit, trial.duration_s, trial.status,
                      trial.status_reason, unit, trial.seed, str(trial.path or ""), trial.timed_out,
                      trial.true_poured_g / per_unit, math.isfinite(trial.guard_tripped_s),
                      math.isfinite(trial.stall_tripped_s))


@dataclass(frozen=True)
class ErrorStats:
    """mu_e and sigma_e as in the paper: mean and sd of |poured - target| over the pours with a result."""

    mu_e: float | None
    sigma_e: float | None
    n: int
    n_not_ok: int

    def to_json(self, unit: str) -> dict:
        return {"mu_e": self.mu_e, "sigma_e": self.sigma_e, "n": self.n, "n_not_ok": self.n_not_ok, "unit": unit}


def error_stats(results: Sequence[PourResult], *, truth: bool = False) -> ErrorStats:
    """Over the scale's readings, or with `truth` over what was really received where the rig knows it."""
    e = np.array([abs(a - r.target) for r in results if math.isfinite(a := r.actual if truth else r.poured)])
    return ErrorStats(float(e.mean()) if len(e) else None, float(e.std(ddof=1)) if len(e) > 1 else None,
                      len(results), sum(r.status != Status.OK for r in results))


def hang_counts(pours: Sequence[PourResult]) -> dict:
    """How many pours ran into the timeout, or were ended by the overshoot or the stall guard."""
    return {"n_timed_out": sum(p.timed_out for p in pours), "n_guard_tripped": sum(p.guard_tripped for p in pours),
            "n_stall_tripped": sum(p.stall_tripped for p in pours)}


def pour_and_write(
    rig: Rig,
    policy: Policy,
    task: PourTask,
    session: Path,
    *,
    loop: LoopConfig,
    kind: str,
    seed: int,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: AbortFlag | None = None,
    extra: dict | None = None,
) -> Trial:
    """One pour of `task` on `rig` (connected here, closed on every way out); the trial is written
    whatever the outcome, with `extra` as further attributes. Its `path` says where."""
    trial = pour_on(rig, policy, task, loop=loop, kind=kind, seed=seed, on_tick=on_tick, abort=abort)
    trial.extra.update(extra or {})
    sessions.write_trial(session, trial)
    return trial


def pour_on(
    rig: Rig,
    policy: Policy,
    task: PourTask,
    *,
    loop: LoopConfig,
    kind: str,
    seed: int,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: AbortFlag | None = None,
) -> Trial:
    """One pour of `task` on `rig`, connected here and closed on every way out; the trial, not written."""
    with rig:
        for warning in getattr(rig, "warnings", ()):
            log.warning("%s", warning)
        return pour(rig, policy, task, config=loop, on_tick=on_tick, abort=abort, kind=kind, seed=seed)


class PourStopped(Exception):
    """Ctrl-C, SIGTERM or an abort request stopped a pour of a list; what was finished is kept."""


@dataclass(frozen=True)
class Watch:
    """Live hooks for every pour of a list (the dashboard's child process sets them, see `pourcli.jobs`).

    Each pour is announced with a `PourContext` labelled by `label()`, streams its ticks to
    `send` and ends with its `PourResult`; `abort` stops the pour in progress (it ends upright and
    is written).
    """

    send: Callable[[object], None]
    abort: AbortFlag | None = None
    label: Callable[[], str] = str


def pour_amounts(
    policy: Policy,
    container: Container,
    material: Material,
    amounts: Sequence[Amounts],
    seeds: Sequence[int],
    *,
    session: Path,
    kind: str,
    rig: RigSettings | None = None,
    loop: LoopConfig | None = None,
    on_pour: Callable[[PourResult], None] | None = None,
    watch: Watch | None = None,
    meanwhile: Callable[[], None] | None = None,
) -> list[PourResult]:
    """Pour each requirement once with `policy`, writing `kind` trials to `session`.

    `meanwhile`: work for this process while the pours run side by side in the workers (not called
    when they pour one by one, here).

    A pour stopped by the operator (Ctrl-C, SIGTERM, abort) raises PourStopped: its trial is on
    disk (status aborted) but is not part of the result, so a resumed run pours it again.
    """
    from pourcli import pour_pool
    from pourcli.stream import context_for

    rig, loop = rig or RigSettings(), loop or LoopConfig()
    tasks = [PourTask(container, material, material.to_grams(a.initial), material.to_grams(a.target))
             for a in amounts]
    pooled = (pour_pool.pooled_pours(policy, tasks, seeds, rig=rig, loop=loop, kind=kind, meanwhile=meanwhile)
              if pour_pool.can_pool(policy, rig, len(tasks), watched=watch is not None) else None)
    out = []
    try:
        for a, task, seed in zip(amounts, tasks, seeds, strict=True):
            if pooled is not None:
                trial = next(pooled)
                sessions.write_trial(session, trial)
            else:
                if watch is not None:
                    watch.send(context_for(task, policy.model_id or policy.name, rig=rig.kind, label=watch.label()))
                trial = pour_and_write(make_rig(rig, task, seed), policy, task, session, loop=loop, kind=kind,
                                       seed=seed, on_tick=None if watch is None else watch.send,
                                       abort=None if watch is None else watch.abort)
            result = result_of(trial, material.unit, a)
            if watch is not None:
                watch.send(result)
            if result.interrupted:
                raise PourStopped(trial.status_reason)
            out.append(result)
            if on_pour is not None:
                on_pour(result)
    finally:
        if pooled is not None:
            pooled.close()  # nothing more is started in the workers
    return out
