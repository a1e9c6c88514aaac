"""Practice and generalization by self-supervised practicing (GSSP, the paper's Algorithm 1).

A *practice* is a robot pour with a model to a random requirement (initial > target), written as
a `kind=practice` trial; its `poured_g` is the actual outcome, which fine-tuning uses as f_2pour.

- batch: practice n (paper: 36-54) with the base model, fine-tune it once on those practices.
- gradual: practice n (5-15) with the current model; stop once their mean error is under the
  threshold, else fine-tune the current model on all practices so far, draw new requirements
  and practice again (at most `max_iterations` rounds).

Both evaluate the base and the final model on the same fixed amounts and rig seeds (those of
`pour eval --seed <eval_seed>`). The run state (config, requirements per iteration, every pour,
the models made, the evaluations) is a JSON file in the practice session folder, rewritten
atomically after each pour, so an interrupted run resumes without pouring anything again.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from pourcli import sessions
from pourcli.containers import Container, Material, load_library
from pourcli.control import LoopConfig
from pourcli.errors import BadInput
from pourcli.evaluate import Amounts, draw_amounts
from pourcli.live import JobStatus, LiveRecord, context_for, result_of
from pourcli.policy.base import Policy
from pourcli.task import PourTask
from pourcli.workflow import PourJob, build_task, pour_and_write

STATE_FILE = "gssp-state.json"
STATE_SCHEMA = "pourcli.gssp/1"
HUMAN_ERROR_ML = 12.37  # the paper's average human pouring error
DEFAULT_THRESHOLD = 2 * HUMAN_ERROR_ML  # Algorithm 1: twice the average human error
DEFAULT_N = {"batch": 36, "gradual": 10}
DEFAULT_MAX_ITERATIONS = 6
DEFAULT_EPOCHS = 300  # measured: on 36 practices the validation loss levels off by epoch ~300 (best 329 of 600)
MODES = ("batch", "gradual")
_PRACTICE_SEED_BASE = 1_000_000  # practice amounts and rig seeds never collide with `pour eval`'s


class GsspError(BadInput):
    """A GSSP or practice request that cannot be carried out (bad input: exit code 2)."""


class PracticeInterrupted(Exception):
    """Ctrl-C, SIGTERM or an abort request stopped a pour; what was finished is kept."""


# -- practices ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class PourRecord:
    """One finished pour of a practice or an evaluation, in the material's unit (mL or g)."""

    initial: float
    target: float
    poured: float  # NaN when the pour gave no result
    status: str
    trial: str  # file name in the session folder
    seed: int
    status_reason: str = ""

    @property
    def error(self) -> float:
        return self.poured - self.target

    def to_json(self) -> dict:
        return finite_json({**asdict(self), "error": self.error})


def error_stats(records: Sequence[PourRecord], unit: str) -> dict:
    """{mu_e, sigma_e, n, n_not_ok, unit}: mean and sd of |poured - target| over the pours with a result."""
    e = np.array([abs(r.error) for r in records if math.isfinite(r.poured)])
    return {
        "mu_e": float(e.mean()) if len(e) else None,
        "sigma_e": float(e.std(ddof=1)) if len(e) > 1 else None,
        "n": len(records),
        "n_not_ok": sum(r.status != "ok" for r in records),
        "unit": unit,
    }


def practice_amounts(container: Container, material: Material, n: int, seed: int, iteration: int = 1) -> list[Amounts]:
    """n random practice requirements (initial > target), fixed by seed and iteration."""
    return draw_amounts(container, material, n, _PRACTICE_SEED_BASE + 1000 * seed + iteration)


def practice_seed(seed: int, iteration: int, k: int) -> int:
    """The rig seed of practice k of an iteration."""
    return _PRACTICE_SEED_BASE + 100_000 * seed + 1000 * iteration + k


@dataclass(frozen=True)
class Watch:
    """Live hooks for every pour (the dashboard's child process sets them, see `pourcli.live`).

    Each pour is announced with a `PourContext` labelled by `label()`, streams its ticks to
    `send` and ends with a `PourResult`; `abort` stops the pour in progress (it ends upright and
    is written). `realtime` paces the simulated rig in real time, as a watched pour is.
    """

    send: Callable[[LiveRecord], None]
    abort: threading.Event | None = None
    label: Callable[[], str] = str
    realtime: bool = True


