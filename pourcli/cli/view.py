"""`pour view`: replay recorded trials in the live dashboard."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from pourcli import sessions
from pourcli.cli.output import can_show_dashboard
from pourcli.errors import BadInput


def trial_paths(target: str) -> list[Path]:
    """The trial files named by TARGET: one trial file, or every readable trial of a session (name or
    folder); the session's unreadable files are named on stderr and left out."""
    from pourcli.session_index import session_listing

    p = Path(target)
    if p.is_file():
        return [p]
    folder = sessions.resolve_session(target)
    listing = list(session_listing(folder))
    paths = [t.path for t in listing if not isinstance(t, sessions.UnreadableTrial)]
    for bad in (t for t in listing if isinstance(t, sessions.UnreadableTrial)):
        print(f"pour: warning: left out {bad.reason}", file=sys.stderr)
    if not paths:
        raise BadInput(f"session {folder.name!r} has no readable trials" if listing else
                       f"session {folder.name!r} has no trials yet")
    return paths


def view(
    target: Annotated[str, typer.Argument(metavar="TRIAL|SESSION", help="A trial file, or a session name or folder.")],
    speed: Annotated[float, typer.Option(help="Replay speed (1 = as recorded).")] = 1.0,
) -> None:
    """Replay recorded trials in the dashboard: space play/pause, → step, n/p next/previous, q quit."""
    if not speed > 0:
        raise BadInput(f"--speed must be positive, got {speed:g}")
    paths = trial_paths(target)
    if not can_show_dashboard():
        raise BadInput("pour view needs a terminal (stdin, stdout and stderr are not all one); "
                       "for a summary without one use `pour show TRIAL` or `pour sessions`")
    for path in paths[:1]:
        sessions.read_trial(path)  # a broken file is a one-line error before the screen opens
    from pourcli.tui import replay  # Textual is imported only when a screen is shown

    replay(paths, speed=speed)


def register(app: typer.Typer) -> None:
    app.command()(view)
