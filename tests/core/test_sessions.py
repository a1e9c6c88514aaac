import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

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



def _damage_string_target(f):
    f.attrs["target_g"] = "150"


def _damage_weight_as_group(f):
    del f["weight_g"]
    f.create_group("weight_g")


def _damage_two_dimensional_angle(f):
    del f["angle_deg"]
    f["angle_deg"] = np.zeros((10, 2))


def _damage_short_angle(f):
    del f["angle_deg"]
    f["angle_deg"] = np.zeros(4)


def _damage_infinite_amount(f):
    f.attrs["poured_g"] = np.inf


def _damage_array_initial(f):
    f.attrs["initial_g"] = np.array([300.0, 1.0])


def _damage_text_angle(f):
    del f["angle_deg"]
    f["angle_deg"] = np.array([b"a"] * 10)


def _damage_raw_pair(f):
    del f["weight_raw_t_s"]
    f["weight_raw_t_s"] = np.zeros(3)


def _damage_bool_seed(f):
    f.attrs["seed"] = True


def _damage_list_extra(f):
    f.attrs["demonstrator"] = np.array([1, 2, 3])


@pytest.mark.parametrize("damage", [
    _damage_string_target, _damage_weight_as_group, _damage_two_dimensional_angle, _damage_short_angle,
    _damage_infinite_amount, _damage_array_initial, _damage_text_angle, _damage_raw_pair, _damage_bool_seed,
    _damage_list_extra,
])
def test_a_trial_off_the_schema_is_one_clear_error_for_the_reader_and_the_listing(tmp_path, damage):
    path = write_trial(tmp_path, make_trial())
    with h5py.File(path, "r+") as f:
        damage(f)
    for read in (read_trial, sessions.read_trial_summary):
        with pytest.raises(TrialError) as e:
            read(path)
        assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)
    trials, unreadable = sessions.readable_trials(tmp_path)
    assert (trials, [u.path for u in unreadable]) == ([], [path])


def test_a_trial_made_elsewhere_with_further_attributes_still_reads(tmp_path):
    path = write_trial(tmp_path, make_trial())
    with h5py.File(path, "r+") as f:
        f.attrs["demonstrator"] = "ana"
        f.attrs["plan_index"] = np.int64(4)
        f.attrs["tare_g"] = np.nan
    back = read_trial(path)
    assert back.extra == {"demonstrator": "ana", "plan_index": 4} and math.isnan(back.tare_g)
    assert sessions.read_trial_summary(path).extra["plan_index"] == 4


def test_a_truth_of_the_wrong_length_is_named_as_the_file_names_it(tmp_path):
    trial = make_trial()
    trial.true_poured_tick_g = np.zeros(len(trial.t_s))
    path = write_trial(tmp_path, trial)
    with h5py.File(path, "r+") as f:
        del f[sessions.TRUTH_DATASET]
        f[sessions.TRUTH_DATASET] = np.zeros(3)
    with pytest.raises(TrialError, match="'true_poured_g' has 3 values for 10 ticks"):
        read_trial(path)


def test_a_trial_whose_writer_has_no_bools_nor_ints_reads_as_ours(tmp_path):
    """MATLAB and C writers store flags as 0/1 and whole numbers as doubles."""
    path = write_trial(tmp_path, make_trial())
    with h5py.File(path, "r+") as f:
        f.attrs["settled"] = np.uint8(1)
        f.attrs["guard"] = np.int32(0)
        f.attrs["seed"] = 4.0
    back = read_trial(path)
    assert (back.settled, back.guard, back.seed) == (True, False, 4)
    assert type(back.seed) is int and type(back.settled) is bool
    with h5py.File(path, "r+") as f:
        f.attrs["seed"] = 4.5  # (not a whole number: still refused)
    with pytest.raises(TrialError, match="'seed' holds 4.5, not a valid whole number"):
        read_trial(path)


