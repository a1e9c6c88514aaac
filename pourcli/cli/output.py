"""Shared rendering helpers: JSON on stdout, everything else for people on stderr."""

from __future__ import annotations

import json
import sys

from rich.console import Console

from pourcli import interrupts

stderr = Console(stderr=True, highlight=False, soft_wrap=True)
stdout = Console(highlight=False)


_printed: list[bool] = []


def print_json(doc: object) -> None:
    """Exactly one JSON document on stdout; after Ctrl-C or SIGTERM its status says "interrupted"."""
    if isinstance(doc, dict) and interrupts.received():
        doc = {**doc, "status": "interrupted", "signal": interrupts.received()}
    _printed.append(True)
    sys.stdout.write(json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n")
    sys.stdout.flush()


def printed_json() -> bool:
    """Whether this command already printed its JSON document."""
    return bool(_printed)


def reset() -> None:
    _printed.clear()


def is_interactive() -> bool:
    return sys.stdout.isatty()
