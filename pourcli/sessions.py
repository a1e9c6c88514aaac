"""The HDF5 trial store: one file per trial, written atomically, in `sessions/<name>/`.

Layout (`pourcli.trial/1`, see ARCHITECTURE.md "The trial file"): root attributes describe the
trial, float64 datasets hold the 60 Hz ticks and the raw scale stream. A simulated trial also holds
the truth: what the receiving container really got, per tick (dataset `true_poured_g`) and at the
end (attribute `true_poured_g`). A hardware rig has no truth apart from its scale: its trials write
the attribute as NaN and no dataset, and trials written before the truth existed read the same
way. A trial is written to a hidden
temporary file, flushed, closed and then linked to its final name, so a crash never leaves a
damaged trial and a finished trial is never overwritten.
"""

from __future__ import annotations

import dataclasses
import errno
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

from pourcli import workspace
from pourcli.errors import BadInput, OperationFailed

if TYPE_CHECKING:
    import h5py
    import numpy as np

# h5py and numpy are imported where trial data is read or written: a listing served from the
# session index (`session_index`) needs neither.

SCHEMA = "pourcli.trial/1"
KINDS = ("demo", "practice", "eval", "calibration")
RIG_KINDS = ("sim", "hardware")  # what a trial's `rig` is, and a rig's `kind` (`rig.factory`, `rig.config`)


class Status(StrEnum):
    """How a pour ended (the trial's `status` attribute)."""

    OK = "ok"
    ABORTED = "aborted"  # the operator (Ctrl-C, SIGTERM, abort) or the pour's timeout stopped it
    FAULT = "fault"  # a device or the policy failed


STATUSES = tuple(s.value for s in Status)
TIMEOUT_PREFIX = "timeout"  # an aborted trial's status_reason starts with this when the pour ran out of time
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
_TRIAL_NAME = re.compile(r"^(\d{4,})-([a-z]+)\.h5$")  # 0001 ... 9999, 10000, ...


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
    status: Status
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
    true_poured_tick_g: np.ndarray = field(default_factory=lambda: _no_ticks())
    # What the pour loop records about itself (root attributes too; a trial made elsewhere has the defaults).
    pour_ticks: int | None = None  # ticks of the pour phase (None: not recorded, every tick counts)
    tare_g: float = math.nan
    settled: bool = True  # the scale settled after the pour
    guard: bool = False  # the overshoot guard was on
    guard_tripped_s: float = math.nan
    stall_guard: bool = False
    stall_tripped_s: float = math.nan
    tick_late_p99_ms: float = math.nan
    tick_late_max_ms: float = math.nan
    # Further root attributes (a demo's demonstrator and plan, ...): str, float, int or bool.
    extra: dict = field(default_factory=dict)
    path: Path | None = None
    timed_out: bool = False  # aborted by the pour's own timeout (kept in the file as the status_reason)

    @property
    def n_ticks(self) -> int:
        return len(self.t_s)

    @property
    def final_weight_g(self) -> float:
        """The last filtered weight the policy saw (NaN without ticks)."""
        return float(self.weight_g[-1]) if len(self.weight_g) else math.nan

    @property
    def pour_tick_count(self) -> int:
        """The ticks of the pour phase (all of them when the loop did not record it)."""
        return self.n_ticks if self.pour_ticks is None else min(int(self.pour_ticks), self.n_ticks)

    def loop_attributes(self) -> dict:
        """The pour loop's attributes as stored (those not recorded left out), then the further ones."""
        recorded = {name: getattr(self, name) for name in LOOP_ATTRS if getattr(self, name) is not None}
        return recorded | self.extra

    @property
    def interrupted(self) -> bool:
        """The operator ended the pour (Ctrl-C, SIGTERM, abort), not its own timeout."""
        return self.status == Status.ABORTED and not self.timed_out


@dataclass(frozen=True)
class TrialSummary:
    """A trial's root attributes and a few figures of its data: what listings show, without the arrays."""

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
    n_ticks: int
    final_weight_g: float
    max_angle_deg: float  # NaN without ticks
    raw_samples: int
    true_poured_g: float = math.nan
    settled: bool = True
    extra: dict = field(default_factory=dict)
    path: Path | None = None