def pour_amounts(
    policy: Policy,
    container: Container,
    material: Material,
    amounts: Sequence[Amounts],
    seeds: Sequence[int],
    *,
    session: Path,
    kind: str = "practice",
    guard: bool = True,
    scale: str | None = None,
    on_pour: Callable[[PourRecord], None] | None = None,
    watch: Watch | None = None,
    twin: str | None = None,
) -> list[PourRecord]:
    """Pour each requirement once with `policy`, writing `kind` trials to `session` (on `twin`'s rig if given).

    `scale`: the simulated scale's class (None: the rig configuration's).
    A pour stopped by the operator (Ctrl-C, SIGTERM, abort) raises PracticeInterrupted: its trial
    is on disk (status aborted) but is not part of the result, so a resumed run pours it again.
    """
    job = PourJob(target=1.0, container=container.id, material=material.id, kind=kind, loop=LoopConfig(guard=guard),
                  realtime=watch is not None and watch.realtime, scale=scale, twin=twin)
    out = []
    for a, seed in zip(amounts, seeds, strict=True):
        task = PourTask(container, material, material.to_grams(a.initial), material.to_grams(a.target))
        if watch is None:
            trial, path = pour_and_write(job, task, policy, session, seed)
        else:
            ctx = context_for(task, policy.model_id or policy.name, label=watch.label())
            watch.send(ctx)
            trial, path = pour_and_write(job, task, policy, session, seed, on_tick=watch.send, abort=watch.abort)
            watch.send(result_of(replace(trial, path=path), ctx.unit, ctx.density_g_per_ml))
        if trial.status == "aborted" and not trial.status_reason.startswith("timeout"):
            raise PracticeInterrupted(trial.status_reason)
        record = PourRecord(a.initial, a.target, material.from_grams(trial.poured_g), trial.status, path.name, seed,
                            trial.status_reason)
        out.append(record)
        if on_pour is not None:
            on_pour(record)
    return out


def practice(
    policy: Policy,
    container: Container,
    material: Material,
    amounts: Sequence[Amounts],
    *,
    session: Path,
    seed: int = 0,
    guard: bool = True,
    scale: str | None = None,
    on_pour: Callable[[PourRecord], None] | None = None,
    watch: Watch | None = None,
    twin: str | None = None,
) -> list[PourRecord]:
    """`pour practice`: pour each requirement once as a practice (rig seeds fixed by `seed`)."""
    seeds = [practice_seed(seed, 0, k) for k in range(len(amounts))]
    return pour_amounts(policy, container, material, amounts, seeds, session=session, guard=guard, scale=scale,
                        on_pour=on_pour, watch=watch, twin=twin)


def parse_amounts(text: str, container: Container, material: Material) -> list[Amounts]:
    """`"400:100,300:150"` (initial:target pairs, mL or g) as validated requirements."""
    out = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        try:
            initial, target = (float(v) for v in item.split(":"))
        except ValueError:
            raise GsspError(f"--amounts: {item!r} is not INITIAL:TARGET (e.g. 400:120)") from None
        build_task(PourJob(target=target, initial=initial, container=container.id, material=material.id))
        out.append(Amounts(initial, target))
    if not out:
        raise GsspError("--amounts: give at least one INITIAL:TARGET pair")
    return out


# -- the run state -----------------------------------------------------------------------------


