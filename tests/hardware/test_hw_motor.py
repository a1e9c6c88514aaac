"""The Dynamixel driver (real dynamixel-sdk) against MX-64 emulators on both protocols."""

from __future__ import annotations

import time

import pytest
from dynamixel_sdk import port_handler as sdk_port_handler
from emulators.dynamixel import DynamixelEmulator, crc16

from pourcli.rig.base import RigFault
from pourcli.rig.config import MotorConfig
from pourcli.rig.hardware.motor import DynamixelMotor
from pourcli.rig.hardware.tables import MODELS, baud_from_register


def wait_until(cond, timeout: float = 1.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.002)
    return cond()


@pytest.fixture(params=[1, 2], ids=["protocol1", "protocol2"])
def emu(request):
    with DynamixelEmulator(protocol=request.param) as e:
        yield e


def motor_for(emu: DynamixelEmulator, **kw) -> DynamixelMotor:
    # sdk_latency_ms = 8 (~18 ms timeout) and 3 retries: on a loaded 2-core VM the emulator thread is
    # sometimes descheduled for tens of ms, which a real motor (its own hardware) never is.
    kw = {"retries": 3, "sdk_latency_ms": 8.0} | kw
    return DynamixelMotor(MotorConfig(port=emu.port, baud=1_000_000, protocol=emu.protocol, **kw))


def test_crc16_matches_the_e_manual_example():
    # Protocol 2.0 ping instruction to id 1 from the e-manual: FF FF FD 00 01 03 00 01 19 4E
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19


def test_connect_selects_velocity_mode_and_enables_torque(emu):
    motor = motor_for(emu)
    info = motor.connect()
    try:
        assert info.model_number == emu.model_number
        assert info.firmware == 41
        assert emu.torque_on
        assert emu.get("delay") == 0  # return delay set from the config (0 us)
        if emu.protocol == 2:
            assert emu.get("mode") == 1
            assert emu.get("watchdog") == 10  # 200 ms in 20 ms units
        else:
            assert emu.get("cw_limit") == 0 and emu.get("ccw_limit") == 0  # wheel mode
    finally:
        motor.close()


@pytest.mark.parametrize("omega", [30.0, -30.0])
def test_velocity_sign_and_units_reach_the_motor(emu, omega):
    with motor_for(emu) as motor:
        start = motor.position_deg()
        motor.set_velocity_deg_s(omega)
        assert emu.velocity_rpm == pytest.approx(omega / 6.0, abs=0.12)  # within one velocity unit
        if emu.protocol == 1:
            assert bool(emu.get("goal_vel") & 0x400) == (omega < 0)  # bit 10 = CW = negative
        started = time.perf_counter()
        time.sleep(0.1)
        moved = motor.position_deg() - start
        elapsed = time.perf_counter() - started  # more than 0.1 s when the host stalls
        assert moved == pytest.approx(omega * elapsed, abs=1.2)
        assert motor.position_deg() == pytest.approx(emu.position_deg(), abs=0.2)
        assert motor.decode_velocity(motor.encode_velocity(omega)) == pytest.approx(omega, abs=0.7)


def test_protocol1_position_is_continuous_across_the_12_bit_wrap():
    with DynamixelEmulator(protocol=1, position_deg=357.0) as emu, motor_for(emu) as motor:
        first = motor.position_deg()
        motor.set_velocity_deg_s(60.0)
        assert wait_until(lambda: emu.position_deg() > 362.0, timeout=1.0)
        assert emu.get("pos") < 100  # the 12-bit register wrapped
        after = motor.position_deg()
        assert after > 360.0 > first


def test_close_sends_velocity_zero_then_torque_off(emu):
    motor = motor_for(emu)
    motor.connect()
    motor.set_velocity_deg_s(20.0)
    n = len(emu.log)
    motor.close()
    tail = [(addr, value) for _, addr, value in emu.log[n:]]
    goal, torque = emu.table["goal_vel"][0], emu.table["torque"][0]
    assert tail == [(goal, 0), (torque, 0)]
    assert not emu.torque_on and emu.velocity_rpm == 0.0


def test_wrong_model_number_is_refused():
    with DynamixelEmulator(protocol=2, model_number=1020) as emu:  # an XM430, not an MX-64(2.0)
        with pytest.raises(RigFault, match="model 1020, expected 311") as err:
            motor_for(emu).connect()
        assert "protocol" in err.value.hint


