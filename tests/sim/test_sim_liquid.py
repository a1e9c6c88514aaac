"""Liquid outflow: after-flow, capillary hold-back, viscosity and drip film, glugging bottles."""

import math

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.rig.sim import SimRig, critical_angle_deg
from pourcli.rig.sim.liquid import flooding_limit_ml_s
from pourcli.rig.sim.rig import SimRigConfig
from pourcli.rig.sim.trace import drive
from pourcli.task import PourTask


def make_rig(container: str, material: str, amount: float, seed: int = 0, config: SimRigConfig | None = None) -> SimRig:
    lib = load_library()
    m = lib.material(material)
    return SimRig(PourTask(lib.container(container), m, m.to_grams(amount), float("nan")), seed=seed, config=config)


def tilt_then(forward_deg_s: float, until_deg: float, after_deg_s: float):
    """Tilt forward to `until_deg`, then turn at `after_deg_s`, stopping at upright."""
    state = {"back": False}

    def omega(truth) -> float:
        if truth.angle_deg >= until_deg:
            state["back"] = True
        if not state["back"]:
            return forward_deg_s
        return after_deg_s if truth.angle_deg > 0.5 or after_deg_s > 0 else 0.0

    return omega


def test_liquid_keeps_flowing_after_rotating_back():
    rig = make_rig("red-cup", "water", 400)
    with rig:
        trace = drive(rig, tilt_then(10.0, 60.0, -10.0), 9.0)
        assert trace.mass_error_g < 0.1
    omega, flow, t = trace["omega_deg_s"], trace["flow_g_s"], trace["t_s"]
    reversal = np.argmax(omega < 0)
    assert flow[reversal] > 10.0
    after = t[(flow > 0) & (t > t[reversal])]
    assert after.max() - t[reversal] > 0.2  # the head drains for a while after the reversal
    # ...and then stops, with a capillary head of a few mm still standing above the lip.
    stop = np.argmax((t > t[reversal]) & (flow == 0))
    assert 0.5 < trace["head_mm"][stop] < 3.0


def test_flow_starts_only_past_the_critical_angle():
    rig = make_rig("red-cup", "water", 300)
    with rig:
        trace = drive(rig, lambda truth: 10.0, 6.0)
        assert trace.mass_error_g < 0.1
    first = np.argmax(trace["flow_g_s"] > 0)
    theta_c = critical_angle_deg(rig.task.container, 300.0)
    assert trace["angle_deg"][first] > theta_c  # past it, by the capillary head


def test_cup_flow_is_tens_of_ml_per_second_at_a_held_tilt():
    rig = make_rig("red-cup", "water", 400)
    with rig:
        trace = drive(rig, lambda truth: 10.0 if truth.angle_deg < 62 else 0.0, 7.0)
        assert trace.mass_error_g < 0.1
    held = trace["angle_deg"] > 61.5
    peak = trace["flow_g_s"][held].max() / 0.997
    assert 20.0 < peak < 150.0


def test_viscosity_lowers_the_flow():
    heads = {}
    for material in ("water", "syrup"):
        rig = make_rig("red-cup", material, 400)
        with rig:
            trace = drive(rig, tilt_then(5.0, 60.0, 0.0), 12.5)
            assert trace.mass_error_g < 0.1
        at = np.argmax(trace["angle_deg"] >= 59.0)  # steady flow ~ dV_s/dtheta * omega for both
        heads[material] = trace["head_mm"][at]
    assert heads["syrup"] > 1.5 * heads["water"]  # the same flow needs a larger head


def _drip_after_the_pour(material: str) -> float:
    rig = make_rig("red-cup", material, 300)
    with rig:
        trace = drive(rig, tilt_then(10.0, 70.0, -30.0), 12.0)
        assert trace.mass_error_g < 0.1
    t, flow, received = trace["t_s"], trace["flow_g_s"], trace["received_g"]
    last_flow = t[flow > 0].max()
    start = np.argmax(t > last_flow + 1.0)  # the lip flow and the stream in flight are over
    return float(received[-1] - received[start])


def test_syrup_drips_after_the_pour_and_water_does_not():
    assert _drip_after_the_pour("syrup") > 0.5
    assert _drip_after_the_pour("water") < 0.05


