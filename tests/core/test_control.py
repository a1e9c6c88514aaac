"""The pour loop on the simulated rig: phases, safety interlocks, every way a pour can end."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.control import NOT_UPRIGHT, LoopConfig, implausible_above_g, pour
from pourcli.policy.base import Observation
from pourcli.policy.baselines import make_baseline
from pourcli.rig.base import RigFault, WallClock
from pourcli.rig.config import ScaleCalibration
from pourcli.rig.sim import SimRig
from pourcli.sessions import read_trial, write_trial
from pourcli.signal import offline_filter
from pourcli.task import PourTask


def red_cup_task(initial_ml=400.0, target_ml=150.0) -> PourTask:
    lib = load_library()
    water = lib.material("water")
    return PourTask(lib.container("red-cup"), water, water.to_grams(initial_ml), water.to_grams(target_ml))


class ScriptedPolicy:
    """Tilts forward at a constant speed; `hook(i)` runs at every step (to inject failures)."""

    name = "scripted"
    model_id = ""

    def __init__(self, omega=20.0, hook=None):
        self.omega, self.hook, self.i = omega, hook, 0

    def reset(self, task):
        self.i = 0

    def step(self, obs: Observation) -> float:
        if self.hook is not None:
            self.hook(self.i, obs)
        self.i += 1
        return self.omega


def run(policy, task=None, config=None, rig=None, **kw):
    task = task or red_cup_task()
    rig = rig or SimRig(task, seed=1)
    with rig:
        rig.connect()
        trial = pour(rig, policy, task, config=config or LoopConfig(), **kw)
    return trial, rig


def test_switch_pour_ends_upright_settled_and_close_to_target():
    trial, rig = run(make_baseline("switch-slow"))
    assert trial.status == "ok", trial.status_reason
    assert trial.settled
    assert abs(rig.truth().angle_deg) < 1.5
    assert trial.angle_deg.max() > 20
    assert abs(trial.poured_g - 150 * 0.997) < 20
    # the scale's poured amount agrees with what really landed in the receiver
    assert abs(trial.poured_g - rig.truth().received_g) < 3.0
    assert 0 < trial.pour_ticks < trial.n_ticks


def test_trial_signal_path_is_the_training_one():
    trial, _ = run(make_baseline("switch-fast"))
    np.testing.assert_allclose(trial.weight_g, offline_filter(trial.weight_tick_g), atol=1e-9)
    assert len(trial.weight_raw_g) > 900 * trial.t_s[-1]  # the 1 kHz raw stream is kept
    assert np.all(np.diff(trial.weight_raw_t_s) > 0)
    np.testing.assert_allclose(np.diff(trial.t_s), 1 / 60, atol=1e-9)


def test_speed_and_angle_limits():
    cfg = LoopConfig(max_speed_deg_s=50.0, max_angle_deg=40.0, guard=False, timeout_s=3.0)
    trial, rig = run(ScriptedPolicy(omega=1000.0), config=cfg)
    assert np.nanmax(trial.omega_model_deg_s) == 1000.0
    assert trial.omega_cmd_deg_s.max() <= 50.0
    # Stops at the limit: the motor lag and the bus latency (angle read 2 ms late, command in effect
    # 2 ms late) add a little.
    assert trial.angle_deg.max() < 40.0 + 50.0 * (3 / 60 + 0.004)
    assert trial.status == "aborted" and trial.timed_out
    # the reason says why the pour ended, and that the container did come back (not "not back upright")
    assert trial.status_reason == "timeout: the pour had not ended after 3 s: turned back upright"
    assert abs(rig.truth().angle_deg) < 1.5


def test_never_tilts_back_past_upright():
    cfg = LoopConfig(timeout_s=2.0)
    trial, rig = run(ScriptedPolicy(omega=-40.0), config=cfg)
    assert np.all(trial.omega_cmd_deg_s <= 0)
    assert trial.angle_deg.min() > -1.0
    assert rig.truth().spilled_g == 0.0


def test_guard_turns_back_once_the_target_is_passed():
    trial, rig = run(ScriptedPolicy(omega=20.0))
    assert trial.status == "ok"
    tripped = trial.guard_tripped_s
    assert tripped > 0
    after = trial.t_s > tripped + 0.05
    pouring = after & ~np.isnan(trial.omega_model_deg_s)
    assert np.all(trial.omega_model_deg_s[pouring] == 20.0)  # what the model wanted is kept
    assert np.all(trial.omega_cmd_deg_s[pouring] < 0)  # what was sent turned back
    # Stopped from the latched -60 deg/s, the motor coasts ~1.5 deg (30 ms lag + bus latency) past upright.
    assert abs(rig.truth().angle_deg) < 2.0


def test_without_guard_the_same_policy_overpours():
    cfg = LoopConfig(guard=False, timeout_s=8.0)
    trial, _ = run(ScriptedPolicy(omega=20.0), config=cfg)
    assert trial.status == "aborted"
    assert trial.poured_g > 200


def fault_at(i_fault, exc):
    def hook(i, obs):
        if i == i_fault:
            raise exc
    return hook


@pytest.mark.parametrize(
    ("exc", "status", "words"),
    [
        (KeyboardInterrupt(), "aborted", "interrupted"),
        (RigFault("scale stopped sending", hint="check the cable"), "fault", "check the cable"),
        (ZeroDivisionError("bug in a policy"), "fault", "ZeroDivisionError"),
    ],
)
def test_any_failure_mid_pour_ends_upright_with_the_trial(tmp_path, exc, status, words):
    trial, rig = run(ScriptedPolicy(omega=25.0, hook=fault_at(90, exc)))
    assert trial.status == status
    assert words in trial.status_reason
    assert trial.angle_deg.max() > 20  # it was tilted when it failed
    assert abs(rig.truth().angle_deg) < 1.5  # and it is upright now
    # no settle phase, so no result: the last samples were of the return, not a stale "poured"
    assert math.isnan(trial.poured_g) and trial.true_poured_g > 0
    path = write_trial(tmp_path, trial)
    assert read_trial(path).status == status


class DeadMotor(SimRig):
    """The simulated rig whose motor stops answering after `after_reads` readings (its power cut)."""

    def __init__(self, task, after_reads: int, **kw):
        super().__init__(task, **kw)
        self.after_reads, self.reads = after_reads, 0

    def read(self):
        self.reads += 1
        if self.reads > self.after_reads:
            raise RigFault("no valid reply from the motor", hint="check the motor power")
        return super().read()


def test_a_container_left_tilted_is_said_so_with_its_last_angle(tmp_path):
    """A motor that stops answering mid-pour cannot be brought back: the trial said only that the
    motor did not reply, and the operator had no word that the bottle was still tilted and pouring."""
    task = red_cup_task()
    trial, rig = run(ScriptedPolicy(omega=25.0), task=task, rig=DeadMotor(task, after_reads=90, seed=1))
    assert trial.status == "fault" and "no valid reply from the motor" in trial.status_reason
    last = trial.angle_deg[-1]
    assert last > 20 and abs(rig.truth().angle_deg) > 20  # still tilted, and the record says where
    assert f"{NOT_UPRIGHT} (last read at {last:.1f} deg): bring it upright by hand" in trial.status_reason
    assert NOT_UPRIGHT in read_trial(write_trial(tmp_path, trial)).status_reason
    # a pour that ends upright never says so
    ok, _ = run(ScriptedPolicy(omega=25.0, hook=fault_at(90, RigFault("scale stopped sending"))))
    assert ok.status == "fault" and NOT_UPRIGHT not in ok.status_reason


def test_the_trial_says_which_calibration_its_raw_samples_are_read_through(tmp_path):
    """weight_raw_g is in the calibration's grams once one applies; nothing in the trial said which."""
    task = red_cup_task()
    fit = ScaleCalibration(coefficients=(-2.0, 1.01, 1e-6))
    calibrated, _ = run(ScriptedPolicy(omega=25.0), task=task, rig=SimRig(task, seed=2, calibration=fit))
    assert json.loads(calibrated.extra["calibration"]) == [-2.0, 1.01, 1e-6]
    bare, _ = run(ScriptedPolicy(omega=25.0), task=task)
    assert bare.extra["calibration"] == ""
    assert json.loads(read_trial(write_trial(tmp_path, calibrated)).extra["calibration"])[1] == 1.01


