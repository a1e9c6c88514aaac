"""`HardwareRig` end to end: the real drivers against a motor emulator coupled to a scale emulator.

The scale's weight follows the motor's angle through the simulator's liquid model, so the pour
loop (`pourcli.control.pour`) closes a real feedback loop over two pseudo-terminals.
"""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest
from emulators.dynamixel import DynamixelEmulator
from emulators.rig import emulated_rig, write_config
from emulators.scale import NumberStreamEmulator
from emulators.world import PouringWorld

from pourcli import sessions
from pourcli.containers import load_library
from pourcli.control import LoopConfig, pour
from pourcli.policy.baselines import SwitchPolicy
from pourcli.rig.base import Rig
from pourcli.rig.hardware import HardwareRig
from pourcli.task import PourTask

INITIAL_ML = 400.0
LOOP = LoopConfig(overrun_s=0.5)  # as the emulated rig.toml's [loop] (emulators.rig.LOOP_TOML)


@pytest.fixture
def task():
    lib = load_library()
    return PourTask(lib.container("red-cup"), lib.material("water"), initial_g=INITIAL_ML, target_g=60.0)


@pytest.fixture(params=[2, 1], ids=["protocol2", "protocol1"])
def devices(request, task, tmp_path):
    with emulated_rig(request.param, task, tmp_path) as d:
        yield d


def test_hardware_rig_is_a_rig_with_signed_angle_and_stamped_samples(devices):
    config, motor, _, world = devices
    rig = HardwareRig(config)
    assert isinstance(rig, Rig) and rig.kind == "hardware"
    with rig:
        first = rig.read()
        assert first.angle_deg == pytest.approx(0.0, abs=0.1)
        rig.command_velocity(30.0)
        commanded = rig.clock.now()
        rig.clock.sleep_until(commanded + 0.12)  # under the 200 ms bus watchdog
        reading = rig.read()
        rig.stop()
        # toward pouring, whatever the mounting (the host may stall: compare with the time that passed)
        assert reading.angle_deg == pytest.approx(30.0 * (reading.t_s - commanded), abs=1.2)
        assert world.tilt_deg() == pytest.approx(reading.angle_deg, abs=0.5)
        assert len(reading.weight_g) >= 1  # a 50 Hz balance: ~6 in 0.12 s, fewer if the host stalls
        assert np.all((reading.weight_t_s > first.t_s) & (reading.weight_t_s <= reading.t_s))
        assert np.allclose(reading.weight_g, 85.0, atol=0.02)  # the empty receiving cup
        assert any("slower than the 60 Hz loop" in w for w in rig.warnings)  # a 50 Hz balance
    assert not motor.torque_on and motor.velocity_rpm == 0.0


def test_calibration_from_the_config_is_applied_to_a_stream_scale(task, tmp_path):
    with DynamixelEmulator(protocol=2) as motor:
        world = PouringWorld(motor, task.container, task.material, INITIAL_ML)
        with NumberStreamEmulator(world.scale_g, rate_hz=80, offset=1000, counts_per_g=400.0) as scale:
            cal = "[calibration.hardware]\ncoefficients = [-2.5, 0.0025]\n"
            config = write_config(tmp_path, motor, scale.port, "stream", calibration=cal)
            with HardwareRig(config) as rig:
                rig.clock.sleep_until(rig.clock.now() + 0.1)
                assert np.allclose(rig.read().weight_g, 85.0, atol=0.01)


def run_pour(config, task, on_tick=None):
    with HardwareRig(config) as rig:
        trial = pour(rig, SwitchPolicy("switch-fast", 20.0, -30.0), task, config=LOOP, on_tick=on_tick)
    return trial


