"""Shared rendering helpers: JSON on stdout, everything else for people on stderr."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Collection, Sequence

from rich.console import Console

from pourcli import interrupts

# No emoji codes: a ":name:" in a trial or session name is printed as it is, and the emoji table
# (~20-60 ms to import) is never loaded.
stderr = Console(stderr=True, highlight=False, soft_wrap=True, emoji=False)
# Piped or redirected, stdout has no width: rich's 80 columns cut table cells ("smal…") and wrapped
# lines. A file or a pipe takes the whole line.
# (A closed stdout is None until `main` reopens it on /dev/null.)
_terminal = sys.stdout is not None and sys.stdout.isatty()
stdout = Console(highlight=False, emoji=False, soft_wrap=True, width=None if _terminal else 240)


_printed: list[bool] = []


def print_json(doc: object) -> None:
    """Exactly one JSON document on stdout; after Ctrl-C or SIGTERM its status says "interrupted"."""
    if isinstance(doc, dict) and (name := interrupts.received()):
        doc = {"message": interrupts.MESSAGES[name], **doc, "status": "interrupted", "signal": name,
               "exit_code": interrupts.EXIT_CODES[name]}
    _printed.append(True)
    sys.stdout.write(json.dumps(_finite(doc), indent=2, allow_nan=False, default=str) + "\n")
    sys.stdout.flush()


def _finite(value: object) -> object:
    """JSON has no NaN or Infinity: a number that is not finite is null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def printed_json() -> bool:
    """Whether this command already printed its JSON document."""
    return bool(_printed)


def reset() -> None:
    _printed.clear()


def column_format(widths: Sequence[int], right: Collection[int] = ()) -> str:
    """The format string of one line of plain columns, two spaces apart: "{:<13}  {:>10}  ..."
    (the columns numbered in `right` right-aligned); a longer value shifts its line, it is not cut."""
    return "  ".join(f"{{:{'>' if k in right else '<'}{w}}}" for k, w in enumerate(widths))


def print_columns(title: str, header: Sequence[str], rows: Sequence[Sequence[str]],
                  right: Collection[int] = ()) -> None:
    """A titled table as aligned plain columns on stdout (see `column_format`): a rich table costs
    ~25 ms to lay out even for the ten rows of a library listing."""
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows, strict=True)]
    line = column_format(widths, right)
    stdout.print(title, style="bold", markup=False, highlight=False)
    stdout.print(line.format(*header).rstrip(), style="bold", markup=False, highlight=False)
    sys.stdout.write("".join(line.format(*r).rstrip() + "\n" for r in rows))
    sys.stdout.flush()


def is_interactive() -> bool:
    """A person is watching: stdout is a terminal (the simulated rig then pours in real time)."""
    return sys.stdout.isatty()


def can_show_dashboard() -> bool:
    """The dashboard needs a terminal to draw on and its keys (q, space, Ctrl-C) to read: stdin too.
    Without them it could never be quit (`pour run </dev/null` span a core until Ctrl-C). Textual
    draws on stderr, so that must be the terminal as well: `2>log` filled the log with the screen's
    escape codes and left the terminal blank, waiting for a q nobody knew to press."""
    return sys.stdout.isatty() and sys.stdin.isatty() and sys.stderr.isatty()
