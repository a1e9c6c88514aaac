"""The per-session listing cache `sessions/<name>/.index.jsonl`: trial summaries keyed by file state.

The trial files are the only source of truth. The index remembers, per trial file, its size,
modification and change times and inode together with its `TrialSummary` (or why it could not
be read). A listing scans the folder, takes the entry of every file whose state still matches,
reads the others (h5py only then) and rewrites the index when anything changed. A missing,
damaged or stale index therefore costs time, never a trial: every file the scan finds is
listed, and a file that cannot be read is listed as unreadable with the reason.

The index is one line per trial, `<file name>\\t<JSON>`, in trial-number order, after a header
line that names the summary's fields. The JSON is `[file state, [field values in that order]]`
(or `[file state, "why it is unreadable"]`): a list without the field names decodes in half the
time of an object, which is most of what listing 10,000 trials costs. An index written for other
fields (an older pourcli) does not match the header and is rebuilt. A listing walks the index
alongside the sorted folder scan and writes the new index as it goes, so its memory does not grow
with the number of trials (beyond the file names); `pour show` finds its line without parsing the
others.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import fields
from pathlib import Path
from typing import IO

from pourcli.sessions import (
    TrialError,
    TrialSummary,
    UnreadableTrial,
    is_trial_name,
    read_trial_summary,
    trial_sort_key,
)

INDEX_NAME = ".index.jsonl"
_FIELDS = [f.name for f in fields(TrialSummary) if f.name != "path"]
# What each cached value must be (a line edited by hand, or damaged, is read from the file again).
_TYPES = {"str": (str,), "float": (float, int), "int": (int,), "bool": (bool,), "dict": (dict,)}
_FIELD_TYPES = [_TYPES[str(f.type)] for f in fields(TrialSummary) if f.name != "path"]
# The version changes with what the trial reader accepts: /3 refuses kinds, rigs and sizes /2 listed.
INDEX_HEADER = "pourcli.session-index/3\t" + ",".join(_FIELDS)

Entry = TrialSummary | UnreadableTrial


def _file_state(entry: os.DirEntry | Path) -> list[int]:
    st = entry.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]  # ctime: a chmod counts as a change


def _index_lines(session: Path) -> Iterator[tuple[str, str]]:
    """(file name, JSON text) of every line of the index; nothing for a missing or foreign one."""
    try:
        f = open(session / INDEX_NAME, encoding="utf-8", errors="replace")  # noqa: SIM115 (a generator owns it)
    except OSError:
        return
    with f:
        if f.readline().rstrip("\n") != INDEX_HEADER:
            return
        for line in f:
            name, tab, text = line.partition("\t")
            if tab:
                yield name, text


def _decode(text: str, state: list[int], path: Path) -> Entry | None:
    """The cached entry when it is for the file as it is now (and well formed), else None."""
    try:
        cached_state, cached = json.loads(text)
    except (ValueError, TypeError):
        return None
    if cached_state != state:
        return None
    if isinstance(cached, str):
        return UnreadableTrial(path, cached)
    if not isinstance(cached, list) or len(cached) != len(_FIELDS):
        return None
    if not all(_fits(v, t) for v, t in zip(cached, _FIELD_TYPES, strict=True)):
        return None
    try:
        return TrialSummary(*cached, path=path)
    except TypeError:
        return None


def _fits(value: object, types: tuple[type, ...]) -> bool:
    """`value` is of the field's type (JSON's true/false only for a bool field, and only there)."""
    return type(value) is bool if types == (bool,) else isinstance(value, types) and not isinstance(value, bool)


def _encode(entry: Entry, state: list[int]) -> str | None:
    """The index line of an entry; None when an attribute is not JSON (that file is then read each time)."""
    if isinstance(entry, UnreadableTrial):
        return json.dumps([state, entry.reason])
    try:
        return json.dumps([state, [getattr(entry, name) for name in _FIELDS]])
    except (TypeError, ValueError):
        return None


class _IndexWriter:
    """The new index, written to a temporary file and put in place only when complete and changed."""

    def __init__(self, session: Path) -> None:
        self.final = session / INDEX_NAME
        self.tmp = session / f"{INDEX_NAME}.tmp-{os.getpid()}"
        self.file: IO[str] | None = None
        try:
            self.file = open(self.tmp, "w", encoding="utf-8")  # noqa: SIM115 (closed in finish/abandon)
            self.file.write(INDEX_HEADER + "\n")
        except OSError:  # a session we may not write to simply stays unindexed
            self.abandon()

    def add(self, name: str, line: str) -> None:
        if self.file is not None:
            try:
                self.file.write(f"{name}\t{line.rstrip()}\n")
            except (OSError, ValueError):
                self.abandon()

    def finish(self, changed: bool) -> None:
        if self.file is None:
            return
        try:
            self.file.close()
            self.file = None
            if changed:
                os.replace(self.tmp, self.final)
        except OSError:
            pass
        self.abandon()

    def abandon(self) -> None:
        if self.file is not None:
            with suppress(OSError):
                self.file.close()
            self.file = None
        with suppress(OSError):  # (on a read-only file system even a missing file's unlink fails: EROFS)
            self.tmp.unlink(missing_ok=True)


def session_listing(session: Path) -> Iterator[Entry]:
    """Every trial file of `session` in trial-number order: its summary, or why it cannot be read.

    Raises TrialError (before yielding anything) when the folder itself cannot be read.
    """
    entries = _trial_entries(session)
    cached = _index_lines(session)
    writer = _IndexWriter(session)
    changed = False

    def next_line() -> tuple[tuple[int, str], str] | None:
        """The index's next (sort key, JSON text), or None at its end."""
        line = next(cached, None)
        return None if line is None else (trial_sort_key(line[0]), line[1])

    pending = next_line()
    try:
        for key, entry in entries:
            while pending is not None and pending[0] < key:
                changed = True  # an indexed file that is gone
                pending = next_line()
            text = pending[1] if pending is not None and pending[0] == key else None
            if text is not None:
                pending = next_line()
            path = session / entry.name  # (a child of a Path: half the parsing of Path(session, name))
            try:
                state = _file_state(entry)
            except OSError as e:  # vanished since the scan, or not stat-able
                changed = True
                yield UnreadableTrial(path, f"{path}: {e.strerror or e}")
                continue
            known = _decode(text, state, path) if text is not None else None
            if known is None:
                changed = True
                try:
                    known = read_trial_summary(path)
                except TrialError as e:
                    known = UnreadableTrial(path, str(e))
                text = _encode(known, state)
            if text is not None:
                writer.add(entry.name, text)
            yield known
        changed = changed or pending is not None
        writer.finish(changed)
    finally:
        writer.abandon()
        cached.close()


def trial_summary(path: Path) -> TrialSummary:
    """One trial's summary: from its session's index when that is current for the file, else read."""
    known = None
    lines = _index_lines(path.parent)
    try:
        state = _file_state(path)
        text = next((text for name, text in lines if name == path.name), None)
        known = _decode(text, state, path) if text is not None else None
    except OSError:
        pass
    finally:
        lines.close()
    if isinstance(known, UnreadableTrial):
        raise TrialError(known.reason)
    return known if known is not None else read_trial_summary(path)


def _trial_entries(session: Path) -> list[tuple[tuple[int, str], os.DirEntry]]:
    """(sort key, entry) of the session's trial files, in trial-number order."""
    try:
        with os.scandir(session) as it:
            entries = [(trial_sort_key(e.name), e) for e in it if is_trial_name(e.name)]
    except OSError as e:
        raise TrialError(f"{session}: unreadable session folder ({e.strerror or e})") from None
    entries.sort(key=lambda pair: pair[0])
    return entries
