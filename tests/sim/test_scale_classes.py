"""Choosing the simulated scale's class: the rig configuration, `--scale`, the trial attribute, bad input."""

from __future__ import annotations

import json
import math

import pytest

from pourcli import sessions
from pourcli.containers import load_library
from pourcli.errors import BadInput
from pourcli.rig.config import RigConfigError, load_rig_config, resolve_scale_class
from pourcli.rig.sim import SimRig
from pourcli.rig.sim.scale import SCALE_CLASSES, UnknownScaleClass
from pourcli.task import PourTask


def task() -> PourTask:
    lib = load_library()
    return PourTask(lib.container("red-cup"), lib.material("water"), 400.0, math.nan)


# -- the rig ------------------------------------------------------------------------------------


def test_sim_rig_takes_a_class_by_name_and_the_default_is_the_ft_sensor():
    assert SimRig(task()).scale_class == "ft-sensor"
    rig = SimRig(task(), scale="lab-balance")
    assert rig.scale_class == "lab-balance"
    with rig:
        rig.clock.sleep_until(2.0)
        reading = rig.read()
    assert 30 <= len(reading.weight_g) <= 40  # ~20 samples/s, minus the ones still on the wire
    assert reading.weight_stable is not None and reading.weight_stable.all()  # a still, empty scale
    assert reading.weight_t_s[-1] <= reading.t_s


def test_sim_rig_refuses_an_unknown_class():
    with pytest.raises(UnknownScaleClass, match="unknown scale class 'kitchen'"):
        SimRig(task(), scale="kitchen")


@pytest.mark.parametrize("name", list(SCALE_CLASSES))
def test_every_class_weighs_a_placed_mass(name):
    rig = SimRig(task(), scale=name)
    with rig:
        rig.clock.sleep_until(2.0)
        before = rig.read().weight_g[-3:].mean()
        rig.place_on_scale(100.0)
        rig.clock.sleep_until(4.0)
        after = rig.read().weight_g[-3:].mean()
    assert after - before == pytest.approx(100.0 * SCALE_CLASSES[name].gain, abs=2.0)


# -- the rig configuration ------------------------------------------------------------------