@dataclass(frozen=True)
class GsspConfig:
    mode: str
    container: str
    material: str
    base_model: str
    n: int
    threshold: float = DEFAULT_THRESHOLD  # mL for liquids, g for grains (gradual only)
    max_iterations: int = DEFAULT_MAX_ITERATIONS  # gradual only
    epochs: int = DEFAULT_EPOCHS
    eval_pours: int = 15
    eval_seed: int = 0
    seed: int = 0
    with_demos: tuple[str, ...] = ()  # session folders whose demos are added to the practices
    guard: bool = True
    scale: str | None = None  # the simulated scale's class, fixed when the run starts (None: the default)
    twin: str | None = None  # practice and evaluate on this twin's rig (its own scale)

    def check(self) -> GsspConfig:
        if self.mode not in MODES:
            raise GsspError(f"unknown --mode {self.mode!r} (known: {', '.join(MODES)})")
        for name, value, low in (("n", self.n, 2), ("max-iterations", self.max_iterations, 1),
                                 ("epochs", self.epochs, 1), ("eval-pours", self.eval_pours, 0)):
            if value < low:
                raise GsspError(f"--{name} must be at least {low}, got {value}")
        if not (math.isfinite(self.threshold) and self.threshold > 0):
            raise GsspError(f"--threshold must be a positive amount, got {self.threshold:g}")
        return self

    @property
    def iterations_allowed(self) -> int:
        return 1 if self.mode == "batch" else self.max_iterations


@dataclass
class Iteration:
    index: int  # 1-based
    model: str  # the model that practiced
    requirements: list[Amounts]
    pours: list[PourRecord] = field(default_factory=list)
    mean_error: float | None = None  # set once all n practices are in
    fine_tuned: str | None = None  # the model made from the practices so far (id chosen before training)
    fine_tune_done: bool = False


@dataclass
class Evaluation:
    model: str
    pours: list[PourRecord] = field(default_factory=list)


@dataclass
class RunState:
    config: GsspConfig
    iterations: list[Iteration] = field(default_factory=list)
    before: Evaluation | None = None
    after: Evaluation | None = None
    converged: bool = False
    done: bool = False

    @property
    def new_model(self) -> str:
        """The model the run ends with (the base model if it already met the threshold)."""
        for it in reversed(self.iterations):
            if it.fine_tune_done:
                return it.fine_tuned or self.config.base_model
        return self.config.base_model

    @property
    def models_made(self) -> list[str]:
        return [it.fine_tuned for it in self.iterations if it.fine_tune_done and it.fine_tuned]

    def to_json(self) -> dict:
        def pours(records: list[PourRecord]) -> list[dict]:
            return [r.to_json() for r in records]

        def evaluation(e: Evaluation | None) -> dict | None:
            return None if e is None else {"model": e.model, "pours": pours(e.pours)}

        cfg = asdict(self.config)
        cfg["with_demos"] = list(self.config.with_demos)
        return {
            "schema": STATE_SCHEMA,
            "config": cfg,
            "iterations": [
                {"index": it.index, "model": it.model,
                 "requirements": [[a.initial, a.target] for a in it.requirements],
                 "pours": pours(it.pours), "mean_error": it.mean_error,
                 "fine_tuned": it.fine_tuned, "fine_tune_done": it.fine_tune_done}
                for it in self.iterations
            ],
            "before": evaluation(self.before),
            "after": evaluation(self.after),
            "converged": self.converged,
            "done": self.done,
        }

    @classmethod
    def from_json(cls, raw: dict, source: Path) -> RunState:
        if raw.get("schema") != STATE_SCHEMA:
            raise GsspError(f"{source}: not a GSSP run state (schema {raw.get('schema')!r})")

        def pours(items: list[dict]) -> list[PourRecord]:
            keys = {f.name for f in fields(PourRecord)}
            return [PourRecord(**{k: math.nan if (k == "poured" and p[k] is None) else p[k] for k in keys})
                    for p in items]

        def evaluation(e: dict | None) -> Evaluation | None:
            return None if e is None else Evaluation(e["model"], pours(e["pours"]))

        try:
            cfg = dict(raw["config"])
            cfg["with_demos"] = tuple(cfg.get("with_demos", ()))
            return cls(
                config=GsspConfig(**cfg),
                iterations=[
                    Iteration(it["index"], it["model"], [Amounts(*a) for a in it["requirements"]],
                              pours(it["pours"]), it["mean_error"], it["fine_tuned"], it["fine_tune_done"])
                    for it in raw["iterations"]
                ],
                before=evaluation(raw["before"]),
                after=evaluation(raw["after"]),
                converged=raw["converged"],
                done=raw["done"],
            )
        except (KeyError, TypeError) as e:
            raise GsspError(f"{source}: malformed GSSP run state ({e})") from None

    def save(self, folder: Path) -> Path:
        """Write the state atomically: a crash leaves the previous state or the new one, never half."""
        path = folder / STATE_FILE
        tmp = folder / f".{STATE_FILE}.tmp-{os.getpid()}"
        try:
            with open(tmp, "w") as fh:
                json.dump(finite_json(self.to_json()), fh, indent=2, allow_nan=False)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path

    @classmethod
    def load(cls, folder: Path) -> RunState | None:
        path = folder / STATE_FILE
        if not path.is_file():
            return None
        try:
            raw = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise GsspError(f"{path}: unreadable GSSP run state ({e})") from None
        return cls.from_json(raw, path)


