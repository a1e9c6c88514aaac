"""SimRig as a Rig: lifecycle, 1 kHz readings, mass balance, determinism, calibration, plausibility."""

import math
import time

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.rig.base import PacedClock, Rig, RigFault, VirtualClock
from pourcli.rig.sim import SimRig
from pourcli.rig.sim.rig import SimRigConfig
from pourcli.rig.sim.trace import drive
from pourcli.signal import CausalWeightFilter
from pourcli.task import PourTask


def task(container: str = "red-cup", material: str = "water", amount: float = 400.0, target: float = math.nan):
    lib = load_library()
    m = lib.material(material)
    return PourTask(lib.container(container), m, m.to_grams(amount), m.to_grams(target))


def pour_and_back(forward: float, until_deg: float, back: float):
    state = {"back": False}

    def omega(truth) -> float:
        state["back"] = state["back"] or truth.angle_deg >= until_deg
        if not state["back"]:
            return forward
        return back if truth.angle_deg > 0.0 else 0.0

    return omega


def test_is_a_rig_with_the_right_clock():
    assert isinstance(SimRig(task()), Rig)
    assert isinstance(SimRig(task()).clock, VirtualClock)
    assert isinstance(SimRig(task(), realtime=True).clock, PacedClock)
    assert SimRig.kind == "sim"


def test_read_before_connect_is_a_fault_and_exit_stops_the_motor():
    rig = SimRig(task())
    with pytest.raises(RigFault):
        rig.read()
    with rig:
        rig.command_velocity(30.0)
        rig.clock.sleep_until(0.5)
        assert rig.truth().omega_deg_s == pytest.approx(30.0, abs=0.5)
    rig.clock.sleep_until(1.0)
    assert rig.truth().omega_deg_s == pytest.approx(0.0, abs=1e-3)  # exit commanded zero velocity


def test_readings_carry_every_1_khz_sample_stamped_on_arrival():
    rig = SimRig(task())
    with rig:
        first = rig.read()
        rig.clock.sleep_until(1 / 60)
        r1 = rig.read()
        rig.clock.sleep_until(2 / 60)
        r2 = rig.read()
    assert len(first.weight_g) == 0
    t = np.concatenate([r1.weight_t_s, r2.weight_t_s])
    assert np.allclose(np.diff(t), 0.001)
    # The default ft-sensor's samples reach the host 1-2 ms after they were measured (DAQ buffer,
    # USB frame): of the 33 measured by 2/60 s, the last two are still on their way.
    assert t[-1] <= r2.t_s + 1e-12 and len(t) == 31
    assert 0.002 < t[0] <= 0.003
    assert 150.0 < r1.weight_g.mean() < 255.0  # an empty receiving container stands on the scale


def test_initial_amount_must_fit():
    with pytest.raises(ValueError, match="does not fit"):
        SimRig(task("red-cup", "water", 2000.0))
    with pytest.raises(ValueError, match="positive"):
        SimRig(task("red-cup", "water", 0.0))


@pytest.mark.parametrize(
    ("container", "material", "amount", "until"),
    [
        ("red-cup", "water", 400, 80),
        ("red-cup", "syrup", 400, 80),
        ("glass", "oil", 300, 85),
        ("measuring-cup", "water", 800, 60),
        ("wine-bottle", "water", 600, 130),
        ("red-cup", "rice", 300, 100),
        ("jar", "red-beans", 300, 135),
    ],
)
def test_mass_balance(container, material, amount, until):
    rig = SimRig(task(container, material, amount), seed=1)
    with rig:
        trace = drive(rig, pour_and_back(40.0, until, -40.0), 7.0)
    assert trace["received_g"][-1] > 10.0
    assert trace.mass_error_g < 0.1


def test_tilting_back_past_upright_spills_over_the_far_rim():
    rig = SimRig(task("red-cup", "water", 575), seed=1)  # brim full
    with rig:
        trace = drive(rig, lambda truth: -20.0, 1.0)
    assert trace["spilled_g"][-1] > 1.0 and trace["received_g"][-1] == 0.0
    assert trace.mass_error_g < 0.1