@pytest.mark.parametrize(("name", "value", "words"), [
    ("kind", "tutorial", "unknown trial kind 'tutorial' (known: demo, practice, eval, calibration)"),
    ("rig", "robot", "unknown rig 'robot' (known: sim, hardware)"),
    ("H_mm", -5.0, "'H_mm' holds -5.0, not a container's size in mm"),
    ("D_mm", float("nan"), "'D_mm' holds nan, not a container's size in mm"),
])
def test_a_trial_outside_the_documented_values_is_refused_in_one_line(tmp_path, name, value, words):
    """The layout's enumerations and sizes were read as given: a negative height reached training."""
    path = write_trial(tmp_path, make_trial())
    with h5py.File(path, "r+") as f:
        f.attrs[name] = value
    for reader in (read_trial, sessions.read_trial_summary):
        with pytest.raises(TrialError, match=re.escape(words)):
            reader(path)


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
    with pytest.raises(TrialError, match="outside the workspace"):  # issue 11.7: asked for plainly only
        sessions.resolve_session(str(tmp_path / "by-path"), create=True)


@pytest.mark.parametrize("name", ["../../etc", "", "  ", "runs/../../x", "sessions/../x", "..", "x" * 300])
def test_session_names_stay_inside_the_workspace(workspace, name):
    """Issue 11.7: no `..`, no empty name, nothing that lands outside sessions/ (or in sessions/ itself)."""
    with pytest.raises(TrialError):
        sessions.resolve_session(name, create=True)
    assert not (workspace.parent / "etc").exists() and not (workspace / "x").exists()


def test_a_folder_outside_the_workspace_is_asked_for_plainly_and_listed(workspace, tmp_path, monkeypatch):
    outside = tmp_path / "elsewhere" / "lab-run"
    with pytest.raises(TrialError, match="outside the workspace"):
        sessions.resolve_session(str(outside), create=True)
    assert not outside.exists()
    monkeypatch.setenv(sessions.OUTSIDE_ENV, "1")
    assert sessions.resolve_session(str(outside), create=True) == outside
    with pytest.raises(TrialError, match="outside the workspace"):  # still never relative
        sessions.resolve_session("elsewhere/other", create=True)
    monkeypatch.delenv(sessions.OUTSIDE_ENV)
    assert outside in sessions.list_sessions() and sessions.is_outside(outside)
    assert sessions.resolve_session(str(outside), create=True) == outside  # once listed, it stays writable


@pytest.mark.parametrize("where", ["/", "workspace", "workspace/models", "workspace/models/M0", "parent",
                                   "workspace/twins/t1", "workspace/sessions/a/b"])
def test_a_folder_outside_the_workspace_never_holds_it_nor_lies_in_what_pour_keeps(workspace, monkeypatch, where):
    folder = {"/": Path("/"), "parent": workspace.parent, "workspace": workspace,
              "workspace/models": workspace / "models", "workspace/models/M0": workspace / "models" / "M0",
              "workspace/twins/t1": workspace / "twins" / "t1",
              "workspace/sessions/a/b": workspace / "sessions" / "a" / "b"}[where]
    monkeypatch.setenv(sessions.OUTSIDE_ENV, "1")
    with pytest.raises(TrialError, match="may not hold the workspace .* nor lie in its sessions, models, twins"):
        sessions.resolve_session(str(folder.resolve()), create=True)
    assert not [p for p in workspace.iterdir()] and sessions.outside_sessions_text() == []


def test_a_folder_of_its_own_below_the_workspace_may_hold_a_session(workspace, monkeypatch):
    """Without POUR_HOME the workspace is the current folder: ~/data/run1 from ~ is a fair place."""
    monkeypatch.setenv(sessions.OUTSIDE_ENV, "1")
    folder = workspace / "data" / "run1"
    assert sessions.resolve_session(str(folder), create=True) == folder and folder.is_dir()
    assert folder in sessions.list_sessions() and sessions.is_outside(folder)


