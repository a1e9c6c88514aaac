"""One robot pour as a job (`pour run`): validate the request, choose the policy, pour, write the trial.

A `PourRequest` says what to pour (validated into a `PourTask` by `build_task`); a `PourJob` adds
the policy, the rig, the loop limits and where the trial goes. Both are plain data (picklable), so
the same job runs in-process (`--no-tui`, `--json`, tests) or in a child process that streams
its records to the dashboard (`pourcli.jobs.pour_job`).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pourcli import sessions
from pourcli.containers import Container, Library, Material, capacity_in_unit, load_library, rounded_fill
from pourcli.control import AbortFlag, LoopConfig, TickRecord
from pourcli.errors import BadInput
from pourcli.policy.base import Policy
from pourcli.policy.baselines import BASELINES, make_baseline
from pourcli.pouring import PourResult, pour_and_write, result_of
from pourcli.rig.factory import RigSettings, calibration_note, make_rig
from pourcli.sessions import Trial
from pourcli.task import PourTask

DEFAULT_BASELINE = "switch-slow"  # used until a learned model is available


class JobError(BadInput):
    """The request cannot be carried out as given (bad input: exit code 2)."""


SEED_LIMIT = 2**63  # seeds are stored in the trial as a 64-bit integer
# The finest step a scale reports (the simulated scale's quantization): a smaller target cannot be seen.
SCALE_RESOLUTION_G = 0.05


def check_seed(seed: int | None, option: str = "--seed") -> None:
    """A seed the rig and the trial file can both take (0 <= seed < 2**63); None = a random one."""
    if seed is not None and not 0 <= seed < SEED_LIMIT:
        raise JobError(f"{option} must be between 0 and {SEED_LIMIT - 1}, got {seed}")


@dataclass(frozen=True)
class PourRequest:
    """What to pour: the amounts in the material's unit (mL for liquids, g for grains)."""

    target: float
    container: str = "red-cup"
    material: str = "water"
    initial: float | None = None  # None = the container's default fill


@dataclass(frozen=True)
class PourJob:
    """`pour run`: one request, the policy that pours it, on which rig, and where the trial goes."""

    request: PourRequest
    policy: str | None = None  # a baseline name; None = the learned model
    model: str | None = None  # model id; None or "auto" = the model selected for the container and material
    session: str = "runs"
    seed: int | None = None  # None = a fresh random seed (recorded in the trial)
    kind: str = "eval"
    rig: RigSettings = field(default_factory=RigSettings)
    loop: LoopConfig = field(default_factory=LoopConfig)


@dataclass(frozen=True)
class PourOutcome:
    """A finished `pour run`: its result, the trial, the `--json` document and the notes on the policy."""

    result: PourResult
    trial: Trial
    summary: dict
    notes: list[str] = field(default_factory=list)  # which model was picked and why, range warnings


def build_task(request: PourRequest, library: Library | None = None,
               names: tuple[str, str] = ("--target", "--initial")) -> PourTask:
    """The validated task of a request; raises JobError (or LibraryError) for bad input, naming the
    target and the initial amount as `names` (the options they came from)."""
    lib = library or load_library()
    container = lib.container(request.container)
    material = lib.material(request.material)
    unit = material.unit
    capacity = capacity_in_unit(container, material)
    initial = request.initial if request.initial is not None else _default_fill(container, material)
    target_name, initial_name = names
    for name, value in ((target_name, request.target), (initial_name, initial)):
        if not math.isfinite(value) or value <= 0:
            raise JobError(f"{name} must be a positive number of {unit}, got {value:g}")
    if initial > capacity:
        raise JobError(f"{initial_name} {initial:g} {unit} does not fit the {container.id} ({capacity:.0f} {unit})")
    if request.target >= initial:
        raise JobError(f"{target_name} {request.target:g} {unit} must be below the initial amount "
                       f"({initial:g} {unit})")
    if material.to_grams(request.target) < SCALE_RESOLUTION_G:
        raise JobError(f"{target_name} {request.target:g} {unit} is below what the scale resolves "
                       f"({SCALE_RESOLUTION_G:g} g)")
    return PourTask(container, material, material.to_grams(initial), material.to_grams(request.target))


