"""The serial scale driver (real pyserial) against MT-SICS and HX711-stream emulators."""

from __future__ import annotations

import os
import select
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from emulators.scale import MtSicsEmulator, NumberStreamEmulator

from pourcli.rig.base import RigFault, WallClock
from pourcli.rig.config import ScaleCalibration, ScaleConfig
from pourcli.rig.hardware.scale import SerialScale, parse_mt_sics, parse_number_line


@pytest.mark.parametrize(
    ("line", "kind", "value", "stable"),
    [
        ("S S     100.00 g", "value", 100.0, True),
        ("S D      -3.25 g", "value", -3.25, False),
        ("S S       0.512 kg", "value", 512.0, True),
        ("S +", "overload", None, None),
        ("S -", "underload", None, None),
        ("S I", "busy", None, None),
        ("ES", "error", None, None),
        ("S S     0.25 lb", "value", 113.3980925, True),  # a balance set to another mass unit reads in grams
        ("S S     1.00 oz", "value", 28.349523125, True),
        ("S S     12,50 g", "value", 12.5, True),  # a balance set to a comma locale
        ("S S     100.00 N", "error", None, None),  # not a mass
        ("S S     nan g", "junk", None, None),
        ('I4 A "B421337731"', "reply", None, None),
    ],
)
def test_mt_sics_replies_parse(line, kind, value, stable):
    parsed = parse_mt_sics(line)
    assert parsed.kind == kind
    if value is not None:
        assert parsed.value == pytest.approx(value) and parsed.stable is stable


def test_number_lines_parse_and_junk_is_not_a_value():
    assert parse_number_line(" 84210 ").value == 84210.0
    assert parse_number_line("-12,5").value == -12.5
    for junk in ("84.2.1", "nan", "inf", "-inf", "ovf", "1_000", ""):  # (an Arduino prints nan / inf / ovf)
        assert parse_number_line(junk).kind == "junk", junk


def scale_on(emu, protocol: str, calibration: ScaleCalibration | None = None, stale_s: float = 0.3) -> SerialScale:
    config = ScaleConfig(port=emu.port, baud=9600, protocol=protocol, stale_s=stale_s)
    scale = SerialScale(config, calibration or ScaleCalibration(), WallClock().now)
    scale.connect()
    return scale


def test_mt_sics_streams_timestamped_samples_at_its_real_rate():
    with MtSicsEmulator(lambda: 123.456, rate_hz=25) as emu:
        scale = scale_on(emu, "mt-sics")
        try:
            assert emu.commands[:2] == ["@", "SIR"]
            assert scale.identity == "B421337731"
            time.sleep(0.5)
            t, g = scale.drain()
            # Non-decreasing: lines that arrive in one read (a host stall) share their arrival time.
            assert len(t) >= 8 and np.all(np.diff(t) >= 0)
            assert np.median(np.diff(t)) == pytest.approx(0.04, abs=0.01)  # stamped on arrival, not in batches
            assert np.allclose(g, 123.46)  # 0.01 g resolution
            assert scale.rate_hz() == pytest.approx(25, rel=0.35)  # wide: the VM can pause the reader
        finally:
            scale.close()
        assert emu.commands[-1] == "@"  # the stream is stopped on close
        assert not emu.streaming


@contextmanager
def network_serial_server(port: str) -> Iterator[str]:
    """A ser2net-like server: one TCP client's bytes relayed to and from the device on `port`; yields its URL."""
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def relay() -> None:
        conn, _ = server.accept()
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        try:
            while not stop.is_set():
                ready, _, _ = select.select([conn, fd], [], [], 0.05)
                if conn in ready:
                    if not (data := conn.recv(4096)):
                        return
                    os.write(fd, data)
                if fd in ready:
                    conn.sendall(os.read(fd, 4096))
        finally:
            os.close(fd)
            conn.close()

    thread = threading.Thread(target=relay, daemon=True)
    thread.start()
    try:
        yield f"socket://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        thread.join(timeout=2)
        server.close()