def test_scale_vanishing_mid_pour_is_a_fault_and_ends_upright(devices, task):
    config, motor, scale, world = devices

    def unplug_scale(rec):
        if rec.i == 20:
            scale.vanish()

    trial = run_pour(config, task, on_tick=unplug_scale)
    assert trial.status == "fault"
    assert "scale port" in trial.status_reason and "vanished" in trial.status_reason
    assert "cable" in trial.status_reason  # the hint: what to check
    assert abs(world.tilt_deg()) < 1.5  # driven back upright: the motor still answered
    assert not motor.torque_on
    path = sessions.write_trial(sessions.resolve_session("hw", create=True), trial)
    assert sessions.read_trial(path).status == "fault"


def test_motor_hardware_error_mid_pour_is_a_fault_with_its_name(devices, task):
    config, motor, _, _ = devices

    def overload(rec):
        if rec.i == 20:
            motor.inject_hardware_error(0x20)

    trial = run_pour(config, task, on_tick=overload)
    assert trial.status == "fault" and "overload" in trial.status_reason
    assert not motor.torque_on


def test_motor_port_vanishing_mid_pour_is_a_fault(devices, task):
    config, motor, _, _ = devices

    def unplug_motor(rec):
        if rec.i == 20:
            motor.vanish()

    trial = run_pour(config, task, on_tick=unplug_motor)
    assert trial.status == "fault" and "motor port" in trial.status_reason
    assert len(trial.t_s) >= 20


def test_scale_going_silent_mid_pour_is_a_fault_and_ends_upright(devices, task):
    config, motor, scale, world = devices

    def mute_scale(rec):
        if rec.i == 20:
            scale.silent = True

    trial = run_pour(config, task, on_tick=mute_scale)
    assert trial.status == "fault" and "scale" in trial.status_reason
    assert abs(world.tilt_deg()) < 1.5 and not motor.torque_on
    path = sessions.write_trial(sessions.resolve_session("hw", create=True), trial)
    assert sessions.read_trial(path).status == "fault"


def test_a_missing_motor_reply_is_retried_and_the_pour_goes_on(devices, task):
    config, motor, _, world = devices

    def drop_one(rec):
        if rec.i == 20:
            motor.drop_replies = 1

    trial = run_pour(config, task, on_tick=drop_one)
    assert trial.status == "ok", trial.status_reason
    assert abs(world.tilt_deg()) < 1.5


def test_a_motor_that_stops_replying_mid_pour_is_a_fault_and_the_trial_is_kept(task, tmp_path):
    """Nothing can bring it upright then; the bus watchdog (Protocol 2.0) stops it where it is."""
    with emulated_rig(2, task, tmp_path) as (config, motor, _, world):
        def mute_motor(rec):
            if rec.i == 20:
                motor.silent = True

        trial = run_pour(config, task, on_tick=mute_motor)
        assert trial.status == "fault" and "no valid reply" in trial.status_reason
        assert len(trial.t_s) >= 20
        stopped = time.monotonic() + 2.0
        while motor.velocity_rpm != 0.0 and time.monotonic() < stopped:
            time.sleep(0.02)
        assert motor.velocity_rpm == 0.0  # the watchdog stopped the motor
        path = sessions.write_trial(sessions.resolve_session("hw", create=True), trial)
        assert sessions.read_trial(path).status_reason == trial.status_reason


@pytest.mark.parametrize(("sig", "words"), [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "SIGTERM")])
def test_a_signal_mid_pour_on_emulated_hardware_ends_upright(task, tmp_path, sig, words):
    with emulated_rig(2, task, tmp_path) as (config, motor, _, world):
        sent = []

        def send(rec):
            if rec.i == 30 and not sent:
                sent.append(sig)
                os.kill(os.getpid(), sig)

        trial = run_pour(config, task, on_tick=send)
        assert trial.status == "aborted" and words in trial.status_reason
        assert trial.angle_deg.max() > 5
        assert abs(world.tilt_deg()) < 1.5 and not motor.torque_on