def finite_json(value: Any) -> Any:
    """NaN (a pour without a result) as JSON null, everywhere in a document."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


# -- the algorithm -----------------------------------------------------------------------------


class Listener:
    """What a GSSP run reports as it goes; the CLI draws progress from it. The default is silent."""

    watch: Watch | None = None  # live hooks for each pour (the dashboard's), none by default

    def stage(self, text: str, total: int, finished: Sequence[PourRecord] = (), kind: str = "practice") -> None:
        """A stage of `total` pours (kind practice or eval) starts or resumes after the `finished` ones."""

    def pour_done(self, record: PourRecord, done: int, total: int) -> None:
        """A pour of the current stage finished."""

    def iteration_done(self, iteration: Iteration, threshold: float | None, unit: str) -> None:
        """An iteration's practices are all in (mean_error is set)."""

    def fine_tune(self, parent: str, model_id: str, n_trials: int, epochs: int) -> Callable | None:
        """Fine-tuning starts; returns an `on_epoch` callback (or None)."""
        return None


def start(config: GsspConfig, session: Path) -> RunState:
    """A new run in `session`, or the stored one when the session holds the same run (resume).

    A session holding a different run is an error: resume it with `--resume`, or use another.
    """
    config.check()
    stored = RunState.load(session)
    if stored is None:
        state = RunState(config)
        state.save(session)
        return state
    if _comparable(stored.config) != _comparable(config):
        c = stored.config
        raise GsspError(f"session {session.name} holds another GSSP run ({c.mode}, {c.container} · {c.material}, "
                        f"base {c.base_model}); resume it with --resume {session.name} or choose another --session")
    return stored


def _comparable(config: GsspConfig) -> dict:
    return asdict(replace(config, with_demos=tuple(sorted(config.with_demos))))


def resume(session: Path) -> RunState:
    state = RunState.load(session)
    if state is None:
        raise GsspError(f"session {session.name} holds no GSSP run ({STATE_FILE} not found)")
    return state


def run(state: RunState, session: Path, listener: Listener | None = None) -> RunState:
    """Carry the run to its end from wherever it stopped. Returns the finished state."""
    from pourcli.learn import registry

    listen = listener or Listener()
    cfg = state.config
    lib = load_library()
    container, material = lib.container(cfg.container), lib.material(cfg.material)
    unit = material.unit
    registry.load_model(cfg.base_model)  # a missing or broken base model fails before anything moves
    eval_amounts = draw_amounts(container, material, cfg.eval_pours, cfg.eval_seed)
    eval_seeds = [cfg.eval_seed * 1000 + k for k in range(cfg.eval_pours)]

    def save(_: PourRecord | None = None) -> None:
        state.save(session)

    if state.before is None:
        state.before = Evaluation(cfg.base_model)
    _evaluate(state.before, eval_amounts, eval_seeds, container, material, session, cfg, listen, save,
              f"before: evaluating {cfg.base_model}")

    for index in range(1, cfg.iterations_allowed + 1):
        if index > len(state.iterations):
            requirements = practice_amounts(container, material, cfg.n, cfg.seed, index)
            state.iterations.append(Iteration(index, state.new_model, requirements))
            save()
        it = state.iterations[index - 1]
        _practice(it, container, material, session, cfg, listen, save)
        if cfg.mode == "gradual" and it.mean_error is not None and it.mean_error < cfg.threshold:
            state.converged = True
            save()
            break
        _fine_tune(state, it, session, cfg, unit, listen, save)

    final = state.new_model
    if final == cfg.base_model:
        state.after = Evaluation(final, list(state.before.pours))
    else:
        if state.after is None or state.after.model != final:
            state.after = Evaluation(final)
        _evaluate(state.after, eval_amounts, eval_seeds, container, material, session, cfg, listen, save,
                  f"after: evaluating {final}")
        _record_evaluation(final, state, unit)
    state.done = True
    save()
    return state


