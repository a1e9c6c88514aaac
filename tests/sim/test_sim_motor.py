"""The MX-64-like motor: lag, acceleration limit, top speed, encoder quantization, end stops, bus latency."""

import numpy as np
import pytest

from pourcli.rig.sim import MotorSpec, SimMotor

DT = 0.001


def run(motor: SimMotor, seconds: float) -> np.ndarray:
    v = []
    for _ in range(int(round(seconds / DT))):
        motor.step(DT)
        v.append(motor.velocity_deg_s)
    return np.array(v)


def test_velocity_follows_a_small_step_with_a_first_order_lag():
    m = SimMotor()
    m.command(20.0)
    v = run(m, 0.2)
    i63 = np.argmax(v >= 20.0 * (1 - np.exp(-1)))
    assert i63 * DT == pytest.approx(MotorSpec().lag_s, abs=0.005)
    assert v[-1] == pytest.approx(20.0, abs=0.1)


def test_acceleration_is_limited_and_speed_saturates():
    spec = MotorSpec()
    m = SimMotor(spec)
    m.command(1000.0)
    v = run(m, 1.0)
    assert np.max(np.diff(v)) <= spec.accel_deg_s2 * DT + 1e-9
    assert v[int(0.05 / DT)] == pytest.approx(spec.accel_deg_s2 * 0.05, rel=0.05)  # accel-limited start
    assert v.max() == pytest.approx(378.0)


def test_reported_angle_is_encoder_quantized_and_true_angle_is_not():
    m = SimMotor(MotorSpec(read_delay_s=0.0))
    m.command(7.0)
    run(m, 0.5)
    res = 360.0 / 4096
    assert m.angle_deg / res == pytest.approx(round(m.angle_deg / res))
    assert abs(m.angle_deg - m.true_angle_deg) <= res / 2
    assert m.true_angle_deg / res != pytest.approx(round(m.true_angle_deg / res), abs=1e-6)


def test_end_stops_hold_the_arm():
    m = SimMotor()
    m.command(-50.0)
    run(m, 1.0)
    assert m.true_angle_deg == MotorSpec().min_deg and m.velocity_deg_s == 0.0


def test_rejects_non_finite_commands():
    with pytest.raises(ValueError):
        SimMotor().command(float("nan"))


def test_a_command_takes_effect_after_the_bus_delay():
    m = SimMotor(MotorSpec(command_delay_s=0.005))
    m.command(20.0)
    v = run(m, 0.02)
    assert np.all(v[:4] == 0.0) and v[4] > 0.0  # in effect from the 5th millisecond


def test_the_angle_is_read_late_by_the_bus_delay():
    m = SimMotor(MotorSpec(command_delay_s=0.0, read_delay_s=0.004))
    m.command(100.0)
    angles = []
    for _ in range(300):
        m.step(DT)
        angles.append(m.true_angle_deg)
    res = MotorSpec().resolution_deg
    assert m.angle_deg == pytest.approx(angles[-5], abs=res / 2)  # 4 ms old
    assert m.true_angle_deg - m.angle_deg > 0.3  # 100 deg/s x 4 ms


def test_no_bus_delay_is_the_old_behaviour():
    m = SimMotor(MotorSpec(command_delay_s=0.0, read_delay_s=0.0))
    m.command(20.0)
    v = run(m, 0.003)
    assert v[0] > 0.0 and abs(m.angle_deg - m.true_angle_deg) <= MotorSpec().resolution_deg / 2


def test_advancing_several_steps_at_once_follows_the_step_by_step_motor():
    """`advance(dt, n)` sums the lag recurrence in closed form between commands: the same trajectory."""
    dt = 1.0 / 240.0
    merged, stepped = SimMotor(), SimMotor()
    for tick in range(240):
        omega = 60.0 if tick < 60 else -90.0 if tick < 100 else 15.0 if tick < 180 else 0.0
        for motor in (merged, stepped):
            motor.command(omega)
        merged.advance(dt, 4)
        for _ in range(4):
            stepped.advance(dt, 1)
        assert merged.true_angle_deg == pytest.approx(stepped.true_angle_deg, abs=1e-9)
        assert merged.velocity_deg_s == pytest.approx(stepped.velocity_deg_s, abs=1e-9)
        assert merged.angle_deg == stepped.angle_deg  # the late, quantized read
