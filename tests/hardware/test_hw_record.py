"""`pour record --demonstrator hardware` end to end: a hand turns the limp Dynamixel, the liquid lands on the scale.

The motor emulator (torque off) is the passive encoder; a script turns its shaft like a hand
(tilt forward, hold, back upright) while an MT-SICS emulator streams what `PouringWorld` says
flowed out at that angle. The real CLI records it with `--yes` (no terminal needed).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest
from emulators.dynamixel import DynamixelEmulator
from emulators.rig import rig_toml
from emulators.scale import MtSicsEmulator
from emulators.world import PouringWorld

from pourcli.cli import record as record_cli
from pourcli.containers import load_library
from pourcli.record.hardware import HardwareDemonstrator
from pourcli.record.plans import plan_demos
from pourcli.rig.config import RigConfig
from pourcli.sessions import read_trial

UPRIGHT_MOTOR_DEG = 200.0
SEED = 0  # plans one red-cup demo: 287 mL in the cup, target 138 mL
PEAK_DEG, RAMP_S, HOLD_S = 65.0, 0.6, 1.0
WAIT_S = 1.0  # after the scale starts streaming: connect and the 0.5 s tare happen with the cup upright


def hand_angle(t: float) -> float:
    """The hand's script: tilt (deg) `t` seconds after it starts moving."""
    if t <= 0:
        return 0.0
    if t < RAMP_S:
        return PEAK_DEG * t / RAMP_S
    if t < RAMP_S + HOLD_S:
        return PEAK_DEG
    return max(0.0, PEAK_DEG * (2 * RAMP_S + HOLD_S - t) / RAMP_S)


