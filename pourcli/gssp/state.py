"""The GSSP run state: config, requirements per iteration, every pour, the models made, the evaluations.

It is a JSON file (`gssp-state.json`, schema `pourcli.gssp/1`) in the practice session folder,
rewritten atomically after each pour, so an interrupted run resumes without pouring anything again.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from pourcli.errors import BadInput
from pourcli.evaluate import MAX_POURS
from pourcli.gssp.practice import GsspError
from pourcli.learn.card import MAX_EPOCHS
from pourcli.pouring import Amounts, PourResult
from pourcli.practice_plan import DEFAULT_PLAN, PLANS
from pourcli.sessions import Status

STATE_FILE = "gssp-state.json"
STATE_SCHEMA = "pourcli.gssp/1"
HUMAN_ERROR_ML = 12.37  # the paper's average human pouring error
DEFAULT_THRESHOLD = 2 * HUMAN_ERROR_ML  # Algorithm 1: twice the average human error
DEFAULT_N = {"batch": 36, "gradual": 10}
DEFAULT_MAX_ITERATIONS = 6
# The fine-tune's epochs and learning rate per mode. Batch fine-tunes the base model once on its
# 36-54 practices: 240 epochs at 3e-3 (learn.train.FINE_TUNE_EPOCHS and FINE_TUNE_LR, not imported
# here: that module imports torch; the figures are there). Gradual fine-tunes the current model
# every round on 10, 20, ... practices at 1e-3 for 300 epochs (60 at 3e-3 ended worse on the blue
# bottle there: threshold 6 mL, seeds 0-2, final mu_e 4.21 -> 8.12 mL).
DEFAULT_EPOCHS = {"batch": 240, "gradual": 300}
DEFAULT_LR = {"batch": 3e-3, "gradual": 1e-3}
MODES = ("batch", "gradual")


def result_json(r: PourResult) -> dict:
    """One pour as the run state (and `pour practice --json`) keep it: the trial by its file name."""
    return finite_json({"initial": r.initial, "target": r.target, "poured": r.poured, "status": str(r.status),
                        "trial": Path(r.trial).name, "seed": r.seed, "status_reason": r.status_reason,
                        "error": r.error, "true_poured": r.true_poured, "timed_out": r.timed_out,
                        "guard_tripped": r.guard_tripped, "stall_tripped": r.stall_tripped})


def result_from_json(p: dict, folder: Path, unit: str) -> PourResult:
    status = Status(p["status"])
    poured = math.nan if p["poured"] is None else p["poured"]
    true_poured = math.nan if p.get("true_poured") is None else p["true_poured"]
    # Only finished pours are kept: an aborted one ran out of time (an operator's stop is poured again).
    return PourResult(p["initial"], p["target"], poured, math.nan, status, p["status_reason"], unit, p["seed"],
                      str(folder / p["trial"]), timed_out=status == Status.ABORTED, true_poured=true_poured,
                      guard_tripped=bool(p.get("guard_tripped", False)),
                      stall_tripped=bool(p.get("stall_tripped", False)))


def _unit_of(material: str) -> str:
    from pourcli.containers import load_library

    try:
        return load_library().material(material).unit
    except BadInput:
        return ""


@dataclass(frozen=True)
class GsspConfig:
    mode: str
    container: str
    material: str
    base_model: str
    n: int
    threshold: float = DEFAULT_THRESHOLD  # mL for liquids, g for grains (gradual only)
    max_iterations: int = DEFAULT_MAX_ITERATIONS  # gradual only
    epochs: int | None = None  # fine-tuning epochs per model; None: DEFAULT_EPOCHS of the mode
    lr: float | None = None  # the fine-tune's learning rate; None: DEFAULT_LR of the mode
    eval_pours: int = 15
    eval_seed: int = 0
    seed: int = 0
    with_demos: tuple[str, ...] = ()  # session folders whose demos are added to the practices
    guard: bool = True  # the overshoot guard on the practices
    plan: str = DEFAULT_PLAN  # how practice amounts are chosen (`pourcli.practice_plan`)
    rehearse: bool = False  # mix the base model's demos into each fine-tune (`pourcli.learn.rehearsal`)
    eval_guard: bool = False  # the overshoot guard on the before/after evaluations (off, as `pour eval`)
    scale: str | None = None  # the simulated scale's class, fixed when the run starts (None: the default)
    twin: str | None = None  # practise and evaluate on this twin's rig (`pour twin fit`), fixed when the run starts

    def check(self) -> GsspConfig:
        """The config with its mode's defaults filled in; GsspError when a setting is out of range."""
        if self.mode not in MODES:
            raise GsspError(f"unknown --mode {self.mode!r} (known: {', '.join(MODES)})")
        if self.epochs is None or self.lr is None:
            return replace(self, epochs=DEFAULT_EPOCHS[self.mode] if self.epochs is None else self.epochs,
                           lr=DEFAULT_LR[self.mode] if self.lr is None else self.lr).check()
        if self.plan not in PLANS:
            raise GsspError(f"unknown --plan {self.plan!r} (known: {', '.join(PLANS)})")
        for name, value, low, high in (("n", self.n, 2, MAX_POURS), ("max-iterations", self.max_iterations, 1, 100),
                                       ("epochs", self.epochs, 1, MAX_EPOCHS),
                                       ("eval-pours", self.eval_pours, 0, MAX_POURS)):
            if not low <= value <= high:
                raise GsspError(f"--{name} must be between {low} and {high}, got {value}")
        if not (math.isfinite(self.threshold) and self.threshold > 0):
            raise GsspError(f"--threshold must be a positive amount, got {self.threshold:g}")
        return self

    @property
    def fine_tunes_allowed(self) -> int:
        return 1 if self.mode == "batch" else self.max_iterations

    @property
    def practice_rounds(self) -> int:
        """Batch: one. Gradual: one per fine-tune, and one more that measures the last model made."""
        return 1 if self.mode == "batch" else self.max_iterations + 1


