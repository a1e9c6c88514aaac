"""The moving free surface: the first sloshing mode's frequency, the after-flow it adds, syrup's calm."""

import math

import numpy as np
import pytest

from pourcli.containers import Container, load_library
from pourcli.rig.sim import SimRig
from pourcli.rig.sim.rig import SimRigConfig
from pourcli.rig.sim.trace import drive
from pourcli.task import PourTask

CYLINDER = Container("cyl", "cylinder", 150.0, 80.0, ((0.0, 40.0), (150.0, 40.0)))


def ring_down(material: str, volume_ml: float):
    """Tilt a cylinder to 20 deg at 40 deg/s, stop dead (no flow) and record the surface's swing."""
    m = load_library().material(material)
    rig = SimRig(PourTask(CYLINDER, m, volume_ml * m.density_g_per_ml, math.nan), seed=0)
    with rig:
        trace = drive(rig, lambda truth: 40.0 if truth.t_s < 0.5 else 0.0, 3.0, tick_s=0.002)
        assert trace.mass_error_g < 0.1
    after = trace["t_s"] > 0.7
    assert trace["flow_g_s"].max() == 0.0
    return trace["t_s"][after], (trace["surface_tilt_deg"] - trace["angle_deg"])[after]


@pytest.mark.parametrize("volume_ml", [100.0, 400.0])  # shallow (h/R = 0.5) and deep (h/R = 2)
def test_a_sudden_stop_sloshes_at_the_cylinders_first_mode(volume_ml):
    t, swing = ring_down("water", volume_ml)
    crossings = t[1:][np.diff(np.sign(swing)) != 0]
    measured_hz = (len(crossings) - 1) / 2.0 / (crossings[-1] - crossings[0])
    depth_m, radius_m = volume_ml * 1e-6 / (math.pi * 0.04**2), 0.04
    analytic_hz = math.sqrt(9.81 * 1.8412 / radius_m * math.tanh(1.8412 * depth_m / radius_m)) / (2 * math.pi)
    assert measured_hz == pytest.approx(analytic_hz, rel=0.10)
    assert np.abs(swing).max() > 0.5  # a visible slosh, of a degree or so
    # Light damping: it rings for many periods, but it does decay.
    assert len(crossings) > 10
    assert np.abs(swing[-200:]).max() < 0.8 * np.abs(swing[:200]).max()


def test_syrup_hardly_sloshes():
    _, water = ring_down("water", 400.0)
    _, syrup = ring_down("syrup", 400.0)
    assert np.abs(syrup[50:]).max() < 0.1 * np.abs(water[50:]).max()


def _after_flow_s(surface_dynamics: bool) -> float:
    lib = load_library()
    water = lib.material("water")
    rig = SimRig(PourTask(lib.container("red-cup"), water, 400 * water.density_g_per_ml, math.nan),
                 seed=0, config=SimRigConfig(surface_dynamics=surface_dynamics))
    state = {"back": False}

    def omega(truth) -> float:
        state["back"] = state["back"] or truth.angle_deg >= 70.0
        return (-60.0 if truth.angle_deg > 0.0 else 0.0) if state["back"] else 20.0

    with rig:
        trace = drive(rig, omega, 6.0, tick_s=0.002)
        assert trace.mass_error_g < 0.1
    t, flow = trace["t_s"], trace["flow_g_s"]
    reversal = t[np.argmax(trace["omega_deg_s"] < 0)]
    assert flow[np.argmax(t >= reversal)] > 20.0
    return float(t[(flow > 0) & (t > reversal)].max() - reversal)


def test_the_surface_keeps_flowing_longer_after_a_fast_reversal_than_a_quasi_static_one():
    moving, instant = _after_flow_s(True), _after_flow_s(False)
    assert moving > instant + 0.02
    assert moving < 0.6  # but it still stops
