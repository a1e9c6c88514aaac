"""`pour calibrate --rig hardware` end to end: an MT-SICS balance with a known quadratic nonlinearity.

The operator's part (put a mass on, press Enter) is played on stdin: each line confirms that the
next mass now stands on the emulated platform. The stored `[calibration.hardware]` must take the
nonlinearity out, and a `HardwareRig` built from the same file must apply it.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from emulators.dynamixel import DynamixelEmulator
from emulators.rig import rig_toml
from emulators.scale import MtSicsEmulator

from pourcli.rig.config import load_rig_config
from pourcli.rig.hardware import HardwareRig

MASSES_G = (100.0, 200.0, 500.0)
OFFSET_G, GAIN, CURVE_PER_G = 7.5, 0.985, 1.2e-5  # the load cell: 3 g of curvature at 500 g
NOISE_G = 0.02


class Platform:
    """What stands on the balance, and what the balance reads for it: offset + gain*m + curve*m^2 + noise."""

    def __init__(self) -> None:
        self.load_g = 250.0  # something left on it from before: the tare must wait for the operator
        self.rng = np.random.default_rng(7)

    @staticmethod
    def reading(load_g: float) -> float:
        return OFFSET_G + GAIN * load_g + CURVE_PER_G * load_g**2

    def __call__(self) -> float:
        return self.reading(self.load_g) + self.rng.normal(0.0, NOISE_G)


class OperatorAtStdin:
    """The operator: each line read is one Enter press, after putting the next load on the platform."""

    def __init__(self, platform: Platform, loads: list[float]) -> None:
        self.platform, self.loads = platform, list(loads)
        self.confirmed: list[float] = []

    def readline(self) -> str:
        if not self.loads:
            return ""  # the operator left: stdin ends
        self.platform.load_g = self.loads.pop(0)
        self.confirmed.append(self.platform.load_g)
        return "\n"

    def isatty(self) -> bool:
        return False


def test_hardware_calibration_takes_out_the_load_cells_curvature(pour_cli, tmp_path, monkeypatch):
    platform = Platform()
    with DynamixelEmulator(protocol=2) as motor, MtSicsEmulator(platform, rate_hz=50) as scale:
        config = rig_toml(tmp_path, motor.port, scale.port)
        operator = OperatorAtStdin(platform, [0.0, *MASSES_G])
        monkeypatch.setattr(sys, "stdin", operator)
        args = ["calibrate", "--rig", "hardware", "--config", str(config), "--json"]
        code, out, err = pour_cli(*args, *[a for m in MASSES_G for a in ("--mass", f"{m:g}")])
        assert code == 0, err
        assert operator.confirmed == [0.0, *MASSES_G]  # tare first, then each mass, each confirmed
        assert "take everything off the scale" in err and "put 500 g on the scale" in err
        doc = json.loads(out)
        assert doc["rig"] == "hardware" and doc["chosen"] == "quadratic", doc["reason"]
        assert doc["before"]["max_abs_g"] > 4.0  # uncalibrated: offset aside, gain and curve are grams off
        assert doc["linear"]["max_abs_g"] > 0.3  # a straight line cannot follow the curve
        assert doc["quadratic"]["max_abs_g"] < 0.1

        stored = load_rig_config(config)
        assert stored.motor is not None and stored.scale is not None  # the rest of the file is kept
        cal = stored.calibration["hardware"]
        assert tuple(doc["coefficients"]) == pytest.approx(cal.coefficients)
        loads = np.linspace(0.0, 500.0, 11)
        grams = cal.apply(np.array([Platform.reading(m) for m in loads]))
        assert np.allclose(grams, loads, atol=0.1)  # zero at the empty scale, the curvature taken out

        # A later pour's rig reads grams through the stored calibration.
        platform.load_g = 300.0
        with HardwareRig(stored) as rig:
            rig.clock.sleep_until(rig.clock.now() + 0.2)
            weight = rig.read().weight_g
        assert len(weight) >= 5
        assert float(np.mean(weight)) == pytest.approx(300.0, abs=0.1)
        assert Platform.reading(300.0) - 300.0 > 3.0  # what it would read uncalibrated


def test_hardware_calibration_stops_when_stdin_ends_before_a_mass_is_confirmed(pour_cli, tmp_path, monkeypatch):
    platform = Platform()
    with MtSicsEmulator(platform, rate_hz=50) as scale:
        config = rig_toml(tmp_path, "/dev/null", scale.port)
        monkeypatch.setattr(sys, "stdin", OperatorAtStdin(platform, [0.0]))
        code, out, err = pour_cli("calibrate", "--rig", "hardware", "--config", str(config), "--mass", "100")
        assert code == 2
        assert "stdin ended before the operator confirmed: put 100 g on the scale" in err
        assert "Traceback" not in err
        assert "calibration" not in config.read_text()  # nothing stored
        assert scale.commands[-1] == "@"  # the scale was closed: its stream stopped
