"""The model registry: `models/<id>/{weights.pt, card.json}` in the workspace, then the shipped ones.

A workspace model shadows a shipped model of the same id. Weights are read by a restricted
reader that needs no torch (`ptfile`), or else only with `torch.load(weights_only=True)`, and
checked against the card before anything runs them.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pourcli import workspace
from pourcli.errors import OperationFailed
from pourcli.learn.card import ModelCard, ModelError
from pourcli.learn.ptfile import UnsupportedWeights, read_state_dict
from pourcli.policy.lstm import PARAMETER_NAMES, LSTMPolicy, PeepholeWeights
from pourcli.sessions import rescue_dir

if TYPE_CHECKING:
    import torch

DEFAULT_MODEL_ID = "M0"
WEIGHTS = "weights.pt"
CARD = "card.json"


@dataclass(frozen=True)
class ModelEntry:
    """A model folder found by the registry (its card read, its weights not loaded)."""

    id: str
    path: Path
    source: str  # "workspace" | "shipped"
    card: ModelCard | None
    error: str = ""  # why the card could not be read, when card is None


@dataclass(frozen=True)
class Model:
    id: str
    path: Path
    source: str
    card: ModelCard
    state_dict: dict[str, np.ndarray]  # float64; training turns it into tensors

    def policy(self) -> LSTMPolicy:
        """The numpy policy for the pour loop."""
        return LSTMPolicy(PeepholeWeights.from_state_dict(self.state_dict), self.card.normalization, self.id,
                          static_ranges=self.card.ranges)


def _roots() -> list[tuple[str, Path]]:
    return [("workspace", workspace.models_dir()), ("shipped", workspace.shipped_models_dir())]


RESERVED_IDS = ("auto",)  # `--model auto` picks a model: no model may be called that


def check_model_id(model_id: str) -> str:
    if not workspace.is_name(model_id):
        raise ModelError(f"invalid model id {workspace.shown_name(model_id)!r} (letters, digits, . _ -; "
                         f"at most {workspace.MAX_NAME_LENGTH})")
    return model_id


def model_exists(model_id: str) -> bool:
    return any((root / model_id / CARD).is_file() for _, root in _roots())


def find_model(model_id: str) -> tuple[str, Path]:
    """(source, folder) of a model id: the workspace first, then the shipped models."""
    check_model_id(model_id)
    for source, root in _roots():
        if (root / model_id / CARD).is_file():
            return source, root / model_id
    known = ", ".join(e.id for e in list_models()) or "none"
    raise ModelError(f"no model {model_id!r} (known: {known})")


def list_models() -> list[ModelEntry]:
    """Every model the registry can see, workspace ones first; shadowed shipped ids are left out."""
    entries: dict[str, ModelEntry] = {}
    for source, root in _roots():
        if not root.is_dir():
            continue
        for folder in sorted(p for p in root.iterdir() if (p / CARD).is_file() and not p.name.startswith(".")):
            if folder.name in entries:
                continue
            try:
                entries[folder.name] = ModelEntry(folder.name, folder, source, ModelCard.read(folder / CARD))
            except ModelError as e:
                entries[folder.name] = ModelEntry(folder.name, folder, source, None, str(e))
    return list(entries.values())


def expected_shapes(card: ModelCard) -> dict[str, tuple[int, ...]]:
    n, inputs = card.hidden_size, len(card.features)
    shapes = [(4 * n, inputs), (4 * n, n), (4 * n,), (n,), (n,), (n,), (1, n), (1,)]
    return dict(zip(PARAMETER_NAMES, shapes, strict=True))


def check_weights(card: ModelCard, state: Mapping[str, torch.Tensor | np.ndarray], source: Path | str) -> None:
    """A ModelError with one line when the weights do not have the card's shapes."""
    expected = expected_shapes(card)
    if set(state) != set(expected):
        missing, extra = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
        raise ModelError(f"{source}: weights do not match the card (missing {missing}, unexpected {extra})")
    for name, shape in expected.items():
        if tuple(state[name].shape) != shape:
            raise ModelError(
                f"{source}: {name} is {tuple(state[name].shape)}, the card "
                f"({len(card.features)} features, hidden size {card.hidden_size}) needs {shape}"
            )


def load_model(model_id: str = DEFAULT_MODEL_ID) -> Model:
    source, folder = find_model(model_id)
    card = ModelCard.read(folder / CARD)
    if card.id != model_id:
        raise ModelError(f"{folder / CARD}: the card names model {card.id!r}, not {model_id!r} as its folder does")
    state = read_weights(folder / WEIGHTS)
    check_weights(card, state, folder / WEIGHTS)
    if bad := [name for name, v in state.items() if not np.isfinite(v).all()]:
        raise ModelError(f"{folder / WEIGHTS}: {bad[0]} holds NaN or infinite values (a diverged training?); refused")
    # As float32, the precision training stores: inference sees the same numbers whichever reader ran.
    return Model(model_id, folder, source, card, {k: v.astype(np.float32).astype(np.float64) for k, v in state.items()})


