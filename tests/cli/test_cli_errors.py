"""Issue 11: what a careless operator meets — one line (and with --json one document), nothing lost,
nothing written or moved before the input is known to be good."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from pourcli import sessions
from pourcli import workspace as workspace_paths
from pourcli.learn import registry
from pourcli.learn.card import ModelCard
from pourcli.learn.peephole import PouringNet
from pourcli.policy.lstm import N_FEATURES, Normalization

RUN = ("run", "--target", "100", "--policy", "switch-slow", "--seed", "1")


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def nothing_written(workspace: Path) -> bool:
    folder = workspace / "sessions"
    return not folder.exists() or not any(p for p in folder.iterdir() if not p.name.startswith("."))


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ((*RUN[:-1], "-1"), "--seed must be between 0"),
        ((*RUN[:-1], "99999999999999999999999"), "--seed must be between 0"),
        (("run", "--target", "1e-9", "--policy", "switch-slow"), "below what the scale resolves"),
        (("run", "--target", "100", "--session", "../../etc"), "may not climb"),
        (("run", "--target", "100", "--session", ""), "needs a name"),
        (("run", "--target", "100", "--session", "runs/../../x"), "may not climb"),
        (("run", "--target", "100", "--session", "/tmp/somewhere-else"), "outside the workspace"),
        (("run", "--target", "100", "--session", "x" * 300), "invalid session name"),
        (("eval", "--pours", "1", "--policy", "switch-slow", "--plot", "/nonexistent/x.png"), "does not exist"),
        (("eval", "--pours", "1", "--policy", "switch-slow", "--plot", "x.txt"), "must end in"),
        (("gssp", "--model", "M99", "--mode", "batch"), "no model 'M99'"),
        (("practice", "--seed", "-3"), "--seed must be between 0"),
        (("record", "--seed", "-3", "--n", "1"), "--seed must be between 0"),
        (("calibrate", "--mass", "100", "--model", "cubic"), "--model must be one of"),
        (("export", "nothing", ""), "give the file"),
        (("show", "nowhere.h5"), "no trial file nowhere.h5"),
        (("eval", "--pours", "2", "--twin", "nosuch"), "no twin 'nosuch'"),
        (("record", "--demonstrator", "hardware", "--scale", "lab-balance"), "with the hardware demonstrator the"),
        (("show", "."), "is a folder: show takes a trial file"),
        (("show", ""), "give the trial file to show"),
        (("show", "a\nb"), "no trial file a\\nb"),  # a name's newline is shown, not printed
        # a count past any real use is a typo, and planning it would fill the memory
        (("eval", "--pours", "99999999999", "--policy", "switch-slow"), "less than or equal to 1000"),
        (("practice", "--n", "1001"), "less than or equal to 1000"),
        (("run", "--target", "100", "--timeout", "1e300"), "less than or equal to 600"),  # (its trial grew 40 MB/s)
        (("gssp", "--n", "1001"), "--n must be between 2 and 1000"),
        (("gssp", "--eval-pours", "1001"), "--eval-pours must be between 0 and 1000"),
        (("record", "--n", "10001"), "--n must be between 1 and 10000"),
        (("record", "--n", "2", "--containers", ","), "--containers names no container"),
        (("calibrate", "--drift", "1e9"), "--drift takes 10 to 3600 seconds"),
        (("calibrate", "--drift", "60", "--drift-mass", "1e9"), "--drift-mass must be a positive number"),
        (("calibrate", "--mass", "1e9"), "beyond any scale"),
        (("calibrate", "--mass", "100", "--seed", "-1", "--no-store"), "--seed must be between 0"),
        (("calibrate", "--mass", "100", "--model", "quadratic"), "a quadratic fit needs at least two known masses"),
        (("calibrate", "--mass", "100", "--drift-mass", "200"), "--drift-mass is the load of --drift"),
        (("calibrate", "--mass", "100", "--settle-timeout", "0.0001"), "--settle-timeout must be at least 1 s"),
        (("eval", "--pours", "1", "--model", "M0,M0"), "--model names M0 twice"),
        # contradictions and empty values are refused, never silently resolved
        (("run", "--rig", "sim", "--rig", "hardware", "--target", "100"), "--rig is given twice ('sim' and"),
        (("record", "--n", "2", "--n=3"), "--n is given twice"),
        (("calibrate", "--mass", "100", "--no-store", "--store"), "--no-store and --store are both given"),
        (("eval", "--pours", "1", "--no-guard", "--guard"), "--no-guard and --guard are both given"),
        # an option's value is its value, never a flag of its own (as click reads it)
        (("eval", "--pours", "1", "--session", "--guard", "--no-guard"), "invalid session name '--guard'"),
        (("run", "--target", "100", "--policy", "pid", "--model", "T1"), "name two policies: give one"),
        (("eval", "--pours", "1", "--model", ","), "--model names no id"),
        (("eval", "--pours", "1", "--policy", "pid", "--materials", " "), "--materials names no id"),
        (("train", "demos", "--out", ""), "invalid model id ''"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(pour_cli, workspace, args, words):
    code, out, err = pour_cli(*args)
    assert code == 2, err
    assert words in one_line(err)
    assert out == ""
    assert nothing_written(workspace)  # no empty session folder left behind (issue 11.12)


def test_with_json_every_failure_is_one_json_document(pour_cli, workspace):
    """Issue 11.13: a script never parses an empty stdout."""
    for args, code in (((*RUN[:-1], "-1", "--json"), 2), (("export", "nothing", "x.h5", "--json"), 2),
                       (("run", "--target", "abc", "--json"), 2), (("run", "--target", "50", "--json=1"), 2)):
        got, out, err = pour_cli(*args)
        assert got == code, err
        doc = json.loads(out)
        assert doc["exit_code"] == code and doc["error"] and "Traceback" not in err
        assert not doc["error"].startswith(("pour:", "error:"))  # the message itself, no stderr prefix


def test_a_session_naming_a_file_and_pour_home_naming_a_file(pour_cli, workspace, tmp_path, monkeypatch):
    (workspace / "sessions").mkdir()
    (workspace / "sessions" / "notes").write_text("x")
    code, _, err = pour_cli(*RUN, "--session", "notes")
    assert code == 2 and "is a file" in one_line(err)
    not_a_folder = tmp_path / "pour-home-file"
    not_a_folder.write_text("")
    monkeypatch.setenv("POUR_HOME", str(not_a_folder))
    code, _, err = pour_cli(*RUN)
    assert code == 2 and "POUR_HOME" in one_line(err) and "not a folder" in err


def test_a_workspace_that_cannot_be_written_is_found_before_the_rig_moves(pour_cli, workspace):
    """Issue 11.2 and 11.6: no pour (no trial lost afterwards), one line that says where and why."""
    (workspace / "sessions").write_text("")  # works as root too, unlike a chmod
    for args in (RUN, ("record", "--n", "1", "--seed", "1"), ("eval", "--pours", "1", "--policy", "switch-slow"),
                 ("practice", "--n", "1", "--model", "M0", "--seed", "1")):
        code, _, err = pour_cli(*args)
        assert code == 2, (args, err)
        assert "cannot write" in one_line(err)


def test_a_read_only_current_directory_without_pour_home_is_one_line(pour_cli, tmp_path, monkeypatch):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    (cwd / "sessions").write_text("")  # as unwritable as a read-only folder, for root too
    monkeypatch.chdir(cwd)
    monkeypatch.delenv("POUR_HOME")
    code, _, err = pour_cli(*RUN)
    assert code == 2 and "cannot write" in one_line(err) and "set POUR_HOME" in err
    code, _, err = pour_cli("export", "runs", "out.h5")
    assert code == 2 and "no session" in one_line(err)


def test_training_checks_that_the_model_can_be_written_before_the_epochs(pour_cli, workspace, monkeypatch):
    folder = workspace / "sessions" / "demos"
    rng = np.random.default_rng(2)
    for _ in range(3):
        sessions.write_trial(folder, demo_trial(rng))
    (workspace / "models").write_text("")  # nowhere to put a model
    epochs_seen = []
    from pourcli.learn import train as train_mod

    real_fit = train_mod.fit
    monkeypatch.setattr(train_mod, "fit", lambda *a, **k: epochs_seen.append(1) or real_fit(*a, **k))
    code, _, err = pour_cli("train", "demos", "--epochs", "2")
    assert code == 2 and "models is a file, not a folder" in one_line(err)
    assert epochs_seen == []


def test_rig_config_naming_a_folder_is_refused_before_calibrate_measures(pour_cli, workspace, monkeypatch):
    folder = workspace / "rig-dir"
    folder.mkdir()
    monkeypatch.setenv("POUR_RIG_CONFIG", str(folder))
    code, _, err = pour_cli("calibrate", "--mass", "100")
    assert code == 2 and "not a file" in one_line(err)
    assert list(folder.iterdir()) == [] and not list(workspace.glob(".*tmp*"))


def test_record_on_hardware_refuses_a_missing_port_before_any_instruction(pour_cli, workspace):
    (workspace / "rig.toml").write_text('[motor]\nport = "/dev/pour-no-such-motor"\n\n'
                                        '[scale]\nport = "/dev/pour-no-such-scale"\n')
    code, _, err = pour_cli("record", "--demonstrator", "hardware", "--yes", "--n", "1", "--seed", "1")
    assert code == 2
    assert "/dev/pour-no-such-scale does not exist" in one_line(err)
    assert nothing_written(workspace)


def test_export_refuses_to_overwrite_a_trial_of_the_session(pour_cli, workspace):
    code, out, err = pour_cli(*RUN, "--json")
    assert code == 0, err
    trial = Path(json.loads(out)["trial"])
    before = trial.read_bytes()
    code, _, err = pour_cli("export", "runs", str(trial), "--force")
    assert code == 2 and "inside a session folder" in one_line(err)
    assert trial.read_bytes() == before
    out_file = workspace / "runs.h5"
    assert pour_cli("export", "runs", str(out_file))[0] == 0
    code, _, err = pour_cli("export", "runs", str(out_file))
    assert code == 2 and "--force" in one_line(err)
    assert pour_cli("export", "runs", str(out_file), "--force")[0] == 0
    code, out, err = pour_cli("sessions", "--json")
    assert code == 0 and json.loads(out)[0]["n_trials"] == 1


def test_the_keyboard_recorder_with_its_prompts_redirected_says_so(pour_cli, workspace, monkeypatch):
    """`pour record --demonstrator keyboard 2>log` left a blank terminal waiting for an Enter asked in the log."""
    import io

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stdin", Tty())
    code, _, err = pour_cli("record", "--demonstrator", "keyboard", "--n", "1")
    assert code == 2 and "stderr, where its prompts go, is not a tty" in one_line(err)
    assert nothing_written(workspace)


def test_view_without_a_terminal_says_so(pour_cli, workspace):
    """Issue 11.9: the full-screen app is never started without a terminal (it would never exit)."""
    assert pour_cli(*RUN)[0] == 0
    code, _, err = pour_cli("view", "runs")
    assert code == 2 and "needs a terminal" in one_line(err)


def test_an_outside_folder_is_written_only_when_asked_for_and_then_listed(pour_cli, workspace, tmp_path,
                                                                           monkeypatch):
    monkeypatch.delenv(sessions.OUTSIDE_ENV, raising=False)  # restored (unset) after the test
    monkeypatch.setenv(sessions.OUTSIDE_ENV, "")
    outside = tmp_path / "lab-share" / "run-1"
    code, _, err = pour_cli(*RUN, "--session", str(outside))
    assert code == 2 and "outside the workspace" in err and not outside.exists()
    code, _, err = pour_cli("--outside-workspace", *RUN, "--session", str(outside))
    assert code == 0, err
    assert len(sessions.list_trials(outside)) == 1
    code, out, _ = pour_cli("sessions", "--json")
    assert [(d["path"], d["outside"]) for d in json.loads(out)] == [(str(outside), True)]


# -- models ------------------------------------------------------------------------------------


@pytest.fixture()
def no_shipped(workspace: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(workspace_paths, "shipped_models_dir", lambda: workspace / "shipped")


def save_model(model_id: str, poison: float | None = None) -> Path:
    norm = Normalization(mean=(0.0,) * N_FEATURES, std=(1.0,) * N_FEATURES)
    card = ModelCard(id=model_id, normalization=norm, created_at="2025-01-01",
                     training_data=[{"session": "demos", "path": None, "trials": 3}])
    state = PouringNet(16, 0.5).state_dict()
    folder = registry.save_model(card, state)
    if poison is not None:  # written behind the registry's back, as a diverged run of an older version would
        state = {k: v.clone() for k, v in state.items()}
        first = next(iter(state))
        state[first].view(-1)[0] = poison
        torch.save(state, folder / registry.WEIGHTS)
    return folder


@pytest.mark.parametrize("poison", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_at_load_and_shown_broken(pour_cli, no_shipped, poison):
    """Issue 11.5: such a model used to load and hold the container still for 30 s."""
    save_model("NAN1", poison=poison)
    code, out, err = pour_cli("run", "--target", "100", "--model", "NAN1")
    assert code == 2 and "NaN or infinite" in one_line(err)
    assert out == ""
    code, out, _ = pour_cli("models", "--json")
    assert code == 0
    (entry,) = json.loads(out)["models"]
    assert "NaN or infinite" in entry["error"]
    code, out, _ = pour_cli("models")
    assert "broken" in out


def test_tampered_weights_are_refused_in_one_line_of_ours(pour_cli, no_shipped):
    """Issue 11.11: nothing of torch's advice (weights_only=False) reaches the operator."""
    folder = save_model("EVIL")

    class Payload:
        def __reduce__(self):
            return (print, ("this must never run",))

    torch.save({"W": Payload()}, folder / registry.WEIGHTS)
    code, out, err = pour_cli("run", "--target", "100", "--model", "EVIL")
    assert code == 2
    line = one_line(err)
    assert "refused" in line and "weights_only" not in err and "this must never run" not in out + err


