"""The digital-twin workflow end to end, against a "real" rig that is not the simulator's default.

The real rig: the hardware emulators (a Dynamixel with a velocity lag, an MT-SICS balance at 50 Hz)
on the simulator's physics with parameters of their own (`RealRig`: a sharper lip, more capillary
hold-back, a higher drop, a slow balance with a 0.1 s delay behind its filter). The workflow: record pours
with M0 through `pour run --rig hardware` -> `pour twin fit` -> `pour gssp --twin` fine-tunes M0
in the twin -> the new model pours on the real rig, with a smaller error than M0.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from emulators.dynamixel import DynamixelEmulator
from emulators.rig import write_config
from emulators.rig_world import RealRig, RigWorld
from emulators.scale import MtSicsEmulator

from pourcli.containers import load_library
from pourcli.twin.params import TwinParams

pytestmark = pytest.mark.slow

# (initial, target) mL: ten pours of M0 on the real rig, and the same ten of the twin-tuned model.
AMOUNTS = [(400, 60), (350, 150), (300, 100), (400, 180), (380, 80), (320, 120), (400, 140), (360, 70),
           (300, 160), (340, 110)]
# How closely the twin must recover the real rig: the parameters these pours determine one by one.
# The capillary hold-back, the drop height and the sloshing surface's factors trade off against each
# other on ten pours of one kind (M0's), so they are checked together, by the held-out predictions.
TOLERANCE = {"lip_cd": 0.05, "motor_lag_s": 0.03}


def scale_lag_s(params: TwinParams) -> float:
    """The twin's scale lag as a whole: its link (mean waits), low-pass, platform group delay, averaging."""
    s = params.scale_spec()
    link = s.link.fixed_s + s.link.wire_s + 0.5 * (s.link.latency_timer_s + s.link.usb_frame_s)
    averaging = 0.5 * s.average_updates / s.rate_hz if s.rate_hz < 1000.0 else 0.0
    return link + sum(s.filter_tau_s) + 2.0 * s.damping / (2.0 * np.pi * s.natural_hz) + averaging


def pour_all(pour_cli, world: RigWorld, config_path: str, model: str, session: str) -> list[float]:
    """Pour every amount once on the real rig; a pour the loaded host lets fault is poured again."""
    errors = []
    for initial, target in AMOUNTS:
        for _ in range(3):
            world.refill(initial)
            code, out, err = pour_cli("run", "--rig", "hardware", "--config", config_path, "--target", str(target),
                                      "--initial", str(initial), "--model", model, "--session", session, "--json")
            doc = json.loads(out)
            if doc["status"] != "fault":
                break
        assert code == 0 and doc["status"] == "ok", (err, doc["status_reason"])
        errors.append(doc["error_ml"])
    return errors


def test_a_twin_of_the_real_rig_makes_a_model_that_pours_better_there(pour_cli, tmp_path, workspace):
    lib = load_library()
    real = RealRig()
    with DynamixelEmulator(protocol=2, position_deg=200.0, lag_s=real.motor_lag_s) as motor:
        world = RigWorld(motor, lib.container("red-cup"), lib.material("water"), real)
        with MtSicsEmulator(world.scale_g, rate_hz=50) as scale:
            config = write_config(tmp_path, motor, scale.port, "mt-sics")
            # The upright angle is calibrated, as on a real rig (not taken at connect: a pour may end a
            # few degrees past upright); two shared cores: a descheduled loop must not trip the 200 ms
            # bus watchdog mid-pour.
            motor_lines = "retries = 4\nwatchdog_ms = 1000\nupright_deg = 200.0"
            config.path.write_text(config.path.read_text().replace("retries = 4", motor_lines))
            m0_errors = pour_all(pour_cli, world, str(config.path), "M0", "real")

            code, out, err = pour_cli("twin", "fit", "real", "--container", "red-cup", "--out", "myrig",
                                      "--plot", str(tmp_path / "fit.png"), "--json")
            assert code == 0, err
            twin = json.loads(out)
            fitted = twin["params"]
            # Said at the end, and with any failure (printing now would land in the next command's stdout).
            notes = [f"M0 on the real rig: errors {m0_errors} mL, mu_e {np.mean(np.abs(m0_errors)):.2f} mL",
                     f"twin: {json.dumps(fitted)}", f"held out: {json.dumps(twin['report']['held_out'])}"]
            truth = {"lip_cd": real.lip_cd, "motor_lag_s": real.motor_lag_s}
            for name, tol in TOLERANCE.items():
                assert fitted[name] == pytest.approx(truth[name], abs=tol), notes
            assert scale_lag_s(TwinParams.from_json(fitted)) == pytest.approx(real.scale_lag_s, abs=0.04), notes
            assert fitted["scale_rate_hz"] == pytest.approx(50.0, rel=0.1)
            summary = twin["report"]["held_out_summary"]
            assert summary["twin"]["max_abs_final_error_ml"] <= 3.0, notes
            assert summary["twin"]["trace_rms_g"] < summary["default"]["trace_rms_g"]
            assert (tmp_path / "fit.png").stat().st_size > 0

            code, out, err = pour_cli("gssp", "--mode", "batch", "--container", "red-cup", "--model", "M0",
                                      "--twin", "myrig", "--eval-pours", "0", "--session", "tuning", "--json")
            assert code == 0, (err, notes)
            new_model = json.loads(out)["new_model"]
            from pourcli.learn.registry import load_model

            assert load_model(new_model).card.gssp["scale"] == fitted["scale_class"]  # the twin's, as its trials

            tuned_errors = pour_all(pour_cli, world, str(config.path), new_model, "real-after")
    mu_m0, mu_tuned = np.mean(np.abs(m0_errors)), np.mean(np.abs(tuned_errors))
    notes.append(f"{new_model} (GSSP in twin myrig): errors {tuned_errors} mL, mu_e {mu_tuned:.2f} mL")
    print("\n" + "\n".join(notes))
    assert mu_tuned < mu_m0, notes
    assert mu_tuned <= 5.0, notes