def read_weights(path: Path) -> dict[str, np.ndarray]:
    """A weights file as float64 arrays: read without torch when it is the plain state_dict that
    `save_model` writes, else by `torch.load(weights_only=True)`, which loads or refuses the rest."""
    try:
        return read_state_dict(path)
    except FileNotFoundError:
        raise ModelError(f"{path.parent}: no {path.name}") from None
    except OSError as e:
        raise ModelError(f"{path}: unreadable weights ({e.strerror or e})") from None
    except UnsupportedWeights:
        pass
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # torch raises several types (with pages of advice) for a damaged or unsafe file
        raise ModelError(f"{path}: not a weights file of this program (damaged or tampered with); refused") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ModelError(f"{path}: not a state_dict")
    return {k: v.detach().cpu().double().numpy() for k, v in state.items()}


def model_problem(entry: ModelEntry) -> str:
    """Why a listed model cannot pour ("" when it loads): its card, its weights or their values."""
    if entry.card is None:
        return entry.error
    try:
        load_model(entry.id)  # the listed entry is the one its id loads (a shadowed one is not listed)
    except ModelError as e:
        return str(e)
    return ""


def next_model_id() -> str:
    """The next free `M<k>` id (M1, M2, ...) across the workspace and the shipped models (and past
    anything else of that name in models/: a stray file or folder)."""
    taken = {e.id for e in list_models()}
    k = 1
    while f"M{k}" in taken or os.path.lexists(workspace.models_dir() / f"M{k}"):
        k += 1
    return f"M{k}"


class ModelIdTaken(ModelError):
    """The id is already a workspace model (perhaps made meanwhile by another process)."""


def check_new_model_id(model_id: str) -> str:
    """An id that `save_model` can write: valid, not reserved, and not already a workspace model."""
    check_model_id(model_id)
    if model_id.lower() in RESERVED_IDS:
        raise ModelError(f"model id {model_id!r} is reserved (`--model {model_id}` picks a model): choose another")
    if (workspace.models_dir() / model_id).exists():
        raise ModelIdTaken(
            f"model {model_id!r} already exists ({workspace.models_dir() / model_id}); choose another --out"
        )
    return model_id


def check_models_writable() -> Path:
    """The workspace's models/ folder, created and proven writable; one line if it is not."""
    root = workspace.models_dir()
    if root.exists() and not root.is_dir():
        raise ModelError(f"{root} is a file, not a folder: the workspace keeps its models there")
    try:
        workspace.prove_writable(root)
    except OSError as e:
        raise ModelError(f"cannot write models to {root}: {e.strerror or e}") from None
    return root


def save_model(card: ModelCard, state: Mapping[str, torch.Tensor | np.ndarray]) -> Path:
    """Write `models/<card.id>/` in the workspace, all at once (a new folder renamed into place)."""
    check_new_model_id(card.id)
    check_weights(card, state, card.id)
    try:
        return _write_model(workspace.models_dir(), card, state)
    except OSError as e:  # the workspace failed after the epochs: the trained weights must not be lost
        try:
            kept = _write_model(rescue_dir() / "models", card, state)
        except OSError:
            raise ModelError(f"could not write model {card.id!r}: {e.strerror or e}") from None
        raise ModelRescued(f"could not write model {card.id!r} into {workspace.models_dir()} ({e.strerror or e}); "
                           f"it is kept in {kept}") from None


class ModelRescued(OperationFailed):
    """The trained model could not be written into the workspace and was written elsewhere (exit code 1)."""


def _write_model(root: Path, card: ModelCard, state: Mapping[str, torch.Tensor | np.ndarray]) -> Path:
    """`root/<card.id>/` all at once: a new folder renamed into place."""
    import torch

    final = root / card.id
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".tmp-{card.id}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        tensors = {k: torch.as_tensor(v).detach().cpu().float().clone() for k, v in state.items()}
        # Serialized in memory, written as plain bytes: torch.save onto a full disk raises a bare
        # RuntimeError ("basic_ios::clear: iostream error"), a write an OSError that the caller rescues.
        weights = io.BytesIO()
        torch.save(tensors, weights)
        (tmp / WEIGHTS).write_bytes(weights.getvalue())
        card.write(tmp / CARD)
        taken = ModelIdTaken(f"model {card.id!r} was created meanwhile by another process; choose another --out")
        if final.exists():
            raise taken
        try:
            os.rename(tmp, final)
        except OSError:
            if final.exists():  # created between the test and the rename (a non-empty folder is not replaced)
                raise taken from None
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def update_card(card: ModelCard) -> Path:
    """Rewrite the card of a workspace model (e.g. to add its evaluation); shipped models are read-only."""
    folder = workspace.models_dir() / check_model_id(card.id)
    if not (folder / CARD).is_file():
        raise ModelError(f"no workspace model {card.id!r} to update")
    card.write(folder / CARD)
    return folder / CARD


def _gssp_mu_e(card: ModelCard, which: str) -> float:
    value = (card.gssp.get(which) or {}).get("mu_e")
    return float(value) if value is not None else math.nan