def _default_fill(container: Container, material: Material) -> float:
    if material.unit == "mL":
        return container.default_fill_ml
    return rounded_fill(container.default_fill_ml * material.density_g_per_ml, capacity_in_unit(container, material))


def _rig_of(rig: RigSettings) -> tuple[str | None, str | None]:
    """(scale class, twin) of the rig a pour runs on, as a GSSP card records its own; (None, None),
    any, on hardware: its models practised on a simulated rig, a twin of it or not."""
    if rig.kind != "sim":
        return None, None
    if rig.twin:
        return None, rig.twin  # a twin brings its own scale
    from pourcli.rig.config import resolve_scale_class

    return resolve_scale_class("sim", rig.scale, rig.config), ""


def named_policy(policy: str | None = None, model: str | None = None) -> Policy:
    """The baseline named `policy`, else the learned model `model` (an id: no selection here)."""
    if policy is not None:
        if policy not in BASELINES:
            raise JobError(f"unknown policy {policy!r} (known: {', '.join(BASELINES)})")
        return make_baseline(policy)
    from pourcli.learn import registry  # torch is imported only when a model is used

    return registry.load_model(model).policy()


def build_policy(job: PourJob, task: PourTask, notes: list[str] | None = None) -> Policy:
    """A baseline when one is named, else a learned model: the one named, or with none (or "auto")
    the one `registry.select_model` picks for the container and material (the GSSP-specialized
    model, else the default). Until a learned model exists, the default is a baseline.
    Appends to `notes` which model was picked and why, and a warning when the task is outside
    the ranges the model was trained on. The model is loaded once.
    """
    if job.policy is not None:
        return named_policy(job.policy)
    from pourcli.learn import registry  # torch is imported only when a model is used
    from pourcli.learn.card import range_warning

    notes = notes if notes is not None else []
    model_id = job.model
    if model_id in (None, "auto"):
        model_id, why = registry.select_model(task.container.id, task.material.id, *_rig_of(job.rig))
        if model_id is None:
            notes.append(f"{why}: pouring with the baseline {DEFAULT_BASELINE}")
            return make_baseline(DEFAULT_BASELINE)
        notes.append(f"model {why}")
    model = registry.load_model(model_id)
    if (warning := range_warning(model.card, task)) is not None:
        notes.append(f"warning: {warning}")
    return model.policy()


def run_job(
    job: PourJob,
    *,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: AbortFlag | None = None,
    on_start: Callable[[PourTask, Policy], None] | None = None,
) -> PourOutcome:
    """Validate, pour and write the trial. Bad input raises before anything moves.

    `on_start` hears the validated task and the chosen policy just before the pour (the
    dashboard's job announces the pour with them: the model is loaded once).
    """
    task = build_task(job.request)
    check_seed(job.seed)
    job.rig.check()
    notes: list[str] = []
    policy = build_policy(job, task, notes)
    if note := calibration_note(job.rig):
        notes.append(note)
    session = sessions.resolve_session(job.session, create=True)
    seed = job.seed if job.seed is not None else random.SystemRandom().randrange(2**31)
    if on_start is not None:
        on_start(task, policy)
    trial = pour_and_write(make_rig(job.rig, task, seed), policy, task, session, loop=job.loop, kind=job.kind,
                           seed=seed, on_tick=on_tick, abort=abort)
    result = result_of(trial, task.material.unit)
    return PourOutcome(result, trial, {**summarize(trial, session, task), "notes": notes}, notes)


def summarize(trial: Trial, session: Path, task: PourTask) -> dict:
    """The `pour run --json` document (ARCHITECTURE.md "Machine-readable output").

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
        "guard": trial.guard,
        "status": trial.status,
        "status_reason": trial.status_reason,
        "late_ticks": int(trial.extra.get("late_ticks", 0)),  # host stalls the pour rode out
    }


def _round(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 2)