def test_diverging_training_stops_and_saves_nothing(no_shipped, workspace):
    from pourcli.learn.train import TrainConfig, TrainingDiverged, train_model

    folder = workspace / "sessions" / "demos"
    rng = np.random.default_rng(0)
    for _ in range(4):
        sessions.write_trial(folder, demo_trial(rng))
    with pytest.raises(TrainingDiverged, match="diverged at epoch 1.*no model saved"):
        train_model([folder], model_id="D1", config=TrainConfig(epochs=5, lr=float("inf")))
    assert not (workspace / "models" / "D1").exists()


def test_the_same_session_twice_counts_its_trials_once(no_shipped, workspace):
    """Issue 11.8: `pour train good good` put the same trials in training and validation."""
    from pourcli.learn.train import TrainConfig, train_model

    folder = workspace / "sessions" / "good"
    rng = np.random.default_rng(1)
    for _ in range(5):
        sessions.write_trial(folder, demo_trial(rng))
    trained = train_model([folder, Path(str(folder)), folder / ".." / "good"], model_id="G1",
                          config=TrainConfig(epochs=1))
    assert trained.card.metrics["n_train"] + trained.card.metrics["n_val"] == 5
    (provenance,) = trained.card.training_data
    assert len(provenance["trials"]) == 5