def test_more_poured_than_the_source_held_is_a_fault_not_a_good_pour():
    """A pinned load cell read 19,746 g from a 400 g bottle: the trial was ok, fit to train on."""
    task = red_cup_task()
    pinned = SimRig(task, seed=2, calibration=lambda raw: raw * 60.0)  # every reading far too high
    trial, _ = run(ScriptedPolicy(omega=25.0), task=task, rig=pinned)
    assert trial.poured_g > implausible_above_g(task.initial_g)
    assert trial.status == "fault" and "more than the" in trial.status_reason
    assert "pinned or miscalibrated scale" in trial.status_reason
    fine, _ = run(ScriptedPolicy(omega=25.0), task=task)
    assert fine.status == "ok" and fine.poured_g < implausible_above_g(task.initial_g)


class SilencedScale(SimRig):
    """The simulated rig whose scale stops sending after `after_reads` readings (a cable pulled)."""

    def __init__(self, task, after_reads: int, **kw):
        super().__init__(task, **kw)
        self.after_reads, self.reads = after_reads, 0

    def read(self):
        reading = super().read()
        self.reads += 1
        if self.reads > self.after_reads:
            return replace(reading, weight_t_s=reading.weight_t_s[:0], weight_g=reading.weight_g[:0])
        return reading