@dataclass(frozen=True)
class UnreadableTrial:
    """A file named like a trial that cannot be read as one, and why."""

    path: Path
    reason: str


LOOP_ATTRS = ("pour_ticks", "tare_g", "settled", "guard", "guard_tripped_s", "stall_guard", "stall_tripped_s",
              "tick_late_p99_ms", "tick_late_max_ms")  # the typed attributes the pour loop records
_NOT_ATTRS = (*TICK_DATASETS, *RAW_DATASETS, "true_poured_tick_g", "extra", "path", "timed_out")
_ATTRS = [f.name for f in fields(Trial) if f.name not in _NOT_ATTRS]
_REQUIRED = [f.name for f in fields(Trial) if f.name in _ATTRS and f.default is dataclasses.MISSING]
_SUMMARY_ATTRS = [f.name for f in fields(TrialSummary) if f.name in _ATTRS]  # the rest go to its `extra`


def _no_ticks() -> np.ndarray:
    import numpy as np

    return np.zeros(0)


def now_iso() -> str:
    return datetime.now(UTC).astimezone().isoformat(timespec="seconds")


OUTSIDE_ENV = "POUR_OUTSIDE_WORKSPACE"  # set (by `pour --outside-workspace`): --session may be a folder elsewhere
OUTSIDE_LIST = ".outside"  # in sessions/: the folders outside the workspace written to, one a line


class SessionNotWritable(TrialError):
    """The session folder cannot be written: found before anything moves."""


def resolve_session(name_or_path: str | Path, *, create: bool = False) -> Path:
    """A session by name (a folder of the workspace's `sessions/`) or by path (anything with a `/`).

    A name is letters, digits and `. _ -` (at most 100). A path never climbs with `..`. To write
    (`create`), a path must be a folder of the workspace's `sessions/`, or an absolute folder when
    a folder outside the workspace was asked for plainly (`pour --outside-workspace`); such a
    folder is then listed with the workspace's sessions. Writing is checked before returning.
    """
    text = str(name_or_path)
    if not text.strip():
        raise TrialError("a session needs a name (letters, digits, . _ -)")
    if "/" in text or text in (".", ".."):
        path = Path(text)
        if ".." in path.parts or text == "..":
            raise TrialError(f"session {text!r}: a session path may not climb with '..'")
        if path.exists() and not path.is_dir():
            raise TrialError(f"session {text!r} is a file, not a session folder")
        if not create:
            if path.is_dir():
                return path
            raise TrialError(f"no session folder {text!r}")
        root = workspace.sessions_dir()
        if path.resolve().parent == root.resolve():
            return resolve_session(path.name, create=True)
        if "\n" in text or "\r" in text:  # (the list of outside folders holds one per line)
            raise TrialError(f"session {text!r}: a folder outside the workspace may not have a line break in its path")
        if not path.is_absolute() or not (os.environ.get(OUTSIDE_ENV) or _is_listed_outside(path)):
            raise TrialError(f"session {text!r} is outside the workspace's sessions/ ({root}): give a session "
                             "name, or an absolute folder with `pour --outside-workspace ...`")
        if not _a_folder_of_its_own(path.resolve()):
            home = workspace.home().resolve()
            raise TrialError(f"session {text!r}: a folder outside the workspace's sessions/ may not hold the "
                             f"workspace ({home}) nor lie in its {', '.join(MANAGED_FOLDERS)}: give a session "
                             "name, or a folder of its own")
        ensure_writable(path)
        _list_outside(path)
        return path
    if not workspace.is_name(text) and (create or len(text) > workspace.MAX_NAME_LENGTH):
        raise TrialError(f"invalid session name {workspace.shown_name(text)!r} (letters, digits, . _ -; "
                         f"at most {workspace.MAX_NAME_LENGTH})")
    candidate = workspace.sessions_dir() / text
    if create:
        check_write_through(candidate, text)
    if candidate.exists() and not candidate.is_dir():
        raise TrialError(f"session {text!r} is a file ({candidate}), not a session folder")
    if candidate.is_dir() and not create:
        return candidate
    if create:
        ensure_writable(candidate)
        return candidate
    raise TrialError(f"no session {text!r} (looked in {workspace.sessions_dir()})")