def demo_trial(rng: np.random.Generator) -> sessions.Trial:
    """A short analytic demo: tilt, hold, return."""
    n_up, hold = 40, int(rng.integers(20, 60))
    angle = np.concatenate([np.linspace(0, 80, n_up), np.full(hold, 80.0), np.linspace(80, 0, n_up), np.zeros(20)])
    weight = np.cumsum(np.clip(angle - 40, 0, None)) / 20
    n = len(angle)
    return sessions.Trial(
        kind="demo", rig="sim", container="red-cup", H_mm=120.0, D_mm=80.0, material="water",
        density_g_per_ml=1.0, initial_g=400.0, target_g=float(weight[-1]) - 2, poured_g=float(weight[-1]),
        policy="human", model="", seed=0, started_at=sessions.now_iso(), duration_s=n / 60, status="ok",
        status_reason="", t_s=np.arange(n) / 60, angle_deg=angle, weight_tick_g=weight, weight_g=weight,
        omega_model_deg_s=np.full(n, np.nan), omega_cmd_deg_s=np.gradient(angle) * 60, weight_raw_g=weight,
        weight_raw_t_s=np.arange(n) / 60, extra={"pour_ticks": n - 20},
    )


def test_a_model_that_cannot_reach_the_workspace_after_training_is_kept_elsewhere(no_shipped, workspace,
                                                                                   tmp_path, monkeypatch):
    """Issue 11.2: the workspace failing during the epochs must not cost the trained model."""
    from pourcli.learn.registry import ModelRescued, load_model
    from pourcli.learn.train import TrainConfig, train_model

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    folder = workspace / "sessions" / "demos"
    rng = np.random.default_rng(3)
    for _ in range(3):
        sessions.write_trial(folder, demo_trial(rng))

    def models_folder_goes_away(report):
        if report.epoch == 1:
            (workspace / "models").rmdir()
            (workspace / "models").write_text("")

    with pytest.raises(ModelRescued, match="kept in") as e:
        train_model([folder], model_id="R1", config=TrainConfig(epochs=2), on_epoch=models_folder_goes_away)
    kept = tmp_path / "state" / "pourcli" / "rescued" / "models" / "R1"
    assert str(kept) in str(e.value) and (kept / registry.WEIGHTS).is_file()
    monkeypatch.setenv("POUR_HOME", str(kept.parent.parent))  # it is a whole model folder: it loads
    monkeypatch.setattr(workspace_paths, "models_dir", lambda: kept.parent)
    assert load_model("R1").card.epochs_run == 2