def test_a_scale_going_silent_mid_pour_is_a_fault_that_ends_upright(tmp_path):
    """It used to be held at its last value: the pour went on blind until the timeout."""
    task = red_cup_task()
    trial, rig = run(ScriptedPolicy(omega=25.0), task=task, rig=SilencedScale(task, after_reads=30, seed=1))
    assert trial.status == "fault" and "the scale sent nothing" in trial.status_reason
    assert trial.duration_s < 2.0
    assert abs(rig.truth().angle_deg) < 1.5
    assert read_trial(write_trial(tmp_path, trial)).status == "fault"


def test_sigterm_mid_pour_ends_upright():
    def hook(i, obs):
        if i == 80:
            os.kill(os.getpid(), signal.SIGTERM)

    trial, rig = run(ScriptedPolicy(omega=25.0, hook=hook))
    assert trial.status == "aborted" and "SIGTERM" in trial.status_reason
    assert abs(rig.truth().angle_deg) < 1.5


def test_a_stop_signal_ignored_by_the_process_stays_ignored_during_a_pour():
    """A pool worker ignores SIGTERM and SIGHUP (its parent decides); the pour used to re-arm them."""
    def hook(i, obs):
        if i == 80:
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGHUP)

    previous = {signum: signal.signal(signum, signal.SIG_IGN) for signum in (signal.SIGTERM, signal.SIGHUP)}
    try:
        trial, _ = run(ScriptedPolicy(omega=25.0, hook=hook))
        assert trial.status == "ok", trial.status_reason
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def test_abort_request_ends_upright():
    abort = threading.Event()

    def hook(i, obs):
        if i == 70:
            abort.set()

    trial, rig = run(ScriptedPolicy(omega=25.0, hook=hook), abort=abort)
    assert trial.status == "aborted" and "operator" in trial.status_reason
    assert abs(rig.truth().angle_deg) < 1.5


def test_overrun_on_a_real_time_rig_is_a_fault_and_ends_upright():
    task = red_cup_task()

    def hook(i, obs):
        if i == 30:
            time.sleep(0.25)

    rig = SimRig(task, seed=2)
    rig.clock = WallClock()  # the world runs on while the loop stalls, as on real hardware
    trial, rig = run(ScriptedPolicy(omega=30.0, hook=hook), task=task, rig=rig)
    assert trial.status == "fault" and "overrun" in trial.status_reason
    assert abs(rig.truth().angle_deg) < 1.5