MANAGED_FOLDERS = ("sessions", "models", "twins")  # what pour keeps in a workspace


def _a_folder_of_its_own(folder: Path) -> bool:
    """Whether a (resolved) folder may hold a session outside sessions/: it neither holds the workspace
    nor lies in what pour keeps there."""
    home = workspace.home().resolve()
    return not (home.is_relative_to(folder) or any(folder.is_relative_to(home / m) for m in MANAGED_FOLDERS))


def check_write_through(session: Path, text: str | None = None) -> None:
    """Bad input when `session` is a symbolic link pour may not write through: a broken one, or one to
    another session or into the workspace's models/ or twins/ (a link to a folder of its own, a session
    kept on another disk, is written through)."""
    if not session.is_symlink():
        return
    name = text or session.name
    if not session.exists():
        raise TrialError(f"session {name!r} is a broken symbolic link (to {os.readlink(session)})")
    if not session.is_dir() or not _a_folder_of_its_own(session.resolve()):
        raise TrialError(f"session {name!r} is a symbolic link to {session.resolve()}: pour writes through a link "
                         "only to a folder of its own, never into the workspace's sessions/, models/ or twins/")


def ensure_writable(folder: Path) -> None:
    """Create `folder` if needed and prove a file can be written in it; one line if not."""
    try:
        workspace.prove_writable(folder)
    except OSError as e:
        hint = "" if os.environ.get("POUR_HOME") else " (set POUR_HOME to a writable workspace folder)"
        raise SessionNotWritable(f"cannot write to {folder}: {e.strerror or e}{hint}") from None


def _outside_list() -> Path:
    return workspace.sessions_dir() / OUTSIDE_LIST


def _is_listed_outside(path: Path) -> bool:
    return str(path.resolve()) in outside_sessions_text()


def outside_sessions_text() -> list[str]:
    """The folders outside the workspace that sessions were written to (absolute paths)."""
    try:
        return [line for line in _outside_list().read_text().splitlines() if line.strip()]
    except OSError:
        return []


def _list_outside(path: Path) -> None:
    resolved = str(path.resolve())
    if resolved not in outside_sessions_text():
        ensure_writable(workspace.sessions_dir())
        with open(_outside_list(), "a") as f:
            f.write(resolved + "\n")


def is_outside(session: Path) -> bool:
    """Whether a session folder lies outside the workspace's sessions/."""
    return session.resolve().parent != workspace.sessions_dir().resolve()


def list_sessions() -> list[Path]:
    """The workspace's session folders, then the folders outside it that were written to.

    A symbolic link in sessions/ is listed when it leads to a folder of its own (a session kept on
    another disk); one to another session, or into models/ or twins/, is not: the same trials
    under two names, or models/ taken for a session."""
    root = workspace.sessions_dir()
    inside = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")) if root.is_dir() else []
    outside = [Path(p) for p in outside_sessions_text() if Path(p).is_dir()]
    kept, seen = set(), set()
    for path in [p for p in inside if not p.is_symlink()] + [p for p in inside if p.is_symlink()] + outside:
        target = path.resolve()
        if target not in seen and not (path.is_symlink() and not _a_folder_of_its_own(target)):
            seen.add(target)
            kept.add(path)
    return [p for p in inside + outside if p in kept]


def trial_index(path: Path) -> int:
    """The number of a trial file (`0012-eval.h5` -> 12); trials past 9999 just have more digits."""
    return int(_TRIAL_NAME.match(path.name)[1])


def list_trials(session: Path) -> list[Path]:
    """Finished trial files of a session, in trial-number order (temporary files are ignored)."""
    return sorted((p for p in session.iterdir() if _TRIAL_NAME.match(p.name)), key=trial_sort_key)


def is_trial_name(name: str) -> bool:
    return _TRIAL_NAME.match(name) is not None


def trial_sort_key(path: Path | str) -> tuple[int, str]:
    """9999 before 10000."""
    name = path if isinstance(path, str) else path.name
    m = _TRIAL_NAME.match(name)
    return (int(m[1]), name) if m else (-1, name)