def test_the_sim_section_names_the_scale_class(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('[sim]\nscale = "load-cell"\n')
    assert load_rig_config(path).sim.scale == "load-cell"
    assert resolve_scale_class("sim", None, path) == "load-cell"
    assert resolve_scale_class("sim", "lab-balance", path) == "lab-balance"  # the flag wins
    assert load_rig_config(None).sim.scale == "ft-sensor"  # no file: the default


@pytest.mark.parametrize(("text", "words"), [
    ('[sim]\nscale = "kitchen"\n', "[sim] scale 'kitchen' is not a scale class (known: ft-sensor"),
    ("[sim]\nscale = 3\n", "[sim] scale has the wrong type"),
    ('[sim]\nscale_hz = 10\n', "unknown key(s) in [sim]: scale_hz"),
])
def test_a_bad_sim_section_is_one_clear_error(tmp_path, text, words):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(RigConfigError) as e:
        load_rig_config(path)
    assert words in str(e.value)


def test_resolving_the_class_on_hardware():
    assert resolve_scale_class("hardware", None) is None
    with pytest.raises(BadInput, match="--scale picks the simulated scale"):
        resolve_scale_class("hardware", "lab-balance")
    with pytest.raises(BadInput, match="unknown scale class 'x'"):
        resolve_scale_class("sim", "x")


# -- the commands ------------------------------------------------------------------------------


def test_run_writes_the_class_in_the_trial(pour_cli):
    code, out, _ = pour_cli("run", "--target", "100", "--seed", "1", "--policy", "pid", "--scale", "load-cell",
                            "--json")
    assert code == 0
    trial = sessions.read_trial(json.loads(out)["trial"])
    assert trial.extra["scale"] == "load-cell"
    assert len(trial.weight_raw_g) < 0.02 * len(trial.t_s) * 1000 / 60  # 10 samples/s, not 1000


def test_run_takes_the_class_from_the_rig_configuration(pour_cli, workspace):
    (workspace / "rig.toml").write_text('[sim]\nscale = "lab-balance"\n')
    code, out, _ = pour_cli("run", "--target", "100", "--seed", "1", "--policy", "pid", "--json")
    assert code == 0
    assert sessions.read_trial(json.loads(out)["trial"]).extra["scale"] == "lab-balance"
    code, out, _ = pour_cli("run", "--target", "100", "--seed", "1", "--policy", "pid", "--scale", "ft-sensor",
                            "--json")
    assert sessions.read_trial(json.loads(out)["trial"]).extra["scale"] == "ft-sensor"


def test_eval_pours_on_the_class_and_says_so(pour_cli):
    code, out, _ = pour_cli("eval", "--policy", "pid", "--pours", "2", "--scale", "lab-balance", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["scale"] == "lab-balance"
    folder = sessions.resolve_session(doc["session"])
    assert {sessions.read_trial(p).extra["scale"] for p in sessions.list_trials(folder)} == {"lab-balance"}


def test_record_synthetic_demos_on_the_class(pour_cli):
    code, out, _ = pour_cli("record", "--n", "1", "--seed", "1", "--scale", "load-cell-80", "--json")
    assert code == 0
    folder = sessions.resolve_session(json.loads(out)["session"])
    assert [sessions.read_trial(p).extra["scale"] for p in sessions.list_trials(folder)] == ["load-cell-80"]


@pytest.mark.parametrize("name", list(SCALE_CLASSES))
def test_calibrate_works_on_every_class(pour_cli, workspace, name):
    code, out, err = pour_cli("calibrate", "--mass", "100", "--mass", "250", "--mass", "450", "--scale", name,
                              "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["scale"] == name and doc["stored"] and doc[doc["chosen"]]["rms_g"] < 0.3


BAD = [
    (["run", "--target", "100", "--scale", "kitchen"], "unknown scale class 'kitchen'"),
    (["run", "--target", "100", "--scale", "lab-balance", "--rig", "hardware"], "--scale picks the simulated scale"),
    (["eval", "--pours", "1", "--scale", "kitchen"], "unknown scale class"),
    (["practice", "--n", "1", "--scale", "kitchen"], "unknown scale class"),
    (["gssp", "--n", "2", "--scale", "kitchen"], "unknown scale class"),
    (["record", "--n", "1", "--scale", "kitchen"], "unknown scale class"),
    (["record", "--n", "1", "--demonstrator", "hardware", "--scale", "load-cell"], "--scale picks the simulated"),
    (["calibrate", "--mass", "100", "--scale", "kitchen"], "unknown scale class"),
    (["calibrate", "--mass", "100", "--rig", "hardware", "--scale", "load-cell"], "--scale picks the simulated"),
]


@pytest.mark.parametrize(("args", "words"), BAD)
def test_a_bad_scale_is_one_line_exit_2_and_writes_nothing(pour_cli, workspace, args, words):
    code, out, err = pour_cli(*args)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in err
    assert not (workspace / "sessions").exists() or not any((workspace / "sessions").iterdir())
    assert not (workspace / "rig.toml").exists()  # calibrate stored nothing


def test_a_bad_class_in_the_rig_configuration_is_exit_2_before_anything_is_written(pour_cli, workspace):
    (workspace / "rig.toml").write_text('[sim]\nscale = "kitchen"\n')
    code, out, err = pour_cli("run", "--target", "100", "--policy", "pid")
    assert code == 2 and "[sim] scale 'kitchen' is not a scale class" in err and len(err.strip().splitlines()) == 1
    assert not (workspace / "sessions").exists() or not any((workspace / "sessions").iterdir())


@pytest.mark.parametrize("protocol", ["mt-sics", "stream"])
def test_a_hardware_trial_records_the_scale_protocol(protocol):
    from pourcli.rig.config import MotorConfig, RigConfig, ScaleConfig
    from pourcli.rig.hardware import HardwareRig

    rig = HardwareRig(RigConfig(motor=MotorConfig(port="/dev/null"), scale=ScaleConfig(port="/dev/null",
                                                                                       protocol=protocol)))
    assert rig.scale_class == protocol  # nothing is opened before connect()