class Hand(threading.Thread):
    """Turns the motor shaft along `hand_angle` once the scale streams (the demo is about to start).

    `moves` logs what the hand really did, (time.perf_counter(), tilt): on a loaded machine the
    thread runs late, and the recording must follow the hand, not the script's schedule.
    """

    def __init__(self, motor: DynamixelEmulator, scale: MtSicsEmulator) -> None:
        super().__init__(name="hand", daemon=True)
        self.motor, self.scale = motor, scale
        self.moves: list[tuple[float, float]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.scale.streaming and not self.stop.wait(0.005):
            pass
        if self.stop.wait(WAIT_S):
            return
        started = time.perf_counter()
        while not self.stop.is_set():
            now = time.perf_counter()
            tilt = hand_angle(now - started)
            self.motor.turn_by_hand(UPRIGHT_MOTOR_DEG + tilt)
            self.moves.append((now, tilt))
            if now - started > 2 * RAMP_S + HOLD_S:
                return
            time.sleep(0.004)

    def tilt_at(self, t: np.ndarray) -> np.ndarray:
        """The hand's tilt at perf_counter times `t` (upright before and after the moves)."""
        times, tilts = np.array(self.moves).T
        return np.interp(t, times, tilts, left=0.0, right=0.0)


def tolerant_demonstrator(config: RigConfig) -> HardwareDemonstrator:
    """The hardware demonstrator, allowing the late ticks of emulators sharing two busy cores (as test_hw_rig)."""
    demonstrator = HardwareDemonstrator(config)
    demonstrator.loop = replace(demonstrator.loop, overrun_s=0.5)
    return demonstrator


def best_alignment(trial_t: np.ndarray, trial_angle: np.ndarray, hand: Hand) -> np.ndarray:
    """|recorded - hand| per tick, at the clock offset that fits best (the trial's t = 0 is not logged)."""
    times = np.array(hand.moves)[:, 0]
    rising = int(np.argmax(trial_angle > PEAK_DEG / 2))
    guess = times[int(np.argmax(np.array(hand.moves)[:, 1] > PEAK_DEG / 2))] - trial_t[rising]
    offsets = guess + np.arange(-0.2, 0.2, 0.001)
    errors = [np.abs(trial_angle - hand.tilt_at(trial_t + o)) for o in offsets]
    return min(errors, key=lambda e: float(np.mean(e)))


@contextmanager
def emulated_bench(tmp_path, initial_ml: float) -> Iterator[tuple]:
    """(rig.toml path, motor, scale, world): a limp motor as encoder, a 50 Hz MT-SICS balance."""
    lib = load_library()
    with DynamixelEmulator(protocol=2, position_deg=UPRIGHT_MOTOR_DEG) as motor:
        world = PouringWorld(motor, lib.container("red-cup"), lib.material("water"), initial_ml)
        with MtSicsEmulator(world.scale_g, rate_hz=50) as scale:
            path = rig_toml(tmp_path, motor.port, scale.port, more='[angle_source]\nkind = "dynamixel"\n')
            yield path, motor, scale, world


def test_hardware_demo_is_recorded_from_a_hand_turned_motor_and_the_scale(pour_cli, tmp_path, monkeypatch):
    monkeypatch.setattr(record_cli, "HardwareDemonstrator", tolerant_demonstrator)
    plan = plan_demos(1, containers=["red-cup"], seed=SEED)[0]
    with emulated_bench(tmp_path, plan.initial) as (config, motor, scale, world):
        hand = Hand(motor, scale)
        hand.start()
        try:
            code, out, err = pour_cli("record", "--demonstrator", "hardware", "--n", "1", "--containers", "red-cup",
                                      "--seed", str(SEED), "--session", "hw-demos", "--config", str(config),
                                      "--yes", "--json")
        finally:
            hand.stop.set()
            hand.join(timeout=5)
        poured_true_g = world.scale_g() - world.cup_g
        assert code == 0, err
        assert not motor.torque_on
        assert ("write", motor.table["torque"][0], 1) not in motor.log  # never stiffened under the hand
    assert f"target: pour {plan.target:g} mL" in err  # the operator was told what to pour
    doc = json.loads(out)
    assert doc["demonstrator"] == "hardware" and doc["n_recorded"] == 1, doc
    assert doc["n_ok"] == 1, (doc["demos"][0]["status"], doc["demos"][0]["status_reason"])
    summary = doc["demos"][0]
    trial = read_trial(summary["trial"])

    assert (trial.rig, trial.kind, trial.status) == ("hardware", "demo", "ok"), trial.status_reason
    assert trial.policy == "human-hardware" and trial.extra["demonstrator"] == "hardware"
    assert trial.initial_g == pytest.approx(plan.initial * trial.density_g_per_ml)
    assert np.all(trial.omega_cmd_deg_s == 0.0)  # a hand, not the motor, moved the cup

    # The angles follow the hand, tick by tick.
    angle = trial.angle_deg
    error = best_alignment(trial.t_s, angle, hand)
    assert np.median(error) < 0.3
    assert np.percentile(error, 90) < 2.0  # a tick read late during the 108 deg/s ramps is a few degrees off
    assert angle.max() == pytest.approx(PEAK_DEG, abs=0.2)
    held = trial.t_s[angle > PEAK_DEG - 0.5]
    assert held[-1] - held[0] == pytest.approx(HOLD_S, abs=0.15)
    assert abs(angle[0]) < 0.2 and abs(angle[-1]) < 0.2  # upright before and after

    # What the scale measured is what flowed out, and every raw sample of the balance is kept.
    assert poured_true_g > 50.0  # the hand really poured
    assert trial.poured_g == pytest.approx(poured_true_g, abs=1.0)
    assert summary["poured"] == pytest.approx(trial.poured_g / trial.density_g_per_ml, abs=0.01)
    raw_t, raw_g = trial.weight_raw_t_s, trial.weight_raw_g
    assert np.all(np.diff(raw_t) >= 0) and raw_t[0] < 0 < raw_t[-1]  # the tare's samples come before t = 0
    assert len(raw_g) == pytest.approx(50 * (raw_t[-1] - raw_t[0]), rel=0.2)  # the balance's 50 Hz stream
    assert raw_g[0] == pytest.approx(world.cup_g, abs=0.02)
    assert raw_g[-1] == pytest.approx(world.cup_g + poured_true_g, abs=0.05)
