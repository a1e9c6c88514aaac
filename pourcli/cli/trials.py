"""`pour sessions` and `pour show`: what has been recorded.

Both read trial summaries through the session index (`session_index`), so they open no HDF5
file for trials listed before, and a file that cannot be read is listed as unreadable.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from json import dumps
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from pourcli import sessions
from pourcli.cli.output import column_format, print_json, stdout
from pourcli.session_index import session_listing, trial_summary
from pourcli.sessions import TrialError, TrialSummary, UnreadableTrial
from pourcli.trial_quality import SessionSummary, trial_flags

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document.")]


def _trial_row(t: TrialSummary) -> dict:
    return {
        "trial": str(t.path),
        "kind": t.kind,
        "container": t.container,
        "material": t.material,
        "policy": t.policy,
        "model": t.model,
        "initial_g": t.initial_g,
        "target_g": None if math.isnan(t.target_g) else t.target_g,
        "poured_g": None if math.isnan(t.poured_g) else round(t.poured_g, 2),
        "duration_s": round(t.duration_s, 3),
        "status": t.status,
        "status_reason": t.status_reason,
        "settled": t.settled,
        "flags": trial_flags(t),
    }


def sessions_cmd(json: JsonOpt = False) -> None:
    """List sessions and their trials."""
    folders = sessions.list_sessions()
    if json:
        _print_sessions_json(folders)
        return
    if not folders:
        stdout.print("no sessions yet: `pour run --target 150` writes the first one")
        return
    for folder in folders:
        _print_session(folder)


def _listing(folder: Path) -> Iterator[TrialSummary | UnreadableTrial]:
    """The session's listing; a folder that cannot be read lists as one unreadable entry."""
    try:
        yield from session_listing(folder)
    except TrialError as e:
        yield UnreadableTrial(folder, str(e))


def _unreadable_row(u: UnreadableTrial) -> dict:
    return {"trial": str(u.path), "error": u.reason}


def _print_sessions_json(folders: list[Path]) -> None:
    """One JSON document, written as the trials are read: one line per trial, memory flat in their number."""
    out = sys.stdout
    out.write("[")
    for k, folder in enumerate(folders):
        out.write(("," if k else "") + "\n  {" + f'"session": {_dumps(folder.name)}, "path": {_dumps(str(folder))}, '
                  f'"outside": {_dumps(sessions.is_outside(folder))},')
        summary, unreadable, first = SessionSummary(), [], True
        out.write('\n   "trials": [')
        for t in _listing(folder):
            if isinstance(t, UnreadableTrial):
                unreadable.append(_unreadable_row(t))
                continue
            row = _trial_row(t)
            summary.add(t, row["flags"])
            out.write(("," if not first else "") + "\n    " + _dumps(row))
            first = False
        out.write("],\n   " + f'"unreadable": {_dumps(unreadable)}, "n_unreadable": {len(unreadable)}')
        for key, value in summary.as_dict().items():
            out.write(f", {_dumps(key)}: {_dumps(value)}")
        out.write("}")
    out.write("\n]\n" if folders else "]\n")
    out.flush()


def _dumps(value: object) -> str:
    return dumps(value, allow_nan=False, default=str)


# Column widths that fit the shipped ids and the longest kind's file name (0001-practice.h5; its
# kind is in the name, so it has no column of its own), 80 characters at most; a longer value
# shifts its line, uncut. Amounts are in grams, as the session's title line says.
_COLUMNS = (("trial", 16), ("container", 13), ("material", 9), ("policy", 11),
            ("target", 6), ("poured", 6), ("status", 7))
_NUMERIC = (4, 5)
_LINE = column_format([w for _, w in _COLUMNS], _NUMERIC)


def _print_session(folder: Path) -> None:
    """A session as aligned plain columns, line by line (a rich table costs ~2 ms a row)."""
    def line(cells: tuple[str, ...]) -> str:
        return _LINE.format(*cells).rstrip()

    outside = f"  (outside the workspace: {escape(str(folder.resolve()))})" if sessions.is_outside(folder) else ""
    stdout.print(f"[bold]{escape(folder.name)}[/]  [dim](amounts in g)[/]{outside}")
    stdout.print(line(tuple(name for name, _ in _COLUMNS)), style="bold", markup=False, highlight=False, soft_wrap=True)
    summary, unreadable = SessionSummary(), []
    for t in _listing(folder):
        if isinstance(t, UnreadableTrial):
            unreadable.append(t)
            continue
        r = _trial_row(t)
        summary.add(t, r["flags"])
        sys.stdout.write(line((t.path.name, r["container"], r["material"], r["model"] or r["policy"],
                               _fmt(r["target_g"]), _fmt(r["poured_g"]), r["status"])) + "\n")
    sys.stdout.flush()
    doc = summary.as_dict()
    stdout.print(f"  {doc['n_trials']} trials" + (f", {len(unreadable)} unreadable" if unreadable else ""))
    if doc["n_demos"]:
        stdout.print(f"  {doc['n_demos']} demos · containers {', '.join(doc['containers'])} · initial "
                     f"{_span(doc['initial_g'])} g · poured {_span(doc['poured_g'])} g · "
                     f"durations {_span(doc['duration_s'])} s")
    if doc["n_flagged"]:
        stdout.print(f"  {doc['n_flagged']} trial(s) flagged: see `pour show TRIAL`", style="yellow")
    for u in unreadable:
        stdout.print(f"  unreadable: {escape(u.reason)}", style="red", soft_wrap=True)


def show(trial: Annotated[str, typer.Argument(help="Path of a trial file.")], json: JsonOpt = False) -> None:
    """Print a trial's summary."""
    if not trial.strip():
        raise TrialError("give the trial file to show (e.g. sessions/runs/0001-eval.h5)")
    path = Path(trial)
    if path.is_dir():
        raise TrialError(f"{path} is a folder: show takes a trial file (`pour view` replays a session)")
    if not path.exists():
        raise TrialError(f"no trial file {path}")
    if not path.is_file():  # (a pipe would block the read for good)
        raise TrialError(f"{path} is not a regular file: show takes a trial file")
    t = trial_summary(path)
    row = _trial_row(t) | {
        "rig": t.rig,
        "H_mm": t.H_mm,
        "D_mm": t.D_mm,
        "density_g_per_ml": t.density_g_per_ml,
        "seed": t.seed,
        "started_at": t.started_at,
        "n_ticks": t.n_ticks,
        "max_angle_deg": round(t.max_angle_deg, 2) if t.n_ticks else None,
        "raw_samples": t.raw_samples,
        "true_poured_g": _finite_or_none(t.true_poured_g),
        "extra": {k: _finite_or_none(v) for k, v in ({"settled": t.settled} | t.extra).items()},
    }
    if json:
        print_json(row)
        return
    for key, value in row.items():
        if key != "flags":
            stdout.print(f"[bold]{key:>18}[/]  {escape(str(value))}")  # (a reason may hold "[scale]")
    for flag in row["flags"]:
        stdout.print(f"[yellow]flag:[/] {escape(flag)}")


def _finite_or_none(value: object) -> object:
    """JSON has no NaN: a missing number (e.g. a guard that never tripped) is null."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _span(r: list[float] | None) -> str:
    return "—" if r is None else f"{r[0]:g}–{r[1]:g}"


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:.1f}"


def register(app: typer.Typer) -> None:
    app.command("sessions")(sessions_cmd)
    app.command()(show)
