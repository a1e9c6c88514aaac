"""A simulated scale's calibration belongs to the scale class it was fitted on.

`pour calibrate --scale CLASS` stores it as `[calibration.sim.CLASS]`, beside the other classes'
tables; a pour on a class without one reads that scale uncalibrated and says so once. A file with
one `[calibration.sim]` (from before the per-class tables) is its `scale`'s, the default without one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pourcli import calibration as cal
from pourcli.containers import load_library
from pourcli.rig.config import (
    ImplausibleCalibration,
    RigConfigError,
    ScaleCalibration,
    load_rig_config,
    save_calibration,
)
from pourcli.rig.factory import RigSettings, calibration_note, make_rig, uncalibrated_note
from pourcli.rig.sim import SimRig
from pourcli.rig.sim.scale import DEFAULT_SCALE_CLASS, SCALE_CLASSES
from pourcli.task import PourTask

FIT = (0.5, 1.03, -2e-5)  # a made-up response, far from identity


def task() -> PourTask:
    lib = load_library()
    return PourTask(lib.container("red-cup"), lib.material("water"), 400.0, 100.0)


def test_a_sim_calibration_without_a_class_is_the_default_class(tmp_path):
    """Rig files written before the class was stored keep working, for the class they were made on."""
    path = tmp_path / "rig.toml"
    path.write_text("[calibration.sim]\ncoefficients = [0.5, 1.03, -2e-05]\n")
    config = load_rig_config(path)
    assert list(config.sim_calibrations) == [DEFAULT_SCALE_CLASS]
    assert config.calibration_for("sim", DEFAULT_SCALE_CLASS).coefficients == FIT
    assert config.calibration_for("sim").coefficients == FIT  # [sim] scale is the default too
    assert config.calibration_note("sim", DEFAULT_SCALE_CLASS) == ""
    assert config.calibration_for("sim", "load-cell") == ScaleCalibration()
    note = config.calibration_note("sim", "load-cell")
    assert DEFAULT_SCALE_CLASS in note and "load-cell" in note and "uncalibrated" in note


def test_the_class_is_stored_with_the_fit_and_picks_where_it_applies(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('[sim]\nscale = "load-cell"\n')
    save_calibration("sim", ScaleCalibration(FIT, scale_class="load-cell"), path)
    assert "[calibration.sim.load-cell]" in path.read_text()
    config = load_rig_config(path)
    assert config.calibration_for("sim").coefficients == FIT  # [sim] scale = load-cell
    assert config.calibration_for("sim", "lab-balance") == ScaleCalibration()
    assert cal.load_calibration("sim", path, "load-cell") is not None
    assert cal.load_calibration("sim", path, "lab-balance") is None
    assert calibration_note(RigSettings(config=str(path), scale="load-cell")) == ""
    assert "lab-balance" in calibration_note(RigSettings(config=str(path), scale="lab-balance"))
    assert calibration_note(RigSettings("hardware", str(path))) == ""


OTHER_FIT = (-1.0, 0.97)


def test_each_class_keeps_its_own_fit(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('# my rig\n[sim]\nscale = "lab-balance"\n')
    save_calibration("sim", ScaleCalibration(FIT, note="first", scale_class="load-cell"), path)
    save_calibration("sim", ScaleCalibration(OTHER_FIT, scale_class="lab-balance"), path)
    config = load_rig_config(path)
    assert config.calibration_for("sim", "load-cell").coefficients == FIT
    assert config.calibration_for("sim", "load-cell").note == "first"
    assert config.calibration_for("sim").coefficients == OTHER_FIT  # [sim] scale = lab-balance
    assert config.calibration_for("sim", "ft-sensor") == ScaleCalibration()
    assert "load-cell and lab-balance scale classes" not in config.calibration_note("sim", "ft-sensor")
    assert "lab-balance and load-cell scale classes" in config.calibration_note("sim", "ft-sensor")
    save_calibration("sim", ScaleCalibration(OTHER_FIT, scale_class="load-cell"), path)  # a class's refit
    text = path.read_text()
    assert text.startswith("# my rig") and text.count("[calibration.sim.load-cell]") == 1
    assert load_rig_config(path).calibration_for("sim", "load-cell").coefficients == OTHER_FIT


@pytest.mark.parametrize(("single_class", "new_class"), [("load-cell", "lab-balance"), ("load-cell", "load-cell")])
def test_a_single_sim_fit_of_before_becomes_its_classs_table(tmp_path, single_class, new_class):
    """The next calibration rewrites it as `[calibration.sim.CLASS]`: kept for another class, replaced for its own."""
    path = tmp_path / "rig.toml"
    path.write_text(f'[calibration.sim]\ncoefficients = [0.5, 1.03, -2e-05]\nnote = "old"\nscale = "{single_class}"\n'
                    '\n[calibration.hardware]\ncoefficients = [0.0, 2.0]\n')
    save_calibration("sim", ScaleCalibration(OTHER_FIT, scale_class=new_class), path)
    text = path.read_text()
    assert "[calibration.sim]" not in text and "scale =" not in text
    config = load_rig_config(path)
    assert config.calibration_for("sim", new_class).coefficients == OTHER_FIT
    if new_class != single_class:
        assert config.calibration_for("sim", single_class) == ScaleCalibration(FIT, note="old",
                                                                                scale_class=single_class)
    assert set(config.sim_calibrations) == {single_class, new_class}
    assert config.calibration_for("hardware").coefficients == (0.0, 2.0)


def test_a_class_table_beside_the_single_fit_of_before_wins_and_is_kept(tmp_path):
    """A hand-edited file with both: the class's table is the one read, and it stays the one stored."""
    path = tmp_path / "rig.toml"
    path.write_text('[calibration.sim]\ncoefficients = [0.0, 1.0]\nscale = "load-cell"\n\n'
                    "[calibration.sim.load-cell]\ncoefficients = [0.5, 1.03, -2e-05]\n")
    assert load_rig_config(path).calibration_for("sim", "load-cell").coefficients == FIT
    save_calibration("sim", ScaleCalibration(OTHER_FIT, scale_class="lab-balance"), path)
    config = load_rig_config(path)
    assert config.calibration_for("sim", "load-cell").coefficients == FIT
    assert config.calibration_for("sim", "lab-balance").coefficients == OTHER_FIT
    assert "[calibration.sim]" not in path.read_text()