def _evaluate(
    ev: Evaluation,
    amounts: list[Amounts],
    seeds: list[int],
    container: Container,
    material: Material,
    session: Path,
    cfg: GsspConfig,
    listen: Listener,
    save: Callable[[PourRecord | None], None],
    label: str,
) -> None:
    done = len(ev.pours)
    if done >= len(amounts):
        return
    listen.stage(label, len(amounts), ev.pours, kind="eval")
    policy = _policy(ev.model)

    def keep(record: PourRecord) -> None:
        ev.pours.append(record)
        save(record)
        listen.pour_done(record, len(ev.pours), len(amounts))

    pour_amounts(policy, container, material, amounts[done:], seeds[done:], session=session, kind="eval",
                 guard=cfg.guard, scale=cfg.scale, on_pour=keep, watch=listen.watch, twin=cfg.twin)


def _practice(
    it: Iteration,
    container: Container,
    material: Material,
    session: Path,
    cfg: GsspConfig,
    listen: Listener,
    save: Callable[[PourRecord | None], None],
) -> None:
    done = len(it.pours)
    total = len(it.requirements)
    if done < total:
        listen.stage(f"iteration {it.index}: practising with {it.model}", total, it.pours, kind="practice")

        def keep(record: PourRecord) -> None:
            it.pours.append(record)
            save(record)
            listen.pour_done(record, len(it.pours), total)

        seeds = [practice_seed(cfg.seed, it.index, k) for k in range(done, total)]
        pour_amounts(_policy(it.model), container, material, it.requirements[done:], seeds, session=session,
                     kind="practice", guard=cfg.guard, scale=cfg.scale, on_pour=keep, watch=listen.watch,
                     twin=cfg.twin)
    if it.mean_error is None:
        it.mean_error = error_stats(it.pours, material.unit)["mu_e"]
        save(None)
        listen.iteration_done(it, cfg.threshold if cfg.mode == "gradual" else None, material.unit)


def _fine_tune(
    state: RunState,
    it: Iteration,
    session: Path,
    cfg: GsspConfig,
    unit: str,
    listen: Listener,
    save: Callable[[PourRecord | None], None],
) -> None:
    """Fine-tune the iteration's model on every practice so far (plus the demos when asked)."""
    from pourcli.learn import registry
    from pourcli.learn.train import TrainConfig, fine_tune

    if it.fine_tune_done:
        return
    if it.fine_tuned is not None and _made_by(it.fine_tuned, session, it.index):
        it.fine_tune_done = True  # trained and saved before the state could say so
        save(None)
        return
    if it.fine_tuned is None or registry.model_exists(it.fine_tuned):
        it.fine_tuned = registry.next_model_id()
        save(None)
    trials = [sessions.read_trial(session / p.trial) for i in state.iterations[: it.index] for p in i.pours]
    n_practices = len(trials)
    trials += [t for folder in cfg.with_demos for t in sessions.session_trials(Path(folder), kind="demo")]
    usable = [t for t in trials if t.status == "ok" and math.isfinite(t.poured_g)]
    if len(usable) < 2:
        raise GsspError(
            f"only {len(usable)} of {len(trials)} practices finished normally: {it.model} cannot pour with "
            f"{cfg.container} · {cfg.material} (look at the trials in {session}); nothing to fine-tune on"
        )
    on_epoch = listen.fine_tune(it.model, it.fine_tuned, len(usable), cfg.epochs)
    provenance = {
        "mode": cfg.mode,
        "container": cfg.container,
        "material": cfg.material,
        "base_model": cfg.base_model,
        "session": str(session),
        "iteration": it.index,
        "n_practices": n_practices,
        "with_demos": list(cfg.with_demos),
        "practice_mean_error": it.mean_error,
        "unit": unit,
        "twin": cfg.twin or "",  # the twin's rig the practices were poured on ("" for the default simulator)
    }
    trained = fine_tune(it.model, trials, model_id=it.fine_tuned, config=TrainConfig(epochs=cfg.epochs, seed=cfg.seed),
                        on_epoch=on_epoch, gssp=provenance)
    it.fine_tune_done = True
    save(None)
    if trained.card.metrics.get("interrupted"):
        raise PracticeInterrupted(f"fine-tuning {trained.model_id} interrupted (best model so far kept)")


