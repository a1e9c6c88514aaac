"""A simulated scale's calibration belongs to the scale class it was fitted on.

`pour calibrate --scale CLASS` stores the class with `[calibration.sim]`; a pour on another class
reads that scale uncalibrated and says so once. A file from before the class was stored means
the default class.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pourcli import calibration as cal
from pourcli.containers import load_library
from pourcli.rig.config import RigConfigError, ScaleCalibration, load_rig_config, save_calibration
from pourcli.rig.factory import RigSettings, calibration_note, make_rig, uncalibrated_note
from pourcli.rig.sim import SimRig
from pourcli.rig.sim.scale import DEFAULT_SCALE_CLASS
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
    assert config.calibration["sim"].scale_class == DEFAULT_SCALE_CLASS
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
    assert 'scale = "load-cell"' in path.read_text().split("[calibration.sim]")[1]
    config = load_rig_config(path)
    assert config.calibration_for("sim").coefficients == FIT  # [sim] scale = load-cell
    assert config.calibration_for("sim", "lab-balance") == ScaleCalibration()
    assert cal.load_calibration("sim", path, "load-cell") is not None
    assert cal.load_calibration("sim", path, "lab-balance") is None
    assert calibration_note(RigSettings(config=str(path), scale="load-cell")) == ""
    assert "lab-balance" in calibration_note(RigSettings(config=str(path), scale="lab-balance"))
    assert calibration_note(RigSettings("hardware", str(path))) == ""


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
])
def test_a_bad_class_in_a_calibration_is_bad_input(tmp_path, text, words):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(RigConfigError, match=words):
        load_rig_config(path)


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
    assert load_rig_config().calibration["sim"].scale_class == "load-cell"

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
