import math
import os

import h5py
import numpy as np
import pytest

from pourcli import sessions
from pourcli.sessions import SCHEMA, Trial, TrialError, read_trial, write_trial


def make_trial(kind="eval", n=10) -> Trial:
    t = np.arange(n) / 60
    return Trial(
        kind=kind, rig="sim", container="red-cup", H_mm=120.0, D_mm=90.0, material="water",
        density_g_per_ml=0.997, initial_g=300.0, target_g=150.0, poured_g=151.5, policy="switch-slow",
        model="", seed=3, started_at=sessions.now_iso(), duration_s=n / 60, status="ok", status_reason="",
        t_s=t, angle_deg=t * 10, weight_tick_g=t, weight_g=t, omega_model_deg_s=np.full(n, np.nan),
        omega_cmd_deg_s=np.ones(n), weight_raw_g=np.linspace(0, 1, 5 * n), weight_raw_t_s=np.linspace(0, 1, 5 * n),
        pour_ticks=n, settled=True,
    )


def test_roundtrip_keeps_every_attribute_and_dataset(tmp_path):
    trial = make_trial()
    path = write_trial(tmp_path, trial)
    assert path.name == "0001-eval.h5"
    back = read_trial(path)
    for name in ("kind", "rig", "container", "material", "policy", "status", "initial_g", "poured_g", "seed"):
        assert getattr(back, name) == getattr(trial, name)
    np.testing.assert_array_equal(back.angle_deg, trial.angle_deg)
    assert np.isnan(back.omega_model_deg_s).all()
    assert (back.pour_ticks, back.settled, back.extra) == (10, True, {})
    with h5py.File(path) as f:
        assert f.attrs["schema"] == SCHEMA
        assert f["weight_raw_g"].dtype == np.float64
        assert math.isnan(f.attrs["target_g"]) is False


def test_trials_are_numbered_and_never_overwritten(tmp_path):
    p1 = write_trial(tmp_path, make_trial("demo"))
    p2 = write_trial(tmp_path, make_trial("demo"))
    p3 = write_trial(tmp_path, make_trial("practice"))
    assert [p.name for p in (p1, p2, p3)] == ["0001-demo.h5", "0002-demo.h5", "0003-practice.h5"]
    assert sessions.list_trials(tmp_path) == [p1, p2, p3]


def test_unfinished_temporary_files_are_ignored(tmp_path):
    write_trial(tmp_path, make_trial())
    (tmp_path / ".tmp-123-456.h5").write_bytes(b"half a file")
    assert len(sessions.list_trials(tmp_path)) == 1
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp") and p != ".tmp-123-456.h5"]


def test_unreadable_trial_is_a_clear_error(tmp_path):
    bad = tmp_path / "0001-eval.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(TrialError, match="unreadable trial"):
        read_trial(bad)
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["schema"] = "something/else"
    with pytest.raises(TrialError, match="not a pourcli trial"):
        read_trial(tmp_path / "other.h5")


def test_resolve_session_by_name_or_path(workspace, tmp_path):
    created = sessions.resolve_session("demos-1", create=True)
    assert created == workspace / "sessions" / "demos-1"
    assert sessions.resolve_session("demos-1") == created
    assert sessions.resolve_session(str(created)) == created
    with pytest.raises(TrialError, match="no session"):
        sessions.resolve_session("missing")
    with pytest.raises(TrialError, match="invalid session name"):
        sessions.resolve_session("no spaces please", create=True)
    with pytest.raises(TrialError, match="no session folder"):
        sessions.resolve_session("./not/there")
    assert sessions.resolve_session(str(tmp_path / "by-path"), create=True) == tmp_path / "by-path"


def test_export_copies_every_trial(tmp_path):
    session = tmp_path / "s"
    write_trial(session, make_trial("demo"))
    write_trial(session, make_trial("practice"))
    out = tmp_path / "all.h5"
    assert sessions.export_session(session, out) == (2, [])  # (copied, left out as unreadable)
    with h5py.File(out) as f:
        assert set(f) == {"0001-demo", "0002-practice"}
        assert f["0002-practice"].attrs["kind"] == "practice"
        np.testing.assert_array_equal(f["0001-demo/angle_deg"][()], make_trial().angle_deg)
    with pytest.raises(TrialError, match="no trials"):
        sessions.export_session(tmp_path / "empty", out)
