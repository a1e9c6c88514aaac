"""One robot pour as a job: validate the request, build rig and policy, pour, write the trial.

A `PourJob` is plain data (picklable), so the same job runs in-process (`--no-tui`, `--json`,
tests) or in a child process that streams tick records to the dashboard.
"""

from __future__ import annotations

import logging
import math
import random
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pourcli import sessions
from pourcli.containers import Library, Material, load_library
from pourcli.control import LoopConfig, TickRecord, pour
from pourcli.errors import BadInput
from pourcli.policy.base import Policy
from pourcli.policy.baselines import BASELINES, make_baseline
from pourcli.rig.base import Rig
from pourcli.sessions import Trial
from pourcli.task import PourTask

log = logging.getLogger("pourcli")

DEFAULT_BASELINE = "switch-slow"  # used until a learned model is available


class JobError(BadInput):
    """The request cannot be carried out as given (bad input: exit code 2)."""


@dataclass(frozen=True)
class PourJob:
    target: float  # mL for liquids, g for grains
    container: str = "red-cup"
    material: str = "water"
    initial: float | None = None  # mL / g; None = the container's default fill
    policy: str | None = None  # a baseline name; None = the learned model
    model: str | None = None  # model id; None or "auto" = the model selected for the container and material
    session: str = "runs"
    seed: int | None = None  # None = a fresh random seed (recorded in the trial)
    rig: str = "sim"  # "sim" | "hardware"
    config: str | None = None  # rig configuration file (default: $POUR_RIG_CONFIG or the per-user file)
    realtime: bool = False
    scale: str | None = None  # the simulated scale's class; None = [sim] scale of the rig configuration
    twin: str | None = None  # the simulated rig behaves as this twin (`pour twin fit`; its scale is the twin's)
    kind: str = "eval"
    loop: LoopConfig = field(default_factory=LoopConfig)


@dataclass(frozen=True)
class PourOutcome:
    trial: Trial
    path: Path
    summary: dict
    notes: list[str] = field(default_factory=list)  # which model was picked and why, range warnings


def build_task(job: PourJob, library: Library | None = None) -> PourTask:
    """The validated task of a job; raises JobError (or LibraryError) for bad input."""
    lib = library or load_library()
    container = lib.container(job.container)
    material = lib.material(job.material)
    unit = material.unit
    capacity = container.capacity_ml if unit == "mL" else container.capacity_ml * material.density_g_per_ml
    initial = job.initial if job.initial is not None else _default_fill(container.default_fill_ml, material)
    for name, value in (("target", job.target), ("initial", initial)):
        if not math.isfinite(value) or value <= 0:
            raise JobError(f"--{name} must be a positive number of {unit}, got {value:g}")
    if initial > capacity:
        raise JobError(f"--initial {initial:g} {unit} does not fit the {container.id} ({capacity:.0f} {unit})")
    if job.target >= initial:
        raise JobError(f"--target {job.target:g} {unit} must be below the initial amount ({initial:g} {unit})")
    return PourTask(container, material, material.to_grams(initial), material.to_grams(job.target))


def _default_fill(fill_ml: float, material: Material) -> float:
    return fill_ml if material.unit == "mL" else round(fill_ml * material.density_g_per_ml, -1)


def build_policy(job: PourJob, notes: list[str] | None = None) -> Policy:
    """A baseline when one is named, else a learned model: the one named, or with none (or "auto")
    the one `registry.select_model` picks for the container and material (the GSSP-specialized
    model, else the default). Until a learned model exists, the default is a baseline.
    Appends to `notes` which model was picked and why, and a warning when the task is outside
    the ranges the model was trained on.
    """
    if job.policy is not None:
        if job.policy not in BASELINES:
            raise JobError(f"unknown policy {job.policy!r} (known: {', '.join(BASELINES)})")
        return make_baseline(job.policy)
    from pourcli.learn import registry  # torch is imported only when a model is used
    from pourcli.learn.card import range_warning

    notes = notes if notes is not None else []
    model_id = job.model
    if model_id in (None, "auto"):
        model_id, why = registry.select_model(job.container, job.material)
        if model_id is None:
            notes.append(f"{why}: pouring with the baseline {DEFAULT_BASELINE}")
            return make_baseline(DEFAULT_BASELINE)
        notes.append(f"model {why}")
    model = registry.load_model(model_id)
    if (warning := range_warning(model.card, build_task(job))) is not None:
        notes.append(f"warning: {warning}")
    return model.policy()