def test_a_full_disk_when_the_weights_are_written_rescues_the_model(no_shipped, workspace, tmp_path, monkeypatch):
    """torch.save onto a full disk raised a bare RuntimeError: a traceback, and the model was lost."""
    from pourcli.learn.registry import ModelRescued
    from pourcli.learn.train import TrainConfig, train_model

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    folder = workspace / "sessions" / "demos"
    rng = np.random.default_rng(3)
    for _ in range(3):
        sessions.write_trial(folder, demo_trial(rng))
    real, full = Path.write_bytes, []

    def disk_full_in_the_workspace(self, data):
        if full and self.is_relative_to(workspace):
            raise OSError(28, "No space left on device", str(self))
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", disk_full_in_the_workspace)
    with pytest.raises(ModelRescued, match=r"No space left on device\); it is kept in"):
        train_model([folder], model_id="R2", config=TrainConfig(epochs=2), on_epoch=lambda report: full.append(1))
    assert (tmp_path / "state" / "pourcli" / "rescued" / "models" / "R2" / registry.WEIGHTS).is_file()
    assert not (workspace / "models" / "R2").exists()


def test_no_dashboard_without_a_keyboard(monkeypatch):
    """`pour run </dev/null` in a terminal drew a dashboard nobody could quit, spinning a core."""
    import io

    from pourcli.cli import gssp as gssp_cli
    from pourcli.cli import output

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stdout", Tty())
    monkeypatch.setattr("sys.stdin", io.StringIO())  # not a terminal
    assert output.is_interactive() and not output.can_show_dashboard()
    assert not gssp_cli._watching(json=False, no_tui=False)
    monkeypatch.setattr("sys.stdin", Tty())
    monkeypatch.setattr("sys.stderr", io.StringIO())  # `2>log`: Textual would draw into the log
    assert not output.can_show_dashboard() and not gssp_cli._watching(json=False, no_tui=False)
    monkeypatch.setattr("sys.stderr", Tty())
    assert output.can_show_dashboard() and gssp_cli._watching(json=False, no_tui=False)