def test_a_motor_that_never_answered_is_released_without_writes(caplog):
    """A wrong id, port or protocol printed two "motor close: ... failed" warnings (the close's
    velocity-0 and torque-off writes, unanswered) before the error itself."""
    with DynamixelEmulator(protocol=2) as emu:
        emu.silent = True
        with caplog.at_level("WARNING"), pytest.raises(RigFault, match="no valid reply"):
            motor_for(emu).connect()
        assert not [r for r in caplog.records if "motor close" in r.getMessage()]
        assert not emu.torque_on


def test_missing_reply_is_retried_and_counted(emu):
    with motor_for(emu) as motor:
        before = motor.bus.stats.comm_errors
        emu.drop_replies = 1
        motor.position_deg()  # the retry gets the answer
        assert motor.bus.stats.comm_errors >= before + 1
        assert "no status packet" in motor.bus.stats.last_error


def test_motor_that_stops_answering_faults_quickly(emu):
    with motor_for(emu) as motor:
        emu.silent = True
        t0 = time.perf_counter()
        with pytest.raises(RigFault, match="no valid reply .* after 4 attempts") as err:
            motor.position_deg()
        # ~18 ms per attempt + 8 ms between (the SDK's default timer would cost 34 ms an attempt); the
        # bound leaves room for a VM that pauses the process for tens of ms.
        assert time.perf_counter() - t0 < 0.4
        assert sdk_port_handler.LATENCY_TIMER == 8
        assert "power" in err.value.hint
        assert motor.bus.stats.failures == 1


def test_hardware_error_faults_with_its_name(emu):
    with motor_for(emu) as motor:
        emu.inject_hardware_error(0x20)  # overload (bit 5 on both protocols)
        with pytest.raises(RigFault, match="overload"):
            motor.set_velocity_deg_s(10.0)
        assert not emu.torque_on


def test_a_packet_the_motor_received_damaged_is_sent_again(emu):
    """A motor that answers "checksum error" (1.0) or "CRC error" (2.0) did not act on the packet: a line error."""
    with motor_for(emu) as motor:
        before = motor.bus.stats.comm_errors
        emu.garble_next = 1
        motor.set_velocity_deg_s(10.0)
        assert emu.get("goal_vel") != 0  # the second attempt was done
        assert motor.bus.stats.comm_errors == before + 1 and motor.bus.stats.failures == 0


def test_a_protocol1_condition_the_motor_does_not_stop_for_is_a_warning_not_a_fault():
    """An MX-64 reports input voltage out of range in every status but stops only for Alarm_Shutdown's
    conditions (overheating, overload): the pour, and the way back upright, go on."""
    with DynamixelEmulator(protocol=1) as emu, motor_for(emu) as motor:
        emu.conditions = 0x01  # input voltage
        motor.set_velocity_deg_s(10.0)
        motor.position_deg()
        assert emu.torque_on and emu.get("goal_vel") != 0
        assert any("input voltage" in w for w in motor.warnings)  # what pour doctor and the trial's notes show


def test_vanished_port_faults_and_close_still_returns(emu):
    motor = motor_for(emu)
    motor.connect()
    emu.vanish()
    with pytest.raises(RigFault, match="vanished|failed"):
        motor.position_deg()
    motor.close()  # must not raise, must not hang
    assert not motor.bus.is_open


def test_watchdog_stops_the_motor_and_is_reported_mid_motion():
    with DynamixelEmulator(protocol=2) as emu, motor_for(emu, watchdog_ms=40) as motor:
        motor.set_velocity_deg_s(30.0)
        assert wait_until(lambda: emu.get("watchdog") == 0xFF, timeout=1.0)  # no packets for > 40 ms
        assert emu.velocity_rpm == 0.0
        with pytest.raises(RigFault, match="watchdog"):
            motor.set_velocity_deg_s(30.0)


def test_watchdog_that_fired_while_standing_still_is_rearmed():
    with DynamixelEmulator(protocol=2) as emu, motor_for(emu, watchdog_ms=40) as motor:
        motor.set_velocity_deg_s(0.0)
        assert wait_until(lambda: emu.get("watchdog") == 0xFF, timeout=1.0)
        motor.set_velocity_deg_s(15.0)  # e.g. the first command after the tare
        assert emu.velocity_rpm == pytest.approx(2.5, abs=0.12)
        assert emu.get("watchdog") == 2


def test_the_baud_register_reads_as_the_e_manual_says():
    p1, p2 = MODELS[1], MODELS[2]
    assert [baud_from_register(p1, v) for v in (1, 3, 34, 207, 250, 251, 252)] == [
        1_000_000, 500_000, 57_143, 9_615, 2_250_000, 2_500_000, 3_000_000]
    assert [baud_from_register(p2, v) for v in (0, 1, 3)] == [9600, 57600, 1_000_000]
