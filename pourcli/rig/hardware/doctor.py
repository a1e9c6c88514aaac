"""`pour doctor`: connect to every configured device, measure it, and say what to fix.

The motor is probed with torque off (it never moves); the scale streams for a second so its
real rate and noise are measured, not assumed.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from pourcli.rate import TICK_HZ
from pourcli.rig.base import RigFault, WallClock
from pourcli.rig.config import RigConfig, ScaleCalibration
from pourcli.rig.hardware.angle import SerialImuAngleSource
from pourcli.rig.hardware.motor import DynamixelMotor
from pourcli.rig.hardware.scale import SerialScale
from pourcli.rig.hardware.tables import decode_errors

SLOW_EXCHANGE_MS = 2.0  # a tick needs two exchanges (read angle, command velocity) in 16.7 ms
NOISY_SCALE_G = 0.5
# A scale must send well within `[scale] stale_s` (the gap a pour faults on): no wait for a sample
# longer than stale_s / 1.25, so a period's jitter never reads as a scale gone silent.
STALE_MARGIN = 1.25


@dataclass
class Check:
    device: str  # motor | scale | angle_source | host | config
    status: str  # ok | warn | fail
    message: str
    fix: str = ""


@dataclass
class DoctorReport:
    config_path: str
    checks: list[Check] = field(default_factory=list)
    motor: dict[str, object] = field(default_factory=dict)
    scale: dict[str, object] = field(default_factory=dict)
    host: dict[str, object] = field(default_factory=dict)  # the host's late ticks (see `_check_host`)

    @property
    def ok(self) -> bool:
        return all(c.status != "fail" for c in self.checks)

    def add(self, device: str, status: str, message: str, fix: str = "") -> None:
        self.checks.append(Check(device, status, message, fix))

    def as_dict(self) -> dict[str, object]:
        return {"config": self.config_path, "ok": self.ok, "checks": [asdict(c) for c in self.checks],
                "motor": self.motor, "scale": self.scale, "host": self.host}


def run_doctor(config: RigConfig, scale_seconds: float = 1.0) -> DoctorReport:
    report = DoctorReport(str(config.path) if config.path else "")
    if config.motor is None and config.scale is None:
        report.add("config", "fail", "the rig configuration has no [motor] and no [scale]",
                   f"write them into {config.path or 'the rig configuration file'}, e.g. [motor] port = "
                   "\"/dev/ttyUSB0\" and [scale] port = \"/dev/ttyACM0\", protocol = \"mt-sics\" "
                   "(README, \"Real hardware\"; `pour ports` lists the serial ports)")
        return report
    if config.motor is not None:
        _check_motor(config, report)
    else:
        report.add("motor", "fail", "no [motor] section", "add [motor] port, baud, id, protocol")
    if config.scale is not None:
        _check_scale(config, report, scale_seconds)
    else:
        report.add("scale", "fail", "no [scale] section", "add [scale] port, baud, protocol")
    if config.angle_source is not None and config.angle_source.kind == "imu":
        _check_imu(config, report)
    _check_host(config, report, scale_seconds)
    return report


def host_lateness_s(seconds: float, rate_hz: float = TICK_HZ) -> np.ndarray:
    """How late each tick of a `rate_hz` schedule starts on this host, over `seconds` (as the pour loop)."""
    clock = WallClock()
    start, dt = clock.now(), 1.0 / rate_hz
    late = []
    for i in range(1, max(2, int(seconds * rate_hz)) + 1):
        clock.sleep_until(start + i * dt)
        late.append(max(0.0, clock.now() - (start + i * dt)))
    return np.asarray(late)


def _check_host(config: RigConfig, report: DoctorReport, seconds: float) -> None:
    """The host's own pauses: a late tick is ridden out by the pour loop, but many of them are not."""
    bound_ms = config.loop.overrun_ms
    late_ms = host_lateness_s(seconds) * 1000
    n_late = int(np.sum(late_ms > bound_ms))
    report.host = {"ticks": len(late_ms), "late_ticks": n_late, "late_bound_ms": bound_ms,
                   "late_max_ms": round(float(late_ms.max()), 2),
                   "late_p99_ms": round(float(np.percentile(late_ms, 99)), 2)}
    text = (f"{len(late_ms)} ticks at {TICK_HZ:g} Hz: {n_late} later than {bound_ms:g} ms, "
            f"max {late_ms.max():.1f} ms, p99 {np.percentile(late_ms, 99):.1f} ms late")
    if n_late:
        report.add("host", "warn", text, "close other programs; a pour faults only when the angle may have drifted "
                   "past [loop] max_drift_deg or ticks are late several times in a row")
    else:
        report.add("host", "ok", text)


