"""The model card (`models/<id>/card.json`): what a model is, what it was trained on, how well."""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pourcli.errors import BadInput
from pourcli.policy.lstm import FEATURES, HELD_FEATURES, Normalization
from pourcli.rate import TICK_HZ
from pourcli.task import PourTask

MAX_EPOCHS = 100_000  # the most a model is trained for: an epoch count past this is a typo (2000 take ~3 min)

CARD_SCHEMA = "pourcli.model/1"


class ModelError(BadInput):
    """A model that cannot be found, read, or whose card does not match its weights."""


@dataclass(frozen=True)
class ModelCard:
    id: str
    normalization: Normalization
    hidden_size: int = 16
    dropout: float = 0.5
    features: tuple[str, ...] = FEATURES
    architecture: str = "peephole-lstm"
    layers: int = 1
    rate_hz: float = TICK_HZ
    # [min, max] of the static features (f_total_g, f_2pour_g, H_mm, kappa_per_mm) trained on.
    ranges: dict[str, list[float]] = field(default_factory=dict)
    # One entry per session: {"session", "path", "trials": [file names], "sha256"}.
    training_data: list[dict] = field(default_factory=list)
    epochs: int = 0  # asked for
    epochs_run: int = 0  # done (fewer after Ctrl-C or an early stop)
    best_epoch: int = 0  # the kept epoch; of an averaged model (metrics.averaged_epochs) the last one
    best_val_loss: float = float("nan")  # of the kept model: per-trial MSE in normalized output units
    metrics: dict[str, Any] = field(default_factory=dict)  # figures; "eval": a recorded evaluation
    parent: str | None = None
    created_at: str = ""
    seed: int = 0
    # GSSP provenance of a fine-tuned model: mode, container, material, base model, practice
    # session, iteration, and (once evaluated) "before"/"after" {mu_e, sigma_e, n, unit}.
    gssp: dict = field(default_factory=dict)
    # The commands that made the model (`pour train` records its own command line).
    recipe: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        raw = asdict(self)
        raw["normalization"] = self.normalization.to_json()
        raw["features"] = list(self.features)
        return {"schema": CARD_SCHEMA, **raw}

    @classmethod
    def from_json(cls, raw: dict, source: Path | str = "card.json") -> ModelCard:
        if raw.get("schema") != CARD_SCHEMA:
            raise ModelError(f"{source}: not a pourcli model card (schema {raw.get('schema')!r})")
        fields = dict(raw)
        fields.pop("schema")
        try:
            fields["normalization"] = Normalization.from_json(fields["normalization"])
            fields["features"] = tuple(fields.get("features", FEATURES))
            card = cls(**fields)
        except (KeyError, TypeError, ValueError) as e:
            raise ModelError(f"{source}: malformed model card ({e})") from None
        _check_field_types(card, source)
        n = len(card.features)
        if len(card.normalization.mean) != n or len(card.normalization.std) != n:
            raise ModelError(f"{source}: normalization has the wrong length for {n} features")
        if card.features != FEATURES:
            raise ModelError(f"{source}: feature order {list(card.features)} is not {list(FEATURES)}")
        norm = card.normalization
        if not all(math.isfinite(v) for v in (*norm.mean, *norm.std, norm.y_mean, norm.y_std)) or min(
                (*norm.std, norm.y_std)) <= 0:
            raise ModelError(f"{source}: normalization must be finite numbers with positive std (the inputs are "
                             "divided by it)")
        for name, bounds in card.ranges.items():
            numbers = isinstance(bounds, list | tuple) and len(bounds) == 2 and all(
                isinstance(v, int | float) and math.isfinite(v) for v in bounds)
            if not numbers or bounds[0] > bounds[1]:
                raise ModelError(f"{source}: ranges.{name} must be [low, high], finite, low <= high; got {bounds!r}")
        return card

    def write(self, path: Path) -> None:
        """Write the card atomically (a temporary file renamed over the old card)."""
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        try:
            tmp.write_text(json.dumps(self.to_json(), indent=2) + "\n")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def read(cls, path: Path) -> ModelCard:
        try:
            raw = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"{path}: unreadable model card ({e})") from None
        if not isinstance(raw, dict):
            raise ModelError(f"{path}: a model card is a JSON object")
        return cls.from_json(raw, path)