def test_a_plot_that_cannot_be_written_after_the_pours_keeps_the_table(pour_cli, workspace, monkeypatch):
    from pourcli import evaluate

    def disk_full(rows, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(evaluate, "plot", disk_full)
    args = ("eval", "--pours", "2", "--policy", "pid", "--plot", str(workspace / "x.png"))
    code, out, err = pour_cli(*args)
    assert code == 1 and "Errors of pouring" in out and "pid" in out
    assert "cannot write it (No space left on device); the table stands, trials in " in one_line(err)
    code, out, err = pour_cli(*args, "--json")
    doc = json.loads(out)
    assert code == 1 and doc["plot"] is None and "No space left on device" in doc["plot_error"]
    assert len(doc["results"]) == 1 and len(doc["results"][0]["pours"]) == 2


def test_files_where_folders_belong_and_unwritable_places_are_one_line(pour_cli, workspace):
    code, out, _ = pour_cli(*RUN, "--session", "s", "--json")
    assert code == 0
    (workspace / "afile").write_text("")
    for args, code_wanted, words in (
        (("export", "s", str(workspace / "afile" / "x.h5")), 2, "afile is a file, not a folder"),
        (("eval", "--pours", "1", "--policy", "pid", "--plot", str(workspace / "afile" / "x.png")), 2,
         "afile is a file, not a folder"),
    ):
        code, _, err = pour_cli(*args)
        assert code == code_wanted and words in one_line(err), err
    (workspace / "sessions" / "g" / "gssp-state.json").mkdir(parents=True)
    code, _, err = pour_cli("gssp", "--resume", "g")
    assert code == 2 and "gssp-state.json is not a file" in one_line(err)


def test_an_export_the_system_refuses_names_the_file_not_h5pys_temporary(pour_cli, workspace):
    pour_cli(*RUN, "--session", "s")
    code, _, err = pour_cli("export", "s", "/proc/pourcli-export.h5")
    line = one_line(err)
    assert code == 1 and "/proc/pourcli-export.h5" in line and ".tmp-" not in line and "o_flags" not in line


def test_a_calibration_written_in_a_form_pourcli_cannot_rewrite_is_refused_before_measuring(pour_cli, tmp_path):
    config = tmp_path / "rig.toml"
    for text in ("calibration.sim.ft-sensor.coefficients = [0.0, 1.0]\n",
                 "[calibration]\nsim = { ft-sensor = { coefficients = [0.0, 1.0] } }\n"):
        config.write_text(text)
        code, out, err = pour_cli("calibrate", "--mass", "100", "--config", str(config))
        assert code == 2 and "dotted keys or inline tables" in one_line(err) and "raw" not in err  # nothing measured
        assert config.read_text() == text


def test_a_calibration_stored_through_a_link_updates_the_file_it_names(pour_cli, tmp_path):
    real = tmp_path / "real.toml"
    real.write_text("[sim]\n")
    link = tmp_path / "link.toml"
    link.symlink_to(real)
    code, _, err = pour_cli("calibrate", "--mass", "100", "--mass", "300", "--config", str(link))
    assert code == 0, err
    assert link.is_symlink() and "[calibration.sim.ft-sensor]" in real.read_text()


def test_a_pipe_or_a_device_is_never_read_for_good_nor_replaced_by_a_file(pour_cli, workspace, tmp_path):
    """`calibrate --config /dev/null` and `export --force S /dev/null` replaced /dev/null with a file (as
    root); a pipe given as a configuration or a trial blocked the command for good."""
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    for args in (("run", "--target", "50", "--config", str(pipe)),
                 ("calibrate", "--mass", "100", "--config", str(pipe)), ("show", str(pipe))):
        code, _, err = pour_cli(*args)
        assert code == 2 and "is not a regular file" in one_line(err), args
    pour_cli(*RUN, "--session", "s")
    code, _, err = pour_cli("export", "s", str(pipe), "--force")
    assert code == 2 and "is not a regular file" in one_line(err)
    assert pipe.is_fifo()
    code, _, err = pour_cli("run", "--target", "50", "--policy", "pid", "--config", os.devnull)
    assert code == 0, err  # reading /dev/null is no configuration at all, as it always was


def test_an_export_never_lands_among_the_models_or_twins(pour_cli, workspace):
    pour_cli(*RUN, "--session", "s")
    (workspace / "models" / "M1").mkdir(parents=True)
    (workspace / "models" / "M1" / "weights.pt").write_bytes(b"weights")
    code, _, err = pour_cli("export", "s", str(workspace / "models" / "M1" / "weights.pt"), "--force")
    assert code == 2 and "inside the workspace's models/" in one_line(err)
    assert (workspace / "models" / "M1" / "weights.pt").read_bytes() == b"weights"


def test_a_closed_stdout_is_as_dev_null_and_never_lands_in_a_trial(workspace):
    """`pour run --json >&-` raised AttributeError: Python's stdout was None (and fd 1 free for a trial)."""
    import subprocess
    import sys

    for args in (["containers"], [*RUN, "--json", "--session", "closed"]):
        done = subprocess.run([sys.executable, "-m", "pourcli", *args], stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: os.close(1), timeout=120)
        assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-600:]
    trial = sessions.list_trials(workspace / "sessions" / "closed")[0]
    assert sessions.read_trial(trial).status == "ok"  # written whole, no JSON inside it


def test_a_folder_named_like_markup_is_printed_as_it_is_named(pour_cli, workspace, tmp_path, monkeypatch):
    monkeypatch.setenv(sessions.OUTSIDE_ENV, "1")
    folder = tmp_path / "[bold]y"
    code, out, err = pour_cli(*RUN, "--session", str(folder))
    assert code == 0 and f"trial: {folder}/0001-eval.h5" in out, err
    code, _, err = pour_cli(*RUN, "--session", str(tmp_path / "a\nb"))
    assert code == 2 and "may not have a line break" in one_line(err)