def test_learning_from_a_scale_without_its_calibration_is_flagged(tmp_path):
    """Practice and GSSP say when the practices' outcomes are the raw reading of an uncalibrated scale."""
    path = tmp_path / "rig.toml"
    path.write_text("")
    assert "not calibrated" in uncalibrated_note(RigSettings(config=str(path)))  # nothing stored
    save_calibration("sim", ScaleCalibration(FIT, scale_class=DEFAULT_SCALE_CLASS), path)
    assert uncalibrated_note(RigSettings(config=str(path))) == ""
    assert "not calibrated" in uncalibrated_note(RigSettings(config=str(path), scale="load-cell"))
    assert uncalibrated_note(RigSettings("hardware", str(path))) == ""


@pytest.mark.parametrize(("text", "words"), [
    ('[calibration.sim]\ncoefficients = [0.0, 1.0]\nscale = "kitchen"\n', "'kitchen' is not a scale class"),
    ('[calibration.hardware]\ncoefficients = [0.0, 1.0]\nscale = "load-cell"\n', "only the simulated rig's"),
    ("[calibration.sim.kitchen]\ncoefficients = [0.0, 1.0]\n", "'kitchen' is not a scale class"),
    ("[calibration.sim.load-cell]\ncoefficients = []\n", "load-cell] coefficients must be a non-empty list"),
    ("[calibration.sim]\nnote = 1\n", "tables \\[calibration.sim.CLASS\\]"),
    # a gain that is not positive reads less for more load: a pour would never see its target
    ("[calibration.sim.ft-sensor]\ncoefficients = [0.0, -1.0]\n", "the gain, must be positive"),
    ("[calibration.sim.ft-sensor]\ncoefficients = [0.0, 0.0]\n", "the gain, must be positive"),
    ("[calibration.hardware]\ncoefficients = [5.0]\n", "the gain, must be positive"),
    # a gain as good as no reading would pour the whole source; a huge term overflows
    ("[calibration.sim.ft-sensor]\ncoefficients = [0.0, 1e-9]\n", "are no scale's \\(the gain must be"),
    ("[calibration.hardware]\ncoefficients = [0.0, 1.0, 1e308]\n", "no coefficient beyond 1e\\+06"),
    # higher terms that swamp the linear one over a pour's loads read nonsense (-117 L for a pour)
    ("[calibration.sim.ft-sensor]\ncoefficients = [0, 1, 1000]\n", "higher terms stay under 50%"),
    ("[calibration.sim.ft-sensor]\ncoefficients = [0, 1, 1e-300, 1e6]\n", "higher terms stay under 50%"),
    ("[calibration.sim.ft-sensor]\ncoefficients = [0, 1, -1e-3]\n", "must rise with the load"),
    ('[calibration.sim]\ncoefficients = [0.0, 1.0]\nscale = ["x"]\n', "scale \\['x'\\] is not a scale class"),
    # a polynomial of many terms overflows a float on the raw readings of a pour (it raised OverflowError)
    ("[calibration.sim.ft-sensor]\ncoefficients = [0.0, 1e-5" + ", 0.0" * 38 + ", 1e-300]\n", "are no scale's"),
])
def test_a_bad_class_in_a_calibration_is_bad_input(tmp_path, text, words):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(RigConfigError, match=words):
        config = load_rig_config(path)  # malformed tables: here; a fit that is no scale's: where it applies
        for rig_kind, scale_class in [("hardware", None)] + [("sim", c) for c in SCALE_CLASSES]:
            config.stored_calibration(rig_kind, scale_class)


