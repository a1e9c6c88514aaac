"""`pour sessions` and `pour show`: what has been recorded."""

from __future__ import annotations

import math
from typing import Annotated

import typer
from rich.table import Table

from pourcli import sessions
from pourcli.cli.output import print_json, stdout
from pourcli.record import session_summary, trial_flags
from pourcli.sessions import Trial

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document.")]


def _trial_row(t: Trial) -> dict:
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
        trials = [sessions.read_trial(p) for p in sessions.list_trials(folder)]
        docs.append({"session": folder.name, "path": str(folder), "outside": sessions.is_outside(folder)}
                    | session_summary(trials)
                    | {"trials": [_trial_row(t) for t in trials]})
    if json:
        print_json(docs)
        return
    if not docs:
        stdout.print("no sessions yet: `pour run --target 150` writes the first one")
        return
    for doc in docs:
        table = Table("trial", "kind", "container", "material", "policy", "target (g)", "poured (g)", "status",
                      title=f"{doc['session']} ({doc['n_trials']} trials)"
                      + (f" — outside the workspace: {doc['path']}" if doc["outside"] else ""))
        for r in doc["trials"]:
            table.add_row(r["trial"].rsplit("/", 1)[-1], r["kind"], r["container"], r["material"],
                          r["model"] or r["policy"], _fmt(r["target_g"]), _fmt(r["poured_g"]), r["status"])
        stdout.print(table)
        if doc["n_demos"]:
            stdout.print(f"  {doc['n_demos']} demos · containers {', '.join(doc['containers'])} · initial "
                         f"{_span(doc['initial_g'])} g · poured {_span(doc['poured_g'])} g · "
                         f"durations {_span(doc['duration_s'])} s")
        if doc["n_flagged"]:
            stdout.print(f"  {doc['n_flagged']} trial(s) flagged: see `pour show TRIAL`", style="yellow")


def show(trial: Annotated[str, typer.Argument(help="Path of a trial file.")], json: JsonOpt = False) -> None:
    """Print a trial's summary."""
    t = sessions.read_trial(trial)
    row = _trial_row(t) | {
        "rig": t.rig,
        "H_mm": t.H_mm,
        "D_mm": t.D_mm,
        "density_g_per_ml": t.density_g_per_ml,
        "seed": t.seed,
        "started_at": t.started_at,
        "n_ticks": t.n_ticks,
        "max_angle_deg": round(float(t.angle_deg.max()), 2) if t.n_ticks else None,
        "raw_samples": len(t.weight_raw_g),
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
