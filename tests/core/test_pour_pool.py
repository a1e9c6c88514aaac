"""Simulated pours of a list side by side: the same trials, in the same order, as one by one."""

from __future__ import annotations

import numpy as np
import pytest

from pourcli import pour_pool, sessions
from pourcli.containers import load_library
from pourcli.learn import registry
from pourcli.policy.human import HumanPanel
from pourcli.pouring import Amounts, pour_amounts
from pourcli.rig.factory import RigSettings
from pourcli.workflow import named_policy

AMOUNTS = [Amounts(450.0, 120.0), Amounts(380.0, 200.0), Amounts(300.0, 60.0)]
SEEDS = [11, 12, 13]


def _pour_all(tmp_path, name: str, pooled: bool, monkeypatch) -> list[sessions.Trial]:
    lib = load_library()
    monkeypatch.setattr(pour_pool, "cores", lambda: 2 if pooled else 1)
    assert pour_pool.can_pool(registry.load_model("M0").policy(), RigSettings(), len(AMOUNTS), False) is pooled
    folder = tmp_path / name
    folder.mkdir()
    meanwhile = []  # the work for this process while the workers pour: once, side by side only
    results = pour_amounts(registry.load_model("M0").policy(), lib.container("red-cup"), lib.material("water"),
                           AMOUNTS, SEEDS, session=folder, kind="practice",
                           meanwhile=lambda: meanwhile.append(len(list(folder.glob("*.h5")))))
    assert [r.target for r in results] == [a.target for a in AMOUNTS]
    assert meanwhile == ([0] if pooled else [])  # before any trial is written
    return [sessions.read_trial(p) for p in sorted(folder.glob("*.h5"))]


def test_pours_side_by_side_write_the_same_trials_in_the_same_order(tmp_path, monkeypatch, pours_side_by_side):
    one_by_one = _pour_all(tmp_path, "serial", False, monkeypatch)
    side_by_side = _pour_all(tmp_path, "pooled", True, monkeypatch)
    assert [t.path.name for t in side_by_side] == [t.path.name for t in one_by_one]
    for a, b in zip(one_by_one, side_by_side, strict=True):
        assert (a.target_g, a.seed) == (b.target_g, b.seed)
        assert a.poured_g == b.poured_g and a.true_poured_g == b.true_poured_g
        np.testing.assert_array_equal(a.angle_deg, b.angle_deg)
        np.testing.assert_array_equal(a.weight_g, b.weight_g)


@pytest.mark.parametrize(("policy", "rig", "n", "watched", "expected"), [
    ("model", RigSettings(), 3, False, True),
    ("model", RigSettings(), 1, False, False),  # nothing to share
    ("model", RigSettings(realtime=True), 3, False, False),  # paced in real time
    ("model", RigSettings(), 3, True, False),  # streamed to the dashboard
    ("model", RigSettings(kind="hardware"), 3, False, False),  # one container, one motor
    ("panel", RigSettings(), 3, False, False),  # people take turns: memory across pours
    ("pid", RigSettings(), 3, False, True),
])
def test_which_pours_may_run_side_by_side(monkeypatch, policy, rig, n, watched, expected):
    monkeypatch.setattr(pour_pool, "cores", lambda: 2)
    chosen = {"model": lambda: registry.load_model("M0").policy(), "panel": HumanPanel,
              "pid": lambda: named_policy(policy="pid")}[policy]()
    assert pour_pool.can_pool(chosen, rig, n, watched) is expected


def test_one_core_pours_one_by_one(monkeypatch):
    monkeypatch.setattr(pour_pool, "cores", lambda: 1)
    assert not pour_pool.can_pool(registry.load_model("M0").policy(), RigSettings(), 5, False)


def test_pours_side_by_side_find_the_workspace_of_now_not_of_the_fork(tmp_path, monkeypatch, pours_side_by_side):
    """The workers pour in the parent's environment as of each list: here, another rig configuration."""
    first = _pour_all(tmp_path, "before", True, monkeypatch)  # forks the workers
    from pourcli.rig.config import ScaleCalibration, save_calibration
    from pourcli.rig.sim.scale import DEFAULT_SCALE_CLASS

    other = tmp_path / "other-rig.toml"
    save_calibration("sim", ScaleCalibration((0.0, 0.5), scale_class=DEFAULT_SCALE_CLASS), other)  # reads half
    monkeypatch.setenv("POUR_RIG_CONFIG", str(other))
    second = _pour_all(tmp_path, "after", True, monkeypatch)
    assert second[0].true_poured_g > 1.5 * first[0].true_poured_g  # poured twice as much to read the same


def test_ctrl_c_stops_a_list_side_by_side_and_keeps_the_pours_finished(pour_cli, workspace, monkeypatch,
                                                                     pours_side_by_side):
    """The parent stops: the pours in flight are dropped (none half-written), the finished ones kept."""
    import json
    import os
    import signal

    real = sessions.write_trial

    def write_trial(session, trial):
        path = real(session, trial)
        os.kill(os.getpid(), signal.SIGINT)
        return path

    monkeypatch.setattr(sessions, "write_trial", write_trial)
    got, out, err = pour_cli("eval", "--pours", "4", "--model", "M0", "--session", "e2", "--json")
    assert got == 130, err
    assert json.loads(out)["status"] == "interrupted"
    (trial,) = sessions.session_trials(workspace / "sessions" / "e2")
    assert trial.status == "ok"
    assert "Traceback" not in err
