"""Shared fixtures: every test gets its own empty workspace ($POUR_HOME)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def workspace(tmp_path, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("POUR_HOME", str(home))
    return home
