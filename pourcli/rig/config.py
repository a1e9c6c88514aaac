"""The rig configuration: which ports the motor, the scale and the angle source are on, and the
stored scale calibration.

One TOML file, given with `--config FILE` or found at the default per user
(`$POUR_RIG_CONFIG`, else `$XDG_CONFIG_HOME/pourcli/rig.toml`, else `~/.config/pourcli/rig.toml`):

    [motor]
    port = "/dev/ttyUSB0"
    baud = 1000000
    id = 1
    protocol = 2          # 1 (MX-64, model 310) or 2 (MX-64(2.0), model 311)
    direction = 1         # 1 or -1: which way of turning tilts toward pouring
    # upright_deg = 12.5  # motor angle of the upright container; absent = the angle at connect

    [scale]
    port = "/dev/ttyUSB1"
    baud = 9600
    protocol = "mt-sics"  # or "stream": one number per line (HX711 boards)

    [angle_source]        # for `pour record --demonstrator hardware`
    kind = "dynamixel"    # the motor with torque off as a passive encoder, or "imu" (angles, one per line)

    [loop]
    overrun_ms = 100      # a control tick later than this is late: counted; see max_drift_deg
    max_drift_deg = 3.0   # a late tick faults the pour when the angle may have drifted further

    [sim]                 # the simulated rig
    scale = "ft-sensor"   # its scale class: ft-sensor, lab-balance, load-cell (10/s), load-cell-80

    [calibration.hardware]  # raw reading -> grams: c0 + c1*raw + c2*raw^2 ...
    coefficients = [0.0, 1.0]

    [calibration.sim.lab-balance]  # a simulated scale class's, as `pour calibrate --scale` stores it
    coefficients = [0.0, 1.0]     # one table per class; a class without one reads raw

A file from before the per-class tables holds one `[calibration.sim]` with `scale = "CLASS"` (absent:
the default class): it is read as that class's, and rewritten as its table by the next calibration.

Every section is optional; a missing one only matters to the command that needs it.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

from pourcli import file_lock
from pourcli.errors import BadInput, OperationFailed
from pourcli.rig.sim.scale import DEFAULT_SCALE_CLASS, SCALE_CLASSES
from pourcli.sessions import RIG_KINDS

SCALE_PROTOCOLS = ("mt-sics", "stream")
ANGLE_SOURCE_KINDS = ("dynamixel", "imu")


class RigConfigError(BadInput):
    """A rig configuration that is missing, unreadable or malformed (bad input: exit code 2)."""


class ImplausibleCalibration(RigConfigError):
    """A stored calibration that no scale has: refused where it would apply, replaced by calibrating."""


@dataclass(frozen=True)
class MotorConfig:
    port: str
    baud: int = 57600
    id: int = 1
    protocol: int = 2
    direction: int = 1
    upright_deg: float | None = None
    return_delay_us: int = 0  # the motor answers this long after a packet (default 500 us)
    sdk_latency_ms: float = 2.0  # dynamixel_sdk LATENCY_TIMER: reply timeout = 2x this + wire time + 2 ms
    retries: int = 2  # extra attempts after a failed exchange (each one is counted)
    watchdog_ms: int = 200  # Protocol 2.0 Bus Watchdog: the motor stops if no packet comes for this long


@dataclass(frozen=True)
class ScaleConfig:
    port: str
    baud: int = 9600
    protocol: str = "mt-sics"
    stale_s: float = 0.5  # no sample for this long during a pour is a fault


@dataclass(frozen=True)
class AngleSourceConfig:
    kind: str = "dynamixel"
    port: str = ""  # for "dynamixel": empty = the [motor] port
    baud: int = 0  # 0 = the [motor] baud (dynamixel) or 115200 (imu)
    id: int = 0  # 0 = the [motor] id
    protocol: int = 0  # 0 = the [motor] protocol
    direction: int = 0  # 0 = the [motor] direction
    upright_deg: float | None = None


@dataclass(frozen=True)
class ScaleCalibration:
    """raw reading -> grams as a polynomial: grams = sum(c[i] * raw**i)."""

    coefficients: tuple[float, ...] = (0.0, 1.0)
    fitted_at: str = ""  # ISO 8601, when `pour calibrate` fitted it
    note: str = ""
    scale_class: str = ""  # the simulated rig's: the scale class it was fitted on ("" on hardware)

    def apply(self, raw: Any) -> Any:
        """Grams for a raw value or a numpy array of them (Horner's scheme)."""
        acc = raw * 0.0 + self.coefficients[-1]
        for c in reversed(self.coefficients[:-1]):
            acc = acc * raw + c
        return acc

    __call__ = apply  # a rig takes it as its raw -> grams function, and records its coefficients


@dataclass(frozen=True)
class LoopSettings:
    overrun_ms: float = 100.0  # a tick later than this is late (see LoopConfig.overrun_s)
    max_drift_deg: float = 3.0  # |omega| x lateness past this faults the pour (see LoopConfig.max_drift_deg)


@dataclass(frozen=True)
class SimSettings:
    scale: str = DEFAULT_SCALE_CLASS  # a class of rig.sim.scale.SCALE_CLASSES; `--scale` overrides it


@dataclass(frozen=True)
class RigConfig:
    motor: MotorConfig | None = None
    scale: ScaleConfig | None = None
    angle_source: AngleSourceConfig | None = None
    calibration: dict[str, ScaleCalibration] = field(default_factory=dict)  # "hardware": the bench scale's
    path: Path | None = None  # the file it was read from (None: no file)
    loop: LoopSettings = field(default_factory=LoopSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    sim_calibrations: dict[str, ScaleCalibration] = field(default_factory=dict)  # scale class -> its fit
    # Stored fits that are no scale's, by where they apply ("hardware", "sim.CLASS"): why each is refused.
    refused_calibrations: dict[str, str] = field(default_factory=dict)

    def calibration_for(self, rig_kind: str, scale_class: str | None = None) -> ScaleCalibration:
        """The stored calibration of a rig kind, identity when none is stored.

        On the simulated rig each scale class has its own (`scale_class`; None = `[sim] scale`): a
        class without one reads raw, see `calibration_note`.
        """
        cal = self.stored_calibration(rig_kind, scale_class)
        return ScaleCalibration() if cal is None else cal

    def stored_calibration(self, rig_kind: str, scale_class: str | None = None) -> ScaleCalibration | None:
        """The stored calibration that applies to this scale, or None; ImplausibleCalibration when the
        one stored is no scale's (only there: the other scales' work, and `pour calibrate` replaces it)."""
        if why := self.refused_calibration(rig_kind, scale_class):
            raise ImplausibleCalibration(why)
        if rig_kind == "sim":
            return self.sim_calibrations.get(scale_class or self.sim.scale)
        return self.calibration.get(rig_kind)

    def refused_calibration(self, rig_kind: str, scale_class: str | None = None) -> str:
        """Why the stored calibration of this scale is refused ("" when it is not)."""
        key = f"sim.{scale_class or self.sim.scale}" if rig_kind == "sim" else rig_kind
        return self.refused_calibrations.get(key, "")

    def calibration_note(self, rig_kind: str, scale_class: str | None = None) -> str:
        """Why this simulated scale class reads uncalibrated while others are calibrated ("" when it is
        calibrated, or no class is)."""
        if rig_kind != "sim" or not self.sim_calibrations or self.stored_calibration(rig_kind, scale_class):
            return ""
        wanted = scale_class or self.sim.scale
        fitted = sorted(self.sim_calibrations)
        classes = (f"{fitted[0]} scale class" if len(fitted) == 1
                   else f"{', '.join(fitted[:-1])} and {fitted[-1]} scale classes")
        return (f"note: the stored scale calibrations were fitted on the {classes}, so the {wanted} scale "
                f"reads uncalibrated (`pour calibrate --scale {wanted}` fits it)")

    def uncalibrated_note(self, rig_kind: str, scale_class: str | None = None) -> str:
        """What learning from this scale means when no calibration is stored for it ("" when one is)."""
        if rig_kind != "sim" or self.stored_calibration(rig_kind, scale_class) is not None:
            return ""
        return ("note: the scale is not calibrated, so practices are scored by its raw reading and a fine-tune "
                "learns that reading's error as the truth (`pour calibrate` first fits it)")

    def require_motor(self) -> MotorConfig:
        if self.motor is None:
            raise RigConfigError(f"no [motor] section in {self._where()}")
        return self.motor

    def require_scale(self) -> ScaleConfig:
        if self.scale is None:
            raise RigConfigError(f"no [scale] section in {self._where()}")
        return self.scale

    def resolved_angle_source(self) -> AngleSourceConfig:
        """The angle source with its blanks filled from [motor] (a Dynamixel on the motor's bus by default)."""
        src = self.angle_source or AngleSourceConfig()
        if src.kind == "imu":
            if not src.port:
                raise RigConfigError(f"[angle_source] kind = \"imu\" needs a port in {self._where()}")
            return AngleSourceConfig("imu", src.port, src.baud or 115200, 0, 0, src.direction or 1, src.upright_deg)
        motor = self.motor
        if motor is None and not src.port:
            raise RigConfigError(f"no [angle_source] port and no [motor] section in {self._where()}")
        return AngleSourceConfig(
            kind="dynamixel",
            port=src.port or motor.port,
            baud=src.baud or (motor.baud if motor else 57600),
            id=src.id or (motor.id if motor else 1),
            protocol=src.protocol or (motor.protocol if motor else 2),
            direction=src.direction or (motor.direction if motor else 1),
            upright_deg=src.upright_deg if src.upright_deg is not None else (motor.upright_deg if motor else None),
        )

    def check_ports_exist(self, ports: dict[str, str]) -> None:
        """RigConfigError naming the first device whose serial port is not there (URLs are not checked)."""
        for device, port in ports.items():
            if port and "://" not in port and not Path(port).exists():
                raise RigConfigError(f"the {device} port {port} does not exist (see `pour ports`; set it in "
                                     f"{self._where()})")

    def _where(self) -> str:
        return str(self.path) if self.path else "the rig configuration (none found; pass --config FILE)"


def default_config_path() -> Path:
    if os.environ.get("POUR_RIG_CONFIG"):
        return Path(os.environ["POUR_RIG_CONFIG"])
    base = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return base / "pourcli" / "rig.toml"


def load_rig_config(path: str | Path | None = None) -> RigConfig:
    """Read the rig configuration. `None` = the default file, or an empty config when it does not exist."""
    if path is None:
        path = default_config_path()
        check_config_path(path)
        if not path.is_file():
            return RigConfig()
    path = Path(path)
    if str(path) != os.devnull:  # (`--config /dev/null`: no configuration, as a file of nothing)
        check_config_path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RigConfigError(f"rig configuration {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise RigConfigError(f"cannot read rig configuration {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise RigConfigError(f"{path}: not valid TOML ({e})") from None
    return _parse(data, path)


def check_config_path(path: Path) -> None:
    """A rig configuration path that names a folder, a device or a pipe (reading one may block for good,
    and storing a calibration would replace it with a file), or a file inside a file, is bad input."""
    if (path.exists() and not path.is_file()) or (not path.exists() and path.parent.exists()
                                                  and not path.parent.is_dir()):
        what = "a folder, not a file" if path.is_dir() else "not a regular file" if path.exists() else "not a file"
        raise RigConfigError(f"the rig configuration {path} is {what} (check --config or POUR_RIG_CONFIG)")


def check_config_writable(path: str | Path | None, rig_kind: str = "sim", scale_class: str = "") -> Path:
    """The file a calibration will be stored in, checked before anything is measured: writable,
    and in a form the calibration's table can be rewritten in (a placeholder fit tried on it)."""
    target = _calibration_file(path)
    check_config_path(target)
    if target.is_file():
        _with_calibration(_read_config_text(target), target, rig_kind, ScaleCalibration(scale_class=scale_class))
    folder = target.parent
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is None or not existing.is_dir() or not os.access(existing, os.W_OK):
        raise RigConfigError(f"cannot store the calibration in {target}: {existing or folder} is not writable")
    if target.exists() and not os.access(target, os.W_OK):
        raise RigConfigError(f"cannot store the calibration in {target}: the file is not writable")
    return target


def _parse(data: dict[str, Any], path: Path) -> RigConfig:
    unknown = set(data) - {"motor", "scale", "angle_source", "calibration", "loop", "sim"}
    if unknown:
        raise RigConfigError(f"{path}: unknown section(s) {', '.join(sorted(unknown))}")
    motor = _section(MotorConfig, data.get("motor"), "motor", path)
    scale = _section(ScaleConfig, data.get("scale"), "scale", path)
    angle = _section(AngleSourceConfig, data.get("angle_source"), "angle_source", path)
    if motor is not None:
        _check(motor.protocol in (1, 2), path, "[motor] protocol must be 1 or 2")
        _check(motor.direction in (1, -1), path, "[motor] direction must be 1 or -1")
        _check(0 <= motor.id <= 252, path, "[motor] id must be 0..252")
        _check(motor.baud > 0 and motor.retries >= 0, path, "[motor] baud must be > 0 and retries >= 0")
        _check(0 <= motor.return_delay_us <= 508, path, "[motor] return_delay_us must be 0..508")
        _check(0 < motor.sdk_latency_ms <= 100, path, "[motor] sdk_latency_ms must be in (0, 100]")
        _check(0 <= motor.watchdog_ms <= 127 * 20, path, "[motor] watchdog_ms must be 0..2540 (0 = off)")
        _check("://" not in motor.port, path, "[motor] port: the Dynamixel SDK opens a serial device, not a URL")
    if scale is not None:
        _check(scale.protocol in SCALE_PROTOCOLS, path, f"[scale] protocol must be one of {', '.join(SCALE_PROTOCOLS)}")
        _check(scale.baud > 0 and scale.stale_s > 0, path, "[scale] baud and stale_s must be > 0")
    if angle is not None:
        kinds = ", ".join(ANGLE_SOURCE_KINDS)
        _check(angle.kind in ANGLE_SOURCE_KINDS, path, f"[angle_source] kind must be one of {kinds}")
        _check(angle.direction in (0, 1, -1), path, "[angle_source] direction must be 1 or -1")
        _check(angle.kind != "dynamixel" or "://" not in angle.port, path,
               "[angle_source] port: a Dynamixel angle source is opened by the Dynamixel SDK, a serial device, "
               "not a URL")
    for name, section in (("motor", motor), ("scale", scale)):  # (an angle source's "" is the motor's port)
        _check(section is None or bool(section.port.strip()), path, f"[{name}] port must name the device")
    _check_own_ports(motor, scale, angle, path)
    loop = _section(LoopSettings, data.get("loop"), "loop", path) or LoopSettings()
    # Past these a late tick is never late, or a drift never too far: the overrun fault switched off.
    _check(0 < loop.overrun_ms <= MAX_OVERRUN_MS, path, f"[loop] overrun_ms must be in (0, {MAX_OVERRUN_MS:g}]")
    _check(0 < loop.max_drift_deg <= MAX_DRIFT_DEG, path, f"[loop] max_drift_deg must be in (0, {MAX_DRIFT_DEG:g}]")
    sim = _section(SimSettings, data.get("sim"), "sim", path) or SimSettings()
    _check(sim.scale in SCALE_CLASSES, path,
           f"[sim] scale {sim.scale!r} is not a scale class (known: {', '.join(SCALE_CLASSES)})")
    calibrations, sim_calibrations, refused = _calibrations(data.get("calibration", {}), path)
    return RigConfig(motor, scale, angle, calibrations, path, loop, sim, sim_calibrations, refused)


MAX_OVERRUN_MS = 1000.0  # a tick a second late is an overrun on any rig
MAX_DRIFT_DEG = 30.0  # a container may have drifted this far unwatched: a fault, whatever the rig


def _section(cls: type, raw: Any, name: str, path: Path) -> Any:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise RigConfigError(f"{path}: [{name}] must be a table")
    known = {f.name: f for f in fields(cls)}
    unknown = set(raw) - set(known)
    if unknown:
        raise RigConfigError(f"{path}: unknown key(s) in [{name}]: {', '.join(sorted(unknown))}")
    required = [n for n, f in known.items() if f.default is MISSING and f.default_factory is MISSING and n not in raw]
    if required:
        raise RigConfigError(f"{path}: [{name}] needs {', '.join(required)}")
    values = {}
    for key, value in raw.items():
        values[key] = _coerce(value, known[key].type, f"[{name}] {key}", path)
    return cls(**values)


def _coerce(value: Any, type_name: Any, what: str, path: Path) -> Any:
    """Check a TOML value against the dataclass field type (given as a string under postponed annotations)."""
    t = str(type_name)
    if t == "str" and isinstance(value, str):
        return value
    if t == "int" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if t in ("float", "float | None") and isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise RigConfigError(f"{path}: {what} must be finite")
        return float(value)
    raise RigConfigError(f"{path}: {what} has the wrong type ({type(value).__name__}, expected {t})")


def _calibrations(raw: Any, path: Path) -> tuple[dict[str, ScaleCalibration], dict[str, ScaleCalibration],
                                                  dict[str, str]]:
    """The hardware scale's calibration (by rig kind), the simulated scale classes' (by class), and
    why those that are no scale's are refused (by "hardware" or "sim.CLASS")."""
    if not isinstance(raw, dict):
        raise RigConfigError(f"{path}: [calibration] must be a table of [calibration.<rig kind>]")
    out: dict[str, ScaleCalibration] = {}
    sim: dict[str, ScaleCalibration] = {}
    refused: dict[str, str] = {}
    for kind, section in raw.items():
        if kind not in RIG_KINDS or not isinstance(section, dict):
            raise RigConfigError(f"{path}: [calibration.{kind}]: the rig kind must be one of {', '.join(RIG_KINDS)}")
        if kind == "hardware":
            if "scale" in section:
                raise RigConfigError(f"{path}: [calibration.hardware] scale: only the simulated rig's calibration "
                                     "names a scale class (the hardware scale is the one in [scale])")
            _read_fit(out, refused, section, "[calibration.hardware]", path)
        else:
            sim = _sim_calibrations(section, path, refused)
    return out, sim, refused


def _read_fit(out: dict[str, ScaleCalibration], refused: dict[str, str], section: dict[str, Any], where: str,
              path: Path, scale_class: str = "") -> None:
    """The fit of `section` into out (by its class, or "hardware"), or why it is refused into refused
    (by "sim.CLASS" or "hardware") when it is no scale's."""
    key, refused_key = scale_class or "hardware", f"sim.{scale_class}" if scale_class else "hardware"
    try:  # (a class's table read after a legacy [calibration.sim] fit of the same class replaces it)
        out[key] = _calibration(section, where, path, scale_class)
        refused.pop(refused_key, None)
    except ImplausibleCalibration as e:
        refused[refused_key] = str(e)
        out.pop(key, None)


# A calibration's gain, in grams per raw unit: from an HX711's counts (~1e-3 g each for a 5 kg cell)
# to a reading in kilograms (1000 g each), with a decade's margin either side.
GAIN_RANGE = (1e-5, 1e4)
MAX_COEFFICIENT = 1e6  # of any term: no scale has a larger one (and large raw values overflow with it)
PLAUSIBLE_SPAN_G = 2000.0  # the loads a pour's scale reads about its zero: a receiver and what is poured
MAX_NONLINEARITY = 0.5  # of the linear reading: the higher terms' share anywhere over that span
PLAUSIBLE = (f"the gain must be {GAIN_RANGE[0]:g} to {GAIN_RANGE[1]:g} g per raw unit, no coefficient beyond "
             f"{MAX_COEFFICIENT:g}, and within {PLAUSIBLE_SPAN_G:g} g of zero the reading must rise with the load "
             f"and its higher terms stay under {MAX_NONLINEARITY:.0%} of the linear one")


def plausible_coefficients(coeffs: Sequence[float]) -> bool:
    """A scale's raw -> grams polynomial: a gain too small reads as good as nothing (a pour would empty
    the source), a coefficient too large overflows on a large raw value, and a polynomial whose
    higher terms dominate (or that falls) over the loads of a pour reads nonsense there."""
    gain = coeffs[1]
    if not (GAIN_RANGE[0] <= gain <= GAIN_RANGE[1] and max(abs(c) for c in coeffs) <= MAX_COEFFICIENT):
        return False
    def higher(raw: float) -> float:
        return sum(c * raw**n for n, c in enumerate(coeffs) if n >= 2)

    zero, half_span = -coeffs[0] / gain, PLAUSIBLE_SPAN_G / gain  # the raw reading of no load (about), the span
    try:
        for k in range(-100, 101):
            raw = zero + half_span * k / 100
            slope = sum(n * c * raw ** (n - 1) for n, c in enumerate(coeffs) if n >= 1)
            if slope <= 0 or abs(higher(raw) - higher(zero)) > MAX_NONLINEARITY * abs(gain * (raw - zero)):
                return False
    except OverflowError:  # a polynomial of many terms: no scale's
        return False
    return True


def _sim_calibrations(section: dict[str, Any], path: Path, refused: dict[str, str]) -> dict[str, ScaleCalibration]:
    """`[calibration.sim.CLASS]` tables, and a `[calibration.sim]` fit of before them (its `scale`)."""
    out: dict[str, ScaleCalibration] = {}
    if "coefficients" in section:
        _read_fit(out, refused, _single_table(section), "[calibration.sim]", path, _single_sim_class(section, path))
    for cls, table in section.items():
        if not isinstance(table, dict):
            if "coefficients" not in section:
                raise RigConfigError(f"{path}: [calibration.sim] {cls}: the simulated scale's calibrations are "
                                     "tables [calibration.sim.CLASS]")
            continue
        if cls not in SCALE_CLASSES:
            raise RigConfigError(f"{path}: [calibration.sim.{cls}]: {cls!r} is not a scale class "
                                 f"(known: {', '.join(SCALE_CLASSES)})")
        _read_fit(out, refused, table, f"[calibration.sim.{cls}]", path, cls)
    return out


def _single_sim_fit(section: dict[str, Any], path: Path) -> ScaleCalibration | None:
    """The one fit a `[calibration.sim]` of before the per-class tables holds itself (None: none),
    as it is: a rewrite carries it over to its class's table, refused there too if it is no scale's."""
    if "coefficients" not in section:
        return None
    cls, single = _single_sim_class(section, path), _single_table(section)
    try:
        return _calibration(single, "[calibration.sim]", path, cls)
    except ImplausibleCalibration:
        return ScaleCalibration(tuple(float(c) for c in single["coefficients"]), str(single.get("fitted_at", "")),
                                str(single.get("note", "")), cls)


def _single_table(section: dict[str, Any]) -> dict[str, Any]:
    """The keys of the one fit a `[calibration.sim]` of before the per-class tables holds itself."""
    return {k: v for k, v in section.items() if not isinstance(v, dict)}


def _single_sim_class(section: dict[str, Any], path: Path) -> str:
    """The class of the one fit a `[calibration.sim]` of before the per-class tables holds itself: its
    `scale` (absent: the default class)."""
    cls = section.get("scale", DEFAULT_SCALE_CLASS)
    if not isinstance(cls, str) or cls not in SCALE_CLASSES:
        raise RigConfigError(f"{path}: [calibration.sim] scale {cls!r} is not a scale class "
                             f"(known: {', '.join(SCALE_CLASSES)})")
    return cls


def _calibration(section: dict[str, Any], where: str, path: Path, scale_class: str = "") -> ScaleCalibration:
    coeffs = section.get("coefficients")
    if (
        not isinstance(coeffs, list)
        or not coeffs
        or not all(isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in coeffs)
    ):
        raise RigConfigError(f"{path}: {where} coefficients must be a non-empty list of numbers")
    if len(coeffs) < 2 or coeffs[1] <= 0:
        # a scale that reads less (or nothing) for more load would let a pour run until the source is empty
        raise ImplausibleCalibration(f"{path}: {where} coefficients must read more grams for more load (the "
                                     f"second, the gain, must be positive; got {coeffs}): calibrate again with "
                                     "`pour calibrate`")
    if not plausible_coefficients(coeffs):
        raise ImplausibleCalibration(f"{path}: {where} coefficients {coeffs} are no scale's ({PLAUSIBLE}): "
                                     "calibrate again with `pour calibrate`")
    return ScaleCalibration(tuple(float(c) for c in coeffs), str(section.get("fitted_at", "")),
                            str(section.get("note", "")), scale_class)


def _check_own_ports(motor: MotorConfig | None, scale: ScaleConfig | None, angle: AngleSourceConfig | None,
                     path: Path) -> None:
    """Each device on a port of its own: a scale on the motor's port sent its commands down the
    Dynamixel bus with the torque on. (A Dynamixel angle source may share the motor's bus.)"""
    named = [("motor", motor.port if motor else ""), ("scale", scale.port if scale else ""),
             ("angle_source", angle.port if angle else "")]
    ports = {name: port.strip().lower() if "://" in port else os.path.realpath(port.strip())
             for name, port in named if port.strip()}
    shared_bus_ok = angle is not None and angle.kind == "dynamixel"
    for a, b in (("motor", "scale"), ("scale", "angle_source"), ("motor", "angle_source")):
        if a in ports and ports.get(b) == ports[a] and not (shared_bus_ok and (a, b) == ("motor", "angle_source")):
            raise RigConfigError(f"{path}: [{a}] and [{b}] name the same port ({dict(named)[b]}): "
                                 f"each device needs its own")


def _check(ok: bool, path: Path, message: str) -> None:
    if not ok:
        raise RigConfigError(f"{path}: {message}")


# -- the simulated scale's class ----------------------------------------------------------------


def resolve_scale_class(rig_kind: str, flag: str | None, path: str | Path | None = None, *,
                        hardware_by: str = "--rig hardware") -> str | None:
    """The scale class a pour on `rig_kind` uses: `--scale`, else `[sim] scale`, else the default.

    None on hardware, whose scale is the one on the bench ([scale] of the rig configuration);
    `--scale` there is bad input, whose message names what chose the hardware (`hardware_by`). An
    unknown class is bad input too (RigConfigError, exit 2).
    """
    if rig_kind == "hardware":
        if flag is not None:
            raise RigConfigError(f"--scale picks the simulated scale; with {hardware_by} the scale is the one "
                                 "in [scale] of the rig configuration")
        return None
    if flag is not None:
        if flag not in SCALE_CLASSES:
            raise RigConfigError(f"unknown scale class {flag!r} (known: {', '.join(SCALE_CLASSES)})")
        return flag
    return load_rig_config(path).sim.scale


# -- the stored calibration -------------------------------------------------------------------


def save_calibration(rig_kind: str, calibration: ScaleCalibration, path: str | Path | None = None) -> Path:
    """Store the calibration of `rig_kind` in the rig configuration, creating the file if needed.

    Only its table is rewritten (`[calibration.hardware]`, or the simulated scale class's
    `[calibration.sim.CLASS]`: the other classes keep theirs); the rest of the file (and its
    comments) is kept as it was. The file is replaced atomically. Returns its path.
    """
    if not calibration.coefficients or not all(math.isfinite(c) for c in calibration.coefficients):
        raise RigConfigError("a calibration needs finite coefficients")
    path = _calibration_file(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # Read, rewritten and replaced under a lock: two calibrations at once each kept only their own table.
        with file_lock.exclusive(path.with_name(f".{path.name}.lock")):
            new_text = _with_calibration(_read_config_text(path) if path.is_file() else "", path, rig_kind,
                                         calibration)
            tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
            try:
                tmp.write_text(new_text)
                os.replace(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)
    except OSError as e:  # (a write onto a full disk names no file)
        table = f"calibration.sim.{calibration.scale_class or DEFAULT_SCALE_CLASS}" if rig_kind == "sim" \
            else f"calibration.{rig_kind}"
        fit = " ".join(_calibration_lines(table, calibration)[:2])  # the measurement is not lost: it is here
        which = f" ({e.filename})" if e.filename and Path(e.filename) != path else ""  # (its lock, its temporary)
        raise CalibrationNotStored(f"cannot store the calibration in {path}: {e.strerror or e}{which}; the file is "
                                   f"as it was; the fit, to add by hand: {fit}") from None
    return path


class CalibrationNotStored(OperationFailed):
    """The rig configuration could not be written (exit code 1)."""


def _calibration_file(path: str | Path | None) -> Path:
    """The rig configuration a calibration goes to; a symbolic link is followed (replacing the link
    with a file would leave the file it names as it was)."""
    target = Path(path) if path is not None else default_config_path()
    return Path(os.path.realpath(target)) if target.is_symlink() else target


def _read_config_text(path: Path) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise RigConfigError(f"cannot read the rig configuration {path}: {getattr(e, 'strerror', None) or e}") from None


def _with_calibration(text: str, path: Path, rig_kind: str, calibration: ScaleCalibration) -> str:
    """The configuration `text` with the calibration table of `rig_kind` replaced by `calibration`."""
    if rig_kind not in RIG_KINDS:
        raise RigConfigError(f"unknown rig kind {rig_kind!r} (one of {', '.join(RIG_KINDS)})")
    if rig_kind == "sim":
        scale_class = calibration.scale_class or DEFAULT_SCALE_CLASS
        single, tables = _stored_sim_calibrations(text, path)
        kept, sections = text, []
        if single is not None:  # the one fit of before: rewritten as its class's table unless replaced
            kept = _without_table(kept, "calibration.sim")
            if single.scale_class not in (scale_class, *tables):
                sections.append(_calibration_lines(f"calibration.sim.{single.scale_class}", single))
        kept = _without_table(kept, f"calibration.sim.{scale_class}").rstrip("\n")
        sections.append(_calibration_lines(f"calibration.sim.{scale_class}", calibration))
    else:
        kept = _without_table(text, f"calibration.{rig_kind}").rstrip("\n")
        sections = [_calibration_lines(f"calibration.{rig_kind}", calibration)]
    new_text = "\n\n".join(([kept] if kept else []) + ["\n".join(lines) for lines in sections]) + "\n"
    try:
        tomllib.loads(new_text)  # never write a file we could not read back
    except tomllib.TOMLDecodeError:
        raise RigConfigError(f"{path}: its [calibration] is written with dotted keys or inline tables, which "
                             "pourcli cannot rewrite: write each fit as a table, [calibration.hardware] or "
                             "[calibration.sim.CLASS]") from None
    return new_text


def _calibration_lines(name: str, calibration: ScaleCalibration) -> list[str]:
    coeffs = ", ".join(repr(float(c)) for c in calibration.coefficients)
    lines = [f"[{name}]", f"coefficients = [{coeffs}]"]
    if calibration.fitted_at:
        lines.append(f"fitted_at = {_toml_string(calibration.fitted_at)}")
    if calibration.note:
        lines.append(f"note = {_toml_string(calibration.note)}")
    return lines


def _stored_sim_calibrations(text: str, path: Path) -> tuple[ScaleCalibration | None, set[str]]:
    """The one `[calibration.sim]` fit of a file from before the per-class tables (None: it holds
    none), and the classes that have a `[calibration.sim.CLASS]` table."""
    try:
        calibrations = tomllib.loads(text).get("calibration", {})
    except tomllib.TOMLDecodeError as e:
        raise RigConfigError(f"{path}: not valid TOML ({e})") from None
    section = calibrations.get("sim", {}) if isinstance(calibrations, dict) else None
    if not isinstance(section, dict):
        return None, set()
    return _single_sim_fit(section, path), {cls for cls, table in section.items() if isinstance(table, dict)}


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")


def _without_table(text: str, name: str) -> str:
    """`text` with the table `[name]` (its header and lines up to the next header) removed."""
    out, skipping = [], False
    for line in text.splitlines(keepends=True):
        m = _HEADER.match(line)
        if m:
            skipping = m.group(1).replace('"', "").replace(" ", "") == name
        if not skipping:
            out.append(line)
    return "".join(out)


def _toml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
