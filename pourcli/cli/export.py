"""`pour export`: a whole session in one HDF5 file, for sharing."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from pourcli import sessions
from pourcli.cli.output import print_json, stderr, stdout


def export(
    session: Annotated[str, typer.Argument(help="Session name or folder.")],
    out: Annotated[Path, typer.Argument(help="The HDF5 file to write.")],
    force: Annotated[bool, typer.Option("--force", help="Replace OUT if it exists.")] = False,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Write every trial of SESSION into OUT (one group per trial, the trial schema unchanged).

    OUT is never replaced without --force, and never written inside a session folder.
    """
    sessions.check_export_target(out, force=force)
    folder = sessions.resolve_session(session)
    count, unreadable = sessions.export_session(folder, out, force=force)
    for bad in unreadable:
        stderr.print(f"pour: warning: left out {bad.reason}", markup=False)
    if json:
        print_json({"session": folder.name, "out": str(out), "trials": count,
                    "unreadable": [{"trial": str(u.path), "error": u.reason} for u in unreadable]})
    else:
        stdout.print(f"exported {count} trials of {escape(folder.name)} to {escape(str(out))}")


def register(app: typer.Typer) -> None:
    app.command()(export)
