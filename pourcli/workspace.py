"""Where sessions and models live: `$POUR_HOME` when set, else the current directory."""

from __future__ import annotations

import os
from pathlib import Path


def home() -> Path:
    return Path(os.environ.get("POUR_HOME") or Path.cwd())


def sessions_dir() -> Path:
    return home() / "sessions"


def models_dir() -> Path:
    return home() / "models"


def shipped_models_dir() -> Path:
    """Models shipped inside the package (found from a non-editable install too)."""
    return Path(__file__).parent / "data" / "models"
