"""The on-disk cache of tilt tables: computed once per container geometry, loaded by later processes.

A file per geometry, named by a hash of the fields that define the tables plus the table format
(grid sizes and a version), so an edited profile or a new format never loads stale tables. It
lives in `$POUR_CACHE_DIR` if set, else `$XDG_CACHE_HOME/pourcli`, else `~/.cache/pourcli`.
Files are written atomically (a temporary file renamed into place); a damaged or unreadable file
is recomputed silently, and a cache that cannot be written never fails a pour.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pourcli.containers import Container
from pourcli.rig.sim.geometry import GEOMETRY_FIELDS, TABLE_FORMAT, TiltTables

_LISTS = ("retained", "mouth_top", "excess", "g_inertial", "g_viscous", "width")
_SCALARS = ("capacity_ml", "theta_step", "h_max")


def cache_dir() -> Path:
    if os.environ.get("POUR_CACHE_DIR"):
        return Path(os.environ["POUR_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "pourcli"


def cache_key(container: Container) -> str:
    geometry = (TABLE_FORMAT, tuple(getattr(container, name) for name in GEOMETRY_FIELDS))
    return hashlib.sha256(repr(geometry).encode()).hexdigest()[:24]


def cache_path(container: Container) -> Path:
    return cache_dir() / f"tilt-{cache_key(container)}.npz"


def load_or_compute(container: Container, compute: Callable[[Container], TiltTables]) -> TiltTables:
    path = cache_path(container)
    tables = _load(path)
    if tables is None:
        tables = compute(container)
        _store(path, tables)
    return tables


def _load(path: Path) -> TiltTables | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            lists = {name: data[name].tolist() for name in _LISTS}
            scalars = {name: float(data[name]) for name in _SCALARS}
    except FileNotFoundError:
        return None
    except Exception:  # noqa: BLE001 - any damage (truncated, foreign, wrong fields) means: recompute
        return None
    return TiltTables(**scalars, **lists)


def _store(path: Path, tables: TiltTables) -> None:
    arrays = {name: np.asarray(getattr(tables, name), dtype=float) for name in (*_LISTS, *_SCALARS)}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass  # an unwritable cache only costs the recomputation next time