def _made_by(model_id: str, session: Path, iteration: int) -> bool:
    from pourcli.learn import registry

    if not registry.model_exists(model_id):
        return False
    card = registry.load_model(model_id).card
    return card.gssp.get("session") == str(session) and card.gssp.get("iteration") == iteration


def _record_evaluation(model_id: str, state: RunState, unit: str) -> None:
    """Write the before/after figures into the new model's card (for `pour models` and the selector)."""
    from pourcli.learn import registry

    card = registry.load_model(model_id).card
    gssp = {**card.gssp, "before": _eval_json(state.before, unit), "after": _eval_json(state.after, unit)}
    registry.update_card(replace(card, gssp=gssp))


def _eval_json(ev: Evaluation | None, unit: str) -> dict | None:
    if ev is None:
        return None
    return {"model": ev.model, **error_stats(ev.pours, unit)}


def _policy(model_id: str) -> Policy:
    from pourcli.learn import registry

    return registry.load_model(model_id).policy()


def report(state: RunState, session: Path) -> dict:
    """The `pour gssp --json` document."""
    cfg = state.config
    unit = load_library().material(cfg.material).unit
    doc = {
        "session": session.name,
        "mode": cfg.mode,
        "container": cfg.container,
        "material": cfg.material,
        "unit": unit,
        "base_model": cfg.base_model,
        "new_model": state.new_model,
        "models_made": state.models_made,
        "n": cfg.n,
        "epochs": cfg.epochs,
        "guard": cfg.guard,
        "with_demos": list(cfg.with_demos),
        "eval_seed": cfg.eval_seed,
        "before": _eval_json(state.before, unit),
        "after": _eval_json(state.after, unit),
        "reduction": _reduction(state, unit),
        "done": state.done,
    }
    if cfg.mode == "gradual":
        doc["threshold"] = cfg.threshold
        doc["converged"] = state.converged
        doc["iterations"] = [
            {"index": it.index, "model": it.model, "n": len(it.pours), "mean_error": it.mean_error,
             "fine_tuned": it.fine_tuned if it.fine_tune_done else None}
            for it in state.iterations
        ]
    return finite_json(doc)


def _reduction(state: RunState, unit: str) -> float | None:
    """Relative cut of mu_e from before to after (0.69 = the paper's wine bottle)."""
    before, after = _eval_json(state.before, unit), _eval_json(state.after, unit)
    if not before or not after or not before["mu_e"] or after["mu_e"] is None:
        return None
    return 1.0 - after["mu_e"] / before["mu_e"]


# -- watched runs: the dashboard's child process --------------------------------------------

STATUS_EVERY_S = 0.2  # fine-tuning progress is sent at most this often


