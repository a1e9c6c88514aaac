"""The rig configuration file and the stored scale calibration."""

from __future__ import annotations

import numpy as np
import pytest

from pourcli.rig.config import (
    RigConfigError,
    ScaleCalibration,
    load_rig_config,
    save_calibration,
)

FULL = """
# the lab rig
[motor]
port = "/dev/ttyUSB0"
baud = 1000000
id = 3
protocol = 1
direction = -1
upright_deg = 12.5

[scale]
port = "/dev/ttyUSB1"
protocol = "stream"

[angle_source]
kind = "dynamixel"
"""


def test_full_config_parses(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(FULL)
    cfg = load_rig_config(path)
    assert cfg.motor.port == "/dev/ttyUSB0" and cfg.motor.protocol == 1 and cfg.motor.direction == -1
    assert cfg.motor.upright_deg == 12.5 and cfg.motor.id == 3
    assert cfg.scale.protocol == "stream" and cfg.scale.baud == 9600
    src = cfg.resolved_angle_source()  # blanks filled from [motor]
    assert (src.port, src.baud, src.id, src.protocol, src.direction) == ("/dev/ttyUSB0", 1000000, 3, 1, -1)
    assert cfg.calibration_for("hardware").coefficients == (0.0, 1.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[motor]\nport = 1\n", "wrong type"),
        ("[motor]\nbaud = 57600\n", "needs port"),
        ("[motor]\nport = 'x'\nprotocol = 3\n", "protocol must be 1 or 2"),
        ("[scale]\nport = 'x'\nprotocol = 'sbi'\n", "protocol must be one of"),
        ("[motor]\nport = 'x'\nspeed = 3\n", "unknown key"),
        ("[motr]\n", "unknown section"),
        ("[motor\n", "not valid TOML"),
        ("[calibration.hardware]\ncoefficients = []\n", "non-empty list"),
        ("[calibration.robot]\ncoefficients = [0, 1]\n", "rig kind"),
        ("[motor]\nport = ''\n", "port must name the device"),
        ("[scale]\nport = ' '\n", "port must name the device"),
        ("[motor]\nport = 'socket://rig:4000'\n", "the Dynamixel SDK opens a serial device, not a URL"),
        ("[motor]\nport = 'x'\n[angle_source]\nkind = 'dynamixel'\nport = 'rfc2217://h:1'\n",
         "a Dynamixel angle source is opened by the Dynamixel SDK, a serial device, not a URL"),
        # each device on its own port (the scale's commands went down the motor's bus)
        ("[motor]\nport = '/dev/ttyUSB0'\n[scale]\nport = '/dev/ttyUSB0'\n",
         "\\[motor\\] and \\[scale\\] name the same port \\(/dev/ttyUSB0\\)"),
        ("[motor]\nport = '/dev/ttyUSB0'\n[scale]\nport = '/dev/../dev/ttyUSB0'\n", "name the same port"),
        ("[motor]\nport = 'x'\n[scale]\nport = 'socket://b:1'\n[angle_source]\nkind = 'imu'\n"
         "port = 'SOCKET://b:1'\n", "\\[scale\\] and \\[angle_source\\] name the same port"),
        ("[motor]\nport = 'x'\n[scale]\nport = '/dev/ttyACM0'\n[angle_source]\nkind = 'dynamixel'\n"
         "port = '/dev/ttyACM0'\n", "\\[scale\\] and \\[angle_source\\] name the same port"),
        # limits past which the overrun fault is switched off
        ("[loop]\noverrun_ms = 1e308\n", "overrun_ms must be in \\(0, 1000\\]"),
        ("[loop]\nmax_drift_deg = -1\n", "max_drift_deg must be in \\(0, 30\\]"),
        ("[loop]\nmax_drift_deg = 1e9\n", "max_drift_deg must be in"),
    ],
)
def test_bad_config_is_one_clear_error(tmp_path, text, message):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(RigConfigError, match=message):
        load_rig_config(path)


def test_missing_file_given_explicitly_is_an_error_but_no_default_is_empty(tmp_path, monkeypatch):
    with pytest.raises(RigConfigError, match="does not exist"):
        load_rig_config(tmp_path / "nope.toml")
    monkeypatch.setenv("POUR_RIG_CONFIG", str(tmp_path / "absent.toml"))
    cfg = load_rig_config(None)
    assert cfg.motor is None and cfg.scale is None
    with pytest.raises(RigConfigError, match=r"no \[motor\] section"):
        cfg.require_motor()


def test_calibration_round_trips_and_keeps_the_rest_of_the_file(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(FULL)
    cal = ScaleCalibration(coefficients=(-200.5, 0.00238, 1e-9), fitted_at="2025-01-02T03:04:05+00:00")
    save_calibration("hardware", cal, path)
    save_calibration("sim", ScaleCalibration((0.1, 0.99)), path)
    save_calibration("hardware", cal, path)  # replacing, not appending a second table
    text = path.read_text()
    assert "# the lab rig" in text and text.count("[calibration.hardware]") == 1
    assert load_rig_config(path).calibration_for("hardware") == cal
    assert load_rig_config(path).calibration_for("sim").coefficients == (0.1, 0.99)
    assert load_rig_config(path).motor.id == 3


def test_calibration_is_a_polynomial_raw_to_grams():
    cal = ScaleCalibration((1.0, 2.0, 3.0))
    assert cal.apply(2.0) == pytest.approx(1 + 4 + 12)
    assert np.allclose(cal.apply(np.array([0.0, 1.0])), [1.0, 6.0])


def test_save_creates_the_default_file(tmp_path, monkeypatch):
    monkeypatch.setenv("POUR_RIG_CONFIG", str(tmp_path / "sub" / "rig.toml"))
    path = save_calibration("sim", ScaleCalibration((0.0, 1.01)))
    assert path.is_file() and load_rig_config().calibration_for("sim").coefficients == (0.0, 1.01)
    with pytest.raises(RigConfigError, match="unknown rig kind"):
        save_calibration("robot", ScaleCalibration())


def test_loop_section_sets_the_overrun_limit(tmp_path):
    from pourcli.rig.config import RigConfigError, load_rig_config

    path = tmp_path / "rig.toml"
    path.write_text("[loop]\noverrun_ms = 250\n")
    assert load_rig_config(path).loop.overrun_ms == 250
    path.write_text("[loop]\noverrun_ms = 0\n")
    with pytest.raises(RigConfigError, match="overrun_ms"):
        load_rig_config(path)
    assert load_rig_config(None).loop.overrun_ms == 100  # no file: the default