@pytest.mark.parametrize("container", ["wine-bottle", "water-bottle"])
def test_bottles_glug_with_neck_limited_flow(container):
    rig = make_rig(container, "water", 500)
    with rig:
        trace = drive(rig, lambda truth: 30.0 if truth.angle_deg < 120 else 0.0, 8.0)
        assert trace.mass_error_g < 0.1
    held = (trace["angle_deg"] > 119.0) & (trace["source_g"] > 100)
    flow = trace["flow_g_s"][held] / 0.997
    assert held.sum() > 60
    assert 20.0 < flow.mean() < 80.0
    assert flow.std() > 0.2 * flow.mean()  # pulses, not a steady jet
    assert trace["gauge_pa"][held].min() < -200.0  # the headspace is sucked down between glugs


def test_an_unsealed_bottle_mouth_passes_no_more_than_the_necks_flooding_limit():
    # Wallis's flooding line at equal volume flows: Q = k sqrt(g) D^2.5, k = 0.293 for water (C 0.725)
    assert flooding_limit_ml_s(25.0, 1.0) == pytest.approx(0.293 * math.sqrt(9.81) * 0.025**2.5 * 1e6, rel=0.01)
    assert flooding_limit_ml_s(19.0, 1.0) / flooding_limit_ml_s(25.0, 1.0) == pytest.approx((19 / 25) ** 2.5)
    rig = make_rig("blue-bottle", "water", 740)  # 2/3 full: the mouth is nearly covered before it seals
    with rig:
        trace = drive(rig, lambda truth: 5.0 if truth.angle_deg < 100 else 0.0, 24.0)
        assert trace.mass_error_g < 0.1
    t, source = trace["t_s"], trace["source_g"] / 0.997
    window = int(round(0.25 / (t[1] - t[0])))
    flow = (source[:-window] - source[window:]) / 0.25  # mean outflow over each quarter second
    limit = flooding_limit_ml_s(25.0, 0.997)  # the blue bottle's 25 mm mouth: 91 mL/s
    # the stream reaches the limit and never passes it (uncapped, Torricelli gushed at ~200 mL/s)
    assert 0.9 * limit < flow.max() <= 1.01 * limit


def test_wine_bottle_neck_limits_the_flow_to_30_50_ml_s():
    rig = make_rig("wine-bottle", "water", 600)
    with rig:
        rig.command_velocity(60.0)
        drive(rig, lambda truth: 60.0 if truth.angle_deg < 110 else 0.0, 2.0)
        before = rig.truth()
        drive(rig, lambda truth: 0.0, 3.0)
        after = rig.truth()
    mean = (before.source_g - after.source_g) / 3.0 / 0.997
    assert 25.0 < mean < 55.0


def _steady_bottle_pour(rate_deg_s: float, fluid_step_s: float = 1.0 / 240.0, duration_s: float = 30.0):
    rig = make_rig("wine-bottle", "water", 375, config=SimRigConfig(fluid_step_s=fluid_step_s))  # half full
    with rig:
        trace = drive(rig, lambda truth: rate_deg_s if truth.angle_deg < 150 else 0.0, duration_s, tick_s=0.001)
        assert trace.mass_error_g < 0.1
    return trace


@pytest.mark.parametrize("rate_deg_s", [5.0, 30.0])
def test_a_half_full_bottle_tilted_steadily_glugs_at_tens_of_ml_s_and_never_trickles(rate_deg_s):
    trace = _steady_bottle_pour(rate_deg_s)
    t, source, flow = trace["t_s"], trace["source_g"] / 0.997, trace["flow_g_s"] / 0.997
    middle = (source < 300) & (source > 100)  # well into the pour, mouth sealed
    mean = (source[middle][0] - source[middle][-1]) / (t[middle][-1] - t[middle][0])
    assert 15.0 < mean < 60.0
    assert trace["gauge_pa"][middle].min() < -200.0  # the headspace is sucked down between glugs
    # No trickle regime: the liquid leaves in glugs near the orifice rate, not in a thin steady dribble.
    assert np.mean((flow[middle] > 0) & (flow[middle] < 5.0)) < 0.05
    assert source[-1] < 60.0  # the bottle empties


def _glug_starts(gauge_pa: np.ndarray) -> np.ndarray:
    """The ticks at which a bubble breaks in: the headspace pressure stops falling and starts to rise."""
    moved = np.nonzero(np.diff(gauge_pa) != 0)[0] + 1  # ticks at which a fluid step changed it
    rising = np.diff(gauge_pa[moved]) > 0
    return moved[1:][np.nonzero(~rising[:-1] & rising[1:])[0] + 1]