def test_symbolic_links_in_sessions_are_written_through_only_to_a_folder_of_their_own(workspace, tmp_path):
    root = workspace / "sessions"
    write_trial(root / "runs", make_trial("eval"))
    (workspace / "models" / "M2").mkdir(parents=True)
    (tmp_path / "data-disk").mkdir()
    (workspace / "data" / "run1").mkdir(parents=True)
    refused = {"alias": "runs", "to-model": "../models/M2", "broken": "/nowhere"}
    for name, target in refused.items():
        (root / name).symlink_to(target)
        with pytest.raises(TrialError, match=f"session '{name}' is a (broken )?symbolic link"):
            sessions.resolve_session(name, create=True)
    assert not list((workspace / "models" / "M2").iterdir())
    # a session kept on another disk, or in a folder of its own below the workspace, is written through
    for name, target in {"on-disk": tmp_path / "data-disk", "below": workspace / "data" / "run1"}.items():
        (root / name).symlink_to(target)
        write_trial(sessions.resolve_session(name, create=True), make_trial("eval"))
        assert [p.name for p in sessions.list_trials(target)] == ["0001-eval.h5"]
    # the same trials are listed under one name; a folder pour keeps is no session
    assert [p.name for p in sessions.list_sessions()] == ["below", "on-disk", "runs"]
    assert sessions.resolve_session("alias") == root / "alias"  # reading through a link is harmless


def test_a_session_path_inside_sessions_is_the_session(workspace):
    folder = sessions.resolve_session(str(workspace / "sessions" / "by-path"), create=True)
    assert folder == workspace / "sessions" / "by-path" and folder.is_dir()


def test_a_session_naming_a_file_is_one_clear_error(workspace):
    (workspace / "sessions").mkdir()
    (workspace / "sessions" / "notes").write_text("x")
    with pytest.raises(TrialError, match="is a file"):
        sessions.resolve_session("notes", create=True)


def test_trial_numbers_go_past_9999(tmp_path):
    """Issue 11.3: 10000-eval.h5 is listed and in order, and the next write is 10001 (it used to spin)."""
    session = tmp_path / "s"
    session.mkdir()
    write_trial(session, make_trial("eval"))
    os.rename(session / "0001-eval.h5", session / "9999-eval.h5")
    assert write_trial(session, make_trial("eval")).name == "10000-eval.h5"
    assert write_trial(session, make_trial("eval")).name == "10001-eval.h5"
    assert [p.name for p in sessions.list_trials(session)] == ["9999-eval.h5", "10000-eval.h5", "10001-eval.h5"]
    assert read_trial(session / "10001-eval.h5").kind == "eval"
    assert not [p for p in session.iterdir() if p.name.startswith(".tmp")]


def test_a_trial_that_cannot_reach_its_session_is_kept_elsewhere(tmp_path, monkeypatch):
    """Issue 11.2: if the final write fails, the trial is written somewhere safe, and the error says where."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    session = tmp_path / "s"
    session.write_text("not a folder any more")  # the session went away under the pour
    with pytest.raises(sessions.TrialRescued, match="kept in") as e:
        write_trial(session, make_trial("eval"))
    kept = tmp_path / "state" / "pourcli" / "rescued" / "s" / "0001-eval.h5"
    assert str(kept) in str(e.value)
    assert read_trial(kept).kind == "eval"


def test_a_disk_that_fills_while_a_trial_is_written_fails_cleanly(tmp_path):
    """HDF5 writing onto a full disk raised from its destructors and crashed the process (SIGSEGV).

    The file-size limit stands in for the full disk: a write past it fails as ENOSPC would. (It
    limits the rescue folder too, so the error is the rescue's: the rescue is tested above.)"""
    script = textwrap.dedent(f"""
        import resource, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from pathlib import Path
        from test_sessions import make_trial
        from pourcli import sessions
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # (else the write past the limit kills the process)
        trial = make_trial("eval", n=600)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        try:
            sessions.write_trial(Path(sys.argv[1]), trial)
        except OSError as e:
            print("failed cleanly:", e.strerror)
    """)
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "s")], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 0, done.stderr[-500:]
    assert "failed cleanly: File too large" in done.stdout and "Traceback" not in done.stderr
    assert not list((tmp_path / "s").iterdir())  # no half-written file left behind


def test_an_unwritable_session_is_found_before_anything_moves(workspace):
    (workspace / "sessions").write_text("")  # a workspace that cannot hold sessions (works as root too)
    with pytest.raises(sessions.SessionNotWritable, match="cannot write"):
        sessions.resolve_session("runs", create=True)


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
        sessions.export_session(tmp_path / "empty", tmp_path / "other.h5")