def stalled_run(stalls: dict[int, float], omega: float):
    """A pour whose host stalls at the given ticks ({tick: seconds}) while the world runs on.

    The stall is the simulated world's clock jumping forward with the motor at its last velocity,
    exactly what a real rig does during a host pause, without depending on the host's own pauses.
    """
    task = red_cup_task()
    rig = SimRig(task, seed=2)

    def hook(i, obs):
        if i in stalls:
            rig.clock.sleep_until(rig.clock.now() + stalls[i])

    return run(ScriptedPolicy(omega=omega, hook=hook), task=task, rig=rig, config=LoopConfig(timeout_s=8.0))


def test_one_late_tick_is_counted_not_a_fault():
    """Issue 11: a host pause of 150 ms at 10 deg/s drifts 1.3 deg: the pour rides it out and says so."""
    trial, rig = stalled_run({30: 0.15}, omega=10.0)
    assert "overrun" not in trial.status_reason
    assert trial.extra["late_ticks"] == 1
    assert 1.0 < trial.extra["late_max_drift_deg"] < 3.0
    assert abs(rig.truth().angle_deg) < 1.5


def test_a_late_tick_that_drifts_too_far_or_late_ticks_in_a_row_fault():
    trial, rig = stalled_run({30: 0.2}, omega=25.0)  # 4.6 deg of uncontrolled tilt
    assert trial.status == "fault" and "drifted" in trial.status_reason
    assert abs(rig.truth().angle_deg) < 1.5
    trial, rig = stalled_run({30: 0.13, 31: 0.13, 32: 0.13}, omega=5.0)
    assert trial.status == "fault" and "3 ticks in a row" in trial.status_reason
    assert abs(rig.truth().angle_deg) < 1.5


def test_nan_from_the_policy_is_a_fault_that_ends_upright(tmp_path):
    """It used to be sent as 0 deg/s: the container held still, tilted, until the timeout."""
    class NanAfter(ScriptedPolicy):
        def step(self, obs):
            omega = super().step(obs)
            return math.nan if obs.t_s > 1.5 else omega

    trial, rig = run(NanAfter(omega=25.0))
    assert trial.status == "fault" and "the policy returned nan" in trial.status_reason
    assert trial.duration_s < 2.0 and trial.angle_deg.max() > 20
    assert abs(rig.truth().angle_deg) < 1.5
    assert read_trial(write_trial(tmp_path, trial)).status == "fault"


def test_the_angle_limit_holds_and_the_pour_ends_upright(tmp_path):
    cfg = LoopConfig(max_angle_deg=40.0, guard=False, stall_guard=False, timeout_s=4.0)
    trial, rig = run(ScriptedPolicy(omega=60.0), config=cfg)
    assert trial.angle_deg.max() < 43.0  # the motor coasts a little past the limit, no further
    assert trial.status == "aborted" and trial.timed_out
    # the reason says why the pour ended, and that the container did come back (not "not back upright")
    assert trial.status_reason == "timeout: the pour had not ended after 4 s: turned back upright"
    assert abs(rig.truth().angle_deg) < 1.5
    assert read_trial(write_trial(tmp_path, trial)).status == "aborted"


def test_a_stall_pauses_the_simulated_world_watched_in_real_time():
    """On the simulated rig in real time a host stall is no overrun, and the pour equals the fast one."""
    task = red_cup_task()

    def hook(i, obs):
        if i == 30:
            time.sleep(0.25)

    paced, _ = run(ScriptedPolicy(omega=30.0, hook=hook), task=task, rig=SimRig(task, seed=2, realtime=True))
    fast, _ = run(ScriptedPolicy(omega=30.0), task=task, rig=SimRig(task, seed=2))
    assert paced.status == "ok", paced.status_reason
    assert paced.tick_late_max_ms > 200  # the stall is recorded
    np.testing.assert_array_equal(paced.angle_deg, fast.angle_deg)
    assert paced.poured_g == fast.poured_g
