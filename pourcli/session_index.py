"""The per-session listing cache `sessions/<name>/.index.json`: trial summaries keyed by file state.

The trial files are the only source of truth. The index remembers, per trial file, its size,
modification and change times and inode together with its `TrialSummary` (or why it could not
be read); a listing scans the folder, takes the entry of every file whose state still matches,
reads the others (h5py only then) and rewrites the index when anything changed. A missing,
damaged or stale index therefore costs time, never a trial: every file the scan finds is
listed, and a file that cannot be read is listed as unreadable with the reason.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import asdict, fields
from pathlib import Path

from pourcli.sessions import (
    TrialError,
    TrialSummary,
    UnreadableTrial,
    is_trial_name,
    read_trial_summary,
    trial_sort_key,
)

INDEX_NAME = ".index.json"
INDEX_SCHEMA = "pourcli.session-index/1"
_FIELDS = [f.name for f in fields(TrialSummary) if f.name != "path"]


def _file_state(entry: os.DirEntry | Path) -> list[int]:
    st = entry.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]  # ctime: a chmod counts as a change


def _load(session: Path) -> dict[str, dict]:
    """The cached entries by file name; {} for a missing or damaged index."""
    try:
        raw = json.loads((session / INDEX_NAME).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(raw, dict) or raw.get("schema") != INDEX_SCHEMA or not isinstance(raw.get("trials"), dict):
        return {}
    return raw["trials"]


def _save(session: Path, entries: dict[str, dict]) -> None:
    """Replace the index atomically; a session we may not write to simply stays unindexed."""
    tmp = session / f"{INDEX_NAME}.tmp-{os.getpid()}"
    try:
        tmp.write_text(json.dumps({"schema": INDEX_SCHEMA, "trials": entries}, separators=(",", ":")))
        os.replace(tmp, session / INDEX_NAME)
    except (OSError, TypeError, ValueError):  # read-only folder, or an attribute JSON cannot hold
        tmp.unlink(missing_ok=True)


def _from_cache(cached: object, state: list[int], path: Path) -> TrialSummary | UnreadableTrial | None:
    """The cached entry when it is for the file as it is now, else None."""
    if not isinstance(cached, dict) or cached.get("state") != state:
        return None
    if isinstance(cached.get("unreadable"), str):
        return UnreadableTrial(path, cached["unreadable"])
    if not isinstance(cached.get("summary"), dict):
        return None
    try:
        return TrialSummary(**{name: cached["summary"][name] for name in _FIELDS}, path=path)
    except (KeyError, TypeError):
        return None


def session_listing(session: Path) -> list[TrialSummary | UnreadableTrial]:
    """Every trial file of `session` in trial-number order: its summary, or why it cannot be read."""
    cached = _load(session)
    fresh: dict[str, dict] = {}
    out: list[TrialSummary | UnreadableTrial] = []
    changed = False
    for entry in _trial_entries(session):
        path = Path(session, entry.name)
        try:
            state = _file_state(entry)
        except OSError as e:  # vanished since the scan, or not stat-able
            out.append(UnreadableTrial(path, f"{path}: {e.strerror or e}"))
            continue
        old = cached.get(entry.name)
        known = _from_cache(old, state, path)
        if known is not None:
            fresh[entry.name] = old
            out.append(known)
            continue
        changed = True
        try:
            summary = read_trial_summary(path)
        except TrialError as e:
            fresh[entry.name] = {"state": state, "unreadable": str(e)}
            out.append(UnreadableTrial(path, str(e)))
            continue
        fresh[entry.name] = {"state": state, "summary": {k: v for k, v in asdict(summary).items() if k != "path"}}
        out.append(summary)
    if changed or fresh.keys() != cached.keys():
        _save(session, fresh)
    return out


def trial_summary(path: Path) -> TrialSummary:
    """One trial's summary: from its session's index when that is current for the file, else read."""
    try:
        known = _from_cache(_load(path.parent).get(path.name), _file_state(path), path)
    except OSError:
        known = None
    if isinstance(known, UnreadableTrial):
        raise TrialError(known.reason)
    return known if known is not None else read_trial_summary(path)


def _trial_entries(session: Path) -> Iterator[os.DirEntry]:
    with os.scandir(session) as it:
        entries = [e for e in it if is_trial_name(e.name)]
    return iter(sorted(entries, key=lambda e: trial_sort_key(e.name)))
