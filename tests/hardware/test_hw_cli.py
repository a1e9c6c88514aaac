"""`pour ports` and `pour doctor` against emulated devices."""

from __future__ import annotations

import json

import pytest
import typer
from emulators.dynamixel import DynamixelEmulator
from emulators.scale import MtSicsEmulator
from typer.testing import CliRunner

from pourcli.cli.hardware import register
from pourcli.errors import BadInput
from pourcli.rig.hardware.ports import usb_latency_timer_ms

app = typer.Typer()
register(app)
runner = CliRunner()


def rig_toml(tmp_path, motor_port: str, scale_port: str, protocol: int = 2) -> str:
    path = tmp_path / "rig.toml"
    path.write_text(f'[motor]\nport = "{motor_port}"\nbaud = 1000000\nprotocol = {protocol}\n'
                    'sdk_latency_ms = 12.0\nretries = 4\n'
                    f'[scale]\nport = "{scale_port}"\nprotocol = "mt-sics"\n')
    return str(path)


@pytest.fixture
def devices():
    with DynamixelEmulator(protocol=2) as motor, MtSicsEmulator(lambda: 85.0, rate_hz=50) as scale:
        yield motor, scale


def test_ports_json_lists_ports():
    result = runner.invoke(app, ["ports", "--json"])
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert isinstance(doc["ports"], list)
    for p in doc["ports"]:
        assert {"device", "description", "vid_pid", "latency_timer_ms"} <= p.keys()


def test_usb_latency_timer_is_read_from_sysfs(tmp_path):
    (tmp_path / "ttyUSB0").mkdir()
    (tmp_path / "ttyUSB0" / "latency_timer").write_text("16\n")
    assert usb_latency_timer_ms("/dev/ttyUSB0", sysfs=tmp_path) == 16
    assert usb_latency_timer_ms("/dev/ttyACM0", sysfs=tmp_path) is None


