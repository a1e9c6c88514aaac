"""The stream: fall delay, mass in flight, impact force on the scale."""

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.rig.sim import SimRig, Stream
from pourcli.rig.sim.trace import drive
from pourcli.task import PourTask


def test_fall_time_and_impact_of_a_parcel():
    stream = Stream(drop_mm=110.0)
    assert 0.1 < stream.fall_time_s() < 0.2
    assert stream.fall_time_s(1.0) < stream.fall_time_s()
    stream.release(0.0, 2.0, 0.0)
    assert stream.in_flight_g == 2.0
    assert stream.land(0.1) == (0.0, 0.0)
    mass, momentum = stream.land(0.2)
    assert mass == 2.0 and momentum == pytest.approx(2.0 * np.sqrt(2 * 9.81 * 0.11))
    assert stream.in_flight_g == 0.0


def test_scale_sees_the_stream_after_the_fall_time_and_feels_its_impact():
    lib = load_library()
    water = lib.material("water")
    rig = SimRig(PourTask(lib.container("red-cup"), water, 400.0, float("nan")), seed=0)
    with rig:
        trace = drive(rig, lambda truth: 10.0 if truth.angle_deg < 50 else 0.0, 6.0, tick_s=0.005)
        assert trace.mass_error_g < 0.1
    t = trace["t_s"]
    left = t[np.argmax(trace["flow_g_s"] > 0)]
    landed = t[np.argmax(trace["received_g"] > 0)]
    assert landed - left == pytest.approx(rig.fall_time_s, abs=0.01)
    flowing = (trace["in_flight_g"] > 1.0) & (trace["received_g"] > 5.0)
    impact = trace["load_g"] - trace["received_g"] - trace["load_g"][0]
    # Impact m' v / g, equal to the mass in flight for a stream leaving with no downward speed.
    assert np.allclose(impact[flowing], trace["in_flight_g"][flowing], rtol=0.15, atol=0.3)
    assert impact[flowing].max() > 1.0
