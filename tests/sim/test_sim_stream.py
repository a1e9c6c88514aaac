"""The stream: fall delay, mass in flight, impact force and splash on the scale."""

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
    # Impact m' v / g: the landing rate times the impact speed...
    landing = np.gradient(trace["received_g"], t) * np.sqrt(2 * 9.81 * 0.11) / 9.81
    assert np.allclose(impact[flowing], landing[flowing], rtol=0.05, atol=0.1)
    assert impact[flowing].max() > 1.0
    # ...close to the mass in flight for a stream leaving with no downward speed (equal in steady flow;
    # the moving surface makes the flow unsteady, so they differ by its change over the fall time).
    assert np.allclose(impact[flowing], trace["in_flight_g"][flowing], rtol=0.25, atol=0.3)


def _splash(seed: int, rate_deg_s: float, until_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Per raw sample: the load handed to the scale, and its mean (no splash) interpolated from the truth."""
    lib = load_library()
    water = lib.material("water")
    rig = SimRig(PourTask(lib.container("red-cup"), water, 450.0, float("nan")), seed=seed)
    loads, means = [], []
    with rig:
        for k in range(1, 60 * 6):
            rig.clock.sleep_until(k / 60)
            before = rig.truth().load_g if k > 1 else None
            rig._advance()
            chunk = np.concatenate(rig._pending_load)  # the load per raw sample, as handed to the scale
            rig.read()
            truth = rig.truth()
            if before is not None:
                loads.append(chunk)
                means.append(np.linspace(before, truth.load_g, len(chunk) + 1)[1:])
            rig.command_velocity(rate_deg_s if truth.angle_deg < until_deg else 0.0)
    return np.concatenate(loads), np.concatenate(means)


def test_splash_noise_grows_with_the_flow_is_zero_without_a_stream_and_is_seeded():
    gentle_load, gentle_mean = _splash(0, 10.0, 52.0)
    hard_load, hard_mean = _splash(0, 20.0, 70.0)
    calm = _splash(0, 10.0, 15.0)  # below the critical angle: no stream
    assert np.array_equal(calm[0], calm[1])
    def spread(load, mean):
        return np.std(np.diff(load - mean))
    gentle, hard = spread(gentle_load, gentle_mean), spread(hard_load, hard_mean)
    assert gentle > 0.1
    assert hard > 1.5 * gentle
    again, other = _splash(0, 20.0, 70.0)[0], _splash(1, 20.0, 70.0)[0]
    assert np.array_equal(hard_load, again) and not np.array_equal(hard_load, other)
