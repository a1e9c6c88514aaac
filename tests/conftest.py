"""Shared fixtures: every test gets its own empty workspace ($POUR_HOME) and rig config, and the suite
its own tilt-table cache ($POUR_CACHE_DIR)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def table_cache_dir(tmp_path_factory):
    """One tilt-table cache for the whole suite (never the user's own), shared with spawned processes."""
    return tmp_path_factory.mktemp("pour-cache")


@pytest.fixture(autouse=True)
def workspace(tmp_path, monkeypatch, table_cache_dir):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("POUR_HOME", str(home))
    monkeypatch.setenv("POUR_CACHE_DIR", str(table_cache_dir))
    monkeypatch.setenv("POUR_RIG_CONFIG", str(home / "rig.toml"))  # never the user's own rig config
    return home


@pytest.fixture
def pour_cli(capsys):
    """Run `pour ARGS...` in-process like the console script: returns (exit code, stdout, stderr)."""
    from pourcli.cli import main

    def run(*args: str) -> tuple[int, str, str]:
        try:
            main([*args])
            code = 0
        except SystemExit as e:
            code = e.code or 0
        out, err = capsys.readouterr()
        return code, out, err

    return run