def test_each_glug_pulses_the_flow_at_about_10_hz_whatever_the_step():
    per_glug_ml = []
    for step in (0.001, 1.0 / 240.0):
        trace = _steady_bottle_pour(10.0, step, 20.0)
        flow, source = trace["flow_g_s"] / 0.997, trace["source_g"]
        starts = _glug_starts(trace["gauge_pa"])
        starts = starts[(source[starts] < 300) & (source[starts] > 100)]
        cycles = list(zip(starts[:-1], starts[1:], strict=True))
        period_ms = np.diff(starts) * 1.0  # 1 ms ticks
        volumes = np.array([flow[a:b].sum() * 0.001 for a, b in cycles])
        swing = np.array([flow[a:b].max() / max(flow[a:b].min(), 1e-9) for a, b in cycles])
        assert len(cycles) > 20
        assert 4.0 < 1000.0 / np.median(period_ms) < 20.0  # ~10 Hz
        assert 1.0 < np.median(volumes) < 10.0  # a few mL per glug
        assert np.median(swing) > 1.3  # each glug's liquid leaves as a pulse over its cycle
        per_glug_ml.append(np.median(volumes))
    assert per_glug_ml[0] == pytest.approx(per_glug_ml[1], rel=0.1)


def _held_flow(container: str, material: str, amount: float, fluid_step_s: float) -> tuple[float, np.ndarray]:
    """Tilted to 140 deg at 60 deg/s and held: (mean outflow while held, g/s; the flow per 1 ms tick)."""
    rig = make_rig(container, material, amount, config=SimRigConfig(fluid_step_s=fluid_step_s))
    with rig:
        trace = drive(rig, lambda truth: 60.0 if truth.angle_deg < 140 else 0.0, 4.0, tick_s=0.001)
        assert trace.mass_error_g < 0.1
    held = trace["angle_deg"] > 139.0
    t, source = trace["t_s"][held], trace["source_g"][held]
    assert trace["gauge_pa"][held].min() < -200.0  # sealed: it glugs
    return (source[0] - source[-1]) / (t[-1] - t[0]), trace["flow_g_s"][held]


@pytest.mark.parametrize("container", ["small-bottle", "water-bottle", "blue-bottle"])
def test_a_sealed_bottle_glugs_the_same_at_any_step(container):
    # A wide neck just sealed breaks in every few ms; an air phase that always used up the rest of
    # its step made the small bottle pour 72.3 g/s at 1 ms steps and 68.7 at 1/240 s.
    fine, _ = _held_flow(container, "water", 350, 0.001)
    coarse, _ = _held_flow(container, "water", 350, 1.0 / 240.0)
    assert coarse == pytest.approx(fine, rel=0.02)


def test_a_viscous_neck_column_stops_between_glugs_and_water_runs_on():
    # The column relaxes at its inertial rate plus Poiseuille's 32 nu / D^2: ~8 ms for syrup in the
    # wine bottle's 19 mm neck, 86 ms for water, so syrup's pulses go down to nothing and water's do not.
    _, water = _held_flow("wine-bottle", "water", 500, 0.001)
    _, syrup = _held_flow("wine-bottle", "syrup", 500, 0.001)
    assert np.percentile(water, 5) > 0.3 * np.percentile(water, 95)
    assert np.mean(syrup == 0.0) > 0.1 and np.percentile(syrup, 95) > 20.0


def test_a_bottle_does_not_trickle_once_its_mouth_seals():
    # Just past the seal the suction a bubble needs is tiny; the neck's column must not be stopped
    # by every little break-in (it was: 8 mL/s for half a second, after 91 mL/s with the mouth open).
    rig = make_rig("blue-bottle", "water", 800)
    with rig:
        trace = drive(rig, lambda truth: 5.0 if truth.angle_deg < 105 else 0.0, 24.0)
        assert trace.mass_error_g < 0.1
    t, source, gauge = trace["t_s"], trace["source_g"] / 0.997, trace["gauge_pa"]
    sealed = int(np.argmax(gauge < -1.0))
    assert sealed > 0 and trace["received_g"][sealed] > 50.0  # it poured open-mouthed, then sealed
    window = int(round(0.25 / (t[1] - t[0])))
    span = slice(sealed - window, sealed + 6 * window)  # from just before the seal to 1.5 s after it
    flow = (source[span][:-window] - source[span][window:]) / 0.25
    limit = flooding_limit_ml_s(25.0, 0.997)
    assert flow.min() > 0.4 * limit
    assert flow.max() <= 1.01 * limit
