"""Grains: onset past the angle of repose, stick-slip pulses, a short avalanche after a reversal."""

import numpy as np

from pourcli.containers import load_library
from pourcli.rig.sim import SimRig, critical_angle_deg
from pourcli.rig.sim.trace import drive
from pourcli.task import PourTask


def make_rig(material: str, grams: float, container: str = "red-cup") -> SimRig:
    lib = load_library()
    return SimRig(PourTask(lib.container(container), lib.material(material), grams, float("nan")), seed=3)


def test_grains_start_only_past_the_repose_angle_and_later_than_water():
    lib = load_library()
    rice = lib.material("rice")
    rig = make_rig("rice", 400.0)  # 494 mL: the cup is 85% full
    with rig:
        trace = drive(rig, lambda truth: 10.0, 12.0)
        assert trace.mass_error_g < 0.1
    onset = trace["angle_deg"][np.argmax(trace["flow_g_s"] > 0)]
    liquid_onset = critical_angle_deg(lib.container("red-cup"), 400.0 / rice.density_g_per_ml)
    assert onset > rice.repose_deg
    assert onset > liquid_onset + 0.8 * rice.repose_dynamic_deg


def test_slow_tilting_pours_grains_in_pulses():
    rig = make_rig("red-beans", 300.0)
    with rig:
        trace = drive(rig, lambda truth: 5.0, 24.0)
        assert trace.mass_error_g < 0.1
    on = trace["flow_g_s"] > 0
    assert on.any()
    pulses = np.sum(np.diff(on.astype(int)) == 1)
    assert pulses >= 4
    assert 0.1 < on[np.argmax(on):].mean() < 0.9  # stick phases between the avalanches


def test_grains_keep_a_short_avalanche_after_rotating_back():
    # Issue 10: the flowing layer runs out over tens of ms instead of jamming on the first backward step.
    rig = make_rig("rice", 400.0)
    state = {"back": False}

    def omega(truth) -> float:
        state["back"] = state["back"] or truth.received_g > 60.0
        return -30.0 if state["back"] else 10.0

    with rig:
        trace = drive(rig, omega, 12.0, tick_s=0.005)
        assert trace.mass_error_g < 0.1
    t, flow = trace["t_s"], trace["flow_g_s"]
    turning_back = t[np.argmax(np.diff(trace["angle_deg"]) < 0) + 1]  # the tilt starts to fall
    after = t > turning_back
    assert flow[after & (t < turning_back + 0.03)].min() > 20.0  # still avalanching
    assert flow[t > turning_back + 0.4].max() == 0.0  # and over within a few stopping times
    assert trace["film_g"].max() == 0.0


def test_a_stopped_pile_never_stands_above_the_dynamic_slope_at_the_lip():
    # Issue 10: the old pile kept ~28 mm of grains standing above the lip after an avalanche.
    lib = load_library()
    for material in ("rice", "red-beans"):
        m = lib.material(material)
        rig = make_rig(material, 300.0)
        with rig:
            trace = drive(rig, lambda truth: 20.0 if truth.angle_deg < 85 else 0.0, 8.0)
            assert trace.mass_error_g < 0.1
        assert trace["received_g"][-1] > 2.0
        assert trace["flow_g_s"][-60:].max() == 0.0  # stopped
        annulus = m.beverloo_k * m.grain_d_mm
        assert trace["head_mm"][-1] <= annulus + 2.01 * m.grain_d_mm  # a layer of h_stop at most
        assert trace["surface_slope_deg"][-1] <= m.repose_deg


def test_grain_flow_rate_is_plausible():
    rig = make_rig("rice", 400.0)
    with rig:
        trace = drive(rig, lambda truth: 10.0, 12.0)
        assert trace.mass_error_g < 0.1
    flow = trace["flow_g_s"]
    assert 10.0 < flow[flow > 0].mean() < 300.0
