"""Grains: onset past the angle of repose, stick-slip pulses, no after-flow."""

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


def test_grains_stop_at_once_when_rotating_back():
    rig = make_rig("rice", 400.0)
    state = {"back": False}

    def omega(truth) -> float:
        state["back"] = state["back"] or truth.received_g > 60.0
        return -30.0 if state["back"] else 10.0

    with rig:
        trace = drive(rig, omega, 12.0)
        assert trace.mass_error_g < 0.1
    t, flow, cmd_back = trace["t_s"], trace["flow_g_s"], trace["omega_deg_s"] < 0
    reversal = t[np.argmax(cmd_back)]
    assert flow[t > reversal + 0.05].max() == 0.0
    assert trace["film_g"].max() == 0.0


def test_grain_flow_rate_is_plausible():
    rig = make_rig("rice", 400.0)
    with rig:
        trace = drive(rig, lambda truth: 10.0, 12.0)
        assert trace.mass_error_g < 0.1
    flow = trace["flow_g_s"]
    assert 10.0 < flow[flow > 0].mean() < 300.0