MIN_SELECTION_POURS = 10  # an evaluation on fewer pours is too noisy to rank models by


def select_model(container: str, material: str, scale: str | None = None,
                 twin: str | None = "") -> tuple[str | None, str]:
    """The model `--model auto` pours with: the one GSSP specialized for this container and material
    on this rig.

    A candidate is a model fine-tuned for (container, material) on the same rig (the twin it
    practised on, `""` for none, and the simulated scale class; `scale` and `twin` None: any, as on
    hardware, where a model practised on a twin of the rig is what GSSP made for it; a card from
    before the class was recorded matches any scale) whose GSSP evaluation, on at least
    `MIN_SELECTION_POURS` pours, beat its base model on the same amounts (intermediate models of a
    gradual run are not evaluated, so they are never picked); the lowest evaluated error wins, the
    newest among equals. Without one it is the default model; (None, why) when there is no learned
    model at all.
    """
    candidates = []
    passed_over: dict[str, list[str]] = {}  # why, and the models fine-tuned for this pair left out for it
    for entry in list_models():
        card = entry.card
        if card is None or card.gssp.get("container") != container or card.gssp.get("material") != material:
            continue
        evaluated = min((card.gssp.get(k) or {}).get("n", 0) for k in ("before", "after"))
        if twin is not None and card.gssp.get("twin", "") != twin:
            why = f"practised on {'twin ' + repr(card.gssp['twin']) if card.gssp.get('twin') else 'no twin'}"
        elif scale is not None and (card.gssp.get("scale") or scale) != scale:
            why = f"practised on the {card.gssp['scale']} scale class"
        elif evaluated == 0:  # (a gradual run's intermediate models, or --eval-pours 0)
            why = "not evaluated"
        elif evaluated < MIN_SELECTION_POURS:
            why = f"evaluated on fewer than {MIN_SELECTION_POURS} pours"
        elif not _gssp_mu_e(card, "after") < _gssp_mu_e(card, "before"):  # (also when either is missing)
            why = "not better than its base model"
        else:
            candidates.append(card)
            continue
        passed_over.setdefault(why, []).append(card.id)
    if candidates:
        candidates.sort(key=lambda c: c.created_at, reverse=True)  # newest first among equals (stable sort)
        card = min(candidates, key=lambda c: _gssp_mu_e(c, "after"))
        after, before = _gssp_mu_e(card, "after"), _gssp_mu_e(card, "before")
        unit = card.gssp["after"].get("unit", "")
        return card.id, (f"{card.id}: fine-tuned by GSSP for {container} · {material} "
                         f"(mu_e {after:.2f} {unit} vs {before:.2f} {unit} for {card.gssp.get('base_model')})")
    if model_exists(DEFAULT_MODEL_ID):
        if passed_over:
            left = "; ".join(f"{_some(ids)} {why}" for why, ids in passed_over.items())
            why = f"{DEFAULT_MODEL_ID}: the base model (of the models fine-tuned for {container} · {material}, {left})"
        else:
            why = f"{DEFAULT_MODEL_ID}: the base model (no model fine-tuned for {container} · {material})"
        shipped = (workspace.shipped_models_dir() / DEFAULT_MODEL_ID).is_dir()
        if shipped and find_model(DEFAULT_MODEL_ID)[0] == "workspace":
            why += f"; this workspace's {DEFAULT_MODEL_ID}, standing in for the shipped one"
        return DEFAULT_MODEL_ID, why
    return None, "no learned model yet"


def _some(ids: list[str], most: int = 4) -> str:
    """"M1, M2, M3, M4 and 6 more": a workspace of many gradual runs keeps the line short."""
    return ", ".join(ids) if len(ids) <= most else f"{', '.join(ids[:most])} and {len(ids) - most} more"


def lineage() -> list[tuple[int, ModelEntry]]:
    """Every model as (depth, entry) in tree order: roots first, each followed by its children.

    A model whose parent is not in the registry is shown as a root, and so is the first of models
    whose cards name each other as parents (edited by hand: a cycle has no root).
    """
    entries = list_models()
    by_id = {e.id: e for e in entries}
    children: dict[str | None, list[ModelEntry]] = {}
    for e in entries:
        parent = e.card.parent if e.card is not None else None
        children.setdefault(parent if parent in by_id else None, []).append(e)
    for group in children.values():
        group.sort(key=lambda e: (e.card.created_at if e.card else "", _id_key(e.id)))
    out: list[tuple[int, ModelEntry]] = []
    seen: set[str] = set()

    def walk(e: ModelEntry, depth: int) -> None:
        seen.add(e.id)
        out.append((depth, e))
        for child in children.get(e.id, []):
            if child.id not in seen:
                walk(child, depth + 1)

    for root in children.get(None, []):
        walk(root, 0)
    for e in entries:  # in a parent cycle
        if e.id not in seen:
            walk(e, 0)
    return out


def _id_key(model_id: str) -> tuple[int, str]:
    """M2 before M10."""
    m = re.fullmatch(r"M(\d+)", model_id)
    return (int(m[1]), "") if m else (1 << 30, model_id)
