"""`pour sessions` and `pour show`: what has been recorded.

Both read trial summaries through the session index (`session_index`), so they open no HDF5
file for trials listed before, and a file that cannot be read is listed as unreadable.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from pourcli import sessions
from pourcli.cli.output import print_json, stdout
from pourcli.session_index import session_listing, trial_summary
from pourcli.sessions import TrialError, TrialSummary, UnreadableTrial
from pourcli.trial_quality import session_summary, trial_flags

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
        "settled": bool(t.extra.get("settled", True)),
        "flags": trial_flags(t),
    }


def sessions_cmd(json: JsonOpt = False) -> None:
    """List sessions and their trials."""
    docs = []
    for folder in sessions.list_sessions():
        listing = session_listing(folder)
        trials = [t for t in listing if isinstance(t, TrialSummary)]
        unreadable = [{"trial": str(u.path), "error": u.reason} for u in listing if isinstance(u, UnreadableTrial)]
        docs.append({"session": folder.name, "path": str(folder)} | session_summary(trials)
                    | {"n_unreadable": len(unreadable), "trials": [_trial_row(t) for t in trials],
                       "unreadable": unreadable})
    if json:
        print_json(docs)
        return
    if not docs:
        stdout.print("no sessions yet: `pour run --target 150` writes the first one")
        return
    for doc in docs:
        rows = [(r["trial"].rsplit("/", 1)[-1], r["kind"], r["container"], r["material"], r["model"] or r["policy"],
                 _fmt(r["target_g"]), _fmt(r["poured_g"]), r["status"]) for r in doc["trials"]]
        stdout.print(f"[bold]{escape(doc['session'])}[/] ({doc['n_trials']} trials)")
        _print_columns(("trial", "kind", "container", "material", "policy", "target (g)", "poured (g)", "status"),
                       rows, numeric=(5, 6))
        if doc["n_demos"]:
            stdout.print(f"  {doc['n_demos']} demos · containers {', '.join(doc['containers'])} · initial "
                         f"{_span(doc['initial_g'])} g · poured {_span(doc['poured_g'])} g · "
                         f"durations {_span(doc['duration_s'])} s")
        if doc["n_flagged"]:
            stdout.print(f"  {doc['n_flagged']} trial(s) flagged: see `pour show TRIAL`", style="yellow")
        for u in doc["unreadable"]:
            stdout.print(f"  unreadable: {escape(u['error'])}", style="red", soft_wrap=True)


def show(trial: Annotated[str, typer.Argument(help="Path of a trial file.")], json: JsonOpt = False) -> None:
    """Print a trial's summary."""
    path = Path(trial)
    if not path.is_file():
        raise TrialError(f"no trial file {trial!r}")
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
        "extra": {k: _finite_or_none(v) for k, v in t.extra.items()},
    }
    if json:
        print_json(row)
        return
    for key, value in row.items():
        if key != "flags":
            stdout.print(f"[bold]{key:>18}[/]  {value}")
    for flag in row["flags"]:
        stdout.print(f"[yellow]flag:[/] {flag}")


def _print_columns(header: tuple[str, ...], rows: list[tuple[str, ...]], numeric: tuple[int, ...]) -> None:
    """Aligned plain columns: a rich table costs ~2 ms a row, too slow for a session of 10,000 trials."""
    widths = [max([len(h), *(len(r[k]) for r in rows)]) for k, h in enumerate(header)]

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(c.rjust(w) if k in numeric else c.ljust(w)
                         for k, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    stdout.print(line(header), style="bold", markup=False, highlight=False)
    sys.stdout.write("".join(line(r) + "\n" for r in rows))
    sys.stdout.flush()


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