def test_a_fit_that_is_no_scales_is_refused_only_where_it_applies_and_calibrating_replaces_it(
        tmp_path, pour_cli, workspace):
    path = workspace / "rig.toml"  # (the fixture's POUR_RIG_CONFIG)
    path.write_text("# my rig\n[calibration.sim.ft-sensor]\ncoefficients = [0, 1, 0.001]\n")
    config = load_rig_config(path)
    with pytest.raises(ImplausibleCalibration, match=r"\[calibration.sim.ft-sensor\] coefficients .* no scale's"):
        config.calibration_for("sim")
    assert config.calibration_for("sim", "lab-balance") == ScaleCalibration()  # other scales pour on
    code, _, err = pour_cli("run", "--target", "100", "--policy", "switch-slow")
    assert code == 2 and "calibrate again with `pour calibrate`" in err
    code, _, err = pour_cli("calibrate", "--mass", "100", "--mass", "200", "--json")
    assert code == 0, err
    assert "note: the stored calibration of the ft-sensor scale in" in err and "no scale's fit" in err
    assert path.read_text().startswith("# my rig\n")
    assert load_rig_config(path).calibration_for("sim").coefficients[1] == pytest.approx(1.0, abs=0.01)
    code, _, err = pour_cli("run", "--target", "100", "--policy", "switch-slow")
    assert code == 0, err


def readings(rig: SimRig, mass_g: float) -> np.ndarray:
    with rig:
        rig.place_on_scale(mass_g)
        rig.clock.sleep_until(1.0)
        return rig.read().weight_g


@pytest.mark.parametrize("scale", ["load-cell", "lab-balance"])
def test_the_rig_of_a_pour_applies_the_fit_only_to_its_class(tmp_path, scale):
    path = tmp_path / "rig.toml"
    save_calibration("sim", ScaleCalibration(FIT, scale_class="load-cell"), path)
    built = readings(make_rig(RigSettings(config=str(path), scale=scale), task(), seed=3), 200.0)
    raw = readings(SimRig(task(), seed=3, calibration=None, scale=scale), 200.0)
    expected = ScaleCalibration(FIT).apply(raw) if scale == "load-cell" else raw
    assert len(raw) and np.array_equal(built, expected)