@dataclass
class Iteration:
    index: int  # 1-based
    model: str  # the model that practiced
    requirements: list[Amounts]
    pours: list[PourResult] = field(default_factory=list)
    mean_error: float | None = None  # set once all n practices are in
    fine_tuned: str | None = None  # the model made from the practices so far (id chosen before training)
    fine_tune_done: bool = False


@dataclass
class Evaluation:
    model: str
    pours: list[PourResult] = field(default_factory=list)


@dataclass
class RunState:
    config: GsspConfig
    iterations: list[Iteration] = field(default_factory=list)
    before: Evaluation | None = None
    after: Evaluation | None = None
    converged: bool = False
    done: bool = False

    @property
    def current_model(self) -> str:
        """The last model made (the base model before the first fine-tune): the one practising next."""
        for it in reversed(self.iterations):
            if it.fine_tune_done:
                return it.fine_tuned or self.config.base_model
        return self.config.base_model

    @property
    def new_model(self) -> str:
        """The model the run ends with: the last one made, unless a gradual run used up its rounds
        above the threshold; it then ends with the model whose practices erred least (a later
        model is not always better, and every model it hands over has been measured)."""
        its = self.iterations
        if (self.config.mode != "gradual" or self.converged or len(its) < self.config.practice_rounds
                or len(its[-1].pours) < self.config.n):  # (a round without a result stores its mean as null)
            return self.current_model
        return min(reversed(its), key=lambda it: _error_or_inf(it.mean_error)).model

    @property
    def models_made(self) -> list[str]:
        return [it.fine_tuned for it in self.iterations if it.fine_tune_done and it.fine_tuned]

    def to_json(self) -> dict:
        def pours(records: list[PourResult]) -> list[dict]:
            return [result_json(r) for r in records]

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
        if not isinstance(raw, dict) or raw.get("schema") != STATE_SCHEMA:
            schema = raw.get("schema") if isinstance(raw, dict) else None
            raise GsspError(f"{source}: not a GSSP run state (schema {schema!r})")

        config = raw.get("config")
        unit = _unit_of(config.get("material", "")) if isinstance(config, dict) else ""

        def pours(items: list[dict]) -> list[PourResult]:
            return [result_from_json(p, source.parent, unit) for p in items]

        def evaluation(e: dict | None) -> Evaluation | None:
            return None if e is None else Evaluation(e["model"], pours(e["pours"]))

        try:
            cfg = dict(raw["config"])
            cfg["with_demos"] = tuple(cfg.get("with_demos", ()))
            # a run stored before these settings existed goes on as it began
            cfg.setdefault("rehearse", False)
            cfg.setdefault("eval_guard", cfg.get("guard", True))
            cfg.setdefault("lr", 1e-3)  # every fine-tune's before the rate was stored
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
        except (KeyError, TypeError, ValueError) as e:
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
        if path.exists() and not path.is_file():
            raise GsspError(f"{path} is not a file: a GSSP run state is one JSON file")
        if not path.is_file():
            return None
        try:
            raw = json.loads(path.read_text())
        except (OSError, ValueError) as e:  # (ValueError: not JSON, or not UTF-8 at all)
            raise GsspError(f"{path}: unreadable GSSP run state ({e})") from None
        return cls.from_json(raw, path)


def _error_or_inf(error: float | None) -> float:
    return error if error is not None and math.isfinite(error) else math.inf


def finite_json(value: Any) -> Any:
    """NaN (a pour without a result) as JSON null, everywhere in a document."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


