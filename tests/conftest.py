"""Shared fixtures: every test gets its own empty workspace ($POUR_HOME) and rig config, and the
suite its own tilt-table cache ($POUR_CACHE_DIR).

Helpers that are not fixtures (fake record streams, small GSSP settings) are in helpers.py;
the emulated devices in emulators/.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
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


@pytest.fixture(autouse=True)
def pours_one_by_one(monkeypatch):
    """Pours in order in this process, so a test's monkeypatches reach them; `pours_side_by_side` opts out."""
    from pourcli import pour_pool

    monkeypatch.setattr(pour_pool, "cores", lambda: 1)


@pytest.fixture
def pours_side_by_side(monkeypatch):
    """Pours of a list in worker processes, forked for this test alone (none outlives it with its patches)."""
    from pourcli import pour_pool

    monkeypatch.setattr(pour_pool, "cores", lambda: 2)
    yield
    pour_pool.stop_workers()


@pytest.fixture
def home(workspace: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The workspace with no shipped models: only the models a test saves are found."""
    from pourcli import workspace as workspace_paths

    monkeypatch.setattr(workspace_paths, "shipped_models_dir", lambda: workspace / "shipped")
    return workspace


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


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A base model trained once: 5 switch-fast demos on cups, 12 epochs (it tilts, pours and returns)."""
    from pourcli import sessions
    from pourcli.control import LoopConfig
    from pourcli.learn.train import TrainConfig, train_model
    from pourcli.policy.baselines import make_baseline
    from pourcli.pouring import pour_and_write
    from pourcli.rig.factory import RigSettings, make_rig
    from pourcli.workflow import PourRequest, build_task

    home = tmp_path_factory.mktemp("base")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("POUR_HOME", str(home))
        demos = sessions.resolve_session("demos", create=True)
        rng = np.random.default_rng(0)
        for k, container in enumerate(["red-cup", "mug", "jar", "tall-glass", "paper-cup"]):
            initial = float(rng.uniform(250, 400))
            task = build_task(PourRequest(float(rng.uniform(50, 0.6 * initial)), container, initial=initial))
            pour_and_write(make_rig(RigSettings(), task, k), make_baseline("switch-fast"), task, demos,
                           loop=LoopConfig(), kind="demo", seed=k)
        train_model([demos], config=TrainConfig(epochs=12, lr=2e-2), model_id="M0")
    return home / "models" / "M0"


@pytest.fixture
def base(tiny_model: Path, home: Path) -> str:
    """The tiny model as M0 in the test's workspace (no shipped models)."""
    shutil.copytree(tiny_model, home / "models" / "M0")
    return "M0"
