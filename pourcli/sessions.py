"""The HDF5 trial store: one file per trial, written atomically, in `sessions/<name>/`.

Layout (`pourcli.trial/1`, see DESIGN.md): root attributes describe the trial, float64
datasets hold the 60 Hz ticks and the raw scale stream. A simulated trial also holds the truth:
what the receiving container really got, per tick (dataset `true_poured_g`) and at the end
(attribute `true_poured_g`). A hardware rig has no truth apart from its scale: its trials write
the attribute as NaN and no dataset, and trials written before the truth existed read the same
way. A trial is written to a hidden
temporary file, flushed, closed and then linked to its final name, so a crash never leaves a
damaged trial and a finished trial is never overwritten.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from pourcli import workspace
from pourcli.errors import BadInput

SCHEMA = "pourcli.trial/1"
KINDS = ("demo", "practice", "eval", "calibration")
STATUSES = ("ok", "aborted", "fault")
TICK_DATASETS = (
    "t_s",
    "angle_deg",
    "weight_tick_g",
    "weight_g",
    "omega_model_deg_s",
    "omega_cmd_deg_s",
)
RAW_DATASETS = ("weight_raw_g", "weight_raw_t_s")
TRUTH_DATASET = "true_poured_g"  # per tick, relative to the start; the field `true_poured_tick_g`
OPTIONAL_ATTRS = {"true_poured_g": math.nan}  # absent from older trials: read as these defaults
_TRIAL_NAME = re.compile(r"^(\d{4})-([a-z]+)\.h5$")


class TrialError(BadInput):
    """A trial or session that cannot be read, or does not follow the schema."""


@dataclass
class Trial:
    kind: str
    rig: str
    container: str
    H_mm: float
    D_mm: float
    material: str
    density_g_per_ml: float
    initial_g: float
    target_g: float
    poured_g: float
    policy: str
    model: str
    seed: int
    started_at: str
    duration_s: float
    status: str
    status_reason: str
    t_s: np.ndarray
    angle_deg: np.ndarray
    weight_tick_g: np.ndarray
    weight_g: np.ndarray
    omega_model_deg_s: np.ndarray
    omega_cmd_deg_s: np.ndarray
    weight_raw_g: np.ndarray
    weight_raw_t_s: np.ndarray
    # The truth (simulated rig only; NaN / empty on hardware and in older trials): the mass that
    # really landed in the receiver, at the end of the trial and at every tick, relative to the start.
    true_poured_g: float = math.nan
    true_poured_tick_g: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # Further root attributes (guard used, loop timing, ...): str, float, int or bool.
    extra: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def n_ticks(self) -> int:
        return len(self.t_s)


_NOT_ATTRS = (*TICK_DATASETS, *RAW_DATASETS, "true_poured_tick_g", "extra", "path")
_ATTRS = [f.name for f in fields(Trial) if f.name not in _NOT_ATTRS and f.name not in OPTIONAL_ATTRS]


def now_iso() -> str:
    return datetime.now(UTC).astimezone().isoformat(timespec="seconds")


def resolve_session(name_or_path: str | Path, *, create: bool = False) -> Path:
    """A session by name (a folder of the workspace's `sessions/`) or by path (anything with a `/`)."""
    text = str(name_or_path)
    if "/" in text or text in (".", ".."):
        path = Path(text)
        if path.is_dir():
            return path
        if create:
            path.mkdir(parents=True, exist_ok=True)
            return path
        raise TrialError(f"no session folder {text!r}")
    candidate = workspace.sessions_dir() / text
    if candidate.is_dir():
        return candidate
    if create:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", text):
            raise TrialError(f"invalid session name {text!r} (letters, digits, . _ -)")
        candidate.mkdir(parents=True, exist_ok=True)
        return candidate
    raise TrialError(f"no session {text!r} (looked in {workspace.sessions_dir()})")


def list_sessions() -> list[Path]:
    root = workspace.sessions_dir()
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def list_trials(session: Path) -> list[Path]:
    """Finished trial files of a session, in order (temporary files are ignored)."""
    return sorted(p for p in session.iterdir() if _TRIAL_NAME.match(p.name))


def write_trial(session: Path, trial: Trial) -> Path:
    """Write `trial` as the next `NNNN-<kind>.h5` of `session`, atomically. Returns its path."""
    if trial.kind not in KINDS:
        raise TrialError(f"unknown trial kind {trial.kind!r}")
    if trial.status not in STATUSES:
        raise TrialError(f"unknown trial status {trial.status!r}")
    session.mkdir(parents=True, exist_ok=True)
    tmp = session / f".tmp-{os.getpid()}-{id(trial)}.h5"
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = SCHEMA
            for name in (*_ATTRS, *OPTIONAL_ATTRS):
                f.attrs[name] = getattr(trial, name)
            for name, value in trial.extra.items():
                f.attrs[name] = value
            for name in (*TICK_DATASETS, *RAW_DATASETS):
                data = np.asarray(getattr(trial, name), dtype=np.float64)
                f.create_dataset(name, data=data, compression="gzip", compression_opts=4)
            if len(trial.true_poured_tick_g):
                data = np.asarray(trial.true_poured_tick_g, dtype=np.float64)
                f.create_dataset(TRUTH_DATASET, data=data, compression="gzip", compression_opts=4)
            f.flush()
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        while True:
            index = 1 + max((int(_TRIAL_NAME.match(p.name)[1]) for p in list_trials(session)), default=0)
            final = session / f"{index:04d}-{trial.kind}.h5"
            try:
                os.link(tmp, final)  # fails if the name exists: never overwrite a trial
                break
            except FileExistsError:
                continue
    finally:
        tmp.unlink(missing_ok=True)
    trial.path = final
    return final


def read_trial(path: str | Path) -> Trial:
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("schema") != SCHEMA:
                raise TrialError(f"{path}: not a pourcli trial (schema {f.attrs.get('schema')!r})")
            attrs = {k: _plain(v) for k, v in f.attrs.items()}
            data = {name: np.asarray(f[name][()], dtype=np.float64) for name in (*TICK_DATASETS, *RAW_DATASETS)}
            if TRUTH_DATASET in f:
                data["true_poured_tick_g"] = np.asarray(f[TRUTH_DATASET][()], dtype=np.float64)
    except TrialError:
        raise
    except (OSError, KeyError) as e:
        raise TrialError(f"{path}: unreadable trial ({e})") from None
    try:
        core = {name: attrs.pop(name) for name in _ATTRS}
    except KeyError as e:
        raise TrialError(f"{path}: missing attribute {e}") from None
    core.update({name: attrs.pop(name, default) for name, default in OPTIONAL_ATTRS.items()})
    attrs.pop("schema")
    return Trial(**core, **data, extra=attrs, path=path)


def _plain(value: object) -> object:
    """h5py attribute values as plain Python (numpy scalars and bytes unwrapped)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def session_trials(session: Path, kind: str | None = None) -> list[Trial]:
    trials = [read_trial(p) for p in list_trials(session)]
    return [t for t in trials if kind is None or t.kind == kind]



def export_session(session: Path, out: Path) -> int:
    """Copy every finished trial of `session` into one HDF5 file (a group per trial). Returns the count.

    Each group keeps the trial's attributes and datasets unchanged; the root says where it came from.
    """
    trials = list_trials(session) if session.is_dir() else []
    if not trials:
        raise TrialError(f"session {session} has no trials to export")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as dst:
            dst.attrs["schema"] = "pourcli.session/1"
            dst.attrs["session"] = session.name
            dst.attrs["exported_at"] = now_iso()
            for path in trials:
                read_trial(path)  # validates before copying
                with h5py.File(path, "r") as src:
                    group = dst.create_group(path.stem)
                    for key, value in src.attrs.items():
                        group.attrs[key] = value
                    for name in src:
                        src.copy(src[name], group, name=name)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return len(trials)