@pytest.mark.parametrize("in_memory_up_to", [sessions.EXPORT_IN_MEMORY_BYTES, 0])
def test_a_large_export_is_written_by_hdf5_itself_and_reads_the_same(tmp_path, monkeypatch, in_memory_up_to):
    """An export is held in memory only while small (twice, at the end): 10,000 demos are ~0.8 GB."""
    monkeypatch.setattr(sessions, "EXPORT_IN_MEMORY_BYTES", in_memory_up_to)
    session = tmp_path / "s"
    for kind in ("demo", "practice"):
        write_trial(session, make_trial(kind))
    out = tmp_path / "all.h5"
    assert sessions.export_session(session, out) == (2, [])
    with h5py.File(out) as f:
        np.testing.assert_array_equal(f["0001-demo/angle_deg"][()], make_trial().angle_deg)


def test_an_export_that_cannot_fit_on_the_disk_says_so_before_writing(tmp_path, monkeypatch):
    session = tmp_path / "s"
    write_trial(session, make_trial("demo"))
    monkeypatch.setattr(sessions.shutil, "disk_usage", lambda path: SimpleNamespace(total=10**9, free=100))
    with pytest.raises(sessions.OperationFailed, match=r"cannot write the export .*all.h5: No space left on device "
                                                      r"\(it needs about 0 MB\)"):
        sessions.export_session(session, tmp_path / "all.h5")
    assert not list(tmp_path.glob("*all.h5*"))


def test_a_trial_that_goes_bad_during_an_export_is_named_as_the_read_that_failed(tmp_path, monkeypatch):
    session = tmp_path / "s"
    write_trial(session, make_trial("demo"))
    read = sessions.read_trial
    monkeypatch.setattr(sessions, "read_trial", lambda path: (read(path), path.write_bytes(b"gone bad"))[0])
    with pytest.raises(sessions.OperationFailed, match=r"cannot read the trial .*0001-demo.h5 to export it"):
        sessions.export_session(session, tmp_path / "all.h5")
    assert not (tmp_path / "all.h5").exists()


def test_export_never_overwrites_without_force_and_never_writes_into_a_session(tmp_path):
    """Issue 11.1: an existing OUT (worst: a trial of the session) is refused; --force replaces atomically."""
    session = tmp_path / "s"
    first = write_trial(session, make_trial("demo"))
    before = first.read_bytes()
    with pytest.raises(TrialError, match="inside a session folder"):
        sessions.export_session(session, first, force=True)
    with pytest.raises(TrialError, match="inside a session folder"):
        sessions.export_session(session, session / "new.h5")
    assert first.read_bytes() == before and read_trial(first).kind == "demo"
    out = tmp_path / "all.h5"
    out.write_text("precious")
    with pytest.raises(TrialError, match="--force"):
        sessions.export_session(session, out)
    assert out.read_text() == "precious"
    assert sessions.export_session(session, out, force=True) == (1, [])
    with h5py.File(out) as f:
        assert set(f) == {"0001-demo"}
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left
    for bad in (tmp_path / "nowhere" / "x.h5", Path(""), tmp_path):
        with pytest.raises(TrialError):
            sessions.export_session(session, bad)


def test_a_pipe_named_like_a_trial_is_unreadable_not_a_hang(tmp_path):
    """`pour sessions`, train, export and twin fit blocked for good opening it."""
    write_trial(tmp_path, make_trial())
    os.mkfifo(tmp_path / "0002-eval.h5")
    for read in (read_trial, sessions.read_trial_summary):
        with pytest.raises(TrialError, match="not a regular file"):
            read(tmp_path / "0002-eval.h5")
    trials, unreadable = sessions.readable_trials(tmp_path)
    assert len(trials) == 1 and [u.path.name for u in unreadable] == ["0002-eval.h5"]


def test_pour_home_with_a_tilde_or_relative_is_one_absolute_folder(tmp_path, monkeypatch):
    """A quoted "~" (an .env or unit file) made a folder named "~" under the current one."""
    from pourcli import workspace

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("POUR_HOME", "~/lab")
    assert workspace.home() == tmp_path / "lab"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("POUR_HOME", "rel")
    assert workspace.home() == tmp_path / "rel" and workspace.home().is_absolute()