def build_rig(job: PourJob, task: PourTask, seed: int) -> Rig:
    """The job's rig, with the stored scale calibration applied to every reading."""
    if job.rig == "sim":
        from pourcli.calibration import load_calibration
        from pourcli.rig.config import resolve_scale_class
        from pourcli.twin.rig import sim_rig

        return sim_rig(task, seed=seed, realtime=job.realtime, calibration=load_calibration("sim", job.config),
                       scale=resolve_scale_class("sim", job.scale, job.config), twin=job.twin)
    if job.twin is not None:
        raise JobError("--twin needs the simulated rig (--rig sim)")
    if job.rig == "hardware":
        from pourcli.rig.config import load_rig_config
        from pourcli.rig.hardware import HardwareRig

        return HardwareRig(load_rig_config(job.config))
    raise JobError(f"unknown rig {job.rig!r} (known: sim, hardware)")


def run_job(
    job: PourJob,
    *,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: threading.Event | None = None,
) -> PourOutcome:
    """Validate, pour and write the trial. Bad input raises before anything moves."""
    task = build_task(job)
    notes: list[str] = []
    policy = build_policy(job, notes)
    session = sessions.resolve_session(job.session, create=True)
    seed = job.seed if job.seed is not None else random.SystemRandom().randrange(2**31)
    trial, path = pour_and_write(job, task, policy, session, seed, on_tick=on_tick, abort=abort)
    return PourOutcome(trial, path, {**summarize(trial, session, task), "notes": notes}, notes)


def pour_and_write(
    job: PourJob,
    task: PourTask,
    policy: Policy,
    session: Path,
    seed: int,
    *,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: threading.Event | None = None,
) -> tuple[Trial, Path]:
    """One pour of `task` on the job's rig; the trial is written whatever the outcome."""
    rig = build_rig(job, task, seed)
    with rig:
        rig.connect()
        for warning in getattr(rig, "warnings", ()):
            log.warning("%s", warning)
        trial = pour(rig, policy, task, config=job.loop, on_tick=on_tick, abort=abort, kind=job.kind, seed=seed)
    return trial, sessions.write_trial(session, trial)


def summarize(trial: Trial, session: Path, task: PourTask) -> dict:
    """The `pour run --json` document (DESIGN.md "Machine-readable output").

    `poured_*` and `error_*` are what the scale read; `true_poured_*` and `true_error_*` what the
    receiver really got, known on the simulated rig only: null on hardware, whose scale is the
    only measurement there is.
    """
    m = task.material
    density = m.density_g_per_ml
    error_g = trial.poured_g - trial.target_g
    true_error_g = trial.true_poured_g - trial.target_g
    return {
        "session": session.name,
        "trial": str(trial.path),
        "container": trial.container,
        "material": trial.material,
        "unit": m.unit,
        "initial_ml": round(trial.initial_g / density, 2),
        "target_ml": round(trial.target_g / density, 2),
        "poured_ml": _round(trial.poured_g / density),
        "error_ml": _round(error_g / density),
        "initial_g": round(trial.initial_g, 2),
        "target_g": round(trial.target_g, 2),
        "poured_g": _round(trial.poured_g),
        "error_g": _round(error_g),
        "true_poured_ml": _round(trial.true_poured_g / density),
        "true_error_ml": _round(true_error_g / density),
        "true_poured_g": _round(trial.true_poured_g),
        "true_error_g": _round(true_error_g),
        "duration_s": round(trial.duration_s, 3),
        "policy": trial.policy,
        "model": trial.model,
        "seed": trial.seed,
        "guard": bool(trial.extra.get("guard", False)),
        "status": trial.status,
        "status_reason": trial.status_reason,
    }


def _round(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 2)