def test_same_seed_same_pour_other_seed_other_noise():
    def raw(seed):
        rig = SimRig(task(), seed=seed)
        with rig:
            return drive(rig, pour_and_back(20.0, 70.0, -30.0), 5.0)

    a, b, c = raw(4), raw(4), raw(5)
    assert np.array_equal(a.weight_g, b.weight_g) and np.array_equal(a["received_g"], b["received_g"])
    assert not np.array_equal(a.weight_g, c.weight_g)
    assert a["received_g"][-1] == pytest.approx(c["received_g"][-1], rel=1e-9)  # physics itself is seedless


def test_calibration_is_applied_to_the_raw_stream():
    def calibrated(raw):
        return 2.0 * raw

    plain, doubled = SimRig(task(), seed=2), SimRig(task(), seed=2, calibration=calibrated)
    for rig in (plain, doubled):
        rig.connect()
        rig.clock.sleep_until(0.1)
    assert np.allclose(doubled.read().weight_g, 2.0 * plain.read().weight_g)


def test_place_on_scale_adds_a_known_mass():
    rig = SimRig(task(), seed=3)
    with rig:
        rig.clock.sleep_until(0.5)
        before = rig.read().weight_g[-200:].mean()
        rig.place_on_scale(100.0)
        rig.clock.sleep_until(1.5)
        after = rig.read().weight_g[-200:].mean()
        with pytest.raises(ValueError):
            rig.place_on_scale(-1000.0)
    assert after - before == pytest.approx(100.0 * (1 + 0.01 * (after + before) / 453.6), abs=0.5)


def test_realtime_mode_is_paced_by_the_wall_clock():
    rig = SimRig(task(), realtime=True)
    start = time.perf_counter()
    with rig:
        trace = drive(rig, lambda truth: 10.0, 0.25)
        now = rig.clock.now()
    assert time.perf_counter() - start >= 0.24
    assert trace.weight_t_s[-1] == pytest.approx(now, abs=0.02)  # the samples are those of real time
    assert np.allclose(np.diff(trace.weight_t_s), 0.001)


def switch_pour(forward: float, back: float, initial_ml: float = 400.0, target_ml: float = 150.0) -> float:
    """The paper's switch controller on the filtered weight; returns the over-pour in mL."""
    t = task("red-cup", "water", initial_ml, target_ml)
    rig = SimRig(t, seed=0)
    filt = CausalWeightFilter()
    reached = False
    with rig:
        base = None
        for k in range(1, 60 * 40):
            rig.clock.sleep_until(k / 60)
            reading = rig.read()
            tick = float(reading.weight_g.mean())
            base = tick if base is None else base
            reached = reached or filt.update(tick - base) >= t.target_g
            if reached and reading.angle_deg <= 0.0:
                rig.command_velocity(0.0)
                rig.clock.sleep_until(rig.clock.now() + 3.0)
                break
            rig.command_velocity(back if reached else forward)
        truth = rig.truth()
    assert truth.film_g + truth.in_flight_g < 0.1
    return truth.received_g / t.material.density_g_per_ml - target_ml


def test_switch_controllers_over_pour_like_the_paper():
    fast = switch_pour(20.0, -30.0)  # paper: 33.5 mL
    slow = switch_pour(5.0, -7.5)  # paper: 4.5 mL
    assert 20.0 < fast < 45.0
    assert 2.0 < slow < 15.0
    assert slow < 0.5 * fast


@pytest.mark.parametrize(
    ("container", "material", "amount", "until"),
    [("red-cup", "water", 400, 80), ("wine-bottle", "water", 600, 130), ("red-cup", "rice", 300, 100),
     ("red-cup", "syrup", 400, 80)],
)
def test_results_hardly_depend_on_the_fluid_step(container, material, amount, until):
    poured = []
    for step in (0.001, SimRigConfig().fluid_step_s):
        rig = SimRig(task(container, material, amount), seed=1, config=SimRigConfig(fluid_step_s=step))
        with rig:
            trace = drive(rig, pour_and_back(20.0, until, -30.0), 9.0)
            assert trace.mass_error_g < 0.1
        poured.append(trace["received_g"][-1] + trace["in_flight_g"][-1] + trace["film_g"][-1])
    assert poured[0] > 10.0
    assert poured[1] == pytest.approx(poured[0], rel=0.025)  # measured: 0.03-2.1% (grains the most)
