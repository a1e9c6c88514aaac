"""The synthetic human pourer and the keyboard demonstrator."""

from __future__ import annotations

import os

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.control import LoopConfig, pour
from pourcli.policy.base import Observation
from pourcli.policy.human import (
    KeyboardHuman,
    SyntheticHuman,
    TerminalKeys,
    decode_keys,
    draw_people,
    expected_onset_deg,
)
from pourcli.rig.sim import SimRig
from pourcli.task import PourTask


def human_study(n_people: int = 4, trials: int = 10, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The paper's human study on the simulated rig: people pour water from the red cup to a shown target."""
    lib = load_library()
    cup, water = lib.container("red-cup"), lib.material("water")
    people = draw_people(n_people, seed)
    rng = np.random.default_rng(seed)
    errors, durations = [], []
    for i in range(n_people * trials):
        initial = rng.uniform(0.4, 0.9) * cup.capacity_ml
        target = rng.uniform(0.15, 0.85) * initial
        task = PourTask(cup, water, initial * water.density_g_per_ml, target * water.density_g_per_ml)
        with SimRig(task, seed=seed * 1000 + i) as rig:
            trial = pour(rig, SyntheticHuman(people[i % n_people], seed * 1000 + i), task,
                         config=LoopConfig(guard=False), kind="demo")
        assert trial.status == "ok"
        errors.append((trial.poured_g - trial.target_g) / water.density_g_per_ml)
        durations.append(trial.duration_s)
    return np.array(errors), np.array(durations)


def test_synthetic_human_matches_the_paper_human_study():
    # Paper: 4 subjects x 10 pours with the red cup, 12.37 +- 9.80 mL; demos took 3.2-8.7 s.
    errors, durations = human_study()
    mae = np.abs(errors).mean()
    assert 8.0 <= mae <= 17.0, mae
    assert 5.0 <= np.abs(errors).std() <= 15.0
    assert abs(errors.mean()) < 8.0  # no strong systematic over- or under-pour
    assert durations.min() >= 2.5 and durations.max() <= 9.5, (durations.min(), durations.max())


def test_synthetic_human_is_human_like_not_a_controller():
    lib = load_library()
    cup, water = lib.container("red-cup"), lib.material("water")
    task = PourTask(cup, water, 400.0, 150.0)
    human = SyntheticHuman(draw_people(1, 3)[0], seed=7)
    with SimRig(task, seed=7) as rig:
        trial = pour(rig, human, task, config=LoopConfig(guard=False), kind="demo")
    omega = trial.omega_model_deg_s[: trial.pour_ticks]
    forward = omega[omega > 0]
    assert forward.max() > 2 * np.median(forward)  # speeds up, then slows down
    assert omega.min() < -30  # a brisk backward rotation
    # It turns back before the display reaches the target and lets the after-flow finish it.
    first_back = int(np.argmax(omega < -5))
    assert trial.weight_g[first_back] < task.target_g
    assert trial.poured_g > trial.weight_g[first_back]


def test_people_differ_and_are_reproducible():
    a, b = draw_people(6, 1), draw_people(6, 1)
    assert a == b
    assert len({p.reaction_s for p in a}) == 6
    assert all(0.15 <= p.reaction_s <= 0.30 for p in a)


def test_same_seed_same_hand():
    lib = load_library()
    task = PourTask(lib.container("mug"), lib.material("water"), 350.0, 120.0)
    traits = draw_people(1, 0)[0]
    runs = []
    for _ in range(2):
        h = SyntheticHuman(traits, seed=5)
        h.reset(task)
        runs.append([h.step(Observation(i / 60, 0.5 * i, 0.0)) for i in range(60)])
    assert runs[0] == runs[1]


def test_expected_onset_is_later_for_an_emptier_cup():
    cup = load_library().container("red-cup")
    angles = [expected_onset_deg(cup, v) for v in (500.0, 300.0, 100.0)]
    assert angles == sorted(angles)
    assert 0 < angles[0] < angles[-1] < 90


def test_keyboard_keys_step_the_velocity():
    pressed: list[list[str]] = [["right", "right", "d"], [], ["left"], ["space"], ["enter"]]
    human = KeyboardHuman(lambda: pressed.pop(0) if pressed else [])
    task = PourTask(load_library().container("red-cup"), load_library().material("water"), 300.0, 100.0)
    human.reset(task)
    assert human.step(Observation(0.0, 0.0, 0.0)) == 12.0
    assert human.step(Observation(0.1, 5.0, 0.0)) == 12.0
    assert human.step(Observation(0.2, 6.0, 0.0)) == 8.0
    assert human.step(Observation(0.3, 6.0, 0.0)) == 0.0
    assert human.step(Observation(0.4, 40.0, 0.0)) < -30.0  # back upright


def test_decode_keys():
    assert decode_keys("\x1b[C\x1b[Dq \r") == ["right", "left", "q", "space", "enter"]


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_terminal_keys_read_a_pty_in_cbreak_mode():
    master, slave = os.openpty()
    try:
        keys = TerminalKeys(slave)
        with keys.cbreak():
            assert keys() == []
            os.write(master, b"\x1b[Cr")
            got: list[str] = []
            for _ in range(100):
                got += keys()
                if len(got) >= 2:
                    break
            assert got == ["right", "r"]
    finally:
        os.close(master)
        os.close(slave)
