"""The return upright on the simulated rig: a loaded host or a flaky rig never leaves the container tilted.

A host stall is injected by jumping the simulated clock forward from the tick callback while the
motor keeps its last velocity, which is what a real rig does during a host pause, deterministically.
"""

from __future__ import annotations

from pourcli.containers import load_library
from pourcli.control import LoopConfig, TickRecord, pour
from pourcli.policy.base import Observation
from pourcli.rig.base import RigFault
from pourcli.rig.sim import SimRig
from pourcli.task import PourTask


def red_cup_task() -> PourTask:
    lib = load_library()
    water = lib.material("water")
    return PourTask(lib.container("red-cup"), water, water.to_grams(400.0), water.to_grams(150.0))


class Tilt:
    """Tilts forward at `omega` deg/s; stalls the host for `stall_s` at pour step `stall_at`."""

    name = "tilt"
    model_id = ""

    def __init__(self, rig: SimRig, omega: float, stall_at: int = -1, stall_s: float = 0.0) -> None:
        self.rig, self.omega, self.stall_at, self.stall_s, self.i = rig, omega, stall_at, stall_s, 0

    def reset(self, task: PourTask) -> None:
        self.i = 0

    def step(self, obs: Observation) -> float:
        if self.i == self.stall_at:
            self.rig.clock.sleep_until(self.rig.clock.now() + self.stall_s)
        self.i += 1
        return self.omega


def stall_return_ticks(rig: SimRig, stall_s: float, when=lambda rec, n: True):
    """A tick callback that stalls the host for `stall_s` after each return tick `when(rec, n)` picks."""
    seen = []

    def on_tick(rec: TickRecord) -> None:
        if rec.phase == "return":
            seen.append(rec)
            if when(rec, len(seen)):
                rig.clock.sleep_until(rig.clock.now() + stall_s)

    return on_tick, seen


def test_late_ticks_during_the_return_never_abandon_it():
    """The loaded-host failure: the pour faulted on drift, then every return tick came late.

    Each late return tick drifted 7 deg (60 deg/s x 0.12 s), past the 3 deg limit: the return used
    to fault on it, three times, and left the container at ~20 deg with the torque off.
    """
    task = red_cup_task()
    rig = SimRig(task, seed=2)
    on_tick, seen = stall_return_ticks(rig, 0.12)
    with rig:
        trial = pour(rig, Tilt(rig, omega=40.0, stall_at=45, stall_s=0.25), task, on_tick=on_tick)
    assert abs(rig.truth().angle_deg) < 1.5
    assert trial.status == "fault" and "drifted" in trial.status_reason  # the pour's own fault
    assert trial.angle_deg.max() > 35
    assert len(seen) >= 4 and all(rec.omega_cmd_deg_s < 0 for rec in seen)
    assert trial.extra["late_ticks"] >= 4  # the return's late ticks are counted


def test_a_finished_pour_whose_return_is_late_is_still_ok():
    task = red_cup_task()
    rig = SimRig(task, seed=2)
    on_tick, seen = stall_return_ticks(rig, 0.12, when=lambda rec, n: n % 2 == 1)
    with rig:
        trial = pour(rig, Tilt(rig, omega=20.0), task, config=LoopConfig(timeout_s=2.5), on_tick=on_tick)
    assert abs(rig.truth().angle_deg) < 1.5
    assert "overrun" not in trial.status_reason, trial.status_reason
    assert trial.extra["late_ticks"] >= 2


def test_a_stall_that_carries_the_return_past_upright_is_brought_back():
    """A stall in the last degrees runs the motor on past upright; the return comes back from there."""
    task = red_cup_task()
    rig = SimRig(task, seed=2)
    on_tick, seen = stall_return_ticks(rig, 0.5, when=lambda rec, n: 4.0 < rec.angle_deg < 8.0 and n < 100)
    with rig:
        trial = pour(rig, Tilt(rig, omega=20.0), task, config=LoopConfig(timeout_s=2.5), on_tick=on_tick)
    assert abs(rig.truth().angle_deg) < 1.5
    assert abs(trial.angle_deg[-1]) < 1.5
    assert min(rec.angle_deg for rec in seen) < -3.0  # it did go past upright
    assert any(rec.omega_cmd_deg_s > 0 for rec in seen)  # and drove forward again


class FlakyMotor(SimRig):
    """A rig whose commands back toward upright fail: the first `failures` of them, or all (-1)."""

    def __init__(self, task: PourTask, failures: int, **kw) -> None:
        super().__init__(task, **kw)
        self.failures, self.failed = failures, 0

    def command_velocity(self, omega_deg_s: float) -> None:
        if omega_deg_s < 0 and self.failed != self.failures:
            self.failed += 1
            raise RigFault("no valid reply from the motor", hint="check the motor cable")
        super().command_velocity(omega_deg_s)


def flaky_pour(failures: int):
    """Tilt at 30 deg/s until the 1.5 s timeout, then return upright on a flaky motor."""
    task = red_cup_task()
    rig = FlakyMotor(task, failures, seed=2)
    with rig:
        trial = pour(rig, Tilt(rig, omega=30.0), task, config=LoopConfig(guard=False, stall_guard=False, timeout_s=1.5))
    return trial, rig


def test_a_rig_error_during_the_return_is_tried_again_and_reported():
    trial, rig = flaky_pour(failures=5)
    assert abs(rig.truth().angle_deg) < 1.5
    assert rig.failed == 5
    assert trial.status == "fault" and "no valid reply" in trial.status_reason


def test_a_rig_that_never_answers_is_given_up_after_the_unreachable_time():
    trial, rig = flaky_pour(failures=-1)
    assert trial.status == "fault" and "no valid reply" in trial.status_reason
    # one try a tick for `unreachable_s` (1 s at 60 Hz), then the rig is closed where it is
    assert 55 <= rig.failed <= 70
    assert rig.truth().angle_deg > 30