def test_a_balance_behind_a_network_serial_server_is_read_through_its_url():
    """`port = "socket://host:port"`: a lab balance on a serial-to-Ethernet server (pyserial's URLs)."""
    with MtSicsEmulator(lambda: 250.5, rate_hz=25) as emu, network_serial_server(emu.port) as url:
        scale = SerialScale(ScaleConfig(port=url, baud=9600, protocol="mt-sics", stale_s=0.3),
                            ScaleCalibration(), WallClock().now)
        scale.connect()
        try:
            time.sleep(0.5)
            t, g = scale.drain()
            assert scale.identity == "B421337731" and len(t) >= 5 and np.allclose(g, 250.5)
        finally:
            scale.close()


def test_mt_sics_waits_for_the_balance_to_finish_its_reset_before_asking_for_the_stream():
    """A balance loses the commands sent while it resets (`@`): SIR sent at once was lost."""
    with MtSicsEmulator(lambda: 50.0, rate_hz=25, reset_s=0.15) as emu:
        scale = scale_on(emu, "mt-sics")
        try:
            assert scale.identity == "B421337731" and emu.streaming
            assert emu.commands == ["@", "SIR"]
        finally:
            scale.close()


def test_mt_sics_answers_single_value_zero_and_tare_commands():
    """The emulator speaks the commands a calibration or doctor would use (S, SI, Z, T)."""
    import serial

    with MtSicsEmulator(lambda: 50.0) as emu, serial.Serial(emu.port, 9600, timeout=0.5) as port:
        def ask(cmd: str) -> str:
            port.write(cmd.encode() + b"\r\n")
            return port.readline().decode().strip()

        assert parse_mt_sics(ask("S")).value == 50.0
        assert ask("Z") == "Z A"
        assert parse_mt_sics(ask("SI")).value == 0.0
        assert ask("XYZ") == "ES"


def test_hx711_stream_is_calibrated_to_grams():
    cal = ScaleCalibration(coefficients=(-84210 / 420.0, 1 / 420.0))
    with NumberStreamEmulator(lambda: 200.0, rate_hz=80) as emu:
        scale = scale_on(emu, "stream", cal)
        try:
            time.sleep(0.3)
            t, g = scale.drain()
            assert len(g) >= 10
            assert np.allclose(g, 200.0, atol=0.01)
            assert scale.rate_hz() == pytest.approx(80, rel=0.35)
        finally:
            scale.close()


def test_scale_that_stops_sending_faults():
    with NumberStreamEmulator(lambda: 1.0, rate_hz=80) as emu:
        scale = scale_on(emu, "stream", stale_s=0.1)
        try:
            emu.silent = True
            scale.drain()
            time.sleep(0.03)
            scale.drain()  # a short gap is not a fault
            time.sleep(0.15)
            with pytest.raises(RigFault, match="stopped sending") as err:
                scale.drain()
            assert "cable" in err.value.hint
        finally:
            scale.close()


def test_scale_port_that_vanishes_faults():
    with MtSicsEmulator(lambda: 1.0, rate_hz=50) as emu:
        scale = scale_on(emu, "mt-sics")
        try:
            emu.vanish()
            time.sleep(0.1)
            with pytest.raises(RigFault, match="vanished"):
                scale.drain()
        finally:
            scale.close()


def test_overload_faults():
    with MtSicsEmulator(lambda: 1.0, rate_hz=50) as emu:
        scale = scale_on(emu, "mt-sics")
        try:
            emu.overload = True
            time.sleep(0.1)
            with pytest.raises(RigFault, match="overload"):
                scale.drain()
        finally:
            scale.close()


def test_scale_that_never_answers_is_a_fault_at_connect():
    with MtSicsEmulator(lambda: 1.0) as emu:
        emu.silent = True
        scale = SerialScale(ScaleConfig(port=emu.port), ScaleCalibration(), WallClock().now, first_sample_timeout_s=0.3)
        with pytest.raises(RigFault, match="no reading") as err:
            scale.connect()
        scale.close()
        assert "baud" in err.value.hint
