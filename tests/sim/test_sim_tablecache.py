"""The tilt-table disk cache: keyed by geometry, loaded by a later process, robust to damage."""

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from pourcli.containers import Container
from pourcli.rig.sim import geometry, tablecache
from pourcli.rig.sim.geometry import tilt_tables

PROBE = """
import sys
from pathlib import Path
from pourcli.containers import Container
from pourcli.rig.sim import geometry
def refuse(container):
    raise SystemExit("recomputed")
if sys.argv[1] == "forbid":
    geometry.compute_tilt_tables = refuse
c = Container("probe", "probe", 90.0, 70.0, ((0.0, 30.0), (90.0, 35.0)))
print(round(geometry.tilt_tables(c).capacity_ml, 3))
"""


def probe(mode: str, cache: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "POUR_CACHE_DIR": cache}
    return subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=env, check=False)


def test_a_second_process_loads_the_tables_from_disk(tmp_path):
    first = probe("compute", str(tmp_path))
    assert first.returncode == 0, first.stderr
    assert len(list(tmp_path.glob("tilt-*.npz"))) == 1
    second = probe("forbid", str(tmp_path))  # computing would exit with "recomputed"
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout


def cup(name: str, lip_mm: float = 36.0) -> Container:
    return Container(name, name, 90.0, 70.0, ((0.0, 29.0), (90.0, lip_mm)))


def test_tables_load_from_disk_on_first_use_and_a_damaged_file_is_recomputed(tmp_path, monkeypatch):
    monkeypatch.setenv("POUR_CACHE_DIR", str(tmp_path))
    computed = tilt_tables(cup("a"))
    calls = []
    real = geometry.compute_tilt_tables
    monkeypatch.setattr(geometry, "compute_tilt_tables", lambda c: calls.append(c) or real(c))
    loaded = tilt_tables(cup("b"))  # same geometry, another id: a first use in this process, from disk
    assert calls == [] and loaded == computed
    tablecache.cache_path(cup("c")).write_bytes(b"not a table file")
    assert tilt_tables(cup("c")) == computed and len(calls) == 1  # damaged: recomputed silently
    assert tilt_tables(cup("d")) == computed and len(calls) == 1  # and stored again


def test_the_key_follows_the_geometry_only():
    assert tablecache.cache_key(cup("a")) == tablecache.cache_key(replace(cup("b"), lip_cd=0.6, training=True))
    assert tablecache.cache_key(cup("a")) != tablecache.cache_key(cup("a", lip_mm=37.0))


def test_an_unwritable_cache_never_fails_a_pour(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory should be")
    monkeypatch.setenv("POUR_CACHE_DIR", str(blocker / "cache"))
    assert tilt_tables(cup("e", 38.0)).capacity_ml > 0.0


@pytest.mark.parametrize(
    ("env", "expected"),
    [({"POUR_CACHE_DIR": "/x/c"}, "/x/c"), ({"XDG_CACHE_HOME": "/x/xdg"}, "/x/xdg/pourcli"), ({}, "~/.cache/pourcli")],
)
def test_cache_location(monkeypatch, env, expected):
    for name in ("POUR_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert tablecache.cache_dir() == Path(expected).expanduser()