def _check_motor(config: RigConfig, report: DoctorReport) -> None:
    motor = DynamixelMotor(config.motor)
    try:
        info = motor.connect(torque=False)  # limp: the doctor never moves the rig
        times = np.array(motor.bus.round_trip_ms(50))
        position = motor.position_deg()
        hw_error = motor.bus.read("Hardware_Error_Status") if "Hardware_Error_Status" in motor.model.table else 0
    except RigFault as e:
        report.add("motor", "fail", str(e), e.hint)
        return
    finally:
        motor.close()
    stats = motor.bus.stats
    report.motor = {
        "port": config.motor.port, "model": info.model, "model_number": info.model_number, "firmware": info.firmware,
        "protocol": info.protocol, "baud": info.baud, "return_delay_us": info.return_delay_us,
        "round_trip_ms_median": round(float(np.median(times)), 3),
        "round_trip_ms_p95": round(float(np.percentile(times, 95)), 3),
        "usb_latency_timer_ms": info.usb_latency_timer_ms, "sdk_latency_timer_ms": info.sdk_latency_ms,
        "comm_errors": stats.comm_errors, "exchanges": stats.exchanges, "position_deg": round(position, 2),
    }
    report.add("motor", "ok", f"{info.model} (model {info.model_number}, firmware {info.firmware}) on "
               f"{config.motor.port} at {info.baud} bps, protocol {info.protocol}")
    median = float(np.median(times))
    if median > SLOW_EXCHANGE_MS:
        report.add("motor", "warn", f"one exchange takes {median:.1f} ms (median): two per 60 Hz tick",
                   "raise the baud rate to 1 Mbps and set the USB latency timer to 1 ms")
    else:
        report.add("motor", "ok", f"round trip {median:.2f} ms median, {np.percentile(times, 95):.2f} ms p95")
    for warning in motor.warnings:
        report.add("motor", "warn", warning)
    if stats.comm_errors:
        report.add("motor", "warn", f"{stats.comm_errors} communication errors in {stats.exchanges} exchanges "
                   f"(last: {stats.last_error})", "check the cable, the power supply and the bus termination")
    if hw_error:
        names = ", ".join(decode_errors(motor.model, hw_error))
        report.add("motor", "fail", f"the motor has a latched hardware error ({names})",
                   "remove the cause, then power-cycle the motor")


def _check_scale(config: RigConfig, report: DoctorReport, seconds: float) -> None:
    clock = WallClock()
    if refused := config.refused_calibration("hardware"):  # the scale itself is still checked, raw
        report.add("scale", "fail", refused.removesuffix(": calibrate again with `pour calibrate`"),
                   "calibrate again: pour calibrate --rig hardware --mass G ...")
    calibration = ScaleCalibration() if refused else config.calibration_for("hardware")
    scale = SerialScale(config.scale, calibration, clock.now)
    try:
        scale.connect()
        scale.drain()
        start = clock.now()
        time.sleep(seconds)
        t, g = scale.drain()
        span = clock.now() - start
    except RigFault as e:
        report.add("scale", "fail", str(e), e.hint)
        return
    finally:
        scale.close()
    # between the first and the last sample (a window's edges would count a 3/s scale as 2/s over 1 s)
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) >= 2 and t[-1] > t[0] else len(t) / span if span > 0 else math.nan
    noise = float(np.std(g - np.polyval(np.polyfit(t, g, 1), t))) if len(g) >= 3 else math.nan
    report.scale = {"port": config.scale.port, "protocol": config.scale.protocol, "rate_hz": round(rate, 1),
                    "noise_g": round(noise, 4), "reading_g": round(float(np.mean(g)), 3) if len(g) else None,
                    "identity": scale.identity, "samples": len(g)}
    stale_s = config.scale.stale_s
    # the longest wait for a sample, the window's edges included (a scale that stopped half-way)
    gap = float(np.max(np.diff([start, *t, start + span])))
    if not gap * STALE_MARGIN <= stale_s:  # a pour would fault on the gap between two samples
        report.add("scale", "fail", f"{config.scale.protocol} scale on {config.scale.port}: {rate:.1f} samples/s "
                   f"(up to {gap:.2f} s between two), too slow to pour with: a pour faults after {stale_s:g} s "
                   f"without a sample",
                   f"raise the scale's output rate to {STALE_MARGIN / stale_s:g}/s or more, or [scale] stale_s")
        return
    report.add("scale", "ok", f"{config.scale.protocol} scale on {config.scale.port}: {rate:.1f} samples/s, "
               f"noise {noise:.3f} g (sd)" + (f", serial {scale.identity}" if scale.identity else ""))
    if rate < TICK_HZ:
        report.add("scale", "warn", f"{rate:.1f} samples/s is slower than the {TICK_HZ:g} Hz loop: each sample is "
                   f"held for ~{TICK_HZ / max(rate, 1e-9):.1f} ticks",
                   "raise the scale's output rate or baud (MT-SICS: interface settings; HX711: 80 SPS mode)")
    if math.isfinite(noise) and noise > NOISY_SCALE_G:
        report.add("scale", "warn", f"the reading is noisy ({noise:.2f} g sd while still)",
                   "keep the scale still and out of drafts; check its filter setting")


def _check_imu(config: RigConfig, report: DoctorReport) -> None:
    src = SerialImuAngleSource(config.resolved_angle_source())
    try:
        src.connect()
        angle = src.read_angle_deg()
    except RigFault as e:
        report.add("angle_source", "fail", str(e), e.hint)
        return
    finally:
        src.close()
    report.add("angle_source", "ok", f"IMU on {src.config.port}: {angle:.1f} deg from upright")
