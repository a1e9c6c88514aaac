"""The model card (`models/<id>/card.json`): what a model is, what it was trained on, how well."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pourcli.errors import BadInput
from pourcli.policy.lstm import FEATURES, Normalization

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
    rate_hz: float = 60.0
    # [min, max] of the static features (f_total_g, f_2pour_g, H_mm, kappa_per_mm) trained on.
    ranges: dict[str, list[float]] = field(default_factory=dict)
    # One entry per session: {"session", "path", "trials": [file names], "sha256"}.
    training_data: list[dict] = field(default_factory=list)
    epochs: int = 0  # asked for
    epochs_run: int = 0  # done (fewer after Ctrl-C)
    best_epoch: int = 0
    best_val_loss: float = float("nan")  # per-trial MSE in normalized output units
    metrics: dict[str, float | int | bool] = field(default_factory=dict)
    parent: str | None = None
    created_at: str = ""
    seed: int = 0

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
        n = len(card.features)
        if len(card.normalization.mean) != n or len(card.normalization.std) != n:
            raise ModelError(f"{source}: normalization has the wrong length for {n} features")
        if card.features != FEATURES:
            raise ModelError(f"{source}: feature order {list(card.features)} is not {list(FEATURES)}")
        return card

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def read(cls, path: Path) -> ModelCard:
        try:
            raw = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"{path}: unreadable model card ({e})") from None
        if not isinstance(raw, dict):
            raise ModelError(f"{path}: a model card is a JSON object")
        return cls.from_json(raw, path)
