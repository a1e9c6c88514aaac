"""Twins in the workspace: `twins/<name>/twin.json` (schema `pourcli.twin/1`).

The file holds the fitted parameters, the default simulator's values they replace, the trials the
twin came from (with content hashes, and which were held out) and the fit report. It is written to
a temporary folder and renamed into place: a twin is complete or absent, and never overwritten.
Loading checks the file's shape against what the commands read of it (`_DOC_SHAPE`), so a
hand-edited twin is one `TwinStoreError` (listed as broken), not a crash in `pour twin list`.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from pourcli import workspace
from pourcli.errors import BadInput
from pourcli.twin.params import TwinParams

SCHEMA = "pourcli.twin/1"


class TwinStoreError(BadInput):
    """An unknown, invalid or unreadable twin."""


@dataclass(frozen=True)
class Twin:
    name: str
    container: str
    material: str
    params: TwinParams
    doc: dict  # the whole twin.json

    @property
    def path(self) -> Path:
        return twins_dir() / self.name


def twins_dir() -> Path:
    return workspace.home() / "twins"


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_new_name(name: str) -> Path:
    """The folder a new twin `name` goes to; bad input if the name is invalid or taken."""
    if not workspace.is_name(name):
        raise TwinStoreError(f"invalid twin name {workspace.shown_name(name)!r} (letters, digits, . _ -; "
                             f"at most {workspace.MAX_NAME_LENGTH})")
    folder = twins_dir() / name
    if folder.exists():
        raise TwinStoreError(f"twin {name!r} exists ({folder}); choose another --out")
    return folder


def save(name: str, doc: dict, attachments: dict[str, Path] | None = None) -> Path:
    """Write `doc` as twin `name` (plus files to copy in, by their names in the folder). Returns the folder."""
    folder = check_new_name(name)
    root = twins_dir()
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".tmp-{name}-{os.getpid()}"
    try:
        tmp.mkdir()
        (tmp / "twin.json").write_text(json.dumps({"schema": SCHEMA, "name": name, **doc}, indent=2) + "\n")
        for target, source in (attachments or {}).items():
            shutil.copyfile(source, tmp / target)
        os.rename(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def load(name: str) -> Twin:
    path = twins_dir() / name / "twin.json"
    if not workspace.NAME_CHARS.fullmatch(name) or not path.parent.is_dir():
        known = ", ".join(_folders_with_a_twin()) or "none yet: pour twin fit"
        raise TwinStoreError(f"no twin {name!r} (known: {known})")
    if not path.is_file():  # (as `pour twin list` shows it: broken, not unknown)
        raise TwinStoreError(f"twin {name!r} is broken: {path} is not a file")
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise ValueError(f"schema {doc.get('schema') if isinstance(doc, dict) else None!r}")
        _check_shape(doc, _DOC_SHAPE, "")
        TwinParams.from_json(doc["defaults"])
        return Twin(name, doc["container"], doc["material"], TwinParams.from_json(doc["params"]), doc)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise TwinStoreError(f"{path}: unreadable twin ({e})") from None


_NUMBER_OR_NULL = (int, float, type(None))  # the report writes a figure that is not finite as null
_SIDE = {"trace_rms_g": _NUMBER_OR_NULL, "final_error_ml": _NUMBER_OR_NULL}
_SUMMARY = {"max_abs_final_error_ml": _NUMBER_OR_NULL}
# What `pour twin list|show` read of a twin.json, by key: a type, an object's shape, or [the shape of each item].
_DOC_SHAPE = {
    "container": str, "material": str, "created_at": str, "params": dict, "defaults": dict, "trials": [dict],
    "report": {"train_trials": int, "held_out_trials": int, "motor_lag_identified": bool,
               "held_out": [{"trial": str, "recorded_g": _NUMBER_OR_NULL, "default": _SIDE, "twin": _SIDE}],
               "held_out_summary": {"default": _SUMMARY, "twin": _SUMMARY}},
}


def _check_shape(value: object, shape: object, where: str) -> None:
    """ValueError naming the first place where `value` (parsed JSON) does not have `shape`."""
    if isinstance(shape, dict):
        if not isinstance(value, dict):
            raise ValueError(f"{where or 'the file'} is not an object")
        for key, inner in shape.items():
            if key not in value:
                raise ValueError(f"missing {where + '.' if where else ''}{key}")
            _check_shape(value[key], inner, f"{where + '.' if where else ''}{key}")
    elif isinstance(shape, list):
        if not isinstance(value, list):
            raise ValueError(f"{where} is not a list")
        for i, item in enumerate(value):
            _check_shape(item, shape[0], f"{where}[{i}]")
    elif isinstance(value, bool) and shape is not bool or not isinstance(value, shape):
        raise ValueError(f"{where} holds {json.dumps(value)}")


def list_twins() -> tuple[list[Twin], list[tuple[str, str]]]:
    """The workspace's twins, and (name, why) of the folders in `twins/` that hold none it can read."""
    good, broken = [], []
    for folder in _folders():
        if not (folder / "twin.json").is_file():
            broken.append((folder.name, "no twin.json"))
            continue
        try:
            good.append(load(folder.name))
        except TwinStoreError as e:
            broken.append((folder.name, str(e)))
    return good, broken


def _folders() -> list[Path]:
    """The folders of `twins/` (not the hidden ones a save writes first), by name."""
    root = twins_dir()
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def _folders_with_a_twin() -> list[str]:
    return [p.name for p in _folders() if (p / "twin.json").is_file()]