def write_trial(session: Path, trial: Trial) -> Path:
    """Write `trial` as the next `NNNN-<kind>.h5` of `session`, atomically. Returns its path."""
    if trial.kind not in KINDS:
        raise TrialError(f"unknown trial kind {trial.kind!r}")
    if trial.status not in STATUSES:
        raise TrialError(f"unknown trial status {trial.status!r}")
    try:
        final = _write_into(session, trial)
    except OSError as e:  # the folder went away or filled up after the pour: the trial must survive
        kept = _write_into(rescue_dir() / session.name, trial)
        trial.path = kept
        raise TrialRescued(f"could not write the trial into {session} ({e.strerror or e}); "
                           f"it is kept in {kept}") from None
    trial.path = final
    return final


class TrialRescued(OperationFailed):
    """The trial could not be written into its session and was written elsewhere (exit code 1)."""


def rescue_dir() -> Path:
    """Where a trial goes when its session cannot take it: the user's state folder, else /tmp."""
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    for folder in (base / "pourcli" / "rescued", Path(tempfile.gettempdir()) / f"pourcli-rescued-{os.getuid()}"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            return folder
        except OSError:
            continue
    return Path(tempfile.gettempdir())


def _write_into(session: Path, trial: Trial) -> Path:
    session.mkdir(parents=True, exist_ok=True)
    tmp = session / f".tmp-{os.getpid()}-{id(trial)}.h5"
    try:
        _write_hdf5(tmp, lambda f: _fill_trial(f, trial))
        while True:
            index = 1 + max((trial_index(p) for p in list_trials(session)), default=0)
            final = session / f"{index:04d}-{trial.kind}.h5"
            try:
                os.link(tmp, final)  # fails if the name exists: never overwrite a trial
                break
            except FileExistsError:
                continue  # another process took that number meanwhile: the listing now shows it
    finally:
        tmp.unlink(missing_ok=True)
    return final


def _fill_trial(f: h5py.File, trial: Trial) -> None:
    attrs = f.attrs  # (each `f.attrs` opens the root group anew: ~0.1 ms of ~30 attributes)
    attrs["schema"] = SCHEMA
    for name in _ATTRS:
        value = getattr(trial, name)
        if value is not None:
            attrs[name] = str(value) if isinstance(value, StrEnum) else value
    for name, value in trial.extra.items():
        attrs[name] = value
    for name in (*TICK_DATASETS, *RAW_DATASETS):
        _write_dataset(f, name, getattr(trial, name))
    if len(trial.true_poured_tick_g):
        _write_dataset(f, TRUTH_DATASET, trial.true_poured_tick_g)


def _write_hdf5(path: Path, fill: Callable[[h5py.File], None], *, in_memory: bool = True) -> None:
    """Write a new HDF5 file at `path`, filled by `fill`, and fsync it.

    The file is built in memory and written as bytes: HDF5 meeting a full disk mid-write raises from
    its destructors and can crash the process (SIGSEGV); a plain write fails with an OSError. A file
    too large to hold twice in memory (`in_memory` False) is written by HDF5 itself: check the free
    space first."""
    import h5py

    if not in_memory:
        with h5py.File(path, "w") as f:
            fill(f)
        with open(path, "rb") as fh:
            os.fsync(fh.fileno())
        return
    with h5py.File(path, "w", driver="core", backing_store=False) as f:  # (nothing on disk yet)
        fill(f)
        f.flush()
        image = f.id.get_file_image()
    with open(path, "wb") as fh:
        fh.write(image)
        os.fsync(fh.fileno())


def _write_dataset(f: h5py.File, name: str, values: np.ndarray) -> None:
    """A float64 dataset, gzip level 4, in one chunk: h5py's own guess cuts a pour's raw stream into
    ~16 chunks, each deflated with a zlib set up anew (a quarter of the write's CPU time)."""
    import numpy as np

    data = np.asarray(values, dtype=np.float64)
    chunks = (len(data),) if len(data) else True  # (an empty dataset cannot have a chunk of its length)
    f.create_dataset(name, data=data, compression="gzip", compression_opts=4, chunks=chunks)


def read_trial(path: str | Path) -> Trial:
    import h5py

    path = Path(path)
    _check_regular(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("schema") != SCHEMA:
                raise TrialError(f"{path}: not a pourcli trial (schema {f.attrs.get('schema')!r})")
            attrs = _root_attributes(path, f)
            data = {name: _series(path, f, name) for name in (*TICK_DATASETS, *RAW_DATASETS)}
            if TRUTH_DATASET in f:
                data["true_poured_tick_g"] = _series(path, f, TRUTH_DATASET)
    except TrialError:
        raise
    except Exception as e:  # a damaged file makes h5py raise almost anything (RuntimeError, TypeError, ...)
        raise TrialError(f"{path}: unreadable trial ({_one_line(e)})") from None
    _check_lengths(path, data)
    core, extra = _split_attributes(path, attrs, _ATTRS)
    core["status"] = Status(core["status"])
    timed_out = core["status"] == Status.ABORTED and core["status_reason"].startswith(TIMEOUT_PREFIX)
    return Trial(**core, **data, extra=extra, path=path, timed_out=timed_out)


def read_trial_summary(path: str | Path) -> TrialSummary:
    """The summary of one trial file: root attributes, tick count, last weight, largest angle."""
    import h5py
    import numpy as np

    path = Path(path)
    _check_regular(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("schema") != SCHEMA:
                raise TrialError(f"{path}: not a pourcli trial (schema {f.attrs.get('schema')!r})")
            attrs = _root_attributes(path, f)
            lengths = {name: _series_length(path, f, name) for name in (*TICK_DATASETS, *RAW_DATASETS)}
            _check_lengths(path, lengths)
            n_ticks, raw = lengths["t_s"], lengths["weight_raw_g"]
            final = float(f["weight_g"][-1]) if n_ticks else math.nan
            angle = _series(path, f, "angle_deg") if n_ticks else np.empty(0)
    except TrialError:
        raise
    except Exception as e:  # a damaged file makes h5py raise almost anything (RuntimeError, TypeError, ...)
        raise TrialError(f"{path}: unreadable trial ({_one_line(e)})") from None
    core, extra = _split_attributes(path, attrs, _SUMMARY_ATTRS)
    max_angle = float(angle.max()) if len(angle) else math.nan
    return TrialSummary(**core, n_ticks=int(n_ticks), final_weight_g=final, max_angle_deg=max_angle,
                        raw_samples=int(raw), extra=extra, path=path)


def _check_regular(path: Path) -> None:
    """A pipe or a device named like a trial is unreadable: opening it would block for good."""
    if path.exists() and not path.is_file():
        raise TrialError(f"{path}: unreadable trial (not a regular file)")


# What each typed root attribute must hold (the rest are `extra`: a str, number or bool each).
_STR_ATTRS = {"kind", "rig", "container", "material", "policy", "model", "started_at", "status", "status_reason"}
_INT_ATTRS = {"seed", "pour_ticks"}
_BOOL_ATTRS = {"settled", "guard", "stall_guard"}


def _root_attributes(path: Path, f: h5py.File) -> dict:
    attrs = {}
    for key, value in f.attrs.items():
        if not isinstance(key, str):
            raise TrialError(f"{path}: unreadable trial (an attribute name is not text)")
        attrs[key] = _plain(value)
    return attrs


def _split_attributes(path: Path, attrs: dict, typed: Sequence[str]) -> tuple[dict, dict]:
    """(the typed attributes, checked; the further ones) of a trial's root attributes."""
    missing = [name for name in _REQUIRED if name not in attrs]
    if missing:
        raise TrialError(f"{path}: missing attribute {missing[0]!r}")
    attrs = dict(attrs)
    attrs.pop("schema")
    core = {name: _coerced(name, attrs.pop(name)) for name in typed if name in attrs}
    for name, value in core.items():
        if not _valid_attribute(name, value):
            raise TrialError(f"{path}: attribute {name!r} holds {value!r}, not a valid {_kind(name)}")
    if core["status"] not in STATUSES:
        raise TrialError(f"{path}: unknown trial status {core['status']!r}")
    if core["kind"] not in KINDS:
        raise TrialError(f"{path}: unknown trial kind {core['kind']!r} (known: {', '.join(KINDS)})")
    if core["rig"] not in RIG_KINDS:
        raise TrialError(f"{path}: unknown rig {core['rig']!r} (known: {', '.join(RIG_KINDS)})")
    for name in ("H_mm", "D_mm"):  # (the model's container features: a size, never NaN or below zero)
        if not core[name] > 0:
            raise TrialError(f"{path}: attribute {name!r} holds {core[name]!r}, not a container's size in mm")
    for name, value in attrs.items():
        if not isinstance(value, str | int | float | bool):
            raise TrialError(f"{path}: attribute {name!r} holds {type(value).__name__}, not a text, number or flag")
    return core, attrs


def _kind(name: str) -> str:
    return ("text" if name in _STR_ATTRS else "whole number" if name in _INT_ATTRS
            else "flag" if name in _BOOL_ATTRS else "number (finite or NaN)")


def _coerced(name: str, value: object) -> object:
    """A flag written as 0/1, or a whole number written as a float (MATLAB and C writers do), as ours."""
    if name in _BOOL_ATTRS and type(value) is int and value in (0, 1):
        return bool(value)
    if name in _INT_ATTRS and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _valid_attribute(name: str, value: object) -> bool:
    if name in _STR_ATTRS:
        return isinstance(value, str)
    if name in _BOOL_ATTRS:
        return isinstance(value, bool)
    if isinstance(value, bool):  # (a bool is an int to Python: never a count or an amount here)
        return False
    if name in _INT_ATTRS:
        return isinstance(value, int)
    return isinstance(value, int | float) and not math.isinf(value)


def _dataset(path: Path, f: h5py.File, name: str) -> h5py.Dataset:
    """The trial's 1-D numeric dataset `name`, or TrialError."""
    import h5py

    node = f[name]
    if not isinstance(node, h5py.Dataset) or node.ndim != 1 or node.dtype.kind not in "fiu":
        raise TrialError(f"{path}: {name!r} is not a 1-D numeric dataset")
    return node


def _series(path: Path, f: h5py.File, name: str) -> np.ndarray:
    import numpy as np

    return np.asarray(_dataset(path, f, name)[()], dtype=np.float64)


def _series_length(path: Path, f: h5py.File, name: str) -> int:
    return _dataset(path, f, name).shape[0]


def _check_lengths(path: Path, data: dict) -> None:
    """The tick datasets (and the truth's) share one length, the raw stream's two another."""
    def length(x: object) -> int:
        return x if isinstance(x, int) else len(x)

    ticks = length(data["t_s"])
    for name in (*TICK_DATASETS, "true_poured_tick_g"):
        if name in data and length(data[name]) != ticks:
            stored = TRUTH_DATASET if name == "true_poured_tick_g" else name  # (the file's name for it)
            raise TrialError(f"{path}: {stored!r} has {length(data[name])} values for {ticks} ticks")
    if length(data["weight_raw_g"]) != length(data["weight_raw_t_s"]):
        raise TrialError(f"{path}: 'weight_raw_g' and 'weight_raw_t_s' differ in length")


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def _plain(value: object) -> object:
    """h5py attribute values as plain Python (numpy scalars and bytes unwrapped)."""
    import numpy as np

    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def session_trials(session: Path, kind: str | None = None) -> list[Trial]:
    trials = [read_trial(p) for p in list_trials(session)]
    return [t for t in trials if kind is None or t.kind == kind]


def readable_trials(session: Path, kind: str | None = None) -> tuple[list[Trial], list[UnreadableTrial]]:
    """The session's trials (of `kind`), and the files among them that cannot be read, with why."""
    trials, unreadable = [], []
    for path in list_trials(session):
        try:
            trial = read_trial(path)
        except TrialError as e:
            unreadable.append(UnreadableTrial(path, str(e)))
            continue
        if kind is None or trial.kind == kind:
            trials.append(trial)
    return trials, unreadable



def export_session(session: Path, out: Path, *, force: bool = False) -> tuple[int, list[UnreadableTrial]]:
    """Copy every readable trial of `session` into one HDF5 file (a group per trial).

    Returns the count and the files left out as unreadable. Each group keeps the trial's
    attributes and datasets unchanged; the root says where it came from. OUT is never a session
    folder's file, and an existing OUT is replaced only with `force`; the file is written under a
    temporary name and renamed, so OUT is either the old file or the whole export.
    """

    out = Path(out)
    check_export_target(out, force=force)

    paths = list_trials(session) if session.is_dir() else []
    unreadable, trials = [], []
    for path in paths:
        try:
            read_trial(path)  # validates before copying
            trials.append(path)
        except TrialError as e:
            unreadable.append(UnreadableTrial(path, str(e)))
    if not trials:
        why = f" ({len(unreadable)} unreadable: {unreadable[0].reason})" if unreadable else ""
        raise TrialError(f"session {session} has no trials to export{why}")
    size, disk = sum(p.stat().st_size for p in trials), shutil.disk_usage(out.parent)
    if disk.total and size * 1.1 > disk.free:  # (a pseudo file system, /proc, has no size: its write says why)
        raise OperationFailed(f"cannot write the export {out}: {os.strerror(errno.ENOSPC)} "
                              f"(it needs about {size / 1e6:.0f} MB)")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        _write_hdf5(tmp, lambda dst: _fill_export(dst, session, trials), in_memory=size <= EXPORT_IN_MEMORY_BYTES)
        if force:
            os.replace(tmp, out)
        else:
            try:
                os.link(tmp, out)  # fails if OUT appeared meanwhile: never overwrite without --force
            except FileExistsError:
                raise TrialError(f"{out} exists: pass --force to replace it") from None
    except OSError as e:  # h5py names its temporary file and flags; what matters is OUT and why
        why = os.strerror(e.errno) if e.errno else _one_line(e)
        raise OperationFailed(f"cannot write the export {out}: {why}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return len(trials), unreadable


def _fill_export(dst: h5py.File, session: Path, trials: list[Path]) -> None:
    import h5py

    dst.attrs["schema"] = "pourcli.session/1"
    dst.attrs["session"] = session.name
    dst.attrs["exported_at"] = now_iso()
    for path in trials:
        try:
            src = h5py.File(path, "r")
        except OSError as e:  # (gone or damaged since it was checked: a read, not the export's write, failed)
            raise OperationFailed(f"cannot read the trial {path} to export it: {_one_line(e)}") from None
        with src:
            group = dst.create_group(path.stem)
            for key, value in src.attrs.items():
                group.attrs[key] = value
            for name in src:
                src.copy(src[name], group, name=name)


EXPORT_IN_MEMORY_BYTES = 256e6  # built in memory up to this (held twice at the end); larger ones by HDF5 itself


def check_export_target(out: Path, *, force: bool) -> None:
    """Bad input when OUT cannot or must not be written: before anything is read or written."""
    if not str(out).strip() or out.name in ("", ".", ".."):
        raise TrialError("give the file to write the export to (e.g. session.h5)")
    if out.is_dir():
        raise TrialError(f"{out} is a folder: give the file to write the export to")
    if out.exists() and not out.is_file():  # (a device or a pipe would be replaced by a file)
        raise TrialError(f"{out} is not a regular file: give the file to write the export to")
    parent = out.resolve().parent
    home = workspace.home().resolve()
    if any(parent.is_relative_to(home / name) for name in MANAGED_FOLDERS if name != "sessions"):
        raise TrialError(f"{out} is inside the workspace's {parent.relative_to(home).parts[0]}/: export somewhere else")
    if not parent.is_dir():
        why = "is a file, not a folder" if parent.exists() else "does not exist"
        raise TrialError(f"cannot export to {out}: {out.parent} {why}")
    if parent in {p.resolve() for p in list_sessions()} or any(_TRIAL_NAME.match(p.name) for p in parent.iterdir()):
        raise TrialError(f"{out} is inside a session folder: export somewhere else")
    if out.exists() and not force:
        raise TrialError(f"{out} exists: pass --force to replace it")
    if not os.access(parent, os.W_OK):
        raise TrialError(f"cannot export to {out}: the folder {out.parent} is not writable")