def stalled_pour(protocol: int, task: PourTask, tmp_path, stall_s: float, return_stall_s: float = 0.0):
    """A pour on emulated hardware whose host stalls once mid-pour (the motor runs on at 20 deg/s),
    and, with `return_stall_s`, at every 4th tick of the return upright (the motor runs on at its
    return speed; on Protocol 2.0 a stall over 200 ms trips the bus watchdog, which stops it)."""
    with emulated_rig(protocol, task, tmp_path) as (config, motor, _, world):
        returning = []

        def stall(rec):
            if rec.i == 40 and rec.phase == "pour":
                time.sleep(stall_s)
            if rec.phase == "return":
                returning.append(rec)
                if return_stall_s and len(returning) % 4 == 1:
                    time.sleep(return_stall_s)

        with HardwareRig(config) as rig:
            # a drift bound with room for the pauses of a loaded test machine on top of the injected one
            cfg = LoopConfig(overrun_s=0.1, max_drift_deg=8.0, max_overruns=3)
            trial = pour(rig, SwitchPolicy("switch-fast", 20.0, -30.0), task, config=cfg, on_tick=stall)
        # upright, whatever happened (a stall may carry the return past upright: it comes back)
        assert abs(world.tilt_deg()) < 1.5 and not motor.torque_on
        return trial, returning


def test_one_late_tick_on_emulated_hardware_is_counted_not_a_fault(task, tmp_path):
    """Issue 11: a 150 ms host pause (3 deg of drift at 20 deg/s) used to fault the pour."""
    trial, _ = stalled_pour(1, task, tmp_path, stall_s=0.15)
    assert "overrun" not in trial.status_reason, trial.status_reason
    assert trial.extra["late_ticks"] >= 1 and trial.extra["late_max_drift_deg"] > 2.0
    assert sessions.read_trial(sessions.write_trial(tmp_path / "s", trial)).extra["late_ticks"] >= 1


def test_a_stall_that_lets_the_angle_drift_too_far_faults_on_emulated_hardware(task, tmp_path):
    trial, _ = stalled_pour(1, task, tmp_path, stall_s=0.6)  # 12 deg of uncontrolled tilt
    assert trial.status == "fault" and "drifted" in trial.status_reason
    assert abs(trial.angle_deg[-1]) < 1.5


@pytest.mark.parametrize("protocol", [1, 2])
def test_stalls_during_the_return_never_leave_the_container_tilted(task, tmp_path, protocol):
    """The loaded-host failure, made deterministic: after the drift fault the return's ticks stall.

    Each stall lets the motor run on 0.3 s at up to 60 deg/s (18 deg, past the 8 deg drift limit).
    The return used to fault on that drift and try again, three times at most; on Protocol 2.0 the
    stall also trips the bus watchdog, whose fault repeated on every try, so the return gave up at
    ~18 deg. Now late ticks are counted, and the next command re-arms the watchdog.
    """
    trial, returning = stalled_pour(protocol, task, tmp_path, stall_s=0.6, return_stall_s=0.3)
    assert trial.status == "fault"
    assert trial.extra["late_ticks"] >= 2  # the pour's stall and at least one of the return's
    assert len(returning) >= 2
def check_full_pour(protocol: int, task: PourTask, tmp_path) -> None:
    with emulated_rig(protocol, task, tmp_path) as (config, motor, _, world):
        trial = run_pour(config, task)
        assert trial.status == "ok", trial.status_reason
        assert trial.rig == "hardware"
        poured_true = world.scale_g() - world.cup_g
        assert trial.poured_g == pytest.approx(poured_true, abs=1.0)  # the scale path measured what flowed
        assert trial.poured_g == pytest.approx(task.target_g, abs=40.0)  # switch-fast overshoots, but pours
        assert abs(world.tilt_deg()) < 1.5 and not motor.torque_on
        assert math.isfinite(trial.tick_late_p99_ms)


def test_full_pour_on_emulated_protocol2_hardware(task, tmp_path):
    check_full_pour(2, task, tmp_path)


@pytest.mark.slow
def test_full_pour_on_emulated_protocol1_hardware(task, tmp_path):
    check_full_pour(1, task, tmp_path)
