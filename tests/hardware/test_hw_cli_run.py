"""`pour run --rig hardware` end to end: the real SDK and pyserial against emulated devices."""

from __future__ import annotations

import json

import numpy as np
import pytest
from emulators.rig import emulated_rig

from pourcli.containers import load_library
from pourcli.sessions import read_trial
from pourcli.task import PourTask


def test_pour_run_on_emulated_hardware(pour_cli, tmp_path):
    lib = load_library()
    task = PourTask(lib.container("red-cup"), lib.material("water"), initial_g=400.0, target_g=60.0)
    with emulated_rig(2, task, tmp_path) as (config, motor, _, world):
        code, out, err = pour_cli("run", "--rig", "hardware", "--config", str(config.path), "--target", "60",
                                  "--initial", "400", "--policy", "switch-fast", "--json")
        doc = json.loads(out)
        assert doc["status"] == "ok", doc["status_reason"]
        assert code == 0, err
        trial = read_trial(doc["trial"])
        assert trial.rig == "hardware"
        assert doc["late_ticks"] == trial.extra["late_ticks"]  # the host's pauses are in the result
        # the scale is all a real rig knows: no truth beside it
        assert doc["true_poured_ml"] is None and doc["true_error_ml"] is None
        assert np.isnan(trial.true_poured_g) and len(trial.true_poured_tick_g) == 0
        assert doc["poured_g"] == pytest.approx(world.scale_g() - world.cup_g, abs=1.0)
        assert abs(world.tilt_deg()) < 1.5 and not motor.torque_on