_NUMBER = (int, float)
# The JSON type each field of a card must hold (a hand-edited card can hold anything).
_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "id": (str,), "hidden_size": (int,), "dropout": _NUMBER, "architecture": (str,), "layers": (int,),
    "rate_hz": _NUMBER, "ranges": (dict,), "training_data": (list,), "epochs": (int,), "epochs_run": (int,),
    "best_epoch": (int,), "best_val_loss": _NUMBER, "metrics": (dict,), "parent": (str, type(None)),
    "created_at": (str,), "seed": (int,), "gssp": (dict,), "recipe": (list,),
}


def _check_field_types(card: ModelCard, source: Path | str) -> None:
    for name, types in _FIELD_TYPES.items():
        value = getattr(card, name)
        if isinstance(value, bool) or not isinstance(value, types):
            raise ModelError(f"{source}: malformed model card ({name} holds {json.dumps(value)}, "
                             f"not {' or '.join(_JSON_NAMES[t] for t in types)})")
    if not all(isinstance(entry, dict) for entry in card.training_data):
        raise ModelError(f"{source}: malformed model card (training_data holds an entry that is not an object)")
    if not all(isinstance(line, str) for line in card.recipe):
        raise ModelError(f"{source}: malformed model card (recipe holds a line that is not text)")
    for key in ("before", "after"):
        if not isinstance(card.gssp.get(key), dict | None):
            raise ModelError(f"{source}: malformed model card (gssp.{key} is not an object)")


_JSON_NAMES = {str: "text", int: "a whole number", float: "a number", dict: "an object", list: "a list",
               type(None): "null"}


# Static features as the range check names them: (card key, label, unit, scale from the stored unit).
_RANGE_LABELS = {
    "f_total_g": ("initial amount", "g"),
    "f_2pour_g": ("amount to pour", "g"),
    "H_mm": ("height H", "mm"),
    "kappa_per_mm": ("curvature kappa = 2/D", "1/mm"),
}
RANGE_MARGIN = 0.05  # of each range's span: a task this close to the edge still counts as inside


def out_of_range(card: ModelCard, task: PourTask) -> list[str]:
    """The static features of `task` outside the ranges `card` was trained on, one phrase each."""
    values = dict(zip(("f_total_g", "f_2pour_g", "H_mm", "kappa_per_mm"), task.static_features, strict=True))
    # A GSSP model practised this very container: it is taught, though held to its parent's ranges.
    taught = card.gssp.get("container") == task.container.id
    out = []
    for key, (label, unit) in _RANGE_LABELS.items():
        if key not in card.ranges or not math.isfinite(values[key]) or (taught and key in HELD_FEATURES):
            continue
        lo, hi = card.ranges[key]
        margin = RANGE_MARGIN * (hi - lo)
        if not lo - margin <= values[key] <= hi + margin:
            out.append(f"{label} {_fmt(values[key])} {unit} (trained on {_fmt(lo)}-{_fmt(hi)})")
    return out


def range_warning(card: ModelCard, task: PourTask) -> str | None:
    """A one-line warning when `task` is outside what the model was trained on, else None."""
    outside = out_of_range(card, task)
    if not outside:
        return None
    c, m = task.container.id, task.material.id
    return (
        f"{c} is unaccustomed for model {card.id}: {'; '.join(outside)}. It is poured as if "
        f"at the edge of those ranges: expect a larger error; "
        f"teach it with `pour gssp --container {c} --material {m}`"
    )


def _fmt(x: float) -> str:
    return f"{x:.4f}" if abs(x) < 1 else f"{x:.0f}"