def test_doctor_reports_motor_and_scale_facts(devices, tmp_path):
    motor, scale = devices
    result = runner.invoke(app, ["doctor", "--config", rig_toml(tmp_path, motor.port, scale.port), "--json",
                                 "--seconds", "0.4"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["ok"] is True
    assert doc["motor"]["model_number"] == 311 and doc["motor"]["firmware"] == 41 and doc["motor"]["baud"] == 1000000
    assert 0 < doc["motor"]["round_trip_ms_median"] < 20
    assert doc["scale"]["rate_hz"] == pytest.approx(50, rel=0.3)
    assert doc["scale"]["noise_g"] == pytest.approx(0.0, abs=0.01)
    assert doc["scale"]["identity"] == "B421337731"
    slow = [c for c in doc["checks"] if "slower than the 60 Hz loop" in c["message"]]
    assert slow and slow[0]["status"] == "warn" and slow[0]["fix"]
    assert doc["host"]["ticks"] >= 20 and doc["host"]["late_ticks"] >= 0  # the host's own pauses (issue 11)
    assert any(c["device"] == "host" for c in doc["checks"])
    assert not motor.torque_on  # the doctor never moves the rig


def test_doctor_says_what_to_fix_when_the_motor_is_silent(devices, tmp_path):
    motor, scale = devices
    motor.silent = True
    result = runner.invoke(app, ["doctor", "--config", rig_toml(tmp_path, motor.port, scale.port), "--seconds", "0.3"])
    assert result.exit_code == 1
    assert "FAIL" in result.stdout and "no valid reply" in result.stdout and "fix:" in result.stdout


def test_doctor_fails_on_a_latched_hardware_error(devices, tmp_path):
    motor, scale = devices
    motor.inject_hardware_error(0x04)  # overheating
    result = runner.invoke(app, ["doctor", "--config", rig_toml(tmp_path, motor.port, scale.port), "--json",
                                 "--seconds", "0.3"])
    assert result.exit_code == 1
    doc = json.loads(result.stdout)
    assert any(c["status"] == "fail" and "overheating" in c["message"] for c in doc["checks"])


def test_doctor_with_a_calibration_no_scale_has_checks_the_rig_and_says_so(devices, tmp_path):
    """A refused stored fit ended the doctor with exit 2 halfway, the motor check thrown away."""
    motor, scale = devices
    config = rig_toml(tmp_path, motor.port, scale.port)
    with open(config, "a") as f:
        f.write("[calibration.hardware]\ncoefficients = [0, 1, 0.001]\n")
    result = runner.invoke(app, ["doctor", "--config", config, "--json", "--seconds", "0.3"])
    assert result.exit_code == 1, result.output
    doc = json.loads(result.stdout)
    assert doc["motor"]["model_number"] == 311 and doc["scale"]["samples"] > 0  # both still checked
    refused = [c for c in doc["checks"] if c["device"] == "scale" and c["status"] == "fail"]
    assert refused and "no scale's" in refused[0]["message"] and "pour calibrate" in refused[0]["fix"]


def test_doctor_with_a_missing_config_is_bad_input(tmp_path, monkeypatch):
    """`pourcli.cli.main` turns BadInput into one line on stderr and exit code 2."""
    result = runner.invoke(app, ["doctor", "--config", str(tmp_path / "nope.toml")])
    assert isinstance(result.exception, BadInput) and "does not exist" in str(result.exception)
    monkeypatch.setenv("POUR_RIG_CONFIG", str(tmp_path / "absent.toml"))
    result = runner.invoke(app, ["doctor"])
    assert isinstance(result.exception, BadInput) and "no rig configuration" in str(result.exception)


def test_doctor_fails_a_scale_too_slow_to_pour_with(tmp_path):
    """1.6 samples/s passed as a warning, and every pour then faulted on the gap between two samples
    ("the scale stopped sending: no sample for 0.51 s")."""
    with DynamixelEmulator(protocol=2) as motor, MtSicsEmulator(lambda: 85.0, rate_hz=1.5) as scale:
        result = runner.invoke(app, ["doctor", "--config", rig_toml(tmp_path, motor.port, scale.port), "--json",
                                     "--seconds", "1.5"])
    assert result.exit_code == 1, result.output
    doc = json.loads(result.stdout)
    slow = [c for c in doc["checks"] if c["device"] == "scale" and c["status"] == "fail"]
    assert slow and "too slow to pour with" in slow[0]["message"] and "2.5/s" in slow[0]["fix"]


def test_doctor_without_devices_shows_what_to_write_and_where(tmp_path):
    """It pointed to `pour doctor --help`, which says nothing of [motor] or [scale]."""
    path = tmp_path / "rig.toml"
    path.write_text("[loop]\noverrun_ms = 100\n")
    result = runner.invoke(app, ["doctor", "--config", str(path), "--json"])
    assert result.exit_code == 1
    doc = json.loads(result.stdout)
    (check,) = doc["checks"]
    assert check["status"] == "fail" and f"write them into {path}" in check["fix"]
    # said as every failure is: "error" and "exit_code" in the document (and one line on stderr, by main)
    assert doc["exit_code"] == 1 and doc["error"] == f"1 check(s) failed: config: {check['message']}"
    assert '[motor] port = "/dev/ttyUSB0"' in check["fix"] and "--help" not in check["fix"]


def test_doctor_passes_a_slow_scale_that_a_pour_can_use(tmp_path):
    """3 samples/s is within stale_s (0.5 s); counted over a 0.9 s window it read as 2.2/s, under the bar."""
    with DynamixelEmulator(protocol=2) as motor, MtSicsEmulator(lambda: 85.0, rate_hz=3.0) as scale:
        result = runner.invoke(app, ["doctor", "--config", rig_toml(tmp_path, motor.port, scale.port), "--json",
                                     "--seconds", "0.9"])
    doc = json.loads(result.stdout)
    assert not [c for c in doc["checks"] if "too slow to pour with" in c["message"]], doc["checks"]
    assert doc["scale"]["rate_hz"] == pytest.approx(3.0, rel=0.2)  # between its samples, not the window's edges