def test_pour_run_on_another_class_says_so_once_and_reads_raw(pour_cli, workspace):
    code, out, err = pour_cli("calibrate", "--scale", "load-cell", "--mass", "100", "--mass", "250",
                              "--mass", "450", "--json")
    assert code == 0, err
    assert list(load_rig_config().sim_calibrations) == ["load-cell"]

    run = ("run", "--target", "100", "--policy", "switch-slow", "--seed", "1", "--json")
    code, out, err = pour_cli(*run, "--scale", "load-cell")
    assert code == 0, err
    assert "calibration" not in err and not any("calibration" in n for n in json.loads(out)["notes"])

    code, out, err = pour_cli(*run, "--scale", "lab-balance")
    assert code == 0, err
    assert err.count("fitted on the load-cell scale class") == 1 and "lab-balance" in err
    assert sum("calibration" in n for n in json.loads(out)["notes"]) == 1


def test_calibrating_another_class_starts_from_its_raw_reading(pour_cli, workspace):
    """The "before" residuals of a class are its own, not those of another class's fit."""
    args = ("calibrate", "--scale", "lab-balance", "--mass", "100", "--mass", "400", "--no-store", "--json")
    code, out, _ = pour_cli(*args)
    fresh = json.loads(out)["before"]
    assert pour_cli("calibrate", "--scale", "load-cell", "--mass", "100", "--mass", "400")[0] == 0
    code, out, err = pour_cli(*args)
    assert code == 0, err
    assert json.loads(out)["before"] == fresh
    assert math.isfinite(fresh["rms_g"])


def test_recording_demos_on_another_class_says_so_once(pour_cli, workspace):
    save_calibration("sim", ScaleCalibration(FIT, scale_class="load-cell"))
    code, out, err = pour_cli("record", "--n", "1", "--seed", "1", "--scale", "lab-balance", "--json")
    assert code == 0, err
    assert err.count("fitted on the load-cell scale class") == 1
    code, out, err = pour_cli("record", "--n", "1", "--seed", "1", "--scale", "load-cell", "--json")
    assert code == 0 and "calibration" not in err


def test_a_calibration_that_cannot_be_written_names_the_file_and_keeps_it(tmp_path, monkeypatch):
    from pourcli.rig.config import CalibrationNotStored

    path = tmp_path / "rig.toml"
    path.write_text("# my rig\n")

    def disk_full(self, data, *args, **kwargs):
        raise OSError(28, "No space left on device")  # (as a write onto a full disk: no file named)

    monkeypatch.setattr(Path, "write_text", disk_full)
    with pytest.raises(CalibrationNotStored, match=rf"cannot store the calibration in {path}: No space left") as e:
        save_calibration("sim", ScaleCalibration(FIT, scale_class="load-cell"), path)
    assert "the fit, to add by hand: [calibration.sim.load-cell] coefficients = [0.5, 1.03, -2e-05]" in str(e.value)
    monkeypatch.undo()
    assert path.read_text() == "# my rig\n" and not list(tmp_path.glob(".rig.toml.tmp*"))


def test_calibrations_stored_at_once_each_keep_their_table(tmp_path):
    """Four `pour calibrate --scale CLASS` at once: one of the tables was lost 1 time in 9."""
    import threading

    path = tmp_path / "rig.toml"
    for round_ in range(10):
        path.unlink(missing_ok=True)
        threads = [threading.Thread(target=save_calibration, args=("sim", ScaleCalibration(FIT, scale_class=c), path))
                   for c in SCALE_CLASSES]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert set(load_rig_config(path).sim_calibrations) == set(SCALE_CLASSES), round_