class LiveListener(Listener):
    """Streams a run to the dashboard: each pour's label says the stage, the pour and the error so far.

    Abort also stops fine-tuning: the epoch callback raises KeyboardInterrupt, which keeps the best
    model so far and ends the run as interrupted (resumable).
    """

    def __init__(self, send: Callable[[LiveRecord], None], abort: threading.Event | None, unit: str) -> None:
        self.send, self.abort, self.unit = send, abort, unit
        self.watch = Watch(send, abort, self.label)
        self.text, self.kind, self.total = "", "practice", 0
        self.finished: list[PourRecord] = []

    def stage(self, text: str, total: int, finished: Sequence[PourRecord] = (), kind: str = "practice") -> None:
        self.text, self.total, self.kind, self.finished = text, total, kind, list(finished)

    def pour_done(self, record: PourRecord, done: int, total: int) -> None:
        self.finished.append(record)

    def label(self) -> str:
        """e.g. "iteration 2: practising with M1 · practice 3 of 10 · mean |e| 14.2 mL"."""
        noun = "practice" if self.kind == "practice" else "pour"
        parts = [self.text] if self.text else []
        parts.append(f"{noun} {len(self.finished) + 1} of {self.total}")
        mu = error_stats(self.finished, self.unit)["mu_e"]
        if mu is not None:
            parts.append(f"mean |e| {mu:.1f} {self.unit}")
        return " · ".join(parts)

    def iteration_done(self, iteration: Iteration, threshold: float | None, unit: str) -> None:
        verdict = ""
        if threshold is not None and iteration.mean_error is not None:
            verdict = " (under the threshold: done)" if iteration.mean_error < threshold else " (fine-tuning next)"
        mean = "-" if iteration.mean_error is None else f"{iteration.mean_error:.1f} {unit}"
        self.send(JobStatus(f"iteration {iteration.index}: mean |e| {mean}{verdict}"))

    def fine_tune(self, parent: str, model_id: str, n_trials: int, epochs: int) -> Callable | None:
        what = f"fine-tuning {parent} -> {model_id} on {n_trials} trials"
        self.send(JobStatus(what))
        last = [0.0]

        def on_epoch(r) -> None:
            if self.abort is not None and self.abort.is_set():
                raise KeyboardInterrupt  # fit() keeps the best model so far and reports it interrupted
            now = time.monotonic()
            if now - last[0] >= STATUS_EVERY_S or r.epoch == r.epochs:
                last[0] = now
                self.send(JobStatus(f"{what} (epoch {r.epoch}/{r.epochs})"))

        return on_epoch


@dataclass(frozen=True)
class Stopped:
    """A watched run stopped by the operator: what was finished is kept (the GSSP state is resumable)."""

    reason: str
    done: tuple[PourRecord, ...] = ()  # the pours finished before the stop


@dataclass(frozen=True)
class PracticeJob:
    """`pour practice` as plain data, for the dashboard's child process."""

    model: str
    container: str
    material: str
    amounts: tuple[Amounts, ...]
    session: str  # the session folder
    seed: int
    guard: bool = True
    realtime: bool = True
    scale: str | None = None
    twin: str | None = None


def practice_job(job: PracticeJob, *, on_tick: Callable[[LiveRecord], None],
                 abort: threading.Event) -> list[PourRecord] | Stopped:
    """Run `pour practice` with every pour streamed; returns its records, or Stopped after an abort."""
    from pourcli.learn import registry

    lib = load_library()
    container, material = lib.container(job.container), lib.material(job.material)
    policy = registry.load_model(job.model).policy()
    listener = LiveListener(on_tick, abort, material.unit)
    listener.stage("", len(job.amounts))
    watch = replace(listener.watch, realtime=job.realtime)
    try:
        return practice(policy, container, material, job.amounts, session=Path(job.session), seed=job.seed,
                        guard=job.guard, scale=job.scale, on_pour=lambda r: listener.pour_done(r, 0, 0), watch=watch,
                        twin=job.twin)
    except PracticeInterrupted as e:
        return Stopped(str(e), tuple(listener.finished))


@dataclass(frozen=True)
class GsspJob:
    """A started GSSP run (its state is saved in `session`), for the dashboard's child process."""

    session: str
    realtime: bool = True


def gssp_job(job: GsspJob, *, on_tick: Callable[[LiveRecord], None], abort: threading.Event) -> RunState | Stopped:
    """Carry the run stored in `job.session` on with every pour streamed; Stopped after an abort."""
    folder = Path(job.session)
    state = resume(folder)
    listener = LiveListener(on_tick, abort, load_library().material(state.config.material).unit)
    listener.watch = replace(listener.watch, realtime=job.realtime)
    try:
        return run(state, folder, listener)
    except (PracticeInterrupted, KeyboardInterrupt) as e:
        return Stopped(str(e) or "interrupted")
