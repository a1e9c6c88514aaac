"""Shared rendering helpers: JSON on stdout, everything else for people on stderr."""

from __future__ import annotations

import json
import sys

from rich.console import Console

stderr = Console(stderr=True, highlight=False, soft_wrap=True)
stdout = Console(highlight=False)


def print_json(doc: object) -> None:
    """Exactly one JSON document on stdout."""
    sys.stdout.write(json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n")
    sys.stdout.flush()


def is_interactive() -> bool:
    return sys.stdout.isatty()
