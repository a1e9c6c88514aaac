"""Where sessions and models live: `$POUR_HOME` when set, else the current directory."""

from __future__ import annotations

import os
import re
from pathlib import Path

from pourcli.errors import BadInput

# A session's, a model's or a twin's name: each names a folder of the workspace.
NAME_CHARS = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # letters, digits and . _ -
MAX_NAME_LENGTH = 100  # the folder, and the paths inside it, must fit a file system


def is_name(text: str) -> bool:
    return NAME_CHARS.fullmatch(text) is not None and len(text) <= MAX_NAME_LENGTH


def shown_name(text: str) -> str:
    """A name as an error message shows it: a long one cut to its first 40 characters."""
    return text if len(text) <= 40 else text[:40] + "..."


def home() -> Path:
    """The workspace folder; a `POUR_HOME` that names something other than a folder is bad input."""
    value = os.environ.get("POUR_HOME")
    if not value:
        return Path.cwd()
    path = Path(value).expanduser().absolute()  # (a "~" a shell did not expand: a .env file, a unit file)
    if path.exists() and not path.is_dir():
        raise BadInput(f"POUR_HOME={value} is not a folder: point it at the workspace folder")
    return path


def sessions_dir() -> Path:
    return home() / "sessions"


def models_dir() -> Path:
    return home() / "models"


def shipped_models_dir() -> Path:
    """Models shipped inside the package (found from a non-editable install too)."""
    return Path(__file__).parent / "data" / "models"


def prove_writable(folder: Path) -> None:
    """Create `folder` if needed and write and remove a probe file in it; raises OSError if it cannot."""
    folder.mkdir(parents=True, exist_ok=True)
    probe = folder / f".probe-{os.getpid()}"
    probe.write_bytes(b"")
    probe.unlink()
